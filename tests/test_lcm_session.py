"""The closed loop through the LCM adapters (one process, one memq:// bus), on
shortened runs: the same figures as the directly wired loop with the same
inputs, robustness to latency and lost messages, the CLI's run folder and log,
and from-log reproducing the run."""
import json

import numpy as np
import pytest
from drake import lcmt_drake_signal

from rcm_drake.control.laws.hybrid.law import LOGGED_OUTPUTS
from rcm_drake.hardware.session import LcmSession, lcm_scenario, run_via_lcm
from rcm_drake.lcm.log import read_log
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario
from rcm_drake.studies.lcm_bench import FAULTS_LATENCY_DROPS, compare_runs

T5 = "control_period_s=0.005"
#: tip_contact_iiwa with the tip force early enough for a short run (case 2 in it).
EARLY_TIP_FORCE = "external_forces=[{at: tip, force_W: [0.0, 2.0, 0.0], start_s: 0.8, end_s: 2.0, ramp_s: 0.1}]"


def _pair(name, *overrides):
    s = load_scenario(DIAGRAMS_DIR / f"{name}.yaml", overrides=[T5, *overrides])
    direct = run_scenario(s, figures=False, replay=False)
    lcm = run_via_lcm(s, figures=False, replay=False)
    as_dict = lambda r: dict(metrics=r.metrics, signals=r.signals)  # noqa: E731
    return direct, lcm, compare_runs(as_dict(direct), as_dict(lcm))


@pytest.mark.parametrize("name, overrides", [
    ("breathing_iiwa", ["duration_s=2.5", "controller_inputs.mode=ideal"]),  # the truth channel's path
    ("breathing_iiwa", ["duration_s=2.5"]),  # measured (the default)
    ("tip_contact_iiwa", ["duration_s=2.6", EARLY_TIP_FORCE]),
])
def test_via_lcm_matches_the_directly_wired_loop(name, overrides):
    direct, lcm, diff = _pair(name, *overrides)
    for key, rel in diff.items():
        if key != "case_agreement":
            assert abs(rel) <= 0.10, (key, rel)
    assert diff["case_agreement"] >= 0.90
    assert lcm.metrics["nan_free"]
    if name == "tip_contact_iiwa":  # the contact is there and is seen as case 2 on both sides
        assert direct.metrics["contact"]["case2_fraction"] > 0.5
        assert lcm.metrics["contact"]["case2_fraction"] == pytest.approx(
            direct.metrics["contact"]["case2_fraction"], abs=0.1)
    c = lcm.metrics["lcm"]["controller"]
    assert c["steps"] == len(lcm.signals["t"]) and c["free_runs"] == 0 and c["num_joints"] == 0


def test_latency_and_lost_messages_keep_the_loop_stable(tmp_path):
    """One status period of latency on the driver's messages, 5 % of the
    messages of every channel lost: stable, steady RCM error <= 0.5 mm on measured
    inputs (the default; 0.40 mm on this 4 s run, seed 0, docs/lcm.md); the messages
    were really delayed and lost, and every message not dropped by the fault model was
    received and logged. The servo model is stated ``nominal``: at a 5 ms period the
    loop is hypersensitive to it (docs/servo_identification.md); the identified one:
    test_the_identified_servo_model_under_combined_faults."""
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=[
        "duration_s=4", T5, *FAULTS_LATENCY_DROPS, "controller_inputs.servo_model=nominal"])
    assert s.controller_inputs.mode == "measured"
    r = run_via_lcm(s, figures=False, replay=False, log_path=tmp_path / "session.lcmlog")
    m = r.metrics
    assert m["nan_free"]
    assert m["rcm_error_mm"]["steady_max"] <= 0.5
    assert m["port_force_N"]["max"] < 1.0
    links = m["lcm"]
    for link, channel in (("driver_link", "IIWA_STATUS"), ("driver_link", "FT_SENSOR"),
                          ("controller_link", "IIWA_COMMAND")):
        stats = links[link][channel]
        assert 0.02 < stats["dropped"] / stats["sent"] < 0.09, (channel, stats)
    assert links["controller"]["free_runs"] > 0  # lost statuses: the controller stepped on its own
    # No message lost but those the fault model dropped (every channel, the session log too).
    for channel, row in links["messages"].items():
        assert row["injected"] == 0, channel
        if "received" in row:
            assert row["received"] == row["sent"] - row["dropped"], (channel, row)
        assert row["logged"] == row["sent"] - row["dropped"], (channel, row)
    on_file = {}
    for event in read_log(tmp_path / "session.lcmlog"):
        on_file[event.channel] = on_file.get(event.channel, 0) + 1
    assert on_file == {channel: row["logged"] for channel, row in links["messages"].items()}
    assert np.all(np.isfinite(r.signals["q_cmd"]))


