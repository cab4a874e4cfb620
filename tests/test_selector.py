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


# --- the sequential test on the tip-force estimate ----------------------------------

from rcm_drake.control.selector import (  # noqa: E402
    cusum_threshold,
    log_sinhc,
    tip_force_llr,
    tip_test_parameters,
    tip_test_step,
)

SIGMA = np.diag([0.01, 0.012, 0.025]) ** 2  # N^2: the order of 1 x Gamma noise


def _sphere_points(n=4000):
    """Nearly uniform unit vectors (a Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def test_llr_is_the_log_of_the_density_ratio_averaged_over_directions():
    """H1: mean lam u with u uniform on the sphere; the ratio of densities at z is the
    average over u of exp(lam u.z - lam^2/2): the closed form must match it."""
    u = _sphere_points()
    rng = np.random.default_rng(3)
    for lam in (0.5, 3.0, 8.0):
        for _ in range(5):
            z = rng.normal(size=3) * rng.uniform(0.1, 3.0)
            ratio = np.mean(np.exp(lam * u @ z - 0.5 * lam ** 2))
            assert tip_force_llr(np.linalg.norm(z), lam) == pytest.approx(np.log(ratio), abs=2e-3, rel=1e-3)
    # log_sinhc: the direct formula where it does not overflow, and its series at 0
    for x in (1e-2, 0.5, 5.0, 300.0):
        assert log_sinhc(x) == pytest.approx(np.log(np.sinh(x) / x), rel=1e-9)
    assert log_sinhc(1e-4) == pytest.approx(np.log(np.sinh(1e-4) / 1e-4), rel=1e-6)  # the series
    assert log_sinhc(1e-3 * (1 - 1e-12)) == pytest.approx(log_sinhc(1e-3), rel=1e-9)  # continuous
    assert log_sinhc(1e5) == pytest.approx(1e5 - np.log(2e5))  # no overflow


def test_parameters_from_the_covariance():
    W, lam, f1, C = tip_test_parameters(SIGMA, 0.0, 0.05)
    np.testing.assert_allclose(W @ C @ W.T, np.eye(3), atol=1e-12)  # W whitens the noise
    assert f1 == pytest.approx(3.0 * 0.025)  # TIP_FORCE_SNR x the noisiest direction's std
    assert lam == pytest.approx(3.0)
    W, lam, f1, C = tip_test_parameters(np.zeros((3, 3)), 0.01, 0.05)  # an ideal sensor
    assert f1 == 0.05 and lam == pytest.approx(5.0)
    with pytest.raises(ValueError, match="positive definite"):
        tip_test_parameters(np.zeros((3, 3)), 0.0, 0.05)


def _run_test(forces, W, lam, h, clip):
    """The test's decisions along a sequence of tip-force estimates (the pure functions)."""
    present, S_on, S_off, out = False, 0.0, 0.0, []
    for f in forces:
        present, S_on, S_off = tip_test_step(present, S_on, S_off,
                                             tip_force_llr(np.linalg.norm(W @ f), lam), h, clip)
        out.append(present)
    return np.array(out)


def test_false_alarm_rate_is_at_most_one_per_arl0():
    """With no tip force (white Gaussian estimates of the assumed covariance), the onset
    CUSUM's false alarms come at most once per ARL0 on average (h = ln ARL0 in
    samples, Lorden's bound); a short ARL0 here so that they can be counted."""
    W, lam, f1, C = tip_test_parameters(SIGMA, 0.0, 0.05)
    arl0 = 200  # samples
    h = cusum_threshold(arl0 * 1e-3, 1e-3)
    rng = np.random.default_rng(7)
    L = np.linalg.cholesky(C)
    n = 100_000
    noise = rng.normal(size=(n, 3)) @ L.T
    alarms, present, S_on, S_off = 0, False, 0.0, 0.0
    for f in noise:
        present, S_on, S_off = tip_test_step(False, S_on, 0.0, tip_force_llr(np.linalg.norm(W @ f), lam),
                                             h, h / 5)
        if present:
            alarms += 1
            S_on = 0.0
    assert alarms <= n / arl0
    # and the real threshold (10 h at 1 kHz) gives none
    h_real = cusum_threshold(36000.0, 1e-3)
    assert not _run_test(noise, W, lam, h_real, h_real / 5).any()


def test_detects_a_force_of_f1_in_any_direction_and_its_end_within_a_few_samples():
    W, lam, f1, C = tip_test_parameters(SIGMA, 0.0, 0.05)
    h = cusum_threshold(36000.0, 1e-3)
    rng = np.random.default_rng(11)
    L = np.linalg.cholesky(C)
    for direction in ([1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.3, -0.8, 0.5]):
        u = np.array(direction) / np.linalg.norm(direction)
        force = np.vstack([np.zeros((100, 3)), np.tile(f1 * u, (300, 1)), np.zeros((200, 3))])
        present = _run_test(force + rng.normal(size=force.shape) @ L.T, W, lam, h, h / 5)
        assert not present[:100].any()
        onset = np.flatnonzero(present)[0] - 100 + 1  # samples of evidence
        assert 5 <= onset <= 40, onset  # at least min_decision_samples, then a few tens
        assert present[100 + 40:400].all()  # no chatter during the contact
        release = np.flatnonzero(~present[400:])[0] + 1
        assert 5 <= release <= 40, release
        assert not present[400 + 40:].any()


