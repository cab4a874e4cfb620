"""Running a sweep: one run on a worker (:func:`execute_run`), the runs on a Dask
``LocalCluster`` or an existing scheduler, progress on stderr, Ctrl-C; and
:func:`run_sweep`, the whole of ``rcm-drake sweep``.

Each run is an ordinary run folder ``DIR/runs/<id>/`` (scenario.yaml,
signals.npz, metrics.json, diagram.dot; figures and replay only if asked). A
worker writes it into ``DIR/runs/.tmp-<id>-<nonce>/``, writes the completion
marker ``sweep_run.json`` last (atomically, by rename) and then renames the
folder to its id, so a folder under its id is always complete. ``--out`` must
therefore be a folder the workers can write (on a cluster: a shared file
system).

Status of a run (``status`` in results.csv): ``failed`` if it raised (the
message is in ``error``, the traceback in the folder's error.txt);
``unstable`` if it ran but diverged, detected by (:class:`UnstableSection`)
any non-finite computed signal, a robot joint speed beyond
``joint_speed_factor`` x that joint's velocity limit (the IK never commands
more, so only an oscillating servo gets there), the peak RCM error above
``rcm_error_mm`` or the peak true port force above ``port_force_N``;
else ``ok``.

Execution: a Dask ``LocalCluster`` of worker processes (one thread each) by
default, or an existing scheduler (``scheduler="tcp://host:8786"``, e.g. a
dask-jobqueue SLURMCluster's). Runs are submitted with ``retries=1`` and the
embedded scheduler allows one worker death per run (a run whose worker dies
twice is a ``failed`` row). Seeds come from the sweep file only, so metrics do
not depend on the number or kind of workers.
"""
import json
import logging
import os
import shutil
import signal
import sys
import threading
import time
import traceback
import uuid
from dataclasses import dataclass
from pathlib import Path

import dask
import numpy as np
from distributed import Client, LocalCluster, as_completed

from rcm_drake.analysis.metrics import _clean, contact_event_summary, contact_mask
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import dump_scenario, load_scenario
from rcm_drake.studies.sweep.figures import write_report
from rcm_drake.studies.sweep.plan import MARKER, done_record, expand, plan_runs, scenario_digest
from rcm_drake.studies.sweep.results import flatten_metrics
from rcm_drake.studies.sweep.spec import SweepError, UnstableSection, load_sweep, short

__all__ = ["RunTask", "sweep_metrics", "classify", "execute_run", "SweepOutcome", "run_sweep"]


@dataclass
class RunTask:
    """What a worker needs for one run; plain data, pickled to the worker."""

    id: str
    params: dict
    #: the validated scenario, fully resolved, as YAML (dump_scenario): plain text,
    #: so that nothing of Drake's needs pickling and any worker can read it
    scenario_yaml: str
    runs_dir: str
    figures: bool
    replay: bool
    unstable: UnstableSection


