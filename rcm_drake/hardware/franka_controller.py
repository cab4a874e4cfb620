"""The controller on a Franka arm through libfranka (Franka's own ``pylibfranka``):
what ``rcm-drake control SCENARIO --franka HOST`` and ``rcm-drake run SCENARIO
--via-franka-sim`` run.

The control code is the simulation's :class:`~rcm_drake.sim.controller.RcmController`
Diagram with the same input blocks as the LCM controller
(:func:`~rcm_drake.control.inputs.connect_derived_acceleration`, the tip path as a C++
``TrajectorySource``); only the adapters differ: the measured ``[q; dq]`` of
libfranka's robot state and the F/T reading enter through exported inputs
(C++ ``PassThrough``), and ``robot_desired_state``'s positions leave as libfranka
``JointPositions``. The Diagram is stepped once per libfranka cycle (1 kHz):

    state, period = control.readOnce()          # libfranka's clock: t = k T
    F/T reading <- the F/T source (LCM channel in a lab; franky-sim's record)
    AdvanceTo(t_k); AdvancePendingEvents()      # the controller's updates at t_k
    control.writeOnce(JointPositions(q_cmd_k))

The per-tick wall time of the controller's work (inputs in, updates, command out)
is measured with :class:`~rcm_drake.core.tick_timing.TickTimer`.

Stops (one clear message each, :class:`FrankaStop`): a missed tick (readOnce's
period beyond ``1 + missed_cycles_allowed`` cycles), the controller's own tick over
the period ``over_budget_in_row`` times in a row, a stale or non-finite F/T reading
(no new reading for ``ft_timeout_s`` of robot time), a libfranka error. On a stop
of its own the controller ends the motion holding its last command
(``motion_finished``); after a libfranka error libfranka has already stopped the
motion and ``Robot.stop()`` is called. The end of the scenario ends the motion the
same way (a clean stop).
"""
from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass

import numpy as np
from drake import lcmt_force_torque
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Demultiplexer,
    PassThrough,
)

from rcm_drake.control.estimator import payload_body_indices
from rcm_drake.control.inputs import connect_derived_acceleration
from rcm_drake.core.checks import ScenarioError, nonneg, positive
from rcm_drake.core.tick_timing import TickTimer
from rcm_drake.lcm.messages import ft_vector
from rcm_drake.plant import names
from rcm_drake.plant.station import RcmStation, port_geometry
from rcm_drake.scenario import station_config
from rcm_drake.scenario.trajectories import tip_knots, tip_trajectory
from rcm_drake.sim.closed_loop import LOGGED
from rcm_drake.sim.controller import RcmController
from rcm_drake.sim.identification import servo_model_for
from rcm_drake.sim.signals import SignalLogger, signals_npz
from rcm_drake.sim.source_windows import SourceWindows

try:  # the optional extra: pip install 'rcm-drake[franka]'
    import pylibfranka
    PYLIBFRANKA_MISSING = None
    # libfranka's exceptions (pylibfranka binds each as its own RuntimeError subclass)
    _FRANKA_ERRORS = tuple(getattr(pylibfranka, name) for name in dir(pylibfranka) if name.endswith("Exception"))
except ImportError as e:  # pragma: no cover - depends on the environment
    pylibfranka = None
    _FRANKA_ERRORS = ()
    PYLIBFRANKA_MISSING = f"pylibfranka not importable ({e}); install rcm-drake[franka]"

__all__ = ["FrankaControlConfig", "FrankaStop", "FrankaController", "LcmFtSource", "franka_scenario",
           "payload_load", "connect_robot", "PYLIBFRANKA_MISSING", "TRUTH_SIGNALS", "CONTROL_PERIOD_S"]

#: libfranka's cycle.
CONTROL_PERIOD_S = 0.001
#: Ground truth a simulator may hand over (3 each), logged only (never to the controller).
TRUTH_SIGNALS = ("x_trocar_W", "f_port_W", "port_point_W", "K_env_W")


