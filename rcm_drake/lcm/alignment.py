"""Keeping a controller step's data together over a lossy link.

* :class:`SampleAlignment`: whether this sample's F/T reading, status and
  accelerations belong to the same instant (else ``hold``);
* :class:`SampleHold`: the estimator's inputs held at the last coherent sample
  while ``hold`` is on (the estimator then repeats its estimate);
* :class:`CommandInForce`: the commanded position in force at the driver per
  sample (reported by the status, or predicted from what was sent when the
  status of a sample is missing), for the servo-model accelerations.
"""
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from rcm_drake.lcm.config import LcmConfig
from rcm_drake.sensing.sensor_model import sample_index

__all__ = ["SampleAlignment", "SampleHold", "CommandInForce"]


class SampleAlignment(LeafSystem):
    """Whether the data of this controller sample belong together. Inputs
    ``time_measured`` (1: the status's time, s on the driver's clock),
    ``sensor_status`` (3: :class:`FtReceiver`'s flags) and, with
    ``with_reference``, ``reference_utime`` (1: the utime of another message the
    step needs, e.g. the truth's accelerations). Output ``hold`` (1): 1 when the
    F/T reading is stale (lost or late), the status is not of this sample (a
    catch-up after lost statuses, or a step without a new status), or the
    reference is of another status, or, with ``with_uncertain``, within
    ``settle_samples`` samples after one whose ``uncertain`` input (1) was on
    (e.g. the servo model ran on a predicted command: its acceleration is not
    trusted until the servo has settled); else 0. The sample of a status is
    ``round((utime - utime0) / T)``, utime0 taken at the first update (sample 0).
    State ``info`` ([utime0, last uncertain sample])."""

    def __init__(self, period: float, with_reference: bool = False, with_uncertain: bool = False,
                 settle_samples: int = LcmConfig.predicted_settle_samples):
        super().__init__()
        self.period = float(period)
        self.settle_samples = int(settle_samples)
        self.time_input = self.DeclareVectorInputPort("time_measured", 1)
        self.status_input = self.DeclareVectorInputPort("sensor_status", 3)
        self.reference_input = self.DeclareVectorInputPort("reference_utime", 1) if with_reference else None
        self.uncertain_input = self.DeclareVectorInputPort("uncertain", 1) if with_uncertain else None
        self._utime0 = self.DeclareDiscreteState(BasicVector([math.nan, -math.inf]))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self.hold_output = self.DeclareVectorOutputPort(
            "hold", 1, self._calc, prerequisites_of_calc={self.all_input_ports_ticket(), self.xd_ticket(),
                                                          self.time_ticket()})

    def _calc(self, context, output):
        stale = not self.status_input.Eval(context)[0] < 0.5  # NaN counts as stale
        utime = self.time_input.Eval(context)[0] * 1e6
        utime0 = context.get_discrete_state(self._utime0).value()[0]
        other = False
        if not math.isnan(utime0):
            other = round((utime - utime0) * 1e-6 / self.period) != sample_index(context.get_time(), self.period)
        if self.reference_input is not None:
            other = other or not abs(self.reference_input.Eval(context)[0] - utime) < 0.5
        if self.uncertain_input is not None:
            k = sample_index(context.get_time(), self.period)
            last = context.get_discrete_state(self._utime0).value()[1]
            other = other or self.uncertain_input.Eval(context)[0] >= 0.5 or k - last <= self.settle_samples
        output.SetAtIndex(0, 1.0 if stale or other else 0.0)

    def _update(self, context, discrete_state):
        k = sample_index(context.get_time(), self.period)
        info = discrete_state.get_mutable_vector(self._utime0)
        if math.isnan(context.get_discrete_state(self._utime0).value()[0]):
            info.SetAtIndex(0, self.time_input.Eval(context)[0] * 1e6 - k * self.period * 1e6)
        if self.uncertain_input is not None and self.uncertain_input.Eval(context)[0] >= 0.5:
            info.SetAtIndex(1, float(k))


class SampleHold(LeafSystem):
    """Input ``u`` (size) and ``hold`` (1); output ``y`` = u, or the last u of a
    sample without hold while ``hold`` is on (>= 0.5 or NaN). Between the LCM
    receivers and the estimator it keeps a step's data together: with a lost F/T
    reading, or in a catch-up, the estimator gets the last coherent set (reading,
    joint state, accelerations) and repeats its estimate, instead of pairing an
    old reading with a new acceleration. State ``u_last`` (size, initially
    ``initial``), updated every ``period`` without hold."""

    def __init__(self, size: int, period: float, initial=None):
        super().__init__()
        self.u_input = self.DeclareVectorInputPort("u", size)
        self.hold_input = self.DeclareVectorInputPort("hold", 1)
        init = np.zeros(size) if initial is None else np.asarray(initial, float)
        self._state = self.DeclareDiscreteState(BasicVector(init))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.y_output = self.DeclareVectorOutputPort(
            "y", size, self._calc, prerequisites_of_calc={self.all_input_ports_ticket(), self.xd_ticket()})

    def _holding(self, context) -> bool:
        return not self.hold_input.Eval(context)[0] < 0.5

    def _calc(self, context, output):
        if self._holding(context):
            output.SetFromVector(context.get_discrete_state(self._state).value())
        else:
            output.SetFromVector(self.u_input.Eval(context))

    def _update(self, context, discrete_state):
        if not self._holding(context):
            discrete_state.get_mutable_vector(self._state).SetFromVector(self.u_input.Eval(context))


