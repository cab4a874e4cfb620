"""AugmentedJacobianIK: eq. (16) against an independent Drake Jacobian, limits,
singularities, the role of eta, and bad input."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.multibody.tree import JacobianWrtVariable

from rcm_drake.control import equations as rm
from rcm_drake.control.gains import GainsConfig
from rcm_drake.control.ik import AugmentedJacobianIK, IKConfig
from rcm_drake.plant import names
from rcm_drake.plant.station import StationConfig, make_control_plant, solve_start_pose

CFG = StationConfig()
L = CFG.instrument.length_m
DT = 1e-3


@pytest.fixture(scope="module")
def setup():
    plant, handles = make_control_plant(CFG)
    q0 = solve_start_pose(plant, handles, CFG)
    return plant, handles, q0


def ik_args(K_ins=None, null_space_gain=None, eta0=0.25, period=DT, **config):
    """The IK's constructor arguments from one set of keywords: IKConfig fields, the
    gains it uses (others: GainsConfig's defaults), eta0 and the period."""
    gains = {k: v for k, v in (("K_ins", K_ins), ("null_space_gain", null_space_gain)) if v is not None}
    return dict(config=IKConfig(**config), gains=GainsConfig(**gains), eta0=eta0, period=period)


def make_ik(setup, q0=None, **kw):
    plant, _, q_start = setup
    ik = AugmentedJacobianIK(plant, "iiwa14", q_start if q0 is None else q0, **ik_args(**kw))
    ctx = ik.CreateDefaultContext()
    return ik, ctx


def step(ik, ctx, x_des, v_rcm, v_ff=None):
    ik.x_ins_desired_input.FixValue(ctx, np.asarray(x_des, dtype=float))
    ik.v_rcm_cmd_input.FixValue(ctx, np.asarray(v_rcm, dtype=float))
    if v_ff is not None:
        ik.v_ins_desired_input.FixValue(ctx, np.asarray(v_ff, dtype=float))
    ctx.SetDiscreteState(ik.EvalUniquePeriodicDiscreteUpdate(ctx))
    return read_state(ik, ctx)


def read_state(ik, ctx):
    """(q_cmd, eta, qdot_cmd, etadot, sigma_min) from the IK's named state."""
    command = ctx.get_discrete_state(ik.command_state).value()
    n = command.size // 2
    return (command[:n].copy(), ctx.get_discrete_state(ik.eta_state).GetAtIndex(0), command[n:].copy(),
            ctx.get_discrete_state(ik.etadot_state).GetAtIndex(0),
            ctx.get_discrete_state(ik.sigma_min_state).GetAtIndex(0))


def drake_kinematics(setup, q):
    """Independent: x_ee, x_ins and their translational Jacobians from Drake directly."""
    plant, h, _ = setup
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, h.robot, q)
    W = plant.world_frame()
    ee = plant.GetFrameByName(names.EE, h.instrument)
    ins = plant.GetFrameByName(names.INS, h.instrument)
    cols = [plant.get_joint(j).velocity_start() for j in plant.GetJointIndices(h.robot)
            if plant.get_joint(j).num_velocities() == 1]
    Jee = plant.CalcJacobianTranslationalVelocity(ctx, JacobianWrtVariable.kV, ee, [0, 0, 0], W, W)[:, cols]
    Jins = plant.CalcJacobianTranslationalVelocity(ctx, JacobianWrtVariable.kV, ins, [0, 0, 0], W, W)[:, cols]
    return ee.CalcPoseInWorld(ctx).translation(), ins.CalcPoseInWorld(ctx).translation(), Jee, Jins


def total_J(x_ee, x_ins, Jee, Jins, eta):
    d = x_ins - x_ee
    return np.vstack([np.hstack([Jins, np.zeros((3, 1))]),
                      np.hstack([Jee + eta * (Jins - Jee), d[:, None]])])