@dataclass
class FrankaControlConfig:
    """The libfranka adapter's limits. ``missed_cycles_allowed``: cycles readOnce's
    period may exceed one cycle by before the motion stops (0: any missed cycle
    stops); ``over_budget_in_row``: the controller's own ticks over the period in a
    row that stop it; ``ft_timeout_s``: robot time without a new F/T reading that
    stops it; ``start_tolerance_rad``: how far the robot may be from the scenario's
    start pose (the IK starts there); ``realtime``: libfranka's RealtimeConfig
    (``ignore`` | ``enforce``; ``enforce`` needs a real-time kernel)."""

    missed_cycles_allowed: int = 2
    over_budget_in_row: int = 10
    ft_timeout_s: float = 0.005
    start_tolerance_rad: float = 0.01
    realtime: str = "ignore"
    #: Per joint (7) or one number, s: the position sent is ``q_cmd + velocity_feedforward_s
    #: qdot_cmd``. 0 on a robot (its own motion generator feeds the velocity forward);
    #: the franky-sim path sets franky-sim's D/K (its joint-position law has no velocity
    #: feed-forward: tau = K (q_c - q) - D dq, so this makes it K (q_cmd - q) + D (qdot_cmd - dq)).
    velocity_feedforward_s: float | list = 0.0


def validate_franka_control_config(c: FrankaControlConfig, where: str = "franka") -> None:
    nonneg(f"{where}.missed_cycles_allowed", c.missed_cycles_allowed)
    positive(f"{where}.over_budget_in_row", c.over_budget_in_row)
    positive(f"{where}.ft_timeout_s", c.ft_timeout_s)
    positive(f"{where}.start_tolerance_rad", c.start_tolerance_rad)
    ff = np.atleast_1d(np.asarray(c.velocity_feedforward_s, float))
    if ff.size not in (1, 7) or not np.all(np.isfinite(ff)) or np.any(ff < 0):
        raise ScenarioError(f"{where}.velocity_feedforward_s = {c.velocity_feedforward_s!r} is not allowed; "
                            "allowed: one number or 7, each >= 0 (s)")
    if c.realtime not in ("ignore", "enforce"):
        raise ScenarioError(f"{where}.realtime = {c.realtime!r} is not allowed; allowed: ignore | enforce")


class FrankaStop(RuntimeError):
    """The motion was stopped: ``kind`` (missed_tick | over_budget | stale_ft |
    libfranka_error | start_pose | interrupted) and the message."""

    def __init__(self, kind: str, message: str, t: float = math.nan):
        super().__init__(message)
        self.kind, self.t = kind, t


def franka_scenario(scenario, note=None):
    """The scenario as the libfranka path runs it: one ScenarioError when it cannot
    (robot not fr3, a law that reads a trocar tracker); ``control_period_s`` set to
    libfranka's 1 ms and the ``servo`` acceleration method with a servo model of the
    simulated station (identified | nominal, not the robot's) replaced by
    ``command`` (the command's own acceleration: what a servo that tracks its
    command closely does, as the Franka's joint impedance controller does);
    ``note(text)`` is told of each change."""
    s = scenario
    note = note or (lambda text: None)
    if s.robot != "fr3":
        raise ScenarioError(f"robot = {s.robot!r}: the libfranka path drives a Franka FR3; allowed: fr3")
    if abs(s.control_period_s - CONTROL_PERIOD_S) > 1e-12:
        note(f"control_period_s set to libfranka's cycle {CONTROL_PERIOD_S:g} s (was {s.control_period_s:g} s)")
        s = dataclasses.replace(s, control_period_s=CONTROL_PERIOD_S)
    ci = s.controller_inputs
    if ci.mode != "measured":
        raise ScenarioError(f"controller_inputs.mode = {ci.mode!r}: a robot gives no true accelerations; "
                            "allowed over libfranka: measured")
    if ci.acceleration == "servo" and ci.servo_model in ("identified", "nominal"):
        note(f"controller_inputs.acceleration set to command (was servo with servo_model: {ci.servo_model}, "
             "a model of the simulated Drake station's servo, not of the Franka's joint impedance controller; "
             "a servo model FILE of the robot keeps servo)")
        s = dataclasses.replace(s, controller_inputs=dataclasses.replace(ci, acceleration="command"))
    return s


