"""RcmForceEstimator against the paper's statics and against Drake's own physics.

The "physics" plant is the project's set-up (station.add_surgical_setup) as a
continuous MultibodyPlant: its reaction force at ``ft_sensor_joint`` (negated: the
sensor convention) and its generalized accelerations are exactly consistent with the
state, so the estimator fed (state, vdot, reading) must recover the external forces
applied to the shaft to round-off, whatever the robot's motion.
"""

import logging

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce, MultibodyPlant

from rcm_drake.control.estimator import EstimatorConfig, RcmForceEstimator, tip_force_noise_covariance
from rcm_drake.plant import names
from rcm_drake.plant.robots import ROBOTS
from rcm_drake.plant.station import StationConfig, add_surgical_setup, make_control_plant
from rcm_drake.sensing.sensor_model import SensorConfig, reading_noise_std

CFG = StationConfig()
L = CFG.instrument.length_m
Q_NOM = np.array(ROBOTS["iiwa14"].model.q_nominal)


@pytest.fixture(scope="module")
def control_plant():
    plant, handles = make_control_plant(CFG)
    return plant, handles


@pytest.fixture(scope="module")
def physics():
    """Continuous plant of the same set-up (the truth for reaction forces)."""
    logging.getLogger("drake").setLevel(logging.ERROR)  # continuous: no joint limits
    plant = MultibodyPlant(0.0)
    handles = add_surgical_setup(plant, CFG)
    plant.Finalize()
    return plant, handles


@pytest.fixture(scope="module")
def estimator(control_plant):
    plant, _ = control_plant
    return RcmForceEstimator(plant, "iiwa14")


def physics_reading(physics, q, v, u=None, forces=(), gravity_comp=False):
    """(ft_wrench_S, vdot_robot, X_WS, x_ee, d_ins) from the physics plant.

    forces: list of (s, f_W): force f_W applied at the shaft point s metres from ee.
    gravity_comp: add the actuation that cancels gravity (then v = 0 means rest).
    """
    plant, h = physics
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, h.robot, q)
    plant.SetVelocities(ctx, h.robot, v)
    u_full = np.zeros(plant.num_actuators())
    if u is not None:
        u_full[: len(u)] = u  # actuator order: robot first (checked below)
    if gravity_comp:
        u_full -= plant.MakeActuationMatrix().T @ plant.CalcGravityGeneralizedForces(ctx)
    plant.get_actuation_input_port().FixValue(ctx, u_full)
    shaft = plant.GetBodyByName(names.SHAFT, h.instrument)
    applied = []
    for s, f in forces:
        F = ExternallyAppliedSpatialForce()
        F.body_index = shaft.index()
        F.p_BoBq_B = np.array([0.0, 0.0, s])
        F.F_Bq_W = SpatialForce(np.zeros(3), np.asarray(f, dtype=float))
        applied.append(F)
    plant.get_applied_spatial_force_input_port().FixValue(ctx, applied)
    j = plant.GetJointByName(names.SENSOR_JOINT)
    reading = -plant.get_reaction_forces_output_port().Eval(ctx)[int(j.index())].get_coeffs()
    vdot = plant.GetVelocitiesFromArray(h.robot, plant.get_generalized_acceleration_output_port().Eval(ctx))
    S = plant.GetFrameByName(names.SENSOR_FRAME)
    X_WS = S.CalcPoseInWorld(ctx)
    X_W_shaft = shaft.body_frame().CalcPoseInWorld(ctx)
    x_ee = X_W_shaft.translation()
    d = X_W_shaft.multiply([0.0, 0.0, L]) - x_ee
    return reading, vdot, X_WS, x_ee, d


def evaluate(est, reading, q, v, vdot, eta, ctx=None):
    ctx = ctx or est.CreateDefaultContext()
    est.ft_wrench_input.FixValue(ctx, reading)
    est.robot_state_input.FixValue(ctx, np.concatenate([q, v]))
    est.robot_acceleration_input.FixValue(ctx, vdot)
    est.eta_input.FixValue(ctx, [eta])
    out = {
        name: est.GetOutputPort(name).Eval(ctx).copy()
        for name in (
            "f_rcm_case1_W",
            "f_rcm_case2_W",
            "f_ins_case2_W",
            "gamma_hat",
            "lateral_force",
            "d_ins_W",
            "x_ee_W",
            "estimate_held",
        )
    }
    return out, ctx


