"""Drake's own simulated iiwa driver as a peer on the bus: what a new user would
run against the controller (Drake's examples/hardware_sim with an ``IiwaDriver``,
position only), to check the controller against a driver that is not ours.

The set-up's plant (robot, F/T sensor and IDM, instrument, trocar, the abdominal
wall; no breathing: the trocar is held at the port by a stiff C++
``PidController``) with pydrake.manipulation's ``BuildIiwaControl`` for the robot
(``IiwaDriver(control_mode="position_only")``: Drake's ``SimIiwaDriver``, an
``InverseDynamicsController`` on the iiwa with its own gains and a 5 ms status
whose ``joint_torque_measured`` / ``_external`` carry the servo's and the
external joint torques), plus the F/T reading (the weld's reaction, the
project's :class:`~rcm_drake.plant.ft_readout.FtSensor`) on the project's F/T
channel. Its statuses start at utime 0 (no utime = -1 start-up, no command
guard: Drake's simulation, not drake-iiwa-driver)."""
import numpy as np
from drake import lcmt_force_torque
from pydrake.manipulation import BuildIiwaControl, IiwaDriver
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import PidController
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmPublisherSystem
from pydrake.systems.primitives import ConstantVectorSource

from rcm_drake import MODELS_PACKAGE_XML
from rcm_drake.lcm.bus import as_bus
from rcm_drake.lcm.messages import FtSender
from rcm_drake.plant import names
from rcm_drake.plant.abdominal_wall import AbdominalWall
from rcm_drake.plant.ft_readout import FtSensor
from rcm_drake.plant.robots import add_robot, robot_model
from rcm_drake.plant.station import _add_instrument, add_surgical_setup
from rcm_drake.scenario import station_config

__all__ = ["DrakeIiwaPeer", "PEER_TROCAR_KP"]

#: The trocar's hold at the port (N/m; kd = 2 sqrt(kp m) for about 0.1 kg).
PEER_TROCAR_KP = 1e5


class DrakeIiwaPeer:
    """Drake's simulated iiwa driver on ``bus`` for ``scenario``'s set-up, its
    robot at ``q0`` (the controller's start pose). :meth:`step` pumps the bus
    (commands), advances one status period and so publishes the status and the
    F/T reading. ``plant``/``context`` give the true state."""

    def __init__(self, scenario, bus, q0):
        s = self.scenario = scenario
        self.bus = bus = as_bus(bus)
        ch = s.lcm.channels
        config = station_config(s)
        self.period = T = s.lcm.driver.status_period_s
        builder = DiagramBuilder()
        plant, _ = AddMultibodyPlant(config.plant, builder)
        handles = add_surgical_setup(plant, config)
        plant.Finalize()
        plant.SetDefaultPositions(handles.robot, np.asarray(q0, float))
        self.plant, self.handles = plant, handles
        # Drake's driver models the arm's joints only: its control plant is the arm
        # with the tool and the instrument welded on (their mass and inertia), no trocar.
        self.control_plant = control = MultibodyPlant(config.plant.time_step)
        arm = add_robot(control, robot_model(config.robot), "robot")
        (tool,) = _tool(control)
        control.WeldFrames(arm.flange, control.GetFrameByName(names.SENSOR_BODY, tool))
        _add_instrument(control, config.instrument, control.GetFrameByName(names.INSTRUMENT_MOUNT, tool))
        control.Finalize()
        self.driver_config = IiwaDriver(control_mode="position_only", lcm_status_period=T)
        BuildIiwaControl(builder, bus.lcm, plant, handles.robot, self.driver_config, control)
        # The trocar held at the port.
        nt = plant.num_positions(handles.trocar)
        kp = np.full(nt, PEER_TROCAR_KP)
        hold = builder.AddNamedSystem("trocar_hold", PidController(kp, np.zeros(nt), 2 * np.sqrt(kp * 0.1)))
        zero = builder.AddNamedSystem("trocar_at_port", ConstantVectorSource(np.zeros(2 * nt)))
        builder.Connect(plant.get_state_output_port(handles.trocar), hold.get_input_port_estimated_state())
        builder.Connect(zero.get_output_port(), hold.get_input_port_desired_state())
        builder.Connect(hold.get_output_port_control(), plant.get_actuation_input_port(handles.trocar))
        wall = builder.AddNamedSystem("abdominal_wall", AbdominalWall(plant, config.environment))
        builder.Connect(plant.get_state_output_port(), wall.plant_state_input)
        builder.Connect(wall.spatial_forces_output, plant.get_applied_spatial_force_input_port())
        no_force = builder.AddNamedSystem("no_scripted_force", ConstantVectorSource(np.zeros(6)))
        builder.Connect(no_force.get_output_port(), wall.external_force_input)
        self.wall = wall
        ft = builder.AddNamedSystem("ft_sensor", FtSensor(plant))
        builder.Connect(plant.get_reaction_forces_output_port(), ft.reaction_forces_input)
        ft_tx = builder.AddNamedSystem("ft_sender", FtSender(0.0))
        builder.Connect(ft.wrench_output, ft_tx.ft_input)
        pub = builder.AddNamedSystem("ft_publisher", LcmPublisherSystem.Make(
            ch.ft, lcmt_force_torque, bus.lcm, publish_period=T))
        builder.Connect(ft_tx.message_output, pub.get_input_port())
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.simulator.set_target_realtime_rate(0.0)
        self.context = self.simulator.get_mutable_context()
        self.plant_context = plant.GetMyContextFromRoot(self.context)
        self.k = 0
        self.simulator.Initialize()  # publishes the status and F/T of t = 0

    @property
    def t(self) -> float:
        return self.context.get_time()

    def step(self) -> float:
        """Deliver the commands received, advance one status period (publishing)."""
        self.bus.pump()
        self.k += 1
        self.simulator.AdvanceTo(self.k * self.period)
        return self.t

    def port_force_W(self) -> np.ndarray:
        return self.wall.port_force_output.Eval(self.wall.GetMyContextFromRoot(self.context))


def _tool(plant: MultibodyPlant):
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(MODELS_PACKAGE_XML))
    return parser.AddModelsFromUrl("package://rcm_drake_models/tool/ft_idm.sdf")