def payload_load(station: RcmStation):
    """``(mass, F_x_Cload, I_load)`` of everything beyond the flange (F/T sensor, IDM,
    instrument) for libfranka's ``set_load``: kg, the centre of mass in the flange
    frame (m), the rotational inertia about it in flange axes (9, column-major)."""
    plant = station.control_plant
    ctx = plant.CreateDefaultContext()
    bodies = [plant.GetBodyByName(names.SENSOR_BODY).index()] + payload_body_indices(plant)
    M = plant.CalcSpatialInertia(ctx, plant.GetFrameByName(names.FLANGE), bodies)
    com = M.get_com()
    I = M.Shift(com).CalcRotationalInertia().CopyToFullMatrix3()
    return float(M.get_mass()), [float(x) for x in com], [float(x) for x in I.flatten(order="F")]


class LcmFtSource:
    """The F/T reading from the project's LCM F/T channel (``lcmt_force_torque``, the
    scenario's ``lcm.channels.ft``, as ``rcm-drake sim-driver`` or a lab's sensor
    node publishes it). ``read(now_s)``: the latest reading and its age (robot time
    since it arrived; inf before the first)."""

    def __init__(self, bus, channel: str):
        self.bus = bus
        self._msg = None
        self._new = False
        self._arrived = -math.inf
        bus.Subscribe(channel, self._handle)

    def _handle(self, data):
        self._msg = lcmt_force_torque.decode(data)
        self._new = True

    def start(self, now_s: float) -> None:
        pass

    def read(self, now_s: float):
        while self.bus.HandleSubscriptions(0) > 0:
            pass
        if self._new:
            self._new, self._arrived = False, now_s
        if self._msg is None:
            return None, math.inf, None
        return np.asarray(ft_vector(self._msg), float), now_s - self._arrived, None


def _realtime_config(name: str):
    return (pylibfranka.RealtimeConfig.kEnforce if name == "enforce" else pylibfranka.RealtimeConfig.kIgnore)