def perp(d, f):
    n = d / np.linalg.norm(d)
    return f - n * (n @ f)


def test_actuator_order_is_robot_first(physics):
    plant, h = physics
    for i in range(7):
        a = plant.get_joint_actuator(plant.GetJointActuatorIndices(h.robot)[i])
        assert int(a.input_start()) == i


def test_payload_found_and_weight_read_at_rest(physics, estimator):
    """At rest the sensor reads the payload's weight, pointing down (sensor convention)."""
    bodies = sorted(estimator._plant.get_body(b).name() for b in estimator.payload_bodies)
    assert bodies == sorted([names.IDM_BODY, names.SHAFT])
    assert estimator.payload_mass == pytest.approx(1.4 + CFG.instrument.mass_kg)
    reading, vdot, X_WS, _, _ = physics_reading(physics, Q_NOM, np.zeros(7), gravity_comp=True)
    np.testing.assert_allclose(vdot, 0.0, atol=1e-9)
    f_W = X_WS.rotation().matrix() @ reading[3:]
    np.testing.assert_allclose(f_W, [0, 0, -estimator.payload_mass * 9.81], atol=1e-9)
    out, _ = evaluate(estimator, reading, Q_NOM, np.zeros(7), vdot, 0.25)
    np.testing.assert_allclose(out["f_rcm_case1_W"], 0.0, atol=1e-9)
    assert out["estimate_held"][0] == 0.0


def test_geometry_outputs_match_plant(physics, estimator):
    q = Q_NOM + 0.1
    reading, vdot, _, x_ee, d = physics_reading(physics, q, np.zeros(7), gravity_comp=True)
    out, _ = evaluate(estimator, reading, q, np.zeros(7), vdot, 0.25)
    np.testing.assert_allclose(out["x_ee_W"], x_ee, atol=1e-12)
    np.testing.assert_allclose(out["d_ins_W"], d, atol=1e-12)
    assert np.linalg.norm(d) == pytest.approx(L)


