"""The controller behind Drake's iiwa driver protocol: what ``rcm-drake
control`` runs and the control side of a one-process LCM run.

The control code is the simulation's :class:`~rcm_drake.sim.controller.RcmController`
Diagram; only the adapters differ:

* in: ``IIWA_STATUS`` -> ``LcmSubscriberSystem`` (C++ serializer) -> Drake's
  ``IiwaStatusReceiver`` -> [position_measured; velocity_estimated] ->
  ``robot_state``; the F/T channel -> ``LcmSubscriberSystem`` -> :class:`FtReceiver`
  -> ``ft_wrench_S`` and ``sensor_status`` (to the supervisor); the accelerations
  derived on the control side (``controller_inputs: measured``, the default) or,
  in ``ideal`` (an explicit choice, with a warning line when built), the simulated
  driver's true accelerations from its truth channel (``lcm.channels.truth``), which
  a real driver does not send: without a message on it the controller refuses to
  start (one ScenarioError) rather than hold forever;
  the tip path from the scenario (C++ ``TrajectorySource``);
* out: ``robot_desired_state``'s positions -> Drake's ``IiwaCommandSender``
  (position mode) -> ``LcmPublisherSystem`` (C++ serializer, forced publish) on
  ``IIWA_COMMAND``; the controller's signals as telemetry (``lcmt_drake_signal``)
  on a channel of its own.

Pacing (Drake's examples/kuka_iiwa_arm/iiwa_controller.cc): the controller's
simulator only moves on a status. The controller's clock is t = k T with
``k = round((utime - utime0) / T)``, utime0 the first usable status (so t = 0
there; for the simulated driver that is the scenario's t = 0). On a usable,
newer status: advance to its time, publish the telemetry (the signals at t, as
the run folder logs them), run the updates due at t (``AdvancePendingEvents``),
publish the command. Statuses with utime = -1 are waited out. The first usable
status must find the robot at the scenario's start pose (the IK starts there).

Each status is checked in Python first (:func:`status_problem`): a wrong
``num_joints``, a non-finite field, a utime that is not newer (stale or out of
order) hold the controller: no step, the last command is published again (the
command stream repeats the last position, as the driver expects) and the event
is recorded. The C++ subscriber keeps only the latest message, so the
controller steps only when the latest status received is usable.
"""
import math
import sys

import numpy as np
from drake import lcmt_drake_signal, lcmt_force_torque, lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.common.value import AbstractValue
from pydrake.manipulation import IiwaCommandSender, IiwaControlMode, IiwaStatusReceiver
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, TriggerType
from pydrake.systems.lcm import LcmPublisherSystem, _Serializer_
from pydrake.systems.primitives import Demultiplexer, Multiplexer

from rcm_drake.control.inputs import connect_derived_acceleration
from rcm_drake.control.laws import REGISTRY
from rcm_drake.core.tick_timing import TickClock
from rcm_drake.lcm.alignment import CommandInForce, SampleAlignment, SampleHold
from rcm_drake.lcm.bus import StreamGuard, as_bus
from rcm_drake.lcm.links import faulty_publisher
from rcm_drake.lcm.messages import FtReceiver, SignalReceiver, SignalSender, status_problem
from rcm_drake.plant.station import RcmStation, port_geometry
from rcm_drake.scenario import ScenarioError, station_config
from rcm_drake.scenario.trajectories import tip_knots, tip_trajectory
from rcm_drake.sim.closed_loop import LOGGED
from rcm_drake.sim.controller import RcmController
from rcm_drake.sim.identification import servo_model_for
from rcm_drake.sim.signals import SignalLogger
from rcm_drake.sim.source_windows import SourceWindows

__all__ = ["LcmController", "ControllerStartError", "TELEMETRY_PORTS"]