def test_initial_outputs_from_state(setup):
    ik, ctx = make_ik(setup)
    _, h, q0 = setup
    np.testing.assert_array_equal(ik.robot_desired_state_output.Eval(ctx), np.concatenate([q0, np.zeros(7)]))
    assert ik.eta_output.Eval(ctx)[0] == 0.25
    # The start pose puts the shaft through the trocar at eta0.
    np.testing.assert_allclose(ik.x_ins_output.Eval(ctx), h.p_W_tip0, atol=1e-6)
    np.testing.assert_allclose(ik.x_rcm_output.Eval(ctx), h.X_WP.translation(), atol=1e-6)
    assert ik.sigma_min_output.Eval(ctx)[0] > 0.02
    # No output depends directly on an input: the block breaks algebraic loops.
    for i in range(ik.num_input_ports()):
        for o in range(ik.num_output_ports()):
            assert not ik.HasDirectFeedthrough(i, o)


@pytest.mark.parametrize("seed", range(8))
def test_one_update_solves_the_task(setup, seed):
    """J_total [qdot; etadot] = [K_ins e + v_ff; v_rcm] to 1e-9 (J from Drake at q_cmd):
    eq. (16) as the paper writes it (``hold_rcm_along_shaft: false``); with it (the
    default) the same q and eta less the step's second-order error along the shaft,
    computed here from Drake's forward kinematics at the new command."""
    rng = np.random.default_rng(seed)
    _, _, q0 = setup
    q_start = q0 + rng.normal(size=7) * 0.1
    K = rng.uniform(5, 30, size=3)
    ik, ctx = make_ik(setup, q0=q_start, K_ins=list(K), hold_rcm_along_shaft=False)
    x_ee, x_ins, Jee, Jins = drake_kinematics(setup, q_start)
    e = rng.normal(size=3) * 0.002
    v_ff = rng.normal(size=3) * 0.005
    v_rcm = rng.normal(size=3) * 0.005
    q1, eta1, qdot, etadot, smin = step(ik, ctx, x_ins + e, v_rcm, v_ff)
    J = total_J(x_ee, x_ins, Jee, Jins, 0.25)
    sv = np.linalg.svd(J, compute_uv=False)
    assert smin == pytest.approx(sv[-1], rel=1e-9)
    assert smin > 0.02  # away from singularities: no damping
    np.testing.assert_allclose(J @ np.append(qdot, etadot), np.concatenate([K * e + v_ff, v_rcm]),
                               atol=1e-9, rtol=0)
    np.testing.assert_allclose(q1, q_start + DT * qdot, atol=1e-15)
    assert eta1 == pytest.approx(0.25 + DT * etadot, abs=1e-15)
    held, held_ctx = make_ik(setup, q0=q_start, K_ins=list(K))
    q1_held, eta1_held, *_ = step(held, held_ctx, x_ins + e, v_rcm, v_ff)
    np.testing.assert_allclose(q1_held, q1, atol=1e-15)
    _, x_ins1, _, _ = drake_kinematics(setup, q1)
    d = x_ins - x_ee
    second_order = (x_ins1 - x_ins - DT * (Jins @ qdot)) @ d / (d @ d)
    assert abs(second_order) > 1e-12  # there is one to take off
    assert eta1_held == pytest.approx(eta1 - second_order, abs=1e-14)


def test_feedforward_defaults_to_zero(setup):
    ik, ctx = make_ik(setup)
    ik2, ctx2 = make_ik(setup)
    x = ik.x_ins_output.Eval(ctx) + [0.003, -0.002, 0.001]
    a = step(ik, ctx, x, [0.001, 0, 0])
    b = step(ik2, ctx2, x, [0.001, 0, 0], v_ff=[0, 0, 0])
    np.testing.assert_array_equal(a[2], b[2])
    c = step(ik2, ctx2, x, [0.001, 0, 0], v_ff=[0.01, 0, 0])
    assert not np.allclose(c[2], b[2])


