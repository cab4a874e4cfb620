"""controller: hybrid and controller: oracle: each law's block against its equations for
fixed inputs, then issue 10's targets on shortened closed-loop runs (real physics, the
real sensor model at ATI Gamma noise with its tare, measured controller inputs and the
identified payload: the defaults)."""
import json

import numpy as np
import pytest

from rcm_drake.analysis import metrics as M
from rcm_drake.cli import main
from rcm_drake.control.laws import REGISTRY
from rcm_drake.control.laws.admittance import AdmittanceLaw
from rcm_drake.control.laws.hybrid.law import HybridConfig, HybridLaw, hybrid_velocity
from rcm_drake.control.laws.hybrid.observer import OBSERVER_STATUS_NAMES
from rcm_drake.control.laws.interface import LAW_INPUTS
from rcm_drake.control.laws.oracle import OracleConfig, OracleLaw
from rcm_drake.core.checks import ScenarioError
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario
from rcm_drake.sensing.trocar_tracker import TrackerConfig
from rcm_drake.studies.compare_laws import PERFECT_TRACKER, guess_overrides

SINE = DIAGRAMS_DIR / "compare_sine.yaml"
RNG = np.random.default_rng(0)
INPUTS = dict(
    f_rcm_hat_W=np.array([0.12, -0.05, 0.02]), d_ins_W=np.array([0.06, 0.01, -0.395]),
    x_rcm_W=np.array([0.551, 0.002, 0.299]), x_ee_W=np.array([0.535, -0.001, 0.398]),
    eta=np.array([0.25]), case=np.array([1.0]), gamma_hat=np.array([0.26]),
    estimate_held=np.array([0.0]), lateral_force=np.array([0.13]), x_trocar_measured_W=np.array([0.552, 0.001, 0.297]),
    v_trocar_measured_W=np.array([0.01, -0.002, 0.003]))
OBS = dict(x_trocar_hat_W=np.array([0.5515, 0.0015, 0.2985]),
           v_trocar_hat_W=np.array([0.012, 0.001, -0.004]), x_excitation_W=np.array([8e-6, -5e-6, 1e-6]),
           v_excitation_W=np.array([1e-4, 3e-4, 0.0]), observer_status=np.zeros(len(OBSERVER_STATUS_NAMES)),
           K_env_hat=np.array([612.0]))  # the wall identified (not the first guess): the hybrid law proper


def _eval(system, values):
    context = system.CreateDefaultContext()
    for name, value in values.items():
        if system.HasInputPort(name):
            system.GetInputPort(name).FixValue(context, value)
    return system.GetOutputPort("v_rcm_cmd_W").Eval(context)


def _by_hand(var_lat, var_ax, config, K_adm=0.1):
    """The hybrid law written out with projection matrices (module docstring)."""
    i, o = INPUTS, OBS
    n = i["d_ins_W"] / np.linalg.norm(i["d_ins_W"])
    P = np.eye(3) - np.outer(n, n)
    s2 = config.confidence_std_m ** 2
    w, w_ax = s2 / (s2 + var_lat), s2 / (s2 + var_ax)
    e = o["x_trocar_hat_W"] + config.lead_s * o["v_trocar_hat_W"] + o["x_excitation_W"] - i["x_rcm_W"]
    v_lat = P @ (w * (o["v_trocar_hat_W"] + o["v_excitation_W"] + config.K_p * e)
                 + K_adm * i["f_rcm_hat_W"])
    v_ax = np.outer(n, n) @ (w_ax * (np.outer(n, n) @ o["v_trocar_hat_W"] + config.K_axial * e))
    return v_lat + v_ax


