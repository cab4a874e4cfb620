"""The controllers side by side (issue 10, part of ``rcm-drake bench``): fixed RCM, the
paper's admittance, the hybrid law (F/T only, and with an optical tracker fused along
the shaft: ``hybrid+tracker``) and the oracle, on the ``diagrams/compare_*.yaml``
scenarios (sine 2 cm p-p at 0.25 Hz, breathing 0.2 Hz at 5 and 15 mm, breathing with a
cardiac ripple, a K_env step 500 -> 1000 N/m), each at 0, 1 and 3 x ATI Gamma noise
(with the start-up tare and the sensor model), plus the hybrid law with the stiffness
guessed wrong by 2 either way and a tip contact during breathing.

Every figure comes from :func:`rcm_drake.analysis.metrics.comparison_metrics`, i.e. from
the logged signals (true trocar, true port force, true K_env, measured robot), not from
an observer's belief. Writes ``compare_laws.json``, ``compare_laws.md`` and
``compare_rcm_error.png`` (the controllers' RCM error overlaid).
"""
import json
import time
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rcm_drake.analysis import metrics as M
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario

__all__ = ["LAWS", "CONDITIONS", "NOISE_LEVELS", "law_overrides", "run_one", "compare_laws",
           "comparison_markdown", "run_comparison", "figure_rcm_error"]

LAWS = ("fixed_rcm", "adaptive", "hybrid", "hybrid+tracker", "oracle")
#: A row that is a law plus settings: ``hybrid+tracker`` is the hybrid law whose
#: observer fuses the optical tracker of ``compare_sine_tracked.yaml`` along the shaft.
TRACKED = "compare_sine_tracked"
#: (key, scenario file stem, label)
CONDITIONS = (
    ("sine", "compare_sine", "sine 2 cm p-p, 0.25 Hz"),
    ("breathing_5mm", "compare_breathing_5mm", "breathing 0.2 Hz, 5 mm"),
    ("breathing_15mm", "compare_breathing_15mm", "breathing 0.2 Hz, 15 mm"),
    ("heartbeat", "compare_heartbeat", "breathing 10 mm + heartbeat"),
    ("stiffness_step", "compare_stiffness_step", "K_env step 500 -> 1000 N/m"),
)
NOISE_LEVELS = (0.0, 1.0, 3.0)
#: A 2 N lateral tip contact from 6 s to 12 s (the tip_contact_iiwa force).
TIP_CONTACT = ("external_forces=[{at: tip, force_W: [0.0, 2.0, 0.0], start_s: 6.0, "
               "end_s: 12.0, ramp_s: 0.1}]")


def law_overrides(law: str) -> list:
    """``--set`` overrides of a row's law: ``controller=<law>``, or for
    ``hybrid+tracker`` the hybrid law with the observer and tracker settings of
    ``diagrams/compare_sine_tracked.yaml`` (the one place they are written)."""
    if law != "hybrid+tracker":
        return [f"controller={law}"]
    s = load_scenario(DIAGRAMS_DIR / f"{TRACKED}.yaml")
    return ["controller=hybrid", f"law_settings={json.dumps(s.law_settings)}"]


def run_one(stem: str, controller: str, noise: float, duration: float | None = None,
            extra=()):
    """One run of a compare scenario: (its comparison metrics, signals, wall s);
    ``controller`` a law of :data:`LAWS`."""
    overrides = law_overrides(controller) + [f"sensor.noise_scale={float(noise)}",
                                             "output.replay=false"] + list(extra)
    if duration is not None:
        overrides.append(f"duration_s={float(duration)}")
    s = load_scenario(DIAGRAMS_DIR / f"{stem}.yaml", overrides)
    t0 = time.perf_counter()
    r = run_scenario(s, figures=False, replay=False)
    wall = time.perf_counter() - t0
    m = M.comparison_metrics(r.signals)
    m["case2_fraction_contact"] = None
    if m["contact"] is not None:
        mask = M.contact_mask(r.signals)
        m["case2_fraction_contact"] = float(np.mean(r.signals["case"][mask] == 2))
    m["nan_free"] = r.metrics["nan_free"]
    m["duration_s"] = s.duration_s
    m["wall_s"] = wall
    return m, r.signals, wall