class CommandInForce(LeafSystem):
    """The commanded position in force at the driver, per controller sample:
    what the servo-model acceleration needs (rcm_drake.control.inputs, ``servo``).

    Inputs ``position_commanded`` (n: the status's joint_position_commanded),
    ``time_measured`` (1: the status's time, s on the driver's clock) and
    ``robot_desired_state`` (2n: the controller's command before its update).
    Outputs ``p`` (n) and ``predicted`` (1: 1 when p is a prediction). At controller sample k (period T, t = k T): if the status is
    that of sample k, its reported command; else (a catch-up after lost
    statuses, or a step without a new status) the command the controller sent
    ``lag`` samples before, ``lag`` being how many samples the reported commands
    trailed the sent ones at the last status that matched one (0 without
    latency); with nothing known, the last reported command. ``lag`` is the
    smallest of the last 8 unambiguous matches: a reported command older than
    usual (the driver held one through a lost command) does not count as
    latency, nor does a match among repeated commands (at rest).

    State (named groups): ``sent`` (the last H = 64 commands sent, by sample
    index modulo H), ``info`` ([k of the last update, utime0 (us), lag, number
    of matches]), ``reported`` (n), ``lags`` (the last 8 matches)."""

    H = 64

    def __init__(self, n: int, period: float, q0):
        super().__init__()
        self.n, self.period = n, float(period)
        self.pc_input = self.DeclareVectorInputPort("position_commanded", n)
        self.time_input = self.DeclareVectorInputPort("time_measured", 1)
        self.command_input = self.DeclareVectorInputPort("robot_desired_state", 2 * n)
        q0 = np.asarray(q0, float)
        self._sent = self.DeclareDiscreteState(np.tile(q0, self.H))
        self._info = self.DeclareDiscreteState(BasicVector([-1.0, math.nan, 0.0, 0.0]))
        self._reported = self.DeclareDiscreteState(q0)
        self._lags = self.DeclareDiscreteState(BasicVector([math.inf] * 8))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self._cache = self.DeclareCacheEntry(
            "command_in_force", ValueProducer(allocate=AbstractValue.Make(np.zeros(n + 1)).Clone, calc=self._calc),
            {self.all_input_ports_ticket(), self.xd_ticket(), self.time_ticket()})
        self.p_output = self.DeclareVectorOutputPort(
            "p", n, lambda c, o: o.SetFromVector(self._cache.Eval(c)[:n]),
            prerequisites_of_calc={self._cache.ticket()})
        self.predicted_output = self.DeclareVectorOutputPort(
            "predicted", 1, lambda c, o: o.SetAtIndex(0, self._cache.Eval(c)[n]),
            prerequisites_of_calc={self._cache.ticket()})

    def _status_sample(self, context, utime0):
        utime = self.time_input.Eval(context)[0] * 1e6
        return int(round((utime - utime0) * 1e-6 / self.period))

    def _calc(self, context, value):
        n = self.n
        k = sample_index(context.get_time(), self.period)
        k_last, utime0, lag, have = context.get_discrete_state(self._info).value().tolist()
        pc = self.pc_input.Eval(context)
        out = np.empty(n + 1)
        if math.isnan(utime0) or self._status_sample(context, utime0) == k:
            out[:n] = pc  # the status of this sample
            out[n] = 0.0
        else:
            # sent[m]: the controller's output before update m (the command it sent after update m - 1)
            m = k - int(lag)
            if m == k:
                out[:n] = self.command_input.Eval(context)[:n]
            elif k_last >= 0 and 0 <= m <= k_last and k - m < self.H:
                out[:n] = context.get_discrete_state(self._sent).value().reshape(self.H, n)[m % self.H]
            else:
                out[:n] = context.get_discrete_state(self._reported).value()
            out[n] = 1.0
        value.set_value(out)

    def _update(self, context, discrete_state):
        n = self.n
        k = sample_index(context.get_time(), self.period)
        k_last, utime0, lag, matches = context.get_discrete_state(self._info).value().tolist()
        if k_last == k:
            return
        if math.isnan(utime0):
            utime0 = self.time_input.Eval(context)[0] * 1e6 - k * self.period * 1e6
        sent = discrete_state.get_mutable_vector(self._sent).get_mutable_value().reshape(self.H, n)
        command = self.command_input.Eval(context)[:n]
        sent[k % self.H] = command  # the command in the controller's output before update k
        out = self._cache.Eval(context)
        if out[n] == 0.0:  # a reported command: how far it trails what was sent
            pc = out[:n]
            backs = [back for back in range(0, min(self.H - 1, k + 1))
                     if np.array_equal(sent[(k - back) % self.H], pc)]
            if k >= 1 and len(backs) == 1:  # an unambiguous match (not while the commands repeat, e.g. at rest)
                lags = discrete_state.get_mutable_vector(self._lags).get_mutable_value()
                lags[int(matches) % len(lags)] = backs[0]
                matches += 1
                lag = float(np.min(lags))
            discrete_state.get_mutable_vector(self._reported).SetFromVector(pc)
        discrete_state.get_mutable_vector(self._info).SetFromVector([float(k), utime0, lag, matches])