#: Telemetry fields, in message order: name -> (source key, port) in the controller
#: diagram. The closed loop's logged signals of the same name come from the same
#: controller ports (sim/closed_loop.LOGGED); these differ or exist over LCM only.
_TELEMETRY_OWN = {
    "status_utime": ("status_utime", None),
    "robot_state_measured": ("state_mux", None),
    "sensor_status": ("ft_receiver", "sensor_status"),
}
TELEMETRY_PORTS = {name: _TELEMETRY_OWN.get(name) or LOGGED[name] for name in (
    "status_utime", "f_rcm_hat_W", "f_ins_hat_W", "f_rcm_case1_W", "f_rcm_case2_W",
    "f_rcm_selected_W", "gamma_hat", "lateral_force", "estimate_held", "eta", "case",
    "x_rcm_W", "robot_desired_state", "supervisor_status", "tip_desired",
    "robot_acceleration_used", "robot_state_measured", "sensor_status")}


class ControllerStartError(RuntimeError):
    """The controller cannot start (e.g. the robot is not at the start pose)."""


#: In ``ideal``, the first usable statuses the controller waits for a message on the
#: truth channel before it refuses to start (the channel's message of a status may
#: arrive just after it).
TRUTH_WAIT_STATUSES = 10


def _warn(text: str) -> None:
    print(text, file=sys.stderr)


