"""``rcm-drake soak``: the driver and the controller as two processes on a loopback
multicast bus (ttl 0, a free port), on short runs: a controller restart without a
jump (SIGKILL, resumed from the robot), the RCM error back under 0.5 mm within 1 s,
soak.json consistent with the signals and the log, and stops (SIGINT of a process,
two SIGINTs of the soak) that leave a readable folder. Each test starts its own
processes and kills them on failure."""
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rcm_drake.analysis.metrics import rcm_error_m
from rcm_drake.core.checks import ScenarioError
from rcm_drake.hardware.soak import RECOVERY_MM, SoakConfig, _shaft_points, run_soak, shaft_eta
from rcm_drake.hardware.udpm_wire import RotatingLogWriter, UdpmSocket, free_port, loopback_url
from rcm_drake.lcm.log import read_log
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario, station_config

SOAK = DIAGRAMS_DIR / "soak_iiwa.yaml"  # 5 % drops and 1 period of latency per channel
#: The restart on a fault-free bus: there the steady RCM error (about 0.33 mm peak) is
#: below the 0.5 mm the recovery is judged by; with the soak's faults it is 0.5 to 0.9 mm
#: today (issue 21's combined faults), so the recovery target cannot tell a restart there.
BREATHING = DIAGRAMS_DIR / "breathing_iiwa.yaml"
ROOT = Path(__file__).resolve().parents[1]


def _log_counts(folder):
    counts = {}
    for piece in sorted(folder.glob("session.*.lcmlog")):
        for event in read_log(piece):
            counts[event.channel] = counts.get(event.channel, 0) + 1
    return counts


@pytest.fixture(scope="module")
def restart_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("soak_restart")
    # A restart that takes 0.5 s (the driver alone for 0.5 s, then waiting), as a
    # supervised restart of a compiled controller would; the new process's start here
    # (several seconds on a loaded machine) is then no part of it. (At real time the port
    # moves up to 19 mm meanwhile, the estimate exceeds the supervisor's
    # port_force_limit_N and the adaptation stays frozen until the breathing brings the
    # port back: docs/soak.md.)
    record = run_soak(BREATHING, out, SoakConfig(minutes=0.15, restart_controller_at_s=[5.0], figures=False,
                                                 outage_s=0.5), progress=False)
    return out, record


@pytest.fixture(scope="module")
def fault_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("soak_faults")
    return out, run_soak(SOAK, out, SoakConfig(minutes=0.1, figures=False, decimate=5), progress=False)


#: the tests sharing a module-scoped soak run in one xdist worker (loadgroup), so each soak runs once
SHARES_RESTART_RUN = pytest.mark.xdist_group("soak_restart_run")
SHARES_FAULT_RUN = pytest.mark.xdist_group("soak_fault_run")


@SHARES_RESTART_RUN
def test_restart_without_a_jump_and_back_under_half_a_millimetre(restart_run):
    out, record = restart_run
    assert record["reason"] == "end" and record["exit_codes"] == {"driver": 0, "controller": 0}
    (r,) = record["restarts"]
    assert r["completed"] and r["pid_new"] != r["pid_old"]
    assert abs(r["t_s"] - 5.0) < 0.05
    assert 0.5 <= r["outage_s"] < 0.6  # the driver held the command meanwhile
    # the commanded joints: no jump beyond the encoder resolution (the new controller
    # starts at the command in force; the measured position is further off than that)
    assert r["command_jump_rad"] <= r["encoder_resolution_rad"]
    assert r["measured_vs_held_rad"] > r["encoder_resolution_rad"]
    # the RCM error: up during the outage, under 0.5 mm within 1 s of the first command
    assert r["rcm_error_mm_max_outage"] > 1.0
    assert r["back_under_s"] <= 1.0
    assert r["rcm_error_mm_max_1s_on"] < RECOVERY_MM
    assert r["observed_until_s"] >= 1.9
    m = json.loads((out / "metrics.json").read_text())
    (event,) = [e for e in m["events"] if e["event"] == "controller_restart"]
    assert event["t"] == r["t_s"]


