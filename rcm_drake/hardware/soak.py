"""Hours of operation: the simulated driver and the controller as two processes over
LCM on this host (``rcm-drake soak``, docs/soak.md).

Three processes on one loopback multicast bus (``udpm://239.255.76.67:PORT?ttl=0``,
a free port per run), each reading and writing the wire without loss
(:mod:`rcm_drake.hardware.udpm_wire`):

* the **driver** (:func:`driver_process`): :class:`SimDriver` with the scenario's
  ``lcm.faults``; after each status period it sends ``SOAK_TICK`` (k, t, its
  counters) and waits for the controller's ``SOAK_ACK`` of that tick (lock step: the
  controller's step is done and its command, if any, on the wire) and for the
  recorder's ``SOAK_LOGGED`` of tick ``k - flow_window_ticks`` (the recorder keeps
  up: no queue grows). Without a controller (killed, or silent for
  ``ack_timeout_s``) it goes on at ``outage_realtime_rate`` x real time and holds the
  last command, as drake-iiwa-driver does (position mode has no timeout);
* the **controller** (:func:`controller_process`): :class:`LcmController`; on each
  tick it handles the statuses received (a free run when none came), ticks its
  command link and answers ``SOAK_ACK``. A restarted one (``resume``) first reads a
  status, then starts from it: its command from the command in force
  (``joint_position_commanded``: no jump), its RCM from the measured shaft (FK of
  ``joint_position_measured``) and the last RCM point the killed controller reported,
  its clock from the session's time origin;
* the **recorder** (:func:`run_soak`, the parent): writes every message to the LCM log
  in pieces of bounded size, keeps the signals decimated (full rate around events:
  restarts, supervisor and sensor flags), the per-minute maxima and each process's
  memory (``/proc/PID/status`` VmRSS), kills and restarts the controller when asked,
  and on the end of the run, or the first SIGINT / SIGTERM of any of the three, writes
  the run folder of the time run so far. A second SIGINT exits at once.

The ground truth (``lcm.channels.truth``) goes out without the status's faults here
(``SimDriver(truth_faults=False)``): it is the recorder's instrument, not part of the
robot's protocol, and the controller reads it only in ``ideal``.
"""
import ctypes
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from drake import lcmt_drake_signal, lcmt_iiwa_status
from pydrake.lcm import DrakeLcm

from rcm_drake.analysis.metrics import compute_metrics, write_metrics
from rcm_drake.control.servo_model import save_servo_model
from rcm_drake.core.checks import bad, integer, positive
from rcm_drake.hardware.lcm_controller import ControllerStartError, LcmController
from rcm_drake.hardware.session import lcm_scenario
from rcm_drake.hardware.sim_driver import DriverAborted, SimDriver
from rcm_drake.hardware.udpm_wire import Bridge, RotatingLogWriter, UdpmSocket, free_port, loopback_url
from rcm_drake.lcm.messages import signal_values, status_problem
from rcm_drake.outputs.figures import write_figures
from rcm_drake.outputs.report import write_run_report
from rcm_drake.outputs.run_folder import events
from rcm_drake.plant import names
from rcm_drake.plant.robots import robot_label
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import dump_scenario, load_scenario, station_config
from rcm_drake.sim.identification import servo_model_for
from rcm_drake.sim.provenance import controller_inputs_record
from rcm_drake.sim.signals import assemble_signals

__all__ = ["SoakConfig", "validate_soak_config", "soak_scenario", "run_soak", "soak_targets", "shaft_eta",
           "driver_process", "controller_process", "TICK", "ACK", "LOGGED", "CONTROL", "RECOVERY_MM"]

#: The soak's own channels (JSON payloads): the driver's tick, the controller's
#: answer, the recorder's flow control, the recorder's orders.
TICK, ACK, LOGGED, CONTROL = "SOAK_TICK", "SOAK_ACK", "SOAK_LOGGED", "SOAK_CONTROL"
#: The restart target: the RCM error back under this (mm) within 1 s.
RECOVERY_MM = 0.5


@dataclass
class SoakConfig:
    """Settings of a soak (``rcm-drake soak`` options).

    ``minutes``: simulated minutes. ``restart_controller_at_s``: simulated times at
    which the controller is killed (SIGKILL) and started again. ``decimate``: keep
    every N-th sample in signals.npz outside full-rate windows (0: 1 up to one
    minute, else 20). ``full_rate_before_s`` / ``full_rate_after_s``: the full-rate
    window around an event (a restart: after the new controller's first command);
    at most ``max_full_rate_windows``. ``log_piece_mb`` / ``log_keep_pieces``: the LCM
    log's pieces (the first and the newest are kept). ``ack_timeout_s``: wall time the
    driver waits for the controller before it goes on alone.
    ``outage_realtime_rate``: the driver's pace without a controller (x real time).
    ``outage_s``: if set, the driver goes on alone for this much simulated time instead
    (as fast as it can), then waits for a controller: a restart that takes that long,
    whatever this machine's load.
    ``flow_window_ticks``: how far the driver may run ahead of the recorder.
    ``stop_timeout_s``: wall time the processes get to stop. ``figures``: write the
    run folder's figures."""

    minutes: float = 1.0
    restart_controller_at_s: list = field(default_factory=list)
    decimate: int = 0
    full_rate_before_s: float = 1.0
    full_rate_after_s: float = 2.0
    max_full_rate_windows: int = 64
    log_piece_mb: float = 64.0
    log_keep_pieces: int = 16
    ack_timeout_s: float = 5.0
    outage_realtime_rate: float = 1.0
    outage_s: float | None = None
    flow_window_ticks: int = 20
    stop_timeout_s: float = 30.0
    figures: bool = True


