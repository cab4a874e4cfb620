"""What the sweep machinery costs (the ``rcm-drake bench`` section "Sweeps on
Dask"): the same runs on a local cluster with 1 and 2 workers and in-process, and
the machine's own ceiling for two CPU-bound processes (:func:`machine_parallelism`),
so that a speed-up below 2 can be told apart from a machine that has no two free
cores."""
import json
import multiprocessing
import os
import shutil
import time
from pathlib import Path

import numpy as np

from rcm_drake.scenario import DIAGRAMS_DIR, dump_scenario
from rcm_drake.studies.sweep.execute import RunTask, execute_run, run_sweep
from rcm_drake.studies.sweep.plan import expand, plan_runs
from rcm_drake.studies.sweep.spec import load_sweep

__all__ = ["machine_parallelism", "bench_sweep", "sweep_bench_lines"]


def _spin(n: int) -> float:
    t0 = time.perf_counter()
    total = 0
    for i in range(n):
        total += i
    return time.perf_counter() - t0


def machine_parallelism(n: int = 20_000_000) -> float:
    """The speed-up this machine gives two CPU-bound processes over one (the ceiling of
    any 2-worker sweep): the same pure-Python loop run once alone, then twice at once
    in two processes; ``2 * t_alone / t_both``. 2.0 on two free physical cores."""
    alone = _spin(n)
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(2) as pool:
        pool.map(_spin, [1000, 1000])  # start-up outside the timing
        t0 = time.perf_counter()
        pool.map(_spin, [n, n])
        both = time.perf_counter() - t0
    return 2.0 * alone / both


def bench_sweep(out_dir, quick: bool = False) -> dict:
    """What the sweep machinery costs, on the same runs: a sweep on a local cluster
    with 1 and with 2 workers (fresh folders, nothing skipped), and the same tasks
    run in this process one after the other (no Dask), interleaved.

    - speed-up = wall(1 worker) / wall(2 workers), walls from cluster start to
      cluster closed (summary and figures apart);
    - overhead per run = (wall(1 worker) - sum of the runs' own times measured
      inside the workers) / runs: the cluster's start and stop, the workers'
      imports, scheduling, the transfer of tasks and results, measured within
      one sweep (robust to the machine's load, unlike the difference of two
      sweeps' walls, also reported);
    - slowdown with 2 workers = mean run time with 2 workers / with 1: 1.0 when
      two cores are free; on a shared machine it says how much of the ideal 2x
      the machine allowed.
    """

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    n, duration = (4, 0.3) if quick else (8, 4.0)
    k_adm = [round(0.05 + 0.01 * i, 3) for i in range(n)]
    sweep_file = out_dir / "bench_sweep.yaml"
    sweep_file.write_text(
        f"scenario: {json.dumps(str(DIAGRAMS_DIR / 'breathing_iiwa.yaml'))}\n"
        f"set: {{duration_s: {duration}}}\ngrid: {{gains.K_adm: {k_adm}}}\n")
    sweep = load_sweep(sweep_file)
    runs = expand(sweep)

    texts = [dump_scenario(s) for s in plan_runs(sweep, runs)]
    rows = []
    for repeat in range(1 if quick else 2):
        row = {}
        for w in (1, 2):
            d = out_dir / f"workers{w}-{repeat}"
            shutil.rmtree(d, ignore_errors=True)
            outcome = run_sweep(sweep_file, d, workers=w, progress=False)
            t = outcome.timings
            row[f"workers{w}_s"] = t["cluster_start_s"] + t["execute_s"] + t["cluster_close_s"]
            row[f"workers{w}_cluster_start_s"] = t["cluster_start_s"]
            row[f"workers{w}_in_run_s"] = sum(r["run_wall_s"] for r in outcome.records)
        serial_dir = out_dir / f"serial-{repeat}" / "runs"
        shutil.rmtree(serial_dir.parent, ignore_errors=True)
        serial_dir.mkdir(parents=True)
        t0 = time.perf_counter()
        for run, text in zip(runs, texts):
            execute_run(RunTask(id=run.id, params=run.params, scenario_yaml=text,
                                runs_dir=str(serial_dir), figures=False, replay=False,
                                unstable=sweep.spec.unstable))
        row["serial_s"] = time.perf_counter() - t0
        row["speedup"] = row["workers1_s"] / row["workers2_s"]
        row["overhead_per_run_s"] = (row["workers1_s"] - row["workers1_in_run_s"]) / n
        row["slowdown_2_workers"] = row["workers2_in_run_s"] / row["workers1_in_run_s"]
        rows.append(row)
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    return dict(runs=n, sim_s_per_run=duration, repeats=len(rows), rows=rows,
                serial_s=med["serial_s"], workers1_s=med["workers1_s"],
                workers2_s=med["workers2_s"], speedup_2_over_1=med["speedup"],
                overhead_per_run_s=med["overhead_per_run_s"],
                overhead_vs_serial_per_run_s=(med["workers1_s"] - med["serial_s"]) / n,
                slowdown_2_workers=med["slowdown_2_workers"],
                cluster_start_s=med["workers1_cluster_start_s"], cpu_count=os.cpu_count(),
                machine_parallelism=machine_parallelism(2_000_000 if quick else 20_000_000),
                load_average=list(os.getloadavg()))


def sweep_bench_lines(r: dict) -> list[str]:
    """The bench.md section of :func:`bench_sweep`'s result."""
    return [
        "", f"## Sweeps on Dask ({r['runs']} runs of {r['sim_s_per_run']:g} s simulated, "
        f"{r['cpu_count']} cores, median of {r['repeats']}; load average at the end "
        f"{r['load_average'][0]:.1f}: the machine is shared, so walls are noisy)", "",
        "| measure | value |", "|---|---|",
        f"| sweep, local cluster, 1 worker (cluster start to stop) | {r['workers1_s']:.2f} s |",
        f"| sweep, local cluster, 2 workers | {r['workers2_s']:.2f} s |",
        f"| speed-up 2 workers / 1 (target >= 1.7) | {r['speedup_2_over_1']:.2f} |",
        f"| the machine's ceiling: two CPU-bound processes / one (2.0 on two free cores) "
        f"| {r.get('machine_parallelism', float('nan')):.2f} |",
        f"| a run's own time with 2 workers / with 1 (1.0: two free cores) "
        f"| {r['slowdown_2_workers']:.2f} |",
        f"| overhead per run: (1-worker wall - runs' own times) / runs (target <= 1 s) "
        f"| {r['overhead_per_run_s']:.2f} s |",
        f"| of which cluster start (once per sweep) | {r['cluster_start_s']:.2f} s |",
        f"| same runs in-process, one after the other | {r['serial_s']:.2f} s |",
        f"| (1-worker wall - in-process) / runs | {r['overhead_vs_serial_per_run_s']:.2f} s |",
    ]
