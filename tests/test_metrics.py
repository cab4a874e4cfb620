"""Metrics of synthetic runs whose values are known in closed form."""

import json
import math

import numpy as np
import pytest

from rcm_drake.analysis import metrics as M

# A tilted shaft: unit axis n and two unit vectors normal to it.
N_AX = np.array([0.6, 0.0, -0.8])
U1 = np.array([0.0, 1.0, 0.0])
U2 = np.array([0.8, 0.0, 0.6])
W_DIAG = (U1 + U2) / math.sqrt(2.0)  # lateral, not along any world axis
L = 0.3  # shaft length, m


def col(a):
    return np.asarray(a, dtype=float).reshape(-1, 1)


def base_signals(t):
    """A run with no RCM error, no force and no tip error; tests add what they check."""
    t = np.asarray(t, dtype=float)
    n = t.size
    x_ee = np.column_stack([np.full(n, 0.5), 0.01 * t, np.full(n, 0.6)])  # drifting
    x_ins = x_ee + L * N_AX
    zeros3 = np.zeros((n, 3))
    return {
        "t": t,
        "x_trocar_W": x_ee + 0.25 * L * N_AX,
        "x_ee_W": x_ee,
        "x_ins_W": x_ins,
        "x_ins_desired_W": x_ins.copy(),
        "v_ins_W": np.tile([0.0, 0.01, 0.0], (n, 1)),
        "v_ins_desired_W": np.tile([0.0, 0.01, 0.0], (n, 1)),
        "f_port_W": zeros3.copy(),
        "f_tip_W": zeros3.copy(),
        "f_rcm_hat_W": zeros3.copy(),
        "f_ins_hat_W": zeros3.copy(),
        "gamma_hat": np.ones(n),
        "eta": np.full(n, 0.25),
        "case": np.ones(n, dtype=int),
        "q": np.zeros((n, 7)),
        "q_cmd": np.zeros((n, 7)),
    }


# 1 Hz sampled 100 times a period: sums of sin^2 over whole periods are exact.
DT = 0.01
T = np.arange(1000) * DT  # 0 .. 9.99 s; steady window (default) is t >= 4.995
A0, A1 = 0.005, 0.002  # lateral trocar amplitude before / after t = 3 s


@pytest.fixture
def run():
    s = base_signals(T)
    amp = np.where(T < 3.0, A0, A1)
    axial = 0.3 + 0.1 * np.sin(0.7 * T)  # trocar slides along the shaft: must not count
    s["x_trocar_W"] = s["x_ee_W"] + L * col(axial) * N_AX + col(amp * np.sin(2 * np.pi * T)) * W_DIAG
    s["eta"] = 0.25 + 0.001 * T
    # |f_port| = 5 |cos|, part of it axial.
    s["f_port_W"] = col(np.cos(2 * np.pi * T)) * (3 * U1 + 4 * N_AX)
    # Estimate: exact lateral part + 0.2 N lateral bias + up to 40 N of axial junk.
    s["f_rcm_hat_W"] = s["f_port_W"] + 0.2 * U2 + col(40 * np.sin(0.3 * T + 0.1)) * N_AX
    s["f_ins_hat_W"] = col(10 * np.cos(T)) * N_AX  # axial only: no lateral error
    # Tip error 1 mm before t = 5, 0.5 mm after.
    s["x_ins_desired_W"] = s["x_ins_W"] + col(np.where(T < 5.0, 1e-3, 0.5e-3)) * U2
    s["v_ins_desired_W"] = s["v_ins_W"] + 0.003 * U1
    case = np.ones(T.size, dtype=int)
    case[::4] = 2
    s["case"] = case
    return s


def test_rcm_error_is_distance_to_axis_not_to_rcm_point(run):
    e = M.rcm_error_m(run)
    np.testing.assert_allclose(e, np.where(T < 3, A0, A1) * np.abs(np.sin(2 * np.pi * T)), atol=1e-12)
    # The offset to x_rcm also counts the axial slip (trocar at axial, x_rcm at eta).
    axial = 0.3 + 0.1 * np.sin(0.7 * T)
    eta = 0.25 + 0.001 * T
    expected = np.hypot(L * (axial - eta), e)
    np.testing.assert_allclose(M.rcm_point_offset_m(run), expected, atol=1e-12)