def validate_soak_config(c: SoakConfig, where: str = "soak") -> None:
    positive(f"{where}.minutes", c.minutes)
    for i, t in enumerate(c.restart_controller_at_s):
        if not (isinstance(t, (int, float)) and 0 < t < c.minutes * 60):
            bad(f"{where}.restart_controller_at_s[{i}]", t, f"a time in (0, {c.minutes * 60:g}) s")
    integer(f"{where}.decimate", c.decimate, 0, 10000)
    if c.outage_s is not None:
        positive(f"{where}.outage_s", c.outage_s)
    for name in ("full_rate_before_s", "full_rate_after_s", "log_piece_mb", "ack_timeout_s",
                 "outage_realtime_rate", "stop_timeout_s"):
        positive(f"{where}.{name}", getattr(c, name))
    integer(f"{where}.max_full_rate_windows", c.max_full_rate_windows, 0, 100000)
    integer(f"{where}.log_keep_pieces", c.log_keep_pieces, 2, 100000)
    integer(f"{where}.flow_window_ticks", c.flow_window_ticks, 1, 100000)


def soak_scenario(path, overrides=(), minutes: float = 1.0):
    """The scenario of a soak: the file with ``overrides`` and ``duration_s`` set to
    ``minutes``, its control period the driver's status period."""
    s = load_scenario(path, overrides=[*overrides, f"duration_s={minutes * 60.0!r}"])
    return lcm_scenario(s)


# --- signals and stops in the processes ------------------------------------------------

class _Stop:
    """The first SIGINT / SIGTERM asks for a clean stop; a second SIGINT exits at once
    (``on_second()`` first, e.g. to kill the children and flush a file)."""

    def __init__(self, on_second=None):
        self.requested = None
        self.on_second = on_second

    def install(self):
        signal.signal(signal.SIGINT, self._handle)
        signal.signal(signal.SIGTERM, self._handle)
        return self

    def _handle(self, signum, _frame):
        if self.requested is not None and signum == signal.SIGINT:
            if self.on_second is not None:
                self.on_second()
            os._exit(130)
        if self.requested is None:
            self.requested = signal.Signals(signum).name


def _encode(obj) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


def _wire_record(wire: UdpmSocket) -> dict:
    return dict(sent=dict(wire.sent), received=dict(wire.received), gaps=dict(wire.gaps))


def driver_process(s, url: str, config: SoakConfig, out=sys.stderr) -> int:
    """The driver's process (see the module docstring). Returns the exit code."""
    stop = _Stop().install()
    ch = s.lcm.channels
    bus = DrakeLcm("memq://")
    wire = UdpmSocket(url, channels={ch.command, ACK, LOGGED, CONTROL})
    driver = SimDriver(s, bus, truth_faults=False)
    bridge = Bridge(bus, wire, outgoing=(ch.status, ch.ft, ch.truth), incoming=(ch.command,))
    T = driver.period
    n_ticks = driver.n_invalid + int(round(s.duration_s / T)) + 1
    st = dict(k=-1, ack=-2, logged=-2, present=False, pid=None, dead=set(), stop=None, absent_t=0.0, repeats=0,
              next_repeat=0.0)
    events = []

    def handle(messages):
        for channel, data, _ in bridge.deliver(messages):
            m = json.loads(data)
            if channel == ACK:
                if m["pid"] in st["dead"]:
                    continue
                if m["pid"] != st["pid"] or not st["present"]:
                    # a (new) controller: lock step again from the tick in hand on
                    st["pid"], st["ack"], st["present"] = m["pid"], max(m["k"], st["k"]), True
                else:
                    st["ack"] = max(st["ack"], m["k"])
            elif channel == LOGGED:
                st["logged"] = max(st["logged"], m["k"])
            elif channel == CONTROL:
                if m.get("stop"):
                    st["stop"] = "recorder"
                if m.get("controller_down"):
                    st["present"], st["absent_t"] = False, driver.t
                    st["dead"].add(m.get("pid"))

    def tick_message(k, t, final=False, reason=None):
        return _encode(dict(k=k, t=t, final=final, reason=reason, pid=os.getpid(), counts=driver.counts,
                            status_repeats=st["repeats"],
                            links=driver.link.stats if driver.link is not None else {}, wire=_wire_record(wire),
                            events=events[-4:]))

    # Hello: wait for the recorder and the controller (they answer tick -1).
    next_hello = 0.0
    while not (st["present"] and st["logged"] >= -1):
        if stop.requested or st["stop"]:
            wire.send(TICK, tick_message(-1, None, final=True, reason=stop.requested or st["stop"]))
            return 0
        if time.monotonic() >= next_hello:
            wire.send(TICK, tick_message(-1, None))
            next_hello = time.monotonic() + 0.2
        handle(wire.recv(0.05))
    code, reason = 0, "end"
    due = time.monotonic()
    k = -1
    try:
        for k in range(n_ticks):
            t = driver.step()
            st["k"] = k
            bridge.flush()
            last = k == n_ticks - 1
            wire.send(TICK, tick_message(k, t, final=last, reason="end" if last else None))
            if last:
                break
            due += T / config.outage_realtime_rate
            deadline = time.monotonic() + config.ack_timeout_s
            while True:
                now = time.monotonic()
                if st["present"]:
                    acked = st["ack"] >= k
                elif config.outage_s is not None:  # alone for outage_s, then wait for a controller
                    acked = t - st["absent_t"] < config.outage_s - 1e-9
                    if not acked and now >= st["next_repeat"] and ch.status in bridge.last:
                        # the world waits; the status goes on (a new controller starts from it)
                        wire.send(ch.status, bridge.last[ch.status])
                        st["repeats"] += 1
                        st["next_repeat"] = now + 0.02
                else:
                    acked = now >= due
                if acked and st["logged"] >= k - config.flow_window_ticks:
                    break
                if stop.requested or st["stop"]:
                    break
                if st["present"] and now > deadline:
                    st["present"], st["absent_t"] = False, t
                    events.append(dict(t=t, event="controller_silent",
                                       reason=f"no answer in {config.ack_timeout_s:g} s: the driver goes on alone, "
                                              "holding the last command"))
                handle(wire.recv(0.001 if not st["present"] else 0.05))
            if st["present"]:
                due = time.monotonic()
            if stop.requested or st["stop"]:
                reason = stop.requested or st["stop"]
                wire.send(TICK, tick_message(k, t, final=True, reason=reason))
                break
    except DriverAborted as e:
        print(f"rcm-drake soak driver: error: {e}", file=out)
        wire.send(TICK, tick_message(k, driver.t, final=True, reason="driver_aborted"))
        code, reason = 1, "driver_aborted"
    # The controller's answer to the last tick (its last command comes before it), then
    # the final counts.
    end = time.monotonic() + 1.0
    while st["present"] and st["ack"] < k and time.monotonic() < end:
        handle(wire.recv(0.05))
    wire.send(TICK, tick_message(k, driver.t, final=True, reason=reason))
    print(f"rcm-drake soak driver: stopped at t = {driver.t:.3f} s ({reason}); {json.dumps(driver.counts)}",
          file=out)
    return code