@pytest.mark.parametrize("var", [(1e-12, 1e-12), (4e-8, 1e-6), (1e-9, 1e-3)])
def test_hybrid_law_block_gives_its_equation(var):
    config = HybridConfig(lead_s=0.002)
    law = HybridLaw(0.1, config)
    v = _eval(law, {**INPUTS, **OBS, "trocar_position_variance": np.array(var)})
    np.testing.assert_allclose(v, _by_hand(*var, config), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(v, hybrid_velocity(
        INPUTS["f_rcm_hat_W"], INPUTS["d_ins_W"], INPUTS["x_rcm_W"], OBS["x_trocar_hat_W"],
        OBS["v_trocar_hat_W"], OBS["x_excitation_W"], OBS["v_excitation_W"], var[0], var[1],
        0.1, config), rtol=1e-12)
    # a force rejected as an outlier: the admittance term is left out
    status = np.zeros(len(OBSERVER_STATUS_NAMES))
    status[OBSERVER_STATUS_NAMES.index("rejected")] = 1.0
    rejected = dict(OBS, observer_status=status)
    v_rej = _eval(law, {**INPUTS, **rejected, "trocar_position_variance": np.array(var)})
    n = INPUTS["d_ins_W"] / np.linalg.norm(INPUTS["d_ins_W"])
    fl = INPUTS["f_rcm_hat_W"] - (INPUTS["f_rcm_hat_W"] @ n) * n
    np.testing.assert_allclose(v - v_rej, 0.1 * fl, rtol=1e-9, atol=1e-15)


def test_an_unsure_observer_gives_the_papers_law_and_bad_input_gives_zero():
    law = HybridLaw(0.1, HybridConfig())
    v = _eval(law, {**INPUTS, **OBS, "trocar_position_variance": np.array([1e6, 1e6])})
    paper = _eval(AdmittanceLaw(0.1), INPUTS)  # eq. RCM_velocity2
    np.testing.assert_allclose(v, paper, rtol=1e-9, atol=1e-15)
    bad = dict(OBS, x_trocar_hat_W=np.array([np.nan, 0.0, 0.0]))
    np.testing.assert_array_equal(
        _eval(law, {**INPUTS, **bad, "trocar_position_variance": np.array([1e-12, 1e-12])}), 0.0)


def test_the_fallback_until_identified_is_the_papers_law_with_the_excitation():
    """law_settings.fallback_until_identified: while K_env_hat is still the observer's
    first guess, (I - n n^T)(K_adm f + v_exc) whatever the trocar estimate; once it has
    moved, the hybrid law's equation again."""
    config = HybridConfig(fallback_until_identified=True)
    law = HybridLaw(0.1, config)
    inputs = {**INPUTS, **OBS, "trocar_position_variance": np.array([1e-12, 1e-12])}
    guess = config.observer.K_env_initial
    assert guess != OBS["K_env_hat"][0]
    v = _eval(law, {**inputs, "K_env_hat": np.array([guess])})
    n = INPUTS["d_ins_W"] / np.linalg.norm(INPUTS["d_ins_W"])
    u = 0.1 * INPUTS["f_rcm_hat_W"] + OBS["v_excitation_W"]
    np.testing.assert_allclose(v, u - (u @ n) * n, rtol=1e-12, atol=1e-15)
    assert np.linalg.norm(OBS["x_trocar_hat_W"] - INPUTS["x_rcm_W"]) > 1e-4  # the estimate would pull
    moved = _eval(law, {**inputs, "K_env_hat": np.array([1.01 * guess])})
    np.testing.assert_allclose(moved, _eval(HybridLaw(0.1, HybridConfig()), inputs), rtol=1e-12)
    assert np.linalg.norm(moved - v) > 1e-4


#: The tracker the oracle rows state (there is no default tracker).
PERFECT = TrackerConfig(latency_s=0.0, position_noise_m=0.0, velocity_noise_m_s=0.0, frame_period_s=0.0)
ORACLE = [f"law_settings={json.dumps({'tracker': PERFECT_TRACKER})}"]


def _tracker(**stated) -> list:
    """``law_settings.tracker`` overrides: a perfect tracker but for ``stated``."""
    return [f"law_settings.tracker.{k}={stated.get(k, v)}" for k, v in PERFECT_TRACKER.items()] + [
        f"law_settings.tracker.{k}={v}" for k, v in stated.items() if k not in PERFECT_TRACKER]


def test_oracle_block_gives_its_equation():
    law = OracleLaw(OracleConfig(K_p=40.0, tracker=PERFECT), lead_s=0.01)
    v = _eval(law, INPUTS)
    x_m, v_m = INPUTS["x_trocar_measured_W"], INPUTS["v_trocar_measured_W"]
    np.testing.assert_allclose(v, v_m + 40.0 * (x_m + 0.01 * v_m - INPUTS["x_rcm_W"]), rtol=1e-12)
    assert law.tracker_config is law.config.tracker  # the closed loop adds a tracker for it


def test_no_perfect_tracker_by_default():
    """The oracle and a hybrid observer that fuses a tracker need it stated (latency,
    noise, frame period): one ScenarioError naming law_settings.tracker."""
    with pytest.raises(ScenarioError, match=r"law_settings.tracker: not stated"):
        OracleLaw(OracleConfig(), lead_s=0.0)
    with pytest.raises(ScenarioError, match=r"law_settings.tracker: not stated"):
        load_scenario(SINE, ["controller=oracle"])
    with pytest.raises(ScenarioError, match=r"law_settings.tracker: not stated.*tracker_fusion"):
        load_scenario(SINE, ["law_settings.observer.tracker_fusion=axial"])
    with pytest.raises(ScenarioError, match=r"law_settings.tracker.position_noise_m: not stated"):
        load_scenario(SINE, ["law_settings.observer.tracker_fusion=axial",
                             "law_settings.tracker.latency_s=0.01", "law_settings.tracker.frame_period_s=0.004"])
    with pytest.raises(ScenarioError, match=r"law_settings.tracker.velocity_noise_m_s: not stated"):
        load_scenario(SINE, ["controller=oracle", "law_settings.tracker.latency_s=0.0",
                             "law_settings.tracker.frame_period_s=0.0",
                             "law_settings.tracker.position_noise_m=0.0"])
    assert HybridConfig().tracker is None and OracleConfig().tracker is None


def test_the_laws_have_the_interface():
    s = load_scenario(SINE, ["duration_s=1.0"])
    from rcm_drake.plant.station import RcmStation
    from rcm_drake.scenario import station_config
    station = RcmStation(station_config(s))
    for name, scenario in (("hybrid", s), ("oracle", load_scenario(SINE, ["controller=oracle", *ORACLE]))):
        law = REGISTRY[name](scenario, station)
        for port in LAW_INPUTS:
            assert law.GetInputPort(port).size() == LAW_INPUTS[port][0], (name, port)
        assert law.GetOutputPort("v_rcm_cmd_W").size() == 3
    # the laws work from a plain scenario with the defaults, too (the sweeps' use)
    plain = load_scenario(data="controller: hybrid\nduration_s: 0.2\noutput: {replay: false}\n")
    r = run_scenario(plain, figures=False, replay=False)
    assert r.metrics["nan_free"]


# --- closed loop, shortened runs ---------------------------------------------------
#: The closed-loop comparisons' length: the hybrid law is the paper's until its first
#: wall identification is accepted (law_settings.fallback_until_identified; 2.17 s on the
#: sine at 1 x), so the steady window (the second half) starts after it.
COMPARED_S = 5.0


def _run(controller, noise=1.0, duration=COMPARED_S, extra=()):
    s = load_scenario(SINE, [f"controller={controller}", f"sensor.noise_scale={noise}",
                             f"duration_s={duration}", "output.replay=false", *extra])
    r = run_scenario(s, figures=False, replay=False)
    return r.signals, M.comparison_metrics(r.signals), r.metrics


#: The tests against the paper's law at 1x noise share its run (paper_1x): one xdist worker.
SHARES_PAPER_1X = pytest.mark.xdist_group("hybrid_paper_1x")


@pytest.fixture(scope="module")
def paper_1x():
    return _run("adaptive")


@pytest.fixture(scope="module")
def hybrid_1x():
    return _run("hybrid")


@SHARES_PAPER_1X
def test_hybrid_meets_the_lateral_targets_at_1x_gamma_noise(hybrid_1x, paper_1x):
    sig, c, m = hybrid_1x
    assert m["nan_free"]
    assert c["rcm_error_mm"]["steady_max"] <= 0.05, c["rcm_error_mm"]
    assert c["lateral_port_force_N"]["steady_max"] <= 0.05, c["lateral_port_force_N"]
    _, p, _ = paper_1x
    assert c["rcm_error_mm"]["steady_max"] < 0.3 * p["rcm_error_mm"]["steady_max"]
    # the observer's trocar estimate against the true trocar (lateral), and K_env
    n = M.shaft_axis(sig["x_ee_W"], sig["x_ins_W"])
    est = np.linalg.norm(M.lateral(sig["x_trocar_hat_W"] - sig["x_trocar_W"], n), axis=1)
    assert np.max(est[sig["t"] > COMPARED_S / 2]) < 0.05e-3  # the steady window
    assert c["K_env"]["final"] < 0.1


@SHARES_PAPER_1X
def test_hybrid_at_3x_noise_no_worse_than_the_paper_at_1x(paper_1x):
    _, h, _ = _run("hybrid", noise=3.0)
    _, p, _ = paper_1x
    assert h["rcm_error_mm"]["steady_max"] <= p["rcm_error_mm"]["steady_max"]
    assert h["lateral_port_force_N"]["steady_max"] <= p["lateral_port_force_N"]["steady_max"]


@SHARES_PAPER_1X
@pytest.mark.parametrize("factor", [0.5, 2.0])
def test_stiffness_guessed_wrong_by_two_never_worse_than_the_paper(factor, paper_1x):
    """The comparison's protocol: the observer's first guess of the wall, stiffness and
    damping alike, at half and at twice the truth (compare_laws.GUESSES)."""
    _, h, _ = _run("hybrid", extra=guess_overrides("compare_sine", factor))
    _, p, _ = paper_1x
    assert h["rcm_error_mm"]["steady_max"] <= p["rcm_error_mm"]["steady_max"]
    assert h["lateral_port_force_N"]["steady_max"] <= p["lateral_port_force_N"]["steady_max"]


def test_tip_contact_is_case_2_and_does_not_move_the_rcm():
    force = ("external_forces=[{at: tip, force_W: [0.0, 2.0, 0.0], start_s: 3.0, end_s: 5.0, "
             "ramp_s: 0.1}]")  # after the first identification (the hybrid law proper)
    sig, c, _ = _run("hybrid", duration=5.5, extra=[force])
    contact = M.contact_mask(sig)
    assert np.mean(sig["case"][contact] == 2) > 0.9
    assert c["contact"]["rcm_error_mm_max"] <= 0.1, c["contact"]


def test_oracle_with_a_late_tracker_compensates_its_latency():
    tracker = _tracker(latency_s=0.01)
    _, late, _ = _run("oracle", duration=1.5, extra=tracker + ["law_settings.compensate_latency=false"])
    _, comp, _ = _run("oracle", duration=1.5, extra=tracker)
    # uncompensated: ~ v_trocar * latency (15.7 mm/s * 10 ms = 0.16 mm) at the peak speed
    assert late["rcm_error_mm"]["steady_max"] > 0.05
    assert comp["rcm_error_mm"]["steady_max"] < 0.2 * late["rcm_error_mm"]["steady_max"]
    assert comp["rcm_point_offset_mm"]["steady_max"] < 0.05  # along the shaft too


def test_tracker_noise_is_seeded():
    a, _, _ = _run("oracle", duration=0.3, extra=_tracker(position_noise_m=0.0001, seed=5))
    b, _, _ = _run("oracle", duration=0.3, extra=_tracker(position_noise_m=0.0001, seed=5))
    c, _, _ = _run("oracle", duration=0.3, extra=_tracker(position_noise_m=0.0001, seed=6))
    np.testing.assert_array_equal(a["x_trocar_measured_W"], b["x_trocar_measured_W"])
    d = a["x_trocar_measured_W"] - a["x_trocar_W"]
    assert 0.5e-4 < np.std(d) < 2e-4
    assert not np.array_equal(a["x_trocar_measured_W"], c["x_trocar_measured_W"])


def test_the_compare_scenarios_load_with_the_cli(capsys, tmp_path):
    assert main(["list"]) == 0
    listed = capsys.readouterr().out
    for stem in ("compare_sine", "compare_breathing_5mm", "compare_breathing_15mm",
                 "compare_heartbeat", "compare_stiffness_step"):
        assert stem in listed
        load_scenario(DIAGRAMS_DIR / f"{stem}.yaml")
    assert main(["run", str(DIAGRAMS_DIR / "compare_stiffness_step.yaml"), "--out", str(tmp_path),
                 "--set", "duration_s=0.3", "--no-replay", "--quiet"]) == 0
    assert (tmp_path / "metrics.json").is_file()


def test_the_comparison_starts_no_observer_at_the_true_wall():
    """compare_laws: each hybrid row at half and at twice the true wall (K and B), the
    spread of the two reported; the oracle row's perfect tracker stated."""
    from rcm_drake.studies.compare_laws import (
        GUESSES,
        OBSERVED,
        comparison_markdown,
        guess_spread,
        law_overrides,
        row_laws,
    )

    rows = row_laws()
    assert {(law, g) for law in OBSERVED for g in GUESSES} <= set(rows)
    assert not any(law in OBSERVED and g is None for law, g in rows) and ("oracle", None) in rows
    true = load_scenario(SINE).environment
    for factor in GUESSES:
        for law in OBSERVED:
            s = load_scenario(SINE, law_overrides(law) + guess_overrides("compare_sine", factor))
            observer = s.law_settings["observer"]
            assert observer["K_env_initial"] == factor * true.K_env[0] != true.K_env[0]
            assert observer["B_env_initial"] == factor * true.B_env[0] != true.B_env[0]
    oracle = load_scenario(SINE, law_overrides("oracle"))
    assert oracle.law_settings["tracker"] == PERFECT_TRACKER
    # the spread over the guesses, from the rows' figures
    fig = lambda e, f, k: dict(rcm_error_mm={"steady_max": e, "steady_rms": e},  # noqa: E731
                               lateral_port_force_N={"steady_max": f}, K_env={"steady_max": k},
                               rcm_point_offset_mm={"steady_max": 1.0}, tip_error_mm={"rms": 0.0})
    rows = [dict(condition="sine", label="sine", noise=1.0, law="hybrid", guess=g, **fig(e, f, k))
            for g, e, f, k in ((0.5, 0.03, 0.02, 0.05), (2.0, 0.04, 0.018, 0.08))]
    (spread,) = guess_spread(rows)
    assert spread["rcm_error_mm"]["spread"] == pytest.approx(0.01)
    assert spread["lateral_port_force_N"]["spread"] == pytest.approx(0.002)
    assert spread["K_env"]["spread"] == pytest.approx(0.03)
    md = comparison_markdown(dict(quick=True, rows=rows, spread=[spread], guesses=list(GUESSES),
                                  extras=[], targets=[], figure="x.png"))
    assert "| sine | 1 | hybrid | 0.5 |" in md and "0.0300 / 0.0400 | 0.0100" in md
