"""The oracle RCM law (``controller: oracle``): the trocar measured directly, as with
optical markers (Sadeghian et al., J Intell Robot Syst 2019: the RCM velocity is the
measured trocar velocity, ``q2dot = J2^-1 (v_trocar - J1 q1dot)``), plus a correction
toward the measured position, in all three directions (lateral and along the shaft)::

    v_rcm_cmd = v_m + K_p (x_m + lead v_m - x_rcm),   lead = tracker latency (if compensated)

with ``x_m, v_m`` the tracker's measurement (:mod:`rcm_drake.sensing.trocar_tracker`,
latency and noise configurable) and x_rcm the controller's RCM point. With a perfect
tracker it is the reference row: what a perfect trocar estimate would give. It ignores
the forces (a tip contact cannot move it either). The tracker has no default: a scenario
states the one the oracle assumes (``law_settings.tracker``: latency, position and
velocity noise, frame period; a perfect one is all of them 0, written out).
"""
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
from pydrake.systems.framework import LeafSystem

from rcm_drake.control.laws.interface import (
    LAW_OUTPUT,
    declare_law_inputs,
    declare_settings,
    load_law_settings,
)
from rcm_drake.core.checks import ScenarioError, bad, nonneg, positive
from rcm_drake.core.tick_timing import controller_callback
from rcm_drake.sensing.trocar_tracker import TrackerConfig, validate_tracker_config

__all__ = ["OracleConfig", "validate_oracle_config", "oracle_velocity", "OracleLaw",
           "make_oracle_law"]


@dataclass
class OracleConfig:
    """The oracle law's settings (``law_settings`` of ``controller: oracle``): its gain
    and lead, and the trocar tracker it reads (no default: it must be stated)."""

    K_p: float = 50.0  # 1/s, correction toward the measured trocar (3-D)
    #: Extrapolate the measurement by the tracker's latency (tracker.latency_s).
    compensate_latency: bool = True
    #: A further lead (s) for the loop's own latency.
    lead_s: float = 0.0
    tracker: Optional[TrackerConfig] = None


def validate_oracle_config(c: OracleConfig, where: str, control_period_s: float | None = None) -> None:
    """Range checks naming ``where.field`` (the tracker's frame period against the
    control period when that is given)."""
    positive(f"{where}.K_p", c.K_p)
    nonneg(f"{where}.lead_s", c.lead_s)
    if not isinstance(c.compensate_latency, bool):
        bad(f"{where}.compensate_latency", c.compensate_latency, "true | false")
    if c.tracker is None:
        raise ScenarioError(
            f"{where}.tracker: not stated; allowed: the tracker the oracle assumes, stating "
            "latency_s, position_noise_m, velocity_noise_m_s and frame_period_s (there is no "
            "default tracker; a perfect one is all of them 0)")
    validate_tracker_config(c.tracker, f"{where}.tracker", control_period_s, reads_velocity=True)


def oracle_velocity(x_m, v_m, x_rcm, lead: float, K_p: float):
    """``v_m + K_p (x_m + lead v_m - x_rcm)`` (3); zero if non-finite."""
    v = np.asarray(v_m, float) + K_p * (np.asarray(x_m, float) + lead * np.asarray(v_m, float)
                                        - np.asarray(x_rcm, float))
    return v if np.all(np.isfinite(v)) else np.zeros(3)


class OracleLaw(LeafSystem):
    """:func:`oracle_velocity` as a stateless LeafSystem with the law interface; reads
    ``x_trocar_measured_W``, ``v_trocar_measured_W`` (the closed loop connects a
    tracker with ``tracker_config``) and ``x_rcm_W``. Output ``v_rcm_cmd_W`` (3, m/s,
    world)."""

    def __init__(self, config: OracleConfig, lead_s: float):
        super().__init__()
        validate_oracle_config(config, "law_settings")
        self.config = config
        #: the tracker the closed loop connects (the law interface); the law itself
        #: is what asks for it
        self.tracker_config = config.tracker
        self.tracker_setting = ("controller", None)
        self.tracker_reads_velocity = True
        #: a reference, not a controller for a robot: runs with it say so (their inputs record)
        self.reference_law = "the oracle law (the trocar measured by a tracker: the reference)"
        self.lead_s = float(lead_s)
        ports = declare_law_inputs(self)
        self._x_m, self._v_m = ports["x_trocar_measured_W"], ports["v_trocar_measured_W"]
        self._x_rcm = ports["x_rcm_W"]
        self.v_rcm_cmd_output = self.DeclareVectorOutputPort(
            LAW_OUTPUT, 3, controller_callback(self._calc),
            prerequisites_of_calc={self._x_m.ticket(), self._v_m.ticket(), self._x_rcm.ticket()})

    def _calc(self, context, output):
        output.SetFromVector(oracle_velocity(self._x_m.Eval(context), self._v_m.Eval(context),
                                             self._x_rcm.Eval(context), self.lead_s,
                                             self.config.K_p))


def _validate(settings: OracleConfig, where: str, scenario) -> None:
    validate_oracle_config(settings, where, scenario.control_period_s)


@declare_settings(OracleConfig, _validate)
def make_oracle_law(scenario, station) -> OracleLaw:
    """Registry entry ``oracle``: ``law_settings``, leading by its tracker's latency."""
    config = load_law_settings(OracleConfig, scenario)
    lead = config.lead_s + (config.tracker.latency_s if config.compensate_latency else 0.0)
    if not math.isfinite(lead):
        lead = 0.0
    return OracleLaw(config, lead)
