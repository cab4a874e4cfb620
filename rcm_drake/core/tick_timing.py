"""The controller's per-tick cost: wall-clock time of the controller's own work per
control tick, as every run path (direct, over LCM, over libfranka) reports it.

A run collects one sample per tick in a :class:`TickTimer` (nanoseconds from
``time.perf_counter_ns``, kept in a preallocated array so timing costs no allocation
in the loop) and writes :func:`tick_statistics` to ``metrics.json`` as
``control_tick_us``.

In a Drake simulation the controller's work of one tick is spread over several
Python callbacks (the blocks' discrete updates and the outputs and caches they
evaluate), which Drake calls at different points inside ``Simulator.AdvanceTo``.
A :class:`TickClock` adds them up: each controller callback is declared through
:func:`controller_callback`, each plant-side one (the station's Python blocks, the
sensor model, the encoders: what a real robot's hardware does) through
:func:`plant_callback`. While a clock is running (``with clock.running():``) the
outermost controller callback of a nest is timed, less the plant callbacks nested
in it (e.g. the F/T reading with the plant's reaction forces, pulled by the
estimator's input); the sum over a tick is one sample, closed when a controller
callback of the next tick (a new context time) starts or when the clock stops.
Counted: the controller's Python and the Drake calls it makes (kinematics, port
evaluations, C++ blocks it pulls such as the force low-pass and Demultiplexers).
Not counted: Drake's event dispatch between the callbacks, the plant step, the
loggers' own C++ work. A timed callback costs about 1 us more (two clock reads and
the context's time), a nested or untimed one a Python call more. One clock runs at a
time (per process, single-threaded, as a Simulator is).
"""
import time
from contextlib import contextmanager
from functools import update_wrapper

import numpy as np

__all__ = ["TICK_STATISTICS", "tick_statistics", "TickTimer", "TickClock",
           "controller_callback", "plant_callback"]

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


_perf_ns = time.perf_counter_ns


class _Running:
    """The clock of the simulation now running (None: no timing)."""

    clock = None


_running = _Running()


class TickClock:
    """The controller's per-tick cost inside a simulation: the time of its
    :func:`controller_callback` callbacks per control tick, less the nested
    :func:`plant_callback` ones (module docstring). ``timer``: the
    :class:`TickTimer` of the samples (``statistics()`` for metrics.json)."""

    def __init__(self, period_s: float, capacity: int = 1 << 20):
        self.timer = TickTimer(period_s, capacity)
        self._tick_t = None  # context time of the open tick
        self._acc = 0  # ns of the open tick so far
        self._depth = 0  # 1 inside a timed controller callback, 2 in a plant one nested in it

    def _close(self) -> None:
        if self._tick_t is not None:
            self.timer.add_ns(self._acc)
        self._tick_t, self._acc = None, 0

    @contextmanager
    def running(self):
        """Time the controller callbacks run inside the ``with`` block (e.g. a
        ``Simulator.AdvanceTo``); at its end the open tick is closed as a sample."""
        if _running.clock is not None and _running.clock is not self:
            raise RuntimeError("another TickClock is running")
        _running.clock = self
        try:
            yield self
        finally:
            _running.clock = None
            self._close()

    def drop_open_tick_from(self, t_end: float) -> None:
        """Drop the open tick if it is at ``t_end`` or later: a simulation advanced to
        ``t_end`` ends with the outputs its loggers read there, the start of a tick
        whose update the run does not reach (Drake leaves the update at ``t_end``
        pending)."""
        if self._tick_t is not None and self._tick_t >= t_end:
            self._tick_t, self._acc = None, 0

    def statistics(self) -> dict:
        """:func:`tick_statistics` of the ticks so far (``control_tick_us``)."""
        return self.timer.statistics()


def controller_callback(fn):
    """``fn`` (a LeafSystem callback whose first argument is the context) timed as
    the controller's work by the running :class:`TickClock`; the callback itself
    when none runs."""
    running = _running

    def timed(context, *args):
        clock = running.clock
        if clock is None or clock._depth:
            return fn(context, *args)  # no clock, or nested: the outermost counts
        t = context.get_time()
        if t != clock._tick_t:
            clock._close()
            clock._tick_t = t
        clock._depth = 1
        t0 = _perf_ns()
        try:
            return fn(context, *args)
        finally:
            clock._acc += _perf_ns() - t0
            clock._depth = 0

    return update_wrapper(timed, fn)


def plant_callback(fn):
    """``fn`` (a plant-side LeafSystem callback: the station's, a sensor's) excluded
    from the controller's time when a controller callback pulls it in."""
    running = _running

    def excluded(*args):
        clock = running.clock
        if clock is None or clock._depth != 1:
            return fn(*args)  # outside the controller's time, or nested in a plant callback
        clock._depth = 2
        t0 = _perf_ns()
        try:
            return fn(*args)
        finally:
            clock._acc -= _perf_ns() - t0
            clock._depth = 1

    return update_wrapper(excluded, fn)
