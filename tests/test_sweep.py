"""rcm-drake sweep: expansion and ids, validation before any run, identical results
with 1 and 2 workers and through a scheduler, resume, failed and unstable rows,
Ctrl-C. Runs are tiny (0.3-0.4 s simulated, no figures or replay per run); the
only sockets are loopback ones to Dask clusters the tests start themselves."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from rcm_drake.cli import main
from rcm_drake.control.laws import REGISTRY
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario
from rcm_drake.studies.sweep.execute import run_sweep
from rcm_drake.studies.sweep.plan import MARKER, expand, override_text
from rcm_drake.studies.sweep.results import WALL_TIME_FIELDS
from rcm_drake.studies.sweep.spec import load_sweep

ROOT = Path(__file__).resolve().parents[1]
BREATHING = DIAGRAMS_DIR / "breathing_iiwa.yaml"
NOISY = DIAGRAMS_DIR / "breathing_iiwa_noisy.yaml"


def write(tmp_path, text, name="sweep.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def rows(out_dir) -> list[dict]:
    with open(Path(out_dir) / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def without_wall_time(table) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in WALL_TIME_FIELDS} for row in table]


#: The tests on the cluster and the one-worker sweep below share them: one xdist worker.
SHARES_CLUSTER = pytest.mark.xdist_group("sweep_cluster")


@pytest.fixture(scope="module")
def cluster():
    """A real Dask cluster of 2 worker processes on loopback, as a lab's would be."""
    from distributed import LocalCluster

    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                     dashboard_address=None)
    yield c.scheduler_address
    c.close()


# --- expansion and ids --------------------------------------------------------------
def test_expansion_order_and_stable_ids(tmp_path):
    base = f"scenario: {BREATHING}\nset: {{duration_s: 6}}\n"
    sweep = load_sweep(write(tmp_path, base + """
grid: {gains.K_adm: [0.05, 0.1, 0.2], trocar_motion.frequency_hz: [0.2, 0.33]}
zip: {environment.K_env: [[250, 250, 250], [1000, 1000, 1000]]}
seeds: [0, 1]
"""))
    runs = expand(sweep)
    assert len(runs) == 3 * 2 * 2 * 2
    assert len({r.id for r in runs}) == len(runs)
    # grid first (last key fastest), then zip rows, then seeds fastest
    assert [r.params["sensor.seed"] for r in runs[:4]] == [0, 1, 0, 1]
    assert runs[0].params["trocar_motion.frequency_hz"] == 0.2
    assert runs[4].params["trocar_motion.frequency_hz"] == 0.33
    assert runs[0].params["environment.K_env"] == [250, 250, 250]
    assert runs[2].params["environment.K_env"] == [1000, 1000, 1000]
    assert sweep.varied_keys == ["gains.K_adm", "trocar_motion.frequency_hz",
                                 "environment.K_env", "sensor.seed"]
    ids = {json.dumps(r.params, sort_keys=True): r.id for r in runs}

    # ids come from the parameters: key order, 6 vs 6.0 and a longer grid keep them
    same = expand(load_sweep(write(tmp_path, f"scenario: {BREATHING}\nset: {{duration_s: 6.0}}\n"
                                   """
grid: {trocar_motion.frequency_hz: [0.2, 0.33], gains.K_adm: [0.05, 0.1, 0.2, 0.4]}
zip: {environment.K_env: [[250, 250, 250], [1000, 1000, 1000]]}
seeds: [0, 1]
""", "reordered.yaml")))
    again = {json.dumps(r.params, sort_keys=True): r.id for r in same}
    assert len(again) == 32
    assert all(again[k] == v for k, v in ids.items())
    # a different common override is a different run
    other = expand(load_sweep(write(tmp_path, base.replace("6", "7") + """
grid: {gains.K_adm: [0.05, 0.1, 0.2], trocar_motion.frequency_hz: [0.2, 0.33]}
""", "other.yaml")))
    assert not {r.id for r in other} & set(ids.values())


def test_star_is_every_registered_controller_and_random_is_seeded(tmp_path):
    """"*": every registered law that runs on its default settings; the oracle needs its
    tracker stated (there is no default tracker), so it is left out."""
    text = f"""scenario: {BREATHING}
grid: {{controller: "*"}}
random: {{n: 5, seed: 3, keys: {{trocar_motion.amplitude_m: {{uniform: [0.005, 0.015]}},
                               gains.K_adm: {{loguniform: [0.05, 0.2]}}}}}}
"""
    runs = expand(load_sweep(write(tmp_path, text)))
    laws = [name for name in REGISTRY if name != "oracle"]
    assert "oracle" in REGISTRY and len(runs) == len(laws) * 5
    assert [r.params["controller"] for r in runs[::5]] == laws
    amps = [r.params["trocar_motion.amplitude_m"] for r in runs]
    kadm = [r.params["gains.K_adm"] for r in runs]
    assert all(0.005 <= a <= 0.015 for a in amps) and all(0.05 <= k <= 0.2 for k in kadm)
    assert len(set(amps[:5])) == 5 and amps[:5] == amps[5:10]  # same samples per controller
    assert [r.id for r in expand(load_sweep(write(tmp_path, text, "b.yaml")))] == \
        [r.id for r in runs]
    reseeded = expand(load_sweep(write(tmp_path, text.replace("seed: 3", "seed: 4"), "c.yaml")))
    assert [r.params["trocar_motion.amplitude_m"] for r in reseeded][:5] != amps[:5]