@pytest.mark.parametrize("seed", range(6))
def test_gamma_hat_recovers_load_point_statics(physics, estimator, seed):
    """Paper eqs. 18-20: a force at gamma d_ins; the reading is built by statics as the
    payload's weight (from Drake, robot at rest) plus the external wrench about S."""
    rng = np.random.default_rng(seed)
    q = Q_NOM + rng.normal(size=7) * 0.2
    reading_w, vdot, X_WS, x_ee, d = physics_reading(physics, q, np.zeros(7), gravity_comp=True)
    R, p_WS = X_WS.rotation().matrix(), X_WS.translation()
    gamma = rng.uniform(0.02, 0.98)
    f = rng.normal(size=3) * 3
    x = x_ee + gamma * d
    W_ext_S = np.concatenate([R.T @ np.cross(x - p_WS, f), R.T @ f])
    out, _ = evaluate(estimator, reading_w + W_ext_S, q, np.zeros(7), vdot, 0.25)
    assert out["gamma_hat"][0] == pytest.approx(gamma, abs=1e-9)
    assert out["lateral_force"][0] == pytest.approx(np.linalg.norm(perp(d, f)), abs=1e-9)
    np.testing.assert_allclose(out["f_rcm_case1_W"], f, atol=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_force_at_rcm_recovered_by_case1_while_accelerating(physics, estimator, seed):
    rng = np.random.default_rng(100 + seed)
    q = Q_NOM + rng.normal(size=7) * 0.2
    v = rng.normal(size=7)
    u = rng.normal(size=7) * 20
    eta = rng.uniform(0.1, 0.5)
    f = rng.normal(size=3) * 4
    reading, vdot, _, _, d = physics_reading(physics, q, v, u, forces=[(eta * L, f)])
    assert np.linalg.norm(vdot) > 1.0  # the payload really accelerates
    out, _ = evaluate(estimator, reading, q, v, vdot, eta)
    np.testing.assert_allclose(out["f_rcm_case1_W"], f, atol=1e-9)
    assert out["gamma_hat"][0] == pytest.approx(eta, abs=1e-9)
    np.testing.assert_allclose(out["f_rcm_case2_W"], perp(d, f), atol=1e-9)
    np.testing.assert_allclose(out["f_ins_case2_W"], f - perp(d, f), atol=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_two_forces_recovered_by_case2_while_accelerating(physics, estimator, seed):
    """Lateral parts exact; axial split per the prior: none at the trocar."""
    rng = np.random.default_rng(200 + seed)
    q = Q_NOM + rng.normal(size=7) * 0.2
    v = rng.normal(size=7)
    u = rng.normal(size=7) * 20
    eta = rng.uniform(0.1, 0.5)
    f_rcm, f_ins = rng.normal(size=3) * 4, rng.normal(size=3) * 2
    reading, vdot, _, _, d = physics_reading(physics, q, v, u, forces=[(eta * L, f_rcm), (L, f_ins)])
    out, _ = evaluate(estimator, reading, q, v, vdot, eta)
    n = d / np.linalg.norm(d)
    np.testing.assert_allclose(perp(d, out["f_rcm_case2_W"]), perp(d, f_rcm), atol=1e-9)
    np.testing.assert_allclose(perp(d, out["f_ins_case2_W"]), perp(d, f_ins), atol=1e-9)
    assert out["f_rcm_case2_W"] @ n == pytest.approx(0.0, abs=1e-9)
    assert out["f_ins_case2_W"] @ n == pytest.approx((f_rcm + f_ins) @ n, abs=1e-9)
    np.testing.assert_allclose(out["f_rcm_case1_W"], f_rcm + f_ins, atol=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_gravity_and_inertia_compensation_against_reaction_forces(physics, estimator, seed):
    """No external force, payload accelerating: compensated wrench ~ 0 (1e-6 N)."""
    rng = np.random.default_rng(300 + seed)
    q = Q_NOM + rng.normal(size=7) * 0.3
    v = rng.normal(size=7) * 1.5
    u = rng.normal(size=7) * 30
    reading, vdot, _, _, _ = physics_reading(physics, q, v, u)
    x = np.concatenate([q, v])
    f_b, m_b, _ = estimator.compensated_wrench(x, vdot, reading)
    assert np.linalg.norm(f_b) < 1e-6
    assert np.linalg.norm(m_b) < 1e-6
    out, _ = evaluate(estimator, reading, q, v, vdot, 0.25)
    assert np.linalg.norm(out["f_rcm_case1_W"]) < 1e-6
    # Without the inertial term the same reading leaves a large error: it matters.
    plant, _ = estimator._plant, None
    no_inertia = RcmForceEstimator(plant, "iiwa14", EstimatorConfig(compensate_inertia=False))
    f_b2, _, _ = no_inertia.compensated_wrench(x, vdot, reading)
    assert np.linalg.norm(f_b2) > 0.1


@pytest.mark.parametrize("seed", range(3))
def test_sampled_ports_of_a_discrete_plant(control_plant, seed):
    """A discrete plant with sampled output ports (Drake's default): after a step the
    reaction force and vdot belong to the state the step started from.
    With sampled_inputs_time_step = h the estimator evaluates the compensation
    there and the result is exact; used as is, the state is one step off."""
    from pydrake.systems.analysis import Simulator

    h = 1e-3
    plant = MultibodyPlant(h)
    handles = add_surgical_setup(plant, CFG)
    plant.Finalize()
    rng = np.random.default_rng(400 + seed)
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, handles.robot, Q_NOM + rng.normal(size=7) * 0.2)
    plant.SetVelocities(ctx, handles.robot, rng.normal(size=7) * 1.5)
    u = np.zeros(plant.num_actuators())
    u[:7] = rng.normal(size=7) * 30
    plant.get_actuation_input_port().FixValue(ctx, u)
    sim = Simulator(plant, ctx)
    sim.AdvanceTo(h)  # one discrete step
    j = plant.GetJointByName(names.SENSOR_JOINT)
    reading = -plant.get_reaction_forces_output_port().Eval(ctx)[int(j.index())].get_coeffs()
    vdot = plant.get_generalized_acceleration_output_port(handles.robot).Eval(ctx)
    x = plant.get_state_output_port(handles.robot).Eval(ctx)
    assert np.linalg.norm(vdot) > 1.0
    cplant, _ = control_plant
    sampled = RcmForceEstimator(cplant, "iiwa14", sampled_inputs_time_step=h)
    out, _ = evaluate(sampled, reading, x[:7], x[7:], vdot, 0.25)
    assert np.linalg.norm(out["f_rcm_case1_W"]) < 1e-9
    naive = RcmForceEstimator(cplant, "iiwa14")
    out, _ = evaluate(naive, reading, x[:7], x[7:], vdot, 0.25)
    assert np.linalg.norm(out["f_rcm_case1_W"]) > 1e-4


def test_tare_is_subtracted(physics, control_plant):
    plant, _ = control_plant
    tare = np.array([0.1, -0.2, 0.05, 1.0, 2.0, -3.0])
    est = RcmForceEstimator(plant, "iiwa14", tare=tare)
    f = np.array([1.0, -2.0, 0.5])
    reading, vdot, _, _, _ = physics_reading(physics, Q_NOM, np.zeros(7), gravity_comp=True, forces=[(0.1, f)])
    out, _ = evaluate(est, reading + tare, Q_NOM, np.zeros(7), vdot, 0.25)
    np.testing.assert_allclose(out["f_rcm_case1_W"], f, atol=1e-9)


def test_all_outputs_share_one_computation(physics, control_plant, monkeypatch):
    plant, _ = control_plant
    est = RcmForceEstimator(plant, "iiwa14")
    calls = []
    original = est._estimate
    monkeypatch.setattr(est, "_estimate", lambda ctx: calls.append(1) or original(ctx))
    reading, vdot, _, _, _ = physics_reading(physics, Q_NOM, np.zeros(7), gravity_comp=True)
    evaluate(est, reading, Q_NOM, np.zeros(7), vdot, 0.25)
    assert len(calls) == 1


def test_config_and_arguments_validated(control_plant):
    plant, _ = control_plant
    with pytest.raises(ValueError, match="min_lateral_force_N"):
        RcmForceEstimator(plant, "iiwa14", EstimatorConfig(min_lateral_force_N=0.0))
    with pytest.raises(ValueError, match="compensate_inertia"):
        RcmForceEstimator(plant, "iiwa14", EstimatorConfig(compensate_inertia=1))
    with pytest.raises(ValueError, match="gravity"):
        RcmForceEstimator(plant, "iiwa14", gravity=[0.0, float("nan"), -9.81])
    with pytest.raises(ValueError, match="tare"):
        RcmForceEstimator(plant, "iiwa14", tare=[0.0] * 5)
    with pytest.raises(ValueError, match="period"):
        RcmForceEstimator(plant, "iiwa14", period=-1.0)
    with pytest.raises(ValueError, match="sampled_inputs_time_step"):
        RcmForceEstimator(plant, "iiwa14", sampled_inputs_time_step=-1e-3)


weird = st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e308, 1e154])
PORTS = ["ft_wrench_S", "robot_state", "robot_acceleration", "eta"]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    port=st.sampled_from(PORTS),
    index=st.integers(0, 13),
    value=weird,
    extra=st.lists(st.tuples(st.sampled_from(PORTS), st.integers(0, 13), weird), max_size=3),
)
def test_bad_input_holds_last_finite_estimate(physics, estimator, port, index, value, extra):
    rng = np.random.default_rng(5)
    q, v = Q_NOM + 0.05, rng.normal(size=7) * 0.3
    f = np.array([0.5, 1.0, -0.3])
    reading, vdot, _, _, _ = physics_reading(physics, q, v, rng.normal(size=7), forces=[(0.1, f)])
    good, ctx = evaluate(estimator, reading, q, v, vdot, 0.25)
    ctx.SetDiscreteState(estimator.EvalUniquePeriodicDiscreteUpdate(ctx))
    # The state holds the estimate the outputs gave, part by part.
    for name, group in estimator.held_state.items():
        np.testing.assert_array_equal(ctx.get_discrete_state(group).value(), good[name])
    values = {
        "ft_wrench_S": reading.copy(),
        "robot_state": np.concatenate([q, v]),
        "robot_acceleration": vdot.copy(),
        "eta": np.array([0.25]),
    }
    for name, i, val in [(port, index, value)] + list(extra):
        values[name][i % len(values[name])] = val
    for name, val in values.items():
        estimator.GetInputPort(name).FixValue(ctx, val)
    bad = {k: estimator.GetOutputPort(k).Eval(ctx).copy() for k in good}
    for k, val in bad.items():
        assert np.all(np.isfinite(val)), (k, val)
    all_inputs_finite = all(np.all(np.isfinite(x)) for x in values.values())
    if bad["estimate_held"][0] == 1.0:
        for k in good:
            if k != "estimate_held":
                np.testing.assert_array_equal(bad[k], good[k])
        # The state keeps the last finite estimate.
        new = estimator.EvalUniquePeriodicDiscreteUpdate(ctx)
        for name, group in estimator.held_state.items():
            np.testing.assert_array_equal(new.get_value(group), good[name])
    else:
        assert all_inputs_finite  # non-finite input must be held
    if not all_inputs_finite:
        assert bad["estimate_held"][0] == 1.0