class FrankaController:
    """The controller Diagram and its libfranka loop (see the module docstring).
    ``run(robot, ft_source)`` drives a connected ``pylibfranka.Robot``; ``events``:
    {t, event, reason}; ``counts``: cycles, steps, missed cycles, ...;
    ``timer``: the per-tick wall times. With ``log`` the controller's signals and
    the inputs are logged (:meth:`signals`)."""

    def __init__(self, scenario, station: RcmStation | None = None, config: FrankaControlConfig | None = None,
                 log: bool = True):
        self.config = config or FrankaControlConfig()
        validate_franka_control_config(self.config)
        s = self.scenario = scenario
        self.period = T = s.control_period_s
        self.station = station = station or RcmStation(station_config(s))
        self.q0 = station.q0
        n = self.n = len(station.q0)
        builder = DiagramBuilder()
        controller = self.controller = builder.AddSystem(RcmController(s, station))
        law = controller.blocks["rcm_law"]
        if getattr(law, "tracker_config", None) is not None:
            raise ScenarioError(f"controller = {s.controller!r} reads a trocar tracker, which the libfranka "
                                "path does not have; allowed: a law that reads the F/T only (e.g. adaptive)")
        systems = {"controller": controller}
        state = systems["robot_state_in"] = builder.AddNamedSystem("robot_state_in", PassThrough(2 * n))
        ft = systems["ft_in"] = builder.AddNamedSystem("ft_wrench_in", PassThrough(6))
        truth = builder.AddNamedSystem("ground_truth_in", PassThrough(3 * len(TRUTH_SIGNALS)))
        builder.ExportInput(state.get_input_port(), "robot_state")
        builder.ExportInput(ft.get_input_port(), "ft_wrench_S")
        builder.ExportInput(truth.get_input_port(), "ground_truth")
        builder.Connect(state.get_output_port(), controller.GetInputPort("robot_state"))
        builder.Connect(ft.get_output_port(), controller.GetInputPort("ft_wrench_S"))
        if controller.HasInputPort("sensor_status"):
            # [stale, saturated, nonfinite]: a stale or non-finite reading stops the motion instead.
            ok = builder.AddNamedSystem("sensor_status_ok", ConstantVectorSource(np.zeros(3)))
            builder.Connect(ok.get_output_port(), controller.GetInputPort("sensor_status"))
        accel = systems["acceleration"] = connect_derived_acceleration(
            builder, controller, s.controller_inputs, T, station, state.get_output_port(),
            servo_model=servo_model_for(s.controller_inputs, T, station))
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
        builder.ExportOutput(controller.GetOutputPort("robot_desired_state"), "robot_desired_state")
        self.loggers = {}
        if log:
            sources = {"robot_state": state.get_output_port(), "ft_wrench_S": ft.get_output_port(),
                       "tip_desired": tip.get_output_port(), "robot_acceleration_used": accel.get_output_port()}
            truth_split = builder.AddNamedSystem("ground_truth_demux", Demultiplexer([3] * len(TRUTH_SIGNALS)))
            builder.Connect(truth.get_output_port(), truth_split.get_input_port())
            for i, name in enumerate(TRUTH_SIGNALS):
                sources[name] = truth_split.get_output_port(i)
            logged = dict(LOGGED, **{name: ("controller", name) for name in controller.law_outputs})
            for name, (key, port) in logged.items():
                if key == "controller" and controller.HasOutputPort(port):
                    sources[name] = controller.GetOutputPort(port)
            # one log for every signal (sim.signals.SignalLogger), read by name
            logger = builder.AddSystem(SignalLogger({name: out.size() for name, out in sources.items()},
                                                    s.output.log_period_s))
            for name, out in sources.items():
                builder.Connect(out, logger.GetInputPort(name))
            self.loggers = logger.signals
        self.diagram = builder.Build()
        self.diagram.set_name(f"rcm_franka_controller_{s.controller}")
        self.simulator = Simulator(self.diagram)
        self.simulator.set_target_realtime_rate(0.0)
        self.context = self.simulator.get_mutable_context()
        d, c = self.diagram, self.context
        self._state_fix = d.GetInputPort("robot_state").FixValue(c, np.concatenate([self.q0, np.zeros(n)]))
        self._ft_fix = d.GetInputPort("ft_wrench_S").FixValue(c, np.zeros(6))
        self._truth_fix = d.GetInputPort("ground_truth").FixValue(c, np.full(3 * len(TRUTH_SIGNALS), np.nan))
        self._command = d.GetOutputPort("robot_desired_state")
        self._feedforward = np.broadcast_to(np.asarray(self.config.velocity_feedforward_s, float), (n,)).copy()
        self._x = np.empty(2 * n)
        self.timer = TickTimer(T, capacity=int(s.duration_s / T) + 16)
        self.events = []
        self.counts = dict(cycles=0, steps=0, missed_cycles=0, max_period_ms=0.0, over_budget_max_run=0)
        self.stop = None  # the FrankaStop that ended the run, or None (a clean stop)
        self.k = -1
        self.t = 0.0

    # --- one tick -----------------------------------------------------------------

    def step(self, k: int, q, dq, ft, truth=None) -> np.ndarray:
        """The controller's work of tick k (t = k T): the measured joint state, the
        F/T reading (and any ground truth, logged only) in; the joint positions to
        send (n) out: the IK's q_cmd (plus ``velocity_feedforward_s`` qdot_cmd)."""
        n = self.n
        x = self._x
        x[:n] = q
        x[n:] = dq
        self._state_fix.GetMutableData().get_mutable_value().SetFromVector(x)
        self._ft_fix.GetMutableData().get_mutable_value().SetFromVector(ft)
        if truth is not None:
            self._truth_fix.GetMutableData().get_mutable_value().SetFromVector(truth)
        if self.k < 0:  # the first tick: t = 0, initialised with its inputs in place
            self.context.SetTime(0.0)
            self.simulator.Initialize()
        elif k > 0:
            self.windows.refresh(self.context.get_time())
            self.simulator.AdvanceTo(k * self.period)
        self.simulator.AdvancePendingEvents()
        self.k, self.t = k, k * self.period
        self.counts["steps"] += 1
        desired = self._command.Eval(self.context)
        return desired[:n] + self._feedforward * desired[n:]

    # --- the libfranka loop ---------------------------------------------------------

    def _event(self, event, reason, t=None):
        self.events.append(dict(t=round(self.t if t is None else t, 9), event=event, reason=reason))

    def run(self, robot, ft_source, duration_s: float | None = None, progress=None) -> None:
        """Run on ``robot`` (a connected ``pylibfranka.Robot``) for ``duration_s`` of
        robot time (default: the scenario's), the F/T from ``ft_source``
        (``read(now_s) -> (wrench or None, age_s, truth or None)``; ``start(now_s)``
        at the first tick). Raises :class:`FrankaStop` after stopping the motion
        safely; returns normally after a clean stop at the end."""
        if PYLIBFRANKA_MISSING:
            raise ScenarioError(PYLIBFRANKA_MISSING)
        cfg, T = self.config, self.period
        duration = self.scenario.duration_s if duration_s is None else duration_s
        max_period = T * (1 + cfg.missed_cycles_allowed) + 0.5e-3 * T
        last_cmd = None
        control = None
        in_row = 0
        finished = False
        timer = self.timer
        try:
            control = robot.start_joint_position_control(pylibfranka.ControllerMode.JointImpedance)
            state, period = control.readOnce()
            q = np.asarray(state.q, float)
            err = np.abs(q - self.q0)
            if float(err.max()) > cfg.start_tolerance_rad:
                self._finish(control, q)
                raise FrankaStop("start_pose", (
                    f"the robot is {float(err.max()):.4f} rad from the scenario's start pose (joint "
                    f"{int(np.argmax(err)) + 1}); allowed: start_tolerance_rad = {cfg.start_tolerance_rad} rad. "
                    "Move it to the start pose first: the IK starts there."))
            time0 = state.time.to_sec()
            ft_source.start(time0)
            last_report = -1
            while True:
                now = state.time.to_sec()
                k = int(round((now - time0) / T))
                self.counts["cycles"] += 1
                p = period.to_sec()
                if k > 0:
                    self.counts["max_period_ms"] = max(self.counts["max_period_ms"], p * 1e3)
                    missed = int(round(p / T)) - 1
                    if missed > 0:
                        self.counts["missed_cycles"] += missed
                    if p > max_period:
                        self.t = k * T
                        raise FrankaStop("missed_tick", (
                            f"missed tick at t = {k * T:.3f} s: {p * 1e3:.1f} ms since the last state "
                            f"(allowed: {1 + cfg.missed_cycles_allowed} cycles of {T * 1e3:g} ms, "
                            "missed_cycles_allowed)"), k * T)
                timer.start()
                ft, age, truth = ft_source.read(now)
                if ft is None or not age <= cfg.ft_timeout_s or not np.all(np.isfinite(ft)):
                    self.t = k * T
                    what = ("no F/T reading yet" if ft is None else
                            "a non-finite F/T reading" if not np.all(np.isfinite(ft)) else
                            f"no new F/T reading for {age * 1e3:.1f} ms")
                    raise FrankaStop("stale_ft", (
                        f"stale F/T at t = {k * T:.3f} s: {what} (allowed: ft_timeout_s = "
                        f"{cfg.ft_timeout_s * 1e3:g} ms)"), k * T)
                dq = np.asarray(state.dq, float)
                q_cmd = self.step(k, np.asarray(state.q, float), dq, ft, truth)
                done = k * T >= duration - 1e-9
                command = pylibfranka.JointPositions(q_cmd.tolist())
                if done:
                    command.motion_finished = True
                dt = timer.stop()
                last_cmd = q_cmd.copy()
                in_row = in_row + 1 if dt > T * 1e9 else 0
                self.counts["over_budget_max_run"] = max(self.counts["over_budget_max_run"], in_row)
                control.writeOnce(command)
                if done:
                    finished = True
                    self._event("franka_stop", "the scenario's end: motion finished holding the last command")
                    break
                if in_row >= cfg.over_budget_in_row:
                    raise FrankaStop("over_budget", (
                        f"controller over budget at t = {k * T:.3f} s: {in_row} ticks in a row took longer "
                        f"than the {T * 1e3:g} ms cycle (allowed: over_budget_in_row = {cfg.over_budget_in_row})"),
                        k * T)
                if progress is not None:
                    pct = int(100 * k * T / max(duration, 1e-9))
                    if pct // 25 > last_report:
                        last_report = pct // 25
                        progress(k * T, duration)
                state, period = control.readOnce()
        except FrankaStop as stop:
            self.stop = stop
            self._event(f"franka_stop_{stop.kind}", str(stop), stop.t if math.isfinite(stop.t) else None)
            if stop.kind != "start_pose" and control is not None:
                self._finish(control, last_cmd if last_cmd is not None else self.q0)
            raise
        except KeyboardInterrupt:
            self.stop = FrankaStop("interrupted", f"interrupted at t = {self.t:.3f} s (Ctrl-C)", self.t)
            self._event("franka_stop_interrupted", str(self.stop))
            if control is not None and not finished:
                self._finish(control, last_cmd if last_cmd is not None else self.q0)
            raise self.stop from None
        except Exception as e:
            if not isinstance(e, _FRANKA_ERRORS):  # not libfranka's: stop the motion, then let it through
                if control is not None and not finished:
                    self._finish(control, last_cmd if last_cmd is not None else self.q0)
                raise
            message = f"libfranka error at t = {self.t:.3f} s: {type(e).__name__}: {' '.join(str(e).split())}"
            self.stop = FrankaStop("libfranka_error", message, self.t)
            self._event("franka_stop_libfranka_error", message)
            try:
                robot.stop()
            except Exception as e2:  # the connection may be gone already
                self._event("franka_stop_call_failed", f"Robot.stop(): {type(e2).__name__}: {e2}")
            raise self.stop from e

    def _finish(self, control, q_hold) -> None:
        """End the motion holding ``q_hold`` (libfranka's motion_finished)."""
        try:
            command = pylibfranka.JointPositions([float(x) for x in q_hold])
            command.motion_finished = True
            control.writeOnce(command)
        except Exception as e:  # the robot may have ended the motion already
            self._event("franka_finish_failed", f"{type(e).__name__}: {' '.join(str(e).split())}")

    # --- results ---------------------------------------------------------------------

    def signals(self) -> dict:
        """The run's signals.npz arrays (:func:`~rcm_drake.sim.signals.signals_npz`):
        the measured state as ``robot_state``, the controller's outputs, the ground
        truth a simulator handed over (NaN without one)."""
        logs = {name: sink.FindLog(self.context) for name, sink in self.loggers.items()}
        N = min(len(log.sample_times()) for log in logs.values())
        t = logs["robot_state"].sample_times()[:N]
        data = {name: log.data().T[:N] for name, log in logs.items()}
        if "f_tip_W" not in data and np.all(np.isfinite(data["x_trocar_W"])):
            data["f_tip_W"] = np.zeros((N, 3))  # a simulated set-up without tissue or scripted forces
        return signals_npz(self.station, t, data)

    def report(self) -> dict:
        """metrics.json's ``franka`` record."""
        out = dict(self.counts, config=dataclasses.asdict(self.config))
        out["stop"] = None if self.stop is None else dict(kind=self.stop.kind, message=str(self.stop))
        return out


def connect_robot(host: str, config: FrankaControlConfig, station: RcmStation, out=sys.stderr):
    """A ``pylibfranka.Robot`` at ``host`` with the tool's load set (libfranka's
    ``set_load``: the controller's model of F/T sensor, IDM and instrument)."""
    if PYLIBFRANKA_MISSING:
        raise ScenarioError(PYLIBFRANKA_MISSING)
    robot = pylibfranka.Robot(host, _realtime_config(config.realtime))
    mass, com, inertia = payload_load(station)
    robot.set_load(mass, com, inertia)
    return robot
