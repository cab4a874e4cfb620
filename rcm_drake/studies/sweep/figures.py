"""A sweep's figures and report: one PNG per shown metric beside results.csv
(lines for one varied key, heatmaps for two, small multiples of heatmaps for more,
a histogram for seeds only, scatter plots against random keys), and
:func:`write_report`, which writes results.csv, the figures, summary.md and the
report page index.html (:func:`rcm_drake.outputs.report.write_sweep_report`).

Figures use ``matplotlib.figure.Figure`` on the Agg canvas, never pyplot.
"""
import itertools
import math
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure

from rcm_drake.outputs import report
from rcm_drake.studies.sweep.results import (
    fmt,
    group_stats,
    replicates,
    value_of,
    write_results_csv,
    write_summary,
)
from rcm_drake.studies.sweep.spec import short

__all__ = ["write_figures", "write_report"]

_DPI = 110
_MAX_PANELS = 16


def _label(key: str) -> str:
    return key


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
    ax.plot(x[order], med[order], "o-", label="median" if replicates(sweep) > 1 else metric)
    if replicates(sweep) > 1:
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
                ax.text(ix, iy, fmt(s["median"]) + (f"\n{mark}" if mark else ""),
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
        fig.colorbar(image, ax=axes, label=metric + (" (median)" if replicates(sweep) > 1
                                                     else ""), shrink=0.8)
    return fig


def _scatter_figure(sweep, records, metric):
    keys = sweep.random_keys
    fig, axes = _new_figure(1, len(keys), figsize=(4.4 * len(keys), 3.6))
    colour = {"ok": "tab:blue", "unstable": "tab:red", "failed": "black"}
    for ax, key in zip(axes[0], keys):
        for status, c in colour.items():
            pts = [(r["params"][key], value_of(r, metric)) for r in records if r["status"] == status]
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
    values = np.array([value_of(r, metric) for r in records])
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
    """results.csv, the figures (DIR/<metric>.png) and summary.md; then the sweep's
    report page index.html (rcm_drake.outputs.report)."""
    out_dir = Path(out_dir)
    write_results_csv(out_dir / "results.csv", sweep, records)
    figures = write_figures(out_dir, sweep, runs, records) if records else []
    write_summary(out_dir / "summary.md", sweep, runs, records, figures, interrupted)
    report.write_sweep_report(out_dir)
