"""A sweep's results as tables: each run's metrics flattened into one row
(:func:`flatten_metrics`), results.csv (one row per run) and summary.md (a table per
combination of the varied values, median and 5-95 % band over replicates, the
stability boundary, the runs not ok).

Replicates are the runs that differ only by seed or random sample; their
statistics use the runs that completed (``ok`` or ``unstable``) with a finite
value.
"""
import csv
import itertools
import json
import math
from pathlib import Path

import numpy as np

from rcm_drake.studies.sweep.spec import short

__all__ = ["WALL_TIME_FIELDS", "flatten_metrics", "write_results_csv", "value_of", "group_stats",
           "fmt", "replicates", "boundary_rows", "write_summary"]

#: Fields that measure the machine, not the run: left out when comparing runs.
#: The columns that are wall-clock measurements (they differ between two runs of the
#: same sweep): the run's wall time and the controller's per-tick cost.
WALL_TIME_FIELDS = ("wall_s", "real_time_factor", "run_wall_s") + tuple(
    f"control_tick_us.{k}" for k in ("p50", "p99", "max", "mean", "over_budget"))


def flatten_metrics(metrics: dict, prefix: str = "") -> dict:
    """Nested metrics -> ``{"rcm_error_mm.steady_max": x, ...}``: numbers, booleans
    and strings; lists become counts (``events`` -> ``n_events``) except
    ``non_finite_signals`` (joined with ';'); None stays None."""
    out = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten_metrics(value, name + "."))
        elif value is None and key == "contact":  # no tip contact in the run
            continue
        elif isinstance(value, list):
            if key == "non_finite_signals":
                out[name] = ";".join(value)
            elif key == "events":
                out[f"{prefix}n_events"] = len(value)
        else:
            out[name] = value
    return out


def write_results_csv(path: Path, sweep, records: list) -> list[str]:
    """One row per run: id, each varied key, status, error, the metrics (the sweep's
    listed metrics first), run_wall_s. Lists are written as JSON. Returns the columns."""
    metric_names = set()
    for r in records:
        metric_names.update(r.get("metrics", {}))
    shown = [m for m in sweep.spec.metrics if m in metric_names]
    columns = (["id"] + sweep.varied_keys + ["status", "error"] + shown
               + sorted(metric_names - set(shown)) + ["run_wall_s"])

    def cell(v):
        if v is None:
            return ""
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (list, dict)):
            return json.dumps(v)
        if isinstance(v, float):
            return repr(v)
        return v

    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for r in records:
            values = dict(r.get("metrics", {}))
            values.update(r["params"])
            values.update(id=r["id"], status=r["status"], error=r.get("error", ""),
                          run_wall_s=r.get("run_wall_s"))
            writer.writerow([cell(values.get(c)) for c in columns])
    return columns


def value_of(record, metric):
    """A record's value of ``metric`` as a float; NaN if the run failed or the value
    is not a number."""
    v = record.get("metrics", {}).get(metric)
    if record["status"] == "failed" or not isinstance(v, (int, float)) or isinstance(v, bool):
        return math.nan
    return float(v)


def group_stats(sweep, runs, records, metric: str) -> dict:
    """coords -> {n, ok, unstable, failed, median, p5, p95} of ``metric`` over the
    replicates of each combination of the axes' values."""
    by_id = {r["id"]: r for r in records}
    groups = {}
    for run in runs:
        groups.setdefault(run.coords, []).append(by_id.get(run.id))
    out = {}
    for coords, recs in groups.items():
        done = [r for r in recs if r is not None]
        values = np.array([value_of(r, metric) for r in done])
        finite = values[np.isfinite(values)]
        stats = dict(n=len(done), expected=len(recs),
                     ok=sum(r["status"] == "ok" for r in done),
                     unstable=sum(r["status"] == "unstable" for r in done),
                     failed=sum(r["status"] == "failed" for r in done))
        if finite.size:
            stats.update(median=float(np.median(finite)), p5=float(np.percentile(finite, 5)),
                         p95=float(np.percentile(finite, 95)), n_values=int(finite.size))
        else:
            stats.update(median=math.nan, p5=math.nan, p95=math.nan, n_values=0)
        out[coords] = stats
    return out


def fmt(x) -> str:
    """A value in a table: 3 significant digits; "-" for None or non-finite."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.3g}"


def replicates(sweep) -> int:
    """Runs per combination of the axes' values: random samples x seeds."""
    return max(1, sweep.spec.random.n) * max(1, len(sweep.spec.seeds))


def _status_text(s) -> str:
    parts = [f"{s[k]} {k}" for k in ("unstable", "failed") if s[k]]
    if s["n"] < s["expected"]:
        parts.append(f"{s['expected'] - s['n']} not run")
    return ", ".join(parts) or "ok"


