"""The run folder's ``signals.npz`` arrays, built in one place (:func:`signals_npz`)
from logged data: the closed loop's own loggers (:func:`collect_signals`) or the two
sides of an LCM run (the drivers' and the controller's loggers, a log's messages:
:func:`assemble_signals`). The names are those of the closed loop's ``LOGGED``."""
import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Multiplexer, VectorLogSink

from rcm_drake.plant import names

__all__ = ["shaft_kinematics", "tool_kinematics", "signals_npz", "collect_signals",
           "assemble_signals", "GROUND_TRUTH_SIGNALS", "SignalLogger", "LoggedSignal"]

#: Signals only the plant (or a simulated driver's truth channel) provides (NaN without).
GROUND_TRUTH_SIGNALS = ("x_trocar_W", "f_port_W", "f_tip_W", "port_point_W")
#: Logged signals kept as they are read, but a scalar per sample: (N,) in signals.npz.
SCALAR_SIGNALS = ("gamma_hat", "eta", "case", "estimate_held", "lateral_force")
#: Logged signals that signals.npz carries in another form (q, v, q_cmd, x_ins_desired_W...).
RAW_SIGNALS = ("robot_state", "tip_desired", "robot_desired_state")


def shaft_kinematics(station, robot_state):
    """``(x_ee_W, x_ins_W, v_ins_W)`` (N x 3 each, m and m/s, world): the shaft's
    proximal end, its tip and the tip's velocity for each row ``[q; v]`` of
    ``robot_state`` (N x 2n, e.g. a logged ``robot_state``), from the station's
    control plant (Drake's kinematics)."""
    plant = station.control_plant
    robot = station.control_handles.robot
    robot_state = np.atleast_2d(np.asarray(robot_state, dtype=float))
    n = robot_state.shape[0]
    pc = plant.CreateDefaultContext()
    shaft = plant.GetBodyByName(names.SHAFT)
    L = plant.GetFrameByName(names.INS).GetFixedPoseInBodyFrame().translation()[2]
    x_ee = np.empty((n, 3))
    x_ins = np.empty((n, 3))
    v_ins = np.empty((n, 3))
    for i in range(n):
        plant.SetPositionsAndVelocities(pc, robot, robot_state[i])
        X = plant.EvalBodyPoseInWorld(pc, shaft)
        V = plant.EvalBodySpatialVelocityInWorld(pc, shaft)
        x_ee[i] = X.translation()
        r = X.rotation().col(2) * L
        x_ins[i] = x_ee[i] + r
        v_ins[i] = V.translational() + np.cross(V.rotational(), r)
    return x_ee, x_ins, v_ins


def tool_kinematics(station, q, v):
    """:func:`shaft_kinematics` from joint positions and velocities (N x n each)."""
    return shaft_kinematics(station, np.hstack([np.atleast_2d(q), np.atleast_2d(v)]))


def signals_npz(station, t, data: dict) -> dict:
    """signals.npz arrays from ``t`` (N) and logged ``data`` (name -> N x k, the
    closed loop's LOGGED names): ``robot_state`` (the true state; on hardware the
    measured one), ``tip_desired``, ``robot_desired_state`` and the controller's
    outputs are needed; a missing ground-truth signal is NaN; anything else logged
    is kept under its own name."""
    n = len(station.q0)
    N = len(t)
    state = np.asarray(data["robot_state"])[:N]
    x_ee, x_ins, v_ins = shaft_kinematics(station, state)
    tip = np.asarray(data["tip_desired"])[:N]
    desired = np.asarray(data["robot_desired_state"])[:N]
    sig = dict(t=np.asarray(t), x_ee_W=x_ee, x_ins_W=x_ins, v_ins_W=v_ins,
               x_ins_desired_W=tip[:, :3], v_ins_desired_W=tip[:, 3:],
               q=state[:, :n], v=state[:, n:], q_cmd=desired[:, :n], qdot_cmd=desired[:, n:])
    for name in GROUND_TRUTH_SIGNALS:
        sig[name] = np.asarray(data[name])[:N] if name in data else np.full((N, 3), np.nan)
    for name in SCALAR_SIGNALS:
        sig[name] = np.asarray(data[name]).reshape(len(data[name]), -1)[:N, 0]
    for name, value in data.items():
        if name not in sig and name not in RAW_SIGNALS:
            sig[name] = np.asarray(value)[:N]
    return sig


def collect_signals(loop, context) -> dict:
    """The closed loop's logged signals (its ``loggers``, read from ``context``) as
    signals.npz arrays (:func:`signals_npz`), cut to the shortest log."""
    logs = {name: sink.FindLog(context) for name, sink in loop.loggers.items()}
    n = min(len(log.sample_times()) for log in logs.values())
    t = logs["robot_state"].sample_times()[:n]
    return signals_npz(loop.station, t, {name: log.data().T[:n] for name, log in logs.items()})


def assemble_signals(station, t, plant_side: dict, control_side: dict) -> dict:
    """signals.npz arrays of an LCM run: ``plant_side`` (robot_state, the ground
    truth when a truth channel had it, extras) and ``control_side`` (the controller's
    logged outputs, tip_desired, robot_desired_state), by :func:`signals_npz`."""
    return signals_npz(station, t, {**plant_side, **control_side})


class SignalLogger(Diagram):
    """Every logged signal of a run in one Drake log: one input per signal (named as
    the signal, of its size) into a ``Multiplexer`` and one ``VectorLogSink`` publishing
    every ``period`` s. The same samples as one sink per signal, at a fraction of the
    cost per step (Drake's per-system event and cache work is paid once, not per
    signal). ``signals``: name -> :class:`LoggedSignal`, what a run reads its logs from.
    """

    def __init__(self, sizes: dict, period: float):
        Diagram.__init__(self)
        builder = DiagramBuilder()
        mux = builder.AddNamedSystem("stack", Multiplexer(list(sizes.values())))
        self.sink = builder.AddNamedSystem("log", VectorLogSink(mux.get_output_port().size(), period))
        builder.Connect(mux.get_output_port(), self.sink.get_input_port())
        self.signals, k = {}, 0
        for i, (name, size) in enumerate(sizes.items()):
            builder.ExportInput(mux.get_input_port(i), name)
            self.signals[name] = LoggedSignal(self.sink, slice(k, k + size))
            k += size
        builder.BuildInto(self)
        self.set_name("signal_log")


class LoggedSignal:
    """One signal of a :class:`SignalLogger`: ``FindLog(root_context)`` gives its log
    (``sample_times()``, ``data()``: its rows of the combined log), as a
    ``VectorLogSink``'s ``FindLog`` does."""

    def __init__(self, sink: VectorLogSink, rows: slice):
        self._sink, self._rows = sink, rows

    def FindLog(self, root_context):
        return _SignalLog(self._sink.FindLog(root_context), self._rows)


class _SignalLog:
    def __init__(self, log, rows: slice):
        self._log, self._rows = log, rows

    def sample_times(self):
        return self._log.sample_times()

    def data(self):
        return self._log.data()[self._rows]
