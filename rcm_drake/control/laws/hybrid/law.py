"""The hybrid RCM law (``controller: hybrid``): feed-forward of the estimated trocar
velocity, a correction toward the estimated trocar position and the paper's admittance
on the measured force (the force that remains after feed-forward and correction), all
projected laterally as the paper does, plus an axial term that moves the RCM point
along the shaft to the port.

With ``n = d_ins / |d_ins|``, ``P = I - n n^T``, the observer's estimate ``x_hat,
v_hat`` with its covariance and its excitation ``x_exc, v_exc``
(:mod:`rcm_drake.control.laws.hybrid.observer`), the controller's RCM point x_rcm (the IK's) and
the RCM force estimate f::

    e         = x_hat + lead v_hat + x_exc - x_rcm              (target error)
    v_lat     = P [ w (v_hat + v_exc + K_p e) + K_adm f ]
    v_ax      = n n^T [ w_ax (v_hat + K_ax e) ]
    v_rcm_cmd = v_lat + v_ax

``w = s^2 / (s^2 + var_lat)`` and ``w_ax = s^2 / (s^2 + var_ax)`` (``s`` =
``confidence_std_m``) weigh the estimate by the observer's own covariance: a
confident observer (var << s^2) gives the hybrid law, an unsure or holding one
(var >> s^2) the paper's law ``K_adm P f`` (eq. ``RCM_velocity2``). The axial term is
the only one that changes the RCM point's position along the shaft (eta): the
paper's admittance is lateral only. In case 2 f is the separated port force (the tip
force is rejected by the estimator); when the observer rejects the force as an
outlier the admittance term is left out for that step; the supervisor's caps apply
downstream.

Why the admittance acts on the whole measured force, not on ``f - K_hat (x_hat -
x_rcm)`` (the force the estimate does not explain): that difference is
``K_adm K_hat (z - x_hat)`` with ``z = x_rcm + f / K_hat``, and with a stiffness
over-estimated by 2 the measurement z contains half of x_rcm itself, so the term
cancels the correction's gain (``K_p = K_adm K_hat`` at the defaults) and the loop
is marginal; the admittance on f is negative feedback on the true displacement
whatever K_hat (docs/hybrid.md).
"""

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from rcm_drake.control.laws.admittance import check_gain, gain_times_perp
from rcm_drake.control.laws.hybrid.observer import (
    OBSERVER_STATUS_NAMES,
    ObserverConfig,
    TrocarObserver,
    validate_observer_config,
)
from rcm_drake.control.laws.interface import (
    LAW_INPUTS,
    LAW_OUTPUT,
    declare_law_inputs,
    declare_settings,
    load_law_settings,
)
from rcm_drake.core.checks import ScenarioError, bad, nonneg, positive
from rcm_drake.core.tick_timing import controller_callback
from rcm_drake.plant.station import port_geometry
from rcm_drake.sensing.trocar_tracker import TrackerConfig, validate_tracker_config

__all__ = ["HybridConfig", "validate_hybrid_config", "hybrid_velocity", "HybridLaw",
           "HybridRcmLaw", "make_hybrid_law", "OBSERVER_EXPORTS"]


@dataclass
class HybridConfig:
    """The hybrid law's settings (``law_settings`` of ``controller: hybrid``): its gains
    (the admittance gain is the paper's ``gains.K_adm``), its observer and the trocar
    tracker the observer fuses when ``observer.tracker_fusion`` asks for one (no
    default: ``tracker`` must then be stated, with its latency, noise and frame period)."""

    K_p: float = 50.0  # 1/s, lateral correction toward the trocar estimate
    K_axial: float = 5.0  # 1/s, axial correction (the RCM point along the shaft)
    lead_s: float = 0.0  # s, the estimate is extrapolated this far (0: measured best, see docs)
    confidence_std_m: float = 2.0e-4  # m, s of the weights w, w_ax
    axial: bool = True  # the axial term on/off
    #: while the observer's K_env estimate is still its first guess (no identification
    #: accepted yet), act as the paper's law plus the identification's excitation,
    #: (I - n n^T)(K_adm f_rcm_hat + v_exc): a wrong first guess cannot make the loop
    #: ring (docs/hybrid.md); false: the hybrid law from the first sample
    fallback_until_identified: bool = True
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    tracker: Optional[TrackerConfig] = None


