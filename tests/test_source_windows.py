"""A long run's sampled time functions held a window at a time
(rcm_drake.sim.source_windows): the same values to the bit as the whole run's, in a
Simulator and in the closed loop, and a size that does not grow with the run."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource, VectorLogSink

import rcm_drake.sim.source_windows as source_windows
from rcm_drake.hardware.session import run_via_lcm
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario
from rcm_drake.scenario.trajectories import (
    KNOT_DT,
    TipTrajectoryConfig,
    TrocarMotionConfig,
    tip_knots,
    tip_trajectory,
    trocar_knots,
    trocar_trajectory,
)
from rcm_drake.sim.closed_loop import build_closed_loop
from rcm_drake.sim.source_windows import SourceWindows

BREATHING = TrocarMotionConfig(kind="breathing_heartbeat", amplitude_m=0.01, frequency_hz=0.25,
                               direction_W=[0.0, 0.3, 1.0], start_s=0.2)
CIRCLE = TipTrajectoryConfig(kind="circle", radius_m=0.01, period_s=1.3, start_s=0.1)
P0, N = np.array([0.5, 0.1, 0.3]), np.array([0.0, 0.0, -1.0])
FUNCTIONS = {  # the knot function and the whole run's trajectory
    "trocar": (trocar_knots(BREATHING), lambda d: trocar_trajectory(BREATHING, d)),
    "tip": (tip_knots(CIRCLE, P0, N), lambda d: tip_trajectory(CIRCLE, P0, N, d)),
}


def _logged(source, duration, period, windows=None):
    builder = DiagramBuilder()
    builder.AddSystem(source)
    log = builder.AddSystem(VectorLogSink(source.get_output_port().size(), publish_period=period))
    builder.Connect(source.get_output_port(), log.get_input_port())
    simulator = Simulator(builder.Build())
    t = 0.0
    while t < duration - 1e-12:
        if windows is not None:
            windows.refresh(simulator.get_context().get_time())
        t = min(t + period, duration)
        simulator.AdvanceTo(t)
    return log.FindLog(simulator.get_context()).data()


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
@pytest.mark.parametrize("prefetch", [0, 2])
def test_a_windowed_source_gives_the_whole_runs_values_to_the_bit(name, prefetch):
    """Positions and rates at every 5 ms sample, re-sampled every 0.25 to 0.5 s; with
    ``prefetch`` (a controller's) no call samples more than that many knots."""
    duration, period = 4.0, 0.005
    knot, whole = FUNCTIONS[name]
    calls = []

    def counted(t):
        calls[-1] += 1
        return knot(t)

    source = TrajectorySource(whole(duration), output_derivative_order=1)
    windows = SourceWindows(window_s=0.5, prefetch_knots=prefetch)
    calls.append(0)
    windowed = windows.source(counted, None, duration, output_derivative_order=1)
    refresh = windows.refresh

    def refresh_counted(t):
        calls.append(0)
        return refresh(t)
    windows.refresh = refresh_counted
    a, b = _logged(source, duration, period), _logged(windowed, duration, period, windows)
    assert a.shape == b.shape and np.ptp(a[:3], axis=1).max() > 5e-3  # it moves
    np.testing.assert_array_equal(a, b)
    assert windows.refreshes >= 7  # every quarter to half window
    assert windows.segments <= 0.5 / KNOT_DT + 3  # a window's knots, not the run's
    if prefetch:
        assert max(calls[1:]) <= prefetch  # each window built from knots sampled ahead
    else:
        assert max(calls[1:]) >= 0.25 / KNOT_DT  # each window sampled when it is built


def test_the_size_held_does_not_grow_with_the_run():
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", ["duration_s=3600", "output.replay=false"])
    loop = build_closed_loop(s, log=False)
    assert loop.windows.segments <= source_windows.WINDOW_S / KNOT_DT + 3  # not 720 000
    short = build_closed_loop(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", ["duration_s=2"]), log=False)
    assert short.windows.segments == round(2.0 / KNOT_DT) + 1  # the whole run, as before


def test_a_held_tip_is_two_knots_whatever_the_run():
    traj = tip_trajectory(TipTrajectoryConfig(kind="hold"), P0, N, 3600.0)
    assert traj.get_number_of_segments() == 1 and traj.end_time() >= 3600.0
    for t in (0.0, 17.3, 3600.0):
        assert np.array_equal(traj.value(t).ravel(), P0)
        assert np.array_equal(traj.derivative(1).value(t).ravel(), np.zeros(3))


def _short_windows(monkeypatch, window_s=0.4):
    """Windows of ``window_s`` from now on; returns the list of each refresh's count."""
    monkeypatch.setattr(source_windows, "WINDOW_S", window_s)
    refreshed, refresh = [], SourceWindows.refresh

    def counted(self, t):
        refreshed.append(refresh(self, t))
        return refreshed[-1]
    monkeypatch.setattr(SourceWindows, "refresh", counted)
    return refreshed


def test_a_closed_loop_with_short_windows_is_the_same_run(monkeypatch):
    """The closed loop over 1.5 s with its sources re-sampled every 0.2 to 0.4 s:
    the same signals to the bit as with the whole run's."""
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", ["duration_s=1.5"])
    whole = run_scenario(s, figures=False, replay=False).signals
    refreshed = _short_windows(monkeypatch)
    windowed = run_scenario(s, figures=False, replay=False).signals
    assert sum(refreshed) >= 3  # the trocar's motion re-sampled (the held tip is two knots)
    assert np.ptp(whole["x_trocar_W"], axis=0).max() > 1e-3
    for name in ("q", "x_rcm_W", "x_trocar_W", "f_port_W", "x_ins_desired_W"):
        np.testing.assert_array_equal(whole[name], windowed[name], err_msg=name)


def test_a_via_lcm_run_with_short_windows_is_the_same_run(monkeypatch):
    """The LCM driver re-samples the trocar's motion as it steps (as in a soak of hours):
    the same signals to the bit."""
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", ["duration_s=1.5", "control_period_s=0.005"])
    whole = run_via_lcm(s, figures=False, replay=False).signals
    refreshed = _short_windows(monkeypatch)
    windowed = run_via_lcm(s, figures=False, replay=False).signals
    assert sum(refreshed) >= 3
    for name in ("q", "x_rcm_W", "x_trocar_W", "f_port_W"):
        np.testing.assert_array_equal(whole[name], windowed[name], err_msg=name)