def test_the_identified_servo_model_under_combined_faults():
    """The same faults with the default (identified) servo model: stable, no NaN, the
    supervisor never holds, but the 0.45 mm target is NOT met (0.55 mm on this 4 s
    run with the default lcm.predicted_settle_samples = 1, 0.60 mm with 3; docs/lcm.md,
    "What compounds", issue 21). A bound that catches a loop going unstable (10 mm and
    more) or frozen."""
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=[
        "duration_s=4", T5, *FAULTS_LATENCY_DROPS])
    assert s.controller_inputs.servo_model == "identified"
    r = run_via_lcm(s, figures=False, replay=False)
    m = r.metrics
    assert m["nan_free"]
    assert m["rcm_error_mm"]["steady_max"] <= 0.8
    status = r.signals["supervisor_status"]
    assert not np.any(status[:, 1] > 0.5) and not np.any(status[:, 6] > 0.5)  # never frozen, never holding


def test_ideal_inputs_over_the_truth_channel_stay_stable_with_latency_and_lost_messages():
    """The same faults with controller_inputs.mode=ideal (the simulated driver's truth
    channel, delayed and lost like the status): stable, <= 0.5 mm."""
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml",
                      overrides=["duration_s=4", T5, "controller_inputs.mode=ideal", *FAULTS_LATENCY_DROPS])
    m = run_via_lcm(s, figures=False, replay=False).metrics
    assert m["nan_free"] and m["inputs"]["truth_channel"] == "RCM_SIM_TRUTH"
    assert m["rcm_error_mm"]["steady_max"] <= 0.5


def test_cli_run_via_lcm_and_from_log_reproduce_the_run(tmp_path):
    from rcm_drake.cli import main
    from rcm_drake.hardware.from_log import from_log
    from rcm_drake.lcm.log import read_log

    out = tmp_path / "run"
    assert main(["run", str(DIAGRAMS_DIR / "breathing_iiwa.yaml"), "--via-lcm", "--out", str(out),
                 "--set", "duration_s=1.5", "--no-replay", "--quiet"]) == 0
    for name in ("signals.npz", "metrics.json", "scenario.yaml", "session.lcmlog", "rcm_error.png"):
        assert (out / name).is_file(), name
    run_metrics = json.loads((out / "metrics.json").read_text())
    assert run_metrics["lcm"]["log_messages"] > 0
    tick = run_metrics["control_tick_us"]  # the controller's per-tick cost over LCM too
    assert tick["count"] >= 1.5e6 / tick["period_us"] and 0 < tick["p50"] <= tick["p99"] <= tick["max"]
    channels = {e.channel for e in read_log(out / "session.lcmlog")}
    assert channels == {"IIWA_STATUS", "IIWA_COMMAND", "FT_SENSOR", "RCM_SIM_TRUTH", "RCM_CONTROL"}
    assert main(["from-log", str(out / "session.lcmlog"), "--out", str(tmp_path / "log")]) == 0
    log_metrics = json.loads((tmp_path / "log" / "metrics.json").read_text())
    for stat in ("max", "rms", "steady_max"):
        assert log_metrics["rcm_error_mm"][stat] == pytest.approx(run_metrics["rcm_error_mm"][stat], rel=0.01)
    assert log_metrics["from_log"]["ground_truth"] is True
    assert log_metrics["case2_fraction"] == run_metrics["case2_fraction"]

    # A hardware-like log (no ground-truth channel): the metrics that need it are null,
    # the others are computed from the measured joint state.
    from pydrake.lcm import DrakeLcm

    from rcm_drake.lcm.log import LcmLogWriter
    bus = DrakeLcm("memq://")
    writer = LcmLogWriter(bus, tmp_path / "hw.lcmlog")
    for event in read_log(out / "session.lcmlog"):
        if event.channel != "RCM_SIM_TRUTH":
            bus.Publish(event.channel, event.data)
            bus.HandleSubscriptions(0)
    writer.close()
    scenario = load_scenario(out / "scenario.yaml")
    m = from_log(tmp_path / "hw.lcmlog", tmp_path / "hw", scenario=scenario, figures=False)
    assert m["from_log"]["ground_truth"] is False
    assert m["rcm_error_mm"]["max"] is None and m["port_force_N"]["max"] is None
    assert m["tip_error_mm"]["max"] == pytest.approx(run_metrics["tip_error_mm"]["max"], abs=0.01)
    assert main(["from-log", str(tmp_path / "nowhere.lcmlog"), "--out", str(tmp_path / "x")]) == 2


