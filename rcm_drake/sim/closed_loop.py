"""The closed loop of a scenario: station + estimator -> selector ->
admittance (or the fixed-RCM baseline) -> augmented-Jacobian IK -> servo, with
the scenario's sources and signal loggers."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Demultiplexer,
    TrajectorySource,
)

from rcm_drake.control.inputs import wire_controller_inputs
from rcm_drake.core.tick_timing import TickClock
from rcm_drake.plant.robots import robot_label
from rcm_drake.plant.station import RcmStation, port_geometry
from rcm_drake.scenario import Scenario, station_config
from rcm_drake.scenario.trajectories import (
    force_trajectory,
    tip_knots,
    tip_trajectory,
    trocar_knots,
    trocar_trajectory,
)
from rcm_drake.sensing.sensor_model import FtSensorModel
from rcm_drake.sensing.trocar_tracker import TrocarTracker
from rcm_drake.sim.controller import RcmController
from rcm_drake.sim.identification import servo_model_for
from rcm_drake.sim.live_view import add_live_view
from rcm_drake.sim.signals import SignalLogger
from rcm_drake.sim.source_windows import SourceWindows


@dataclass
class ClosedLoop:
    """A built closed-loop diagram and handles to its parts."""

    diagram: Diagram
    station: RcmStation
    blocks: dict  # name -> LeafSystem (inside the controller)
    loggers: dict  # signal name -> its log (sim.signals.LoggedSignal: FindLog(root context))
    scenario: Scenario
    #: Called with the root context before the simulation starts: each draws the
    #: random state of one random system (the sensor model's noise, a tracker's)
    #: from its own config's seed (see seed_context); empty without one.
    initializers: list = field(default_factory=list)
    #: The servo model of the controller's derived accelerations (a ServoModel: the
    #: start-up identification's, the nominal one or the file's); None without one.
    servo_model: object = None
    #: The controller's per-tick cost (rcm_drake.core.tick_timing.TickClock): a run
    #: simulates inside ``tick_clock.running()``; None without a controller.
    tick_clock: TickClock | None = None
    #: The sampled time functions' windows (sim.source_windows): the loop that
    #: advances the simulator refreshes them.
    windows: SourceWindows | None = None


def seed_context(system, root_context: Context, seed: int) -> None:
    """Draw the random state of ``system`` (a subsystem of the diagram whose root
    context is ``root_context``, e.g. the sensor model with its RandomSource) from
    ``seed``: Drake's ``SetRandomContext`` with a ``RandomGenerator``, as Drake's
    hardware_sim does with its ``random_seed``, on the system's own context, so
    each random system's draws depend on its seed only. Call it before
    ``Simulator.Initialize``."""
    system.SetRandomContext(system.GetMyMutableContextFromRoot(root_context), RandomGenerator(int(seed)))


#: Logged signals: name -> (system key, output port name).
LOGGED = {
    "robot_state": ("station", "robot_state"),
    "x_trocar_W": ("station", "trocar_position_W"),
    "f_port_W": ("station", "port_force_W"),
    "f_tip_W": ("station", "tip_force_W"),
    "port_point_W": ("station", "port_point_W"),
    "K_env_W": ("station", "K_env_W"),
    "ft_wrench_S": ("station", "ft_wrench_S"),
    "robot_acceleration": ("station", "robot_acceleration"),
    "f_rcm_hat_W": ("controller", "f_rcm_hat_W"),
    "case": ("controller", "case"),
    "gamma_case": ("controller", "gamma_case"),
    "tip_force_present": ("controller", "tip_force_present"),
    "onset_cusum": ("controller", "onset_cusum"),
    "release_cusum": ("controller", "release_cusum"),
    "f_ins_hat_W": ("controller", "f_ins_case2_W"),
    "f_rcm_case1_W": ("controller", "f_rcm_case1_W"),
    "f_rcm_case2_W": ("controller", "f_rcm_case2_W"),
    "gamma_hat": ("controller", "gamma_hat"),
    "lateral_force": ("controller", "lateral_force"),
    "estimate_held": ("controller", "estimate_held"),
    "eta": ("controller", "eta"),
    "robot_desired_state": ("controller", "robot_desired_state"),
    "x_rcm_W": ("controller", "x_rcm_W"),
    "f_rcm_selected_W": ("controller", "f_rcm_selected_W"),
    "supervisor_status": ("controller", "supervisor_status"),
    "ft_measured_S": ("sensor", "ft_wrench_S"),
    "sensor_status": ("sensor", "sensor_status"),
    "tip_desired": ("tip_source", None),
    "robot_state_measured": ("measured", "robot_state_measured"),
    "robot_acceleration_used": ("acceleration", None),
}

#: A trocar tracker's signals (when the law reads one): logged from the tracker.
TRACKER_SIGNALS = ("x_trocar_measured_W", "v_trocar_measured_W")
LOGGED.update({name: ("tracker", name) for name in TRACKER_SIGNALS})


def add_sources(builder: DiagramBuilder, station: RcmStation, scenario: Scenario):
    """The scenario's time functions as C++ TrajectorySources: the trocar's
    desired motion and the scripted forces into the station. Returns the
    desired tip path source ([p; v], 6) and the sources' windows (a run longer
    than a window re-samples them as it goes: :mod:`rcm_drake.sim.source_windows`)."""
    s = scenario
    duration = s.duration_s
    _, n_W, _, p_W_tip0 = port_geometry(station.config)
    windows = SourceWindows()
    tt, m = s.tip_trajectory, s.trocar_motion
    tip_src = builder.AddNamedSystem("tip_source", windows.source(
        tip_knots(tt, p_W_tip0, n_W), lambda: tip_trajectory(tt, p_W_tip0, n_W, duration), duration,
        output_derivative_order=1))
    trocar_src = builder.AddNamedSystem("trocar_source", windows.source(
        trocar_knots(m), lambda: trocar_trajectory(m, duration), duration, output_derivative_order=1))
    builder.Connect(trocar_src.get_output_port(), station.GetInputPort("trocar_desired_state"))
    if s.external_forces:
        force_src = TrajectorySource(force_trajectory(s.external_forces, duration))
    else:
        force_src = ConstantVectorSource(np.zeros(6))
    builder.AddNamedSystem("force_source", force_src)
    builder.Connect(force_src.get_output_port(), station.GetInputPort("external_force_W"))
    return tip_src, windows


def build_closed_loop(scenario: Scenario, log: bool = True, meshcat=None) -> ClosedLoop:
    """Build the scenario's closed-loop diagram (not yet simulated); with a
    ``meshcat``, also the live view (:mod:`rcm_drake.sim.live_view`)."""
    s = scenario
    builder = DiagramBuilder()
    station = RcmStation(station_config(s))
    # The servo model of the controller's inputs (measured, servo method): with
    # servo_model: identified, the start-up identification on the station (in a
    # context of its own, before the loop).
    servo_model = servo_model_for(s.controller_inputs, s.control_period_s, station)
    builder.AddNamedSystem("station", station)
    controller = builder.AddSystem(RcmController(s, station))
    inputs = wire_controller_inputs(builder, station, controller, s.controller_inputs, s.control_period_s,
                                    servo_model=servo_model)
    sensor = None
    if s.sensor.enabled:
        # The sensor's imperfections sit between the plant and the controller.
        sensor = builder.AddNamedSystem("ft_sensor_model", FtSensorModel(
            s.sensor, period=s.control_period_s))
        builder.Connect(station.GetOutputPort("ft_wrench_S"),
                        sensor.GetInputPort("ft_wrench_true_S"))
        builder.Connect(sensor.GetOutputPort("ft_wrench_S"), controller.GetInputPort("ft_wrench_S"))
        if controller.HasInputPort("sensor_status"):
            builder.Connect(sensor.GetOutputPort("sensor_status"),
                            controller.GetInputPort("sensor_status"))
    else:
        builder.Connect(station.GetOutputPort("ft_wrench_S"), controller.GetInputPort("ft_wrench_S"))
    builder.Connect(controller.GetOutputPort("robot_desired_state"),
                    station.GetInputPort("robot_desired_state"))
    tip_src, windows = add_sources(builder, station, s)
    tip_demux = builder.AddNamedSystem("tip_demux", Demultiplexer([3, 3]))
    builder.Connect(tip_src.get_output_port(), tip_demux.get_input_port())
    builder.Connect(tip_demux.get_output_port(0), controller.GetInputPort("x_ins_desired_W"))
    builder.Connect(tip_demux.get_output_port(1), controller.GetInputPort("v_ins_desired_W"))
    blocks = controller.blocks
    tracker, initializers = None, []
    if sensor is not None:
        initializers.append(lambda context: seed_context(sensor, context, s.sensor.seed))
    tracker_config = getattr(blocks["rcm_law"], "tracker_config", None)
    if tracker_config is not None:
        # The law reads a trocar tracker (the law interface's tracker_config); the other
        # laws leave the controller's x/v_trocar_measured_W inputs unconnected.
        tracker = builder.AddNamedSystem("trocar_tracker", TrocarTracker(
            station, tracker_config, s.control_period_s))
        builder.Connect(station.GetOutputPort("trocar_position_W"),
                        tracker.GetInputPort("trocar_position_W"))
        builder.Connect(station.GetOutputPort("plant_state"), tracker.GetInputPort("plant_state"))
        for name in TRACKER_SIGNALS:
            if controller.HasInputPort(name):
                builder.Connect(tracker.GetOutputPort(name), controller.GetInputPort(name))
        initializers.append(tracker.seed_context)

    systems = dict(controller=controller, station=station, tip_source=tip_src,
                   sensor=sensor, tracker=tracker, **inputs)
    loggers = {}
    if log:
        logged = dict(LOGGED, **{name: ("controller", name) for name in controller.law_outputs})
        outputs = {}
        for name, (key, port) in logged.items():
            system = systems.get(key)
            if system is None or (port and not system.HasOutputPort(port)):
                continue  # an optional block this scenario does not use
            outputs[name] = system.GetOutputPort(port) if port else system.get_output_port()
        # One log for every signal (sim.signals.SignalLogger), read by name.
        logger = builder.AddSystem(SignalLogger({name: out.size() for name, out in outputs.items()},
                                                s.output.log_period_s))
        for name, out in outputs.items():
            builder.Connect(out, logger.GetInputPort(name))
        loggers = logger.signals
    if meshcat is not None:
        add_live_view(builder, systems, meshcat, s.trocar_motion)
    diagram = builder.Build()
    diagram.set_name(f"rcm_closed_loop_{robot_label(s.robot)}_{s.controller}")
    return ClosedLoop(diagram=diagram, station=station, blocks=blocks,
                      loggers=loggers, scenario=s, initializers=initializers, servo_model=servo_model,
                      tick_clock=tick_clock_for(s), windows=windows)


def tick_clock_for(scenario: Scenario) -> TickClock:
    """A TickClock at the scenario's control period, sized for its ticks."""
    ticks = int(round(scenario.duration_s / scenario.control_period_s)) + 2
    return TickClock(scenario.control_period_s, capacity=min(ticks, 1 << 22))


def build_plant_only(scenario: Scenario) -> ClosedLoop:
    """The same station, servo, sources and time step as the closed loop,
    with the four control blocks replaced by a constant desired state (the
    start pose): the reference for what the control chain costs."""
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", RcmStation(station_config(scenario)))
    _, windows = add_sources(builder, station, scenario)
    hold = builder.AddNamedSystem("hold_q0", ConstantVectorSource(
        np.concatenate([station.q0, np.zeros(len(station.q0))])))
    builder.Connect(hold.get_output_port(), station.GetInputPort("robot_desired_state"))
    diagram = builder.Build()
    diagram.set_name(f"rcm_plant_only_{robot_label(scenario.robot)}")
    return ClosedLoop(diagram=diagram, station=station, blocks={}, loggers={},
                      scenario=scenario, windows=windows)
