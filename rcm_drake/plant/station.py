"""The surgical-robot plant: robot, F/T sensor, IDM, instrument and a moving,
compliant trocar, with a position servo, as one Drake Diagram.

Physics (all Drake's MultibodyPlant, discrete, 1 ms by default):

* the robot (a built-in one, a row of ``models/robots.yaml``, or a scenario's
  own model file: :mod:`rcm_drake.plant.robots`) is welded to the world at the
  origin by its base link; the tool (``ft_idm`` model: F/T sensor + IDM) is welded to its
  ``flange``; the instrument shaft (model ``instrument``, built here from the
  config because its length is a scenario parameter) is welded to the IDM's
  ``instrument_mount``. The weld ``ft_sensor_joint`` between sensor and IDM is
  the measuring joint: its reaction force is the F/T reading.
* the trocar (model ``trocar``) sits on three prismatic joints along the axes
  of a world-aligned port frame P placed at the shaft point at eta0 at t = 0;
  the patient's breathing is imposed by servoing those joints to a desired
  trajectory (input ``trocar_desired_state``).
* the abdominal wall (:class:`rcm_drake.plant.abdominal_wall.AbdominalWall`) couples
  trocar and shaft with a lateral spring-damper on the plant's
  applied-spatial-force port.
* tissue (scenario key ``tissue``, :mod:`rcm_drake.plant.tissue`): compliant
  hydroelastic blocks, fixed or carried by the trocar, and a collision sphere at the
  tip; the true tip force (``tip_force_W``) is the scripted one plus Drake's contact
  force on the shaft.
* robot and trocar are servoed by computed torque from Drake's C++
  ``InverseDynamics`` (gravity and Coriolis compensation, including the
  payload, plus a stiff, critically damped PD on every joint) on a control
  plant identical to the simulated one minus the wall and the robot's joint
  friction; all stateless C++. The robot's servo (``servo``) may differ from
  the nominal one: its gains, a transport delay of the desired state (C++
  ``DiscreteTimeDelay``) and joint friction the servo does not know (viscous:
  Drake joint damping, implicit in the discrete step; Coulomb: a saturated
  velocity ramp on the plant's applied generalized force, C++ ``MatrixGain``
  and ``Saturation``). The trocar's servo keeps the nominal gains.

See ``docs/conventions.md`` for the names and sign conventions.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.yaml import yaml_dump_typed
from pydrake.geometry import CollisionFilterDeclaration, Cylinder, GeometrySet, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    ModelInstanceIndex,
    SpatialInertia,
)
from pydrake.solvers import Solve
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    ConstantVectorSource,
    DiscreteTimeDelay,
    MatrixGain,
    Multiplexer,
    Saturation,
)

from rcm_drake import MODELS_PACKAGE_XML
from rcm_drake.core.checks import (
    ScenarioError,
    bad,
    boolean,
    in_range,
    nonneg,
    one_of,
    positive,
    vec3,
    whole_multiple,
)
from rcm_drake.plant import names
from rcm_drake.plant.abdominal_wall import (
    AbdominalWall,
    EnvironmentConfig,
    validate_environment_config,
)
from rcm_drake.plant.ft_readout import FtSensor
from rcm_drake.plant.robots import (
    ROBOTS,
    RobotFile,
    add_robot,
    robot_label,
    robot_model,
    validate_robot,
)
from rcm_drake.plant.tissue import (
    TipContactConfig,
    TipContactForce,
    TissueConfig,
    add_tip_geometry,
    add_tissue,
    filter_tissue_pairs,
    validate_tip_contact_config,
    validate_tissue_list,
)


@dataclass
class InstrumentConfig:
    """The rigid instrument shaft (scenario key ``instrument``); ``ee`` at its
    proximal end, ``ins`` at the wrist centre at its distal end. ``eta0``: the
    nominal RCM position along it (0 at ee, 1 at ins), where the trocar
    starts."""

    length_m: float = 0.40
    radius_m: float = 0.004
    mass_kg: float = 0.15
    eta0: float = 0.25


@dataclass
class ServoConfig:
    """The robot's joint position servo (scenario key ``servo``): computed torque
    ``tau = ID(q, v, a)``, ``a = kp (q_d - q) + kd (v_d - v)`` per joint (gains in
    acceleration units), with the desired state ``[q_d; v_d]`` delayed by
    ``delay_s`` (0 or whole plant steps; a scenario asks for whole control
    periods), and joint friction the servo does not know: ``viscous_friction``
    (N m s/rad, Drake joint damping added to the model's own, every robot joint)
    and ``coulomb_friction`` (N m, every robot joint), regularised as
    ``-coulomb_friction sat(v / coulomb_velocity_rad_s)`` (explicit: the ramp's
    slope must stay below half a joint's inertia per plant step)."""

    kp: float = 1.0e5  # 1/s^2  (omega_n = 316 rad/s)
    kd: float = 632.0  # 1/s    (critically damped: 2 sqrt(kp))
    delay_s: float = 0.0
    viscous_friction: float = 0.0
    coulomb_friction: float = 0.0
    coulomb_velocity_rad_s: float = 0.1


#: The trocar's servo (the patient's imposed motion, not the robot's servo): the
#: nominal gains, whatever ``servo`` says.
TROCAR_SERVO_KP, TROCAR_SERVO_KD = ServoConfig.kp, ServoConfig.kd
#: The longest servo delay (s).
MAX_SERVO_DELAY_S = 0.1
#: The Coulomb ramp's largest slope per joint, in units of the joint's inertia
#: (its mass-matrix diagonal at the start pose) per plant step: stable explicitly.
MAX_COULOMB_RAMP = 0.5


@dataclass
class PortConfig:
    """Trocar centre at t = 0 and insertion direction (ee -> ins), world frame
    (scenario key ``port``); empty: the built-in robot's default (its row of
    models/robots.yaml). A robot from a file has no default trocar position;
    its insertion direction defaults to :data:`DEFAULT_INSERTION_DIRECTION_W`."""

    trocar_position_W: list[float] = field(default_factory=list)
    insertion_direction_W: list[float] = field(default_factory=list)


#: The insertion direction of a robot from a file when ``port`` leaves it empty:
#: mostly down, tilted 8.5 degrees towards +x (the built-in robots' too).
DEFAULT_INSERTION_DIRECTION_W = (0.15, 0.0, -1.0)


def default_plant_config() -> MultibodyPlantConfig:
    """Drake's MultibodyPlantConfig with the station's one departure from
    Drake's defaults: UNSAMPLED output ports. The F/T reading (weld reaction)
    and the accelerations at time t then belong to the step that starts at t,
    with the current state and inputs, so they are consistent with the robot
    state the controller reads (and valid at t = 0); sampled ports would
    report the previous step, and zeros before the first one."""
    return MultibodyPlantConfig(time_step=0.001, use_sampled_output_ports=False)


#: MultibodyPlantConfig values Drake accepts (checked here so a scenario fails
#: when it is loaded, not when the plant is built).
CONTACT_MODELS = ("point", "hydroelastic", "hydroelastic_with_fallback")
DISCRETE_CONTACT_APPROXIMATIONS = ("", "tamsi", "sap", "similar", "lagged")
CONTACT_SURFACE_REPRESENTATIONS = ("triangle", "polygon")
#: The plant's largest time step (s): the explicit servo PD (omega_n = 316
#: rad/s) needs omega_n h well below 2.
MAX_PLANT_TIME_STEP = 0.005


def validate_plant_config(config: MultibodyPlantConfig, where: str = "plant") -> None:
    """The fields of Drake's MultibodyPlantConfig the station relies on: a
    discrete plant (the diagram has no continuous state) with a time step in
    (0, 5 ms], unsampled output ports, and contact settings Drake knows."""
    in_range(f"{where}.time_step", config.time_step, 0.0, MAX_PLANT_TIME_STEP, "s", open_lo=True)
    if config.use_sampled_output_ports is not False:
        bad(f"{where}.use_sampled_output_ports", config.use_sampled_output_ports,
            "false (the controller reads the F/T reading and the accelerations of the step "
            "that starts at the robot state it reads)")
    positive(f"{where}.penetration_allowance", config.penetration_allowance)
    positive(f"{where}.stiction_tolerance", config.stiction_tolerance)
    one_of(f"{where}.contact_model", config.contact_model, CONTACT_MODELS)
    one_of(f"{where}.discrete_contact_approximation", config.discrete_contact_approximation,
           DISCRETE_CONTACT_APPROXIMATIONS)
    nonneg(f"{where}.sap_near_rigid_threshold", config.sap_near_rigid_threshold)
    one_of(f"{where}.contact_surface_representation", config.contact_surface_representation,
           CONTACT_SURFACE_REPRESENTATIONS)
    boolean(f"{where}.adjacent_bodies_collision_filters", config.adjacent_bodies_collision_filters)


@dataclass
class StationConfig:
    """The surgical set-up. A scenario extends it: its keys ``robot``,
    ``robot_source``, ``plant``, ``instrument``, ``environment``, ``servo``,
    ``port``, ``tissue`` and ``tip_contact`` are these fields."""

    #: A built-in robot's name (models/robots.yaml) or a serial arm from a model
    #: file (:class:`~rcm_drake.plant.robots.RobotFile`).
    robot: str | RobotFile = "iiwa14"
    #: "local" (the project's offline model) or "drake_models" (Drake's own
    #: model of a built-in robot whose row names one, iiwa14; Drake downloads
    #: it, so it needs the network).
    robot_source: str = "local"
    #: Drake's own plant config (time step, contact); see default_plant_config.
    plant: MultibodyPlantConfig = field(default_factory=default_plant_config)
    instrument: InstrumentConfig = field(default_factory=InstrumentConfig)
    environment: EnvironmentConfig = field(default_factory=EnvironmentConfig)
    servo: ServoConfig = field(default_factory=ServoConfig)
    port: PortConfig = field(default_factory=PortConfig)
    #: Compliant tissue blocks the tip can touch (rcm_drake.plant.tissue).
    tissue: list[TissueConfig] = field(default_factory=list)
    #: The tip's collision sphere, registered when there is tissue.
    tip_contact: TipContactConfig = field(default_factory=TipContactConfig)

    def __eq__(self, other):
        """Every field equal, compared in YAML form: Drake's bound configs (plant)
        compare by identity."""
        return type(other) is type(self) and yaml_dump_typed(self) == yaml_dump_typed(other)


ROBOT_SOURCES = ("local", "drake_models")


def validate_servo_config(config: ServoConfig, time_step: float, where: str = "servo") -> None:
    """The servo's own fields (``time_step``: the plant's, s); a scenario also asks
    ``delay_s`` to be whole control periods (validate_scenario)."""
    for name in ("kp", "kd", "coulomb_velocity_rad_s"):
        positive(f"{where}.{name}", getattr(config, name))
    in_range(f"{where}.delay_s", config.delay_s, 0.0, MAX_SERVO_DELAY_S, "s")
    whole_multiple(f"{where}.delay_s", config.delay_s, time_step, "plant.time_step", allow_zero=True)
    nonneg(f"{where}.viscous_friction", config.viscous_friction)
    nonneg(f"{where}.coulomb_friction", config.coulomb_friction)


def validate_station_config(config: StationConfig, where: str = "") -> None:
    """Raise one ScenarioError naming the field (``where`` + dotted name: the
    scenario's keys for ``where=""``) and what is allowed."""
    w = f"{where}." if where else ""
    validate_robot(config.robot, f"{w}robot")
    one_of(f"{w}robot_source", config.robot_source, ROBOT_SOURCES)
    if config.robot_source == "drake_models" and not (
            isinstance(config.robot, str) and ROBOTS[config.robot].drake_models_url):
        bad(f"{w}robot_source", config.robot_source, "drake_models only with robot: "
            + " | ".join(n for n, row in ROBOTS.items() if row.drake_models_url))
    validate_plant_config(config.plant, f"{w}plant")
    ins = config.instrument
    for name in ("length_m", "radius_m", "mass_kg"):
        positive(f"{w}instrument.{name}", getattr(ins, name))
    in_range(f"{w}instrument.eta0", ins.eta0, 0.0, 1.0, open_lo=True, open_hi=True)
    validate_environment_config(config.environment, f"{w}environment")
    validate_servo_config(config.servo, config.plant.time_step, f"{w}servo")
    vec3(f"{w}port.trocar_position_W", config.port.trocar_position_W, allow_empty=True)
    vec3(f"{w}port.insertion_direction_W", config.port.insertion_direction_W, nonzero=True,
         allow_empty=True)
    validate_tissue_list(config.tissue, f"{w}tissue")
    validate_tip_contact_config(config.tip_contact, f"{w}tip_contact")
    if config.tissue and config.plant.contact_model == "point":
        bad(f"{w}plant.contact_model", config.plant.contact_model,
            "hydroelastic | hydroelastic_with_fallback (the tissue is hydroelastic)")
    if not isinstance(config.robot, str) and not config.port.trocar_position_W:
        bad(f"{w}port.trocar_position_W", config.port.trocar_position_W,
            "3 finite numbers (m, world): a robot from a file has no default port; a point "
            "in its reach")


@dataclass
class SetupHandles:
    """Model instances and the port placement of one surgical set-up."""

    robot: ModelInstanceIndex
    tool: ModelInstanceIndex
    instrument: ModelInstanceIndex
    trocar: ModelInstanceIndex
    X_WP: RigidTransform  # port frame (world-aligned) at the trocar centre
    p_W_tip0: np.ndarray  # tip (ins) at t = 0
    p_W_ee0: np.ndarray  # shaft's proximal end at t = 0
    tissue: list = field(default_factory=list)  # the tissue blocks' bodies


def port_geometry(config: StationConfig):
    """(p_W_trocar, n_W, p_W_ee, p_W_ins) at t = 0: the shaft passes through
    the trocar centre at eta0 along the insertion direction."""
    port = config.port
    if isinstance(config.robot, str):
        row = ROBOTS[config.robot]
        p_WT = np.array(port.trocar_position_W or row.trocar_position_W, float)
        n_W = np.array(port.insertion_direction_W or row.insertion_direction_W, float)
    else:  # validate_station_config asks for port.trocar_position_W
        p_WT = np.array(port.trocar_position_W, float)
        n_W = np.array(port.insertion_direction_W or DEFAULT_INSERTION_DIRECTION_W, float)
    n_W /= np.linalg.norm(n_W)
    L, eta0 = config.instrument.length_m, config.instrument.eta0
    p_W_ee = p_WT - eta0 * L * n_W
    p_W_ins = p_WT + (1.0 - eta0) * L * n_W
    return p_WT, n_W, p_W_ee, p_W_ins


def _make_parser(plant: MultibodyPlant) -> Parser:
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(MODELS_PACKAGE_XML))
    return parser


def _add_instrument(plant: MultibodyPlant, config: InstrumentConfig, mount_frame):
    """The shaft as a uniform solid cylinder: body frame at ``ee``, z distal."""
    instance = plant.AddModelInstance(names.INSTRUMENT)
    L, r, m = config.length_m, config.radius_m, config.mass_kg
    # Uniform solid cylinder about its proximal end, axis along z.
    M_BBo = SpatialInertia.SolidCylinderWithMassAboutEnd(m, r, L, [0.0, 0.0, 1.0])
    shaft = plant.AddRigidBody(names.SHAFT, instance, M_BBo)
    plant.AddFrame(FixedOffsetFrame(names.EE, shaft.body_frame(), RigidTransform()))
    plant.AddFrame(FixedOffsetFrame(names.INS, shaft.body_frame(), RigidTransform([0, 0, L])))
    plant.WeldFrames(mount_frame, shaft.body_frame(), RigidTransform())
    if plant.geometry_source_is_registered():
        plant.RegisterVisualGeometry(
            shaft, RigidTransform([0, 0, L / 2]), Cylinder(r, L), "shaft_visual",
            np.array([0.75, 0.75, 0.78, 1.0]))
        plant.RegisterVisualGeometry(
            shaft, RigidTransform([0, 0, L]), Sphere(1.6 * r), "wrist_visual",
            np.array([0.2, 0.2, 0.25, 1.0]))
    return instance


def add_surgical_setup(plant: MultibodyPlant, config: StationConfig) -> SetupHandles:
    """Add robot, tool, instrument and trocar to ``plant`` (not finalized).
    ``config`` is taken as checked (RcmStation and the scenario loader check it)."""
    model = robot_model(config.robot)
    if config.robot_source == "drake_models":
        try:
            chain = add_robot(plant, model, "robot", url=ROBOTS[config.robot].drake_models_url)
        except RuntimeError as e:
            raise RuntimeError(
                "robot_source: drake_models needs Drake's downloadable model "
                "collection, which failed to load (no network?); use "
                f"robot_source: local. Drake said: {e}") from None
    else:
        chain = add_robot(plant, model, "robot")
    robot, flange = chain.instance, chain.flange
    parser = _make_parser(plant)
    (tool,) = parser.AddModelsFromUrl("package://rcm_drake_models/tool/ft_idm.sdf")
    plant.WeldFrames(flange, plant.GetFrameByName(names.SENSOR_BODY, tool), RigidTransform())
    instrument = _add_instrument(
        plant, config.instrument, plant.GetFrameByName(names.INSTRUMENT_MOUNT, tool))
    (trocar,) = parser.AddModelsFromUrl("package://rcm_drake_models/trocar/trocar.sdf")
    p_WT, n_W, p_W_ee, p_W_ins = port_geometry(config)
    X_WP = RigidTransform(p_WT)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(names.PORT_BASE, trocar), X_WP)
    tissue = add_tissue(plant, config.tissue, p_WT, p_W_ins, plant.GetBodyByName(names.TROCAR, trocar))
    if config.tissue:
        add_tip_geometry(plant, plant.GetBodyByName(names.SHAFT, instrument), config.instrument.length_m,
                         config.tip_contact)
    return SetupHandles(robot=robot, tool=tool, instrument=instrument, trocar=trocar,
                        X_WP=X_WP, p_W_tip0=p_W_ins, p_W_ee0=p_W_ee, tissue=tissue)