def _first_status(url, channel, n, stop, timeout_s=60.0):
    """The first usable status on the wire (a restart reads where the robot is)."""
    wire = UdpmSocket(url, channels={channel})
    try:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not stop.requested:
            for _, data, _ in wire.recv(0.2):
                msg = lcmt_iiwa_status.decode(data)
                if status_problem(msg, n) is None:
                    return msg
        raise ControllerStartError(f"no usable {channel} within {timeout_s:g} s: nothing to restart from")
    finally:
        wire.close()


def shaft_eta(station, q, x_rcm_W, ik_config) -> float:
    """eta of the point of the shaft (at joint positions ``q``, the control plant's FK)
    nearest ``x_rcm_W``, clamped to ``(ik.eta_min, ik.eta_max)``."""
    x_ee, x_ins = _shaft_points(station)(np.asarray(q, float))
    d = x_ins - x_ee
    eta = float(np.dot(np.asarray(x_rcm_W, float) - x_ee, d) / np.dot(d, d))
    return min(max(eta, ik_config.eta_min), ik_config.eta_max)


def _shaft_points(station):
    """``f(q) -> (x_ee_W, x_ins_W)`` on the station's control plant (one context)."""
    plant = station.control_plant
    robot = station.control_handles.robot
    pc = plant.CreateDefaultContext()
    shaft = plant.GetBodyByName(names.SHAFT)
    L = plant.GetFrameByName(names.INS).GetFixedPoseInBodyFrame().translation()[2]

    def f(q):
        plant.SetPositions(pc, robot, q)
        X = plant.EvalBodyPoseInWorld(pc, shaft)
        p = X.translation()
        return p, p + X.rotation().matrix()[:, 2] * L
    return f


def controller_process(s, url: str, config: SoakConfig, resume_path=None, out=sys.stderr) -> int:
    """The controller's process (see the module docstring). Returns the exit code."""
    stop = _Stop().install()
    ch = s.lcm.channels
    station = resume = None
    started_at = time.time()
    if resume_path is not None:
        info = json.loads(Path(resume_path).read_text())
        station = RcmStation(station_config(s))
        msg = _first_status(url, ch.status, len(station.q0), stop)
        # The start pose of a restart is where the robot is held: the command in force.
        station.q0 = np.asarray(msg.joint_position_commanded, float)
        resume = dict(utime0=info["utime0"],
                      eta=shaft_eta(station, msg.joint_position_measured, info["x_rcm_W"], s.ik))
    bus = DrakeLcm("memq://")
    controller = LcmController(s, bus, station=station, resume=resume, warn=lambda text: print(text, file=out))
    incoming = [ch.status, ch.ft] + ([ch.truth] if controller.truth_channel else [])
    wire = UdpmSocket(url, channels={*incoming, TICK, CONTROL})
    bridge = Bridge(bus, wire, outgoing=(ch.command, ch.telemetry), incoming=incoming)
    wire.send(ACK, _encode(dict(k=-1, pid=os.getpid(), hello=True)))  # here (a waiting driver goes on)
    first = dict(t=None)
    last_k = -1
    reason = None
    code = 0
    try:
        while reason is None:
            if stop.requested:
                reason = stop.requested
                break
            for channel, data, _ in bridge.deliver(wire.recv(0.2)):
                m = json.loads(data)
                if channel == CONTROL:
                    if m.get("stop"):
                        reason = "recorder"
                    continue
                k, t = m["k"], m["t"]
                if k > last_k:  # (a stopping driver repeats its last tick)
                    last_k = k
                    controller.poll()
                    if not controller.received_this_poll:
                        controller.free_run()
                    if controller.link is not None:
                        controller.link.tick(t)
                    bridge.flush()
                    if controller.started and first["t"] is None:
                        first["t"] = controller.t
                wire.send(ACK, _encode(dict(
                    k=k, pid=os.getpid(), resumed=resume is not None, started_t=first["t"],
                    boot_s=round(time.time() - started_at, 3) if first["t"] is not None else None,
                    t=controller.t, counts=controller.counts,
                    links=controller.link.stats if controller.link is not None else {},
                    wire=_wire_record(wire), events=controller.events[-4:])))
                if m.get("final"):
                    reason = m.get("reason") or "end"
                    break
    except ControllerStartError as e:
        print(f"rcm-drake soak controller: error: {e}", file=out)
        code, reason = 1, "start_error"
    print(f"rcm-drake soak controller: stopped at t = {controller.t:.3f} s ({reason}); "
          f"{json.dumps(controller.counts)}", file=out)
    return code