@pytest.mark.parametrize("robot", ["xarm7", "virtual_arm"])
def test_other_robots_recover_force_while_accelerating(robot):
    """Same physics check on the project's other arms (names, column selection)."""
    cfg = StationConfig(robot=robot)
    logging.getLogger("drake").setLevel(logging.ERROR)
    plant = MultibodyPlant(0.0)
    handles = add_surgical_setup(plant, cfg)
    plant.Finalize()
    cplant, _ = make_control_plant(cfg)
    est = RcmForceEstimator(cplant, robot)
    rng = np.random.default_rng(7)
    q = np.array(ROBOTS[robot].model.q_nominal) + rng.normal(size=7) * 0.1
    v = rng.normal(size=7)
    f_rcm, f_ins = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.2, -0.4])
    eta = 0.3
    reading, vdot, _, _, d = physics_reading(
        (plant, handles), q, v, rng.normal(size=7) * 10,
        forces=[(eta * cfg.instrument.length_m, f_rcm), (cfg.instrument.length_m, f_ins)],
    )
    out, _ = evaluate(est, reading, q, v, vdot, eta)
    np.testing.assert_allclose(out["f_rcm_case1_W"], f_rcm + f_ins, atol=1e-9)
    np.testing.assert_allclose(perp(d, out["f_rcm_case2_W"]), perp(d, f_rcm), atol=1e-9)