def test_oracle_over_lcm_is_one_clear_error(capsys, tmp_path):
    """The oracle reads a trocar tracker, which has no LCM channel: exit 2, one line."""
    from rcm_drake import cli

    code = cli.main(["run", "diagrams/breathing_iiwa.yaml", "--via-lcm", "--out", str(tmp_path / "run"),
                     "--set", "controller=oracle", "--set", "duration_s=0.2",
                     "--set", "law_settings.tracker={latency_s: 0.0, position_noise_m: 0.0, "
                     "velocity_noise_m_s: 0.0, frame_period_s: 0.0}",
                     "--set", "control_period_s=0.005"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert "error" in err[-1] and "oracle" in err[-1] and "allowed over LCM" in err[-1]
    assert "Traceback" not in "\n".join(err)


def test_hybrid_fusing_a_tracker_over_lcm_is_one_clear_error(capsys, tmp_path):
    """The hybrid law's observer fusing a tracker needs it too: the message names the
    setting, not the law (the hybrid law itself runs over LCM)."""
    from rcm_drake import cli

    code = cli.main(["run", "diagrams/breathing_iiwa.yaml", "--via-lcm", "--out", str(tmp_path / "run"),
                     "--set", "controller=hybrid", "--set", "law_settings.observer.tracker_fusion=axial",
                     "--set", "law_settings.tracker={latency_s: 0.01, position_noise_m: 0.00012, "
                     "frame_period_s: 0.005}",
                     "--set", "duration_s=0.2", "--set", "control_period_s=0.005"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert "observer.tracker_fusion = 'axial'" in err[-1] and "allowed over LCM: none" in err[-1]
    assert "Traceback" not in "\n".join(err)


def test_a_laws_own_signals_over_lcm_in_the_telemetry_and_the_run_folder():
    """The hybrid law's observer estimates (the law's ``logged_outputs``) are in the
    controller's telemetry and in the run's signals, as in a directly wired run, and
    say the same: the trocar estimate over LCM follows the direct run's."""
    s = lcm_scenario(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=[
        T5, "duration_s=2.0", "controller=hybrid"]))
    session = LcmSession(s)
    names = set()
    session.bus.subscribe(s.lcm.channels.telemetry, lambda ch, data, *_: names.update(
        lcmt_drake_signal.decode(bytes(data)).coord))
    session.run()
    signals = session.signals()
    direct = run_scenario(s, figures=False, replay=False).signals
    for name in LOGGED_OUTPUTS:
        assert name in signals and name in direct, name
        assert any(c == name or c.startswith(f"{name}[") for c in names), (name, sorted(names)[:10])
    moved = np.ptp(direct["x_trocar_hat_W"][:, 0])
    assert moved > 1e-3  # the estimate follows the breathing trocar (mm, not noise)
    n = min(len(signals["t"]), len(direct["t"]))
    # after the observer's first 0.5 s (its first guess and large covariance make the
    # start sensitive to one period of latency: 1.2 mm apart at 0.2 s, 0.3 at 0.5 s)
    later = signals["t"][:n] > 0.5
    gap = np.abs(signals["x_trocar_hat_W"][:n][later] - direct["x_trocar_hat_W"][:n][later]).max()
    assert gap < 0.1 * moved