@pytest.mark.parametrize("value", [1e-05, 2.5e20, 0.1, 3, [250.0, 1e-3, 7], True, "sine"])
def test_override_text_reads_back_as_the_same_value(value):
    key = {bool: "output.replay", str: "trocar_motion.kind", list: "environment.K_env"}.get(
        type(value), "gains.K_adm")
    if key == "gains.K_adm" and value == 2.5e20:
        key = "duration_s"
    s = load_scenario(BREATHING, [override_text(key, value)])
    node = s
    for part in key.split("."):
        node = getattr(node, part)
    assert node == value


# --- validation before any run ------------------------------------------------------
@pytest.mark.parametrize("body, expected", [
    ("grid: {gains.K_ad: [0.1]}",
     "grid: gains.K_ad: unknown key; allowed keys here: K_ins, K_adm"),
    ("grids: {gains.K_adm: [0.1]}", "grids: unknown key; allowed keys here: scenario"),
    ("grid: {gains.K_adm: [0.1, -1]}", "grid: gains.K_adm = -1.0 is not allowed"),
    ("zip: {gains.K_adm: [0.1, 0.2], gains.K_rcm: [1]}", "zip: lists of different lengths"),
    ("random: {n: 2, keys: {gains.K_adm: {uniform: [1]}}}",
     "random.keys.gains.K_adm: expected one of uniform"),
    ("seeds: [0, 0]", "seeds = [0, 0] is not allowed"),
    ("grid: {trocar_motion.kind: '*'}", "grid.trocar_motion.kind: '*'"),
    ("set: {sensor.enabled: maybe}", "set: sensor.enabled: expected true or false"),
])
def test_bad_sweep_file_is_one_clear_error_before_any_run(tmp_path, capsys, body, expected):
    path = write(tmp_path, f"scenario: {BREATHING}\n{body}\n")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rcm-drake: error: sweep.yaml: ")
    assert expected in err[0]
    assert not out.exists()  # nothing ran, nothing written


def test_missing_scenario_names_the_scenarios(tmp_path, capsys):
    path = write(tmp_path, "scenario: no_such.yaml\ngrid: {gains.K_adm: [0.1]}\n")
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "scenario: file 'no_such.yaml' not found" in err and "breathing_iiwa.yaml" in err


# --- determinism: 1 worker, 2 workers, a scheduler ------------------------------------
NOISY_SWEEP = f"""scenario: {NOISY}
set: {{duration_s: 0.4, estimator.tare_s: 0.1}}
grid: {{gains.K_adm: [0.08, 0.12]}}
seeds: [3, 4]
"""


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    d = tmp_path_factory.mktemp("one")
    path = write(d, NOISY_SWEEP)
    assert main(["sweep", str(path), "--out", str(d / "out"), "--workers", "1",
                 "--quiet"]) == 0
    return d / "out"


@SHARES_CLUSTER
def test_one_and_two_workers_give_identical_results(one_worker, tmp_path):
    path = write(tmp_path, NOISY_SWEEP)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "2",
                 "--quiet"]) == 0
    a, b = rows(one_worker), rows(tmp_path / "out")
    assert len(a) == 4 and all(r["status"] == "ok" for r in a)
    assert without_wall_time(a) == without_wall_time(b)
    # the seeds are the sweep's: the two noise seeds give different estimates
    by_seed = {r["sensor.seed"]: r["f_rcm_estimate_error_N.rms"] for r in a
               if r["gains.K_adm"] == "0.08"}
    assert by_seed["3"] != by_seed["4"]
    workers = {json.loads((tmp_path / "out" / "runs" / r["id"] / MARKER).read_text())["worker"]
               for r in b}
    assert len(workers) == 2  # both workers ran some


