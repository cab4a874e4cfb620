"""The RCM force's low-pass with a cutoff per case: in case 2 the RCM force is
separated from the tip force through the moment, so its estimate carries more of the
sensor's noise (at the iiwa's start pose about 1.7 times the case-1 estimate's
across the shaft); the filter then lowers its cutoff so that the filtered estimate
keeps the case-1 noise.

For white noise of variance ``s^2`` a first-order low-pass at ``fc`` passes a
variance of about ``s^2 pi fc T`` (exactly ``s^2 alpha / (2 - alpha)``), proportional
to ``fc``: the case-2 cutoff that passes the case-1 variance is

    fc_2 = fc var_1 / var_2                                    (:func:`case2_cutoff_hz`)

with ``var_k`` the lateral variance of the case-k RCM force estimate from the
reading's noise as measured at rest (``estimator.estimate_noise_covariance``).
"""
import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from rcm_drake.control.estimator import lateral_covariance
from rcm_drake.core.checks import integer, sample_period
from rcm_drake.core.tick_timing import controller_callback
from rcm_drake.sensing.sensor_model import lowpass_alpha

__all__ = ["case2_cutoff_hz", "lateral_variance", "CaseLowPass"]


def lateral_variance(covariance_W, d_ins_W) -> float:
    """The variance (N^2) of a force estimate across the shaft, summed over the two
    lateral directions: ``trace(P Sigma P)``, ``P = I - n n^T``."""
    return float(np.trace(lateral_covariance(covariance_W, d_ins_W)))


def case2_cutoff_hz(cutoff_hz: float, var_case1: float, var_case2: float) -> float:
    """The case-2 cutoff that passes the case-1 estimate's filtered noise variance:
    ``cutoff_hz var_case1 / var_case2``; ``cutoff_hz`` itself when the case-2
    estimate is not the noisier one (or neither has noise: an ideal sensor)."""
    if not (var_case2 > var_case1 >= 0.0) or not math.isfinite(var_case2):
        return float(cutoff_hz)
    return float(cutoff_hz) * var_case1 / var_case2


class CaseLowPass(LeafSystem):
    """First-order low-pass of the selected RCM force whose gain follows the case:
    ``y_k = (1 - a) y_{k-1} + a u_k``, ``a = 1 - exp(-2 pi fc T)`` with ``fc =
    cutoff_hz`` in case 1 and ``case2_cutoff_hz`` in case 2 (the same recurrence as
    :class:`~rcm_drake.sensing.sensor_model.ForceLowPass`, one state, so a change of
    case changes the gain and not the output).

    Inputs ``f_in_W`` (size, world), ``case`` (1: the selector's, 1.0 or 2.0).
    Output ``f_out_W`` (size, direct feedthrough). Named state ``filter_state``: the
    last output (``initial`` or zeros), stored every ``period`` from t = 0."""

    def __init__(self, cutoff_hz: float, case2_cutoff_hz: float, period: float = 1e-3, size: int = 3,
                 initial=None):
        super().__init__()
        for name, fc in (("cutoff_hz", cutoff_hz), ("case2_cutoff_hz", case2_cutoff_hz)):
            if isinstance(fc, bool) or not isinstance(fc, (int, float)) or not (0 < fc < math.inf):
                raise ValueError(f"{name} must be a finite number > 0 Hz, got {fc!r}")
        self.period = sample_period("period", period)
        integer("size", size, 1)
        self.size = n = int(size)
        self.cutoff_hz, self.case2_cutoff_hz = float(cutoff_hz), float(case2_cutoff_hz)
        self.alpha = lowpass_alpha(self.cutoff_hz, self.period)
        self.alpha_case2 = lowpass_alpha(self.case2_cutoff_hz, self.period)
        self.passthrough = False
        self.initial = np.zeros(n) if initial is None else np.asarray(initial, dtype=float).reshape(-1)
        if self.initial.shape != (n,) or not np.all(np.isfinite(self.initial)):
            raise ValueError(f"initial must be {n} finite numbers, got {initial!r}")
        self.f_in_input = self.DeclareVectorInputPort("f_in_W", n)
        self.case_input = self.DeclareVectorInputPort("case", 1)
        self.filter_state = self.DeclareDiscreteState(BasicVector(self.initial))
        self.f_out_output = self.DeclareVectorOutputPort(
            "f_out_W", n, controller_callback(self._calc),
            prerequisites_of_calc={self.all_input_ports_ticket(), self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, controller_callback(self._update))

    def step(self, x, u, case: float) -> list:
        """The output (list) from the last output ``x`` and the input ``u`` in ``case``."""
        a = self.alpha_case2 if case == 2.0 else self.alpha
        b = 1.0 - a
        return [b * xi + a * ui for xi, ui in zip(x, u)]

    def _calc(self, context, output):
        output.SetFromVector(self.step(context.get_discrete_state(self.filter_state).value().tolist(),
                                       self.f_in_input.Eval(context).tolist(),
                                       self.case_input.Eval(context)[0]))

    def _update(self, context, discrete_state):
        discrete_state.set_value(self.filter_state, self.f_out_output.Eval(context))
