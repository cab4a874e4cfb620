"""Case selector (paper, section "Criterion to Determine which Case", eq. gama_criterion),
with a sequential test of whether a tip force is present (docs/selector.md).

``GammaCaseSelector`` chooses between the case-1 estimate (a single force at the RCM)
and the case-2 estimate (forces at the RCM and at the tip). Two detectors of one
hypothesis, "a force acts at the tip", each with its own state, vote; the case is 2
while either says so:

* the paper's criterion ``e = |gamma_hat - eta|`` with a hysteresis band around
  ``tolerance`` and a dwell, counted only where it carries information: the lateral
  force at least ``min_lateral_force_N`` and large enough that gamma_hat's noise
  (from the sensor's) is a small part of the band (:func:`gamma_informative_force`).
  It sees a tip force RELATIVE to the lateral force (``e ~ (1 - eta) |f_ins| / F``);
* a CUSUM (Page's sequential probability ratio test, restarted at each decision) on
  the case-2 tip-force estimate ``f_ins_case2_W`` against the noise the sensor's
  configuration implies: ``H0: f_ins = 0`` against ``H1: |f_ins| = f1`` in a direction
  nobody knows (:func:`tip_force_llr`), onset when the evidence for H1 reaches
  ``h = ln(ARL0 / period)``, release when the evidence for H0 does, ARL0 the mean time
  between false alarms (:func:`cusum_threshold`). It sees a tip force in NEWTONS,
  whatever the lateral force: so the case returns to 1 after a contact, when the law
  has brought the lateral force to almost nothing and gamma_hat says nothing.

The equations are the plain functions below; the block calls them on Python floats.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from rcm_drake.control.estimator import EstimatorConfig, lateral_covariance
from rcm_drake.core.checks import bad, boolean, nonneg, positive, sample_period
from rcm_drake.core.per_step import all_finite, declare_part_ports, sample_index
from rcm_drake.core.tick_timing import controller_callback

__all__ = ["SelectorConfig", "validate_selector_config", "GammaCaseSelector", "SELECTION_LAYOUT",
           "log_sinhc", "tip_force_llr", "cusum_threshold", "cusum_step", "tip_test_step",
           "tip_test_parameters", "gamma_rule", "gamma_informative_force", "lateral_std",
           "TIP_FORCE_SNR", "SELECTION_STORED"]

#: Layout of the ``selection`` output.
SELECTION_LAYOUT = {"f_rcm_hat_W": 3, "case": 1, "switch_since": 1, "gamma_case": 1,
                    "tip_force_present": 1, "onset_cusum": 1, "release_cusum": 1}
#: Where the stored state (vote, switch_since, tip_force_present, onset_cusum,
#: release_cusum) is in ``selection``: what the update stores.
SELECTION_STORED = (5, 4, 6, 7, 8)

#: The test's alternative is at least this many standard deviations of the tip-force
#: estimate's noise (its largest direction): below about 2 a force in an unknown
#: direction carries little evidence per sample (docs/selector.md).
TIP_FORCE_SNR = 3.0


@dataclass
class SelectorConfig:
    """Settings of :class:`GammaCaseSelector` (scenario key ``selector``).

    tolerance: threshold (> 0) on ``|gamma_hat - eta|`` between case 1 and case 2.
    hysteresis: width (>= 0, < 2 tolerance) of the band centred on ``tolerance``:
        case 1 -> 2 above ``tolerance + hysteresis/2``, case 2 -> 1 below
        ``tolerance - hysteresis/2``.
    dwell_s: the paper's criterion switches its vote only once its condition held
        for this long, on consecutive samples (s, >= 0; 0: at once).
    gamma_snr: the criterion votes only where the lateral force F makes its
        decision margin, ``(tolerance - hysteresis/2) F / (1 - eta)`` in tip force,
        at least this many standard deviations of the tip-force estimate's lateral
        noise (> 0; see gamma_informative_force).
    tip_force_test: the sequential test on the tip-force estimate (true | false;
        false: the paper's criterion alone, holding its case where uninformative).
    min_tip_force_N: the test's alternative f1 (N, > 0): a tip force at least this
        large, and at least TIP_FORCE_SNR standard deviations of the estimate's
        noise. Forces below about f1 / 2 are taken for none.
    mean_time_between_false_alarms_s: ARL0 (s, > 0) of each CUSUM: the mean time
        between false onsets with no tip force (and false releases under a force
        of f1); sets the decision threshold h = ln(ARL0 / period). Default 10 h.
    min_decision_samples: a decision needs the evidence of at least this many
        samples (an integer >= 1): each sample's log-likelihood ratio is clipped to
        +-h / min_decision_samples, so one outlier never decides.
    model_error_N: the standard deviation (N, >= 0) of the tip-force estimate's
        error with no tip force that is not the sensor's noise (payload model, eta
        against the true port point), added in quadrature to the sensor's noise:
        what the test assumes with an ideal sensor. Measured: up to 0.011 N on
        breathing_iiwa with an ideal sensor (docs/selector.md).
    """

    tolerance: float = 0.1
    hysteresis: float = 0.04
    dwell_s: float = 0.0
    gamma_snr: float = 4.0
    tip_force_test: bool = True
    min_tip_force_N: float = 0.05
    mean_time_between_false_alarms_s: float = 36000.0
    min_decision_samples: int = 5
    model_error_N: float = 0.01


def validate_selector_config(config: SelectorConfig, where: str = "selector") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    positive(f"{where}.tolerance", config.tolerance)
    nonneg(f"{where}.hysteresis", config.hysteresis)
    if config.hysteresis >= 2 * config.tolerance:
        bad(f"{where}.hysteresis", config.hysteresis,
            f"a number below 2 * {where}.tolerance ({2 * config.tolerance:g})")
    nonneg(f"{where}.dwell_s", config.dwell_s)
    positive(f"{where}.gamma_snr", config.gamma_snr)
    boolean(f"{where}.tip_force_test", config.tip_force_test)
    positive(f"{where}.min_tip_force_N", config.min_tip_force_N)
    positive(f"{where}.mean_time_between_false_alarms_s", config.mean_time_between_false_alarms_s)
    n = config.min_decision_samples
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        bad(f"{where}.min_decision_samples", n, "an integer >= 1")
    nonneg(f"{where}.model_error_N", config.model_error_N)


# -- the equations (plain functions; the block calls them on Python floats) --------

def log_sinhc(x: float) -> float:
    """``log(sinh(x) / x)`` for x >= 0, without overflow (``x - log(2x) +
    log1p(-exp(-2x))`` above 1e-3, its series ``x^2/6 - x^4/180`` below)."""
    if x < 1e-3:
        x2 = x * x
        return x2 / 6.0 - x2 * x2 / 180.0
    return x - math.log(2.0 * x) + math.log1p(-math.exp(-2.0 * x))


def tip_force_llr(r: float, lam: float) -> float:
    """Log-likelihood ratio of one sample for ``H1: |f| = f1`` (direction uniform on
    the sphere) against ``H0: f = 0``, from ``r = |W f_hat|``, the norm of the
    whitened estimate (W = Sigma^-1/2, so ``W f_hat ~ N(W f, I)``), and ``lam = f1 /
    sqrt(lambda_max(Sigma))`` (the whitened size of f1 in the noisiest direction; a
    force of f1 elsewhere is larger after whitening, so the test is conservative).
    In 3 dimensions the ratio of the non-central to the central chi density is
    ``exp(-lam^2/2) sinh(lam r) / (lam r)``: ``llr = -lam^2/2 + log_sinhc(lam r)``."""
    return -0.5 * lam * lam + log_sinhc(lam * r)


def cusum_threshold(mean_time_between_false_alarms_s: float, period: float) -> float:
    """The CUSUM decision threshold ``h = ln(ARL0 / period)``: the average run length
    to a false alarm of Page's test with threshold h is at least ``e^h`` samples
    (Lorden 1971), so h = ln(ARL0 in samples) keeps false alarms at most one per
    ARL0 on average."""
    return math.log(max(mean_time_between_false_alarms_s / period, 1.0))


def cusum_step(S: float, increment: float, h: float) -> tuple[float, bool]:
    """One step of Page's CUSUM ``S <- max(0, S + increment)``; returns (S, S >= h)."""
    S = max(0.0, S + increment)
    return S, S >= h


