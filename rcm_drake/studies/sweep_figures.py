"""A sweep's results as files: results.csv (one row per run), summary.md (a table
per combination of the varied values, median and 5-95 % band over replicates)
and one PNG per shown metric beside them (lines for one varied key, heatmaps for two, small multiples of
heatmaps for more, scatter plots against random keys).

Replicates are the runs that differ only by seed or random sample; their
statistics use the runs that completed (``ok`` or ``unstable``) with a finite
value. Figures use ``matplotlib.figure.Figure`` on the Agg canvas, never pyplot.
"""
from __future__ import annotations

import csv
import importlib.util
import itertools
import math
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure

from rcm_drake.outputs import report

__all__ = ["write_results_csv", "group_stats", "write_summary", "write_figures", "write_report"]

_DPI = 110
_MAX_PANELS = 16


def _label(key: str) -> str:
    return key


def short(v) -> str:
    """A value as a compact label (lists of numbers without spaces)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(short(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ",".join(f"{k}:{short(x)}" for k, x in v.items()) + "}"
    return str(v)


def write_results_csv(path: Path, sweep, records: list) -> list[str]:
    """One row per run: id, each varied key, status, error, the metrics (the sweep's
    listed metrics first), run_wall_s. Lists are written as JSON. Returns the columns."""
    import json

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


def _value(record, metric):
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
        values = np.array([_value(r, metric) for r in done])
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


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.3g}"


def _replicates(sweep) -> int:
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
    n_rep = _replicates(sweep)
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
            cells.append(f"{_fmt(s['median'])} [{_fmt(s['p5'])}, {_fmt(s['p95'])}]"
                         if n_rep > 1 else _fmt(s["median"]))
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
            cells = list(row["other"].values()) + [_fmt(row["last_ok"]),
                                                   _fmt(row["first_not_ok"])]
            if b.factor:
                cells.append(_fmt(row["bound"]))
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


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------
def _new_figure(nrows=1, ncols=1, figsize=(6.4, 4.2)):
    fig = Figure(figsize=figsize, dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, squeeze=False)


def _log_scale(values) -> bool:
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    return v.size > 1 and np.all(v > 0) and v.max() / v.min() > 20


def _line_figure(sweep, stats, metric):
    axis = sweep.axes[0]
    fig, ax = _new_figure()
    ax = ax[0, 0]
    x = np.array(axis.values, dtype=float) if axis.numeric else np.arange(len(axis.values))
    order = np.argsort(x)
    med = np.array([stats[(i,)]["median"] for i in range(len(x))])
    lo = np.array([stats[(i,)]["p5"] for i in range(len(x))])
    hi = np.array([stats[(i,)]["p95"] for i in range(len(x))])
    ax.plot(x[order], med[order], "o-", label="median" if _replicates(sweep) > 1 else metric)
    if _replicates(sweep) > 1:
        ax.fill_between(x[order], lo[order], hi[order], alpha=0.25, label="5-95 %")
    bad = [i for i in range(len(x)) if stats[(i,)]["unstable"] or stats[(i,)]["failed"]]
    if bad:
        ax.plot(x[bad], med[bad], "rx", ms=10, mew=2, label="unstable or failed")
    if axis.numeric and _log_scale(x):
        ax.set_xscale("log")
    if not axis.numeric:
        ax.set_xticks(x, axis.labels, rotation=20)
    ax.set_xlabel(_label(axis.name))
    ax.set_ylabel(metric)
    ax.grid(True, alpha=0.3)
    ax.legend()
    return fig


def _fractional_index(values, x) -> float:
    """Where x falls among the sorted cell values, in cell units (log spacing for
    positive values), clipped to the grid's outer edges."""
    v = np.asarray(values, dtype=float)
    n = len(v)
    if n == 1:
        return 0.0
    if np.all(v > 0) and x > 0:
        v, x = np.log(v), math.log(x)
    if x <= v[0]:
        f = (x - v[0]) / (v[1] - v[0])
    elif x >= v[-1]:
        f = n - 1 + (x - v[-1]) / (v[-1] - v[-2])
    else:
        f = float(np.interp(x, v, np.arange(n)))
    return float(min(max(f, -0.5), n - 0.5))


def _panel_title(axis, i) -> str:
    if axis.kind == "zip":
        return textwrap.fill(", ".join(f"{k}={short(v)}" for k, v in zip(axis.keys,
                                                                        axis.values[i])), 56)
    return f"{axis.name}={axis.labels[i]}"


