"""Trocar and abdominal-wall observer: from the RCM force estimate and the RCM
kinematics, the trocar's position and velocity (a Kalman filter) and the wall's
lateral stiffness and damping (recursive instrumental-variable least squares with
forgetting on a small known excitation of the RCM). The equations are the numpy
functions below; :class:`TrocarObserver` is the LeafSystem that calls them once per
control period. The derivation and the choices are in docs/hybrid.md.

Model (the paper's eq. ``eqn:f_rcm_model``, laterally, as the wall acts)::

    P f = P (K (x_T - x_c) + B (v_T - v_c)),    P = I - n n^T

with f the lateral RCM force estimate (BY the body ON the shaft), x_T, v_T the
trocar centre, x_c, v_c the shaft's RCM point (measured: x_ee + eta d_ins from the
measured robot state), K, B the wall's (isotropic lateral) stiffness and damping.

1. Trocar: Kalman filter, state ``s = [x_T; v_T; a_T]`` (world, 9), a
   constant-acceleration model (white jerk of PSD ``q``, exact discretisation
   :func:`ca_model`). The measurement is the lateral force itself, in a basis
   ``E = [e1 e2]`` of the plane normal to the shaft::

       y = E^T (f + K_hat x_c + B_hat v_c) = E^T [K_hat I, B_hat I, 0] s + noise,

   noise variance ``sigma_f^2 I_2`` per sample (``force_noise_N``; inflated by
   ``case2_noise_factor^2`` in case 2, where f is the separated port force). With the
   controller's force low-pass (time constant tau) f, x_c and v_c are low-passed
   alike and the slow trocar enters as ``LP(x_T) = x_T - tau v_T + tau^2 a_T``
   (:func:`force_measurement`). Why this model rather than a breathing model: it
   needs no period or waveform (sine, breathing, heartbeat, a recorded motion and a
   step are all tracked), it has no steady error on a constant acceleration (a
   constant-velocity filter of the same bandwidth lags a 0.25 Hz, 1 cm breathing
   by ~10 um), and its bandwidth ``(q K^2 / (sigma_f^2 T))^(1/6)`` is the one knob.
   The axial position (along the shaft) does not enter the lateral force; it is
   measured only by the case criterion: in case 1 with a lateral force above
   ``axial_min_force_N``, ``n^T x_T = n^T (x_ee + gamma_hat d_ins)`` with variance
   ``(axial_noise_Nm / |P f|)^2`` (the moment arm's resolution).

2. Wall: a circular excitation of the RCM in the lateral plane,
   ``x_exc = a (cos(w t) e1 + sin(w t) e2)`` (the hybrid law adds it to its
   target), makes the force respond at ``w``, where the trocar does not move. With
   complex lateral coordinates ``c(u) = e1.u + i e2.u`` and the high-passed (4th-order
   Butterworth at ``highpass_hz``, below w and above breathing and heartbeat) force
   and measured RCM position, the wall law at w is ``c(f) = -Z c(x_c)`` with the
   dynamic stiffness ``Z = K + i w B``. The known excitation phase
   ``zeta = exp(i w t)`` is the instrument (independent of the sensor noise and of
   the trocar's motion, unlike x_c itself in closed loop)::

       S_fz <- lam S_fz + c(f_hp) conj(zeta),   S_xz <- lam S_xz + c(x_hp) conj(zeta)
       Z_hat = -S_fz / S_xz,   K_hat = Re Z_hat,   B_hat = Im Z_hat / w

   recursive IV least squares with forgetting ``lam = exp(-T / forgetting_s)``; its
   confidence is ``var(Z_hat) = s_r^2 W2 / |S_xz|^2`` with ``W2 = sum lam^(2j)`` and
   ``s_r^2`` the residual's variance per sample near w (from the demodulated residual
   ``c(f_hp) + Z_hat c(x_hp)``: the in-band part is what the estimate averages). When
   the force low-pass of the controller is on, x_c passes through the same low-pass
   first, so that force and motion carry the same filter. The estimate is clamped
   to ``[K_min, K_max]``, ``[0, B_max]``.

Outliers. A lateral force is rejected, for at most ``max_reject_s``, when its
normalised innovation squared exceeds ``innovation_gate`` (20 sigma: only gross
outliers; a tighter gate mistakes the innovations of a wrongly guessed stiffness for
outliers and, reopening, makes the loop ring) or when, in
case 1, gamma_hat is informative (raw lateral force at least ``axial_min_force_N``)
and at least ``axial_gamma_tolerance`` from eta: the force is then not at the RCM (a
tip contact that the selector's dwell has not yet switched to case 2), and for three
time constants of the controller's force low-pass after a case switch (the filtered
force then mixes the two estimates); a force still rejected after ``max_reject_s``
is taken, the filter reopening with its initial covariance (the trocar did jump). gamma_hat is used
for the axial position only in case 1 with ``|gamma_hat - eta|`` below
``axial_gamma_tolerance`` and an innovation within the gate.

Holding. The trocar filter updates when every input is finite and
``estimate_held`` is 0 (a zero lateral force is a measurement too: the trocar is on
the shaft axis); otherwise it predicts only, with velocity and acceleration
reverting to zero (Ornstein-Uhlenbeck, time constant ``hold_velocity_tau_s``, their
covariance to the initial one), so the mean stays bounded and the covariance grows
(capped): the law sees the confidence drop. The wall estimate is more demanding: it
updates only in case 1 and when the wall answers the excitation (the fast demodulated force amplitude
``|LP(c(f_hp) conj(zeta))|`` at least ``min_response_N``; a zero force, an absent
wall or a force quantised below the sensor's resolution do not answer), and a new
stiffness is taken only once its standard error is below ``max_relative_std`` of it
(and after one forgetting time of data); otherwise it holds. The axial position has a weak prior
(``axial_prior_m``) about the registered start, which bounds its covariance when
gamma_hat says nothing.

Tracker fusion (``tracker_fusion: axial``). Along the shaft the F/T sensor is nearly
blind (docs/axial_observability.md: the lateral force does not depend on where along
the shaft the trocar is, and the moment arm needs forces far above what the hybrid law
leaves). An external tracker (optical markers on the trocar, ``tracker:``: latency,
frame period, noise) supplies that one direction: each new frame is the scalar
measurement ``n . x_m = n^T [I, -age I, age^2/2 I] s`` (:func:`tracker_axial_measurement`,
``age`` = latency + time since the frame), variance the tracker's noise squared. Only
the axial component is fused: laterally the wall force is three orders of magnitude
more informative, and a tracker's registration error would only bias it.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from rcm_drake.control.laws.hybrid.kalman import (
    ca_model,
    force_measurement,
    innovation_nis,
    kf_predict,
    kf_update,
    kf_update_scalar,
    lateral_basis,
    tracker_axial_measurement,
)
from rcm_drake.control.laws.hybrid.wall_identification import (
    butterworth_highpass_sos,
    dynamic_stiffness,
    excitation,
    iv_rls_step,
    sos_step,
)
from rcm_drake.control.laws.interface import declare_law_inputs
from rcm_drake.core.checks import ScenarioError, bad, in_range, nonneg, one_of, positive
from rcm_drake.core.tick_timing import controller_callback
from rcm_drake.sensing.sensor_model import lowpass_alpha
from rcm_drake.sensing.trocar_tracker import frame_steps, validate_tracker_config

__all__ = ["ObserverConfig", "validate_observer_config", "TrocarObserver", "OBSERVER_STATUS_NAMES",
           "tracker_frame", "TRACKER_FUSION"]


@dataclass
class ObserverConfig:
    """Trocar and wall observer (:class:`TrocarObserver`); defaults for an ATI Gamma at
    1 x its noise on the iiwa set-up (assumptions, see docs/hybrid.md)."""

    #: The wall stiffness/damping the observer starts from (a guess; N/m, N s/m), until
    #: the wall identification has its own estimate (~3 s). Assumed, generic: no
    #: per-trocar stiffness is published (../shared/reference/literature.md: sweep
    #: 250-1000 N/m), so the guess is that range's arithmetic middle, 625 N/m: every wall
    #: of the range is within 0.4 to 1.6 x it, short of a stiffness guessed 2 x too low,
    #: where the loop is marginal until the identification takes (measured, docs/hybrid.md;
    #: the range's geometric middle, 500 N/m, would put 1000 N/m there, and is the wall the
    #: scenarios assume). No damping is published either: guessed low (2.5 N s/m, half the
    #: scenarios' assumed 5), as a damping guessed high measured worse with a soft guess.
    #: Deliberately no scenario's true wall (tests/test_scenario.py checks diagrams/).
    K_env_initial: float = 625.0
    B_env_initial: float = 2.5
    #: Per-axis standard deviation of the lateral RCM force estimate per sample (N).
    force_noise_N: float = 0.0125
    #: Measurement noise factor in case 2 (the separated port force is less certain).
    case2_noise_factor: float = 3.0
    #: Trocar jerk PSD of the constant-acceleration model (m^2/s^5): bandwidth
    #: (q K^2 / (sigma_f^2 T))^(1/6), ~30 rad/s at the defaults.
    jerk_psd: float = 4.0e-4
    #: The jerk PSD along the shaft axis (m^2/s^5; 0: ``jerk_psd``). Along the shaft only
    #: a tracker (or gamma_hat) measures the trocar, much more coarsely than the wall
    #: force does across it: a smaller PSD there trades lag for noise.
    axial_jerk_psd: float = 0.0
    #: Initial standard deviations of the trocar position (m), velocity (m/s) and
    #: acceleration (m/s^2).
    initial_position_std_m: float = 0.001
    initial_velocity_std_m_s: float = 0.01
    initial_acceleration_std_m_s2: float = 0.1
    #: Cap of the position standard deviation while holding (m).
    max_position_std_m: float = 0.02
    #: While holding, the velocity and acceleration estimates decay with this time
    #: constant (s).
    hold_velocity_tau_s: float = 0.2
    #: Weak prior on the trocar's position along the shaft, about its registered start
    #: (that direction is not in the lateral force): one pseudo-measurement per step of
    #: variance ``axial_prior_m^2 * (1 s) / T`` (bounds the axial covariance).
    axial_prior_m: float = 0.002
    #: Moment-arm measurement: moment noise about x_ee (N m) and the lateral force
    #: below which gamma_hat is not used (N).
    axial_noise_Nm: float = 0.0015
    axial_min_force_N: float = 0.05
    #: The excitation: amplitude (m), frequency (Hz); 0 amplitude: none (then the wall
    #: estimate never updates and the observer never sees a response: it holds).
    excitation_amplitude_m: float = 2.0e-5
    excitation_hz: float = 6.0
    #: High-pass (4th-order Butterworth) before the identification (Hz).
    highpass_hz: float = 3.0
    #: Forgetting time constant of the wall estimate (s).
    forgetting_s: float = 1.5
    #: Time constant of the response detector (s) and its threshold (N).
    detector_tau_s: float = 0.2
    min_response_N: float = 0.001
    #: Outlier gate on the normalised innovation squared (2 degrees of freedom: 400 is a
    #: 20-sigma innovation); a force rejected for longer than ``max_reject_s`` is taken
    #: (the trocar did move: the filter reopens with the initial covariance).
    innovation_gate: float = 400.0
    max_reject_s: float = 0.05
    #: gamma_hat measures the trocar along the shaft only when |gamma_hat - eta| is below
    #: this (the selector's case-1 criterion; gamma_hat far from eta is a force elsewhere).
    axial_gamma_tolerance: float = 0.1
    #: A new wall estimate is taken once its standard error is below this fraction.
    max_relative_std: float = 0.15
    #: An external trocar tracker (optical markers, ``tracker:``) fused into the filter
    #: along the shaft, the direction the F/T sensor cannot see: ``none`` | ``axial``.
    #: Its latency, frame period and noise are the tracker's (scenario ``tracker:``).
    tracker_fusion: str = "none"
    #: Floor of the tracker's assumed noise standard deviation (m): a perfect tracker
    #: still gets a finite measurement variance.
    tracker_noise_floor_m: float = 1.0e-6
    #: Clamp of the wall estimate.
    K_min: float = 50.0
    K_max: float = 20000.0
    B_max: float = 200.0


def validate_observer_config(c: ObserverConfig, where: str) -> None:
    """Range checks, naming ``where.field``."""
    for name in ("K_env_initial", "force_noise_N", "jerk_psd", "initial_position_std_m",
                 "initial_velocity_std_m_s", "initial_acceleration_std_m_s2", "max_position_std_m",
                 "hold_velocity_tau_s",
                 "axial_noise_Nm", "axial_min_force_N", "excitation_hz", "highpass_hz",
                 "forgetting_s", "detector_tau_s", "min_response_N", "K_min", "K_max", "B_max",
                 "max_relative_std", "axial_prior_m", "innovation_gate", "axial_gamma_tolerance",
                 "tracker_noise_floor_m"):
        positive(f"{where}.{name}", getattr(c, name))
    one_of(f"{where}.tracker_fusion", c.tracker_fusion, TRACKER_FUSION)
    nonneg(f"{where}.B_env_initial", c.B_env_initial)
    nonneg(f"{where}.axial_jerk_psd", c.axial_jerk_psd)
    in_range(f"{where}.case2_noise_factor", c.case2_noise_factor, 1.0, 1e3)
    in_range(f"{where}.max_reject_s", c.max_reject_s, 0.0, 1.0, "s")
    in_range(f"{where}.excitation_amplitude_m", c.excitation_amplitude_m, 0.0, 0.001, "m")
    if not c.K_min < c.K_max:
        bad(f"{where}.K_min", c.K_min, f"a number below K_max ({c.K_max})")
    if not c.K_min <= c.K_env_initial <= c.K_max:
        bad(f"{where}.K_env_initial", c.K_env_initial, f"a number in [K_min, K_max] = "
            f"[{c.K_min}, {c.K_max}]")
    if not c.highpass_hz < c.excitation_hz:
        bad(f"{where}.highpass_hz", c.highpass_hz,
            f"a frequency below excitation_hz ({c.excitation_hz})")


#: Allowed values of ``ObserverConfig.tracker_fusion``.
TRACKER_FUSION = ("none", "axial")


def tracker_frame(t: float, period: float, steps: int) -> tuple[int, float]:
    """(index, time) of the tracker frame a discrete update at ``t`` reads, for frames
    every ``steps`` control periods held by a ZeroOrderHold (a frame taken at the same
    instant is not seen yet: index -1 before the first); with ``steps`` 1 (no hold) the
    current sample, index ``round(t / period)``."""
    if steps <= 1:
        return int(round(t / period)), t
    frame = steps * period
    j = math.ceil(t / frame - 1e-9) - 1
    return j, j * frame


#: Layout of the observer's ``observer_status`` output.
OBSERVER_STATUS_NAMES = (
    "informative",  # 1: this step updated the trocar estimate (else it held)
    "wall_updating",  # 1: this step updated the wall estimate
    "position_std_m",  # sqrt of the mean lateral position variance (about the shaft) (m)
    "K_env_std",  # standard error of K_env_hat (N/m)
    "response_N",  # the detector's demodulated force amplitude at the excitation (N)
    "axial_measured",  # 1: this step used gamma_hat for the axial position
    "rejected",  # 1: this step's force was rejected as an outlier (innovation gate)
    "tracker_fused",  # 1: this step fused a new tracker frame (along the shaft)
)


_TRACKER_FUSED = OBSERVER_STATUS_NAMES.index("tracker_fused")

# Layout of the ``filters`` state group (see TrocarObserver).
_N_SOS = 2  # second-order sections of the 4th-order high-pass


class TrocarObserver(LeafSystem):
    """Trocar and wall observer (module docstring), updated every ``period``.

    Construction: ``TrocarObserver(config, x_T0_W, n0_W, period, force_filter_hz=0)``:
    the trocar's registered position at t = 0 (the filter's start and the axial
    prior's centre), the shaft axis at t = 0 (picks the lateral basis' reference
    axis), the control period, and the cut-off of the controller's force low-pass
    (0: none), which the identification mirrors.

    Inputs (the law interface, :data:`~rcm_drake.control.laws.interface.LAW_INPUTS`;
    it reads ``f_rcm_hat_W``, ``d_ins_W``, ``x_ee_W``, ``eta``, ``case``,
    ``gamma_hat``, ``lateral_force``, ``estimate_held``; with ``tracker_fusion:
    axial`` also ``x_trocar_measured_W``, and ``reads_tracker`` is True).
    Outputs (from the state, so they break algebraic loops; world frame):
    ``x_trocar_hat_W`` (3, m), ``v_trocar_hat_W`` (3, m/s), ``a_trocar_hat_W`` (3),
    ``K_env_hat`` (1, N/m), ``B_env_hat`` (1, N s/m), ``observer_status`` (8,
    :data:`OBSERVER_STATUS_NAMES`); ``trocar_position_variance`` (2, m^2: the mean
    lateral variance and the axial one, about the current shaft axis from
    ``d_ins_W``); and, from the time and ``d_ins_W``: ``x_excitation_W``,
    ``v_excitation_W`` (3 each: the excitation the hybrid law adds to its target).

    Discrete state groups: ``trocar`` (3 groups of 3: x_T, v_T, a_T), ``trocar_covariance``
    (81), ``wall`` (2 groups of 1: K_hat, B_hat), ``wall_sums`` (9: Re/Im S_fz, Re/Im S_xz, W2,
    W1 = sum lam^j, Re/Im of the demodulated residual, its mean power), ``detector`` (2: Re/Im of
    the fast demodulation), ``filters`` (2 x 2 x 6 high-pass states for f and x_c, the
    low-passed x_c (3), x_c and f at the (re)start (3 + 3), the number of
    forces rejected in a row (1), the last case and the samples left of the blackout
    after a case switch (2), the samples since the (re)start (1; 0: restart at the next
    finite sample)), ``status`` (8), ``tracker_frame`` (1: the last tracker frame fused,
    -1 before the first).
    """

    def __init__(self, config: ObserverConfig, x_T0_W, n0_W, period: float,
                 force_filter_hz: float = 0.0, tracker=None):
        super().__init__()
        validate_observer_config(config, "law_settings.observer")
        c = self.config = config
        self.period = T = float(period)
        # the tracker fused along the shaft: its latency, frame steps and variance
        self.reads_tracker = c.tracker_fusion != "none"
        #: the tracker's settings (its latency, frame period, noise), when fused
        self.tracker = tracker
        if self.reads_tracker:
            if tracker is None:
                raise ScenarioError(
                    f"law_settings.tracker: not stated, and law_settings.observer.tracker_fusion "
                    f"= {c.tracker_fusion!r} fuses a tracker; allowed: a tracker stating its "
                    "latency_s, position_noise_m and frame_period_s (there is no default tracker)")
            validate_tracker_config(tracker, "law_settings.tracker", T)
            tracker = self.tracker
            self._trk_latency = float(tracker.latency_s)
            self._trk_steps = frame_steps(tracker, T)
            self._trk_r = max(float(tracker.position_noise_m), c.tracker_noise_floor_m) ** 2
        self._F, self._Q = ca_model(T, c.jerk_psd)
        # along the shaft: Q + (q_ax / q - 1) kron(Q1, n n^T) (the model is linear in q)
        q_ax = c.axial_jerk_psd or c.jerk_psd
        self._Q1_axial_delta = (q_ax / c.jerk_psd - 1.0) * self._Q[::3, ::3]
        self._omega = 2 * math.pi * c.excitation_hz
        self._sos = butterworth_highpass_sos(c.highpass_hz, T, 2 * _N_SOS)
        self._lam = math.exp(-T / c.forgetting_s)
        self._W1_min = (1.0 - math.exp(-1.0)) / (1.0 - self._lam)  # one forgetting time of data
        self._lam_det = math.exp(-T / c.detector_tau_s)
        # the identification waits for the high-passes to settle after a (re)start
        self._settle_steps = round(2.0 / c.highpass_hz / T)
        self._max_reject = round(c.max_reject_s / T)
        # a force rejected for longer than max_reject_s reopens the filter
        self._P_reopen = np.diag([c.initial_position_std_m**2] * 3
                                 + [c.initial_velocity_std_m_s**2] * 3
                                 + [c.initial_acceleration_std_m_s2**2] * 3)
        self._alpha_lp = lowpass_alpha(force_filter_hz, T) if force_filter_hz > 0 else 1.0
        self._tau_lp = (1.0 - self._alpha_lp) / self._alpha_lp * T  # its low-frequency delay
        self._switch_steps = math.ceil(3 * self._tau_lp / T)  # three low-pass time constants
        rho = math.exp(-T / c.hold_velocity_tau_s)
        # while holding, velocity and acceleration are Ornstein-Uhlenbeck processes
        # reverting to zero with the initial standard deviations (consistent covariance)
        self._hold_D = np.array([1.0] * 3 + [rho] * 6)
        self._hold_Q = np.diag([0.0] * 3 + [(1 - rho * rho) * c.initial_velocity_std_m_s**2] * 3
                               + [(1 - rho * rho) * c.initial_acceleration_std_m_s2**2] * 3)
        n0 = np.asarray(n0_W, float) / np.linalg.norm(n0_W)
        axes = np.eye(3)
        self._r_ref = axes[int(np.argmin(np.abs(axes @ n0)))]
        self._P_cap = c.max_position_std_m**2
        self._x_T0 = np.asarray(x_T0_W, float).copy()
        self._r_axial_prior = c.axial_prior_m**2 / T  # variance per step: axial_prior_m^2 (1 s)/T
        self._R_force = {1.0: c.force_noise_N**2 * np.eye(2),
                         2.0: (c.force_noise_N * c.case2_noise_factor) ** 2 * np.eye(2)}
        self._zeros6 = np.zeros(6)

        ports = declare_law_inputs(self)
        self._in = {name: ports[name] for name in
                    ("f_rcm_hat_W", "d_ins_W", "x_ee_W", "eta", "case", "gamma_hat",
                     "estimate_held", "lateral_force", "x_trocar_measured_W")}
        s0 = np.concatenate((self._x_T0, np.zeros(6)))
        P0 = np.diag([c.initial_position_std_m**2] * 3 + [c.initial_velocity_std_m_s**2] * 3
                     + [c.initial_acceleration_std_m_s2**2] * 3)
        # One group per output read every step (x_T, v_T, a_T, K_hat, B_hat, status): the
        # outputs are then Drake's state output ports (no Python callback).
        self._trocar = [self.DeclareDiscreteState(BasicVector(s0[i:i + 3])) for i in (0, 3, 6)]
        self._cov = self.DeclareDiscreteState(BasicVector(P0.ravel()))
        self._wall = [self.DeclareDiscreteState(BasicVector([value]))
                      for value in (c.K_env_initial, c.B_env_initial)]
        self._sums = self.DeclareDiscreteState(BasicVector(np.zeros(9)))
        self._det = self.DeclareDiscreteState(BasicVector(np.zeros(2)))
        self._nf = _N_SOS * 2 * 3
        self._filters = self.DeclareDiscreteState(BasicVector(np.zeros(2 * self._nf + 13)))
        self._status = self.DeclareDiscreteState(BasicVector(np.zeros(len(OBSERVER_STATUS_NAMES))))
        self._frame = self.DeclareDiscreteState(BasicVector([-1.0]))  # last tracker frame fused
        self.DeclarePeriodicDiscreteUpdateEvent(T, 0.0, controller_callback(self._update))

        def state_port(name, group):
            return self.DeclareStateOutputPort(name, group)

        self.x_trocar_hat_output = state_port("x_trocar_hat_W", self._trocar[0])
        self.v_trocar_hat_output = state_port("v_trocar_hat_W", self._trocar[1])
        self.a_trocar_hat_output = state_port("a_trocar_hat_W", self._trocar[2])
        self.K_env_hat_output = state_port("K_env_hat", self._wall[0])
        self.B_env_hat_output = state_port("B_env_hat", self._wall[1])
        self.status_output = state_port("observer_status", self._status)
        self.position_variance_output = self.DeclareVectorOutputPort(
            "trocar_position_variance", 2, controller_callback(self._calc_position_variance),
            prerequisites_of_calc={self.xd_ticket(), self._in["d_ins_W"].ticket()})
        self._exc_cache = self.DeclareCacheEntry(
            "excitation", ValueProducer(allocate=AbstractValue.Make(np.zeros(6)).Clone,
                                        calc=controller_callback(self._calc_excitation)),
            {self.time_ticket(), self._in["d_ins_W"].ticket()})
        exc = {self._exc_cache.ticket()}
        self.x_excitation_output = self.DeclareVectorOutputPort(
            "x_excitation_W", 3, controller_callback(lambda ctx, out: out.SetFromVector(self._exc_cache.Eval(ctx)[:3])),
            prerequisites_of_calc=exc)
        self.v_excitation_output = self.DeclareVectorOutputPort(
            "v_excitation_W", 3, controller_callback(lambda ctx, out: out.SetFromVector(self._exc_cache.Eval(ctx)[3:])),
            prerequisites_of_calc=exc)

    # -- helpers ------------------------------------------------------------
    def _axis(self, context):
        """Unit shaft axis from d_ins_W, or None if degenerate/non-finite."""
        d = self._in["d_ins_W"].Eval(context)
        norm = math.sqrt(d.dot(d))  # np.linalg.norm's own sum, without its checks
        if not (math.isfinite(norm) and norm > 1e-9):
            return None
        return d / norm

    def _calc_excitation(self, context, value):
        n = self._axis(context)
        if n is None or self.config.excitation_amplitude_m == 0.0:
            value.set_value(self._zeros6)
            return
        x, v = excitation(context.get_time(), self.config.excitation_amplitude_m, self._omega,
                          lateral_basis(n, self._r_ref))
        value.set_value(np.concatenate((x, v)))

    def _calc_position_variance(self, context, output):
        P = context.get_discrete_state(self._cov).value().reshape(9, 9)[:3, :3]
        n = self._axis(context)
        if n is None:
            v = float(np.trace(P)) / 3
            output.SetFromVector([v, v])
            return
        E = lateral_basis(n, self._r_ref)
        output.SetFromVector([float(np.trace(E.T @ P @ E)) / 2, float(n @ P @ n)])

    # -- the update ---------------------------------------------------------
    def _identify(self, sums, K, B, c_f: complex, c_x: complex, zeta: complex, status):
        """One step of the wall identification (item 2); returns (sums, K, B)."""
        c, lam = self.config, self._lam
        S_fz, S_xz, W2 = iv_rls_step([complex(sums[0], sums[1]), complex(sums[2], sums[3]),
                                      sums[4]], c_f, c_x, zeta, lam)
        W1 = lam * sums[5] + 1.0
        KB = dynamic_stiffness(S_fz, S_xz, self._omega)
        Z = complex(KB[0], self._omega * KB[1]) if KB is not None else complex(K, self._omega * B)
        # the residual of the candidate, demodulated (its part near w, which is what
        # the estimate averages), and that part's power
        ld = self._lam_det
        r_d = ld * complex(sums[6], sums[7]) + (1 - ld) * (c_f + Z * c_x) * zeta.conjugate()
        p_r = lam * sums[8] + (1 - lam) * abs(r_d) ** 2
        sums = [S_fz.real, S_fz.imag, S_xz.real, S_xz.imag, W2, W1, r_d.real, r_d.imag, p_r]
        if KB is not None and math.isfinite(KB[0]) and math.isfinite(KB[1]):
            # standard error of Re Z; the candidate is taken only once it is that sure,
            # over at least one forgetting time of data
            # in-band residual variance per sample: p_r (1 + ld) / (1 - ld) (exact for
            # white residuals, and right for coloured ones near w)
            # (p_r, an average started at zero, divided by its weight W1 (1 - lam))
            s_r2 = p_r / (W1 * (1.0 - lam)) * (1 + ld) / (1 - ld)
            std = math.sqrt(s_r2 * W2 / 2.0) / max(abs(S_xz), 1e-300)
            status[3] = std
            if std <= c.max_relative_std * abs(KB[0]) and W1 >= self._W1_min:
                K = min(max(KB[0], c.K_min), c.K_max)
                B = min(max(KB[1], 0.0), c.B_max)
                status[1] = 1.0
        return sums, K, B

    def _fuse_tracker(self, context, s, P, n, status):
        """A new tracker frame, if there is one, as a measurement along the shaft axis n
        (:func:`tracker_axial_measurement`); returns (s, P, index of the last frame
        fused). A non-finite frame or one beyond the innovation gate is skipped."""
        last = context.get_discrete_state(self._frame).value()[0]
        t = context.get_time()
        j, t_frame = tracker_frame(t, self.period, self._trk_steps)
        if j < 0 or j <= last:
            return s, P, last
        x_m = self._in["x_trocar_measured_W"].Eval(context)
        if not np.isfinite(x_m).all():
            return s, P, float(j)
        y, h = tracker_axial_measurement(x_m, n, self._trk_latency + t - t_frame)
        S = float(h @ P @ h) + self._trk_r
        if (y - float(h @ s)) ** 2 / S <= self.config.innovation_gate:
            s, P = kf_update_scalar(s, P, y, h, self._trk_r)
            status[_TRACKER_FUSED] = 1.0
        return s, P, float(j)

    def _update(self, context, discrete_state):
        c = self.config
        xd = context.get_discrete_state()
        s_old = np.concatenate([xd.get_value(group) for group in self._trocar])
        P_old = context.get_discrete_state(self._cov).value().reshape(9, 9)
        (K,), (B,) = (xd.get_value(group).tolist() for group in self._wall)
        sums = context.get_discrete_state(self._sums).value().tolist()
        det = context.get_discrete_state(self._det).value().tolist()
        filt = context.get_discrete_state(self._filters).value().copy()
        nf = self._nf
        z = filt[:2 * nf].reshape(_N_SOS, 2, 6)  # high-pass states, f (3) and x_c (3)
        x_lp, x_ref = filt[2 * nf:2 * nf + 3], filt[2 * nf + 3:2 * nf + 6]
        f_ref, rejected, running = filt[2 * nf + 6:2 * nf + 9], filt[-2], filt[-1]
        last_case, blackout = filt[2 * nf + 9], filt[2 * nf + 10]

        f = self._in["f_rcm_hat_W"].Eval(context)
        d = self._in["d_ins_W"].Eval(context)
        x_ee = self._in["x_ee_W"].Eval(context)
        eta = float(self._in["eta"].Eval(context)[0])
        case = float(self._in["case"].Eval(context)[0])
        held = float(self._in["estimate_held"].Eval(context)[0])
        n = self._axis(context)
        finite = (n is not None and held == 0.0 and math.isfinite(eta) and case in (1.0, 2.0)
                  and np.isfinite(f).all() and np.isfinite(x_ee).all())
        status = [0.0] * len(OBSERVER_STATUS_NAMES)
        Q = self._Q
        if n is not None and self._Q1_axial_delta[0, 0] != 0.0:
            Q = Q + np.kron(self._Q1_axial_delta, np.outer(n, n))
        s, P = kf_predict(s_old, P_old, self._F, Q)
        E = lateral_basis(n, self._r_ref) if n is not None else None  # the plane across the shaft
        if finite:
            x_c = x_ee + eta * d
            # identification signals: the force, and x_c through the force's low-pass,
            # relative to their values at the (re)start, where the high-passes start at
            # rest (the first sample, or the first after held or non-finite input)
            if running == 0.0:
                x_ref, x_lp, f_ref = x_c.copy(), x_c.copy(), f.copy()
                z[:] = 0.0
            x_lp_prev = x_lp
            x_lp = x_lp + self._alpha_lp * (x_c - x_lp)
            v_lp = (x_lp - x_lp_prev) / self.period
            hp = sos_step(self._sos, z, np.concatenate((f - f_ref, x_lp - x_ref)))
            f_hp, x_hp = hp[:3], hp[3:]
            running += 1.0
            t = context.get_time()
            zeta = complex(math.cos(self._omega * t), math.sin(self._omega * t))
            e1, e2 = E[:, 0], E[:, 1]
            c_f = complex(e1 @ f_hp, e2 @ f_hp)
            c_x = complex(e1 @ x_hp, e2 @ x_hp)
            dc = complex(det[0], det[1]) * self._lam_det + (1 - self._lam_det) * c_f * zeta.conjugate()
            det = [dc.real, dc.imag]
            status[4] = response = abs(dc)  # the force's component turning with the excitation
            if (response >= c.min_response_N and c.excitation_amplitude_m > 0 and case == 1.0
                    and running > self._settle_steps):
                sums, K, B = self._identify(sums, K, B, c_f, c_x, zeta, status)
            # the force measures the trocar (a zero force: the trocar is on the shaft axis)
            y, H = force_measurement(f, x_lp, v_lp, E, K, B, self._tau_lp)
            R = self._R_force[case]
            nu, S, nis = innovation_nis(s, P, y, H, R)
            gamma = float(self._in["gamma_hat"].Eval(context)[0])
            lat_raw = float(self._in["lateral_force"].Eval(context)[0])
            # gamma_hat informative and far from eta: the force is not at the RCM (a tip
            # contact the selector has not switched to case 2 for yet)
            off_rcm = (case == 1.0 and lat_raw >= c.axial_min_force_N
                       and not abs(gamma - eta) < c.axial_gamma_tolerance)
            # after a case switch the low-passed force mixes both estimates for a while
            switched = last_case and case != last_case
            blackout = self._switch_steps if switched else max(blackout - 1.0, 0.0)
            last_case = case
            if (nis > c.innovation_gate or off_rcm or blackout > 0) and rejected < self._max_reject:
                # an outlier (e.g. a tip force before the selector switches to case 2)
                rejected += 1.0
                status[6] = 1.0
            else:
                if rejected >= self._max_reject:  # it persists: the trocar did move
                    P = P + self._P_reopen
                    nu, S, _ = innovation_nis(s, P, y, H, R)
                s, P, _, _ = kf_update(s, P, y, H, R, nu, S)
                rejected = 0.0
                status[0] = 1.0
                f_lat = math.hypot(e1 @ f, e2 @ f)
                # gamma_hat measures the trocar along the shaft only for an RCM force
                # (case 1 and gamma_hat near eta, the selector's criterion)
                if (case == 1.0 and f_lat >= c.axial_min_force_N and math.isfinite(gamma)
                        and abs(gamma - eta) < c.axial_gamma_tolerance):
                    h = np.zeros(9)
                    h[:3] = n
                    y_ax, r_ax = float(n @ (x_ee + gamma * d)), (c.axial_noise_Nm / f_lat) ** 2
                    S_ax = float(h @ P @ h) + r_ax
                    if (y_ax - float(h @ s)) ** 2 / S_ax <= c.innovation_gate:
                        s, P = kf_update_scalar(s, P, y_ax, h, r_ax)
                        status[5] = 1.0
        if not finite:  # hold: velocity and acceleration revert to their priors (an
            # outlier is only skipped: the prediction carries on)
            D = self._hold_D
            s = D * s
            P = (D[:, None] * P) * D[None, :] + self._hold_Q
        if self.reads_tracker and n is not None:
            s, P, frame = self._fuse_tracker(context, s, P, n, status)
            discrete_state.set_value(self._frame, [frame])
        if n is not None:  # the axial prior: the trocar stays near its registered position
            h = np.zeros(9)
            h[:3] = n
            s, P = kf_update_scalar(s, P, float(n @ self._x_T0), h, self._r_axial_prior)
        var = max(P[0, 0], P[1, 1], P[2, 2])  # the largest position variance
        if var > self._P_cap:  # bounded while holding
            P *= self._P_cap / var
        if not (np.isfinite(s).all() and np.isfinite(P).all()):  # numeric trouble: keep the last
            s, P, status[0] = s_old.copy(), P_old.copy(), 0.0
        if n is not None:
            status[2] = math.sqrt(max(float(np.trace(E.T @ P[:3, :3] @ E)) / 2, 0.0))
        else:
            status[2] = math.sqrt(max(float(np.trace(P[:3, :3])) / 3, 0.0))
        for i, group in enumerate(self._trocar):
            discrete_state.set_value(group, s[3 * i:3 * i + 3])
        discrete_state.set_value(self._cov, P.ravel())
        discrete_state.get_mutable_value(self._wall[0])[0] = K
        discrete_state.get_mutable_value(self._wall[1])[0] = B
        discrete_state.set_value(self._sums, np.array(sums))
        discrete_state.set_value(self._det, np.array(det))
        filt[:2 * nf] = z.ravel()
        filt[2 * nf:2 * nf + 3] = x_lp
        filt[2 * nf + 3:2 * nf + 6] = x_ref
        filt[2 * nf + 6:2 * nf + 9] = f_ref
        filt[2 * nf + 9], filt[2 * nf + 10] = last_case, blackout
        filt[-2] = rejected
        filt[-1] = running if finite else 0.0
        discrete_state.set_value(self._filters, filt)
        discrete_state.set_value(self._status, np.array(status))
