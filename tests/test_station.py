"""The plant of issue 2 at system level: the F/T reading, the wall force and
the start pose come out of Drake's physics and agree with statics."""
import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.analysis import Simulator

from rcm_drake.plant import names
from rcm_drake.plant.abdominal_wall import EnvironmentConfig
from rcm_drake.plant.station import (
    InstrumentConfig,
    PortConfig,
    RcmStation,
    StationConfig,
    port_geometry,
)

G = 9.81


def settle(station, seconds=1.0, trocar=np.zeros(6), forces=np.zeros(6)):
    """Hold the robot at q0 with the given trocar displacement and scripted
    forces; return the root context after ``seconds``."""
    context = station.CreateDefaultContext()
    station.GetInputPort("robot_desired_state").FixValue(
        context, np.concatenate([station.q0, np.zeros(7)]))
    station.GetInputPort("trocar_desired_state").FixValue(context, trocar)
    station.GetInputPort("external_force_W").FixValue(context, forces)
    simulator = Simulator(station, context)
    simulator.AdvanceTo(seconds)
    return context


def payload(station):
    """Mass and world CoM of what the sensor carries (IDM + shaft)."""
    plant = station.plant
    pc = plant.CreateDefaultContext()
    plant.SetPositions(pc, station.handles.robot, station.q0)
    bodies = [plant.GetBodyByName(names.IDM_BODY).index(), plant.GetBodyByName(names.SHAFT).index()]
    m = sum(plant.get_body(b).default_mass() for b in bodies)
    p_WCm = plant.CalcCenterOfMassPositionInWorld(pc, [station.handles.tool,
                                                       station.handles.instrument])
    # CalcCenterOfMass over model instances includes the sensor's mounting
    # body; recompute over the two carried bodies only.
    p = np.zeros(3)
    for b in bodies:
        body = plant.get_body(b)
        X = plant.EvalBodyPoseInWorld(pc, body)
        p += body.default_mass() * X.multiply(body.default_spatial_inertia().get_com())
    del p_WCm
    X_WS = plant.CalcRelativeTransform(pc, plant.world_frame(),
                                       plant.GetFrameByName(names.SENSOR_FRAME))
    return m, p / m, X_WS, pc


def reading_W(station, context):
    """F/T reading rotated to world: (torque about S origin, force)."""
    w = station.GetOutputPort("ft_wrench_S").Eval(context)
    _, _, X_WS, _ = payload(station)
    R = X_WS.rotation().matrix()
    return R @ w[:3], R @ w[3:]


@pytest.fixture(scope="module")
def station():
    return RcmStation(StationConfig(robot="iiwa14"))


def test_start_pose_puts_the_shaft_through_the_trocar_at_eta0(station):
    plant, pc = station.plant, station.plant.CreateDefaultContext()
    p_WT, n_W, p_W_ee, p_W_ins = port_geometry(station.config)
    X = plant.EvalBodyPoseInWorld(pc, plant.GetBodyByName(names.SHAFT))
    np.testing.assert_allclose(X.translation(), p_W_ee, atol=1e-6)
    np.testing.assert_allclose(X.rotation().col(2), n_W, atol=1e-6)
    eta0 = station.config.instrument.eta0
    L = station.config.instrument.length_m
    np.testing.assert_allclose(p_W_ee + eta0 * L * n_W, p_WT, atol=1e-12)


def test_at_rest_ft_reads_the_weight_of_the_payload(station):
    context = settle(station, 1.0)
    m, p_WCm, X_WS, _ = payload(station)
    tau_W, f_W = reading_W(station, context)
    weight = np.array([0.0, 0.0, -m * G])
    # Within 0.1 % of the weight, in every component.
    np.testing.assert_allclose(f_W, weight, atol=1e-3 * m * G)
    r = p_WCm - X_WS.translation()
    np.testing.assert_allclose(tau_W, np.cross(r, weight), atol=1e-3 * m * G * np.linalg.norm(r))
    # And the port is unloaded: the shaft sits in the trocar centre.
    assert np.linalg.norm(station.GetOutputPort("port_force_W").Eval(context)) < 1e-3


def test_known_tip_force_gives_the_static_ft_wrench(station):
    F_tip = np.array([1.5, -0.8, 0.6])
    context = settle(station, 1.0, forces=np.concatenate([F_tip, np.zeros(3)]))
    m, p_WCm, X_WS, pc = payload(station)
    plant = station.plant
    p_W_ins = plant.CalcPointsPositions(pc, plant.GetFrameByName(names.INS), np.zeros(3),
                                        plant.world_frame()).ravel()
    # Statics of the tool: the sensor carries weight + tip force + whatever the
    # wall pushes at the port point (the true force, from the plant).
    f_port = station.GetOutputPort("port_force_W").Eval(context)
    p_WC = station.GetOutputPort("port_point_W").Eval(context)
    weight = np.array([0.0, 0.0, -m * G])
    o = X_WS.translation()
    f_expected = weight + F_tip + f_port
    tau_expected = (np.cross(p_WCm - o, weight) + np.cross(p_W_ins - o, F_tip)
                    + np.cross(p_WC - o, f_port))
    tau_W, f_W = reading_W(station, context)
    ext = F_tip + f_port
    np.testing.assert_allclose(f_W - weight, ext, rtol=0, atol=0.01 * np.linalg.norm(ext))
    np.testing.assert_allclose(tau_W, tau_expected, rtol=0,
                               atol=0.01 * np.linalg.norm(np.cross(p_W_ins - o, F_tip)))
    assert np.linalg.norm(f_W - f_expected) < 0.01 * np.linalg.norm(ext)