def test_zero_error_at_eta0_gives_zero_command(setup):
    ik, ctx = make_ik(setup)
    x = ik.x_ins_output.Eval(ctx).copy()
    _, _, q0 = setup
    for _ in range(3):
        q, eta, qdot, etadot, _ = step(ik, ctx, x, [0, 0, 0])
        np.testing.assert_allclose(qdot, 0.0, atol=1e-12)
        assert etadot == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(q, q0, atol=1e-14)


@pytest.mark.parametrize("gain", [0.0, 5.0, 50.0])
def test_eta_is_fixed_by_the_task(setup, gain):
    """With a rigid shaft and the 3-row RCM task, e_8 lies in the row space of J_total:
    the null-space vector on eta cannot move eta while the task error is zero (the
    paper's eq. 24 only acts through damping near singularities). Here eta starts
    away from eta0 and the task is held: eta and the joints stay put for any gain."""
    ik, ctx = make_ik(setup, null_space_gain=gain)
    ctx.SetDiscreteState(ik.eta_state, [0.40])  # RCM point re-registered further along the shaft
    x = ik.x_ins_output.Eval(ctx).copy()
    for _ in range(20):
        q, eta, qdot, etadot, smin = step(ik, ctx, x, [0, 0, 0])
    assert smin > 0.02
    assert eta == pytest.approx(0.40, abs=1e-9)
    np.testing.assert_allclose(qdot, 0.0, atol=1e-9)


def test_insertion_moves_eta_and_keeps_rcm(setup):
    """eta follows the insertion depth: pushing the tip 1 cm along the shaft with
    v_rcm = 0 keeps x_rcm in place and lowers eta by 1 cm / L."""
    ik, ctx = make_ik(setup)
    x_rcm0 = ik.x_rcm_output.Eval(ctx).copy()
    x_ins0 = ik.x_ins_output.Eval(ctx).copy()
    n = (x_ins0 - x_rcm0) / np.linalg.norm(x_ins0 - x_rcm0)
    target = x_ins0 + 0.01 * n
    for _ in range(500):
        q, eta, *_ = step(ik, ctx, target, [0, 0, 0])
    np.testing.assert_allclose(ik.x_ins_output.Eval(ctx), target, atol=1e-5)
    np.testing.assert_allclose(ik.x_rcm_output.Eval(ctx), x_rcm0, atol=1e-5)
    assert eta == pytest.approx(0.25 - 0.01 / L, abs=1e-4)


def test_rcm_follows_the_admittance_command(setup):
    """Tip held, v_rcm lateral: the RCM point moves by v_rcm * t."""
    ik, ctx = make_ik(setup)
    x_rcm0 = ik.x_rcm_output.Eval(ctx).copy()
    x_ins0 = ik.x_ins_output.Eval(ctx).copy()
    d = x_ins0 - x_rcm0
    v = np.cross(d, [0, 1, 0])
    v = 0.005 * v / np.linalg.norm(v)  # 5 mm/s perpendicular to the shaft
    for _ in range(200):
        step(ik, ctx, x_ins0, v)
    np.testing.assert_allclose(ik.x_rcm_output.Eval(ctx), x_rcm0 + 0.2 * v, atol=2e-5)
    np.testing.assert_allclose(ik.x_ins_output.Eval(ctx), x_ins0, atol=2e-5)


