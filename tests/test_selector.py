"""GammaCaseSelector: switching rule, hysteresis, low-force hold, finite outputs."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcm_drake.control.selector import GammaCaseSelector, SelectorConfig

F1 = np.array([1.0, 2.0, 3.0])
F2 = np.array([-4.0, 5.0, -6.0])


def _make(config=None):
    sel = GammaCaseSelector(config or SelectorConfig())
    ctx = sel.CreateDefaultContext()
    sel.f_rcm_case1_input.FixValue(ctx, F1)
    sel.f_rcm_case2_input.FixValue(ctx, F2)
    return sel, ctx


def _step(sel, ctx, gamma_hat, eta=0.25, lateral=1.0):
    """Set the inputs, read the outputs, then run one periodic update."""
    sel.gamma_hat_input.FixValue(ctx, [gamma_hat])
    sel.eta_input.FixValue(ctx, [eta])
    sel.lateral_force_input.FixValue(ctx, [lateral])
    case = sel.case_output.Eval(ctx)[0]
    f = sel.f_rcm_hat_output.Eval(ctx).copy()
    ctx.SetDiscreteState(sel.EvalUniquePeriodicDiscreteUpdate(ctx))
    return case, f


def _stored_case(sel, ctx):
    return ctx.get_discrete_state(sel.case_state).GetAtIndex(0)


def test_initial_case_is_1_and_outputs_case1_estimate():
    sel, ctx = _make()
    case, f = _step(sel, ctx, gamma_hat=0.25)
    assert case == 1.0
    np.testing.assert_array_equal(f, F1)


def test_switches_where_and_only_where_it_should():
    # tolerance 0.1, hysteresis 0.04: up at e > 0.12, down at e < 0.08.
    sel, ctx = _make()
    eta = 0.25
    seq = [
        (0.25 + 0.119, 1),  # inside the band from case 1: stay
        (0.25 + 0.121, 2),  # above: switch to 2
        (0.25 + 0.09, 2),  # inside the band from case 2: stay (hysteresis)
        (0.25 - 0.09, 2),  # symmetric in |e|
        (0.25 + 0.079, 1),  # below the lower edge: back to 1
        (0.25 + 0.11, 1),  # band again: stay in 1
        (0.25 - 0.13, 2),  # far below eta counts too
    ]
    for gamma, expected in seq:
        case, f = _step(sel, ctx, gamma, eta)
        assert case == expected, (gamma, case, expected)
        np.testing.assert_array_equal(f, F2 if expected == 2 else F1)
        # The state holds the case the output used.
        assert _stored_case(sel, ctx) == expected


def test_output_is_direct_feedthrough():
    """The output reflects the switch at the same instant (no 1-step delay)."""
    sel, ctx = _make()
    sel.gamma_hat_input.FixValue(ctx, [0.9])
    sel.eta_input.FixValue(ctx, [0.25])
    sel.lateral_force_input.FixValue(ctx, [1.0])
    assert _stored_case(sel, ctx) == 1.0
    assert sel.case_output.Eval(ctx)[0] == 2.0
    np.testing.assert_array_equal(sel.f_rcm_hat_output.Eval(ctx), F2)


def test_low_lateral_force_holds_case():
    sel, ctx = _make()
    assert _step(sel, ctx, 0.9, lateral=0.049)[0] == 1  # would switch, but no information
    assert _step(sel, ctx, 0.9, lateral=0.051)[0] == 2
    assert _step(sel, ctx, 0.25, lateral=0.0)[0] == 2  # would go back, but no information
    assert _step(sel, ctx, 0.25, lateral=0.2)[0] == 1


def test_config_validated():
    with pytest.raises(ValueError, match="hysteresis"):
        GammaCaseSelector(SelectorConfig(tolerance=0.1, hysteresis=0.3))
    with pytest.raises(ValueError, match="period"):
        GammaCaseSelector(SelectorConfig(), period=0.0)
    with pytest.raises(ValueError, match="tolerance"):
        GammaCaseSelector(SelectorConfig(tolerance=float("nan")))
    with pytest.raises(ValueError, match="min_lateral_force_N"):
        GammaCaseSelector(SelectorConfig(), min_lateral_force_N=-1.0)


weird = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e308, 0.0]),
)


@settings(max_examples=60, deadline=None)
@given(
    g=weird,
    eta=weird,
    lat=weird,
    f1=st.lists(weird, min_size=3, max_size=3),
    f2=st.lists(weird, min_size=3, max_size=3),
    start_case=st.sampled_from([1.0, 2.0]),
)
def test_non_finite_inputs_give_finite_outputs(g, eta, lat, f1, f2, start_case):
    sel = GammaCaseSelector()
    ctx = sel.CreateDefaultContext()
    ctx.SetDiscreteState(sel.case_state, [start_case])
    for port, val in (
        (sel.gamma_hat_input, [g]),
        (sel.eta_input, [eta]),
        (sel.lateral_force_input, [lat]),
        (sel.f_rcm_case1_input, f1),
        (sel.f_rcm_case2_input, f2),
    ):
        port.FixValue(ctx, np.array(val, dtype=float))
    case = sel.case_output.Eval(ctx)[0]
    f = sel.f_rcm_hat_output.Eval(ctx)
    assert case in (1.0, 2.0)
    assert np.all(np.isfinite(f))
    if not (np.isfinite(g) and np.isfinite(eta) and np.isfinite(lat)):
        assert case == start_case  # no information: keep the case
    chosen = np.array(f2 if case == 2.0 else f1, dtype=float)
    if np.all(np.isfinite(chosen)):
        np.testing.assert_array_equal(f, chosen)
    else:
        np.testing.assert_array_equal(f, 0.0)
    new = sel.EvalUniquePeriodicDiscreteUpdate(ctx).get_value(sel.case_state)[0]
    assert new == case


def test_dwell_needs_consecutive_samples_before_a_switch():
    """dwell_s: a noisy one-sample crossing does not switch; a lasting one does,
    after exactly round(dwell_s / period) samples."""
    sel = GammaCaseSelector(SelectorConfig(dwell_s=0.005), period=1e-3)
    ctx = sel.CreateDefaultContext()
    sel.f_rcm_case1_input.FixValue(ctx, F1)
    sel.f_rcm_case2_input.FixValue(ctx, F2)
    cases = []
    pattern = [0.9, 0.25, 0.9, 0.9, 0.25] + [0.9] * 6  # spikes, then a lasting load
    for k, gamma in enumerate(pattern):
        ctx.SetTime(k * 1e-3)
        case, _ = _step(sel, ctx, gamma)
        # Evaluating again after the update at the same sample changes nothing.
        assert sel.case_output.Eval(ctx)[0] == case
        cases.append(case)
    assert cases == [1.0] * 9 + [2.0] * 2  # the 5th consecutive request switches