class LcmController:
    """The controller over LCM (see the module docstring). Call :meth:`poll`
    after pumping ``bus``: it steps (and publishes) when a new usable status
    arrived. ``events``: {t, event, reason}; ``counts``: message counters.
    With ``log`` the controller's signals are logged (``signals()``).
    ``truth_channel``: the ground-truth channel it reads (ideal only, else None);
    ``warn(text)`` is told so once, when it is built (default: a line on stderr)."""

    def __init__(self, scenario, bus, log: bool = False, station: RcmStation | None = None,
                 warn=_warn, resume: dict | None = None):
        s = self.scenario = scenario
        cfg = self.config = scenario.lcm
        ch = cfg.channels
        self.period = T = s.control_period_s
        self.tick_clock = TickClock(T)  # the controller's per-tick cost (control_tick_us)
        if abs(T - cfg.driver.status_period_s) > 1e-12:
            raise ValueError(f"control_period_s ({T}) must equal lcm.driver.status_period_s "
                             f"({cfg.driver.status_period_s}): the controller steps on each status")
        self.bus = bus = as_bus(bus)
        faults = {ch.command: (cfg.faults.command, lcmt_iiwa_command)}
        pub_lcm, self.link = faulty_publisher(bus.lcm, faults)
        self.outbox = pub_lcm if self.link is not None else None
        # The controller's model of the set-up (control plant, start pose); not simulated here.
        self.station = station = station or RcmStation(station_config(s))
        self.q0 = station.q0
        n = self.n = len(station.q0)

        builder = DiagramBuilder()
        controller = self.controller = builder.AddSystem(RcmController(s, station))
        law = controller.blocks["rcm_law"]
        if getattr(law, "tracker_config", None) is not None:
            # the setting that makes the law read one (the law interface's
            # tracker_setting): a setting of its own, or the law itself
            where, allowed = getattr(law, "tracker_setting", ("controller", None))
            if where == "controller":
                value = s.controller
                allowed = " | ".join(name for name in REGISTRY if name != s.controller)
            else:
                value = law.tracker_value
            raise ScenarioError(
                f"{where} = {value!r} reads a trocar tracker, which has no LCM channel; "
                f"allowed over LCM: {allowed}")
        systems = {"controller": controller}
        # The messages come in through the diagram's inputs, set from the Bus's queue
        # (every message kept, see rcm_drake.lcm.bus): the status a step uses, the
        # latest F/T and truth messages.
        status_rx = builder.AddNamedSystem("iiwa_status_receiver", IiwaStatusReceiver(n))
        builder.ExportInput(status_rx.get_input_port(), "lcmt_iiwa_status")
        systems["status_utime"] = status_rx
        state = systems["state_mux"] = builder.AddNamedSystem("robot_state_mux", Multiplexer([n, n]))
        builder.Connect(status_rx.get_position_measured_output_port(), state.get_input_port(0))
        builder.Connect(status_rx.get_velocity_estimated_output_port(), state.get_input_port(1))
        ft_range = s.sensor.range if s.sensor.enabled else [math.inf] * 6
        ft_rx = systems["ft_receiver"] = builder.AddNamedSystem("ft_receiver", FtReceiver(T, ft_range))
        builder.ExportInput(ft_rx.message_input, "lcmt_force_torque")
        if controller.HasInputPort("sensor_status"):
            builder.Connect(ft_rx.status_output, controller.GetInputPort("sensor_status"))
        # The estimator's reading, joint state and accelerations stay with the sample they belong to.
        measured = s.controller_inputs.mode == "measured"
        align = builder.AddNamedSystem("sample_alignment", SampleAlignment(
            T, with_reference=not measured, with_uncertain=measured,
            settle_samples=s.lcm.predicted_settle_samples))
        builder.Connect(status_rx.get_time_measured_output_port(), align.time_input)
        builder.Connect(ft_rx.status_output, align.status_input)
        holds = {}
        for name, size, source, initial in (("ft_wrench_S", 6, ft_rx.ft_output, [math.nan] * 6),
                                            ("robot_state", 2 * n, state.get_output_port(), None)):
            hold = holds[name] = builder.AddNamedSystem(f"{name}_sample_hold", SampleHold(size, T, initial))
            builder.Connect(align.hold_output, hold.hold_input)
            builder.Connect(source, hold.u_input)
            builder.Connect(hold.y_output, controller.GetInputPort(name))
        if s.controller_inputs.mode == "measured":
            in_force = builder.AddNamedSystem("command_in_force", CommandInForce(n, T, station.q0))
            builder.Connect(status_rx.get_position_commanded_output_port(), in_force.pc_input)
            builder.Connect(status_rx.get_time_measured_output_port(), in_force.time_input)
            builder.Connect(controller.GetOutputPort("robot_desired_state"), in_force.command_input)
            builder.Connect(in_force.predicted_output, align.uncertain_input)
            accel = connect_derived_acceleration(
                builder, controller, s.controller_inputs, s.control_period_s, station, state.get_output_port(),
                command_position_source=in_force.p_output, connect=False,
                servo_model=servo_model_for(s.controller_inputs, s.control_period_s, station))
            accel_out = accel.get_output_port()
        else:  # ideal: the simulated driver's true accelerations (its truth channel)
            warn(f"rcm-drake: warning: controller_inputs.mode = ideal: the controller reads the "
                 f"simulated driver's ground truth on {ch.truth} (the plant's true accelerations) "
                 "and the exact joint state in its status; a real driver sends neither (on a robot: "
                 "controller_inputs.mode = measured)")
            truth = builder.AddNamedSystem(
                "truth_receiver", SignalReceiver({"vdot": n, "utime": 1}))
            builder.ExportInput(truth.message_input, "lcmt_drake_signal")
            accel_out = truth.GetOutputPort("vdot")
            builder.Connect(truth.GetOutputPort("utime"), align.reference_input)
        hold = systems["acceleration"] = builder.AddNamedSystem("robot_acceleration_sample_hold",
                                                                SampleHold(n, T))
        builder.Connect(align.hold_output, hold.hold_input)
        builder.Connect(accel_out, hold.u_input)
        builder.Connect(hold.y_output, controller.GetInputPort("robot_acceleration"))
        _, n_W, _, p_W_tip0 = port_geometry(station.config)
        # a long run's tip path a short window at a time, its knots sampled ahead a few per tick
        self.windows, tt = SourceWindows.realtime(), s.tip_trajectory
        tip = systems["tip_source"] = builder.AddNamedSystem("tip_source", self.windows.source(
            tip_knots(tt, p_W_tip0, n_W), lambda: tip_trajectory(tt, p_W_tip0, n_W, s.duration_s),
            s.duration_s, output_derivative_order=1))
        tip_split = builder.AddNamedSystem("tip_demux", Demultiplexer([3, 3]))
        builder.Connect(tip.get_output_port(), tip_split.get_input_port())
        builder.Connect(tip_split.get_output_port(0), controller.GetInputPort("x_ins_desired_W"))
        builder.Connect(tip_split.get_output_port(1), controller.GetInputPort("v_ins_desired_W"))
        # Inputs a law reads only with an external tracker (x_trocar_measured_W, ...)
        # stay unconnected, as in the directly wired loop.
        cmd_split = builder.AddNamedSystem("command_demux", Demultiplexer([n, n]))
        builder.Connect(controller.GetOutputPort("robot_desired_state"), cmd_split.get_input_port())
        cmd_tx = builder.AddNamedSystem("iiwa_command_sender", IiwaCommandSender(n, IiwaControlMode.kPositionOnly))
        builder.Connect(cmd_split.get_output_port(0), cmd_tx.get_position_input_port())
        forced = {TriggerType.kForced}
        self.command_publisher = builder.AddNamedSystem("command_publisher", LcmPublisherSystem.Make(
            ch.command, lcmt_iiwa_command, pub_lcm, use_cpp_serializer=True, publish_triggers=forced))
        builder.Connect(cmd_tx.get_output_port(), self.command_publisher.get_input_port())

        sources = {}
        for name, (key, port) in TELEMETRY_PORTS.items():
            system = systems.get(key)
            if system is None or (port and not system.HasOutputPort(port)):
                continue
            if name == "status_utime":
                out = status_rx.get_time_measured_output_port()
            else:
                out = system.GetOutputPort(port) if port else system.get_output_port()
            sources[name] = out
        for name in controller.law_outputs:  # the law's own signals (the law interface)
            sources[name] = controller.GetOutputPort(name)
        telemetry = builder.AddNamedSystem("telemetry_sender", SignalSender(
            {name: out.size() for name, out in sources.items()}))
        for name, out in sources.items():
            builder.Connect(out, telemetry.GetInputPort(name))
        self.telemetry_publisher = builder.AddNamedSystem("telemetry_publisher", LcmPublisherSystem.Make(
            ch.telemetry, lcmt_drake_signal, pub_lcm, publish_triggers=forced))
        builder.Connect(telemetry.message_output, self.telemetry_publisher.get_input_port())
        self.loggers = {}
        if log:  # one log for every signal (sim.signals.SignalLogger), read by name
            logged = {name: out for name, out in sources.items() if name != "status_utime"}
            logger = builder.AddSystem(SignalLogger({name: out.size() for name, out in logged.items()},
                                                    s.output.log_period_s))
            for name, out in logged.items():
                builder.Connect(out, logger.GetInputPort(name))
            self.loggers = logger.signals
        self.diagram = builder.Build()
        self.diagram.set_name(f"rcm_lcm_controller_{s.controller}")

        self.simulator = Simulator(self.diagram)
        self.simulator.set_target_realtime_rate(0.0)
        self.context = self.simulator.get_mutable_context()
        ctx = self.context
        self._status_serializer = _Serializer_[lcmt_iiwa_status]()
        self._status_value = self.diagram.GetInputPort("lcmt_iiwa_status").FixValue(
            ctx, self._status_serializer.CreateDefaultValue())
        self._ft_value = self.diagram.GetInputPort("lcmt_force_torque").FixValue(
            ctx, AbstractValue.Make(lcmt_force_torque()))
        self._truth_value = (self.diagram.GetInputPort("lcmt_drake_signal").FixValue(
            ctx, AbstractValue.Make(lcmt_drake_signal())) if not measured else None)
        self._cmd_ctx = self.command_publisher.GetMyContextFromRoot(self.context)
        self.command_copies = s.lcm.command_copies
        self._tel_ctx = self.telemetry_publisher.GetMyContextFromRoot(self.context)
        self.started = False
        self.utime0 = None
        self.k = -1
        self.t = 0.0
        self.last_utime = None
        self.events = []
        self.counts = dict(statuses=0, steps=0, ticks_advanced=0, waiting_no_utime=0, num_joints=0,
                           nonfinite=0, stale=0, out_of_order=0, undecodable=0, late=0, free_runs=0, gaps=0,
                           commands=0, status_received=0, superseded=0, foreign=0, ft_received=0, ft_undecodable=0,
                           truth_received=0)
        self._pending = []
        self._holding = None
        # Statuses from one driver only (another source or stream is ignored, counted).
        self.status_guard = StreamGuard(max_jump_us=round(cfg.stream.max_jump_s * 1e6),
                                        relock_after=2 ** 62)
        self._foreign_reported = False
        bus.subscribe(ch.status, self._on_status)
        bus.subscribe(ch.ft, self._on_ft)
        self._free_runs = 0
        #: the ground-truth channel read (ideal), and whether a message came on it
        self.truth_channel = None if measured else ch.truth
        self._truth_seen, self._truth_waits = False, 0
        #: a restart (rcm_drake/hardware/soak.py): ``{"utime0": us, "eta": eta}``, the
        #: session's time origin and the RCM re-taken from the measured shaft; the
        #: station's q0 is then the command in force (see :meth:`_start`)
        self.resume = resume
        if self.truth_channel is not None:
            bus.subscribe(ch.truth, self._on_truth)

    def _on_ft(self, channel, data, source, seqno):
        self.counts["ft_received"] += 1
        try:
            msg = lcmt_force_torque.decode(data)
        except ValueError:
            self.counts["ft_undecodable"] += 1
            return
        self._ft_value.GetMutableData().set_value(msg)

    def _on_truth(self, channel, data, source, seqno):
        self.counts["truth_received"] += 1
        try:
            msg = lcmt_drake_signal.decode(data)
        except ValueError:
            return
        self._truth_value.GetMutableData().set_value(msg)
        self._truth_seen = True

    def _check_truth(self) -> bool:
        """In ideal: True once a message came on the truth channel; False while the
        first statuses wait for one; then one ScenarioError (a real driver sends none)."""
        if self.truth_channel is None or self._truth_seen:
            return True
        self._truth_waits += 1
        if self._truth_waits < TRUTH_WAIT_STATUSES:
            return False
        raise ScenarioError(
            f"controller_inputs.mode = 'ideal' reads the simulated driver's ground truth on "
            f"{self.truth_channel}, and no message came on it in {self._truth_waits} statuses "
            "(a real driver sends none); allowed with this driver: controller_inputs.mode = "
            "measured")

    # -- status handling -------------------------------------------------------
    def _on_status(self, channel, data, source, seqno):
        self.counts["status_received"] += 1
        try:
            msg = lcmt_iiwa_status.decode(data)
        except ValueError:
            msg = None
        self._pending.append((msg, data, source))

    #: StreamGuard's reasons -> the controller's problem names
    _STREAM = {"repeat": "stale", "older": "out_of_order", "foreign": "foreign"}

    def _classify(self, msg, data, source):
        """None (usable and newer) or the problem's name."""
        if msg is None:
            return "undecodable"
        problem = status_problem(msg, self.n)
        if problem:
            return problem
        reason = self.status_guard.check(msg.utime, data, source)
        if reason is not None:
            return self._STREAM[reason]
        if self.last_utime is not None:
            k = self._tick_of(msg.utime)
            if k <= self.k:
                return "late"  # newer than the last status used, but the controller free-ran past it
        return None

    def _tick_of(self, utime) -> int:
        return int(round((utime - self.utime0) * 1e-6 / self.period))

    def _event(self, event, reason):
        self.events.append(dict(t=round(self.t, 9), event=event, reason=reason))

    REASONS = {
        "num_joints": "a status with the wrong num_joints",
        "nonfinite": "a status with a non-finite field",
        "stale": "a status whose utime has not advanced (stale)",
        "out_of_order": "a status older than the last one (out-of-order utime)",
        "undecodable": "an undecodable status message",
        "status_lost": "no status for longer than lcm.max_free_run_periods",
    }

    def _hold(self, problem):
        if self._holding != problem:
            if self._holding is not None:
                self._event(f"lcm_hold_{self._holding} off", "usable statuses again")
            self._event(f"lcm_hold_{problem} on", self.REASONS[problem] + ": the controller holds "
                        "(no step; the last command is sent again)")
            self._holding = problem
        if self.started:
            self._publish_command()

    def _publish_command(self):
        """The command in the controller's output, ``lcm.command_copies`` times (the
        driver applies the first copy that arrives and counts the others as repeats)."""
        for _ in range(self.command_copies):
            self.command_publisher.ForcedPublish(self._cmd_ctx)
        self.counts["commands"] += self.command_copies

    def poll(self) -> bool:
        """Pump the bus, then handle every status received since the last call
        (each counted and checked; the controller steps on the latest if it is
        usable: the others are ``superseded``); returns True if the controller
        stepped (and published a command). Statuses of another source or stream
        (``foreign``) are ignored: they neither step nor hold the controller."""
        self.bus.pump()
        self.received_this_poll = False
        if not self._pending:
            return False
        pending, self._pending = self._pending, []
        kept = []
        for msg, data, source in pending:
            self.counts["statuses"] += 1
            problem = self._classify(msg, data, source)
            if problem == "no_utime":
                self.counts["waiting_no_utime"] += 1
            elif problem:
                self.counts[problem] += 1
            if problem == "foreign":
                if not self._foreign_reported:
                    self._foreign_reported = True
                    self._event("lcm_foreign_status", "a status from another publisher (another source, or a "
                                "utime off the driver's stream) was ignored; counted in foreign")
                continue
            kept.append((msg, data, problem))
        if not kept:
            return False
        self.counts["superseded"] += sum(1 for _, _, p in kept[:-1] if p is None)
        self.received_this_poll = True
        latest, data, problem = kept[-1]
        if problem == "no_utime":
            return False
        if problem == "late":
            return False
        if problem:
            self._hold(problem)
            return False
        if self._holding is not None:
            self._event(f"lcm_hold_{self._holding} off", "usable statuses again")
            self._holding = None
        if not self.started:
            if not self._check_truth():
                return False
            self._status_serializer.Deserialize(data, self._status_value.GetMutableData())
            k = self._start(latest)
        else:
            k = self._tick_of(latest.utime)
            if k > self.k + 1:
                self.counts["gaps"] += 1
            self._status_serializer.Deserialize(data, self._status_value.GetMutableData())
        self.last_utime = latest.utime
        self._free_runs = 0
        self._advance(k)
        return True

    def free_run(self) -> bool:
        """Step one period without a new status (none arrived in time): the
        estimator repeats its last estimate (its data are held, see
        SampleAlignment), the IK steps, and the command stream does not stall.
        At most ``lcm.max_free_run_periods`` in a row; then the controller holds
        (no step) until a status comes. Returns True if it stepped."""
        if not self.started:
            return False
        if self._free_runs >= self.config.max_free_run_periods:
            if self._holding != "status_lost":
                self._hold("status_lost")
            return False
        self._free_runs += 1
        self.counts["free_runs"] += 1
        self._advance(self.k + 1)
        return True

    def _start(self, msg):
        q = np.asarray(msg.joint_position_measured)
        err = float(np.max(np.abs(q - self.q0)))
        if err > self.config.start_tolerance_rad:
            raise ControllerStartError(
                f"the robot is {err:.4f} rad from the scenario's start pose (joint "
                f"{int(np.argmax(np.abs(q - self.q0))) + 1}); allowed: lcm.start_tolerance_rad = "
                f"{self.config.start_tolerance_rad} rad. Move it to the start pose first: the IK starts there.")
        if self.resume is not None:  # a restart: the session's clock, the RCM where the shaft is
            self.utime0 = int(self.resume["utime0"])
            k = self._tick_of(msg.utime)
            self.context.SetTime(k * self.period)
            self.simulator.Initialize()
            ik_context, ik = self.controller.ik_state(self.context)
            ik_context.SetDiscreteState(ik.eta_state, [float(self.resume["eta"])])
            self.started = True
            return k
        self.utime0 = msg.utime
        self.context.SetTime(0.0)
        self.simulator.Initialize()
        self.started = True
        return 0

    def _advance(self, k: int):
        with self.tick_clock.running():  # one tick: its outputs and updates at t
            self._advance_untimed(k)

    def _advance_untimed(self, k: int):
        t = k * self.period
        if k > 0:
            self.windows.refresh(self.context.get_time())
            self.simulator.AdvanceTo(t)
        self.counts["ticks_advanced"] += k - max(self.k, 0) if self.k >= 0 else 1
        self.k, self.t = k, t
        self.telemetry_publisher.ForcedPublish(self._tel_ctx)  # the signals at t, before its updates
        self.simulator.AdvancePendingEvents()
        self._publish_command()
        self.counts["steps"] += 1
        # The command's fault link (self.link) is ticked once per period by the loop that
        # runs this controller (the session, the soak, run_control_loop), not here: a
        # second tick per period would halve the channel's latency.

    def signals(self) -> dict:
        out = {}
        for name, sink in self.loggers.items():
            log = sink.FindLog(self.context)
            out[name] = (log.sample_times(), log.data().T)
        return out