@SHARES_RESTART_RUN
def test_soak_json_agrees_with_signals_log_and_counters(restart_run):
    out, record = restart_run
    sig = dict(np.load(out / "signals.npz"))
    t = sig["t"]
    assert record["samples"] == len(t) and record["t_end_s"] == pytest.approx(t[-1])
    assert 8.9 <= t[-1] <= 9.0
    # the per-minute maximum covers every tick (the outage too); the signals' samples are among them
    (minute,) = record["per_minute"]
    e = rcm_error_m(sig) * 1e3
    assert minute["rcm_error_mm_max"] >= e.max() - 1e-9
    assert minute["rcm_error_mm_max"] >= record["restarts"][0]["rcm_error_mm_max_outage"]
    assert minute["port_force_N_max"] >= np.linalg.norm(sig["f_port_W"], axis=1).max() - 1e-9
    assert minute["samples"] == 1801
    assert 0 < minute["rcm_error_mm_rms"] < minute["rcm_error_mm_max"]
    assert all(v > 50 for v in minute["rss_mb"].values())
    msgs = record["messages"]
    _messages_balance(out, msgs, restarts=1)
    assert msgs["IIWA_STATUS"]["dropped"] == 0
    # the controller missed only what came while it was down: about the outage's statuses
    missed = msgs["IIWA_STATUS"]["not_received_while_restarting"]
    outage_ticks = record["restarts"][0]["outage_s"] / 0.005
    assert 0.5 * outage_ticks < missed < 1.1 * outage_ticks
    assert record["log_bytes"] == sum(p.stat().st_size for p in out.glob("session.*.lcmlog"))


def _messages_balance(out, msgs, restarts=0):
    """Every message the fault model did not drop reached the recorder, the log and its receiver."""
    logged = _log_counts(out)
    for name in ("IIWA_STATUS", "FT_SENSOR", "IIWA_COMMAND", "RCM_SIM_TRUTH", "RCM_CONTROL"):
        c = msgs[name]
        # (a message can still wait out its latency in the sender's link at the end)
        assert 0 <= c["sent"] - c["dropped"] - c["delivered"] <= 2, name
        assert c["received"]["recorder"] + c.get("repeated_while_waiting", 0) == logged[name], name
        # a killed controller may have sent a tick's messages after its last count
        assert 0 <= c["received"]["recorder"] - c["delivered"] <= 2 * restarts, name
        assert all(g == 0 for g in c["wire_gaps"].values()), name
    assert msgs["IIWA_COMMAND"]["received"]["driver"] == msgs["IIWA_COMMAND"]["delivered"]


@SHARES_FAULT_RUN
def test_messages_lost_are_the_fault_models_drops_only(fault_run):
    out, record = fault_run
    assert record["reason"] == "end"
    msgs = record["messages"]
    _messages_balance(out, msgs)
    for name in ("IIWA_STATUS", "FT_SENSOR", "IIWA_COMMAND"):
        assert 0.02 < msgs[name]["dropped"] / msgs[name]["sent"] < 0.09, name
        if name != "IIWA_COMMAND":
            assert msgs[name]["received"]["controller"] == msgs[name]["delivered"], name
            assert msgs[name]["not_received_while_restarting"] == 0
    assert msgs["RCM_SIM_TRUTH"]["dropped"] == 0  # the recorder's instrument goes out unharmed
    assert set(record["targets"]["lost_beyond_fault_model"].values()) == {0}
    (minute,) = record["per_minute"]
    assert minute["samples"] == 1201 and minute["t_end_s"] == pytest.approx(6.0)  # every tick, decimated or not


@SHARES_FAULT_RUN
def test_signals_decimated_outside_full_rate_windows(fault_run):
    out, record = fault_run
    t = np.load(out / "signals.npz")["t"]
    k = np.round(t / 0.005).astype(int)
    windows = record["full_rate_windows"]
    inside = np.array([any(a <= ti <= b for a, b in windows) for ti in t])
    assert np.all(k[~inside] % 5 == 0)
    assert (~inside).sum() >= 20
    assert len(t) < 1200  # decimated
    for a, b in windows:  # full rate inside a window (a tick without telemetry is a gap)
        ks = k[(t >= a) & (t <= b)]
        assert len(ks) >= 0.9 * (min(b, 6.0) - max(a, 0.0)) / 0.005


def test_the_wire_refuses_a_url_that_leaves_the_host_and_counts_gaps():
    with pytest.raises(ScenarioError, match="ttl=0"):
        UdpmSocket("udpm://239.255.76.67:7667?ttl=1")
    with pytest.raises(ScenarioError, match="multicast"):
        UdpmSocket("udpm://192.168.1.5:7667?ttl=0")
    url = loopback_url(free_port())
    a, b = UdpmSocket(url), UdpmSocket(url, channels={"X"})
    try:
        for i in range(200):  # a burst: every datagram is kept
            a.send("X", bytes([i % 256]) * 100)
            if i == 50:
                a._seq_out["X"] += 3  # three datagrams "lost" on the way
        a.send("Y", b"ignored")
        got = []
        end = time.monotonic() + 2.0
        while len(got) < 200 and time.monotonic() < end:
            got += b.recv(0.1)
        assert len(got) == 200 and {c for c, _, _ in got} == {"X"}
        assert b.gaps == {"X": 3} and b.received == {"X": 200}
    finally:
        a.close()
        b.close()


