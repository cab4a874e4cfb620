"""Signals of one closed-loop run -> metrics (plain, JSON-serialisable numbers).

Input: a mapping of numpy arrays (a dict, or what ``np.load("signals.npz")`` gives) with
N samples: ``t`` (N); ``x_trocar_W``, ``x_ee_W``, ``x_ins_W``, ``x_ins_desired_W``,
``v_ins_W``, ``v_ins_desired_W`` (N x 3, m and m/s, world); ``f_port_W`` (N x 3, the true
force on the shaft at the port), ``f_tip_W`` (N x 3, the true scripted tip force, zero
when none); ``f_rcm_hat_W``, ``f_ins_hat_W`` (N x 3, the controller's estimates);
``gamma_hat``, ``eta``, ``case`` (N); ``q``, ``q_cmd`` (N x 7); ``events`` optional.

Conventions (docs/conventions.md): the shaft axis ``n`` points from ``x_ee`` to
``x_ins``; the controller's RCM point is ``x_rcm = x_ee + eta (x_ins - x_ee)``;
``P = I - n n^T`` projects onto the plane normal to the shaft.

The per-sample quantities (RCM error, force-estimate errors, ...) are computed by the
vectorised helpers below, which :mod:`rcm_drake.outputs.figures` reuses, so that each quantity is
defined in exactly one place. :data:`TIME_SERIES` names the ones the figures plot.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

__all__ = [
    "REQUIRED_SIGNALS",
    "TIME_SERIES",
    "time_series",
    "as_signal_dict",
    "shaft_axis",
    "lateral",
    "rcm_point",
    "rcm_error_vector_m",
    "rcm_error_m",
    "rcm_point_offset_m",
    "port_force_N",
    "rcm_force_estimate_N",
    "tip_error_m",
    "tip_velocity_error_m_s",
    "f_rcm_estimate_error_N",
    "f_ins_estimate_error_N",
    "contact_mask",
    "true_segments",
    "steady_mask",
    "summary_stats",
    "principal_amplitude",
    "first_order_rcm_error",
    "lateral_port_force_N",
    "K_env_lateral",
    "K_env_relative_error",
    "comparison_metrics",
    "compute_metrics",
    "write_metrics",
    "tip_force_N",
    "contact_segments",
    "case_truth",
    "wrong_case_fraction",
    "case_changes",
    "contact_event_metrics",
    "contact_event_summary",
]

#: Signals compute_metrics needs (``events`` is optional and not used).
REQUIRED_SIGNALS = (
    "t",
    "x_trocar_W",
    "x_ee_W",
    "x_ins_W",
    "x_ins_desired_W",
    "v_ins_W",
    "v_ins_desired_W",
    "f_port_W",
    "f_tip_W",
    "f_rcm_hat_W",
    "f_ins_hat_W",
    "gamma_hat",
    "eta",
    "case",
    "q",
    "q_cmd",
)

#: A tip force counts as "in contact" above this magnitude (N).
CONTACT_THRESHOLD_N = 1e-9


# --------------------------------------------------------------------------------------
# Input handling
# --------------------------------------------------------------------------------------
def as_signal_dict(signals: Mapping, required=()) -> dict:
    """Load every entry of ``signals`` once into a plain dict of numpy arrays.

    An ``NpzFile`` decompresses an entry on every access, so this is done once up front.
    Entries that cannot be loaded (e.g. a pickled ``events`` object array opened with
    ``allow_pickle=False``) are skipped unless they are in ``required``. Raises
    ``KeyError`` naming every missing required signal.
    """
    missing = [k for k in required if k not in signals]
    if missing:
        raise KeyError(f"signals are missing {missing}; present: {sorted(signals)}")
    out = {}
    for key in signals:
        try:
            out[key] = np.asarray(signals[key])
        except ValueError:
            if key in required:
                raise
    return out


def _f(a) -> np.ndarray:
    return np.asarray(a, dtype=float)


# --------------------------------------------------------------------------------------
# Per-sample quantities (vectorised over the N samples)
# --------------------------------------------------------------------------------------
def shaft_axis(x_ee, x_ins) -> np.ndarray:
    """Unit shaft axis ``n = (x_ins - x_ee) / |x_ins - x_ee|`` per sample (N x 3)."""
    d = _f(x_ins) - _f(x_ee)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def lateral(v, n) -> np.ndarray:
    """``P v = v - (v . n) n``: the part of ``v`` normal to the unit axis ``n``, per
    sample (N x 3)."""
    v = _f(v)
    n = _f(n)
    return v - np.sum(v * n, axis=-1, keepdims=True) * n


def rcm_point(signals) -> np.ndarray:
    """The controller's RCM point ``x_rcm = x_ee + eta (x_ins - x_ee)`` (N x 3, m)."""
    x_ee = _f(signals["x_ee_W"])
    x_ins = _f(signals["x_ins_W"])
    eta = _f(signals["eta"]).reshape(-1, 1)
    return x_ee + eta * (x_ins - x_ee)