# --- the recorder ----------------------------------------------------------------------

def _rss_mb(pid) -> float | None:
    """VmRSS of a process (MB), None if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        return None
    return None


def _set_parent_death_signal():
    """In a child before exec: SIGTERM when the recorder dies (Linux prctl)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class _Recorder:
    """What the recorder keeps from the messages: per tick the ground truth (every
    tick: the per-minute maxima and the restart figures at full rate) joined with
    the controller's telemetry of that tick and the last status (the rows of
    signals.npz, decimated outside full-rate windows)."""

    LAG = 8  # ticks after which a tick's row is complete

    def __init__(self, s, station, config: SoakConfig):
        self.s, self.station, self.config = s, station, config
        self.T = s.control_period_s
        ch = s.lcm.channels
        self.ch = ch
        self.n = len(station.q0)
        self.decimate = config.decimate or (1 if config.minutes <= 1.0 else 20)
        self.fk = _shaft_points(station)
        self.utime0 = None
        self.truth = {}  # k -> values
        self.telemetry = {}  # k -> values
        self.last_status = None  # (q_commanded, q_measured, v_measured)
        self.status_at = {}  # k -> q_commanded (the last few ticks)
        self.last_x_rcm = None
        self.ring = []  # full-rate rows of the last full_rate_before_s
        self.kept = {}  # k -> row
        self.windows = []  # [start, end] (s)
        self.minutes = []
        self._minute = None
        self.last_supervisor = None
        self.series = {}  # restart index -> list of (t, rcm_error_mm)
        self.restarts = []
        self.commands_seen = {}  # k -> last IIWA_COMMAND position
        self.max_step_rad = 0.0
        self._last_q_cmd = None
        self.rss = {}

    # messages
    def on_message(self, channel, data):
        ch = self.ch
        if channel == ch.truth:
            v = signal_values(lcmt_drake_signal.decode(data))
            u = int(v["utime"][0])
            if u < 0:
                return
            if self.utime0 is None:
                self.utime0 = u
            k = int(round((u - self.utime0) * 1e-6 / self.T))
            self.truth[k] = v
            self._on_truth(k, v)
        elif channel == ch.telemetry:
            msg = lcmt_drake_signal.decode(data)
            k = int(round(msg.timestamp * 1e-3 / self.T))
            v = signal_values(msg)
            self.telemetry[k] = v
            self.last_x_rcm = v["x_rcm_W"].tolist()
        elif channel == ch.status:
            msg = lcmt_iiwa_status.decode(data)
            if msg.utime >= 0 and self.utime0 is not None:
                k = int(round((msg.utime - self.utime0) * 1e-6 / self.T))
                self.last_status = (np.array(msg.joint_position_commanded),
                                    np.concatenate([msg.joint_position_measured, msg.joint_velocity_estimated]))
                self.status_at[k] = self.last_status

    def _on_truth(self, k, v):
        t = k * self.T
        x_ee, x_ins = self.fk(v["q"])
        d = (x_ins - x_ee) / np.linalg.norm(x_ins - x_ee)
        r = v["x_trocar_W"] - x_ee
        err_mm = 1e3 * float(np.linalg.norm(r - np.dot(r, d) * d))
        force = float(np.linalg.norm(v["f_port_W"]))
        # (the run's last tick, at duration_s, belongs to the last minute)
        minute = min(int(t // 60.0), max(0, math.ceil(self.s.duration_s / 60.0 - 1e-9) - 1))
        if self._minute is None or minute != self._minute["minute"] - 1:
            self._close_minute()
            self._minute = dict(minute=minute + 1, t_start_s=t, rcm_error_mm_max=0.0, rcm_error_mm_rms=0.0,
                                port_force_N_max=0.0, samples=0, rcm_point_along_shaft_mm=0.0, _along_n=0)
        m = self._minute
        if self.last_x_rcm is not None:  # the controller's RCM point along the shaft from the trocar
            m["rcm_point_along_shaft_mm"] += 1e3 * float(np.dot(np.asarray(self.last_x_rcm) - v["x_trocar_W"], d))
            m["_along_n"] += 1
        m["rcm_error_mm_max"] = max(m["rcm_error_mm_max"], err_mm)
        m["rcm_error_mm_rms"] += err_mm * err_mm  # (a sum of squares until the minute closes)
        m["port_force_N_max"] = max(m["port_force_N_max"], force)
        m["samples"] += 1
        m["t_end_s"] = t
        for i, r in enumerate(self.restarts):
            if r.get("_track") and t >= r["t_s"]:
                self.series.setdefault(i, []).append((t, err_mm))
                if r.get("_first_t") is not None and t > r["_first_t"] + self.config.full_rate_after_s:
                    r["_track"] = False

    def _close_minute(self, rss=None):
        if self._minute is not None:
            self._minute["rss_mb"] = dict(rss or self.rss)
            self._minute["rcm_error_mm_rms"] = math.sqrt(self._minute["rcm_error_mm_rms"] / self._minute["samples"])
            along_n = self._minute.pop("_along_n")
            self._minute["rcm_point_along_shaft_mm"] = (self._minute["rcm_point_along_shaft_mm"] / along_n
                                                        if along_n else None)
            self.minutes.append(self._minute)
            self._minute = None

    def set_rss(self, rss: dict):
        self.rss = rss

    def open_window(self, t0, t1):
        if len(self.windows) < self.config.max_full_rate_windows:
            self.windows.append([t0, t1])
            for row_k, row in self.ring:
                if row_k * self.T >= t0:
                    self.kept[row_k] = row

    def on_tick(self, k):
        """Tick k of the driver: complete the rows of tick k - LAG."""
        j = k - self.LAG
        truth = self.truth.pop(j, None)
        tel = self.telemetry.pop(j, None)
        for old in [x for x in self.truth if x < j]:
            self.truth.pop(old)
        for old in [x for x in self.telemetry if x < j]:
            self.telemetry.pop(old)
        for old in [x for x in self.status_at if x < j - self.LAG]:
            self.status_at.pop(old)
        if truth is None or tel is None or j < 0:
            return
        t = j * self.T
        q_cmd = tel["robot_desired_state"][: self.n]
        if self._last_q_cmd is not None and self._last_q_cmd[0] == j - 1:
            self.max_step_rad = max(self.max_step_rad, float(np.max(np.abs(q_cmd - self._last_q_cmd[1]))))
        self._last_q_cmd = (j, q_cmd)
        # the status of tick j (else the last one before it: a lost status; the controller held it too)
        status = next((self.status_at[i] for i in range(j, j - self.LAG, -1) if i in self.status_at),
                      self.last_status)
        if status is None:
            return
        row = dict(truth=truth, tel=tel, status=status)
        for i, r in enumerate(self.restarts):
            if r.get("_first_t") is not None and abs(t - r["_first_t"]) < 1e-9:
                r["_held_at_first"] = status[0]
                r["_q_meas_at_first"] = status[1][: self.n]
                r["_q_state_first"] = q_cmd
            if r.get("_first_t") is not None and abs(t - r["_first_t"] - self.T) < 1e-9:
                r["_q_cmd_second"] = q_cmd
                r["_qdot_cmd_second"] = tel["robot_desired_state"][self.n:]
        # (the sensor's stale flag, which every lost F/T message raises, opens none)
        sup = tuple(tel["supervisor_status"].tolist()) if "supervisor_status" in tel else None
        if self.last_supervisor is not None and sup != self.last_supervisor:
            self.open_window(t - self.config.full_rate_before_s, t + self.config.full_rate_after_s)
        self.last_supervisor = sup
        self.ring.append((j, row))
        while self.ring and self.ring[0][0] * self.T < t - self.config.full_rate_before_s:
            self.ring.pop(0)
        if j % self.decimate == 0 or any(a <= t <= b for a, b in self.windows):
            self.kept[j] = row

    def flush(self):
        """At the end: the rows of the ticks still pending."""
        last = max(list(self.truth) + list(self.telemetry) + [-1])
        for k in range(last - self.LAG - 2, last + self.LAG + 1):
            self.on_tick(k + self.LAG)
        self._close_minute()

    def signals(self) -> dict:
        ks = sorted(self.kept)
        if not ks:
            return {}
        n = self.n
        rows = [self.kept[k] for k in ks]
        t = np.array([k * self.T for k in ks])
        plant = dict(
            robot_state=np.array([np.concatenate([r["truth"]["q"], r["truth"]["v"]]) for r in rows]),
            x_trocar_W=np.array([r["truth"]["x_trocar_W"] for r in rows]),
            f_port_W=np.array([r["truth"]["f_port_W"] for r in rows]),
            f_tip_W=np.array([r["truth"]["f_tip_W"] for r in rows]),
            port_point_W=np.array([r["truth"]["port_point_W"] for r in rows]),
            robot_acceleration=np.array([r["truth"]["vdot"] for r in rows]),
            ft_wrench_S=np.array([r["truth"]["ft_true_S"] for r in rows]),
            position_commanded=np.array([r["status"][0] for r in rows]),
            robot_state_measured=np.array([r["status"][1] for r in rows]),
        )
        control = {}
        sizes = dict(f_rcm_hat_W=3, f_ins_hat_W=3, f_rcm_case1_W=3, f_rcm_case2_W=3, x_rcm_W=3, gamma_hat=1,
                     eta=1, case=1, estimate_held=1, lateral_force=1, robot_desired_state=2 * n, tip_desired=6)
        for name, size in sizes.items():
            control[name] = np.array([r["tel"][name] for r in rows]).reshape(len(rows), size)
        for name in ("f_rcm_selected_W", "supervisor_status", "sensor_status", "robot_acceleration_used"):
            if all(name in r["tel"] for r in rows):
                control[name] = np.array([r["tel"][name] for r in rows])
        return assemble_signals(self.station, t, plant, control)


def _spawn(role, scenario_path, overrides, minutes, url, out_dir, config, resume=None):
    cmd = [sys.executable, "-m", "rcm_drake.cli", "soak-process", role, str(scenario_path), "--lcm", url,
           "--minutes", repr(minutes), "--ack-timeout", repr(config.ack_timeout_s),
           "--outage-realtime-rate", repr(config.outage_realtime_rate),
           *(["--outage-s", repr(config.outage_s)] if config.outage_s is not None else []),
           "--flow-window", str(config.flow_window_ticks)]
    for o in overrides:
        cmd += ["--set", o]
    if resume is not None:
        cmd += ["--resume", str(resume)]
    err = open(Path(out_dir) / f"{role}.stderr.txt", "ab")
    return subprocess.Popen(cmd, stdout=err, stderr=err, stdin=subprocess.DEVNULL, start_new_session=True,
                            preexec_fn=_set_parent_death_signal)


def _sum_counts(items) -> dict:
    out = {}
    for d in items:
        for k, v in d.items():
            if isinstance(v, (int, float)):
                out[k] = out.get(k, 0) + v
    return out


def run_soak(scenario_path, out_dir, config: SoakConfig, overrides=(), progress: bool = True,
             out=sys.stderr) -> dict:
    """Run a soak (see the module docstring) and write its run folder in ``out_dir``
    (scenario.yaml, signals.npz, metrics.json, soak.json, session.NNN.lcmlog, the
    figures, index.html). Returns the soak.json record."""
    validate_soak_config(config)
    s = soak_scenario(scenario_path, overrides, config.minutes)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in ("resume.json", "soak.json", "driver.stderr.txt", "controller.stderr.txt"):
        (out_dir / old).unlink(missing_ok=True)
    url = loopback_url(free_port())
    wire = UdpmSocket(url)
    log = RotatingLogWriter(out_dir, "session", piece_bytes=int(config.log_piece_mb * (1 << 20)),
                            keep_pieces=config.log_keep_pieces)
    station = RcmStation(station_config(s))
    # The servo model, identified once at the start pose and used by every controller
    # (a restart cannot excite the joints with the instrument in the port).
    servo = servo_model_for(s.controller_inputs, s.control_period_s, station)
    if servo is not None and s.controller_inputs.servo_model in ("identified", "nominal"):
        path = save_servo_model(servo, out_dir / "servo_model.yaml").resolve()
        overrides = [*overrides, f"controller_inputs.servo_model={path}"]
    rec = _Recorder(s, station, config)
    procs = {}

    def kill_all():
        for p in procs.values():
            if p.poll() is None:
                p.kill()
        log.close()

    stop = _Stop(on_second=kill_all).install()
    wall0 = time.monotonic()
    procs["driver"] = _spawn("driver", scenario_path, overrides, config.minutes, url, out_dir, config)
    procs["controller"] = _spawn("controller", scenario_path, overrides, config.minutes, url, out_dir, config)
    if progress:
        print(f"rcm-drake soak: {robot_label(s.robot)}, {s.controller}, {config.minutes:g} min simulated on {url} "
              f"(driver pid {procs['driver'].pid}, controller pid {procs['controller'].pid})", file=out, flush=True)
    incarnations = {}  # controller pid -> its last ACK
    todo = sorted(config.restart_controller_at_s)
    st = dict(final_k=None, final_reason=None, final_deadline=None, done=False, last_tick={}, next_rss=0.0,
              progress=-1)

    def handle(channel, data, wall):
        log.write(channel, data, int(wall * 1e6))
        if channel == TICK:
            m = json.loads(data)
            st["last_tick"] = m
            k = m["k"]
            wire.send(LOGGED, _encode(dict(k=k)))
            if m.get("final") and st["final_k"] is None:
                st["final_k"], st["final_reason"] = k, m.get("reason") or "end"
                st["final_deadline"] = time.monotonic() + 10.0
            t = m["t"]
            if k < 0 or t < 0:
                return
            rec.on_tick(int(round(t / rec.T)))
            if t >= st["next_rss"]:
                rec.set_rss({role: _rss_mb(p.pid) for role, p in procs.items()})
                st["next_rss"] = t + 1.0
            if todo and t >= todo[0] - 1e-9 and st["final_k"] is None and not stop.requested:
                todo.pop(0)
                rec.restarts.append(_restart(rec, procs, wire, out_dir, scenario_path, overrides, config, url, t, k))
            if progress:
                pct = int(100 * t / s.duration_s)
                if pct // 10 > st["progress"]:
                    st["progress"] = pct // 10
                    print(f"  {pct:3d}%  t = {t:.1f} / {s.duration_s:g} s, {time.monotonic() - wall0:.0f} s wall",
                          file=out, flush=True)
        elif channel == ACK:
            m = json.loads(data)
            incarnations[m["pid"]] = m
            for r in rec.restarts:
                if r["pid_new"] == m["pid"] and r.get("_first_t") is None and m.get("started_t") is not None:
                    r["_first_t"] = m["started_t"]
                    r["boot_s"] = m.get("boot_s")
                    rec.open_window(m["started_t"] - config.full_rate_before_s,
                                    m["started_t"] + config.full_rate_after_s)
            if st["final_k"] is not None and m["k"] >= st["final_k"]:
                st["done"] = True
        elif channel not in (LOGGED, CONTROL):
            rec.on_message(channel, data)

    reason = None
    try:
        while reason is None:
            for item in wire.recv(0.2):
                handle(*item)
            if st["done"]:
                reason = st["final_reason"]
            elif stop.requested:
                reason = stop.requested
            elif st["final_k"] is not None:
                if time.monotonic() > st["final_deadline"] or procs["controller"].poll() is not None:
                    reason = st["final_reason"]
            elif procs["driver"].poll() is not None:
                reason = "driver_exited"
            elif procs["controller"].poll() is not None:
                reason = "controller_exited"
    finally:
        # stop the processes, then take the messages still on the wire
        todo.clear()
        wire.send(CONTROL, _encode(dict(stop=True)))
        end = time.monotonic() + config.stop_timeout_s
        for p in procs.values():
            while p.poll() is None and time.monotonic() < end:
                for item in wire.recv(0.05):
                    handle(*item)
            if p.poll() is None:
                p.kill()
                p.wait()
        for item in wire.recv(0.2):
            handle(*item)
        log.close()
    last_tick = st["last_tick"]
    wall = time.monotonic() - wall0
    rec.flush()
    return _write_folder(s, rec, out_dir, config, reason, wall, log, wire, last_tick, incarnations, procs, url)


def _restart(rec, procs, wire, out_dir, scenario_path, overrides, config, url, t, k) -> dict:
    """Kill the controller (SIGKILL) and start a new one that resumes from the robot."""
    resume = out_dir / "resume.json"
    resume.write_text(json.dumps(dict(utime0=rec.utime0, x_rcm_W=rec.last_x_rcm, t_s=t)))
    old = procs["controller"]
    old.kill()
    old.wait()
    wire.send(CONTROL, _encode(dict(controller_down=True, pid=old.pid)))
    procs["controller"] = new = _spawn("controller", scenario_path, overrides, config.minutes, url, out_dir, config,
                                       resume=resume)
    r = dict(t_s=t, k=k, pid_old=old.pid, pid_new=new.pid, _track=True, _first_t=None)
    rec.open_window(t - config.full_rate_before_s, math.inf)
    return r


def _restart_record(rec, r) -> dict:
    """A restart's figures (soak.json ``restarts``), from the full-rate rows."""
    out = {k: v for k, v in r.items() if not k.startswith("_")}
    first = r.get("_first_t")
    out["first_command_t_s"] = first
    if first is None:
        out["completed"] = False
        return out
    out["completed"] = True
    out["outage_s"] = first - r["t_s"]
    resolution = rec.s.controller_inputs.position_resolution_rad
    held = r.get("_held_at_first")
    if held is not None and r.get("_q_cmd_second") is not None:
        q2, qd2 = r["_q_cmd_second"], r["_qdot_cmd_second"]
        # the first command, less the motion it carries (qdot T): where the controller started
        out["command_jump_rad"] = float(np.max(np.abs(q2 - rec.T * qd2 - held)))
        out["first_step_rad"] = float(np.max(np.abs(q2 - held)))
        out["measured_vs_held_rad"] = float(np.max(np.abs(r["_q_meas_at_first"] - held)))
    out["encoder_resolution_rad"] = resolution
    series = rec.series.get(rec.restarts.index(r), [])
    during = [e for t, e in series if t < first]
    after = [(t - first, e) for t, e in series if t >= first]
    out["rcm_error_mm_max_outage"] = max(during) if during else None
    out["rcm_error_mm_at_first_command"] = after[0][1] if after else None
    above = [dt for dt, e in after if e >= RECOVERY_MM]
    out["back_under_mm"] = RECOVERY_MM
    out["back_under_s"] = (max(above) + rec.T if above else 0.0) if after else None
    late = [e for dt, e in after if dt >= 1.0]
    out["rcm_error_mm_max_1s_on"] = max(late) if late else None
    out["observed_until_s"] = after[-1][0] if after else None
    return out


def _message_record(s, last_tick, incarnations, wire) -> dict:
    """``messages`` of soak.json: per channel what the sender's fault link took
    (sent), dropped (the fault model) and delivered (put on the wire), and what each
    receiver's socket got and found missing from the sender's sequence (gaps)."""
    ch = s.lcm.channels
    ctrl = list(incarnations.values())
    d_links = last_tick.get("links", {})
    d_wire = last_tick.get("wire", {})
    c_links = {}
    for m in ctrl:
        for name, st in m.get("links", {}).items():
            acc = c_links.setdefault(name, {})
            for key, v in st.items():
                acc[key] = acc.get(key, 0) + v
    c_wire_received = _sum_counts(m.get("wire", {}).get("received", {}) for m in ctrl)
    c_wire_gaps = _sum_counts(m.get("wire", {}).get("gaps", {}) for m in ctrl)
    c_wire_sent = _sum_counts(m.get("wire", {}).get("sent", {}) for m in ctrl)
    out = {}
    for name, sender, links, sent_wire, receiver, rx, gaps in (
            (ch.status, "driver", d_links, d_wire.get("sent", {}), "controller", c_wire_received, c_wire_gaps),
            (ch.ft, "driver", d_links, d_wire.get("sent", {}), "controller", c_wire_received, c_wire_gaps),
            (ch.truth, "driver", d_links, d_wire.get("sent", {}), None, {}, {}),
            (ch.command, "controller", c_links, c_wire_sent, "driver", d_wire.get("received", {}),
             d_wire.get("gaps", {})),
            (ch.telemetry, "controller", c_links, c_wire_sent, None, {}, {})):
        st = links.get(name)
        delivered = sent_wire.get(name, 0)
        repeats = last_tick.get("status_repeats", 0) if name == ch.status else 0
        delivered -= repeats
        rec = dict(sender=sender, sent=st["sent"] if st else delivered, dropped=st["dropped"] if st else 0,
                   delivered=delivered, received={"recorder": wire.received.get(name, 0) - repeats},
                   wire_gaps={"recorder": wire.gaps.get(name, 0)})
        if repeats:
            rec["repeated_while_waiting"] = repeats  # the last status again while the world waited
        if receiver:
            rec["received"][receiver] = rx.get(name, 0)
            rec["wire_gaps"][receiver] = gaps.get(name, 0)
            # on the wire while no controller ran (between a kill and the new one's socket)
            rec["not_received_while_restarting"] = delivered - rx.get(name, 0) - gaps.get(name, 0)
        out[name] = rec
    out["counted_by"] = ("the fault links' own counters (rcm_drake/lcm/links.FaultyLink.stats: sent, dropped) "
                         "and the soak's wire sockets (rcm_drake/hardware/udpm_wire.UdpmSocket: delivered = "
                         "datagrams put on the wire, received, wire_gaps = datagrams missing from a sender's "
                         "sequence); a controller's counts are summed over its restarts, and what was on the "
                         "wire while no controller ran is not received by one")
    return out


def soak_targets(record: dict) -> dict:
    """The soak's targets from a soak.json record: ``rcm_error_mm_max_vs_first_minute``
    and ``rcm_error_mm_rms_vs_first_minute`` (the largest |x_i / x_1 - 1| over the full
    minutes after the first),
    ``rss_growth_after_minute_5`` (per process, the last full minute's VmRSS over
    minute 5's, less 1; None before six minutes), ``lost_beyond_fault_model`` (per
    channel, delivered messages the recorder or the receiver did not get, outside
    a controller's restarts, plus wire gaps)."""
    full = [m for m in record["per_minute"] if m["samples"] >= 60.0 / 0.005 - 1]
    out = dict(full_minutes=len(full))
    if len(full) >= 2:
        for key in ("rcm_error_mm_max", "rcm_error_mm_rms"):
            first = full[0][key]
            out[f"{key}_vs_first_minute"] = max(abs(m[key] / first - 1) for m in full[1:])
    if len(full) >= 6:
        m5, last = full[4]["rss_mb"], full[-1]["rss_mb"]
        out["rss_growth_after_minute_5"] = {k: last[k] / m5[k] - 1 for k in m5 if m5[k] and last.get(k)}
    lost = {}
    for name, c in record["messages"].items():
        if not isinstance(c, dict):
            continue
        n = sum(c["wire_gaps"].values()) + max(0, c["delivered"] - c["received"]["recorder"])
        for who, got in c["received"].items():
            # (a restarted controller misses what came while it was down: not counted)
            if who != "recorder" and (who == "driver" or not record["restarts"]):
                n += max(0, c["delivered"] - got)
        lost[name] = n
    out["lost_beyond_fault_model"] = lost
    return out


def _write_folder(s, rec, out_dir, config, reason, wall, log, wire, last_tick, incarnations, procs, url) -> dict:
    signals = rec.signals()
    restarts = [_restart_record(rec, r) for r in rec.restarts]
    lost = _message_record(s, last_tick, incarnations, wire)
    record = dict(
        scenario=str(s.controller), minutes_asked=config.minutes, reason=reason,
        t_end_s=float(signals["t"][-1]) if signals else None, wall_s=round(wall, 3), url=url,
        decimate=rec.decimate, full_rate_windows=[[a, b if math.isfinite(b) else None] for a, b in rec.windows],
        samples=int(len(signals["t"])) if signals else 0,
        per_minute=rec.minutes, messages=lost,
        log_bytes=log.bytes_written, log_bytes_on_disk=log.bytes_on_disk(),
        log_pieces=[p.name for p in log.pieces if p.exists()], log_pieces_deleted=log.pieces_deleted,
        log_piece_mb=config.log_piece_mb, restarts=restarts,
        max_command_step_rad=rec.max_step_rad, driver_events=last_tick.get("events", []),
        exit_codes={role: p.returncode for role, p in procs.items()})
    record["targets"] = soak_targets(record)
    (out_dir / "soak.json").write_text(json.dumps(record, indent=1, default=float))
    (out_dir / "scenario.yaml").write_text(dump_scenario(s))
    if signals:
        np.savez_compressed(out_dir / "signals.npz", **signals)
        t = signals["t"]
        metrics = compute_metrics(signals, sim_s=float(t[-1] - t[0]) if len(t) > 1 else 0.0, wall_s=wall)
        ev = events(s, signals) if "supervisor_status" in signals else []
        for r in restarts:
            ev.append(dict(t=r["t_s"], event="controller_restart",
                           reason=f"the controller was killed (SIGKILL) and started again; its first command at "
                                  f"t = {r['first_command_t_s']} s" if r["completed"] else
                                  "the controller was killed (SIGKILL); the run ended before the new one commanded"))
        metrics["events"] = sorted(ev, key=lambda e: e["t"])
        metrics["inputs"] = controller_inputs_record(s)
        metrics["soak"] = {k: record[k] for k in ("reason", "t_end_s", "decimate", "samples")}
        write_metrics(out_dir / "metrics.json", metrics)
        if config.figures:
            write_figures(signals, out_dir, title=f"{robot_label(s.robot)}, {s.controller}, soak over LCM")
        write_run_report(out_dir, s, metrics)
    return record