def test_rotating_log_keeps_the_first_and_the_newest_pieces(tmp_path):
    log = RotatingLogWriter(tmp_path, "s", piece_bytes=4000, keep_pieces=3, flush_every=1)
    for i in range(300):
        log.write("CH", bytes(90), timestamp_us=i)
    log.close()
    pieces = sorted(tmp_path.glob("s.*.lcmlog"))
    assert len(pieces) == 3 and pieces[0].name == "s.000.lcmlog" and log.pieces_deleted > 0
    assert all(p.stat().st_size <= 4000 for p in pieces)
    numbers = [e.number for p in pieces for e in read_log(p)]
    assert numbers[0] == 0 and numbers[-1] == 299 and numbers == sorted(numbers)
    assert log.bytes_written > log.bytes_on_disk() == sum(p.stat().st_size for p in pieces)


def _start_cli(out, minutes, *extra):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "rcm_drake.cli", "soak", str(SOAK), "--minutes", str(minutes),
                             "--out", str(out), "--no-figures", *extra], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    head = _wait_for(proc, r"controller pid")
    pids = dict(re.findall(r"(driver|controller) pid (\d+)", head))
    return proc, {k: int(v) for k, v in pids.items()}


def _wait_for(proc, pattern):
    for line in proc.stderr:
        if re.search(pattern, line):
            return line
    raise AssertionError(f"no line matching {pattern!r}")


def _kill(proc, pids):
    for pid in [proc.pid, *pids.values()]:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait()


def _complete_folder(out, t_min):
    record = json.loads((out / "soak.json").read_text())
    sig = np.load(out / "signals.npz")
    assert sig["t"][-1] >= t_min and np.all(np.diff(sig["t"]) > 0)
    assert json.loads((out / "metrics.json").read_text())["rcm_error_mm"]["max"] > 0
    assert (out / "index.html").is_file() and (out / "scenario.yaml").is_file()
    counts = _log_counts(out)
    assert counts["IIWA_STATUS"] == record["messages"]["IIWA_STATUS"]["received"]["recorder"]
    return record


def test_sigint_of_the_controller_leaves_a_complete_folder(tmp_path):
    proc, pids = _start_cli(tmp_path, 0.25)
    try:
        assert set(pids) == {"driver", "controller"}
        _wait_for(proc, r"t = (1\.5|3\.0) /")
        os.kill(pids["controller"], signal.SIGINT)
        assert proc.wait(timeout=120) == 1  # the soak ended before its time
        record = _complete_folder(tmp_path, 1.4)
        assert record["reason"] == "controller_exited"
        assert record["t_end_s"] < 14.0
        assert record["exit_codes"]["controller"] == 0  # a clean stop, not a crash
    finally:
        _kill(proc, pids)


def test_sigterm_of_the_driver_then_two_sigints_of_the_soak(tmp_path):
    proc, pids = _start_cli(tmp_path, 0.25)
    try:
        _wait_for(proc, r"t = (1\.5|3\.0) /")
        os.kill(pids["driver"], signal.SIGTERM)
        assert proc.wait(timeout=120) == 0
        record = _complete_folder(tmp_path, 1.4)
        assert record["reason"] == "SIGTERM"
    finally:
        _kill(proc, pids)
    out2 = tmp_path / "second"
    proc, pids = _start_cli(out2, 0.25)
    try:
        _wait_for(proc, r"t = (1\.5|3\.0) /")
        os.kill(proc.pid, signal.SIGINT)
        time.sleep(0.05)
        t0 = time.monotonic()
        os.kill(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=10) == 130
        assert time.monotonic() - t0 < 5.0
        # the log written so far is readable
        assert _log_counts(out2)["IIWA_STATUS"] > 280
    finally:
        _kill(proc, pids)


def test_a_restart_takes_eta_from_the_measured_shaft():
    s = load_scenario(BREATHING)
    station = RcmStation(station_config(s))
    x_ee, x_ins = _shaft_points(station)(station.q0)
    for eta in (0.2, 0.25, 0.4):  # a point on the shaft, or off it by 2 mm sideways
        side = np.cross(x_ins - x_ee, [0.0, 0.0, 1.0])
        p = x_ee + eta * (x_ins - x_ee) + 2e-3 * side / np.linalg.norm(side)
        assert shaft_eta(station, station.q0, p, s.ik) == pytest.approx(eta, abs=1e-9)
    q = station.q0.copy()
    q[0] += 0.05  # another measured pose: another shaft, another eta for the same point
    p = x_ee + 0.25 * (x_ins - x_ee)
    assert abs(shaft_eta(station, q, p, s.ik) - 0.25) > 1e-4
    assert shaft_eta(station, station.q0, x_ee, s.ik) == s.ik.eta_min  # clamped
