"""The RCM force's low-pass with a cutoff per case (rcm_drake.control.force_filter):
the block at system level against its recurrence, the matched cutoff against a Monte
Carlo of the estimator's own case-1 and case-2 RCM forces under reading noise, and
the choice the controller makes (one cutoff with an ideal sensor)."""
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from rcm_drake.control.estimator import RcmForceEstimator, estimate_noise_covariance
from rcm_drake.control.force_filter import CaseLowPass, case2_cutoff_hz, lateral_variance
from rcm_drake.core.checks import ScenarioError
from rcm_drake.plant.robots import ROBOTS
from rcm_drake.plant.station import RcmStation, StationConfig, make_control_plant
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario, station_config
from rcm_drake.sensing.sensor_model import ForceLowPass, SensorConfig, lowpass_alpha, reading_noise_std
from rcm_drake.sim.controller import make_blocks

T = 1e-3
Q_NOM = np.array(ROBOTS["iiwa14"].model.q_nominal)


def test_one_evaluation_and_one_update_follow_the_case():
    lp = CaseLowPass(20.0, 5.0, T)
    ctx = lp.CreateDefaultContext()
    x = np.array([0.1, -0.2, 0.3])
    ctx.get_mutable_discrete_state(lp.filter_state).SetFromVector(x)
    u = np.array([1.0, 2.0, -1.0])
    lp.f_in_input.FixValue(ctx, u)
    for case, fc in ((1.0, 20.0), (2.0, 5.0)):
        lp.case_input.FixValue(ctx, [case])
        a = lowpass_alpha(fc, T)
        y = lp.f_out_output.Eval(ctx)
        np.testing.assert_allclose(y, (1 - a) * x + a * u, rtol=1e-15)
        update = lp.EvalUniquePeriodicDiscreteUpdate(ctx)
        np.testing.assert_array_equal(update.get_vector(lp.filter_state).get_value(), y)
    # a change of case changes the gain, not the output: both start from the same state
    lp.case_input.FixValue(ctx, [1.0])
    y1 = lp.f_out_output.Eval(ctx).copy()
    lp.case_input.FixValue(ctx, [2.0])
    assert np.linalg.norm(lp.f_out_output.Eval(ctx) - y1) < np.linalg.norm(u - x) * lowpass_alpha(20.0, T)


def test_a_step_in_each_case_is_the_recurrence_in_a_simulator():
    for case, fc in ((1.0, 20.0), (2.0, 5.0)):
        b = DiagramBuilder()
        lp = b.AddSystem(CaseLowPass(20.0, 5.0, T))
        step = b.AddSystem(ConstantVectorSource([1.0, 0.0, -2.0]))
        b.Connect(step.get_output_port(), lp.f_in_input)
        b.Connect(b.AddSystem(ConstantVectorSource([case])).get_output_port(), lp.case_input)
        log = LogVectorOutput(lp.f_out_output, b, T)
        d = b.Build()
        sim = Simulator(d)
        sim.AdvanceTo(0.05)
        y = log.FindLog(sim.get_context()).data()[0]
        k = np.arange(1, y.size + 1)
        np.testing.assert_allclose(y, 1 - (1 - lowpass_alpha(fc, T)) ** k, rtol=1e-12)


def test_bad_cutoffs_are_refused():
    for bad in (0.0, -1.0, math.inf, math.nan, True):
        with pytest.raises(ValueError, match="cutoff_hz"):
            CaseLowPass(20.0, bad, T)
    with pytest.raises(ValueError, match="initial"):
        CaseLowPass(20.0, 5.0, T, initial=[0.0, 0.0])


def test_case2_cutoff_hz():
    assert case2_cutoff_hz(20.0, 1.0, 3.0) == pytest.approx(20.0 / 3.0)
    assert case2_cutoff_hz(20.0, 0.0, 0.0) == 20.0  # an ideal sensor: one cutoff
    assert case2_cutoff_hz(20.0, 2.0, 1.0) == 20.0  # case 2 not the noisier
    n = np.array([0.0, 0.0, 1.0])
    assert lateral_variance(np.diag([1.0, 2.0, 5.0]), n) == pytest.approx(3.0)


def test_the_matched_cutoff_gives_case_2_the_filtered_noise_of_case_1():
    """The estimator's case-1 and case-2 RCM forces from 20 000 noisy readings at rest
    (3 x Gamma noise), each low-passed at its cutoff: the same lateral variance."""
    plant, _ = make_control_plant(StationConfig())
    est = RcmForceEstimator(plant, "iiwa14")
    eta, std = 0.25, reading_noise_std(SensorConfig(enabled=True, noise_scale=3.0))
    d = est.estimate_at_rest(Q_NOM, np.zeros(6), eta)["d_ins_W"]
    var = {part: lateral_variance(estimate_noise_covariance(est, Q_NOM, eta, std, part), d)
           for part in ("f_rcm_case1_W", "f_rcm_case2_W")}
    assert 2.0 < var["f_rcm_case2_W"] / var["f_rcm_case1_W"] < 4.5  # case 2 the noisier (lever to the tip)
    fc2 = case2_cutoff_hz(20.0, var["f_rcm_case1_W"], var["f_rcm_case2_W"])
    rng = np.random.default_rng(5)
    M = {part: est.estimate_sensitivity(Q_NOM, eta, part) for part in var}
    P = np.eye(3) - np.outer(d, d) / (d @ d)
    noise = rng.normal(size=(20000, 6)) * std
    filtered = {}
    for part, fc in (("f_rcm_case1_W", 20.0), ("f_rcm_case2_W", fc2)):
        a, y, out = lowpass_alpha(fc, T), np.zeros(3), []
        for f in noise @ M[part].T @ P:
            y = (1 - a) * y + a * f
            out.append(y)
        filtered[part] = np.sum(np.var(np.array(out)[500:], axis=0))
    assert filtered["f_rcm_case2_W"] == pytest.approx(filtered["f_rcm_case1_W"], rel=0.12)
    # unfiltered alike in case 2 it would be var_2 / var_1 times larger
    assert var["f_rcm_case2_W"] / var["f_rcm_case1_W"] > 1.5 * filtered["f_rcm_case2_W"] / filtered["f_rcm_case1_W"]


def test_the_controller_takes_one_cutoff_with_an_ideal_sensor_or_the_hybrid_law_and_two_else():
    def lowpass(*extra):
        s = load_scenario(DIAGRAMS_DIR / "compare_sine.yaml", ["controller=adaptive", *extra])
        return make_blocks(s, RcmStation(station_config(s)))["filter"]

    real = lowpass()
    assert isinstance(real, CaseLowPass) and real.cutoff_hz == 20.0 and 4.0 < real.case2_cutoff_hz < 10.0
    assert isinstance(lowpass("sensor.enabled=false"), ForceLowPass)  # no noise: the C++ LinearSystem
    assert isinstance(lowpass("filter.case2_noise_matched=false"), ForceLowPass)
    assert isinstance(lowpass("controller=hybrid"), ForceLowPass)  # the hybrid law declines it
    with pytest.raises(ScenarioError, match="filter.case2_noise_matched"):
        load_scenario(DIAGRAMS_DIR / "compare_sine.yaml", ["filter.case2_noise_matched=2"])
