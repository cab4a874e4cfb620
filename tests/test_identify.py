"""Payload identification (mass, centre of mass, F/T bias by least squares
from static poses), its use by the estimator, and the measured-only closed
loop with the identified payload."""
import json

import numpy as np
import pytest

from rcm_drake.control.estimator import RcmForceEstimator, tip_force_noise_covariance
from rcm_drake.control.servo_model import load_servo_model
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import DIAGRAMS_DIR, ScenarioError, load_scenario, station_config
from rcm_drake.sensing.payload_identification import (
    identification_poses,
    identify_payload,
    regressor,
    static_readings,
)
from rcm_drake.sensing.sensor_model import noise_std_from_scatter, reading_noise_std
from rcm_drake.sim.controller import make_blocks
from rcm_drake.sim.identification import identify_for_scenario

NOISE = ["sensor.enabled=true", "sensor.noise_scale=1.0", "sensor.seed=1",
         "sensor.bias=[0.01, -0.02, 0.005, 0.3, -0.2, 0.5]"]


@pytest.fixture(scope="module")
def setup():
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=NOISE)
    return s, RcmStation(station_config(s))


def _synthetic(m, c, b, g_S):
    return np.array([regressor(g) @ np.concatenate([[m], m * np.asarray(c), b]) for g in g_S])


def test_least_squares_recovers_the_model_and_its_covariance_predicts_the_spread():
    rng = np.random.default_rng(0)
    g_S = [9.81 * v / np.linalg.norm(v) for v in rng.normal(size=(8, 3))]
    m, c, b = 1.3, [0.01, -0.02, 0.09], np.array([0.02, -0.01, 0.005, 0.4, -0.3, 0.2])
    exact = identify_payload(g_S, _synthetic(m, c, b, g_S), sigma=[1e-3] * 6)
    assert exact.mass_kg == pytest.approx(m, rel=1e-12)
    np.testing.assert_allclose(exact.com_S, c, atol=1e-12)
    np.testing.assert_allclose(exact.bias, b, atol=1e-12)
    sigma = np.array([1e-3] * 3 + [1e-2] * 3)
    masses = [identify_payload(g_S, _synthetic(m, c, b, g_S) + rng.normal(size=(8, 6)) * sigma, sigma).mass_kg
              for _ in range(300)]
    predicted = identify_payload(g_S, _synthetic(m, c, b, g_S), sigma).sigma_mass_kg
    assert np.std(masses) == pytest.approx(predicted, rel=0.2)
    with pytest.raises(ValueError, match=">= 4"):
        identify_payload(g_S[:3], _synthetic(m, c, b, g_S[:3]), sigma)


def test_poses_stay_in_the_limits_and_spread_gravity(setup):
    s, station = setup
    plant, robot = station.control_plant, station.control_handles.robot
    lower = plant.GetPositionsFromArray(robot, plant.GetPositionLowerLimits())
    upper = plant.GetPositionsFromArray(robot, plant.GetPositionUpperLimits())
    poses = identification_poses(station.q0, lower, upper, 12)
    assert len(poses) == 12
    assert all(np.all(q >= lower) and np.all(q <= upper) for q in poses)
    g_S, readings, _ = static_readings(station, poses)
    assert np.linalg.matrix_rank(g_S, tol=1e-3) == 3  # gravity seen from 3 independent directions of S
    # At rest the weld reaction is the payload's weight, whatever the pose.
    np.testing.assert_allclose(np.linalg.norm(readings[:, 3:], axis=1), 1.55 * 9.81, rtol=1e-6)


