"""The simulated station behind Drake's iiwa driver protocol: what
``rcm-drake sim-driver`` runs and the plant side of a one-process LCM run.

The station (robot, F/T sensor, instrument, moving trocar), the scenario's
trocar motion and scripted forces, the F/T sensor model, and the driver's
behaviour (drake-iiwa-driver in position mode, see docs/lcm.md):

* every ``status_period_s`` (5 ms) it publishes ``lcmt_iiwa_status`` (Drake's
  C++ ``IiwaStatusSender``): measured positions (quantised) and the velocity
  estimate (40 Hz filtered difference) in ``controller_inputs: measured``, the
  plant's exact q and v in ``ideal``; the command in force as
  ``joint_position_commanded``; torques zero (not simulated). Also the F/T
  reading (``lcmt_force_torque``) and the ground truth (``lcmt_drake_signal``:
  trocar position, true port and tip forces, port point, true q, v, vdot, true
  F/T), a channel absent on hardware;
* the first ``invalid_utime_samples`` statuses (200) carry utime = -1; they are
  sent before t = 0, with the plant at rest (Drake's periodic updates start at
  t = 0), so the scenario's time 0 is the first valid status; utime counts
  microseconds from the first status;
* a command received within ``command_guard_s`` (0.25 s) of the first status
  aborts the driver (:class:`DriverAborted`), as the real driver does;
* commands (Drake's C++ ``IiwaCommandReceiver``) are clamped to the joint limits
  minus 1 degree (``Saturation``) and latched at each status period
  (``ZeroOrderHold``); the servo gets that position and its rate over the period
  (``DiscreteDerivative``), from the plant step after the status on, as the
  directly wired station gets the IK's [q_cmd; qdot_cmd]; the last command stays
  in force when commands stop (position mode has no timeout), the start
  position before the first one;
* a command with the wrong ``num_joints`` or a non-finite position is refused
  (the last one stays in force) and recorded as an event; utime = -1 means "no
  command" (ignored), as in the real driver.

Messages go to ``bus`` (a DrakeLcm), or through a :class:`FaultyLink` when the
scenario's ``lcm.faults`` name status or F/T faults.
"""
import math

import numpy as np
from drake import lcmt_drake_signal, lcmt_force_torque, lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.manipulation import IiwaCommandReceiver, IiwaControlMode, IiwaStatusSender
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem, TriggerType
from pydrake.systems.lcm import LcmPublisherSystem, _Serializer_
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Demultiplexer,
    DiscreteDerivative,
    LogVectorOutput,
    Multiplexer,
    Saturation,
    ZeroOrderHold,
)

from rcm_drake.lcm.bus import StreamGuard, as_bus
from rcm_drake.lcm.links import LinkFaults, faulty_publisher
from rcm_drake.lcm.messages import FtSender, SignalSender, command_problem
from rcm_drake.plant.measured_signals import MeasuredJointSignals
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import station_config
from rcm_drake.sensing.sensor_model import FtSensorModel
from rcm_drake.sim.closed_loop import LOGGED, add_sources, seed_context

__all__ = ["DriverAborted", "DriverClock", "SimDriver", "truth_sizes", "DRIVER_LOGGED"]


def truth_sizes(n: int) -> dict:
    """The ground-truth message's fields (absent on hardware) for an n-joint robot."""
    return {"utime": 1, "x_trocar_W": 3, "f_port_W": 3, "f_tip_W": 3, "port_point_W": 3,
            "q": n, "v": n, "vdot": n, "ft_true_S": 6}


class DriverAborted(RuntimeError):
    """The simulated driver stopped, as drake-iiwa-driver does (e.g. a command
    inside the start-up guard)."""


class DriverClock(LeafSystem):
    """The driver's clock. Outputs ``time_measured`` (1, s, for
    IiwaStatusSender: utime = -1 before t = 0, else the microseconds since
    ``t0``; half a microsecond is added so that the sender's truncation gives
    the exact count) and ``utime`` (1, the same count as a number)."""

    def __init__(self, t0: float):
        super().__init__()
        self._t0 = float(t0)
        self.DeclareVectorOutputPort("time_measured", 1, self._calc_time,
                                     prerequisites_of_calc={self.time_ticket()})
        self.DeclareVectorOutputPort("utime", 1, self._calc_utime,
                                     prerequisites_of_calc={self.time_ticket()})

    def utime(self, t: float) -> int:
        return -1 if t < -1e-9 else int(round((t - self._t0) * 1e6))

    def _calc_time(self, context, output):
        u = self.utime(context.get_time())
        output.SetAtIndex(0, -1.5e-6 if u < 0 else (u + 0.5) * 1e-6)

    def _calc_utime(self, context, output):
        output.SetAtIndex(0, float(self.utime(context.get_time())))