def test_block_follows_the_equations_sample_by_sample():
    """System level: the block's outputs and one discrete update each step against the
    pure functions, for a contact that comes and goes with the lateral force below the
    criterion's range (the case is the test's alone)."""
    cfg = SelectorConfig(mean_time_between_false_alarms_s=36000.0, min_decision_samples=5, model_error_N=0.0)
    sel = GammaCaseSelector(cfg, period=1e-3, tip_force_covariance_W=SIGMA, eta0=0.25)
    ctx = sel.CreateDefaultContext()
    sel.f_rcm_case1_input.FixValue(ctx, F1)
    sel.f_rcm_case2_input.FixValue(ctx, F2)
    sel.gamma_hat_input.FixValue(ctx, [0.9])  # far from eta: the criterion would say 2 ...
    sel.eta_input.FixValue(ctx, [0.25])
    sel.lateral_force_input.FixValue(ctx, [0.02])  # ... but 0.02 N carries no information
    W, lam, f1, C = tip_test_parameters(SIGMA, 0.0, cfg.min_tip_force_N)
    h = cusum_threshold(36000.0, 1e-3)
    rng = np.random.default_rng(5)
    f = np.vstack([np.zeros((50, 3)), np.tile([0.0, 0.3, 0.0], (100, 1)), np.zeros((80, 3))])
    f = f + rng.normal(size=f.shape) @ np.linalg.cholesky(C).T
    present, S_on, S_off = False, 0.0, 0.0
    cases = []
    for k, fk in enumerate(f):
        ctx.SetTime(k * 1e-3)
        sel.f_ins_case2_input.FixValue(ctx, fk)
        present, S_on, S_off = tip_test_step(present, S_on, S_off,
                                             tip_force_llr(np.linalg.norm(W @ fk), lam), h, h / 5)
        case, out = _step_block(sel, ctx)
        assert case == (2.0 if present else 1.0)
        np.testing.assert_array_equal(out, F2 if present else F1)
        assert ctx.get_discrete_state(sel.tip_force_state).GetAtIndex(0) == float(present)
        assert ctx.get_discrete_state(sel.onset_cusum_state).GetAtIndex(0) == pytest.approx(S_on, abs=1e-9)
        assert ctx.get_discrete_state(sel.release_cusum_state).GetAtIndex(0) == pytest.approx(S_off, abs=1e-9)
        assert ctx.get_discrete_state(sel.case_state).GetAtIndex(0) == 1.0  # the criterion abstained
        cases.append(case)
    cases = np.array(cases)
    assert not (cases[:50] == 2).any() and (cases[50 + 10:150] == 2).all() and (cases[150 + 15:] == 1).all()


def _step_block(sel, ctx):
    case = sel.case_output.Eval(ctx)[0]
    f = sel.f_rcm_hat_output.Eval(ctx).copy()
    ctx.SetDiscreteState(sel.EvalUniquePeriodicDiscreteUpdate(ctx))
    return case, f


def test_criterion_votes_only_above_its_noise_and_the_case_is_either_vote():
    """With a noisy sensor the criterion needs a lateral force of snr x sigma (1 - eta) /
    (tolerance - hysteresis/2); above it, gamma_hat far from eta gives case 2 with no
    evidence from the test (f_ins zero)."""
    sel = GammaCaseSelector(SelectorConfig(), period=1e-3, tip_force_covariance_W=SIGMA, eta0=0.25,
                            d_ins0_W=(0.0, 0.0, -1.0))
    sigma_lat = 0.012  # the larger lateral std of SIGMA (the shaft along z)
    assert sel.gamma_min_force_N == pytest.approx(4.0 * sigma_lat * 0.75 / 0.08)
    ctx = sel.CreateDefaultContext()
    sel.f_rcm_case1_input.FixValue(ctx, F1)
    sel.f_rcm_case2_input.FixValue(ctx, F2)
    sel.f_ins_case2_input.FixValue(ctx, np.zeros(3))
    below, above = 0.9 * sel.gamma_min_force_N, 1.1 * sel.gamma_min_force_N
    assert _step(sel, ctx, 0.9, lateral=below)[0] == 1
    assert _step(sel, ctx, 0.9, lateral=above)[0] == 2
    assert ctx.get_discrete_state(sel.tip_force_state).GetAtIndex(0) == 0.0
    # uninformative again: the criterion abstains (asks for 1), the test says no force
    assert _step(sel, ctx, 0.9, lateral=below)[0] == 1


def test_without_the_test_the_criterion_alone_keeps_its_case_where_uninformative():
    sel = GammaCaseSelector(SelectorConfig(tip_force_test=False), tip_force_covariance_W=SIGMA)
    ctx = sel.CreateDefaultContext()
    for port, v in ((sel.f_rcm_case1_input, F1), (sel.f_rcm_case2_input, F2),
                    (sel.f_ins_case2_input, [0.0, 5.0, 0.0])):  # a large tip force, ignored
        port.FixValue(ctx, v)
    big = 2 * sel.gamma_min_force_N
    assert _step(sel, ctx, 0.25, lateral=big)[0] == 1
    assert _step(sel, ctx, 0.9, lateral=big)[0] == 2
    assert _step(sel, ctx, 0.25, lateral=0.0)[0] == 2  # no information: kept


def test_criterion_range_follows_eta_and_never_drops_below_min_lateral_force():
    sel = GammaCaseSelector(SelectorConfig(), tip_force_covariance_W=SIGMA, min_lateral_force_N=0.05)
    k = 4.0 * 0.012 / 0.08
    assert sel.gamma_min_force(0.25) == pytest.approx(k * 0.75)
    assert sel.gamma_min_force(0.5) == pytest.approx(k * 0.5)
    assert sel.gamma_min_force(0.99) == 0.05  # the estimator's floor
    assert GammaCaseSelector(SelectorConfig()).gamma_min_force(0.25) == 0.05  # an ideal sensor