def test_rcm_error_stats_closed_form(run):
    m = M.compute_metrics(run, sim_s=10.0, wall_s=4.0)
    r = m["rcm_error_mm"]
    assert r["max"] == pytest.approx(A0 * 1e3, abs=1e-6)
    # 3 whole periods at A0, 7 at A1: mean of sin^2 is exactly 1/2 per period.
    rms = 1e3 * math.sqrt((0.3 * A0**2 + 0.7 * A1**2) / 2)
    assert r["rms"] == pytest.approx(rms, abs=1e-6)
    assert r["steady_max"] == pytest.approx(A1 * 1e3, abs=1e-6)
    # Signed error along a diagonal lateral direction: principal amplitude = A1, whereas
    # the largest world component alone would give A1 / sqrt(2).
    assert m["rcm_error_amplitude_mm"] == pytest.approx(A1 * 1e3, abs=1e-6)


def test_steady_fraction_moves_window(run):
    # t >= 9.99 - 0.8 * 9.99 = 1.998 includes the A0 part (t < 3).
    m = M.compute_metrics(run, 10.0, 4.0, steady_fraction=0.8)
    assert m["rcm_error_mm"]["steady_max"] == pytest.approx(A0 * 1e3, abs=1e-6)
    assert m["rcm_error_amplitude_mm"] == pytest.approx(A0 * 1e3, abs=1e-6)
    assert m["tip_error_mm"]["steady_max"] == pytest.approx(1.0, abs=1e-9)


def test_steady_mask_boundaries():
    t = np.arange(11.0)  # 0..10
    assert M.steady_mask(t).sum() == 6  # t >= 5
    assert M.steady_mask(t, 0.25).sum() == 3  # t >= 7.5
    assert M.steady_mask(t + 100.0, 0.5).sum() == 6  # relative to t_0, not to 0
    with pytest.raises(ValueError):
        M.steady_mask(t, 0.0)


def test_force_and_tip_stats(run):
    m = M.compute_metrics(run, 10.0, 4.0)
    assert m["port_force_N"]["max"] == pytest.approx(5.0, abs=1e-9)
    assert m["port_force_N"]["rms"] == pytest.approx(5.0 / math.sqrt(2), abs=1e-9)
    # Axial junk of up to 40 N is ignored; the 0.2 N lateral bias is what remains.
    for k in ("max", "rms", "steady_max"):
        assert m["f_rcm_estimate_error_N"][k] == pytest.approx(0.2, abs=1e-9)
        assert m["f_ins_estimate_error_N"][k] == pytest.approx(0.0, abs=1e-9)
        assert m["tip_velocity_error_mm_s"][k] == pytest.approx(3.0, abs=1e-9)
    t_err = m["tip_error_mm"]
    assert t_err["max"] == pytest.approx(1.0, abs=1e-9)
    assert t_err["steady_max"] == pytest.approx(0.5, abs=1e-9)  # t = 4.99 is not steady
    assert t_err["rms"] == pytest.approx(math.sqrt((1.0 + 0.25) / 2), abs=1e-9)


def test_eta_case_timing_and_flags(run):
    m = M.compute_metrics(run, sim_s=10.0, wall_s=4.0)
    assert m["eta"]["min"] == pytest.approx(0.25)
    assert m["eta"]["max"] == pytest.approx(0.25 + 0.001 * 9.99)
    assert m["eta"]["final"] == pytest.approx(0.25 + 0.001 * 9.99)
    assert m["case2_fraction"] == pytest.approx(0.25)
    assert m["real_time_factor"] == pytest.approx(2.5)
    assert m["contact"] is None
    assert m["nan_free"] is True
    assert M.compute_metrics(run, 10.0, 0.0)["real_time_factor"] is None
    json.dumps(m, allow_nan=False)  # strict JSON, plain types


def test_nan_is_reported_not_hidden(run):
    run["q"][10, 3] = np.nan
    run["x_trocar_W"][500, 0] = np.inf
    m = M.compute_metrics(run, 10.0, 4.0)
    assert m["nan_free"] is False
    assert m["non_finite_signals"] == ["q", "x_trocar_W"]
    assert m["rcm_error_mm"]["max"] is None
    assert m["port_force_N"]["max"] == pytest.approx(5.0)
    json.dumps(m, allow_nan=False)


