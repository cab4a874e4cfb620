"""The scenario's sampled time functions held a window at a time, so that a long run
(a soak, a procedure on a robot) does not hold its whole duration as knots.

A trajectory sampled every KNOT_DT costs about 0.6 MB per minute in Drake's
PiecewisePolynomial, and a TrajectorySource as much again (its derivative): a
30-minute soak held 1.9 GB in the driver. A run no longer than ``window_s`` gets
its whole duration at once, exactly as before; a longer one gets ``[t, t +
window_s]`` and is re-sampled on the same knots (``trajectories.knot_times``: the
same segments, so the same values to the bit) when less than half a window is left
ahead of the present time. The loop that advances the simulator calls
:meth:`SourceWindows.refresh` with the present time before each advance, and advances
at most half a window (``max_advance_s``) past it.

A controller on a robot's cycle (``prefetch_knots``) keeps a short window and samples
the knots ahead a few per call, so that a refresh only builds the next window from
knots already sampled (about 2 ms for a 1 s window) instead of sampling it in one
cycle."""
from __future__ import annotations

import math

from pydrake.systems.primitives import TrajectorySource

from rcm_drake.scenario.trajectories import KNOT_DT, hermite_through, knot_times

#: Seconds of a long run's sampled time functions held at once.
WINDOW_S = 60.0
#: The window of a controller on a robot's cycle, and the knots it samples ahead per call.
REALTIME_WINDOW_S = 1.0
REALTIME_PREFETCH_KNOTS = 2


class SourceWindow:
    """One time function: ``knot(t) -> (p, p_dot)`` sampled on the knot grid a window
    at a time; with ``knot`` None, ``whole()`` (a trajectory whose size does not grow
    with the run: ``trajectories.trocar_knots``) made once. ``prefetch_knots`` > 0:
    each :meth:`advance` samples at most that many knots ahead of the window."""

    def __init__(self, knot, whole, duration: float, window_s: float, prefetch_knots: int = 0):
        self.knot, self.duration, self.window_s = knot, duration, window_s
        self.prefetch_knots = prefetch_knots
        self.refreshes = 0
        self._knots = {}  # knot index -> (p, p_dot): the window's, and those sampled ahead of it
        self.windowed = knot is not None and duration > window_s
        if knot is None:
            self.end, self.trajectory = duration, whole()
        else:
            self.end = window_s if self.windowed else duration
            self.trajectory = self._build(0.0, self.end)
            if not self.windowed:
                self._knots = {}
        self._k_ahead = int(round(self.trajectory.end_time() / KNOT_DT)) + 1

    def _build(self, t_start: float, t_end: float):
        t = knot_times(t_end, t_start)
        k0 = int(round(t[0] / KNOT_DT))
        knots = {k: v for k, v in self._knots.items() if k >= k0}  # the overlap and the ahead
        for i, ti in enumerate(t):
            if k0 + i not in knots:
                knots[k0 + i] = self.knot(ti)
        self._knots = knots
        return hermite_through(t, [knots[k0 + i] for i in range(len(t))])

    def _prefetch(self, t: float) -> None:
        """Sample up to ``prefetch_knots`` knots ahead, as far as the next window's end."""
        last = math.ceil((min(self.duration, t + 1.5 * self.window_s) + 2 * KNOT_DT) / KNOT_DT)
        for _ in range(self.prefetch_knots):
            if self._k_ahead >= last:
                return
            k = self._k_ahead
            self._knots[k] = self.knot(KNOT_DT * float(k))
            self._k_ahead += 1

    def advance(self, t: float):
        """The trajectory re-sampled over ``[t, t + window_s]`` if less than half a
        window is left ahead of the present time t (else None)."""
        if not self.windowed or self.end >= self.duration:
            return None
        if self.prefetch_knots:
            self._prefetch(t)
        if t < self.end - 0.5 * self.window_s:
            return None
        self.end = min(self.duration, t + self.window_s)
        self.trajectory = self._build(t, self.end)
        self._k_ahead = max(self._k_ahead, int(round(self.trajectory.end_time() / KNOT_DT)) + 1)
        self.refreshes += 1
        return self.trajectory


class SourceWindows:
    """A diagram's windowed TrajectorySources (:meth:`source` adds them)."""

    def __init__(self, window_s: float | None = None, prefetch_knots: int = 0):
        self.window_s = WINDOW_S if window_s is None else window_s
        self.prefetch_knots = prefetch_knots
        self._sources: list[tuple[TrajectorySource, SourceWindow]] = []

    @classmethod
    def realtime(cls) -> SourceWindows:
        """The windows of a controller on a robot's cycle (short, sampled ahead)."""
        return cls(REALTIME_WINDOW_S, REALTIME_PREFETCH_KNOTS)

    def window(self, knot, whole, duration: float) -> SourceWindow:
        """A time function held a window at a time (not in a TrajectorySource)."""
        return SourceWindow(knot, whole, duration, self.window_s, self.prefetch_knots)

    def source(self, knot, whole, duration: float, output_derivative_order: int = 0) -> TrajectorySource:
        """A TrajectorySource of the time function ``knot`` (or ``whole()``, see
        :class:`SourceWindow`), held a window at a time."""
        window = self.window(knot, whole, duration)
        source = TrajectorySource(window.trajectory, output_derivative_order=output_derivative_order)
        self._sources.append((source, window))
        return source

    def refresh(self, t: float) -> int:
        """At the present time ``t``, before advancing (at most ``max_advance_s``): each
        source with less than half a window left re-sampled from ``t``. Returns how many."""
        n = 0
        for source, window in self._sources:
            trajectory = window.advance(t)
            if trajectory is not None:
                source.UpdateTrajectory(trajectory)
                n += 1
        return n

    @property
    def max_advance_s(self) -> float:
        """How far past the last :meth:`refresh` a simulator may be advanced."""
        return 0.5 * self.window_s

    @property
    def refreshes(self) -> int:
        """How many times a source was re-sampled."""
        return sum(w.refreshes for _, w in self._sources)

    @property
    def segments(self) -> int:
        """The most segments one source holds now (what its memory grows with)."""
        return max((w.trajectory.get_number_of_segments() for _, w in self._sources), default=0)