def test_rcm_velocity_on_shaft_keeps_across_across_and_along_along():
    """equations.rcm_velocity_on_shaft: a velocity across the law's shaft m comes out
    across the IK's shaft n (same size to second order in the angle); one along m comes
    out along n; a degenerate axis leaves the velocity as it is."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        m = rng.normal(size=3)
        n = m + 3e-3 * np.linalg.norm(m) * rng.normal(size=3)  # a few mrad apart
        across = np.cross(m, rng.normal(size=3))
        v = np.array(rm.rcm_velocity_on_shaft(tuple(across), tuple(m), tuple(n)))
        assert abs(v @ n) <= 1e-12 * np.linalg.norm(v) * np.linalg.norm(n)
        assert np.linalg.norm(v) == pytest.approx(np.linalg.norm(across), rel=1e-4)
        along = 0.01 * m / np.linalg.norm(m)
        w = np.array(rm.rcm_velocity_on_shaft(tuple(along), tuple(m), tuple(n)))
        np.testing.assert_allclose(w, 0.01 * n / np.linalg.norm(n), atol=1e-15)
    for bad in ((0.0, 0.0, 0.0), (np.nan, 0.0, 1.0)):
        assert rm.rcm_velocity_on_shaft((1.0, 2.0, 3.0), bad, (0.0, 0.0, 1.0)) == (1.0, 2.0, 3.0)
        assert rm.rcm_velocity_on_shaft((1.0, 2.0, 3.0), (0.0, 0.0, 1.0), bad) == (1.0, 2.0, 3.0)


def test_a_velocity_across_a_lagging_shaft_does_not_slide_eta(setup):
    """The law's velocity is across the MEASURED shaft (``d_ins_law_W``), which lags the
    commanded one by a few mrad: given as is (the paper's IK, or the input unconnected)
    its part along the commanded shaft goes into eta (the RCM slides along the shaft);
    re-expressed on the commanded shaft (the default) eta does not move and the RCM
    point moves across the shaft as asked."""
    def run(on_shaft: bool, connect: bool):
        ik, ctx = make_ik(setup, hold_rcm_along_shaft=on_shaft)
        x_rcm0, x_ins0 = ik.x_rcm_output.Eval(ctx).copy(), ik.x_ins_output.Eval(ctx).copy()
        d = x_ins0 - x_rcm0
        lag = d + 5e-3 * np.linalg.norm(d) * np.array([1.0, 0.0, 0.0])  # the measured shaft, 5 mrad off
        v = np.cross(lag, [0.0, 1.0, 0.0])
        v = 0.01 * v / np.linalg.norm(v)  # 10 mm/s across the measured shaft
        if connect:
            ik.d_ins_law_input.FixValue(ctx, lag)
        _, eta, _, etadot, _ = step(ik, ctx, x_ins0, v)
        return eta, etadot, v, d, ik.x_rcm_output.Eval(ctx) - x_rcm0
    eta_fixed, etadot_fixed, v, d, dx = run(True, True)
    n = d / np.linalg.norm(d)
    # v . n: 10 mm/s x 5 mrad = 50 um/s along the shaft; given as is, all of it goes into
    # eta: eta_dot = (n . v) / |x_ins - x_ee|, with |x_ins - x_ee| = |x_ins - x_rcm| / (1 - eta0)
    as_given = (v @ n) * (1 - 0.25) / np.linalg.norm(d)
    assert abs(etadot_fixed) < 0.01 * abs(as_given) and abs(dx @ n) < 0.01 * DT * abs(v @ n)
    np.testing.assert_allclose(dx, DT * (v - (v @ n) * n), atol=1e-9)
    for on_shaft, connect in ((False, True), (True, False)):
        _, etadot, v, d, dx = run(on_shaft, connect)
        assert etadot == pytest.approx(as_given, rel=0.02)


def test_singular_arm_command_stays_bounded(setup):
    """iiwa at q = 0 (arm straight): J_total is rank deficient, the DLS keeps the
    command bounded and the joint velocity limits hold."""
    plant, h, _ = setup
    ik, ctx = make_ik(setup, q0=np.zeros(7))
    x = ik.x_ins_output.Eval(ctx).copy()
    p = ik.config
    sol, smin, J, xdot = ik.solve(np.zeros(7), 0.25, x + [0.05, 0.05, 0.0], np.zeros(3), np.zeros(3))
    assert smin < 1e-6
    lam = np.sqrt((1 - (smin / p.damping_threshold) ** 2)) * p.max_damping
    assert np.all(np.isfinite(sol))
    assert np.linalg.norm(sol) <= np.linalg.norm(xdot) / (2 * lam) + 1e-9
    vmax = plant.GetVelocitiesFromArray(h.robot, plant.GetVelocityUpperLimits())
    for _ in range(50):
        q, eta, qdot, etadot, smin = step(ik, ctx, x + [0.05, 0.05, 0.0], [0, 0, 0])
        assert np.all(np.isfinite(q)) and np.all(np.abs(qdot) <= vmax * (1 + 1e-12))


def test_velocity_limits_scale_uniformly(setup):
    plant, h, q0 = setup
    ik, ctx = make_ik(setup, velocity_limit_scale=0.5, hold_rcm_along_shaft=False)  # eq. (16) as written
    x = ik.x_ins_output.Eval(ctx).copy()
    target = x + [0.2, -0.1, 0.1]  # large error: raw command far above the limits
    raw, *_ = ik.solve(q0, 0.25, target, np.zeros(3), np.zeros(3))
    _, _, qdot, etadot, _ = step(ik, ctx, target, [0, 0, 0])
    vmax = plant.GetVelocitiesFromArray(h.robot, plant.GetVelocityUpperLimits())
    ratio = np.max(np.abs(raw[:7]) / (0.5 * vmax))
    assert ratio > 1
    np.testing.assert_allclose(np.append(qdot, etadot), raw / ratio, rtol=1e-12, atol=1e-15)
    assert np.max(np.abs(qdot) / (0.5 * vmax)) == pytest.approx(1.0)


def test_joint_limits_respected(setup):
    plant, h, q0 = setup
    lower = plant.GetPositionsFromArray(h.robot, plant.GetPositionLowerLimits())
    upper = plant.GetPositionsFromArray(h.robot, plant.GetPositionUpperLimits())
    margin = 0.02
    q_start = q0.copy()
    q_start[3] = lower[3] + margin + 0.01  # elbow near its lower limit
    ik, ctx = make_ik(setup, q0=q_start, joint_limit_margin=margin)
    x = ik.x_ins_output.Eval(ctx).copy()
    hit = False
    for target in (x + [0.3, 0.0, 0.3], x + [-0.3, 0.2, -0.3], x + [0.0, -0.4, 0.2]):
        for _ in range(300):
            q, eta, qdot, etadot, _ = step(ik, ctx, target, [0, 0, 0])
            assert np.all(q >= lower + margin - 1e-12) and np.all(q <= upper - margin + 1e-12)
            assert ik.config.eta_min <= eta <= ik.config.eta_max
            at_limit = np.isclose(q, lower + margin, atol=0) | np.isclose(q, upper - margin, atol=0)
            hit |= bool(at_limit.any())
    assert hit  # the limits were actually reached


def test_config_validated(setup):
    plant, _, q0 = setup
    cases = [
        (dict(eta0=0.7), "eta0"),
        (dict(eta_min=0.0), "eta_min"),
        (dict(eta_max=1.0), "eta_max"),
        (dict(K_ins=[1.0, -1.0, 1.0]), "K_ins"),
        (dict(K_ins=[1.0, 1.0]), "K_ins"),
        (dict(null_space_gain=-1.0), "null_space_gain"),
        (dict(period=0.0), "period"),
        (dict(damping_threshold=0.0), "damping_threshold"),
        (dict(max_damping=float("nan")), "max_damping"),
        (dict(velocity_limit_scale=0.0), "velocity_limit_scale"),
    ]
    for kw, field in cases:
        with pytest.raises(ValueError, match=field):
            AugmentedJacobianIK(plant, "iiwa14", q0, **ik_args(**kw))
    with pytest.raises(ValueError, match="q0"):
        AugmentedJacobianIK(plant, "iiwa14", q0[:6])


weird = st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e308, 1e154])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    port=st.sampled_from(["x_ins_desired_W", "v_ins_desired_W", "v_rcm_cmd_W"]),
    index=st.integers(0, 2),
    value=weird,
    more=st.lists(st.tuples(st.integers(0, 8), weird), max_size=3),
)
def test_bad_input_never_gives_non_finite_output(setup, port, index, value, more):
    ik, ctx = make_ik(setup)
    x = ik.x_ins_output.Eval(ctx).copy()
    vals = {"x_ins_desired_W": x + 0.001, "v_ins_desired_W": np.zeros(3), "v_rcm_cmd_W": np.zeros(3)}
    step(ik, ctx, vals["x_ins_desired_W"], vals["v_rcm_cmd_W"], vals["v_ins_desired_W"])
    before = read_state(ik, ctx)
    vals[port][index] = value
    names = list(vals)
    for k, val in more:
        vals[names[k // 3]][k % 3] = val
    for name, val in vals.items():
        ik.GetInputPort(name).FixValue(ctx, val)
    for _ in range(3):
        ctx.SetDiscreteState(ik.EvalUniquePeriodicDiscreteUpdate(ctx))
        for o in range(ik.num_output_ports()):
            assert np.all(np.isfinite(ik.get_output_port(o).Eval(ctx)))
    q, eta, qdot, etadot, _ = read_state(ik, ctx)
    if not all(np.all(np.isfinite(v)) for v in vals.values()):
        # Non-finite input: the command holds (same q, eta; zero velocity), and says so.
        np.testing.assert_array_equal(q, before[0])
        assert eta == before[1]
        np.testing.assert_array_equal(qdot, 0.0)
        assert etadot == 0.0
        assert ik.held_output.Eval(ctx)[0] == 1.0


@pytest.mark.parametrize("robot", ["xarm7", "virtual_arm"])
def test_other_robots_one_update_solves_the_task(robot):
    cfg = StationConfig(robot=robot)
    plant, handles = make_control_plant(cfg)
    q0 = solve_start_pose(plant, handles, cfg)
    ik = AugmentedJacobianIK(plant, robot, q0, config=IKConfig(hold_rcm_along_shaft=False))  # eq. (16)
    ctx = ik.CreateDefaultContext()
    x_ee, x_ins, Jee, Jins = drake_kinematics((plant, handles, q0), q0)
    e, v_rcm = np.array([0.001, -0.002, 0.001]), np.array([0.002, 0.0, -0.001])
    _, _, qdot, etadot, smin = step(ik, ctx, x_ins + e, v_rcm)
    J = total_J(x_ee, x_ins, Jee, Jins, 0.25)
    assert smin > 0.02
    np.testing.assert_allclose(J @ np.append(qdot, etadot), np.concatenate([20.0 * e, v_rcm]), atol=1e-9)


def test_hold_input_freezes_the_command():
    """The supervisor's hold: q_cmd and eta stay, the velocity is zero."""
    cfg = StationConfig()
    plant, handles = make_control_plant(cfg)
    q0 = solve_start_pose(plant, handles, cfg)
    ik = AugmentedJacobianIK(plant, handles.robot, q0, IKConfig())
    context = ik.CreateDefaultContext()
    ik.GetInputPort("x_ins_desired_W").FixValue(context, handles.p_W_tip0 + [0.01, 0, 0])
    ik.GetInputPort("v_rcm_cmd_W").FixValue(context, [0.0, 0.02, 0.0])
    n = len(q0)

    def update():
        xd = ik.EvalUniquePeriodicDiscreteUpdate(context)
        return {name: xd.get_value(getattr(ik, name)).copy() for name in
                ("command_state", "eta_state", "etadot_state", "sigma_min_state", "held_state")}

    moving = update()
    assert np.abs(moving["command_state"][n:]).max() > 1e-3  # it would move ...
    assert moving["held_state"][0] == 0.0
    for value in (1.0, np.nan):
        ik.GetInputPort("hold").FixValue(context, [value])
        held = update()
        np.testing.assert_array_equal(held["command_state"], np.concatenate([q0, np.zeros(n)]))  # ... but holds
        np.testing.assert_array_equal(held["eta_state"], [0.25])
        np.testing.assert_array_equal(held["etadot_state"], [0.0])
        assert held["held_state"][0] == 1.0
    ik.GetInputPort("hold").FixValue(context, [0.0])
    again = update()
    for name in moving:
        np.testing.assert_allclose(again[name], moving[name], rtol=0, atol=1e-15)
