"""LCM message adapters of our own and message checks.

* :class:`FtSender` / :class:`FtReceiver`: the F/T reading as
  ``drake.lcmt_force_torque`` (timestamp in milliseconds; Drake has no system for
  it). The receiver flags stale and non-finite readings for the safety
  supervisor, as the sensor model does for a directly wired sensor.
* :class:`SignalSender` / :class:`SignalReceiver`: named vectors as one
  ``drake.lcmt_drake_signal`` (coordinates ``name[i]``, timestamp in ms): the
  simulated driver's ground truth and the controller's telemetry.
* :func:`status_problem` / :func:`command_problem`: what is wrong with a decoded
  iiwa message (None if nothing).

The F/T vector convention is the project's ``ft_wrench_S`` = [torque; force]
(docs/conventions.md); the message carries fx fy fz tx ty tz.
"""
import math

import numpy as np
from drake import lcmt_drake_signal, lcmt_force_torque
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from rcm_drake.sensing.sensor_model import sample_index

__all__ = ["FtSender", "FtReceiver", "SignalSender", "SignalReceiver", "status_problem",
           "command_problem", "signal_values", "ft_vector"]  # step alignment: rcm_drake.lcm.alignment


def ft_vector(msg) -> list:
    """[tx, ty, tz, fx, fy, fz] of an lcmt_force_torque."""
    return [msg.tx, msg.ty, msg.tz, msg.fx, msg.fy, msg.fz]


def _finite(values) -> bool:
    return all(map(math.isfinite, values))


def status_problem(msg, num_joints: int):
    """``None`` for a usable lcmt_iiwa_status, else one of ``no_utime`` (utime -1:
    the driver's clock is not synchronised yet), ``num_joints``, ``nonfinite``."""
    if msg.utime == -1:
        return "no_utime"
    arrays = (msg.joint_position_measured, msg.joint_velocity_estimated, msg.joint_position_commanded)
    if msg.num_joints != num_joints or any(len(a) != num_joints for a in arrays):
        return "num_joints"
    if not all(_finite(a) for a in arrays):
        return "nonfinite"
    return None


def command_problem(msg, num_joints: int):
    """``None`` for a usable lcmt_iiwa_command (position mode), else
    ``no_utime`` (utime -1: the driver treats it as no command), ``num_joints``
    or ``nonfinite``."""
    if msg.utime == -1:
        return "no_utime"
    if msg.num_joints != num_joints or len(msg.joint_position) != num_joints:
        return "num_joints"
    if not _finite(msg.joint_position):
        return "nonfinite"
    return None


class FtSender(LeafSystem):
    """Input ``ft_wrench_S`` (6, [torque; force]); output ``lcmt_force_torque``
    with ``timestamp = round((t - t0) 1e3)`` ms (the sensor's clock, zero at
    ``t0``)."""

    def __init__(self, t0: float = 0.0):
        super().__init__()
        self._t0 = float(t0)
        self.ft_input = self.DeclareVectorInputPort("ft_wrench_S", 6)
        self.message_output = self.DeclareAbstractOutputPort(
            "lcmt_force_torque", lambda: AbstractValue.Make(lcmt_force_torque()), self._calc)

    def _calc(self, context, output):
        tx, ty, tz, fx, fy, fz = self.ft_input.Eval(context).tolist()
        msg = lcmt_force_torque()
        msg.timestamp = int(round((context.get_time() - self._t0) * 1e3))
        msg.fx, msg.fy, msg.fz, msg.tx, msg.ty, msg.tz = fx, fy, fz, tx, ty, tz
        output.set_value(msg)


# FtReceiver state groups
_LAST_GOOD, _STAMPS = 0, 1  # (6): last finite reading; (3): [ts of the tick before, ts of this tick, k]