def test_identify_meets_its_target_at_gamma_noise(setup):
    s, station = setup
    r = identify_for_scenario(s, station)
    e, err, budget = r["estimate"], r["errors"], r["budget"]
    assert e.n_poses <= 12
    assert abs(err["mass_rel"]) <= 0.01  # target: 1 %
    assert err["com_mm"] <= 2.0  # target: 2 mm
    assert err["bias_force_N"] < 0.01 and err["bias_torque_Nm"] < 1e-3
    assert 0.3 < budget["chi2_per_dof"] < 3.0  # the noise model fits the readings
    # the error budget: actual errors of the size the covariance predicts, and what they cost the estimate
    assert abs(err["mass_rel"]) < 5 * budget["sigma_mass_rel"]
    assert budget["f_rcm_case1_error_N"] < 0.01
    # With a single reading per pose the target still holds (the noise is then 14x larger).
    one = identify_for_scenario(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml",
                                              overrides=NOISE + ["payload.samples_per_pose=1"]), station)
    assert abs(one["errors"]["mass_rel"]) <= 0.01 and one["errors"]["com_mm"] <= 2.0
    assert one["budget"]["sigma_mass_rel"] > 10 * budget["sigma_mass_rel"]


def test_the_estimator_uses_the_given_payload(setup):
    s, station = setup
    plant, robot = station.control_plant, station.control_handles.robot
    g_S, readings, _ = static_readings(station, [station.q0])
    x0 = np.concatenate([station.q0, np.zeros(7)])

    def force(**payload):
        est = RcmForceEstimator(plant, robot, **payload)
        ctx = est.CreateDefaultContext()
        est.GetInputPort("ft_wrench_S").FixValue(ctx, readings[0])
        est.GetInputPort("robot_state").FixValue(ctx, x0)
        est.GetInputPort("robot_acceleration").FixValue(ctx, np.zeros(7))
        est.GetInputPort("eta").FixValue(ctx, [0.25])
        return est.GetOutputPort("f_rcm_case1_W").Eval(ctx), est.payload_mass

    f, mass = force()
    assert np.linalg.norm(f) < 1e-9
    f, mass = force(payload_mass_kg=1.1 * 1.55)
    assert mass == pytest.approx(1.705)
    assert np.linalg.norm(f) == pytest.approx(0.1 * 1.55 * 9.81, rel=1e-6)  # the 10 % extra weight
    with pytest.raises(ValueError, match="payload_mass_kg"):
        force(payload_mass_kg=-1.0)


def test_identified_payload_reaches_the_controller(setup):
    s, station = setup
    assert s.payload.source == "identified"  # the default
    ident = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=NOISE + ["payload.source=identified"])
    # the explicit choice: the simulated payload exactly
    exact = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=NOISE + ["payload.source=model"])
    est = make_blocks(ident, station)["estimator"]
    model = make_blocks(exact, station)["estimator"]
    assert est.payload_mass != model.payload_mass  # identified, not the model's
    assert est.payload_mass == pytest.approx(model.payload_mass, rel=0.01)
    np.testing.assert_allclose(est._tare, [0.01, -0.02, 0.005, 0.3, -0.2, 0.5], atol=5e-3)
    with pytest.raises(ScenarioError, match="payload.n_poses"):
        load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=["payload.n_poses=13"])


def test_measured_inputs_with_identified_payload_under_gamma_noise():
    """breathing_iiwa over LCM (5 ms) with measured-only inputs, the identified
    payload and 1x Gamma noise: stable at the paper's gains, steady RCM error
    <= 0.4 mm; the inertial compensation's residual against the ideal one is small."""
    from rcm_drake.hardware.session import run_via_lcm
    from rcm_drake.studies.lcm_bench import compensation_residual

    # The servo model is the station's own (servo_model: nominal): at 5 ms this loop's
    # steady peak moves by up to +-0.15 mm under 0.5 % per-joint changes of the model
    # (docs/servo_identification.md), so the figure is checked with the exact one.
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=[
        "duration_s=4", "control_period_s=0.005", "controller_inputs.mode=measured",
        "controller_inputs.servo_model=nominal", "payload.source=identified", *NOISE])
    assert (s.gains.K_adm, list(s.gains.K_ins)) == (0.1, [20.0, 20.0, 20.0])
    r = run_via_lcm(s, figures=False, replay=False)
    m = r.metrics
    assert m["nan_free"]
    assert m["rcm_error_mm"]["steady_max"] <= 0.4
    c = compensation_residual(r.scenario, r.loop.driver.station, r.signals)
    assert c["inertial_rms_N"] > 0.05  # the compensation matters (sampled servo transients)
    assert c["residual_rms_N"] < 0.1 * c["inertial_rms_N"]