def test_amplitude_ignores_constant_offset():
    s = base_signals(T)
    e = 0.004 * U2 + col(0.0015 * np.sin(2 * np.pi * 0.25 * T)) * W_DIAG
    s["x_trocar_W"] = s["x_ee_W"] + 0.25 * L * N_AX + e
    m = M.compute_metrics(s, 10.0, 1.0)
    assert m["rcm_error_amplitude_mm"] == pytest.approx(1.5, abs=1e-6)
    assert m["rcm_error_mm"]["steady_max"] > 4.0  # the distance includes the offset


def test_true_segments():
    assert M.true_segments([0, 1, 1, 0, 1]) == [(1, 3), (4, 5)]
    assert M.true_segments([1, 1]) == [(0, 2)]
    assert M.true_segments([0, 0]) == []
    assert M.true_segments([]) == []


def test_contact_metrics():
    dt = 0.003  # 0.1 s is not a whole number of samples: no boundary ambiguity
    t = np.arange(2000) * dt
    s = base_signals(t)
    rel = np.zeros(t.size)
    contact = np.zeros(t.size, dtype=bool)
    for a, b in ((700, 800), (1200, 1250)):
        contact[a:b] = True
        rel[a:a + 34] = 1.0  # t - t_start <= 0.099 s: excluded as settling
        k = (b - a - 34) // 2
        rel[a + 34:a + 34 + k] = 0.02
        rel[a + 34 + k:b] = 0.04
    # Lateral tip force 2 N plus 5 N along the shaft (not in the denominator).
    s["f_tip_W"] = col(contact) * (2.0 * U1 + 5.0 * N_AX)
    s["f_ins_hat_W"] = s["f_tip_W"] + col(2.0 * rel) * U2 + col(contact * 7.0) * N_AX
    case = np.ones(t.size, dtype=int)
    case[700:760] = 2
    case[1200:1250] = 2
    case[100:200] = 2
    s["case"] = case

    c = M.compute_metrics(s, 6.0, 1.0)["contact"]
    assert c["duration_s"] == pytest.approx(150 * dt, abs=1e-12)
    assert c["n_segments"] == 2
    assert c["start_times_s"] == pytest.approx([700 * dt, 1200 * dt])
    assert c["case2_fraction"] == pytest.approx(110 / 150)
    # Settled samples: 41 at 0.02 and 41 at 0.04 -> median 0.03. Including the settling
    # samples (1.0) would give 0.04.
    assert c["tip_force_lateral_rel_error"] == pytest.approx(0.03, abs=1e-9)
    c0 = M.compute_metrics(s, 6.0, 1.0, contact_settle_s=0.0)["contact"]
    assert c0["tip_force_lateral_rel_error"] == pytest.approx(0.04, abs=1e-9)


def test_first_order_rcm_error():
    # |e/x| = w / |(1 + K_adm B) j w + K_adm K|, w = pi/2:
    # 1.5707963 / sqrt(2.3561945^2 + 50^2) = 1.5707963 / 50.055482 = 0.0313811
    assert M.first_order_rcm_error(0.01, 0.25, 0.1, 500, 5) == pytest.approx(3.13811e-4, rel=1e-5)
    # B = 0: 1.5707963 / sqrt(2.4674011 + 2500) = 0.0314004
    assert M.first_order_rcm_error(0.01, 0.25, 0.1, 500, 0) == pytest.approx(3.14004e-4, rel=1e-5)
    # Fast motion or no stiffness: e/x -> 1 / (1 + K_adm B).
    assert M.first_order_rcm_error(0.01, 1e6, 0.1, 500, 5) == pytest.approx(0.01 / 1.5, rel=1e-6)
    assert M.first_order_rcm_error(0.01, 0.25, 0.1, 0, 5) == pytest.approx(0.01 / 1.5, rel=1e-12)
    assert M.first_order_rcm_error(0.01, 0.0, 0.1, 500, 5) == 0.0


def test_npz_input_and_write_metrics(run, tmp_path):
    npz = tmp_path / "signals.npz"
    np.savez(npz, **run)
    with np.load(npz) as loaded:
        from_file = M.compute_metrics(loaded, 10.0, 4.0)
    assert from_file == M.compute_metrics(run, 10.0, 4.0)
    out = M.write_metrics(tmp_path / "run" / "metrics.json", from_file)
    assert json.loads(out.read_text()) == from_file


def test_missing_signal_is_named(run):
    del run["f_tip_W"]
    with pytest.raises(KeyError, match="f_tip_W"):
        M.compute_metrics(run, 1.0, 1.0)


# --- the case selector, contact by contact (synthetic signals) -------------------------

