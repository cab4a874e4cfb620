"""The controller's per-tick cost: wall-clock time of the controller's own work per
control tick, as every run path (direct, over LCM, over libfranka) reports it.

A run collects one sample per tick in a :class:`TickTimer` (nanoseconds from
``time.perf_counter_ns``, kept in a preallocated array so timing costs no allocation
in the loop) and writes :func:`tick_statistics` to ``metrics.json`` as
``control_tick_us``.
"""
import time

import numpy as np

__all__ = ["TICK_STATISTICS", "tick_statistics", "TickTimer"]

#: The keys of ``metrics.json``'s ``control_tick_us`` record.
TICK_STATISTICS = ("count", "p50", "p99", "max", "mean", "period_us", "over_budget")


def tick_statistics(samples_us, period_s: float) -> dict:
    """Per-tick wall time statistics, in microseconds.

    ``samples_us``: one wall time per control tick (us); ``period_s``: the control
    period. ``over_budget`` is the fraction of ticks that took longer than the period.
    Empty input gives ``count`` 0 and NaN statistics (never a made-up number).
    """
    x = np.asarray(samples_us, dtype=float).ravel()
    period_us = float(period_s) * 1e6
    if x.size == 0:
        nan = float("nan")
        return dict(count=0, p50=nan, p99=nan, max=nan, mean=nan, period_us=period_us,
                    over_budget=nan)
    return dict(count=int(x.size), p50=float(np.percentile(x, 50)),
                p99=float(np.percentile(x, 99)), max=float(x.max()), mean=float(x.mean()),
                period_us=period_us, over_budget=float(np.count_nonzero(x > period_us) / x.size))


class TickTimer:
    """Collects per-tick wall times: ``start()`` before the controller's work of a
    tick, ``stop()`` after it (or ``add_ns`` for a duration measured elsewhere).
    Holds at most ``capacity`` samples; beyond it keeps counting the ticks and the
    over-budget ones and the maximum, so a long run's statistics stay bounded in
    memory (its percentiles then come from the first ``capacity`` ticks)."""

    def __init__(self, period_s: float, capacity: int = 1 << 20):
        self.period_s = float(period_s)
        self._ns = np.zeros(int(capacity), dtype=np.int64)
        self._n = 0
        self._total = 0
        self._over = 0
        self._max_ns = 0
        self._budget_ns = int(round(self.period_s * 1e9))
        self._t0 = 0

    def start(self) -> None:
        self._t0 = time.perf_counter_ns()

    def stop(self) -> int:
        dt = time.perf_counter_ns() - self._t0
        self.add_ns(dt)
        return dt

    def add_ns(self, dt_ns: int) -> None:
        if self._n < self._ns.size:
            self._ns[self._n] = dt_ns
            self._n += 1
        self._total += 1
        if dt_ns > self._budget_ns:
            self._over += 1
        if dt_ns > self._max_ns:
            self._max_ns = dt_ns

    @property
    def count(self) -> int:
        return self._total

    def samples_us(self) -> np.ndarray:
        """The kept samples in microseconds."""
        return self._ns[:self._n] / 1e3

    def statistics(self) -> dict:
        """:func:`tick_statistics` of the run; ``count``, ``max`` and ``over_budget``
        cover every tick, also beyond the kept samples."""
        stats = tick_statistics(self.samples_us(), self.period_s)
        if self._total > self._n:
            stats.update(count=self._total, max=self._max_ns / 1e3,
                         over_budget=self._over / self._total)
        return stats