def validate_hybrid_config(c: HybridConfig, where: str, control_period_s: float | None = None) -> None:
    """Range checks naming ``where.field`` (the tracker's frame period against the
    control period when that is given)."""
    positive(f"{where}.K_p", c.K_p)
    nonneg(f"{where}.K_axial", c.K_axial)
    nonneg(f"{where}.lead_s", c.lead_s)
    positive(f"{where}.confidence_std_m", c.confidence_std_m)
    if not isinstance(c.axial, bool):
        bad(f"{where}.axial", c.axial, "true | false")
    if not isinstance(c.fallback_until_identified, bool):
        bad(f"{where}.fallback_until_identified", c.fallback_until_identified, "true | false")
    validate_observer_config(c.observer, f"{where}.observer")
    if c.observer.tracker_fusion != "none" and c.tracker is None:
        raise ScenarioError(
            f"{where}.tracker: not stated, and {where}.observer.tracker_fusion = "
            f"{c.observer.tracker_fusion!r} fuses a tracker; allowed: a tracker block stating "
            "latency_s, position_noise_m and frame_period_s (there is no default tracker), "
            "or observer.tracker_fusion: none")
    if c.tracker is not None:
        validate_tracker_config(c.tracker, f"{where}.tracker", control_period_s)


def hybrid_velocity(f, d, x_rcm, x_hat, v_hat, x_exc, v_exc, var_lat, var_ax, K_adm,
                    config: HybridConfig, rejected: bool = False):
    """The hybrid law (module docstring) on numpy 3-vectors; returns v_rcm_cmd_W (3).
    ``rejected``: the observer rejected the force as an outlier, the admittance term
    is left out. Zero when the result would be non-finite or d is zero."""
    d = np.asarray(d, float)
    norm = math.sqrt(d.dot(d))  # np.linalg.norm's own sum, without its checks
    if not (math.isfinite(norm) and norm > 0):
        return np.zeros(3)
    n = d / norm
    s2 = config.confidence_std_m**2
    w = s2 / (s2 + var_lat)
    w_ax = s2 / (s2 + var_ax) if config.axial else 0.0
    e = x_hat + config.lead_s * v_hat + x_exc - x_rcm
    u = w * (v_hat + v_exc + config.K_p * e)
    if not rejected:
        u = u + K_adm * f
    v_lat = u - (u @ n) * n
    v_ax = w_ax * ((v_hat @ n) + config.K_axial * (e @ n)) * n
    v = v_lat + v_ax
    return v if np.isfinite(v).all() else np.zeros(3)


#: The observer's outputs the closed loop logs.
LOGGED_OUTPUTS = ("x_trocar_hat_W", "v_trocar_hat_W", "K_env_hat", "B_env_hat", "observer_status")

#: Observer outputs the hybrid law reads (and the Diagram exports).
OBSERVER_EXPORTS = ("x_trocar_hat_W", "v_trocar_hat_W", "K_env_hat", "B_env_hat",
                    "observer_status", "trocar_position_variance", "x_excitation_W",
                    "v_excitation_W")


class HybridLaw(LeafSystem):
    """The hybrid law's arithmetic (:func:`hybrid_velocity`) as a stateless LeafSystem.

    Inputs: the law interface (:data:`LAW_INPUTS`; it reads ``f_rcm_hat_W``,
    ``d_ins_W``, ``x_rcm_W``) and the observer's ``x_trocar_hat_W``,
    ``v_trocar_hat_W``, ``trocar_position_variance`` (2), ``x_excitation_W``,
    ``v_excitation_W``,
    ``observer_status`` (its ``rejected`` flag leaves the admittance term out),
    ``K_env_hat`` (1; with ``fallback_until_identified``, while it equals the
    observer's first guess the output is the paper's law plus the excitation's
    velocity, ``(I - n n^T)(K_adm f_rcm_hat_W + v_excitation_W)``).
    Output ``v_rcm_cmd_W`` (3, m/s, world); zero on non-finite input.
    """

    def __init__(self, K_adm: float, config: HybridConfig):
        super().__init__()
        validate_hybrid_config(config, "law_settings")
        self.K_adm = check_gain("K_adm", K_adm)
        self.config = config
        self._law = declare_law_inputs(self)
        sizes = dict(x_trocar_hat_W=3, v_trocar_hat_W=3,
                     trocar_position_variance=2, x_excitation_W=3, v_excitation_W=3,
                     observer_status=len(OBSERVER_STATUS_NAMES))
        self._obs_K = self.DeclareVectorInputPort("K_env_hat", 1)  # read with the fallback only
        self._K_guess = float(config.observer.K_env_initial)
        self._obs = {name: self.DeclareVectorInputPort(name, size) for name, size in sizes.items()}
        self._rejected = OBSERVER_STATUS_NAMES.index("rejected")
        self.v_rcm_cmd_output = self.DeclareVectorOutputPort(
            LAW_OUTPUT, 3, controller_callback(self._calc), prerequisites_of_calc={self.all_input_ports_ticket()})

    def _calc(self, context, output):
        ev = {name: port.Eval(context) for name, port in self._obs.items()}
        f = self._law["f_rcm_hat_W"].Eval(context)
        d = self._law["d_ins_W"].Eval(context)
        x_rcm = self._law["x_rcm_W"].Eval(context)
        if not np.isfinite(np.concatenate([f, d, x_rcm] + list(ev.values()))).all():
            output.SetFromVector(np.zeros(3))
            return
        if self.config.fallback_until_identified and self._obs_K.Eval(context)[0] == self._K_guess:
            # the wall not identified yet: the paper's law (eq. RCM_velocity2) and the
            # excitation's velocity, which the identification needs, across the shaft
            u = f + ev["v_excitation_W"] / self.K_adm
            output.SetFromVector(gain_times_perp(self.K_adm, tuple(d.tolist()), tuple(u.tolist())))
            return
        var = ev["trocar_position_variance"]
        output.SetFromVector(hybrid_velocity(
            f, d, x_rcm, ev["x_trocar_hat_W"], ev["v_trocar_hat_W"], ev["x_excitation_W"],
            ev["v_excitation_W"], var[0], var[1], self.K_adm, self.config,
            rejected=ev["observer_status"][self._rejected] == 1.0))