def rcm_error_vector_m(signals) -> np.ndarray:
    """Signed RCM error: the vector from the shaft-axis point nearest the trocar centre to
    the trocar centre, ``P (x_trocar - x_ee)`` (N x 3, m, world). It is normal to the
    shaft and does not depend on eta."""
    n = shaft_axis(signals["x_ee_W"], signals["x_ins_W"])
    return lateral(_f(signals["x_trocar_W"]) - _f(signals["x_ee_W"]), n)


def rcm_error_m(signals) -> np.ndarray:
    """RCM error: distance from the trocar centre to the shaft AXIS (the line through
    x_ee and x_ins), per sample (N, m)."""
    return np.linalg.norm(rcm_error_vector_m(signals), axis=-1)


def rcm_point_offset_m(signals) -> np.ndarray:
    """Distance from the trocar centre to the controller's RCM point ``x_rcm`` (N, m).
    Unlike :func:`rcm_error_m` it also counts the offset ALONG the shaft, i.e. how far
    eta is from the trocar's position on the shaft."""
    return np.linalg.norm(_f(signals["x_trocar_W"]) - rcm_point(signals), axis=-1)


def rcm_point_along_shaft_m(signals) -> np.ndarray:
    """The controller's RCM point's offset from the trocar centre ALONG the shaft,
    ``n . (x_rcm - x_trocar)`` with n from x_ee to x_ins (N, m, signed): eta's error as a
    length; zero when the controller's eta is at the trocar's place on the shaft."""
    n = shaft_axis(signals["x_ee_W"], signals["x_ins_W"])
    return np.einsum("ij,ij->i", rcm_point(signals) - _f(signals["x_trocar_W"]), n)


def port_force_N(signals) -> np.ndarray:
    """|f_port_W|, the true force on the shaft at the port (N, newtons)."""
    return np.linalg.norm(_f(signals["f_port_W"]), axis=-1)


def rcm_force_estimate_N(signals) -> np.ndarray:
    """|f_rcm_hat_W|, the controller's estimate of the port force (N, newtons)."""
    return np.linalg.norm(_f(signals["f_rcm_hat_W"]), axis=-1)


def tip_error_m(signals) -> np.ndarray:
    """|x_ins_W - x_ins_desired_W| (N, m)."""
    return np.linalg.norm(_f(signals["x_ins_W"]) - _f(signals["x_ins_desired_W"]), axis=-1)


def tip_velocity_error_m_s(signals) -> np.ndarray:
    """|v_ins_W - v_ins_desired_W| (N, m/s)."""
    return np.linalg.norm(_f(signals["v_ins_W"]) - _f(signals["v_ins_desired_W"]), axis=-1)


def _lateral_estimate_error(signals, hat_key, true_key) -> np.ndarray:
    n = shaft_axis(signals["x_ee_W"], signals["x_ins_W"])
    return np.linalg.norm(lateral(_f(signals[hat_key]) - _f(signals[true_key]), n), axis=-1)


def f_rcm_estimate_error_N(signals) -> np.ndarray:
    """``|P (f_rcm_hat_W - f_port_W)|`` per sample (N, newtons).

    Only the part normal to the shaft counts: a force along the shaft at the port cannot
    be told apart from one anywhere else on the shaft (it is unobservable from the F/T
    sensor's wrench), and the admittance law uses only the lateral part anyway."""
    return _lateral_estimate_error(signals, "f_rcm_hat_W", "f_port_W")