def tip_test_step(present: bool, S_on: float, S_off: float, llr: float, h: float,
                  clip: float) -> tuple[bool, float, float]:
    """The two-sided sequential test: without a tip force (``present`` False) the
    onset CUSUM accumulates the clipped llr; at h the force is declared present and
    both statistics restart at 0. With one, the release CUSUM accumulates -llr; at h
    the force is declared gone. ``clip`` bounds each sample's contribution
    (``|llr| <= clip``). Returns (present, S_on, S_off)."""
    llr = min(max(llr, -clip), clip)
    if not present:
        S_on, hit = cusum_step(S_on, llr, h)
        if hit:
            return True, 0.0, 0.0
        return False, S_on, 0.0
    S_off, hit = cusum_step(S_off, -llr, h)
    if hit:
        return False, 0.0, 0.0
    return True, 0.0, S_off


def gamma_rule(case: int, gamma_hat: float, eta: float, up: float, down: float) -> int:
    """The paper's criterion with hysteresis: ``e = |gamma_hat - eta|``; from case 1 to
    2 above ``up``, from 2 to 1 below ``down``, else the case kept."""
    e = abs(float(gamma_hat) - float(eta))  # Python floats: a huge finite input gives inf, no warning
    if case == 1 and e > up:
        return 2
    if case == 2 and e < down:
        return 1
    return case


