"""Case selector (paper, section "Criterion to Determine which Case", eq. gama_criterion).

``GammaCaseSelector`` chooses between the case-1 estimate (a single force at the RCM)
and the case-2 estimate (forces at the RCM and at the tip) from the criterion
``e = |gamma_hat - eta|``: gamma_hat close to eta means the load acts at the RCM.
A hysteresis band around ``tolerance`` prevents chattering, and the case is held
while the lateral force is too small for gamma_hat to carry information.
"""

import math
from dataclasses import dataclass

from pydrake.systems.framework import BasicVector, LeafSystem

from rcm_drake.control.estimator import EstimatorConfig
from rcm_drake.core.checks import bad, nonneg, positive, sample_period
from rcm_drake.core.per_step import all_finite, declare_part_ports, sample_index

__all__ = ["SelectorConfig", "validate_selector_config", "GammaCaseSelector", "SELECTION_LAYOUT"]

#: Layout of the ``selection`` output.
SELECTION_LAYOUT = {"f_rcm_hat_W": 3, "case": 1, "switch_since": 1}


@dataclass
class SelectorConfig:
    """Settings of :class:`GammaCaseSelector` (scenario key ``selector``).

    tolerance: threshold (> 0) on ``|gamma_hat - eta|`` between case 1 and case 2.
    hysteresis: width (>= 0, < 2 tolerance) of the band centred on ``tolerance``:
        case 1 -> 2 above ``tolerance + hysteresis/2``, case 2 -> 1 below
        ``tolerance - hysteresis/2``.
    dwell_s: a switch needs its condition to hold for this long, on consecutive
        samples (s, >= 0; 0: at once). Against a noisy gamma_hat crossing the band
        for a sample or two; a real second force lasts far longer.
    """

    tolerance: float = 0.1
    hysteresis: float = 0.04
    dwell_s: float = 0.0


def validate_selector_config(config: SelectorConfig, where: str = "selector") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    positive(f"{where}.tolerance", config.tolerance)
    nonneg(f"{where}.hysteresis", config.hysteresis)
    if config.hysteresis >= 2 * config.tolerance:
        bad(f"{where}.hysteresis", config.hysteresis,
            f"a number below 2 * {where}.tolerance ({2 * config.tolerance:g})")
    nonneg(f"{where}.dwell_s", config.dwell_s)


