"""The F/T sensor's information on the trocar's position along the shaft
(rcm_drake.analysis.axial_information): (a) the wall's force does not depend on it,
(b) the sensor's moment does, by n x f per metre, both from Drake's physics; and the
Cramer-Rao bound computed from a real closed-loop run's signals agrees with a
Monte-Carlo fit of the axial position on the same signals."""
import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from rcm_drake.analysis.axial_information import (
    axial_crlb,
    sensor_rotations,
    sensor_sample_count,
)
from rcm_drake.analysis.metrics import steady_mask
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.plant import names
from rcm_drake.plant.station import RcmStation, StationConfig
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario


@pytest.fixture(scope="module")
def station():
    return RcmStation(StationConfig(robot="iiwa14"))


def pose(station, d_W, settle_s=0.0):
    """The station with the robot at its start pose (held there by the servo), the
    trocar displaced by ``d_W`` (its three prismatic joints, held there by its
    servo); after ``settle_s`` of simulation (0: the exact start state, at rest).
    Returns the outputs: port force, F/T moment and force rotated to world, the port
    point C, the shaft's ee and axis n."""
    plant = station.plant
    ctx = station.CreateDefaultContext()
    pc = plant.GetMyMutableContextFromRoot(ctx)
    for name, d in zip(names.TROCAR_JOINTS, d_W):
        plant.GetJointByName(name).set_translation(pc, d)
    station.GetInputPort("robot_desired_state").FixValue(ctx, np.concatenate([station.q0, np.zeros(7)]))
    station.GetInputPort("trocar_desired_state").FixValue(ctx, np.concatenate([d_W, np.zeros(3)]))
    station.GetInputPort("external_force_W").FixValue(ctx, np.zeros(6))
    if settle_s:
        Simulator(station, ctx).AdvanceTo(settle_s)
    R_WS = plant.GetFrameByName(names.SENSOR_FRAME).CalcPoseInWorld(pc).rotation().matrix()
    X_WShaft = plant.EvalBodyPoseInWorld(pc, plant.GetBodyByName(names.SHAFT))
    w = station.GetOutputPort("ft_wrench_S").Eval(ctx)
    return dict(f=station.GetOutputPort("port_force_W").Eval(ctx).copy(),
                m=R_WS @ w[:3], F=R_WS @ w[3:],
                C=station.GetOutputPort("port_point_W").Eval(ctx).copy(),
                ee=X_WShaft.translation().copy(), n=X_WShaft.rotation().matrix()[:, 2].copy())


def shaft_axes(station):
    """(n, u): the shaft axis at the start pose (Drake's kinematics) and a unit
    direction across it."""
    pc = station.plant.CreateDefaultContext()
    X_WShaft = station.plant.EvalBodyPoseInWorld(pc, station.plant.GetBodyByName(names.SHAFT))
    n = X_WShaft.rotation().matrix()[:, 2].copy()
    u = np.cross(n, [0.0, 1.0, 0.0])
    return n, u / np.linalg.norm(u)


def test_wall_force_does_not_depend_on_the_axial_position(station):
    n, u = shaft_axes(station)
    K = station.config.environment.K_env[0]
    assert station.config.environment.K_env == [K] * 3 and station.config.environment.seal_damping == 0
    delta = 1e-3
    base = pose(station, delta * u)["f"]
    assert np.linalg.norm(base) == pytest.approx(K * delta, rel=1e-3)
    for ds in (-1e-3, 1e-3):
        f = pose(station, delta * u + ds * n)["f"]
        assert np.linalg.norm(f - base) <= 1e-9 * np.linalg.norm(base)
    # a lateral change does change it, by K delta
    f2 = pose(station, 2 * delta * u)["f"]
    np.testing.assert_allclose(f2 - base, K * delta * u, atol=1e-6 * K * delta)


def test_sensor_moment_changes_by_n_cross_f_per_metre_of_axial_position(station):
    """Settled statics (the servo holds the robot against the wall): between two
    axial positions 2 mm apart the F/T moment differs by (n x f) Delta s and the
    force reading does not change (beyond the robot's tiny compliance)."""
    n, u = shaft_axes(station)
    d = 1e-3 * u
    a = pose(station, d - 1e-3 * n, settle_s=0.3)
    b = pose(station, d + 1e-3 * n, settle_s=0.3)
    ds = (b["C"] - b["ee"]) @ b["n"] - (a["C"] - a["ee"]) @ a["n"]
    assert ds == pytest.approx(2e-3, rel=1e-3)
    predicted = np.cross(a["n"], a["f"]) * ds
    assert np.linalg.norm(predicted) > 5e-4  # N m: a visible moment change
    np.testing.assert_allclose(b["m"] - a["m"], predicted, atol=0.03 * np.linalg.norm(predicted))
    assert np.linalg.norm(b["F"] - a["F"]) < 1e-3 * np.linalg.norm(a["f"])


#: The two tests on the hybrid run share it: one xdist worker.
SHARES_RUN = pytest.mark.xdist_group("axial_information_run")