def gamma_informative_force(sigma_lateral_N: float, eta: float, tolerance: float, hysteresis: float,
                            snr: float, min_lateral_force_N: float) -> float:
    """The lateral force (N) from which the paper's criterion votes. For a tip force
    small against the lateral force F, ``|gamma_hat - eta| ~ (1 - eta) |P f_ins| / F``:
    the criterion compares the tip-force estimate with ``tolerance F / (1 - eta)``.
    Its noise is the estimate's lateral noise ``sigma_lateral_N``; so the criterion
    is informative when its nearer edge, ``(tolerance - hysteresis/2) F / (1 -
    eta)``, is ``snr`` standard deviations of it: ``F >= snr sigma (1 - eta) /
    (tolerance - hysteresis/2)``, and at least ``min_lateral_force_N``."""
    margin = tolerance - 0.5 * hysteresis
    return max(min_lateral_force_N, snr * sigma_lateral_N * (1.0 - eta) / margin)


def lateral_std(covariance_W, d_ins_W) -> float:
    """The largest standard deviation (N) of the tip-force estimate across the shaft:
    the square root of the largest eigenvalue of ``P Sigma P`` (P = I - n n^T)."""
    return float(math.sqrt(max(np.linalg.eigvalsh(lateral_covariance(covariance_W, d_ins_W))[-1], 0.0)))


def tip_test_parameters(covariance_W, model_error_N: float, min_tip_force_N: float):
    """(W, lam, f1, Sigma): the whitening matrix ``W = Sigma^-1/2`` of the tip-force
    estimate's error with no tip force, ``Sigma = covariance_W + model_error_N^2 I``
    (3 x 3, world), the alternative ``f1 = max(min_tip_force_N, TIP_FORCE_SNR
    sqrt(lambda_max(Sigma)))`` and its whitened size ``lam = f1 / sqrt(lambda_max)``."""
    C = np.asarray(covariance_W, float) + float(model_error_N) ** 2 * np.eye(3)
    w, V = np.linalg.eigh(0.5 * (C + C.T))
    if not w[0] > 0.0:
        raise ValueError("the tip-force noise covariance must be positive definite (a sensor "
                         "noise or selector.model_error_N > 0)")
    W = (V / np.sqrt(w)) @ V.T
    s_max = float(math.sqrt(w[-1]))
    f1 = max(float(min_tip_force_N), TIP_FORCE_SNR * s_max)
    return W, f1 / s_max, f1, C