def make_control_plant(config: StationConfig):
    """A finalized plant with the whole set-up and no geometry, for the
    servo and the controller blocks' kinematics. Returns (plant, handles)."""
    plant = MultibodyPlant(config.plant.time_step)
    handles = add_surgical_setup(plant, config)
    plant.Finalize()
    return plant, handles


#: Further solves of the start pose, each from where the last one stopped.
MAX_START_POSE_RESTARTS = 2


def solve_start_pose(plant: MultibodyPlant, handles: SetupHandles,
                     config: StationConfig) -> np.ndarray:
    """Robot joint angles q0 that put ``ee`` and ``ins`` on the port line
    (so the shaft passes through the trocar centre at eta0), closest to the
    robot's nominal pose, within its joint limits (Drake's InverseKinematics)."""
    ik = InverseKinematics(plant)
    shaft = plant.GetBodyByName(names.SHAFT, handles.instrument).body_frame()
    tol = 1e-7
    for p_B, p_W in (([0, 0, 0], handles.p_W_ee0),
                     ([0, 0, config.instrument.length_m], handles.p_W_tip0)):
        ik.AddPositionConstraint(shaft, p_B, plant.world_frame(),
                                 p_W - tol, p_W + tol)
    q = ik.q()
    q_nom_full = plant.GetPositions(plant.CreateDefaultContext()).copy()
    plant.SetPositionsInArray(handles.robot, np.array(robot_model(config.robot).q_nominal),
                             q_nom_full)
    # The trocar stays at its zero position.
    for name in names.TROCAR_JOINTS:
        j = plant.GetJointByName(name, handles.trocar)
        ik.prog().AddBoundingBoxConstraint(0.0, 0.0, q[j.position_start()])
    ik.prog().AddQuadraticErrorCost(np.eye(len(q)), q_nom_full, q)
    ik.prog().SetInitialGuess(q, q_nom_full)
    result = Solve(ik.prog())
    for _ in range(MAX_START_POSE_RESTARTS):
        if result.is_success():
            break
        # SNOPT can stop a hair short of the tight position bounds ("cannot be
        # improved"); solved again from where it stopped, it gets there.
        ik.prog().SetInitialGuess(q, result.GetSolution(q))
        result = Solve(ik.prog())
    q_full = result.GetSolution(q)
    q0 = plant.GetPositionsFromArray(handles.robot, q_full)
    # Check the residual ourselves: a solver "success" is not enough.
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, handles.robot, q0)
    X_WS = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(names.SHAFT, handles.instrument))
    err = max(np.linalg.norm(X_WS.translation() - handles.p_W_ee0),
              np.linalg.norm(X_WS.multiply([0, 0, config.instrument.length_m])
                             - handles.p_W_tip0))
    if not result.is_success() or err > 1e-5:
        raise ScenarioError(
            f"port.trocar_position_W / port.insertion_direction_W: robot "
            f"{robot_label(config.robot)} "
            f"cannot place the shaft through the trocar at "
            f"{np.round(port_geometry(config)[0], 3).tolist()} (residual "
            f"{err * 1e3:.2f} mm); allowed: a port within the robot's reach")
    return q0