class FtReceiver(LeafSystem):
    """F/T messages -> ``ft_wrench_S`` (6, [torque; force], the sensor frame S)
    and ``sensor_status`` (3: [stale, saturated, nonfinite], as
    :class:`~rcm_drake.sensing.sensor_model.FtSensorModel`), sampled every
    ``period``.

    Input ``lcmt_force_torque`` (the message, a Python-serialised
    LcmSubscriberSystem's output). A default message (all zero: nothing received
    yet) gives NaN with ``[1, 0, 1]`` (so the estimator holds and the supervisor
    holds). A message whose timestamp has not advanced since the previous sample
    is ``stale``; one with a non-finite field gives the last finite reading and
    ``nonfinite``; a component at or beyond ``range`` (6, the sensor's
    calibration; inf: none) sets ``saturated``.

    Named discrete state: ``last_good`` (6) and ``stamps`` (3: the timestamps
    seen at the sample before and at the last sample, and that sample's index),
    updated every ``period``; the outputs are time-stamped (the same at a
    sample before and after its update)."""

    def __init__(self, period: float, range_S=(math.inf,) * 6):
        super().__init__()
        self.period = float(period)
        self._range = [float(r) for r in range_S]
        self.message_input = self.DeclareAbstractInputPort(
            "lcmt_force_torque", AbstractValue.Make(lcmt_force_torque()))
        self.DeclareDiscreteState(BasicVector([math.nan] * 6))  # _LAST_GOOD
        self.DeclareDiscreteState(BasicVector([-math.inf, -math.inf, -1.0]))  # _STAMPS
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self._cache = self.DeclareCacheEntry(
            "ft_reception", ValueProducer(allocate=AbstractValue.Make(np.zeros(10)).Clone, calc=self._calc),
            {self.message_input.ticket(), self.xd_ticket(), self.time_ticket()})
        self.ft_output = self.DeclareVectorOutputPort(
            "ft_wrench_S", 6, lambda c, o: o.SetFromVector(self._cache.Eval(c)[:6]),
            prerequisites_of_calc={self._cache.ticket()})
        self.status_output = self.DeclareVectorOutputPort(
            "sensor_status", 3, lambda c, o: o.SetFromVector(self._cache.Eval(c)[6:9]),
            prerequisites_of_calc={self._cache.ticket()})
        self.timestamp_output = self.DeclareVectorOutputPort(
            "timestamp_ms", 1, lambda c, o: o.SetAtIndex(0, self._cache.Eval(c)[9]),
            prerequisites_of_calc={self._cache.ticket()})

    def _calc(self, context, value):
        msg = self.message_input.Eval(context)
        reading = ft_vector(msg)
        ts = float(msg.timestamp)
        out = np.empty(10)
        if ts == 0 and not any(reading):  # the default message: nothing received
            out[:6] = math.nan
            out[6:9] = (1.0, 0.0, 1.0)
            out[9] = math.nan
            value.set_value(out)
            return
        prev_ts, this_ts, k_state = context.get_discrete_state(_STAMPS).value().tolist()
        k = sample_index(context.get_time(), self.period)
        reference = prev_ts if k_state == k else this_ts  # the stamp of the sample before
        finite = _finite(reading)
        out[:6] = reading if finite else context.get_discrete_state(_LAST_GOOD).value()
        out[6] = 1.0 if ts <= reference else 0.0
        out[7] = 1.0 if finite and any(abs(v) >= r for v, r in zip(reading, self._range)) else 0.0
        out[8] = 0.0 if finite else 1.0
        out[9] = ts
        value.set_value(out)

    def _update(self, context, discrete_state):
        prev_ts, this_ts, k_state = context.get_discrete_state(_STAMPS).value().tolist()
        k = sample_index(context.get_time(), self.period)
        if k_state == k:
            return
        out = self._cache.Eval(context)
        ts = out[9]
        if math.isnan(ts):  # nothing received yet
            return
        discrete_state.get_mutable_vector(_STAMPS).SetFromVector([this_ts, max(ts, this_ts), float(k)])
        if out[8] == 0.0:
            discrete_state.get_mutable_vector(_LAST_GOOD).SetFromVector(out[:6])


class SignalSender(LeafSystem):
    """Named vector inputs (``sizes``: name -> size, in order) -> one
    ``lcmt_drake_signal`` with coordinates ``name[i]`` (``name`` for size 1) and
    the values, plus ``t`` (the context time). ``timestamp`` (ms) is
    ``round((t - t0) 1e3)``."""

    def __init__(self, sizes: dict, t0: float = 0.0):
        super().__init__()
        self._t0 = float(t0)
        self._ports = []
        coords = []
        for name, n in sizes.items():
            self._ports.append(self.DeclareVectorInputPort(name, n))
            coords += [name] if n == 1 else [f"{name}[{i}]" for i in range(n)]
        self._coords = coords + ["t"]
        self.message_output = self.DeclareAbstractOutputPort(
            "lcmt_drake_signal", lambda: AbstractValue.Make(lcmt_drake_signal()), self._calc)

    def _calc(self, context, output):
        values = []
        for port in self._ports:
            values += port.Eval(context).tolist()
        t = context.get_time()
        values.append(t)
        msg = lcmt_drake_signal()
        msg.dim = len(values)
        msg.val = values
        msg.coord = self._coords
        msg.timestamp = int(round((t - self._t0) * 1e3))
        output.set_value(msg)


def signal_values(msg) -> dict:
    """An lcmt_drake_signal as {name: numpy array} (``name[i]`` coordinates
    gathered in order)."""
    out = {}
    for coord, v in zip(msg.coord, msg.val):
        name = coord.split("[", 1)[0]
        out.setdefault(name, []).append(v)
    return {k: np.array(v) for k, v in out.items()}


class SignalReceiver(LeafSystem):
    """One ``lcmt_drake_signal`` input -> named vector outputs (``sizes``: name
    -> size), NaN for a name the message lacks (e.g. before the first message)."""

    def __init__(self, sizes: dict):
        super().__init__()
        self.message_input = self.DeclareAbstractInputPort(
            "lcmt_drake_signal", AbstractValue.Make(lcmt_drake_signal()))
        for name, n in sizes.items():
            self.DeclareVectorOutputPort(name, n, self._make_calc(name, n),
                                         prerequisites_of_calc={self.message_input.ticket()})

    def _make_calc(self, name, n):
        def calc(context, output):
            values = signal_values(self.message_input.Eval(context)).get(name)
            output.SetFromVector(values if values is not None and len(values) == n else [math.nan] * n)
        return calc