def _joint_speed(signals, loop) -> tuple[float, str, float, float]:
    """max_i |v_i| / limit_i over the run, with the joint's name, speed and limit."""
    plant = loop.station.control_plant
    robot = loop.station.control_handles.robot
    upper = plant.GetVelocitiesFromArray(robot, plant.GetVelocityUpperLimits())
    lower = plant.GetVelocitiesFromArray(robot, plant.GetVelocityLowerLimits())
    limit = np.minimum(upper, -lower)
    joints = sorted((plant.get_joint(j) for j in plant.GetJointIndices(robot)
                     if plant.get_joint(j).num_velocities() == 1),
                    key=lambda j: j.velocity_start())
    speed = np.max(np.abs(np.asarray(signals["v"], dtype=float)), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(np.isfinite(limit), speed / limit, 0.0)
    i = int(np.nanargmax(ratio)) if np.any(np.isfinite(ratio)) else 0
    return float(ratio[i]), joints[i].name(), float(speed[i]), float(limit[i])


def sweep_metrics(signals, scenario) -> dict:
    """Metrics a study needs beyond metrics.json, from the run's signals:

    ``wrong_case_fraction``: fraction of samples whose case is not the true one
    (2 while a scripted tip force acts, else 1); ``wrong_case_informative_fraction``:
    the same over the samples whose lateral force is at least
    ``estimator.min_lateral_force_N`` (below it gamma_hat says nothing);
    ``selector.<figure>``: the selector's figures contact by contact, reduced to the
    worst contact (:func:`rcm_drake.analysis.metrics.contact_event_summary`: onset and
    release delays, the wrong-case fraction with contacts below 0.1 N counted either
    way, interruptions, case changes, false onsets)."""

    case = np.asarray(signals["case"]).ravel()
    truth = np.where(contact_mask(signals), 2.0, 1.0)
    wrong = case != truth
    informative = (np.asarray(signals["lateral_force"]).ravel()
                   >= scenario.estimator.min_lateral_force_N)
    out = {"wrong_case_fraction": float(wrong.mean()),
           "wrong_case_informative_fraction":
               float(wrong[informative].mean()) if informative.any() else None}
    out.update({f"selector.{k}": v for k, v in contact_event_summary(signals).items()
                if k != "wrong_case_fraction"})  # that one is the row's own, above
    return out


def classify(metrics: dict, joint_speed: tuple, unstable: UnstableSection) -> tuple[str, str]:
    """``("ok", "")`` or ``("unstable", reasons)`` for a completed run."""
    reasons = []
    if not metrics.get("nan_free", True):
        reasons.append("non-finite signals: " + ", ".join(metrics.get("non_finite_signals", [])))
    ratio, name, speed, limit = joint_speed
    if not ratio <= unstable.joint_speed_factor:
        reasons.append(f"joint {name} speed {speed:.3g} rad/s > {unstable.joint_speed_factor:g}"
                       f" x its limit {limit:.3g} rad/s")
    for key, bound, unit in (("rcm_error_mm", unstable.rcm_error_mm, "mm"),
                             ("port_force_N", unstable.port_force_N, "N")):
        peak = metrics[key]["max"]
        if peak is None or not peak <= bound:
            reasons.append(f"peak {key} {peak if peak is None else f'{peak:.3g}'} {unit} "
                           f"> {bound:g} {unit}")
    return ("unstable", "; ".join(reasons)) if reasons else ("ok", "")


def _write_json_atomic(path: Path, data: dict) -> None:
    part = path.with_name(path.name + ".part")
    part.write_text(json.dumps(data, indent=1, allow_nan=False, default=str) + "\n")
    os.replace(part, path)


def execute_run(task: RunTask) -> dict:
    """Run one scenario into ``runs_dir/<id>/`` (via a temporary folder renamed when
    complete) and return its completion marker: id, params, status, error, the
    flattened metrics (with :func:`sweep_metrics` and ``joint_speed_ratio_max``)."""

    t0 = time.perf_counter()
    runs_dir = Path(task.runs_dir)
    tmp = runs_dir / f".tmp-{task.id}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir(parents=True)
    marker = dict(id=task.id, params=task.params, scenario_digest=scenario_digest(task.scenario_yaml),
                  status="failed", error="", metrics={})
    try:
        scenario = load_scenario(data=task.scenario_yaml)
        result = run_scenario(scenario, out_dir=tmp, figures=task.figures, replay=task.replay)
        speed = _joint_speed(result.signals, result.loop)
        metrics = flatten_metrics(result.metrics)
        metrics.update(sweep_metrics(result.signals, scenario))
        metrics["joint_speed_ratio_max"] = speed[0]
        marker["status"], marker["error"] = classify(result.metrics, speed, task.unstable)
        marker["metrics"] = metrics
    except Exception as e:  # noqa: BLE001 - failure isolation: a run that raises is a row
        marker["error"] = " ".join(f"{type(e).__name__}: {e}".split())
        (tmp / "error.txt").write_text(traceback.format_exc())
    marker["run_wall_s"] = time.perf_counter() - t0
    marker["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    marker = _clean(marker)
    _write_json_atomic(tmp / MARKER, marker)
    final = runs_dir / task.id
    if final.exists():
        shutil.rmtree(final)
    os.rename(tmp, final)
    return marker


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did: the records, the ids it ran and skipped, whether it
    was interrupted, and the wall times of its phases (s)."""

    out_dir: Path
    records: list  # one marker per run with a result, in plan order
    ran: list  # ids run by this call
    skipped: list  # ids complete before this call
    interrupted: bool
    timings: dict


class _Progress:
    """One status line on stderr (rewritten in place on a terminal, one line per
    finished run otherwise)."""

    def __init__(self, total: int, todo: int, enabled: bool):
        self.total, self.todo, self.enabled = total, todo, enabled
        self.counts = {"ok": 0, "unstable": 0, "failed": 0}
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty()

    def update(self, record: dict) -> None:
        self.counts[record["status"]] = self.counts.get(record["status"], 0) + 1
        if not self.enabled:
            return
        done = sum(self.counts.values())
        elapsed = time.perf_counter() - self.t0
        left = elapsed / done * (self.todo - done)
        text = (f"sweep: {done}/{self.todo} runs  ok {self.counts['ok']}  unstable "
                f"{self.counts['unstable']}  failed {self.counts['failed']}  "
                f"{_clock(elapsed)} elapsed, ~{_clock(left)} left")
        if self.tty:
            sys.stderr.write("\r" + text.ljust(100) + ("\n" if done == self.todo else ""))
        else:
            params = ", ".join(f"{k}={short(v)}" for k, v in record["params"].items())
            sys.stderr.write(f"{text}  [{record['id']} {record['status']}: {params}]\n")
        sys.stderr.flush()

    def finish(self) -> None:
        if self.enabled and self.tty and sum(self.counts.values()) < self.todo:
            sys.stderr.write("\n")


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 60}:{seconds % 60:02d}"


def _start_client(workers: int | None, scheduler: str | None):
    """A Dask client: on ``scheduler`` if given, else on a new LocalCluster of
    ``workers`` processes with one thread each. Returns (client, cluster or None)."""
    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as e:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({e}); allowed: the "
                             "address of a running Dask scheduler, e.g. tcp://host:8786") from None
    # One worker death per run is retried; a second one makes the run a failed row.
    dask.config.set({"distributed.scheduler.allowed-failures": 1})
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _term_as_interrupt():
    """SIGTERM (a batch system's stop, ``kill``) ends the sweep as Ctrl-C does.
    Returns the previous handler (None off the main thread, where signals cannot
    be handled)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, interrupt)


def run_sweep(sweep_path, out_dir, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True) -> SweepOutcome:
    """Validate every run, run the missing or failed ones on Dask, and write
    DIR/results.csv, DIR/summary.md and the figures DIR/<metric>.png. Ctrl-C (or
    SIGTERM) cancels the runs, stops the local workers and leaves only complete
    run folders."""
    t_start = time.perf_counter()
    sweep = load_sweep(sweep_path)
    runs = expand(sweep)
    scenarios = plan_runs(sweep, runs)
    if workers is not None and workers < 1:
        raise SweepError(f"--workers {workers} is not allowed; allowed: an integer >= 1")
    if workers is not None and scheduler:
        raise SweepError("--workers with --scheduler is not allowed; allowed: one of them "
                         "(the scheduler's cluster has its own workers)")
    out_dir = Path(out_dir)
    runs_dir = out_dir / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    for stale in runs_dir.glob(".tmp-*"):  # left by a worker killed mid-run
        shutil.rmtree(stale, ignore_errors=True)
    shutil.copyfile(sweep.path, out_dir / "sweep.yaml")

    texts = [dump_scenario(s) for s in scenarios]
    records, todo = {}, []
    for run, text in zip(runs, texts):
        record = done_record(runs_dir, run, text)
        if record is not None:
            records[run.id] = record
        else:
            todo.append(RunTask(id=run.id, params=run.params, scenario_yaml=text,
                                runs_dir=str(runs_dir.resolve()), figures=sweep.spec.figures,
                                replay=sweep.spec.replay, unstable=sweep.spec.unstable))
    skipped = list(records)
    timings = dict(validate_s=time.perf_counter() - t_start)
    if progress:
        print(f"sweep: {sweep.path.name}: {len(runs)} runs, {len(skipped)} complete "
              f"already, {len(todo)} to run", file=sys.stderr)
    interrupted = False
    ran = []
    if todo:
        t0 = time.perf_counter()
        client, cluster = _start_client(workers, scheduler)
        timings["cluster_start_s"] = time.perf_counter() - t0
        if progress:
            n = len(client.scheduler_info().get("workers", {}))
            print(f"sweep: on {'scheduler ' + scheduler if scheduler else 'a local cluster'}"
                  f" with {n} worker(s)", file=sys.stderr)
        bar = _Progress(len(runs), len(todo), progress)
        futures = {}
        t1 = time.perf_counter()
        previous = _term_as_interrupt()
        try:
            for task in todo:
                futures[client.submit(execute_run, task, key=f"rcm-run-{task.id}",
                                      retries=1, pure=False)] = task
            for future in as_completed(futures):
                task = futures[future]
                try:
                    record = future.result()
                except Exception as e:  # noqa: BLE001 - a dead worker (twice) is a row
                    record = dict(id=task.id, params=task.params, status="failed",
                                  error=" ".join(f"{type(e).__name__}: {e}".split()),
                                  metrics={})
                records[task.id] = record
                ran.append(task.id)
                bar.update(record)
        except KeyboardInterrupt:
            interrupted = True
            bar.finish()
            print("sweep: interrupted: cancelling the runs and stopping the workers",
                  file=sys.stderr)
            client.cancel(list(futures), force=True)
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
            timings["execute_s"] = time.perf_counter() - t1
            t2 = time.perf_counter()
            client.close()
            if cluster is not None:
                cluster.close()
                for stale in runs_dir.glob(".tmp-*"):
                    shutil.rmtree(stale, ignore_errors=True)
            timings["cluster_close_s"] = time.perf_counter() - t2
    for run, text in zip(runs, texts):  # complete on disk, result not received
        if run.id not in records:
            record = done_record(runs_dir, run, text, statuses=None)
            if record is not None:
                records[run.id] = record
    ordered = [records[r.id] for r in runs if r.id in records]
    t3 = time.perf_counter()
    write_report(out_dir, sweep, runs, ordered, interrupted=interrupted)
    timings["report_s"] = time.perf_counter() - t3
    timings["total_s"] = time.perf_counter() - t_start
    return SweepOutcome(out_dir=out_dir, records=ordered, ran=ran, skipped=skipped,
                        interrupted=interrupted, timings=timings)