def test_cli_identify(tmp_path, capsys):
    from rcm_drake.cli import main

    code = main(["identify", str(DIAGRAMS_DIR / "breathing_iiwa.yaml"), "--out", str(tmp_path),
                 *sum((["--set", x] for x in NOISE), [])])
    assert code == 0
    out = capsys.readouterr().out
    assert "target (mass 1 %, CoM 2 mm): met" in out
    assert "target (kp, kd within 5 %, the delay exact, at 1 ms): met" in out  # the servo step
    data = json.loads((tmp_path / "identification.json").read_text())
    assert data["n_poses"] == 12 and abs(data["errors"]["mass_rel"]) <= 0.01
    assert data["servo"]["errors"]["delay_periods"] == 0 and len(data["servo"]["kp"]) == 7
    model = load_servo_model(tmp_path / "servo_model.yaml")  # the fitted model, for servo_model: FILE
    assert model.kp == data["servo"]["kp"] and model.kd == data["servo"]["kd"]


def test_the_selector_assumes_the_noise_measured_at_rest(setup):
    """The case selector's noise comes from readings taken at rest before the run
    (the identification's, or the tare's), not from the noise the sensor's
    configuration sets: measured, it is that noise up to its sampling error."""
    s, station = setup
    stated = reading_noise_std(s.sensor)
    r = identify_for_scenario(s, station)
    measured = np.asarray(r["budget"]["reading_scatter_measured"])
    # 12 poses x 200 readings: within a few percent of the configured noise, not equal to it
    np.testing.assert_allclose(measured, stated, rtol=0.06)
    assert not np.allclose(measured, stated, rtol=1e-4)
    one = identify_for_scenario(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml",
                                              overrides=NOISE + ["payload.samples_per_pose=1"]), station)
    # one reading per pose: the fit's residual measures it (12 residuals per axis)
    np.testing.assert_allclose(one["budget"]["reading_scatter_measured"], stated, rtol=0.5)

    def selector_covariance(*extra):
        blocks = make_blocks(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=NOISE + list(extra)),
                             station)
        return blocks["selector"].tip_force_covariance_W, blocks["estimator"]

    eta0 = s.instrument.eta0
    cov, est = selector_covariance()  # the default: the identification's readings
    np.testing.assert_allclose(
        cov, tip_force_noise_covariance(est, station.q0, eta0, noise_std_from_scatter(measured, s.sensor)),
        rtol=1e-12, atol=1e-15)
    from_config = tip_force_noise_covariance(est, station.q0, eta0, stated)
    np.testing.assert_allclose(np.diag(cov), np.diag(from_config), rtol=0.12)
    assert not np.allclose(cov, from_config, rtol=1e-4)
    cov, est = selector_covariance("payload.source=model", "estimator.tare_s=0.3")  # the tare's 300 readings
    np.testing.assert_allclose(np.diag(cov), np.diag(tip_force_noise_covariance(est, station.q0, eta0, stated)),
                               rtol=0.25)
    assert not np.allclose(cov, tip_force_noise_covariance(est, station.q0, eta0, stated), rtol=1e-4)
    cov, est = selector_covariance("payload.source=model", "estimator.tare_s=0")  # nothing read at rest
    np.testing.assert_allclose(cov, tip_force_noise_covariance(est, station.q0, eta0, stated), rtol=1e-12)