def figure_rcm_error(runs: dict, title: str, to_rcm_point: bool = False) -> Figure:
    """The trocar-to-axis RCM error of each run against time, on a log axis (the
    controllers differ by orders of magnitude); ``to_rcm_point``: the distance from
    the trocar to the controller's RCM point x_rcm instead (which also counts the
    offset along the shaft)."""
    fig = Figure(figsize=(8.0, 4.5), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    error = M.rcm_point_offset_m if to_rcm_point else M.rcm_error_m
    for name, sig in runs.items():
        ax.semilogy(sig["t"], np.maximum(error(sig) * 1e3, 1e-5), label=name, lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("trocar to x_rcm [mm]" if to_rcm_point else "trocar to shaft axis [mm]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize="small")
    ax.set_title(title)
    return fig


def compare_laws(out_dir, quick: bool = False) -> dict:
    """Run the grid; write compare_laws.json, compare_laws.md, compare_rcm_error.png."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    conditions = CONDITIONS[:1] if quick else CONDITIONS
    levels = (1.0,) if quick else NOISE_LEVELS
    duration = 1.5 if quick else None  # None: the scenario files' 16 s
    rows, figure_runs = [], {}
    for key, stem, label in conditions:
        for noise in levels:
            for law in LAWS:
                print(f"  compare: {label}, {noise:g} x noise, {law} ...", flush=True)
                m, sig, _ = run_one(stem, law, noise, duration)
                rows.append(dict(condition=key, label=label, noise=noise, law=law, **m))
                if key == "sine" and noise == 1.0:
                    figure_runs[law] = sig
    extras = []
    if not quick:
        for guess in (250.0, 1000.0):
            print(f"  compare: hybrid with K_env guessed {guess:g} N/m ...", flush=True)
            m, _, _ = run_one("compare_sine", "hybrid", 1.0, None,
                              [f"law_settings.observer.K_env_initial={guess}"])
            extras.append(dict(kind="K_guess", K_env_initial=guess, law="hybrid", **m))
        for law in LAWS:
            print(f"  compare: tip contact during breathing, {law} ...", flush=True)
            m, _, _ = run_one("compare_sine", law, 1.0, None, [TIP_CONTACT])
            extras.append(dict(kind="tip_contact", law=law, **m))
    fig = figure_rcm_error(figure_runs, "RCM error, sine 2 cm p-p 0.25 Hz, 1 x ATI Gamma noise")
    fig.savefig(out_dir / "compare_rcm_error.png")
    results = dict(quick=quick, rows=rows, extras=extras, figure="compare_rcm_error.png")
    results["targets"] = targets(results)
    (out_dir / "compare_laws.json").write_text(json.dumps(results, indent=1))
    (out_dir / "compare_laws.md").write_text(comparison_markdown(results))
    return results


def _row(results, condition, law, noise):
    for r in results["rows"]:
        if r["condition"] == condition and r["law"] == law and r["noise"] == noise:
            return r
    return None


def targets(results) -> list:
    """Issue 10's targets against the measured figures: (target, measured, met)."""
    out = []
    h1, a1 = _row(results, "sine", "hybrid", 1.0), _row(results, "sine", "adaptive", 1.0)
    h3 = _row(results, "sine", "hybrid", 3.0)
    ht1 = _row(results, "sine", "hybrid+tracker", 1.0)
    if h1:
        e, f = h1["rcm_error_mm"]["steady_max"], h1["lateral_port_force_N"]["steady_max"]
        out.append(("hybrid, 1 x noise: steady peak trocar-to-axis <= 0.05 mm", f"{e:.4f} mm", e <= 0.05))
        out.append(("hybrid, 1 x noise: steady peak lateral port force <= 0.05 N", f"{f:.4f} N", f <= 0.05))
        o = h1["rcm_point_offset_mm"]["steady_max"]
        out.append(("hybrid (F/T only), 1 x noise: steady peak distance x_rcm to trocar <= 0.3 mm "
                    "(not observable from the F/T, docs/axial_observability.md)", f"{o:.3f} mm", o <= 0.3))
    if ht1:
        o = ht1["rcm_point_offset_mm"]["steady_max"]
        e, f = ht1["rcm_error_mm"]["steady_max"], ht1["lateral_port_force_N"]["steady_max"]
        out.append(("hybrid + tracker along the shaft, 1 x noise: steady peak distance x_rcm to "
                    "trocar <= 0.3 mm (lateral targets kept)",
                    f"{o:.3f} mm ({e:.4f} mm, {f:.4f} N)", o <= 0.3 and e <= 0.05 and f <= 0.05))
    if h1:
        k = (h1["K_env"] or {}).get("at_10s")
        if k is not None:
            out.append(("K_env estimate within 10 % 10 s into breathing", f"{100 * k:.1f} %", k <= 0.1))
    if h3 and a1:
        e3, ea = h3["rcm_error_mm"]["steady_max"], a1["rcm_error_mm"]["steady_max"]
        f3, fa = h3["lateral_port_force_N"]["steady_max"], a1["lateral_port_force_N"]["steady_max"]
        out.append(("hybrid at 3 x noise no worse than the paper's law at 1 x",
                    f"{e3:.4f} vs {ea:.4f} mm, {f3:.4f} vs {fa:.4f} N", e3 <= ea and f3 <= fa))
    step = _row(results, "stiffness_step", "hybrid", 1.0)
    if step and step["K_env"] and step["K_env"]["changes"]:
        settle = step["K_env"]["changes"][0]["settle_s"]
        stable = step["nan_free"] and step["rcm_error_mm"]["steady_max"] < 1.0
        out.append(("after the K_env step: stable, estimate within 10 % within 5 s",
                    f"settles in {settle if settle is None else round(settle, 2)} s, steady peak error "
                    f"{step['rcm_error_mm']['steady_max']:.4f} mm",
                    stable and settle is not None and settle <= 5.0))
    for x in results.get("extras", []):
        if x["kind"] == "K_guess" and a1:
            ok = (x["rcm_error_mm"]["steady_max"] <= a1["rcm_error_mm"]["steady_max"]
                  and x["lateral_port_force_N"]["steady_max"] <= a1["lateral_port_force_N"]["steady_max"])
            out.append((f"K_env guessed {x['K_env_initial']:g} N/m: hybrid never worse than the paper's law",
                        f"{x['rcm_error_mm']['steady_max']:.4f} mm, "
                        f"{x['lateral_port_force_N']['steady_max']:.4f} N", ok))
        if x["kind"] == "tip_contact" and x["law"] == "hybrid" and x["contact"]:
            e = x["contact"]["rcm_error_mm_max"]
            c2 = x["case2_fraction_contact"]
            out.append(("tip contact during breathing: case 2, RCM error <= 0.1 mm during contact",
                        f"case 2 on {100 * c2:.1f} % of the contact, peak {e:.4f} mm", e <= 0.1))
    return [dict(target=t, measured=m, met=bool(ok)) for t, m, ok in out]


def _f(x, fmt):
    return "-" if x is None else format(x, fmt)


def comparison_markdown(r: dict) -> str:
    lines = ["## The controllers side by side (issue 10)" + (" (quick)" if r["quick"] else ""), "",
             "Steady = the second half of each run; all figures from the logged signals "
             "(true trocar, true port force, true K_env). K_env error: the largest relative "
             "error of the hybrid law's estimate over the steady window, leaving out 5 s "
             "after a change of the true K_env.", "",
             "| condition | noise (x Gamma) | law | steady peak trocar-axis (mm) "
             "| steady RMS trocar-axis (mm) | steady peak x_rcm-trocar (mm) "
             "| steady peak lateral port force (N) | tip RMS error (mm) | K_env error (%) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for x in r["rows"]:
        k = x["K_env"]["steady_max"] if x["K_env"] else None
        lines.append(
            f"| {x['label']} | {x['noise']:g} | {x['law']} | {x['rcm_error_mm']['steady_max']:.4f} "
            f"| {x['rcm_error_mm']['steady_rms']:.4f} | {x['rcm_point_offset_mm']['steady_max']:.3f} "
            f"| {x['lateral_port_force_N']['steady_max']:.4f} | {x['tip_error_mm']['rms']:.4f} "
            f"| {_f(None if k is None else 100 * k, '.1f')} |")
    if r["extras"]:
        lines += ["", "| extra run (sine, 1 x noise) | law | steady peak trocar-axis (mm) "
                  "| steady peak lateral port force (N) | contact: peak RCM error (mm) "
                  "| contact: case 2 |", "|---|---|---|---|---|---|"]
        for x in r["extras"]:
            what = (f"K_env guessed {x['K_env_initial']:g} N/m (true 500)" if x["kind"] == "K_guess"
                    else "tip contact 2 N, 6-12 s")
            c = x["contact"] or {}
            c2 = x["case2_fraction_contact"]
            lines.append(f"| {what} | {x['law']} | {x['rcm_error_mm']['steady_max']:.4f} "
                         f"| {x['lateral_port_force_N']['steady_max']:.4f} "
                         f"| {_f(c.get('rcm_error_mm_max'), '.4f')} "
                         f"| {_f(None if c2 is None else 100 * c2, '.1f')}{'' if c2 is None else ' %'} |")
    if r["targets"]:
        lines += ["", "| target (issue 10) | measured | met |", "|---|---|---|"]
        for t in r["targets"]:
            lines.append(f"| {t['target']} | {t['measured']} | {'yes' if t['met'] else 'NO'} |")
    lines += ["", f"![RCM error of the controllers]({r['figure']})", ""]
    return "\n".join(lines)


def run_comparison(out_dir, quick: bool = False) -> dict:
    """The bench's comparison section: run it and append its table to bench.md."""
    print("controllers side by side (issue 10) ...", flush=True)
    results = compare_laws(out_dir, quick)
    md = comparison_markdown(results)
    bench_md = Path(out_dir) / "bench.md"
    with bench_md.open("a") as f:
        f.write("\n" + md)
    print(md)
    return results
