"""The paper's RCM law (``controller: adaptive``): the projected admittance law,
eq. ``RCM_velocity2``, ``v_rcm_cmd = K_adm (I - n n^T) (f_rcm_hat - f_rcm_desired)``.
A stateless LeafSystem with the law interface of :mod:`rcm_drake.control.laws`.
"""

from __future__ import annotations

import math

from pydrake.systems.framework import LeafSystem

from rcm_drake.control import equations as rm
from rcm_drake.control.laws.interface import ZERO3, NoSettings, declare_law_inputs, declare_settings
from rcm_drake.core.per_step import all_finite
from rcm_drake.core.tick_timing import controller_callback

__all__ = ["AdmittanceLaw", "make_adaptive_law", "check_gain", "gain_times_perp"]


def check_gain(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return v


_ZERO3T = (0.0, 0.0, 0.0)


def gain_times_perp(K, d, x):
    """K (I - n n^T) x with n = d/|d| (equations.admittance_velocity), x and d tuples
    of floats; zero when the result is non-finite (e.g. d = 0 or overflow)."""
    v = rm.admittance_velocity(x, _ZERO3T, d, K)
    return v if all_finite(v.tolist()) else ZERO3


class AdmittanceLaw(LeafSystem):
    """Admittance law, eq. ``RCM_velocity2``:
    ``v_rcm_cmd_W = K_adm (I - n n^T)(f_rcm_hat_W - f_rcm_desired_W)``, n = d_ins/|d_ins|.

    Inputs (world frame): ``f_rcm_hat_W`` (3, N; force BY the body ON the shaft at the
    RCM), ``f_rcm_desired_W`` (3, N; optional: read as zero when neither connected nor
    fixed), ``d_ins_W`` (3, m; x_ins - x_ee).
    Output: ``v_rcm_cmd_W`` (3, m/s), perpendicular to the shaft. Any non-finite input,
    a zero ``d_ins_W`` or a non-finite result gives zero.

    ``K_adm`` (m/(N s)) must be finite and > 0.
    """

    def __init__(self, K_adm: float):
        super().__init__()
        self.K_adm = check_gain("K_adm", K_adm)
        ports = declare_law_inputs(self)
        self.f_rcm_hat_input = ports["f_rcm_hat_W"]
        self.f_rcm_desired_input = self.DeclareVectorInputPort("f_rcm_desired_W", 3)
        self.d_ins_input = ports["d_ins_W"]
        self.v_rcm_cmd_output = self.DeclareVectorOutputPort(
            "v_rcm_cmd_W", 3, controller_callback(self._calc), prerequisites_of_calc={self.all_input_ports_ticket()}
        )

    def _calc(self, context, output):
        f_error_W = tuple(self.f_rcm_hat_input.Eval(context).tolist())  # f_rcm_hat - f_rcm_desired
        if self.f_rcm_desired_input.HasValue(context):
            f0, f1, f2 = f_error_W
            g0, g1, g2 = self.f_rcm_desired_input.Eval(context).tolist()
            f_error_W = (f0 - g0, f1 - g1, f2 - g2)
        d_ins_W = tuple(self.d_ins_input.Eval(context).tolist())
        if not (all_finite(f_error_W) and all_finite(d_ins_W)):
            output.SetFromVector(ZERO3)
            return
        # eq. RCM_velocity2 (equations.admittance_velocity), zero when degenerate.
        output.SetFromVector(gain_times_perp(self.K_adm, d_ins_W, f_error_W))


@declare_settings(NoSettings)
def make_adaptive_law(scenario, station) -> AdmittanceLaw:
    """Registry entry ``adaptive``: the paper's law with ``gains.K_adm``."""
    return AdmittanceLaw(scenario.gains.K_adm)