def f_ins_estimate_error_N(signals) -> np.ndarray:
    """``|P (f_ins_hat_W - f_tip_W)|`` per sample (N, newtons). Lateral part only, for
    the same reason as :func:`f_rcm_estimate_error_N`: the axial part is unobservable
    and is not used by the controller."""
    return _lateral_estimate_error(signals, "f_ins_hat_W", "f_tip_W")


def contact_mask(signals) -> np.ndarray:
    """True where a scripted tip force acts (|f_tip_W| > CONTACT_THRESHOLD_N)."""
    return np.linalg.norm(_f(signals["f_tip_W"]), axis=-1) > CONTACT_THRESHOLD_N


def true_segments(mask) -> list[tuple[int, int]]:
    """Maximal runs of True in a boolean array as half-open index ranges ``[start, stop)``."""
    m = np.asarray(mask, dtype=bool).ravel()
    if m.size == 0:
        return []
    edges = np.diff(np.concatenate(([0], m.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return [(int(a), int(b)) for a, b in zip(starts, stops)]


#: name -> (function of the signals, display scale, axis label). The figures plot these.
TIME_SERIES: dict[str, tuple[Callable, float, str]] = {
    "rcm_error_mm": (rcm_error_m, 1e3, "RCM error [mm]"),
    "rcm_point_offset_mm": (rcm_point_offset_m, 1e3, "|x_trocar - x_rcm| [mm]"),
    "port_force_N": (port_force_N, 1.0, "|f_port| [N]"),
    "tip_error_mm": (tip_error_m, 1e3, "tip position error [mm]"),
    "tip_velocity_error_mm_s": (tip_velocity_error_m_s, 1e3, "tip velocity error [mm/s]"),
    "f_rcm_estimate_error_N": (f_rcm_estimate_error_N, 1.0, "|P(f_rcm_hat - f_port)| [N]"),
    "f_ins_estimate_error_N": (f_ins_estimate_error_N, 1.0, "|P(f_ins_hat - f_tip)| [N]"),
}


def time_series(signals, name: str) -> np.ndarray:
    """The named per-sample quantity of :data:`TIME_SERIES` in its display unit."""
    try:
        fn, scale, _ = TIME_SERIES[name]
    except KeyError:
        raise KeyError(f"unknown quantity {name!r}; known: {sorted(TIME_SERIES)}") from None
    return scale * fn(signals)


def lateral_port_force_N(signals) -> np.ndarray:
    """``|P f_port_W|``: the true port force across the shaft (N, newtons)."""
    n = shaft_axis(signals["x_ee_W"], signals["x_ins_W"])
    return np.linalg.norm(lateral(signals["f_port_W"], n), axis=-1)


def K_env_lateral(signals) -> np.ndarray:
    """The TRUE wall stiffness across the shaft (N, N/m), from the logged ``K_env_W``
    (the wall's diagonal, world axes): the mean over the lateral plane,
    ``(tr K - n^T K n) / 2`` (= K for an isotropic wall)."""
    K = _f(signals["K_env_W"])
    n = shaft_axis(signals["x_ee_W"], signals["x_ins_W"])
    return 0.5 * (K.sum(axis=-1) - np.sum(K * n * n, axis=-1))


def K_env_relative_error(signals) -> np.ndarray:
    """``|K_env_hat - K_env| / K_env`` per sample (N): the observer's estimate against
    the true lateral stiffness (:func:`K_env_lateral`)."""
    K = K_env_lateral(signals)
    return np.abs(_f(signals["K_env_hat"]).ravel() - K) / K


def _K_env_metrics(sig, steady, within: float = 0.1, allowance_s: float = 5.0):
    """The stiffness estimate's figures, from the logged estimate and the logged truth:
    ``steady_max`` (the reported figure: the worst relative error over the whole steady
    window, leaving out ``allowance_s`` after each change of the true K_env; not one
    sample), ``changes`` (per change: its time and ``settle_s``, the time after it
    from which the error stays below ``within`` until the next change or the end;
    None if it never does), ``final`` (relative error at the end)."""
    t = _f(sig["t"]).ravel()
    err = K_env_relative_error(sig)
    K = K_env_lateral(sig)
    change_idx = np.flatnonzero(np.abs(np.diff(K)) > 1e-9 * np.abs(K[1:])) + 1
    keep = steady.copy()
    changes = []
    bounds = list(change_idx) + [t.size]
    for j, i in enumerate(change_idx):
        keep &= ~((t >= t[i]) & (t < t[i] + allowance_s))
        seg = slice(i, bounds[j + 1])
        bad = np.flatnonzero(err[seg] >= within)
        if bad.size == 0:
            settle = 0.0
        elif bad[-1] + 1 < err[seg].size:
            settle = float(t[seg][bad[-1] + 1] - t[i])
        else:
            settle = None
        changes.append({"at_s": float(t[i]), "settle_s": settle})
    return {
        "steady_max": float(np.max(err[keep])) if np.any(keep) else None,
        "final": float(err[-1]),
        "within": within,
        "changes": changes,
    }


def comparison_metrics(signals, steady_fraction: float = 0.5) -> dict:
    """The columns of the controllers' comparison (issue 10), computed from the signals
    only (the trocar's and the wall's ground truth, the robot's measured state), never
    from an observer's own belief: ``rcm_error_mm`` ``{steady_max, steady_rms}``
    (trocar to shaft axis), ``rcm_point_offset_mm`` ``{steady_max}`` (trocar to x_rcm),
    ``lateral_port_force_N`` ``{steady_max}``, ``tip_error_mm`` ``{rms}``, ``K_env``
    (:func:`_K_env_metrics`, None without an estimate), ``contact`` (None without a
    tip force, else the RCM error over the contact samples ``{max, rms}`` mm)."""
    sig = as_signal_dict(signals)
    t = _f(sig["t"]).ravel()
    steady = steady_mask(t, steady_fraction)
    e = rcm_error_m(sig) * 1e3
    out = {
        "rcm_error_mm": {"steady_max": float(np.max(e[steady])),
                         "steady_rms": float(np.sqrt(np.mean(e[steady] ** 2)))},
        "rcm_point_offset_mm": {"steady_max": float(np.max(rcm_point_offset_m(sig)[steady]) * 1e3)},
        "lateral_port_force_N": {"steady_max": float(np.max(lateral_port_force_N(sig)[steady]))},
        "tip_error_mm": {"rms": float(np.sqrt(np.mean(tip_error_m(sig) ** 2)) * 1e3)},
        "K_env": (_K_env_metrics(sig, steady) if "K_env_hat" in sig and "K_env_W" in sig
                  else None),
        "contact": None,
    }
    mask = contact_mask(sig)
    if np.any(mask):
        out["contact"] = {"rcm_error_mm_max": float(np.max(e[mask])),
                          "rcm_error_mm_rms": float(np.sqrt(np.mean(e[mask] ** 2)))}
    return _clean(out)


# --------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------
def steady_mask(t, steady_fraction: float = 0.5) -> np.ndarray:
    """Samples in the steady window ``t >= t_end - steady_fraction (t_end - t_0)``
    (the second half of the run by default)."""
    if not 0.0 < steady_fraction <= 1.0:
        raise ValueError(f"steady_fraction must be in (0, 1], got {steady_fraction}")
    t = _f(t).ravel()
    if t.size == 0:
        return np.zeros(0, dtype=bool)
    t0, t_end = t[0], t[-1]
    return t >= t_end - steady_fraction * (t_end - t0)


def summary_stats(values, steady) -> dict:
    """``{max, rms, steady_max}`` of a per-sample magnitude; ``steady`` is a boolean mask.
    Non-finite values propagate (so a blown-up run shows as NaN -> null in JSON)."""
    v = _f(values).ravel()
    s = v[np.asarray(steady, dtype=bool)]
    return {
        "max": float(np.max(v)),
        "rms": float(np.sqrt(np.mean(v * v))),
        "steady_max": float(np.max(s)) if s.size else float("nan"),
    }


def principal_amplitude(vectors) -> float:
    """Half the peak-to-peak range of ``vectors`` (M x 3) projected on their principal
    direction (the direction of largest variance about the mean, from an SVD).

    For a signed error ``e(t) = e0 + A sin(w t) u`` this is ``A`` whatever the unit
    direction ``u`` and the offset ``e0``, which is what the first-order model predicts."""
    v = _f(vectors).reshape(-1, 3)
    if v.shape[0] == 0 or not np.all(np.isfinite(v)):
        return float("nan")
    c = v - v.mean(axis=0)
    if not np.any(c):
        return 0.0
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    p = c @ vt[0]
    return float(0.5 * (p.max() - p.min()))


def first_order_rcm_error(amplitude_m, frequency_hz, K_adm, K_env, B_env) -> float:
    """Steady-state RCM error amplitude (m) predicted by the first-order model of the
    project's notes (drake-notes.md, "The paper's equations, checked
    numerically"): a port moving sinusoidally across the shaft with amplitude
    ``amplitude_m`` at ``frequency_hz``, a wall of stiffness ``K_env`` and damping
    ``B_env`` and the admittance ``v = K_adm f`` give

        e / x = s / ((1 + K_adm B_env) s + K_adm K_env),  s = j 2 pi f,

    so the error amplitude is ``amplitude_m |e/x|``. Example: 0.01 m, 0.25 Hz, K_adm 0.1,
    K_env 500 -> 0.314 mm with B_env 0 or 5."""
    s = 1j * 2.0 * math.pi * float(frequency_hz)
    den = (1.0 + K_adm * B_env) * s + K_adm * K_env
    if den == 0:
        raise ValueError("first-order model undefined: s = 0 and K_adm K_env = 0")
    return float(abs(amplitude_m) * abs(s / den))


# --------------------------------------------------------------------------------------
# The metrics of one run
# --------------------------------------------------------------------------------------
def _sample_durations(t) -> np.ndarray:
    """Duration each sample stands for: the gap to the next sample (the last sample
    repeats the last gap)."""
    t = _f(t).ravel()
    if t.size < 2:
        return np.zeros_like(t)
    dt = np.diff(t)
    return np.concatenate((dt, dt[-1:]))


def _contact_metrics(sig, contact_settle_s: float):
    mask = contact_mask(sig)
    if not np.any(mask):
        return None
    t = _f(sig["t"]).ravel()
    segments = true_segments(mask)
    case = np.asarray(sig["case"]).ravel()

    settled = np.zeros_like(mask)
    for a, b in segments:
        settled[a:b] = t[a:b] >= t[a] + contact_settle_s
    n = shaft_axis(sig["x_ee_W"], sig["x_ins_W"])
    f_tip_lat = np.linalg.norm(lateral(sig["f_tip_W"], n), axis=-1)
    err_lat = f_ins_estimate_error_N(sig)
    usable = settled & (f_tip_lat > CONTACT_THRESHOLD_N)
    rel = err_lat[usable] / f_tip_lat[usable]

    return {
        "duration_s": float(np.sum(_sample_durations(t)[mask])),
        "n_segments": len(segments),
        "start_times_s": [float(t[a]) for a, _ in segments],
        "case2_fraction": float(np.mean(case[mask] == 2)),
        "tip_force_lateral_rel_error": float(np.median(rel)) if rel.size else None,
        "settle_excluded_s": float(contact_settle_s),
    }


def _clean(obj):
    """Plain Python types, non-finite floats -> None, so the result is strict JSON."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    return obj


#: Signals that carry an injected fault as it is (the sensor model's raw
#: reading is NaN during a non-finite burst, by design): reported in
#: ``non_finite_signals`` but not held against ``nan_free``, which is about
#: what the loop computes and sends to the plant.
FAULT_INPUT_SIGNALS = ("ft_measured_S",)


def _non_finite_keys(sig) -> list[str]:
    bad = []
    for key, a in sig.items():
        if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
            bad.append(key)
    return sorted(bad)


def compute_metrics(signals: Mapping, sim_s: float, wall_s: float,
                    steady_fraction: float = 0.5, contact_settle_s: float = 0.1) -> dict:
    """Metrics of one closed-loop run as a JSON-serialisable dict of plain numbers.

    Keys (stats are ``{max, rms, steady_max}``, the steady window being
    ``t >= t_end - steady_fraction (t_end - t_0)``):

    - ``rcm_error_mm``: distance from the trocar centre to the shaft AXIS (the line
      through x_ee and x_ins), mm. Independent of eta.
    - ``rcm_point_offset_mm``: distance from the trocar centre to the controller's RCM
      point x_rcm (includes the offset along the shaft), mm.
    - ``port_force_N``: |f_port_W|, N.
    - ``tip_error_mm``: |x_ins - x_ins_desired|, mm; ``tip_velocity_error_mm_s`` likewise.
    - ``f_rcm_estimate_error_N``: |P (f_rcm_hat - f_port)|, N, P = I - n n^T. Only the
      lateral part: the axial force is unobservable and the controller does not use it.
    - ``f_ins_estimate_error_N``: |P (f_ins_hat - f_tip)|, N, likewise.
    - ``eta``: ``{min, max, final}``.
    - ``case2_fraction``: fraction of samples with case == 2.
    - ``contact``: None without a scripted tip force, else ``{duration_s, n_segments,
      start_times_s, case2_fraction (during contact), tip_force_lateral_rel_error,
      settle_excluded_s}``; the relative error is the median over contact samples, leaving
      out the first ``contact_settle_s`` of each contact and samples whose lateral tip
      force is zero, of |P(f_ins_hat - f_tip)| / |P f_tip| (None if no sample is left).
    - ``contact_events``: one entry per contact of the TRUE tip force
      (:func:`contact_event_metrics`: onset and release detected after how long,
      wrong-case fraction during and after); ``case_changes``: how often the
      selected case changed.
    - ``rcm_error_amplitude_mm``: steady-state amplitude of the SIGNED lateral RCM error
      ``P (x_trocar - x_ee)``: half its peak-to-peak range along its principal direction
      over the steady window (see :func:`principal_amplitude`). A constant offset does not
      count; compare with :func:`first_order_rcm_error`. (``rcm_error_mm.steady_max`` is
      the peak distance, offset included.)
    - ``sim_s``, ``wall_s``, ``real_time_factor`` (sim_s / wall_s; None if wall_s <= 0).
    - ``nan_free``: every numeric array is finite, but for the injected-fault inputs
      of FAULT_INPUT_SIGNALS; ``non_finite_signals`` names every non-finite one.
    - ``comparison``: the columns of the controllers' comparison
      (:func:`comparison_metrics`; the K_env figures when the run has an estimate).

    Non-finite statistics are reported as None (strict JSON).
    """
    # Non-finite input is reported (nan_free, None stats), not warned about per operation.
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        sig = as_signal_dict(signals, REQUIRED_SIGNALS)
        m = _compute_metrics(sig, sim_s, wall_s, steady_fraction, contact_settle_s)
        m["comparison"] = comparison_metrics(sig, steady_fraction)
        return m


def _compute_metrics(sig, sim_s, wall_s, steady_fraction, contact_settle_s) -> dict:
    t = _f(sig["t"]).ravel()
    if t.size == 0:
        raise ValueError("signals have no samples")
    steady = steady_mask(t, steady_fraction)

    def stats(name):
        return summary_stats(time_series(sig, name), steady)

    eta = _f(sig["eta"]).ravel()
    case = np.asarray(sig["case"]).ravel()
    bad = _non_finite_keys(sig)
    sim_s = float(sim_s)
    wall_s = float(wall_s)

    metrics = {
        "rcm_error_mm": stats("rcm_error_mm"),
        "rcm_point_offset_mm": stats("rcm_point_offset_mm"),
        "port_force_N": stats("port_force_N"),
        "tip_error_mm": stats("tip_error_mm"),
        "tip_velocity_error_mm_s": stats("tip_velocity_error_mm_s"),
        "f_rcm_estimate_error_N": stats("f_rcm_estimate_error_N"),
        "f_ins_estimate_error_N": stats("f_ins_estimate_error_N"),
        "eta": {"min": float(np.min(eta)), "max": float(np.max(eta)),
                "final": float(eta[-1])},
        "case2_fraction": float(np.mean(case == 2)),
        "contact": _contact_metrics(sig, contact_settle_s),
        "contact_events": contact_event_metrics(sig),
        "case_changes": case_changes(sig),
        "rcm_error_amplitude_mm": 1e3 * principal_amplitude(rcm_error_vector_m(sig)[steady]),
        "steady_fraction": float(steady_fraction),
        "n_samples": int(t.size),
        "t_start_s": float(t[0]),
        "t_end_s": float(t[-1]),
        "sim_s": sim_s,
        "wall_s": wall_s,
        "real_time_factor": sim_s / wall_s if wall_s > 0 else None,
        "nan_free": not [k for k in bad if k not in FAULT_INPUT_SIGNALS],
        "non_finite_signals": bad,
    }
    return _clean(metrics)


def write_metrics(path, metrics: dict) -> Path:
    """Write ``metrics`` as indented strict JSON (non-finite numbers -> null); returns
    the path. Creates the parent folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_clean(metrics), indent=2, allow_nan=False) + "\n")
    return path


# --------------------------------------------------------------------------------------
# The case selector, contact by contact (from the TRUE tip force)
# --------------------------------------------------------------------------------------
#: The force (N) from which a contact is taken as resolvable: 8 resolution steps of an
#: ATI Gamma's lateral axes (1/80 N), above the case-2 estimate's noise at 1 and 3 x
#: Gamma noise (0.01-0.03 N across the shaft). Below it the selected case changes the
#: RCM estimate by less than this; the onset and release are also timed from here.
RESOLVED_FORCE_N = 0.1


def tip_force_N(signals) -> np.ndarray:
    """|f_tip_W|: the true force on the tip (scripted plus Drake's contact), N."""
    return np.linalg.norm(_f(signals["f_tip_W"]), axis=-1)


def contact_segments(signals, threshold_N: float = CONTACT_THRESHOLD_N) -> list[tuple[int, int]]:
    """The true tip contacts: maximal runs of samples with |f_tip| > threshold_N, as
    half-open index ranges."""
    return true_segments(tip_force_N(signals) > threshold_N)


def case_truth(signals, threshold_N: float = CONTACT_THRESHOLD_N, resolved_N: float = 0.0) -> np.ndarray:
    """The true case per sample: 2 where |f_tip| > max(threshold_N, resolved_N), 1 where
    |f_tip| <= threshold_N, 0 (either is right) in between: a contact too light to be
    resolved (``resolved_N`` > threshold_N; 0: none)."""
    f = tip_force_N(signals)
    out = np.where(f > threshold_N, 2, 1)
    if resolved_N > threshold_N:
        out[(f > threshold_N) & (f <= resolved_N)] = 0
    return out


def wrong_case_fraction(signals, threshold_N: float = CONTACT_THRESHOLD_N, resolved_N: float = 0.0,
                        window=None) -> float | None:
    """Fraction of samples (of ``window``, a boolean mask; default all) whose selected
    case is not the true one (:func:`case_truth`; samples whose truth is "either" do not
    count). None when no sample counts."""
    truth = case_truth(signals, threshold_N, resolved_N)
    case = np.asarray(signals["case"]).ravel()
    keep = truth > 0
    if window is not None:
        keep &= np.asarray(window, dtype=bool)
    if not np.any(keep):
        return None
    return float(np.mean(case[keep] != truth[keep]))


def case_changes(signals, window=None) -> int:
    """How often the selected case changed (over ``window``, a boolean mask, if given)."""
    case = np.asarray(signals["case"]).ravel()
    changed = np.concatenate(([False], case[1:] != case[:-1]))
    if window is not None:
        changed &= np.asarray(window, dtype=bool)
    return int(np.sum(changed))


def _release_delay(t, case, i_end, i_stop, i_from):
    """Signed release delay: from the contact's end (sample i_end) to the case's return to
    1 and staying there until i_stop; negative when the case was 1 already (the last
    return before i_end, not earlier than sample i_from); None when it never returns."""
    after = case[i_end:i_stop]
    if i_end > 0 and case[i_end - 1] == 1:
        two = np.flatnonzero(case[i_from:i_end] == 2)
        if two.size == 0:
            return None  # never in case 2 during the contact: no release to time
        return float(t[i_from + two[-1] + 1] - t[i_end])
    ones = np.flatnonzero(after == 1)
    if ones.size == 0:
        return None
    return float(t[i_end + ones[0]] - t[i_end]) if i_end < t.size else None


def contact_event_metrics(signals, threshold_N: float = CONTACT_THRESHOLD_N,
                          resolved_N: float = RESOLVED_FORCE_N) -> list[dict]:
    """The selector's figures for each true tip contact (|f_tip| > threshold_N), from
    the true tip force and the selected ``case``:

    ``start_s``, ``end_s`` (first sample in contact, first sample after it),
    ``peak_N``; ``onset_delay_s``: from ``start_s`` to the first sample in case 2 (None:
    never during the contact); ``release_delay_s``: from ``end_s`` to the case's return
    to 1 (signed: negative when it returned before the force was gone; None: not before
    the next contact or the end of the run); the same two from the resolvable force
    (``resolved_N``): ``onset_delay_resolved_s`` from the first sample at or above it,
    ``release_delay_resolved_s`` from the first sample after the last one at or above
    it (None when the contact never reaches it); ``wrong_during``: fraction of the
    contact's samples in case 1; ``wrong_during_resolved``: the same over its samples
    at or above ``resolved_N``; ``wrong_after``: fraction of the samples from its end to
    the next contact (or the end of the run) in case 2; ``interruptions``: runs of case
    1 between the contact's first and last samples in case 2 (chatter; 0: none)."""
    t = _f(signals["t"]).ravel()
    case = np.asarray(signals["case"]).ravel()
    f = tip_force_N(signals)
    segments = true_segments(f > threshold_N)
    out = []
    for j, (a, b) in enumerate(segments):
        i_stop = segments[j + 1][0] if j + 1 < len(segments) else t.size
        during = case[a:b]
        two = np.flatnonzero(during == 2)
        strong = np.flatnonzero(f[a:b] >= resolved_N)
        ev = {"start_s": float(t[a]), "end_s": float(t[b]) if b < t.size else None,
              "peak_N": float(np.max(f[a:b])),
              "onset_delay_s": float(t[a + two[0]] - t[a]) if two.size else None,
              "release_delay_s": _release_delay(t, case, b, i_stop, a) if b < t.size else None,
              "onset_delay_resolved_s": None, "release_delay_resolved_s": None,
              "wrong_during": float(np.mean(during != 2)),
              "wrong_during_resolved": (float(np.mean(during[strong] != 2)) if strong.size else None),
              "wrong_after": float(np.mean(case[b:i_stop] != 1)) if b < i_stop else None,
              "interruptions": (len(true_segments(during[two[0]:two[-1] + 1] == 1)) if two.size else 0)}
        if strong.size:
            s0, s1 = a + strong[0], a + strong[-1] + 1
            later = np.flatnonzero(case[s0:b] == 2)
            ev["onset_delay_resolved_s"] = float(t[s0 + later[0]] - t[s0]) if later.size else None
            if s1 < t.size:
                ev["release_delay_resolved_s"] = _release_delay(t, case, s1, i_stop, a)
        out.append(ev)
    return _clean(out)


def contact_event_summary(signals, threshold_N: float = CONTACT_THRESHOLD_N,
                          resolved_N: float = RESOLVED_FORCE_N) -> dict:
    """The per-contact figures reduced for a study (one row per run): ``n_contacts``,
    the worst ``onset_delay_s`` / ``release_delay_s`` (largest; None if some contact was
    never detected / never released, so that a miss is never averaged away) and their
    resolved-force forms, ``wrong_case_fraction`` (all samples, any contact counts),
    ``wrong_case_resolved_fraction`` (contacts below ``resolved_N`` are either case),
    ``interruptions`` (summed over the contacts), ``case_changes`` and ``false_onsets``
    (switches to case 2 at a sample with no tip force)."""
    events = contact_event_metrics(signals, threshold_N, resolved_N)

    def worst(key):
        values = [e[key] for e in events]
        if not values:
            return None
        if any(v is None for v in values):
            return None
        return float(max(values))

    case = np.asarray(signals["case"]).ravel()
    free = tip_force_N(signals) <= threshold_N
    onsets = np.concatenate(([False], (case[1:] == 2) & (case[:-1] != 2)))
    return _clean({
        "n_contacts": len(events),
        "onset_delay_max_s": worst("onset_delay_s"),
        "release_delay_max_s": worst("release_delay_s"),
        "onset_delay_resolved_max_s": worst("onset_delay_resolved_s"),
        "release_delay_resolved_max_s": worst("release_delay_resolved_s"),
        "contacts_missed": sum(e["onset_delay_s"] is None for e in events),
        "wrong_case_fraction": wrong_case_fraction(signals, threshold_N),
        "wrong_case_resolved_fraction": wrong_case_fraction(signals, threshold_N, resolved_N),
        "interruptions": sum(e["interruptions"] for e in events),
        "case_changes": case_changes(signals),
        "false_onsets": int(np.sum(onsets & free)),
    })