class GammaCaseSelector(LeafSystem):
    """Chooses the RCM force estimate, case 1 or case 2.

    Construction: ``GammaCaseSelector(config=None, period=1e-3,
    min_lateral_force_N=EstimatorConfig.min_lateral_force_N)``: a
    :class:`SelectorConfig`, the period (s) of the update that stores the case, and
    the lateral force (N) below which gamma_hat carries no information (the
    estimator's ``min_lateral_force_N``).

    Inputs (all world frame where vectors):
      ``gamma_hat`` (1), ``eta`` (1), ``lateral_force`` (1, N),
      ``f_rcm_case1_W`` (3, N), ``f_rcm_case2_W`` (3, N): force BY the body ON the shaft.
    Outputs:
      ``f_rcm_hat_W`` (3, N): the chosen estimate (zero if it is non-finite),
      ``case`` (1): 1.0 or 2.0;
      ``selection`` (5): ``[f_rcm_hat_W; case; switch_since]`` (:data:`SELECTION_LAYOUT`),
      the one per-step computation, of which the two above are slices
      (``switch_since`` is what the update stores, see State).
    State (discrete, two named groups): ``case_state`` the current case (1.0 or
    2.0, initially 1.0); ``switch_since_state`` the sample index
    ``k = floor(t / period + 1e-6)`` at which the current run of samples asking for
    a switch began (-1: none, initially). The outputs are direct feedthrough: the
    case is computed from the inputs and the state; the periodic update stores what
    the output used (time-stamped, so evaluating again at the same sample gives the
    same).

    Rule with ``e = |gamma_hat - eta|``: in case 1 switch to 2 when
    ``e > tolerance + hysteresis/2``; in case 2 switch to 1 when
    ``e < tolerance - hysteresis/2``; keep the case while
    ``lateral_force < min_lateral_force_N`` or when gamma_hat, eta or lateral_force is
    non-finite. With ``dwell_s > 0`` the switch happens only once the rule has asked
    for it on ``round(dwell_s / period)`` consecutive samples.
    """

    def __init__(self, config: SelectorConfig | None = None, period: float = 1e-3,
                 min_lateral_force_N: float = EstimatorConfig.min_lateral_force_N):
        super().__init__()
        self.config = p = config if config is not None else SelectorConfig()
        validate_selector_config(p, "SelectorConfig")
        self.period = sample_period("period", period)
        nonneg("min_lateral_force_N", min_lateral_force_N)
        self._up = p.tolerance + 0.5 * p.hysteresis
        self._down = p.tolerance - 0.5 * p.hysteresis
        self._min_lat = float(min_lateral_force_N)
        self._n_dwell = max(1, int(round(p.dwell_s / self.period)))

        self.gamma_hat_input = self.DeclareVectorInputPort("gamma_hat", 1)
        self.eta_input = self.DeclareVectorInputPort("eta", 1)
        self.lateral_force_input = self.DeclareVectorInputPort("lateral_force", 1)
        self.f_rcm_case1_input = self.DeclareVectorInputPort("f_rcm_case1_W", 3)
        self.f_rcm_case2_input = self.DeclareVectorInputPort("f_rcm_case2_W", 3)

        #: Named state: the current case, and where the current run of samples
        #: asking for a switch began (sample index, -1: none).
        self.case_state = int(self.DeclareDiscreteState(BasicVector([1.0])))
        self.switch_since_state = int(self.DeclareDiscreteState(BasicVector([-1.0])))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)

        # The per-step computation is ONE output, ``selection`` = [f_rcm_hat_W (3);
        # case; switch_since]: the choice and the state the update stores (one
        # Python callback per step; the controller splits it with a C++
        # Demultiplexer). The named outputs are slices of it.
        self.selection_output = self.DeclareVectorOutputPort(
            "selection", 5, self._calc_selection,
            prerequisites_of_calc={self.all_input_ports_ticket(), self.xd_ticket(), self.time_ticket()})
        parts = declare_part_ports(self, self.selection_output, SELECTION_LAYOUT)
        self.f_rcm_hat_output = parts["f_rcm_hat_W"]
        self.case_output = parts["case"]

    # -- logic --------------------------------------------------------------
    def next_case(self, case: int, gamma_hat: float, eta: float, lateral_force: float) -> int:
        """The case rule (pure function of the stored case and the criterion inputs)."""
        if not (math.isfinite(gamma_hat) and math.isfinite(eta) and math.isfinite(lateral_force)):
            return case
        if lateral_force < self._min_lat:
            return case
        e = abs(gamma_hat - eta)
        if case == 1 and e > self._up:
            return 2
        if case == 2 and e < self._down:
            return 1
        return case

    def _calc_selection(self, context, output):
        stored = 2 if context.get_discrete_state(self.case_state).value()[0] == 2.0 else 1
        since = context.get_discrete_state(self.switch_since_state).value()[0]
        (lat,) = self.lateral_force_input.Eval(context).tolist()
        wanted = stored
        # next_case keeps the case when lateral_force < min_lateral_force_N or is
        # NaN: gamma_hat and eta are then not needed (not evaluated).
        if lat >= self._min_lat:
            (gamma,) = self.gamma_hat_input.Eval(context).tolist()
            (eta,) = self.eta_input.Eval(context).tolist()
            wanted = self.next_case(stored, gamma, eta, lat)
        case = stored
        if wanted == stored:
            since = -1.0
        else:
            k = float(sample_index(context.get_time(), self.period))
            if since < 0.0 or since > k:
                since = k  # a run of samples asking for the switch begins
            if k - since + 1.0 >= self._n_dwell:
                case, since = wanted, -1.0
        f = (self.f_rcm_case2_input if case == 2 else self.f_rcm_case1_input).Eval(context).tolist()
        if not all_finite(f):
            f = [0.0, 0.0, 0.0]
        f += (float(case), since)
        output.SetFromVector(f)

    # -- callbacks ----------------------------------------------------------
    def _update(self, context, discrete_state):
        # discrete_state starts as a copy of the current state: write on a change only.
        _, _, _, case, since = self.selection_output.Eval(context).tolist()
        stored_case = discrete_state.get_mutable_value(self.case_state)
        if case != stored_case[0]:
            stored_case[0] = case
        stored_since = discrete_state.get_mutable_value(self.switch_since_state)
        if since != stored_since[0]:
            stored_since[0] = since