def boundary_rows(sweep, runs, records) -> list[dict]:
    """For a grid whose first key is numeric: per combination of the other axes,
    the largest first-key value below which every run is ok, the first one that
    is not, and the bound's value (x = limit / (factor y)) if the sweep has one."""
    if not sweep.axes or not sweep.axes[0].numeric:
        return []
    stats = group_stats(sweep, runs, records, sweep.spec.metrics[0])
    x_axis, rest = sweep.axes[0], sweep.axes[1:]
    order = np.argsort(x_axis.values)
    rows = []
    for other in itertools.product(*(range(len(a.values)) for a in rest)):
        last_ok, first_bad = None, None
        for i in order:
            s = stats[(int(i),) + other]
            if s["n"] == s["expected"] and s["ok"] == s["n"]:
                last_ok = x_axis.values[i]
            else:
                first_bad = x_axis.values[i]
                break
        row = dict(other={a.name: a.labels[j] for a, j in zip(rest, other)},
                   last_ok=last_ok, first_not_ok=first_bad)
        b = sweep.spec.bound
        if b.factor and rest:
            row["bound"] = b.limit / (b.factor * rest[0].values[other[0]])
        rows.append(row)
    return rows


def write_summary(path: Path, sweep, runs, records, figures: list[str],
                  interrupted: bool = False) -> None:
    """summary.md: what was run, how instability is detected, per combination of the
    axes' values the status and the metrics (median [5 %, 95 %] over replicates),
    the stability boundary when there is one, and the figures."""
    spec = sweep.spec
    n_rep = replicates(sweep)
    counts = {s: sum(r["status"] == s for r in records) for s in ("ok", "unstable", "failed")}
    u = spec.unstable
    lines = [f"# Sweep {spec.title or sweep.path.stem}", "",
             f"Base scenario `{sweep.scenario_path.name}`; for every run: "
             + (", ".join(f"`{k}={short(v)}`" for k, v in sweep.set.items()) or "nothing else") + ".",
             "",
             f"{len(runs)} runs: " + " x ".join(
                 [f"{len(a.values)} {a.name}" for a in sweep.axes]
                 + ([f"{spec.random.n} random samples of {', '.join(sweep.random_keys)}"]
                    if spec.random.n else [])
                 + ([f"{len(spec.seeds)} seeds (sensor.seed)"] if spec.seeds else [])) + ". "
             f"Results: {len(records)} (ok {counts['ok']}, unstable {counts['unstable']}, "
             f"failed {counts['failed']})"
             + (f", {len(runs) - len(records)} not run (interrupted)" if interrupted else "")
             + ". One row per run in `results.csv`.", "",
             f"A run is `unstable` when a signal the loop computes is non-finite, a robot "
             f"joint moves faster than {u.joint_speed_factor:g} x its velocity limit (the IK "
             f"never commands more), the peak RCM error exceeds {u.rcm_error_mm:g} mm or the "
             f"peak port force {u.port_force_N:g} N; `failed` when it raised.", ""]
    metrics = spec.metrics
    all_stats = {m: group_stats(sweep, runs, records, m) for m in metrics}
    head = [a.name for a in sweep.axes] + ["runs", "status"]
    if n_rep > 1:
        head += [f"{m} median [5 %, 95 %]" for m in metrics]
    else:
        head += metrics
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for coords in itertools.product(*(range(len(a.values)) for a in sweep.axes)):
        s0 = all_stats[metrics[0]][coords]
        cells = [a.labels[i] for a, i in zip(sweep.axes, coords)]
        cells += [str(s0["n"]), _status_text(s0)]
        for m in metrics:
            s = all_stats[m][coords]
            cells.append(f"{fmt(s['median'])} [{fmt(s['p5'])}, {fmt(s['p95'])}]"
                         if n_rep > 1 else fmt(s["median"]))
        lines.append("| " + " | ".join(cells) + " |")
    rows = boundary_rows(sweep, runs, records) if counts["unstable"] or counts["failed"] else []
    if rows:
        x = sweep.axes[0].name
        b = spec.bound
        lines += ["", f"## Stability boundary along {x}", "",
                  f"Largest {x} up to which every run is ok, and the first that is not"
                  + (f"; beside it the bound {b.label or 'x y factor = limit'} "
                     f"({x} = {b.limit:g} / ({b.factor:g} {sweep.axes[1].name}))"
                     if b.factor else "") + ".", ""]
        others = list(rows[0]["other"])
        head = others + [f"last ok {x}", f"first not ok {x}"] + (["bound"] if b.factor else [])
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for row in rows:
            cells = list(row["other"].values()) + [fmt(row["last_ok"]),
                                                   fmt(row["first_not_ok"])]
            if b.factor:
                cells.append(fmt(row["bound"]))
            lines.append("| " + " | ".join(cells) + " |")
    failed = [r for r in records if r["status"] != "ok"]
    if failed:
        lines += ["", "## Runs not ok", "", "| id | status | reason |", "|---|---|---|"]
        for r in failed[:50]:
            lines.append(f"| `{r['id']}` | {r['status']} | {r.get('error', '')} |")
        if len(failed) > 50:
            lines.append(f"| ... | | {len(failed) - 50} more in results.csv |")
    if figures:
        lines += ["", "## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in figures]
    path.write_text("\n".join(lines) + "\n")