def _heatmap_figure(sweep, stats, metric):
    xa, ya, rest = sweep.axes[0], sweep.axes[1], sweep.axes[2:]
    combos = list(itertools.product(*(range(len(a.values)) for a in rest)))[:_MAX_PANELS]
    # one column per value of the last (fastest) axis (at most 3; 4 as 2 x 2)
    n_last = len(rest[-1].values) if rest else 1
    ncols = 2 if n_last == 4 else min(n_last, 3)
    nrows = math.ceil(len(combos) / ncols)
    fig, axes = _new_figure(nrows, ncols, figsize=(min(4.6 * ncols, 16), 3.8 * nrows + 0.4))
    all_values = [s["median"] for s in stats.values()]
    finite = [v for v in all_values if np.isfinite(v)]
    norm = (LogNorm(min(finite), max(finite)) if _log_scale(finite)
            else Normalize(min(finite, default=0), max(finite, default=1)))
    xo = np.argsort(xa.values) if xa.numeric else np.arange(len(xa.values))
    yo = np.argsort(ya.values) if ya.numeric else np.arange(len(ya.values))
    image = None
    for k, other in enumerate(combos):
        ax = axes[k // ncols, k % ncols]
        grid = np.full((len(yo), len(xo)), np.nan)
        for iy, j in enumerate(yo):
            for ix, i in enumerate(xo):
                s = stats[(int(i), int(j)) + other]
                grid[iy, ix] = s["median"]
                mark = "U" if s["unstable"] else ("F" if s["failed"] else "")
                dark = np.isfinite(s["median"]) and norm(s["median"]) < 0.45
                ax.text(ix, iy, _fmt(s["median"]) + (f"\n{mark}" if mark else ""),
                        ha="center", va="center", fontsize=7 if len(xo) <= 6 else 6,
                        color="red" if mark else ("white" if dark else "black"))
        image = ax.imshow(grid, origin="lower", aspect="auto", norm=norm, cmap="viridis")
        ax.set_xticks(range(len(xo)), [xa.labels[i] for i in xo], rotation=30, fontsize=8)
        ax.set_yticks(range(len(yo)), [ya.labels[j] for j in yo], fontsize=8)
        ax.set_xlabel(_label(xa.name))
        ax.set_ylabel(_label(ya.name))
        if rest:
            ax.set_title("\n".join(_panel_title(a, i) for a, i in zip(rest, other)),
                         fontsize=8)
        b = sweep.spec.bound
        if b.factor:
            xs = [xa.values[i] for i in xo]
            pts = [(_fractional_index(xs, b.limit / (b.factor * ya.values[j])), iy)
                   for iy, j in enumerate(yo)]
            px, py = [], []
            for xf, iy in pts:
                px += [xf, xf]
                py += [iy - 0.5, iy + 0.5]
            ax.plot(px, py, "w--", lw=2)
    for k in range(len(combos), nrows * ncols):
        axes[k // ncols, k % ncols].set_visible(False)
    if image is not None:
        fig.colorbar(image, ax=axes, label=metric + (" (median)" if _replicates(sweep) > 1
                                                     else ""), shrink=0.8)
    return fig


def _scatter_figure(sweep, records, metric):
    keys = sweep.random_keys
    fig, axes = _new_figure(1, len(keys), figsize=(4.4 * len(keys), 3.6))
    colour = {"ok": "tab:blue", "unstable": "tab:red", "failed": "black"}
    for ax, key in zip(axes[0], keys):
        for status, c in colour.items():
            pts = [(r["params"][key], _value(r, metric)) for r in records if r["status"] == status]
            if pts:
                ax.plot(*zip(*pts), "o", color=c, ms=4, label=status)
        ax.set_xlabel(key)
        ax.set_ylabel(metric)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    return fig


def _seed_figure(sweep, records, metric):
    fig, ax = _new_figure()
    ax = ax[0, 0]
    values = np.array([_value(r, metric) for r in records])
    values = values[np.isfinite(values)]
    ax.hist(values, bins=max(5, min(30, values.size // 2)))
    if values.size:
        for q, ls in ((50, "-"), (5, "--"), (95, "--")):
            ax.axvline(np.percentile(values, q), color="k", ls=ls)
    ax.set_xlabel(metric)
    ax.set_ylabel("runs")
    ax.set_title("median (solid), 5 % and 95 % (dashed)", fontsize=9)
    return fig


def write_figures(fig_dir: Path, sweep, runs, records) -> list[str]:
    """One PNG per listed metric; returns their paths relative to the sweep folder."""
    fig_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for metric in sweep.spec.metrics:
        stats = group_stats(sweep, runs, records, metric)
        if not any(s["n_values"] for s in stats.values()):
            continue
        name = metric.replace(".", "_")
        if len(sweep.axes) >= 2:
            fig = _heatmap_figure(sweep, stats, metric)
        elif len(sweep.axes) == 1:
            fig = _line_figure(sweep, stats, metric)
        elif not sweep.random_keys:
            fig = _seed_figure(sweep, records, metric)
        else:
            fig = None
        if fig is not None:
            title = sweep.spec.title or sweep.path.stem
            if len(sweep.axes) >= 2 and sweep.spec.bound.factor:
                title += f"\nwhite dashes: {sweep.spec.bound.label or 'bound'}; U: unstable"
            fig.suptitle(title, fontsize=10)
            fig.savefig(fig_dir / f"{name}.png")
            written.append(f"{name}.png")
        if sweep.random_keys:
            fig = _scatter_figure(sweep, records, metric)
            fig.savefig(fig_dir / f"{name}_vs_random.png")
            written.append(f"{name}_vs_random.png")
    return written


def write_report(out_dir: Path, sweep, runs, records, interrupted: bool = False) -> None:
    """results.csv, the figures (DIR/<metric>.png) and summary.md; then the run report page of
    rcm_drake.outputs.report (index.html) where that module exists."""
    out_dir = Path(out_dir)
    write_results_csv(out_dir / "results.csv", sweep, records)
    figures = write_figures(out_dir, sweep, runs, records) if records else []
    write_summary(out_dir / "summary.md", sweep, runs, records, figures, interrupted)
    if importlib.util.find_spec("rcm_drake.outputs.report") is not None:
        if hasattr(report, "write_sweep_report"):
            report.write_sweep_report(out_dir)