def test_trocar_displacement_gives_lateral_wall_force_K_d(station):
    K = station.config.environment.K_env[0]
    _, n_W, _, _ = port_geometry(station.config)
    u = np.cross(n_W, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    d = 0.004
    context = settle(station, 1.5, trocar=np.concatenate([d * u, np.zeros(3)]))
    f = station.GetOutputPort("port_force_W").Eval(context)
    # The shaft barely moves (stiff servo): the force is K d toward the trocar.
    assert abs(f @ u - K * d) < 0.02 * K * d
    # No seal friction configured: no force along the shaft's current axis.
    plant = station.plant
    X = plant.EvalBodyPoseInWorld(plant.GetMyContextFromRoot(context),
                                  plant.GetBodyByName(names.SHAFT))
    assert abs(f @ X.rotation().col(2)) < 1e-9
    np.testing.assert_allclose(station.GetOutputPort("trocar_position_W").Eval(context),
                               port_geometry(station.config)[0] + d * u, atol=0.025 * d)
    # The sensor feels it too: reading minus weight equals the port force.
    m, _, _, _ = payload(station)
    _, f_W = reading_W(station, context)
    np.testing.assert_allclose(f_W - [0, 0, -m * G], f, atol=0.02 * K * d)


def test_seal_friction_acts_only_along_the_shaft():
    config = StationConfig(environment=EnvironmentConfig(seal_damping=20.0))
    station = RcmStation(config)
    _, n_W, _, _ = port_geometry(config)
    # Move the trocar along the shaft at constant speed: the seal drags the
    # shaft along with c * v, and there is no lateral force.
    context = station.CreateDefaultContext()
    station.GetInputPort("robot_desired_state").FixValue(
        context, np.concatenate([station.q0, np.zeros(7)]))
    station.GetInputPort("external_force_W").FixValue(context, np.zeros(6))
    v = 0.01
    port = station.GetInputPort("trocar_desired_state")
    simulator = Simulator(station, context)
    for k in range(1, 301):  # the desired ramp, updated every plant step
        t = 0.001 * k
        port.FixValue(context, np.concatenate([v * t * n_W, v * n_W]))
        simulator.AdvanceTo(t)
    f = station.GetOutputPort("port_force_W").Eval(context)
    assert abs(f @ n_W - 20.0 * v) < 0.05 * 20.0 * v
    assert np.linalg.norm(f - (f @ n_W) * n_W) < 0.01


@pytest.mark.parametrize("robot", ["xarm7", "virtual_arm", "fr3"])
def test_other_robots_hold_the_shaft_in_the_port(robot):
    station = RcmStation(StationConfig(robot=robot))
    context = settle(station, 1.0)
    assert np.linalg.norm(station.GetOutputPort("port_force_W").Eval(context)) < 0.01
    x = station.GetOutputPort("robot_state").Eval(context)
    np.testing.assert_allclose(x[:7], station.q0, atol=1e-5)


@pytest.mark.parametrize("config, field", [
    (StationConfig(robot="ur5"), "robot"),
    (StationConfig(instrument=InstrumentConfig(length_m=0.0)), "instrument.length_m"),
    (StationConfig(instrument=InstrumentConfig(radius_m=-0.004)), "instrument.radius_m"),
    (StationConfig(instrument=InstrumentConfig(eta0=1.2)), "instrument.eta0"),
    (StationConfig(environment=EnvironmentConfig(K_env=[500.0, -1.0, 500.0])),
     "environment.K_env"),
    (StationConfig(environment=EnvironmentConfig(K_env=[0.0, 0.0, 0.0])), "environment.K_env"),
    (StationConfig(port=PortConfig(trocar_position_W=[3.0, 0.0, 0.3])), "port.trocar_position_W"),
    (StationConfig(plant=MultibodyPlantConfig(time_step=0.01, use_sampled_output_ports=False)),
     "plant.time_step"),
    (StationConfig(plant=MultibodyPlantConfig(time_step=0.001)), "plant.use_sampled_output_ports"),
    (StationConfig(plant=MultibodyPlantConfig(time_step=0.001, use_sampled_output_ports=False,
                                              discrete_contact_approximation="bogus")),
     "plant.discrete_contact_approximation"),
])
def test_bad_config_names_the_field(config, field):
    with pytest.raises(ValueError) as e:
        RcmStation(config)
    message = str(e.value)
    assert message.startswith(field)
    assert "allowed" in message


def test_drake_models_iiwa_is_optional_and_fails_clearly_offline():
    """robot_source: drake_models uses Drake's own iiwa14 where the network
    allows it; offline it fails at once with a message that says what to do."""
    try:
        station = RcmStation(StationConfig(robot_source="drake_models"))
    except RuntimeError as e:
        assert str(e).startswith("robot_source: drake_models")
        assert "robot_source: local" in str(e)
    else:  # a machine with the network: the same set-up, Drake's model
        assert station.plant.num_positions(station.handles.robot) == 7
        assert station.plant.HasFrameNamed(names.FLANGE, station.handles.robot)


def test_station_is_purely_discrete(station):
    """No continuous state: the simulator never integrates, it only steps the
    plant (and the servo is stateless)."""
    context = station.CreateDefaultContext()
    assert context.num_continuous_states() == 0
    assert context.num_discrete_state_groups() >= 1