class GammaCaseSelector(LeafSystem):
    """Chooses the RCM force estimate, case 1 or case 2.

    Construction: ``GammaCaseSelector(config=None, period=1e-3,
    min_lateral_force_N=EstimatorConfig.min_lateral_force_N,
    tip_force_covariance_W=None, eta0=0.25, d_ins0_W=(0, 0, -1))``: a
    :class:`SelectorConfig`, the period (s) of the update that stores the state, the
    lateral force (N) below which gamma_hat carries no information (the estimator's
    ``min_lateral_force_N``), and, not user settings, the covariance (3 x 3, N^2,
    world) of the case-2 tip-force estimate's noise that the sensor's configuration
    implies (the assembly computes it, rcm_drake.sim.controller; None: zero, an ideal
    sensor) at the start pose, where eta is ``eta0`` and the shaft ``d_ins0_W``.

    Inputs (all world frame where vectors):
      ``gamma_hat`` (1), ``eta`` (1), ``lateral_force`` (1, N),
      ``f_rcm_case1_W`` (3, N), ``f_rcm_case2_W`` (3, N): force BY the body ON the shaft;
      ``f_ins_case2_W`` (3, N): the case-2 tip-force estimate, the test's data
      (optional: left unconnected, the test does not run, as with
      ``tip_force_test`` false).
    Outputs:
      ``f_rcm_hat_W`` (3, N): the chosen estimate (zero if it is non-finite),
      ``case`` (1): 1.0 or 2.0, ``tip_force_present`` (1): the test's decision (0/1);
      ``selection`` (9): :data:`SELECTION_LAYOUT`, the one per-step computation, of
      which the others are slices (its last five entries are what the update stores).
    State (discrete, named groups): ``case_state`` the paper's criterion's case (1.0
    or 2.0, initially 1.0); ``switch_since_state`` the sample index ``k = floor(t /
    period + 1e-6)`` at which its current run of samples asking for a switch began
    (-1: none, initially); ``tip_force_state`` the test's decision (0.0 / 1.0,
    initially 0.0); ``onset_cusum_state``, ``release_cusum_state`` its two statistics
    (initially 0). The outputs are direct feedthrough (computed from the inputs and
    the state); the periodic update stores what the output used (time-stamped, so
    evaluating again at the same sample gives the same).

    Rule. The criterion's case, with ``e = |gamma_hat - eta|`` (:func:`gamma_rule`):
    from 1 to 2 when ``e > tolerance + hysteresis/2``, from 2 to 1 when ``e <
    tolerance - hysteresis/2``, each only once asked on ``round(dwell_s / period)``
    consecutive samples; kept when gamma_hat, eta or lateral_force is non-finite.
    Where it is uninformative (``lateral_force`` below
    :func:`gamma_informative_force`) it asks for 1 while the test runs (the test
    decides there) and is kept without the test (the paper's rule alone). The test
    (:func:`tip_test_step`) on ``r = |W f_ins_case2_W|``, skipped on a non-finite
    estimate. The selected case: 2 when the criterion's case is 2 or the test says
    a tip force is present, else 1.
    """

    def __init__(self, config: SelectorConfig | None = None, period: float = 1e-3,
                 min_lateral_force_N: float = EstimatorConfig.min_lateral_force_N,
                 tip_force_covariance_W=None, eta0: float = 0.25, d_ins0_W=(0.0, 0.0, -1.0)):
        super().__init__()
        self.config = p = config if config is not None else SelectorConfig()
        validate_selector_config(p, "SelectorConfig")
        self.period = sample_period("period", period)
        nonneg("min_lateral_force_N", min_lateral_force_N)
        cov = np.zeros((3, 3)) if tip_force_covariance_W is None else np.asarray(tip_force_covariance_W, float)
        if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
            raise ValueError(f"tip_force_covariance_W must be a finite 3 x 3 matrix, got {cov!r}")
        self._up = p.tolerance + 0.5 * p.hysteresis
        self._down = p.tolerance - 0.5 * p.hysteresis
        self._min_lat = float(min_lateral_force_N)
        self._n_dwell = max(1, int(round(p.dwell_s / self.period)))
        self._test = bool(p.tip_force_test)
        #: The sensor's share of the tip-force estimate's noise (N^2, world).
        self.tip_force_covariance_W = cov
        W, lam, f1, C = tip_test_parameters(cov, p.model_error_N, p.min_tip_force_N)
        #: The test's whitening matrix, alternative (N) and its whitened size, threshold.
        self.whitening, self.f1, self.lam = W, f1, lam
        self.threshold = cusum_threshold(p.mean_time_between_false_alarms_s, self.period)
        self._clip = self.threshold / p.min_decision_samples
        self._W = tuple(tuple(row) for row in W.tolist())
        # The criterion's noise: the sensor's alone (the model's error is systematic;
        # the criterion's tolerance is what it allows for), across the start shaft.
        self.gamma_sigma_N = lateral_std(cov, d_ins0_W)
        self.gamma_min_force_N = gamma_informative_force(
            self.gamma_sigma_N, eta0, p.tolerance, p.hysteresis, p.gamma_snr, self._min_lat)
        # gamma_min_force(eta) = max(min_lateral_force_N, k (1 - eta))
        self._gamma_k = p.gamma_snr * self.gamma_sigma_N / (p.tolerance - 0.5 * p.hysteresis)

        self.gamma_hat_input = self.DeclareVectorInputPort("gamma_hat", 1)
        self.eta_input = self.DeclareVectorInputPort("eta", 1)
        self.lateral_force_input = self.DeclareVectorInputPort("lateral_force", 1)
        self.f_rcm_case1_input = self.DeclareVectorInputPort("f_rcm_case1_W", 3)
        self.f_rcm_case2_input = self.DeclareVectorInputPort("f_rcm_case2_W", 3)
        self.f_ins_case2_input = self.DeclareVectorInputPort("f_ins_case2_W", 3)

        #: Named state (see the class docstring).
        self.case_state = int(self.DeclareDiscreteState(BasicVector([1.0])))
        self.switch_since_state = int(self.DeclareDiscreteState(BasicVector([-1.0])))
        self.tip_force_state = int(self.DeclareDiscreteState(BasicVector([0.0])))
        self.onset_cusum_state = int(self.DeclareDiscreteState(BasicVector([0.0])))
        self.release_cusum_state = int(self.DeclareDiscreteState(BasicVector([0.0])))
        # state group -> its value's index in ``selection`` (SELECTION_LAYOUT)
        # the stored groups in the order of selection_values' ``stored``
        self._stored_groups = (self.case_state, self.switch_since_state, self.tip_force_state,
                               self.onset_cusum_state, self.release_cusum_state)
        self._stored = list(zip(self._stored_groups, SELECTION_STORED))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, controller_callback(self._update))

        # The per-step computation is ONE output, ``selection`` (SELECTION_LAYOUT): the
        # choice and the state the update stores (one Python callback per step; the
        # controller splits it with a C++ Demultiplexer). The named outputs are slices.
        self.selection_output = self.DeclareVectorOutputPort(
            "selection", sum(SELECTION_LAYOUT.values()), controller_callback(self._calc_selection),
            prerequisites_of_calc={self.all_input_ports_ticket(), self.xd_ticket(), self.time_ticket()})
        parts = declare_part_ports(self, self.selection_output, SELECTION_LAYOUT)
        self.f_rcm_hat_output = parts["f_rcm_hat_W"]
        self.case_output = parts["case"]
        self.tip_force_present_output = parts["tip_force_present"]

    # -- logic --------------------------------------------------------------
    def gamma_min_force(self, eta: float) -> float:
        """:func:`gamma_informative_force` at this eta (N)."""
        return max(self._min_lat, self._gamma_k * (1.0 - eta))

    def next_case(self, case: int, gamma_hat: float, eta: float, lateral_force: float,
                  abstain: bool = False) -> int:
        """The criterion's vote from its stored vote and the criterion inputs (no
        dwell): kept on non-finite input; where uninformative, 1 (``abstain``: the
        test decides there) or kept; else :func:`gamma_rule`."""
        if not (math.isfinite(gamma_hat) and math.isfinite(eta) and math.isfinite(lateral_force)):
            return case
        if lateral_force < self.gamma_min_force(eta):
            return 1 if abstain else case
        return gamma_rule(case, gamma_hat, eta, self._up, self._down)

    def tip_llr(self, f_ins_W) -> float:
        """The llr of one tip-force estimate (:func:`tip_force_llr` of ``|W f|``)."""
        (w00, w01, w02), (w10, w11, w12), (w20, w21, w22) = self._W
        f0, f1, f2 = f_ins_W
        z0 = w00 * f0 + w01 * f1 + w02 * f2
        z1 = w10 * f0 + w11 * f1 + w12 * f2
        z2 = w20 * f0 + w21 * f1 + w22 * f2
        return tip_force_llr(math.sqrt(z0 * z0 + z1 * z1 + z2 * z2), self.lam)

    def _test_active(self, context) -> bool:
        """The test runs when configured and its input has a value (connected or fixed)."""
        return self._test and self.f_ins_case2_input.HasValue(context)

    def selection_values(self, stored, k: int, test: bool, lateral_force: float, gamma_hat: float,
                         eta: float, f_rcm_case1_W, f_rcm_case2_W, f_ins_case2_W) -> list:
        """The ``selection`` output (:data:`SELECTION_LAYOUT`, a list of 9 floats) at
        sample ``k`` from the stored state ``stored`` = (vote, switch_since,
        tip_force_present, onset_cusum, release_cusum) and the inputs as floats
        (vectors as lists; ``f_ins_case2_W`` read only when ``test``, the sequential
        test running)."""
        vote_stored, since, present_stored, S_on, S_off = stored
        vote = 2 if vote_stored == 2.0 else 1
        present = present_stored == 1.0
        # The paper's criterion (with dwell).
        lat = lateral_force
        if not math.isfinite(lat) or (lat < self._min_lat and not test):
            wanted = vote  # no information: kept (gamma_hat and eta not needed)
        else:
            wanted = self.next_case(vote, gamma_hat, eta, lat, abstain=test)
        if wanted == vote:
            since = -1.0
        else:
            k = float(k)
            if since < 0.0 or since > k:
                since = k  # a run of samples asking for the switch begins
            if k - since + 1.0 >= self._n_dwell:
                vote, since = wanted, -1.0
        # The sequential test on the tip-force estimate.
        if test:
            f = f_ins_case2_W
            if all_finite(f):
                present, S_on, S_off = tip_test_step(present, S_on, S_off, self.tip_llr(f),
                                                     self.threshold, self._clip)
        case = 2 if (vote == 2 or present) else 1
        f = list(f_rcm_case2_W if case == 2 else f_rcm_case1_W)
        if not all_finite(f):
            f = [0.0, 0.0, 0.0]
        f += (float(case), since, float(vote), 1.0 if present else 0.0, S_on, S_off)
        return f

    def stored_state(self, context) -> tuple:
        """(vote, switch_since, tip_force_present, onset_cusum, release_cusum): the
        stored state of ``context``, in the order :meth:`selection_values` takes."""
        xd = context.get_discrete_state()
        return tuple(xd.get_value(group)[0] for group in self._stored_groups)

    def _calc_selection(self, context, output):
        test = self._test_active(context)
        output.SetFromVector(self.selection_values(
            self.stored_state(context), sample_index(context.get_time(), self.period), test,
            self.lateral_force_input.Eval(context)[0], self.gamma_hat_input.Eval(context)[0],
            self.eta_input.Eval(context)[0], self.f_rcm_case1_input.Eval(context).tolist(),
            self.f_rcm_case2_input.Eval(context).tolist(),
            self.f_ins_case2_input.Eval(context).tolist() if test else None))

    # -- callbacks ----------------------------------------------------------
    def _update(self, context, discrete_state):
        # discrete_state starts as a copy of the current state: write on a change only.
        selection = self.selection_output.Eval(context).tolist()
        for group, i in self._stored:
            stored = discrete_state.get_mutable_value(group)
            if selection[i] != stored[0]:
                stored[0] = selection[i]