def test_tip_force_noise_covariance_is_that_of_the_estimate_under_noisy_readings(estimator):
    """The covariance the selector's test assumes: the estimator's own case-2 tip force
    computed from readings with independent noise of the given std per axis has that
    covariance (Monte Carlo over 3000 readings at a pose, within sampling error)."""
    sensor = SensorConfig(enabled=True, noise_scale=3.0)
    std = reading_noise_std(sensor)
    res = np.array(sensor.resolution)
    np.testing.assert_allclose(std, np.sqrt((3.0 * np.array(sensor.noise_std)) ** 2 + res ** 2 / 12))
    assert np.all(reading_noise_std(SensorConfig()) == 0.0)  # an ideal sensor
    q, eta = Q_NOM, 0.3
    C = tip_force_noise_covariance(estimator, q, eta, std)
    rng = np.random.default_rng(2)
    base = rng.normal(size=6)  # any reading: the estimate is affine in it
    samples = np.array([estimator.estimate_at_rest(q, base + std * rng.normal(size=6), eta)["f_ins_case2_W"]
                        for _ in range(3000)])
    S = np.cov(samples.T)
    # each variance within 10 % (3000 samples: about 2.6 % standard error), and the
    # correlations alike
    np.testing.assert_allclose(np.diag(S), np.diag(C), rtol=0.10)
    np.testing.assert_allclose(S / np.sqrt(np.outer(np.diag(C), np.diag(C))),
                               C / np.sqrt(np.outer(np.diag(C), np.diag(C))), atol=0.08)
