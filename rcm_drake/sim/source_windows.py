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
at most half a window (``max_advance_s``) past it."""
from __future__ import annotations

from dataclasses import dataclass

from pydrake.systems.primitives import TrajectorySource

#: Seconds of a long run's sampled time functions held at once.
WINDOW_S = 60.0


@dataclass
class SourceWindow:
    """One time function: ``make(t_start, t_end)`` samples it over that window;
    ``windowed`` false: made once over the whole duration (a function whose size
    does not grow with it: ``trajectories.is_windowed``)."""

    make: object
    duration: float
    window_s: float = WINDOW_S
    windowed: bool = True

    def __post_init__(self):
        self.end = min(self.duration, self.window_s) if self.windowed else self.duration
        self.trajectory = self.make(0.0, self.end)
        self.refreshes = 0

    def advance(self, t: float):
        """The trajectory re-sampled over ``[t, t + window_s]`` if less than half a
        window is left ahead of the present time t (else None)."""
        if self.end >= self.duration or t < self.end - 0.5 * self.window_s:
            return None
        self.end = min(self.duration, t + self.window_s)
        self.trajectory = self.make(t, self.end)
        self.refreshes += 1
        return self.trajectory


class SourceWindows:
    """A diagram's windowed TrajectorySources (:func:`windowed_source` adds them)."""

    def __init__(self, window_s: float | None = None):
        self.window_s = WINDOW_S if window_s is None else window_s
        self._sources: list[tuple[TrajectorySource, SourceWindow]] = []

    def source(self, make, duration: float, windowed: bool = True,
               output_derivative_order: int = 0) -> TrajectorySource:
        """A TrajectorySource of ``make(t_start, t_end)``, held a window at a time if
        ``windowed``."""
        window = SourceWindow(make, duration, self.window_s, windowed)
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