def _contact_run():
    """4 s at 1 kHz; contact A from 1.0 to 2.0 s (a 0.1 s ramp to 1 N at each end),
    contact B from 3.0 to 3.2 s (0.05 N, below the resolvable force). The case: 2 from
    1.02 to 1.50, an interruption of 10 ms, 2 again to 2.05; 2 from 3.10 to 3.15 (an early
    release inside contact B); a false onset at 2.5-2.52."""
    t = np.round(np.arange(0, 4.0, 1e-3), 9)
    sig = base_signals(t)
    mag = np.zeros_like(t)
    a = (t >= 1.0) & (t < 2.0)
    mag[a] = np.minimum(1.0, np.minimum((t[a] - 1.0) / 0.1, (2.0 - t[a]) / 0.1)) + 1e-6
    mag[(t >= 3.0) & (t < 3.2)] = 0.05
    sig["f_tip_W"] = np.outer(mag, W_DIAG)
    case = np.ones_like(t)
    for lo, hi in ((1.02, 1.50), (1.51, 2.05), (2.5, 2.52), (3.10, 3.15)):
        case[(t >= lo - 1e-9) & (t < hi - 1e-9)] = 2.0
    sig["case"] = case
    return sig


def test_contact_events_onset_release_wrong_and_chatter():
    sig = _contact_run()
    a, b = M.contact_event_metrics(sig)
    assert a["start_s"] == 1.0 and a["end_s"] == 2.0 and a["peak_N"] == pytest.approx(1.0, abs=1e-5)
    assert a["onset_delay_s"] == pytest.approx(0.02)
    assert a["release_delay_s"] == pytest.approx(0.05)
    # From the resolvable force (0.1 N): reached at 1.01 s (the ramp), left after 1.99 s.
    assert a["onset_delay_resolved_s"] == pytest.approx(1.02 - 1.01, abs=1.5e-3)
    assert a["release_delay_resolved_s"] == pytest.approx(2.05 - 1.991, abs=1.5e-3)
    assert a["wrong_during"] == pytest.approx((20 + 10) / 1000)
    # after A, to the start of B: 0.05 s of late release + 0.02 s of false onset, of 1 s
    assert a["wrong_after"] == pytest.approx(0.07)
    assert a["interruptions"] == 1
    # B: never at 0.1 N; detected at 3.10, released at 3.15, 0.05 s before its end
    assert b["onset_delay_s"] == pytest.approx(0.1)
    assert b["release_delay_s"] == pytest.approx(-0.05)
    assert b["onset_delay_resolved_s"] is None and b["wrong_during_resolved"] is None
    assert b["interruptions"] == 0


def test_contact_summary_and_wrong_case_fractions():
    sig = _contact_run()
    s = M.contact_event_summary(sig)
    assert s["n_contacts"] == 2 and s["contacts_missed"] == 0
    assert s["onset_delay_max_s"] == pytest.approx(0.1) and s["release_delay_max_s"] == pytest.approx(0.05)
    assert s["interruptions"] == 1 and s["false_onsets"] == 1
    assert s["case_changes"] == 8
    wrong = (20 + 10 + 50 + 20 + 100 + 50) / 4000  # A's delays, A's gap, late release, false onset, B
    assert s["wrong_case_fraction"] == pytest.approx(wrong)
    assert M.wrong_case_fraction(sig) == pytest.approx(wrong)
    # Resolved: B (0.05 N) and A's ramps below 0.1 N count either way.
    truth = M.case_truth(sig, resolved_N=0.1)
    assert set(np.unique(truth)) == {0, 1, 2}
    keep = truth > 0
    expected = np.mean(sig["case"][keep] != truth[keep])
    assert s["wrong_case_resolved_fraction"] == pytest.approx(expected)
    assert s["wrong_case_resolved_fraction"] < s["wrong_case_fraction"]
    # A contact never detected: the worst onset is None (a miss is not averaged away).
    sig["case"] = np.ones_like(sig["case"])
    s = M.contact_event_summary(sig)
    assert s["contacts_missed"] == 2 and s["onset_delay_max_s"] is None and s["release_delay_max_s"] is None
    assert M.case_changes(sig) == 0


def test_compute_metrics_carries_the_contact_events(run):
    sig = _contact_run()
    m = M.compute_metrics(sig, sim_s=4.0, wall_s=1.0)
    assert len(m["contact_events"]) == 2 and m["case_changes"] == 8
    json.dumps(m, allow_nan=False)
