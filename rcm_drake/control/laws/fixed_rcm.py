"""The classic fixed-RCM baseline (``controller: fixed_rcm``):
``v_rcm_cmd = K_rcm (I - n n^T) (p_fixed - x_rcm)``, the RCM held where it started.
A stateless LeafSystem with the law interface of :mod:`rcm_drake.control.laws`.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from rcm_drake.control.laws.admittance import check_gain, gain_times_perp
from rcm_drake.control.laws.interface import ZERO3, NoSettings, declare_law_inputs, declare_settings
from rcm_drake.core.per_step import all_finite
from rcm_drake.core.tick_timing import controller_callback
from rcm_drake.plant.station import port_geometry

__all__ = ["FixedRcmLaw", "make_fixed_rcm_law"]


class FixedRcmLaw(LeafSystem):
    """Fixed-RCM baseline: ``v_rcm_cmd_W = K_rcm (I - n n^T)(p_W_fixed - x_rcm_W)``.

    Drives the RCM point (in the plane perpendicular to the shaft) back to a fixed
    world point, regardless of the forces. Inputs (world): ``x_rcm_W`` (3, m),
    ``d_ins_W`` (3, m). Output: ``v_rcm_cmd_W`` (3, m/s); zero on non-finite input.

    ``K_rcm`` (1/s) must be finite and > 0; ``p_W_fixed`` finite (3).
    """

    def __init__(self, p_W_fixed, K_rcm: float):
        super().__init__()
        p = np.asarray(p_W_fixed, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"p_W_fixed must be 3 finite numbers, got {p_W_fixed!r}")
        self.p_W_fixed = p
        self._p = tuple(p.tolist())
        self.K_rcm = check_gain("K_rcm", K_rcm)
        ports = declare_law_inputs(self)
        self.x_rcm_input = ports["x_rcm_W"]
        self.d_ins_input = ports["d_ins_W"]
        self.v_rcm_cmd_output = self.DeclareVectorOutputPort(
            "v_rcm_cmd_W", 3, controller_callback(self._calc), prerequisites_of_calc={self.all_input_ports_ticket()}
        )

    def _calc(self, context, output):
        x0, x1, x2 = self.x_rcm_input.Eval(context).tolist()
        p0, p1, p2 = self._p
        p_RcmFixed_W = (p0 - x0, p1 - x1, p2 - x2)  # from the RCM point to the fixed point
        d_ins_W = tuple(self.d_ins_input.Eval(context).tolist())
        if not (all_finite(p_RcmFixed_W) and all_finite(d_ins_W)):
            output.SetFromVector(ZERO3)
            return
        output.SetFromVector(gain_times_perp(self.K_rcm, d_ins_W, p_RcmFixed_W))


@declare_settings(NoSettings)
def make_fixed_rcm_law(scenario, station) -> FixedRcmLaw:
    """Registry entry ``fixed_rcm``: hold the RCM at the trocar's start position."""
    return FixedRcmLaw(port_geometry(station.config)[0], scenario.gains.K_rcm)