@SHARES_CLUSTER
def test_sweep_through_a_scheduler_as_on_a_cluster(cluster, one_worker, tmp_path):
    path = write(tmp_path, NOISY_SWEEP)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--scheduler", cluster,
                 "--quiet"]) == 0
    assert without_wall_time(rows(tmp_path / "out")) == without_wall_time(rows(one_worker))
    for r in rows(tmp_path / "out"):
        folder = tmp_path / "out" / "runs" / r["id"]
        assert {"scenario.yaml", "signals.npz", "metrics.json", MARKER} <= \
            {p.name for p in folder.iterdir()}
        assert load_scenario(folder / "scenario.yaml").sensor.seed == int(r["sensor.seed"])
    assert (tmp_path / "out" / "summary.md").is_file()
    assert (tmp_path / "out" / "rcm_error_mm_steady_max.png").is_file()


# --- failure isolation and resume ---------------------------------------------------
FAULTY_SWEEP = f"""scenario: {BREATHING}
set: {{duration_s: 0.4}}
zip:
  port.trocar_position_W: [[], [5, 0, 0], []]
  gains.K_adm: [0.1, 0.1, 2.0]
  supervisor.enabled: [true, true, false]
"""


@SHARES_CLUSTER
def test_failed_and_unstable_runs_are_rows_and_resume_reruns_only_failed(cluster, tmp_path):
    path = write(tmp_path, FAULTY_SWEEP)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--scheduler", cluster,
                 "--quiet"]) == 1  # a failed run: exit 1, after every run
    table = rows(out)
    assert [r["status"] for r in table] == ["ok", "failed", "unstable"]
    ok, failed, unstable = table
    assert "trocar_position_W" in failed["error"] and "cannot place the shaft" in failed["error"]
    assert (out / "runs" / failed["id"] / "error.txt").read_text().startswith("Traceback")
    # unstable: K_adm K_env T = 1 (below the first-order bound 2) with wall damping
    # and no supervisor: the servo oscillates, joints far beyond their speed limits
    assert "speed" in unstable["error"] and "x its limit" in unstable["error"]
    assert float(unstable["joint_speed_ratio_max"]) > 1.2 > float(ok["joint_speed_ratio_max"])
    assert ok["error"] == "" and float(ok["rcm_error_mm.steady_max"]) < 1.0

    outcome = run_sweep(path, out, scheduler=cluster, progress=False)
    assert outcome.ran == [failed["id"]]
    assert sorted(outcome.skipped) == sorted([ok["id"], unstable["id"]])


@SHARES_CLUSTER
def test_resume_skips_complete_runs_and_reruns_a_deleted_one(cluster, tmp_path):
    path = write(tmp_path, f"scenario: {BREATHING}\nset: {{duration_s: 0.3}}\n"
                           "grid: {gains.K_adm: [0.05, 0.1, 0.15]}\n")
    out = tmp_path / "out"
    first = run_sweep(path, out, scheduler=cluster, progress=False)
    assert len(first.ran) == 3 and all(r["status"] == "ok" for r in first.records)
    stamps = {i: (out / "runs" / i / MARKER).stat().st_mtime_ns for i in first.ran}
    second = run_sweep(path, out, scheduler=cluster, progress=False)
    assert second.ran == [] and sorted(second.skipped) == sorted(first.ran)
    assert {i: (out / "runs" / i / MARKER).stat().st_mtime_ns for i in first.ran} == stamps
    gone = first.ran[1]
    for p in sorted((out / "runs" / gone).iterdir()):
        p.unlink()
    (out / "runs" / gone).rmdir()
    third = run_sweep(path, out, scheduler=cluster, progress=False)
    assert third.ran == [gone]
    assert sorted(r["id"] for r in rows(out)) == sorted(first.ran) and \
        all(r["status"] == "ok" for r in rows(out))
    assert {i: (out / "runs" / i / MARKER).stat().st_mtime_ns
            for i in first.ran if i != gone} == {i: s for i, s in stamps.items() if i != gone}


# --- Ctrl-C -------------------------------------------------------------------------
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_stops_the_workers_and_leaves_only_complete_folders(tmp_path, signum):
    """Ctrl-C, or SIGTERM as a batch system stops a job."""
    path = write(tmp_path, f"scenario: {BREATHING}\nset: {{duration_s: 0.6}}\n"
                           "grid: {gains.K_adm: [0.05, 0.06, 0.07, 0.08, 0.09, 0.1, 0.11, 0.12]}\n")
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "rcm_drake.cli", "sweep", str(path), "--out",
                             str(out), "--workers", "1", "--quiet"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            done = [p for p in (out / "runs").glob("[0-9a-f]*")] if (out / "runs").exists() else []
            if done:
                break
            time.sleep(0.05)
        assert done, "no run completed"
        workers = psutil.Process(proc.pid).children(recursive=True)
        assert workers
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err.decode()
    assert b"interrupted" in err
    gone, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive
    folders = list((out / "runs").iterdir())
    assert folders and all((f / MARKER).is_file() for f in folders)  # no partial folder
    assert 1 <= len(rows(out)) < 8