class HybridRcmLaw(Diagram):
    """``controller: hybrid``: the observer and the hybrid law as one law (the law
    interface's inputs, exported to both; output ``v_rcm_cmd_W``), exporting the
    observer's outputs too (``x_trocar_hat_W``, ``K_env_hat``, ... for logging).
    ``blocks``: ``{"observer": TrocarObserver, "law": HybridLaw}``."""

    def __init__(self, observer, law: HybridLaw):
        Diagram.__init__(self)
        builder = DiagramBuilder()
        builder.AddNamedSystem("observer", observer)
        builder.AddNamedSystem("law", law)
        for name in LAW_INPUTS:
            builder.ExportInput(observer.GetInputPort(name), name)
            builder.ConnectInput(name, law.GetInputPort(name))
        for name in OBSERVER_EXPORTS:
            if law.HasInputPort(name):
                builder.Connect(observer.GetOutputPort(name), law.GetInputPort(name))
            builder.ExportOutput(observer.GetOutputPort(name), name)
        builder.ExportOutput(law.GetOutputPort(LAW_OUTPUT), LAW_OUTPUT)
        builder.BuildInto(self)
        self.blocks = {"observer": observer, "law": law}
        #: what the controller exports and the closed loop logs (the law interface)
        self.logged_outputs = LOGGED_OUTPUTS
        #: the closed loop connects a trocar tracker when the observer fuses one (the
        #: setting that asks for it, and what else it allows, for error messages)
        self.tracker_config = observer.tracker if observer.reads_tracker else None
        self.tracker_setting = ("law_settings.observer.tracker_fusion", "none")
        self.tracker_value = observer.config.tracker_fusion
        #: one force low-pass cutoff in both cases: the observer's Kalman filter weighs
        #: the force's noise itself, and a lower case-2 cutoff only adds lag it does not
        #: model (tip contact at 1 x: 0.056 -> 0.070 mm during the contact with it)
        self.case2_noise_matched = False


def _validate(settings: HybridConfig, where: str, scenario) -> None:
    validate_hybrid_config(settings, where, scenario.control_period_s)


@declare_settings(HybridConfig, _validate)
def make_hybrid_law(scenario, station) -> HybridRcmLaw:
    """Registry entry ``hybrid``: observer (``law_settings.observer``, starting at the
    trocar's registered position; fusing ``law_settings.tracker``, which must then be
    stated, when ``observer.tracker_fusion`` asks) + hybrid law (``law_settings``,
    ``gains.K_adm``)."""
    p_WT, n_W, _, _ = port_geometry(station.config)
    config = load_law_settings(HybridConfig, scenario)
    cutoff = scenario.filter.cutoff_hz
    observer = TrocarObserver(config.observer, p_WT, n_W, scenario.control_period_s,
                              force_filter_hz=cutoff if math.isfinite(cutoff) else 0.0,
                              tracker=config.tracker)
    return HybridRcmLaw(observer, HybridLaw(scenario.gains.K_adm, config))
