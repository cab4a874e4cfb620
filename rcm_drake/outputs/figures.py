"""Signals of one closed-loop run -> the paper's figures as PNG files.

Mirrors the paper's simulation figures: the port (RCM) force converging, the gamma
estimate against eta with the case, the tip position and velocity errors, and the paths
of the tip, end-effector, RCM point and trocar. Every plotted quantity comes from
:mod:`rcm_drake.analysis.metrics`, so a figure and the metrics never disagree on a definition.

Figures are built on ``matplotlib.figure.Figure`` with the Agg canvas, never pyplot: no
display is needed, the process-wide backend is left alone, and nothing accumulates in
pyplot's figure registry. The ``figure_*`` functions return the Figure (tests read its
line data back); ``write_figures`` and ``write_comparison`` save PNGs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rcm_drake.analysis import metrics as M

__all__ = [
    "FIGURES",
    "figure_port_force",
    "figure_gamma_eta",
    "figure_tip_errors",
    "figure_rcm_error",
    "figure_paths_3d",
    "figure_comparison",
    "write_figures",
    "write_comparison",
]

_AXIS_COLOURS = ("tab:red", "tab:green", "tab:blue")
_DPI = 120


def _new_figure(nrows=1, figsize=(8.0, 4.5), sharex=True, title=""):
    fig = Figure(figsize=figsize, dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=sharex, squeeze=False)[:, 0]
    if title:
        fig.suptitle(title)
    return fig, list(axes)


def _t(sig):
    return np.asarray(sig["t"], dtype=float).ravel()


def _span_limits(t, a, b):
    """Time extent of the sample range [a, b): up to the next sample if there is one."""
    return t[a], t[b] if b < t.size else t[-1]


def _shade(ax, t, mask, colour, label, gid):
    """Shade the time intervals where ``mask`` holds; returns the spans drawn."""
    spans = []
    for i, (a, b) in enumerate(M.true_segments(mask)):
        lo, hi = _span_limits(t, a, b)
        spans.append(ax.axvspan(lo, hi, color=colour, alpha=0.2, lw=0,
                                label=label if i == 0 else "_nolegend_", gid=gid))
    return spans


def _shade_contact(axes, sig):
    if "f_tip_W" not in sig:
        return
    mask = M.contact_mask(sig)
    for ax in axes:
        _shade(ax, _t(sig), mask, "tab:orange", "tip contact", "contact")


def figure_port_force(signals: Mapping, title: str = "") -> Figure:
    """|f_port| and its world components against time, the estimate f_rcm_hat dashed."""
    sig = M.as_signal_dict(signals, ("t", "f_port_W", "f_rcm_hat_W"))
    t = _t(sig)
    f = np.asarray(sig["f_port_W"], dtype=float)
    f_hat = np.asarray(sig["f_rcm_hat_W"], dtype=float)
    fig, (ax_mag, ax_xyz) = _new_figure(2, (8.0, 6.0), title=title or "Force at the port")
    ax_mag.plot(t, M.port_force_N(sig), color="k", label="|f_port| (true)")
    ax_mag.plot(t, M.rcm_force_estimate_N(sig), color="k", ls="--", label="|f_rcm_hat| (estimate)")
    ax_mag.set_ylabel("force magnitude [N]")
    for i, (c, name) in enumerate(zip(_AXIS_COLOURS, "xyz")):
        ax_xyz.plot(t, f[:, i], color=c, label=f"f_port {name}")
        ax_xyz.plot(t, f_hat[:, i], color=c, ls="--", label=f"f_rcm_hat {name}")
    ax_xyz.set_ylabel("force, world [N]")
    ax_xyz.set_xlabel("time [s]")
    _shade_contact((ax_mag, ax_xyz), sig)
    for ax in (ax_mag, ax_xyz):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small", ncol=2)
    return fig


def _robust_limits(*arrays, lo=1.0, hi=99.0, pad=0.1):
    """y-limits covering the 1..99th percentile of the arrays (a spike of gamma_hat near
    a zero lateral force must not flatten the rest), or None if nothing is finite."""
    v = np.concatenate([np.asarray(a, dtype=float).ravel() for a in arrays])
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    a, b = np.percentile(v, [lo, hi])
    span = b - a if b > a else max(abs(a), 1.0)
    return a - pad * span, b + pad * span


#: Below this lateral force (N) gamma_hat carries no information (the
#: estimator's default ``min_lateral_force_N``); it is not drawn there.
GAMMA_MIN_LATERAL_FORCE_N = 0.05


def figure_gamma_eta(signals: Mapping, title: str = "",
                     min_lateral_force: float = GAMMA_MIN_LATERAL_FORCE_N) -> Figure:
    """gamma_hat and eta against time; intervals with case == 2 shaded.
    Where the signals carry ``lateral_force`` below ``min_lateral_force``,
    gamma_hat is undefined and left out (a gap)."""
    sig = M.as_signal_dict(signals, ("t", "gamma_hat", "eta", "case"))
    t = _t(sig)
    gamma = np.asarray(sig["gamma_hat"], dtype=float).ravel().copy()
    label = "gamma_hat"
    if "lateral_force" in signals:
        weak = np.asarray(signals["lateral_force"], dtype=float).ravel() < min_lateral_force
        gamma[weak] = np.nan
        label = f"gamma_hat (lateral force >= {min_lateral_force:g} N)"
    eta = np.asarray(sig["eta"], dtype=float).ravel()
    fig, (ax,) = _new_figure(1, title=title or "Force-location estimate and RCM parameter")
    ax.plot(t, gamma, color="tab:purple", label=label)
    ax.plot(t, eta, color="k", label="eta")
    _shade(ax, t, np.asarray(sig["case"]).ravel() == 2, "tab:cyan", "case 2", "case2")
    lim = _robust_limits(gamma, eta)
    if lim is not None:
        eta_ok = eta[np.isfinite(eta)]
        if eta_ok.size:  # eta always fully in view
            lim = (min(lim[0], eta_ok.min()), max(lim[1], eta_ok.max()))
        ax.set_ylim(*lim)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position along the shaft [-]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize="small")
    return fig


def figure_tip_errors(signals: Mapping, title: str = "") -> Figure:
    """Tip position error (mm) and velocity error (mm/s) against time."""
    sig = M.as_signal_dict(signals, ("t", "x_ins_W", "x_ins_desired_W", "v_ins_W",
                                     "v_ins_desired_W"))
    t = _t(sig)
    fig, (ax_p, ax_v) = _new_figure(2, (8.0, 6.0), title=title or "Instrument tip errors")
    for ax, name in ((ax_p, "tip_error_mm"), (ax_v, "tip_velocity_error_mm_s")):
        ax.plot(t, M.time_series(sig, name), color="tab:blue", label=name)
        ax.set_ylabel(M.TIME_SERIES[name][2])
        ax.grid(True, alpha=0.3)
    ax_v.set_xlabel("time [s]")
    _shade_contact((ax_p, ax_v), sig)
    return fig


def figure_rcm_error(signals: Mapping, title: str = "") -> Figure:
    """RCM error (trocar centre to shaft axis, mm) against time; the distance to the
    controller's RCM point x_rcm (which also counts the slip along the shaft) dashed."""
    sig = M.as_signal_dict(signals, ("t", "x_trocar_W", "x_ee_W", "x_ins_W", "eta"))
    t = _t(sig)
    fig, (ax,) = _new_figure(1, title=title or "RCM error")
    ax.plot(t, M.time_series(sig, "rcm_error_mm"), color="tab:red",
            label="trocar to shaft axis")
    ax.plot(t, M.time_series(sig, "rcm_point_offset_mm"), color="tab:gray", ls="--",
            label="trocar to x_rcm")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("RCM error [mm]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize="small")
    _shade_contact((ax,), sig)
    return fig


def figure_paths_3d(signals: Mapping, title: str = "") -> Figure:
    """3-D paths (mm, world) of the tip, end-effector, RCM point and trocar centre, the
    start marked with a circle and the shaft drawn at the start and the end."""
    sig = M.as_signal_dict(signals, ("x_trocar_W", "x_ee_W", "x_ins_W", "eta"))
    paths = {
        "tip (x_ins)": (1e3 * np.asarray(sig["x_ins_W"], dtype=float), "tab:blue"),
        "end-effector (x_ee)": (1e3 * np.asarray(sig["x_ee_W"], dtype=float), "tab:green"),
        "RCM (x_rcm)": (1e3 * M.rcm_point(sig), "tab:red"),
        "trocar": (1e3 * np.asarray(sig["x_trocar_W"], dtype=float), "k"),
    }
    fig = Figure(figsize=(7.0, 7.0), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    fig.suptitle(title or "Paths")
    for name, (p, c) in paths.items():
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=c, label=name)
        ax.scatter(p[:1, 0], p[:1, 1], p[:1, 2], color=c, marker="o", s=30)
    ee, ins = paths["end-effector (x_ee)"][0], paths["tip (x_ins)"][0]
    for i, ls in ((0, ":"), (-1, "-")):
        ax.plot(*np.stack([ee[i], ins[i]]).T, color="0.6", ls=ls, lw=1.0,
                label="shaft at start" if i == 0 else "shaft at end")
    ax.scatter([], [], [], color="0.3", marker="o", label="start")
    allp = np.concatenate([p for p, _ in paths.values()])
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    if allp.size:
        centre = 0.5 * (allp.min(axis=0) + allp.max(axis=0))
        half = max(0.5 * float(np.max(allp.max(axis=0) - allp.min(axis=0))), 1.0)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.legend(loc="upper left", fontsize="small")
    return fig


#: file stem -> figure function of (signals, title)
FIGURES = {
    "port_force": figure_port_force,
    "gamma_eta": figure_gamma_eta,
    "tip_errors": figure_tip_errors,
    "rcm_error": figure_rcm_error,
    "paths_3d": figure_paths_3d,
}


def write_figures(signals: Mapping, out_dir: Path, title: str = "") -> list[Path]:
    """Write every figure of :data:`FIGURES` as ``<out_dir>/<name>.png``; returns the paths.
    ``title`` (e.g. the scenario name) is prefixed to each figure's own title."""
    sig = M.as_signal_dict(signals)  # load an NpzFile once for all figures
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    with np.errstate(invalid="ignore", divide="ignore"):
        for name, make in FIGURES.items():
            fig = make(sig)
            if title:
                fig.suptitle(f"{title}: {fig.get_suptitle()}")
            path = out_dir / f"{name}.png"
            fig.savefig(path)
            written.append(path)
    return written


def figure_comparison(runs: Mapping[str, Mapping], quantity: str = "rcm_error_mm",
                      title: str = "") -> Figure:
    """Overlay several runs: ``quantity`` (a key of :data:`metrics.TIME_SERIES`) on top and
    the port force below (or the RCM error below when ``quantity`` is the port force)."""
    if not runs:
        raise ValueError("no runs to compare")
    second = "rcm_error_mm" if quantity == "port_force_N" else "port_force_N"
    quantities = (quantity, second)
    for q in quantities:
        if q not in M.TIME_SERIES:
            raise KeyError(f"unknown quantity {q!r}; known: {sorted(M.TIME_SERIES)}")
    fig, axes = _new_figure(2, (8.0, 6.0), title=title or "Comparison")
    with np.errstate(invalid="ignore", divide="ignore"):
        for name, signals in runs.items():
            sig = M.as_signal_dict(signals)
            for ax, q in zip(axes, quantities):
                ax.plot(_t(sig), M.time_series(sig, q), label=name)
    for ax, q in zip(axes, quantities):
        ax.set_ylabel(M.TIME_SERIES[q][2])
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    axes[-1].set_xlabel("time [s]")
    return fig


def write_comparison(runs: Mapping[str, Mapping], out_path, quantity: str = "rcm_error_mm",
                     title: str = "") -> Path:
    """Save :func:`figure_comparison` (e.g. ``compare_rcm_error.png``); returns the path."""
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    figure_comparison(runs, quantity, title).savefig(out_path)
    return out_path
