"""The closed loop end to end (issue 4): each scenario file, shortened, run on
the full Drake plant; the figures of merit the paper's method must reach."""
import functools

import numpy as np
import pytest

from rcm_drake.analysis.metrics import first_order_rcm_error, rcm_point_along_shaft_m
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario


@functools.lru_cache(maxsize=None)
def run(name, *overrides):
    scenario = load_scenario(DIAGRAMS_DIR / f"{name}.yaml", list(overrides))
    return run_scenario(scenario)


def assert_finite(result):
    assert result.metrics["nan_free"]
    for key, value in result.signals.items():
        assert np.all(np.isfinite(value)), key


# Two breathing periods: the steady window (second half) is one full period.
BREATHING = ("duration_s=8",)
#: The two breathing tests share the adaptive run (run's cache): one xdist worker.
SHARES_BREATHING = pytest.mark.xdist_group("closed_loop_breathing")


@SHARES_BREATHING
def test_breathing_adaptive_keeps_the_rcm_in_the_moving_trocar():
    r = run("breathing_iiwa", *BREATHING)
    m = r.metrics
    assert_finite(r)
    assert m["rcm_error_mm"]["steady_max"] <= 0.5
    assert m["port_force_N"]["steady_max"] <= 0.3
    assert m["tip_error_mm"]["rms"] <= 0.5
    assert 0.2 <= m["eta"]["min"] and m["eta"]["max"] <= 0.3
    assert m["f_rcm_estimate_error_N"]["rms"] <= 0.05
    s = r.scenario
    predicted_mm = 1e3 * first_order_rcm_error(
        s.trocar_motion.amplitude_m, s.trocar_motion.frequency_hz, s.gains.K_adm,
        s.environment.K_env[0], s.environment.B_env[0])
    assert abs(m["rcm_error_amplitude_mm"] - predicted_mm) <= 0.15 * predicted_mm


@SHARES_BREATHING
def test_breathing_fixed_rcm_baseline_drags_the_port():
    r = run("breathing_iiwa_fixed", *BREATHING)
    m = r.metrics
    assert_finite(r)
    assert m["rcm_error_mm"]["steady_max"] >= 8.0
    assert m["port_force_N"]["steady_max"] >= 4.0
    adaptive = run("breathing_iiwa", *BREATHING).metrics
    assert m["port_force_N"]["steady_max"] > 10 * adaptive["port_force_N"]["steady_max"]


def test_tip_contact_is_separated_by_case_2_and_the_rcm_does_not_follow():
    r = run("tip_contact_iiwa", "duration_s=13")
    m = r.metrics
    assert_finite(r)
    contact = m["contact"]
    assert contact is not None and contact["duration_s"] > 0.5
    assert contact["case2_fraction"] >= 0.95
    assert contact["tip_force_lateral_rel_error"] <= 0.10
    assert m["rcm_error_mm"]["max"] <= 1.0
    # Without the separation the RCM would follow the 2 N tip force: check the
    # port force stayed small while the tip was loaded.
    loaded = np.linalg.norm(r.signals["f_tip_W"], axis=1) > 1.9
    assert loaded.any()
    assert np.linalg.norm(r.signals["f_port_W"][loaded], axis=1).max() <= 0.5


@pytest.mark.parametrize("name", ["circle_iiwa", "line_xarm7"])
def test_tip_follows_its_path_while_the_port_moves(name):
    r = run(name, "duration_s=8")
    m = r.metrics
    assert_finite(r)
    assert m["tip_error_mm"]["rms"] <= 1.0
    assert m["rcm_error_mm"]["max"] <= 1.0
    # The tip really moved along its path (not a held point).
    path = r.signals["x_ins_desired_W"]
    assert np.ptp(path, axis=0).max() >= 0.015


def test_convergence_after_a_trocar_step():
    """The paper's convergence figure on measured inputs (the default)."""
    r = run("convergence_iiwa")
    m = r.metrics
    assert_finite(r)
    assert m["inputs"]["mode"] == "measured"
    s = r.signals
    t = s["t"]
    start = r.scenario.trocar_motion.start_s
    f = np.linalg.norm(s["f_port_W"], axis=1)
    assert f[t > start].max() > 1.0  # the step loads the port ...
    final = t > t[-1] - 0.2
    assert f[final].max() < 0.01 * f[t > start].max()  # ... and the force converges
    assert np.linalg.norm(s["x_ins_W"][final] - s["x_ins_desired_W"][final], axis=1).max() < 1e-4
    assert np.linalg.norm(s["v_ins_W"][final] - s["v_ins_desired_W"][final], axis=1).max() < 1e-3
    assert m["rcm_error_mm"]["steady_max"] < 0.05


def test_gamma_hat_sits_at_eta_after_a_trocar_step():
    """The paper's case criterion against ground truth: wherever the port force says
    where it acts (lateral force above the estimator's threshold), gamma_hat sits at
    eta: one force, at the RCM. controller_inputs.mode=ideal explicitly: the equation
    holds to 0.02 with the true joint state and accelerations (0.002 here); on the
    measured inputs the servo model's accelerations in the step's 10 ms rise put
    gamma_hat up to 0.098 off eta for the first 50 ms (0.018 after), a finding of
    issue 18 (docs/lcm.md)."""
    r = run("convergence_iiwa", "controller_inputs.mode=ideal")
    s = r.signals
    t = s["t"]
    informative = ((t > r.scenario.trocar_motion.start_s)
                   & (s["lateral_force"] > r.scenario.estimator.min_lateral_force_N))
    assert informative.sum() > 10
    assert np.abs(s["gamma_hat"][informative] - s["eta"][informative]).max() < 0.02


def test_virtual_arm_follows_the_patients_push_and_stays_in_the_port():
    r = run("breathing_virtual_arm", "duration_s=12")
    m = r.metrics
    assert_finite(r)
    s = r.signals
    push = r.scenario.external_forces[0]
    t = s["t"]
    # While pushed, the RCM moves along the push until the wall balances it:
    # the port force then cancels the push, so the estimate (the total force
    # at the port) returns toward zero while the trocar moves.
    during = (t > push.start_s + 1.5) & (t < push.end_s)
    assert np.abs(s["f_rcm_hat_W"][during] @ np.asarray(push.force_W)).max() < 0.3
    assert m["rcm_error_mm"]["max"] <= 3.0


def test_the_rcm_point_stays_at_the_port_along_the_shaft():
    """Over a run the controller's RCM point must not walk along the shaft away from the
    port (eta's error as a length: analysis.metrics.rcm_point_along_shaft_m). The law's
    velocity is across the MEASURED shaft, which lags the commanded one; given to the IK
    as is (``ik.hold_rcm_along_shaft: false``, the paper's IK) its small part
    along the commanded shaft is integrated into eta. 5 ms control, measured inputs,
    24 s: the walk with the default is under half of that without (docs/lcm.md, "The
    RCM along the shaft")."""
    def walk_mm(*overrides):
        s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml",
                          ["duration_s=24", "control_period_s=0.005", "output.replay=false", *overrides])
        r = run_scenario(s, figures=False, replay=False)
        t = np.asarray(r.signals["t"])
        along = 1e3 * rcm_point_along_shaft_m(r.signals)
        first, last = along[(t > 2.0) & (t <= 6.0)].mean(), along[t > 20.0].mean()  # whole breaths
        return last - first
    default, as_given = walk_mm(), walk_mm("ik.hold_rcm_along_shaft=false")
    assert abs(as_given) > 0.015  # 0.07 mm/min (0.021 mm here): the walk is there to be removed
    assert abs(default) < 0.5 * abs(as_given), (default, as_given)
