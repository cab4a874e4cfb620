"""The trocar tracker fused into the observer along the shaft (``observer.tracker_fusion:
axial``): the frame timing the observer relies on, checked on Drake's own
ZeroOrderHold; the observer alone on a known scene whose trocar also moves along the
shaft; and the closed loop on real physics against issue 10's axial target."""
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ZeroOrderHold

from rcm_drake.analysis import metrics as M
from rcm_drake.control.laws.hybrid.kalman import tracker_axial_measurement
from rcm_drake.control.laws.hybrid.observer import (
    OBSERVER_STATUS_NAMES,
    ObserverConfig,
    TrocarObserver,
    tracker_frame,
)
from rcm_drake.core.checks import ScenarioError
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario
from rcm_drake.sensing.trocar_tracker import TrackerConfig
from tests.test_observer import ETA, N0, X0, L, Scene

T = 0.001
FUSED = OBSERVER_STATUS_NAMES.index("tracker_fused")


class _Clock(LeafSystem):
    """Output: the time (1)."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorOutputPort("t", 1, lambda c, out: out.SetFromVector([c.get_time()]))


class _Reader(LeafSystem):
    """A periodic discrete update every T that stores (time, its input) in its state,
    like the observer reading the tracker."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorInputPort("u", 1)
        self.DeclareDiscreteState(BasicVector([0.0, 0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(T, 0.0, self._update)
        self.seen = []

    def _update(self, context, state):
        self.seen.append((context.get_time(), self.get_input_port().Eval(context)[0]))


@pytest.mark.parametrize("steps", [4, 17])
def test_a_frame_is_read_the_period_after_it_is_taken(steps):
    """tracker_frame(t) names the frame a discrete update at t reads from Drake's
    ZeroOrderHold (frames every ``steps`` periods): the one taken at the largest
    multiple of the frame period strictly before t."""
    b = DiagramBuilder()
    clock, hold, reader = (b.AddSystem(_Clock()), b.AddSystem(ZeroOrderHold(steps * T, 1)),
                           b.AddSystem(_Reader()))
    b.Connect(clock.get_output_port(), hold.get_input_port())
    b.Connect(hold.get_output_port(), reader.get_input_port())
    sim = Simulator(b.Build())
    sim.AdvanceTo(0.1)
    checked = 0
    for t, value in reader.seen:
        j, t_frame = tracker_frame(t, T, steps)
        if j < 0:
            assert t == 0.0 and value == 0.0  # the hold's initial value, no frame yet
            continue
        assert math.isclose(value, t_frame, abs_tol=1e-12), (t, value, t_frame)
        checked += 1
    assert checked >= 95
    # no hold: the current sample
    assert tracker_frame(0.013, T, 1) == (13, 0.013)


def test_tracker_measurement_extrapolates_the_state_back_by_the_age():
    n = N0
    x, v, a = X0 + [1e-3, 0, 2e-3], np.array([0.01, -0.02, 0.005]), np.array([0.3, 0.1, -0.2])
    age = 0.02
    x_then = x - age * v + 0.5 * age * age * a  # the constant-acceleration motion, backwards
    y, h = tracker_axial_measurement(x_then, n, age)
    assert math.isclose(y, n @ x_then)
    assert math.isclose(h @ np.concatenate((x, v, a)), y, rel_tol=1e-12)


class _AxialScene(Scene):
    """The test_observer scene whose trocar also moves along the shaft by
    ``A_ax sin(w t)``: the lateral wall force does not see that part."""

    def __init__(self, A_ax=0.0015, **kw):
        super().__init__(**kw)
        self.A_ax = A_ax

    def trocar(self, t):
        x, v = super().trocar(t)
        t = max(t, 0.0)
        return (x + self.A_ax * math.sin(self.w * t) * N0,
                v + self.A_ax * self.w * math.cos(self.w * t) * N0)


def _run_observer(scene, seconds, config, tracker, frame_steps, noise_seed=4):
    """The observer alone (as tests/test_observer.run) with a tracker: frames of the
    true trocar taken every ``frame_steps`` periods, ``tracker.latency_s`` old, seeded
    noise, each first visible the period after it is taken (the hold's timing,
    written out here independently of tracker_frame). Returns the axial and lateral
    estimate errors and the number of frames fused."""
    obs = TrocarObserver(config, X0, N0, T, tracker=tracker)
    context = obs.CreateDefaultContext()
    sim = Simulator(obs, context)
    rng = np.random.default_rng(noise_seed)
    d = L * N0
    x_prev, frame, frame_index = X0.copy(), X0.copy(), -1
    axial, lateral, fused = [], [], 0
    for k in range(int(round(seconds / T))):
        t = k * T
        j = (k - 1) // frame_steps if k >= 1 else -1  # the latest frame taken before t
        if j != frame_index and j >= 0:
            frame_index = j
            frame = (scene.trocar(j * frame_steps * T - tracker.latency_s)[0]
                     + tracker.position_noise_m * rng.standard_normal(3))
        obs.GetInputPort("d_ins_W").FixValue(context, d)
        x_c = scene.trocar(t - 0.02)[0] + obs.GetOutputPort("x_excitation_W").Eval(context)
        x_c = x_c - (x_c - X0) @ N0 * N0  # the RCM point stays at its eta
        v_c = (x_c - x_prev) / T
        f = scene.force(t, x_c, v_c)
        values = dict(f_rcm_hat_W=f, x_ee_W=x_c - ETA * d, eta=[ETA], case=[1.0],
                      gamma_hat=[ETA], estimate_held=[0.0], x_rcm_W=x_c,
                      lateral_force=[np.linalg.norm(f - (f @ N0) * N0)],
                      x_trocar_measured_W=frame, v_trocar_measured_W=np.zeros(3))
        for name, value in values.items():
            obs.GetInputPort(name).FixValue(context, np.asarray(value, float))
        x_prev = x_c
        sim.AdvanceTo(t + T / 2)
        e = obs.GetOutputPort("x_trocar_hat_W").Eval(context) - scene.trocar(t)[0]
        axial.append(e @ N0)
        lateral.append(np.linalg.norm(e - (e @ N0) * N0))
        fused += obs.GetOutputPort("observer_status").Eval(context)[FUSED]
    return np.array(axial), np.array(lateral), fused


def test_observer_fuses_the_tracker_along_the_shaft_only():
    scene = _AxialScene(noise=0.0125)
    tracker = TrackerConfig(latency_s=0.01, frame_period_s=0.004, position_noise_m=1.2e-4)
    ax_f, lat_f, fused = _run_observer(scene, 4.0, ObserverConfig(tracker_fusion="axial"),
                                       tracker, 4)
    ax_n, lat_n, fused_n = _run_observer(scene, 4.0, ObserverConfig(), tracker, 4)
    late = slice(2000, None)
    # without the tracker the 1.5 mm motion along the shaft is not seen (the axial
    # prior holds the registered start); with it, it is followed
    assert fused_n == 0 and np.max(np.abs(ax_n[late])) > 1.0e-3
    assert 990 <= fused <= 1000  # one fusion per 4 ms frame over 4 s
    assert np.sqrt(np.mean(ax_f[late] ** 2)) < 0.06e-3
    assert np.max(np.abs(ax_f[late])) < 0.2e-3
    # across the shaft the wall force still decides: the lateral error is unchanged
    np.testing.assert_allclose(np.sqrt(np.mean(lat_f[late] ** 2)),
                               np.sqrt(np.mean(lat_n[late] ** 2)), rtol=0.1)


def test_a_non_finite_frame_is_skipped_and_nothing_becomes_nan():
    scene = _AxialScene()
    tracker = TrackerConfig(latency_s=0.0, position_noise_m=0.0, frame_period_s=0.004)
    config = ObserverConfig(tracker_fusion="axial")
    obs = TrocarObserver(config, X0, N0, T, tracker=tracker)
    context = obs.CreateDefaultContext()
    d = L * N0
    values = dict(f_rcm_hat_W=np.zeros(3), d_ins_W=d, x_ee_W=X0 - ETA * d, eta=[ETA],
                  case=[1.0], gamma_hat=[ETA], estimate_held=[0.0], x_rcm_W=X0,
                  lateral_force=[0.0], x_trocar_measured_W=[np.nan, 0.0, 0.0],
                  v_trocar_measured_W=np.zeros(3))
    for name, value in values.items():
        obs.GetInputPort(name).FixValue(context, np.asarray(value, float))
    sim = Simulator(obs, context)
    sim.AdvanceTo(0.05)
    status = obs.GetOutputPort("observer_status").Eval(context)
    assert status[FUSED] == 0.0
    assert np.all(np.isfinite(obs.GetOutputPort("x_trocar_hat_W").Eval(context)))
    np.testing.assert_allclose(obs.GetOutputPort("x_trocar_hat_W").Eval(context), X0, atol=1e-6)
    del scene


@pytest.mark.parametrize("override, field", [
    ("law_settings.observer.tracker_fusion=lateral", "law_settings.observer.tracker_fusion"),
    ("law_settings.tracker.frame_period_s=0.0045", "law_settings.tracker.frame_period_s"),
    ("law_settings.observer.axial_jerk_psd=-1.0", "law_settings.observer.axial_jerk_psd"),
])
def test_bad_tracker_fusion_settings_name_the_field(override, field):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        load_scenario(DIAGRAMS_DIR / "compare_sine_tracked.yaml", [override])


def test_hybrid_with_a_tracker_keeps_the_rcm_point_at_the_port():
    """Issue 10's axial target on a shortened run of the tracked comparison scenario
    (sine 2 cm p-p / 0.25 Hz, 1 x Gamma noise, an optical tracker fused along the
    shaft): steady peak |x_rcm - x_trocar| <= 0.3 mm, with the lateral targets kept;
    every figure from the logged signals (true trocar, true port force)."""
    s = load_scenario(DIAGRAMS_DIR / "compare_sine_tracked.yaml",
                      ["duration_s=5.0", "output.replay=false"])
    r = run_scenario(s, figures=False, replay=False)
    c = M.comparison_metrics(r.signals)
    assert r.metrics["nan_free"]
    assert c["rcm_point_offset_mm"]["steady_max"] <= 0.3
    assert c["rcm_error_mm"]["steady_max"] <= 0.05
    assert c["lateral_port_force_N"]["steady_max"] <= 0.05
    fused = r.signals["observer_status"][:, FUSED]
    assert 0.2 < np.mean(fused) < 0.3  # a frame every 4 ms at 1 kHz