class RcmStation(Diagram):
    """The plant with its servo, F/T sensor and abdominal wall.

    Input ports: ``robot_desired_state`` ([q; v], 2*7; the servo gets it
    ``servo.delay_s`` late), ``trocar_desired_state``
    (6: displacement of the trocar from its start, in the world-aligned port
    frame, and its rate), ``external_force_W`` (6: scripted force at the tip
    ``ins``; scripted force at the port point), world frame.

    Output ports: ``ft_wrench_S`` (6, [torque; force], the wrench the tool
    exerts on the sensor, about and in the sensor frame S: at rest it reads the
    payload's weight), ``robot_state``, ``robot_acceleration`` (vdot of the
    robot from the last step), ``port_force_W`` (true force on the shaft at the
    port point: wall plus scripted), ``tip_force_W`` (true force on the tip:
    scripted plus the shaft's contact forces, from Drake's contact results), ``trocar_position_W``,
    ``port_point_W``, ``plant_state``, ``body_poses``, ``query_object``.

    Attributes: ``plant``, ``scene_graph``, ``control_plant``, ``handles``,
    ``control_handles``, ``q0``, ``config``, ``servo_delay_steps`` (the servo's
    delay in plant steps). :meth:`set_instrument_inserted` takes the instrument
    out of the port in a context (no wall force).
    """

    def __init__(self, config: StationConfig | None = None):
        Diagram.__init__(self)
        config = config or StationConfig()
        validate_station_config(config)
        self.config = config
        builder = DiagramBuilder()
        # Drake's plant config as given (unsampled output ports: see
        # default_plant_config).
        plant, scene_graph = AddMultibodyPlant(config.plant, builder)
        plant.set_name("plant")
        handles = add_surgical_setup(plant, config)
        if config.servo.viscous_friction > 0:
            # Joint friction the servo does not know: damping on the simulated
            # plant's robot joints only (the control plant has none added).
            for j in plant.GetJointIndices(handles.robot):
                joint = plant.get_joint(j)
                if joint.num_velocities() == 1:
                    joint.set_default_damping(joint.default_damping() + config.servo.viscous_friction)
        plant.Finalize()
        self.plant, self.scene_graph, self.handles = plant, scene_graph, handles
        # The set-up's own parts never touch (the arm's links keep clear; tool
        # and trocar have no collision geometry): filter the robot's pairs so
        # no step pays for their queries (the tip sphere is the instrument's: it
        # never meets the arm). Contact with anything a user adds stays on; the
        # tissue blocks do not collide with each other.
        bodies = [plant.get_body(b) for instance in (handles.robot, handles.tool,
                                                     handles.instrument)
                  for b in plant.GetBodyIndices(instance)]
        geometries = [g for body in bodies for g in plant.GetCollisionGeometriesForBody(body)]
        scene_graph.collision_filter_manager().Apply(
            CollisionFilterDeclaration().ExcludeWithin(GeometrySet(geometries)))
        filter_tissue_pairs(plant, scene_graph, handles.tissue)

        control_plant, control_handles = make_control_plant(config)
        self.control_plant, self.control_handles = control_plant, control_handles
        _check_same_ordering(plant, control_plant)

        self.q0 = solve_start_pose(control_plant, control_handles, config)
        plant.SetDefaultPositions(handles.robot, self.q0)
        control_plant.SetDefaultPositions(control_handles.robot, self.q0)

        # Servo: computed torque on the control plant for every joint,
        # tau = ID(q, v, a) with a = kp (q_d - q) + kd (v_d - v). Built from
        # stateless C++ systems: InverseDynamicsController's PID keeps an
        # integral state even with ki = 0, and any continuous state makes the
        # simulator integrate (RK3) on every step.
        nq, nv = plant.num_positions(), plant.num_velocities()
        if nq != nv:
            raise RuntimeError("the servo expects nq == nv (revolute and prismatic joints)")
        B = plant.MakeActuationMatrix()
        if B.shape[0] != B.shape[1]:
            raise RuntimeError("every joint must be actuated (robot and trocar)")
        nr = plant.num_positions(handles.robot)
        nt = plant.num_positions(handles.trocar)
        # S: [robot [q; v] (2 nr); trocar [q; v] (2 nt)] -> [q; v] in the plant's order.
        S = np.zeros((2 * nq, 2 * (nr + nt)))
        for instance, n, offset in ((handles.robot, nr, 0), (handles.trocar, nt, 2 * nr)):
            for k in range(n):
                e = np.zeros(n)
                e[k] = 1.0
                col_q = np.zeros(nq)
                plant.SetPositionsInArray(instance, e, col_q)
                S[:nq, offset + k] = col_q
                col_v = np.zeros(nv)
                plant.SetVelocitiesInArray(instance, e, col_v)
                S[nq:, offset + n + k] = col_v
        servo = config.servo
        # Per joint in the plant's order: the robot's gains from ``servo``, the trocar's nominal.
        robot_v = plant.GetVelocitiesFromArray(handles.robot, np.arange(nv, dtype=float)).astype(int)
        is_robot = np.zeros(nv, dtype=bool)
        is_robot[robot_v] = True
        kp = np.where(is_robot, servo.kp, TROCAR_SERVO_KP)
        kd = np.where(is_robot, servo.kd, TROCAR_SERVO_KD)
        G = np.hstack([np.diag(kp), np.diag(kd)])
        mux = builder.AddNamedSystem("desired_state_mux", Multiplexer([2 * nr, 2 * nt]))
        pd_desired = builder.AddNamedSystem("servo_pd_desired", MatrixGain(G @ S))
        pd_measured = builder.AddNamedSystem("servo_pd_measured", MatrixGain(-G))
        pd = builder.AddNamedSystem("servo_pd", Adder(2, nv))
        inverse_dynamics = builder.AddNamedSystem("servo_inverse_dynamics", InverseDynamics(
            control_plant, InverseDynamics.InverseDynamicsMode.kInverseDynamics))
        to_actuation = builder.AddNamedSystem("to_actuation", MatrixGain(B.T))
        builder.Connect(mux.get_output_port(), pd_desired.get_input_port())
        builder.Connect(plant.get_state_output_port(), pd_measured.get_input_port())
        builder.Connect(pd_desired.get_output_port(), pd.get_input_port(0))
        builder.Connect(pd_measured.get_output_port(), pd.get_input_port(1))
        builder.Connect(pd.get_output_port(), inverse_dynamics.get_input_port_desired_acceleration())
        builder.Connect(plant.get_state_output_port(),
                        inverse_dynamics.get_input_port_estimated_state())
        builder.Connect(inverse_dynamics.get_output_port_generalized_force(),
                        to_actuation.get_input_port())
        builder.Connect(to_actuation.get_output_port(), plant.get_actuation_input_port())
        self.servo_delay_steps = whole_multiple("servo.delay_s", servo.delay_s, config.plant.time_step,
                                                "plant.time_step", allow_zero=True)
        if self.servo_delay_steps:
            # The robot's desired state reaches the servo delay_s late: Drake's
            # DiscreteTimeDelay at the plant's step, updated with the plant, so the
            # servo's step at t uses the desired state the direct path gives at
            # t - delay_s (its output is the sample of one update ago delayed by
            # delay_time_steps more: D - 1 for D steps), on the offset from
            # [q0; 0] (its buffer starts at zero: at rest at q0).
            x0 = np.concatenate([self.q0, np.zeros(nr)])
            offset = builder.AddNamedSystem("robot_command_minus_start", ConstantVectorSource(-x0))
            shifted = builder.AddNamedSystem("robot_command_offset", Adder(2, 2 * nr))
            delay = builder.AddNamedSystem("robot_command_delay", DiscreteTimeDelay(
                config.plant.time_step, self.servo_delay_steps - 1, 2 * nr))
            start = builder.AddNamedSystem("robot_command_start", ConstantVectorSource(x0))
            restored = builder.AddNamedSystem("robot_command_delayed", Adder(2, 2 * nr))
            builder.Connect(offset.get_output_port(), shifted.get_input_port(1))
            builder.Connect(shifted.get_output_port(), delay.get_input_port())
            builder.Connect(delay.get_output_port(), restored.get_input_port(0))
            builder.Connect(start.get_output_port(), restored.get_input_port(1))
            builder.Connect(restored.get_output_port(), mux.get_input_port(0))
            builder.ExportInput(shifted.get_input_port(0), "robot_desired_state")
        else:
            builder.ExportInput(mux.get_input_port(0), "robot_desired_state")
        builder.ExportInput(mux.get_input_port(1), "trocar_desired_state")
        if servo.coulomb_friction > 0:
            # Coulomb friction on the robot's joints, -tau_c sat(v / v_s): a
            # stateless C++ ramp (MatrixGain) and Saturation on the plant's applied
            # generalized force (Drake's plant has no Coulomb joint friction).
            # Explicit, so the ramp's slope is bounded by the joints' inertia.
            tau_c, v_s = servo.coulomb_friction, servo.coulomb_velocity_rad_s
            M = control_plant.CalcMassMatrix(control_plant.CreateDefaultContext())
            m_min = float(np.min(np.diag(M)[robot_v]))
            v_min = config.plant.time_step * tau_c / (MAX_COULOMB_RAMP * m_min)
            if v_s < v_min:
                bad("servo.coulomb_velocity_rad_s", v_s,
                    f"at least {v_min:.3g} rad/s with coulomb_friction {tau_c:g} N m at "
                    f"plant.time_step {config.plant.time_step:g} s (the smallest joint inertia "
                    f"at the start pose is {m_min:.3g} kg m^2; a steeper explicit ramp is unstable)")
            W = np.zeros((nv, 2 * nq))
            W[robot_v, nq + robot_v] = -tau_c / v_s
            ramp = builder.AddNamedSystem("coulomb_ramp", MatrixGain(W))
            limit = np.where(is_robot, tau_c, 0.0)
            clip = builder.AddNamedSystem("coulomb_friction", Saturation(-limit, limit))
            builder.Connect(plant.get_state_output_port(), ramp.get_input_port())
            builder.Connect(ramp.get_output_port(), clip.get_input_port())
            builder.Connect(clip.get_output_port(), plant.get_applied_generalized_force_input_port())

        # Abdominal wall and scripted forces on the shaft.
        env = config.environment
        wall = builder.AddNamedSystem("abdominal_wall", AbdominalWall(plant, env))
        builder.Connect(plant.get_state_output_port(), wall.plant_state_input)
        builder.Connect(wall.spatial_forces_output,
                        plant.get_applied_spatial_force_input_port())
        builder.ExportInput(wall.external_force_input, "external_force_W")
        builder.ExportOutput(wall.port_force_output, "port_force_W")
        # The true tip force: the scripted one plus the shaft's contact forces
        # (the tip sphere on tissue), from Drake's contact results.
        tip = builder.AddNamedSystem("tip_contact_force", TipContactForce(plant))
        builder.Connect(plant.get_contact_results_output_port(), tip.contact_results_input)
        builder.Connect(wall.tip_force_output, tip.scripted_tip_force_input)
        builder.ExportOutput(tip.tip_force_output, "tip_force_W")
        builder.ExportOutput(wall.trocar_position_output, "trocar_position_W")
        builder.ExportOutput(wall.port_point_output, "port_point_W")
        builder.ExportOutput(wall.K_env_output, "K_env_W")

        # F/T sensor from the weld's reaction force.
        ft = builder.AddNamedSystem("ft_sensor", FtSensor(plant))
        builder.Connect(plant.get_reaction_forces_output_port(), ft.reaction_forces_input)
        builder.ExportOutput(ft.wrench_output, "ft_wrench_S")

        builder.ExportOutput(plant.get_state_output_port(handles.robot), "robot_state")
        builder.ExportOutput(
            plant.get_generalized_acceleration_output_port(handles.robot),
            "robot_acceleration")
        builder.ExportOutput(plant.get_state_output_port(), "plant_state")
        builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
        builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
        builder.BuildInto(self)
        self.set_name("rcm_station")
        self._wall = wall
        self._command_delay = delay if self.servo_delay_steps else None
        self._x0 = np.concatenate([self.q0, np.zeros(nr)])

    def hold_robot_command(self, context, robot_desired_state) -> None:
        """In ``context`` (a context of the station itself): the servo's delayed
        command history set to ``robot_desired_state`` ([q; v]), as if it had been
        commanded for longer than ``servo.delay_s`` (e.g. for a static pose); with no
        delay, nothing to do (the servo reads the input directly)."""
        if self._command_delay is None:
            return
        delay_context = self.GetMutableSubsystemContext(self._command_delay, context)
        size = delay_context.get_discrete_state_vector().size()
        offset = np.asarray(robot_desired_state, float) - self._x0
        delay_context.SetDiscreteState(np.tile(offset, size // len(offset)))

    def set_instrument_inserted(self, context, inserted: bool) -> None:
        """In ``context`` (a context of the station itself, e.g. its Simulator's:
        the station may be part of a built diagram too): the instrument in the port
        (True, the default) or not yet inserted (False: the abdominal wall exerts no
        force on the shaft or the trocar)."""
        wall_context = self.GetMutableSubsystemContext(self._wall, context)
        wall_context.get_mutable_numeric_parameter(self._wall.inserted_parameter).SetAtIndex(
            0, 1.0 if inserted else 0.0)


def _check_same_ordering(a: MultibodyPlant, b: MultibodyPlant) -> None:
    """The servo's control plant must order states like the simulated one."""
    ja = [(a.get_joint(i).name(), a.get_joint(i).position_start())
          for i in a.GetJointIndices()]
    jb = [(b.get_joint(i).name(), b.get_joint(i).position_start())
          for i in b.GetJointIndices()]
    if ja != jb:
        raise RuntimeError("control plant and simulated plant order joints differently")