@pytest.fixture(scope="module")
def run():
    """A short hybrid run under breathing (compare_sine), logged every control period."""
    s = load_scenario(DIAGRAMS_DIR / "compare_sine.yaml",
                      ["duration_s=3.0", "output.replay=false", "output.log_period_s=0.001"])
    return s, run_scenario(s, figures=False, replay=False)


def monte_carlo_std(result, sigma_S, trials=1000, seed=0):
    """Std of the least-squares fit of a constant axial position s from simulated
    sensor moments over the steady window: the moment about the sensor origin of
    the logged port force at the logged port point, rotated into the sensor frame
    (Drake's kinematics from the logged q), plus Gaussian noise per sensor axis."""
    sig, station = result.signals, result.loop.station
    w = steady_mask(sig["t"], 0.5)
    R_WS = sensor_rotations(station, sig["q"][w])
    plant, robot = station.control_plant, station.control_handles.robot
    pc = plant.CreateDefaultContext()
    p_WSo = np.empty((w.sum(), 3))
    for i, q in enumerate(sig["q"][w]):
        plant.SetPositions(pc, robot, q)
        p_WSo[i] = plant.GetFrameByName(names.SENSOR_FRAME).CalcPoseInWorld(pc).translation()
    ee, ins, f, C = sig["x_ee_W"][w], sig["x_ins_W"][w], sig["f_port_W"][w], sig["port_point_W"][w]
    n = (ins - ee) / np.linalg.norm(ins - ee, axis=1, keepdims=True)
    to_S = lambda v: np.einsum("kji,kj->ki", R_WS, v)  # noqa: E731
    m_true = to_S(np.cross(C - p_WSo, f))
    known = to_S(np.cross(ee - p_WSo, f))  # the moment with s = 0
    g = to_S(np.cross(n, f))  # d m / d s
    gw = (g / sigma_S ** 2).ravel()  # weighted least squares (the efficient fit)
    g = g.ravel()
    rng = np.random.default_rng(seed)
    fits = []
    for _ in range(trials):
        y = m_true + rng.standard_normal(m_true.shape) * sigma_S
        fits.append(gw @ (y - known).ravel() / (gw @ g))
    return float(np.std(fits))


@SHARES_RUN
def test_bound_matches_a_monte_carlo_fit_and_scales_with_the_noise(run):
    s, result = run
    sig = result.signals
    r1 = axial_crlb(sig, s.sensor, s.control_period_s)
    n_window = int(steady_mask(sig["t"], 0.5).sum())
    assert r1["n_samples"] == n_window == sensor_sample_count(1.5, 3.0, 1e-3)
    assert 1e-3 < r1["f_lat_rms_N"] < 0.1 and r1["f_axial_rms_N"] < 1e-9  # frictionless port
    mc = monte_carlo_std(result, np.asarray(s.sensor.noise_std[:3]) * s.sensor.noise_scale)
    assert r1["crlb_std_m"] == pytest.approx(mc, rel=0.1)
    # the needed force gives the target for the window's sample count
    assert r1["f_lat_needed_N"] == pytest.approx(
        s.sensor.noise_std[0] / (r1["target_std_m"] * np.sqrt(n_window)), rel=1e-12)
    # 3 x the noise: 3 x the bound
    r3 = axial_crlb(sig, dataclasses.replace(s.sensor, noise_scale=3.0), s.control_period_s)
    assert r3["crlb_std_m"] / r1["crlb_std_m"] == pytest.approx(3.0, rel=1e-9)
    # a log coarser than the sensor: the same sensor samples are counted
    coarse = {k: v[::5] for k, v in sig.items()}
    rc = axial_crlb(coarse, s.sensor, s.control_period_s)
    assert rc["n_samples"] == r1["n_samples"]
    assert rc["crlb_std_m"] == pytest.approx(r1["crlb_std_m"], rel=0.05)
    # a time-varying (sinusoidal) axial position is harder
    rb = axial_crlb(sig, s.sensor, s.control_period_s, frequency_hz=s.trocar_motion.frequency_hz)
    assert rb["crlb_std_breathing_m"] > r1["crlb_std_m"]
    # no noise, no bound
    for cfg in (dataclasses.replace(s.sensor, enabled=False),
                dataclasses.replace(s.sensor, noise_scale=0.0)):
        r0 = axial_crlb(sig, cfg, s.control_period_s)
        assert r0["crlb_std_m"] is None and r0["f_lat_needed_N"] is None


@SHARES_RUN
def test_anisotropic_torque_noise_needs_the_sensor_pose(run):
    s, result = run
    sig = result.signals
    std = [1e-3, 2e-3, 4e-3] + list(s.sensor.noise_std[3:])
    cfg = dataclasses.replace(s.sensor, noise_std=std, noise_scale=1.0)
    with pytest.raises(ValueError, match="R_WS"):
        axial_crlb(sig, cfg, s.control_period_s)
    R_WS = sensor_rotations(result.loop.station, sig["q"])
    r = axial_crlb(sig, cfg, s.control_period_s, R_WS=R_WS)
    assert r["crlb_std_m"] == pytest.approx(monte_carlo_std(result, np.array(std[:3])), rel=0.1)