#: Driver-side logged signals: name -> (system key, output port): the closed loop's
#: station, sensor and measured-state rows of the same name (sim/closed_loop.LOGGED),
#: the sensor model's status and the command the driver holds.
DRIVER_LOGGED = {
    **{name: LOGGED[name] for name in (
        "robot_state", "x_trocar_W", "f_port_W", "f_tip_W", "port_point_W", "ft_wrench_S",
        "robot_acceleration", "ft_measured_S")},
    "sensor_model_status": LOGGED["sensor_status"],
    "robot_state_measured": LOGGED["robot_state_measured"],
    "position_commanded": ("zoh", None),
}


class SimDriver:
    """The station behind the driver's messages. ``step()`` advances one status
    period and publishes; commands arrive through ``bus`` (its handler runs when
    somebody pumps the bus). ``events``: {t, event, reason}; ``counts``: message
    counters. With ``log``, the station's signals are logged (``signals()``)."""

    def __init__(self, scenario, bus, log: bool = False, truth_faults: bool = True):
        s = self.scenario = scenario
        cfg = self.config = scenario.lcm
        d, ch = cfg.driver, cfg.channels
        self.period = T = d.status_period_s
        if abs(s.control_period_s - T) > 1e-12:
            raise ValueError(f"control_period_s ({s.control_period_s}) must equal lcm.driver.status_period_s ({T})")
        self.n_invalid = d.invalid_utime_samples
        self.t0 = -self.n_invalid * T
        self.bus = bus = as_bus(bus)
        # The ground truth travels like the status (its timing faults only).
        f = cfg.faults.status
        truth_link_faults = LinkFaults(latency_periods=f.latency_periods, drop_rate=f.drop_rate,
                                  jitter_periods=f.jitter_periods, seed=f.seed + 1)
        faults = {ch.status: (cfg.faults.status, lcmt_iiwa_status), ch.ft: (cfg.faults.ft, lcmt_force_torque)}
        if truth_faults:  # False (the soak's recorder): the ground truth goes out unharmed
            faults[ch.truth] = (truth_link_faults, lcmt_drake_signal)
        pub_lcm, self.link = faulty_publisher(bus.lcm, faults)
        self.outbox = pub_lcm if self.link is not None else None
        measured = s.controller_inputs.mode == "measured"

        builder = DiagramBuilder()
        station = self.station = builder.AddNamedSystem("station", RcmStation(station_config(s)))
        _, self.windows = add_sources(builder, station, s)
        n = self.n = len(station.q0)
        systems = {"station": station}
        plant = station.control_plant
        robot = station.control_handles.robot
        split = builder.AddNamedSystem("true_state_demux", Demultiplexer([n, n]))
        builder.Connect(station.GetOutputPort("robot_state"), split.get_input_port())
        if measured:
            sensing = systems["measured"] = builder.AddNamedSystem("measured_joint_signals", MeasuredJointSignals(
                n, station.q0, T, s.controller_inputs.position_resolution_rad,
                s.controller_inputs.velocity_cutoff_hz))
            builder.Connect(station.GetOutputPort("robot_state"), sensing.GetInputPort("robot_state"))
            position, velocity = (sensing.GetOutputPort("position_measured"),
                                  sensing.GetOutputPort("velocity_estimated"))
        else:
            position, velocity = split.get_output_port(0), split.get_output_port(1)
        ft = station.GetOutputPort("ft_wrench_S")
        if s.sensor.enabled:
            sensor = systems["sensor"] = builder.AddNamedSystem("ft_sensor_model", FtSensorModel(
                s.sensor, period=T))
            builder.Connect(ft, sensor.GetInputPort("ft_wrench_true_S"))
            ft = sensor.GetOutputPort("ft_wrench_S")

        # Commands: receiver -> clamp -> latched at the status period -> [q; qdot] to the servo.
        self.receiver = receiver = builder.AddNamedSystem(
            "iiwa_command_receiver", IiwaCommandReceiver(n, IiwaControlMode.kPositionOnly))
        # The hold before the first command: the position the servo regulates (the
        # plant's own; on a robot, its measured one), not the encoder's rounding of it.
        builder.Connect(split.get_output_port(0), receiver.get_position_measured_input_port())
        margin = math.radians(d.joint_limit_margin_deg)
        lower = plant.GetPositionsFromArray(robot, plant.GetPositionLowerLimits()) + margin
        upper = plant.GetPositionsFromArray(robot, plant.GetPositionUpperLimits()) - margin
        clamp = builder.AddNamedSystem("joint_limit_clamp", Saturation(lower, upper))
        self.zoh = zoh = systems["zoh"] = builder.AddNamedSystem("command_latch", ZeroOrderHold(T, n))
        rate = builder.AddNamedSystem("command_rate", DiscreteDerivative(n, T))
        desired = builder.AddNamedSystem("desired_state_mux", Multiplexer([n, n]))
        builder.Connect(receiver.get_commanded_position_output_port(), clamp.get_input_port())
        builder.Connect(clamp.get_output_port(), zoh.get_input_port())
        builder.Connect(clamp.get_output_port(), rate.get_input_port())
        builder.Connect(zoh.get_output_port(), desired.get_input_port(0))
        builder.Connect(rate.get_output_port(), desired.get_input_port(1))
        builder.Connect(desired.get_output_port(), station.GetInputPort("robot_desired_state"))
        builder.ExportInput(receiver.get_message_input_port(), "lcmt_iiwa_command")

        # Status, F/T and ground truth out.
        self.clock = clock = builder.AddNamedSystem("driver_clock", DriverClock(self.t0))
        status = builder.AddNamedSystem("iiwa_status_sender", IiwaStatusSender(n))
        zeros = builder.AddNamedSystem("torque_zero", ConstantVectorSource(np.zeros(n)))
        builder.Connect(zoh.get_output_port(), status.get_position_commanded_input_port())
        builder.Connect(position, status.get_position_measured_input_port())
        builder.Connect(velocity, status.get_velocity_estimated_input_port())
        builder.Connect(zeros.get_output_port(), status.get_torque_commanded_input_port())
        builder.Connect(clock.GetOutputPort("time_measured"), status.get_time_measured_input_port())
        forced = {TriggerType.kForced}
        self.publishers = []
        pub = builder.AddNamedSystem("status_publisher", LcmPublisherSystem.Make(
            ch.status, lcmt_iiwa_status, pub_lcm, use_cpp_serializer=True, publish_triggers=forced))
        builder.Connect(status.get_output_port(), pub.get_input_port())
        self.publishers.append(pub)
        ft_tx = builder.AddNamedSystem("ft_sender", FtSender(self.t0))
        builder.Connect(ft, ft_tx.ft_input)
        pub = builder.AddNamedSystem("ft_publisher", LcmPublisherSystem.Make(
            ch.ft, lcmt_force_torque, pub_lcm, publish_triggers=forced))
        builder.Connect(ft_tx.message_output, pub.get_input_port())
        self.publishers.append(pub)
        truth = builder.AddNamedSystem("truth_sender", SignalSender(truth_sizes(n), t0=self.t0))
        for name, source in (("utime", clock.GetOutputPort("utime")),
                             ("x_trocar_W", station.GetOutputPort("trocar_position_W")),
                             ("f_port_W", station.GetOutputPort("port_force_W")),
                             ("f_tip_W", station.GetOutputPort("tip_force_W")),
                             ("port_point_W", station.GetOutputPort("port_point_W")),
                             ("q", split.get_output_port(0)), ("v", split.get_output_port(1)),
                             ("vdot", station.GetOutputPort("robot_acceleration")),
                             ("ft_true_S", station.GetOutputPort("ft_wrench_S"))):
            builder.Connect(source, truth.GetInputPort(name))
        pub = builder.AddNamedSystem("truth_publisher", LcmPublisherSystem.Make(
            ch.truth, lcmt_drake_signal, pub_lcm, publish_triggers=forced))
        builder.Connect(truth.message_output, pub.get_input_port())
        self.publishers.append(pub)

        self.loggers = {}
        if log:
            for name, (key, port) in DRIVER_LOGGED.items():
                system = systems.get(key)
                if system is None:
                    continue
                out = system.GetOutputPort(port) if port else system.get_output_port()
                sink = LogVectorOutput(out, builder, s.output.log_period_s)
                sink.set_name(f"log_{name}")
                self.loggers[name] = sink
        self.diagram = builder.Build()
        self.diagram.set_name("rcm_sim_driver")

        self.simulator = Simulator(self.diagram)
        self.simulator.set_target_realtime_rate(0.0)
        self.context = ctx = self.simulator.get_mutable_context()
        if "sensor" in systems:  # the sensor model's noise, from its seed
            seed_context(systems["sensor"], ctx, s.sensor.seed)
        ctx.SetTime(self.t0)
        self._serializer = _Serializer_[lcmt_iiwa_command]()
        self._command_value = self.diagram.get_input_port(0).FixValue(ctx, self._serializer.CreateDefaultValue())
        # Hold the measured start position until the first command (latched now, as the driver does).
        q_hold = receiver.get_commanded_position_output_port().Eval(receiver.GetMyContextFromRoot(ctx))
        zoh.GetMyMutableContextFromRoot(ctx).SetDiscreteState(np.clip(q_hold, lower, upper))
        self.simulator.Initialize()
        self._pub_contexts = [p.GetMyContextFromRoot(ctx) for p in self.publishers]

        self.k = 0  # statuses published
        self.t = self.t0
        self.t_first_status = None
        self.aborted = None
        self.events = []
        self.counts = dict(statuses=0, commands_received=0, commands_applied=0, commands_refused=0,
                           commands_no_utime=0, commands_repeated=0, commands_older=0, commands_foreign=0)
        # Commands from one controller's stream only (rcm_drake.lcm.bus.StreamGuard).
        self.command_guard = StreamGuard(max_jump_us=round(cfg.stream.max_jump_s * 1e6),
                                         relock_after=max(1, round(cfg.stream.relock_s / T)))
        self._foreign_reported = False
        bus.subscribe(ch.command, self._on_command)

    # -- commands --------------------------------------------------------------
    def _event(self, event, reason):
        self.events.append(dict(t=round(self.t, 9), event=event, reason=reason))

    def _on_command(self, channel, data, source=None, seqno=None):
        data = bytes(data)
        self.counts["commands_received"] += 1
        if self.aborted:
            return
        if self.t_first_status is None or self.t - self.t_first_status < self.config.driver.command_guard_s - 1e-12:
            self.aborted = (f"command received at t = {self.t:.3f} s, within the {self.config.driver.command_guard_s:g} s "
                            "start-up guard after the first status: the driver aborts (as drake-iiwa-driver does: "
                            "'First command received within guard time')")
            self._event("driver_aborted", self.aborted)
            return
        try:
            msg = lcmt_iiwa_command.decode(data)
        except ValueError:
            problem = "undecodable"
        else:
            problem = command_problem(msg, self.n)
        if problem == "no_utime":
            self.counts["commands_no_utime"] += 1
            return
        if problem:
            self.counts["commands_refused"] += 1
            self._event(f"command_refused_{problem}",
                        f"a command with {'the wrong num_joints' if problem == 'num_joints' else problem + ' data'} "
                        "was refused; the last command stays in force")
            return
        reason = self.command_guard.check(msg.utime, data, source)
        if reason is not None:
            self.counts[f"commands_{'repeated' if reason == 'repeat' else reason}"] += 1
            if reason == "foreign" and not self._foreign_reported:
                self._foreign_reported = True
                self._event("command_foreign", "a command from another publisher (another source, or a "
                            "utime off the controller's stream) was ignored; counted in commands_foreign")
            return
        self._serializer.Deserialize(data, self._command_value.GetMutableData())
        self.counts["commands_applied"] += 1

    # -- time ------------------------------------------------------------------
    def status_time(self, k: int) -> float:
        """Plant time of status k (k = 0 is the first, utime -1 before t = 0)."""
        j = k - self.n_invalid
        return j * self.period if j >= 0 else -(-j) * self.period

    def step(self) -> float:
        """Advance to the next status time, publish status, F/T and truth; tick
        the fault link. Raises DriverAborted if the driver has aborted."""
        self.bus.pump()  # the commands received since the last step
        if self.aborted:
            raise DriverAborted(self.aborted)
        self.command_guard.tick()
        t = self.status_time(self.k)
        if t > self.t:
            self.windows.refresh(self.t)  # a long run's trocar motion, a window at a time
            self.simulator.AdvanceTo(t)
        self.t = t
        for pub, pc in zip(self.publishers, self._pub_contexts):
            pub.ForcedPublish(pc)
        if self.t_first_status is None:
            self.t_first_status = t
        self.k += 1
        self.counts["statuses"] += 1
        if self.link is not None:
            self.link.tick(t)
        return t

    def utime(self) -> int:
        return self.clock.utime(self.t)

    def signals(self) -> dict:
        """Logged driver-side signals on t >= 0 (arrays N x m), with ``t``."""
        out = {}
        for name, sink in self.loggers.items():
            log = sink.FindLog(self.context)
            out[name] = (log.sample_times(), log.data().T)
        return out
