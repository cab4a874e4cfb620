"""The controllers side by side (issue 10, part of ``rcm-drake bench``): fixed RCM, the
paper's admittance, the hybrid law (F/T only, and with an optical tracker fused along
the shaft: ``hybrid+tracker``) and the oracle, on the ``diagrams/compare_*.yaml``
scenarios (sine 2 cm p-p at 0.25 Hz, breathing 0.2 Hz at 5 and 15 mm, breathing with a
cardiac ripple, a K_env step 500 -> 1000 N/m), each at 0, 1 and 3 x ATI Gamma noise
(with the start-up tare and the sensor model), plus a tip contact during breathing. The
runs take the scenario files' defaults: measured controller inputs, the identified
payload. No observer starts from the true wall: each hybrid row runs twice, with its
observer's first guess (``K_env_initial``, ``B_env_initial``) at half and at twice the
scenario's true wall (:data:`GUESSES`), and the table reports both and their spread. The
oracle row states the tracker it assumes: a perfect one (:data:`PERFECT_TRACKER`), as
the reference it is.

Every figure comes from :func:`rcm_drake.analysis.metrics.comparison_metrics`, i.e. from
the logged signals (true trocar, true port force, true K_env, measured robot), not from
an observer's belief. Writes ``compare_laws.json``, ``compare_laws.md`` and
``compare_rcm_error.png`` (the controllers' RCM error overlaid).
"""
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rcm_drake.analysis import metrics as M
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario

__all__ = ["LAWS", "OBSERVED", "GUESSES", "PERFECT_TRACKER", "CONDITIONS", "NOISE_LEVELS",
           "law_overrides", "guess_overrides", "run_one", "compare_laws", "comparison_markdown",
           "run_comparison", "figure_rcm_error", "guess_spread", "row_laws"]

LAWS = ("fixed_rcm", "adaptive", "hybrid", "hybrid+tracker", "oracle")
#: Rows whose observer starts from a guess of the wall, and the guesses: factors on the
#: scenario's true K_env and B_env at t = 0 (half and twice: never the truth).
OBSERVED = ("hybrid", "hybrid+tracker")
GUESSES = (0.5, 2.0)
#: The tracker the oracle row assumes: perfect (no latency, no noise, every period).
PERFECT_TRACKER = {"latency_s": 0.0, "position_noise_m": 0.0, "velocity_noise_m_s": 0.0,
                   "frame_period_s": 0.0}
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
    """``--set`` overrides of a row's law: ``controller=<law>``; for ``oracle`` with
    :data:`PERFECT_TRACKER` stated; for ``hybrid+tracker`` the hybrid law with the
    observer and tracker settings of ``diagrams/compare_sine_tracked.yaml`` (the one
    place they are written)."""
    if law == "oracle":
        return ["controller=oracle", f"law_settings={json.dumps({'tracker': PERFECT_TRACKER})}"]
    if law != "hybrid+tracker":
        return [f"controller={law}"]
    s = load_scenario(DIAGRAMS_DIR / f"{TRACKED}.yaml")
    return ["controller=hybrid", f"law_settings={json.dumps(s.law_settings)}"]


def guess_overrides(stem: str, factor: float) -> list:
    """The observer's first guess at ``factor`` x the scenario's true wall at t = 0 (the
    lateral mean of ``environment.K_env``, ``B_env``)."""
    env = load_scenario(DIAGRAMS_DIR / f"{stem}.yaml").environment
    K, B = float(np.mean(env.K_env)), float(np.mean(env.B_env))
    return [f"law_settings.observer.K_env_initial={factor * K}",
            f"law_settings.observer.B_env_initial={factor * B}"]


def run_one(stem: str, controller: str, noise: float, duration: float | None = None,
            extra=(), guess: float | None = None):
    """One run of a compare scenario: (its comparison metrics, signals, wall s);
    ``controller`` a law of :data:`LAWS`; ``guess``: the observer's first guess as a
    factor on the true wall (:func:`guess_overrides`; None: the law's default)."""
    overrides = law_overrides(controller) + [f"sensor.noise_scale={float(noise)}",
                                             "output.replay=false"]
    if guess is not None:
        overrides += guess_overrides(stem, guess)
    overrides += list(extra)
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
    m["inputs"] = r.metrics["inputs"]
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


#: The run duration in a worker process (None: the scenario files' 16 s), set by
#: :func:`_set_duration` when the pool starts.
_duration = None


def _set_duration(duration):
    global _duration
    _duration = duration


def _job(job):
    """One row of the grid, in a worker process: (job, metrics, signals or None)."""
    key, stem, noise, law, guess, extra, keep = job
    m, sig, _ = run_one(stem, law, noise, _duration, list(extra), guess=guess)
    return job, m, (sig if keep else None)


def grid_jobs(quick: bool = False, observed_extra=()) -> list:
    """The comparison's rows as jobs ``(condition, stem, noise, law, guess, overrides,
    keep_signals)``: every condition x noise level x law row, and the tip contact's rows
    (not ``quick``); ``observed_extra`` added to the observer's rows' overrides only."""
    conditions = CONDITIONS[:1] if quick else CONDITIONS
    levels = (1.0,) if quick else NOISE_LEVELS

    def extra(law, *more):
        return tuple(more) + (tuple(observed_extra) if law in OBSERVED else ())

    jobs = [(key, stem, noise, law, guess, extra(law), key == "sine" and noise == 1.0)
            for key, stem, _ in conditions for noise in levels for law, guess in row_laws()]
    if not quick:
        jobs += [("tip_contact", "compare_sine", 1.0, law, guess, extra(law, TIP_CONTACT), False)
                 for law, guess in row_laws()]
    return jobs


def compare_laws(out_dir, quick: bool = False, workers: int = 1, observed_extra=()) -> dict:
    """Run the grid; write compare_laws.json, compare_laws.md, compare_rcm_error.png.
    ``workers`` > 1 runs the rows in that many processes (each row alone is the same
    deterministic run: the results do not depend on the number of workers).
    ``observed_extra``: scenario overrides (``--set`` form) of the observer's rows
    (:data:`OBSERVED`) only, e.g. a hybrid-law setting."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = grid_jobs(quick, observed_extra)
    labels = {key: label for key, _, label in CONDITIONS}
    done = {}
    for job, m, sig in _run_jobs(jobs, workers, quick):
        key, _, noise, law, guess, _, _ = job
        print(f"  compare: {labels.get(key, 'tip contact during breathing')}, {noise:g} x noise, "
              f"{row_name(law, guess)}: {m['rcm_error_mm']['steady_max']:.4f} mm", flush=True)
        done[job] = (m, sig)
    rows, extras, figure_runs = [], [], {}
    for job in jobs:  # in the grid's order, whatever order they finished in
        key, _, noise, law, guess, _, keep = job
        m, sig = done[job]
        if key == "tip_contact":
            extras.append(dict(kind="tip_contact", law=law, guess=guess, **m))
            continue
        rows.append(dict(condition=key, label=labels[key], noise=noise, law=law, guess=guess, **m))
        if keep:
            figure_runs[row_name(law, guess)] = sig
    fig = figure_rcm_error(figure_runs, "RCM error, sine 2 cm p-p 0.25 Hz, 1 x ATI Gamma noise")
    fig.savefig(out_dir / "compare_rcm_error.png")
    results = dict(quick=quick, rows=rows, extras=extras, figure="compare_rcm_error.png",
                   guesses=list(GUESSES), oracle_tracker=PERFECT_TRACKER, observed_extra=list(observed_extra))
    results["spread"] = guess_spread(rows)
    results["targets"] = targets(results)
    (out_dir / "compare_laws.json").write_text(json.dumps(results, indent=1))
    (out_dir / "compare_laws.md").write_text(comparison_markdown(results))
    return results


def _run_jobs(jobs, workers: int, quick: bool):
    """Yield (job, metrics, signals) for every job: here, or in ``workers`` processes."""
    duration = 1.5 if quick else None  # None: the scenario files' 16 s
    if workers <= 1:
        for job in jobs:
            key, stem, noise, law, guess, extra, keep = job
            m, sig, _ = run_one(stem, law, noise, duration, list(extra), guess=guess)
            yield job, m, (sig if keep else None)
        return
    with ProcessPoolExecutor(max_workers=int(workers), mp_context=get_context("spawn"),
                             initializer=_set_duration, initargs=(duration,)) as pool:
        futures = [pool.submit(_job, job) for job in jobs]
        for future in as_completed(futures):
            yield future.result()


def row_laws() -> list:
    """(law, guess) of each row: the observed laws once per guess of :data:`GUESSES`."""
    return [(law, g) for law in LAWS for g in (GUESSES if law in OBSERVED else (None,))]


def row_name(law: str, guess: float | None) -> str:
    return law if guess is None else f"{law}, K0 {guess:g} K"


#: The figures whose spread over the guesses is reported: (name, metric, key).
SPREAD_FIGURES = (("trocar-axis mm", "rcm_error_mm", "steady_max"),
                  ("lateral port force N", "lateral_port_force_N", "steady_max"),
                  ("K_env error", "K_env", "steady_max"))


def _figure(row, metric, key):
    value = row.get(metric)
    return None if value is None else value.get(key)


def guess_spread(rows) -> list:
    """Per condition, noise and observed law: each figure of :data:`SPREAD_FIGURES` at
    each guess and its spread (largest minus smallest over the guesses)."""
    out = []
    groups = {}
    for r in rows:
        if r.get("guess") is not None:
            groups.setdefault((r["condition"], r["label"], r["noise"], r["law"]), []).append(r)
    for (condition, label, noise, law), group in groups.items():
        entry = dict(condition=condition, label=label, noise=noise, law=law,
                     guesses=[r["guess"] for r in group])
        for name, metric, key in SPREAD_FIGURES:
            values = [_figure(r, metric, key) for r in group]
            entry[metric] = dict(values=values, spread=None if None in values
                                 else float(max(values) - min(values)))
        out.append(entry)
    return out


def _rows(results, condition, law, noise) -> list:
    return [r for r in results["rows"]
            if r["condition"] == condition and r["law"] == law and r["noise"] == noise]


def _worst(rows, metric, key):
    """The worst (largest) figure over the rows (the guesses of one law), or None."""
    values = [_figure(r, metric, key) for r in rows]
    return None if not values or None in values else max(values)


def _row(results, condition, law, noise):
    """The row of one law (for an observed law: its worst guess on the RCM error)."""
    rows = _rows(results, condition, law, noise)
    if not rows:
        return None
    return max(rows, key=lambda r: r["rcm_error_mm"]["steady_max"])


def targets(results) -> list:
    """Issue 10's and 18's targets against the measured figures: (target, measured, met).
    An observed law's figure is its worst over the guesses of the wall."""
    out = []
    H1, H3 = _rows(results, "sine", "hybrid", 1.0), _rows(results, "sine", "hybrid", 3.0)
    HT1 = _rows(results, "sine", "hybrid+tracker", 1.0)
    a1 = _row(results, "sine", "adaptive", 1.0)
    guesses = " and ".join(f"{g:g}" for g in sorted({r["guess"] for r in H1 + HT1}))
    started = f" (observer started at {guesses} x the true wall: worst)" if guesses else ""
    if H1:
        e, f = _worst(H1, "rcm_error_mm", "steady_max"), _worst(H1, "lateral_port_force_N", "steady_max")
        out.append((f"hybrid, 1 x noise: steady peak trocar-to-axis <= 0.05 mm{started}",
                    f"{e:.4f} mm", e <= 0.05))
        out.append((f"hybrid, 1 x noise: steady peak lateral port force <= 0.05 N{started}",
                    f"{f:.4f} N", f <= 0.05))
        o = _worst(H1, "rcm_point_offset_mm", "steady_max")
        out.append(("hybrid (F/T only), 1 x noise: steady peak distance x_rcm to trocar <= 0.3 mm "
                    "(not observable from the F/T, docs/axial_observability.md)", f"{o:.3f} mm", o <= 0.3))
    if HT1:
        o = _worst(HT1, "rcm_point_offset_mm", "steady_max")
        e, f = _worst(HT1, "rcm_error_mm", "steady_max"), _worst(HT1, "lateral_port_force_N", "steady_max")
        out.append(("hybrid + tracker along the shaft, 1 x noise: steady peak distance x_rcm to "
                    f"trocar <= 0.3 mm (lateral targets kept){started}",
                    f"{o:.3f} mm ({e:.4f} mm, {f:.4f} N)", o <= 0.3 and e <= 0.05 and f <= 0.05))
    if H1:
        k = _worst(H1, "K_env", "steady_max")
        if k is not None:
            out.append((f"K_env estimate within 10 % over the whole steady window{started}",
                        f"{100 * k:.1f} %", k <= 0.1))
    if H3 and a1:
        e3, ea = _worst(H3, "rcm_error_mm", "steady_max"), a1["rcm_error_mm"]["steady_max"]
        f3, fa = _worst(H3, "lateral_port_force_N", "steady_max"), a1["lateral_port_force_N"]["steady_max"]
        out.append(("hybrid at 3 x noise no worse than the paper's law at 1 x",
                    f"{e3:.4f} vs {ea:.4f} mm, {f3:.4f} vs {fa:.4f} N", e3 <= ea and f3 <= fa))
    for step in _rows(results, "stiffness_step", "hybrid", 1.0):
        if step["K_env"] and step["K_env"]["changes"]:
            settle = step["K_env"]["changes"][0]["settle_s"]
            stable = step["nan_free"] and step["rcm_error_mm"]["steady_max"] < 1.0
            out.append((f"after the K_env step (K0 {step['guess']:g} K): stable, estimate within "
                        "10 % within 5 s",
                        f"settles in {settle if settle is None else round(settle, 2)} s, steady peak "
                        f"error {step['rcm_error_mm']['steady_max']:.4f} mm",
                        stable and settle is not None and settle <= 5.0))
    for x in H1:
        if a1:
            ok = (x["rcm_error_mm"]["steady_max"] <= a1["rcm_error_mm"]["steady_max"]
                  and x["lateral_port_force_N"]["steady_max"] <= a1["lateral_port_force_N"]["steady_max"])
            out.append((f"K_env guessed {x['guess']:g} x the true wall: hybrid never worse than "
                        "the paper's law", f"{x['rcm_error_mm']['steady_max']:.4f} mm, "
                        f"{x['lateral_port_force_N']['steady_max']:.4f} N", ok))
    for x in results.get("extras", []):
        if x["kind"] == "tip_contact" and x["law"] == "hybrid" and x["contact"]:
            e = x["contact"]["rcm_error_mm_max"]
            c2 = x["case2_fraction_contact"]
            out.append((f"tip contact during breathing (K0 {x['guess']:g} K): case 2, RCM error "
                        "<= 0.1 mm during contact",
                        f"case 2 on {100 * c2:.1f} % of the contact, peak {e:.4f} mm", e <= 0.1))
    return [dict(target=t, measured=m, met=bool(ok)) for t, m, ok in out]


def _f(x, fmt):
    return "-" if x is None else format(x, fmt)


def _guess_cell(x) -> str:
    return "-" if x.get("guess") is None else f"{x['guess']:g}"


def comparison_markdown(r: dict) -> str:
    lines = ["## The controllers side by side (issues 10, 18)" + (" (quick)" if r["quick"] else ""), "",
             "Steady = the second half of each run; all figures from the logged signals "
             "(true trocar, true port force, true K_env). Every run on measured controller "
             "inputs and the identified payload (the defaults); the oracle row's tracker is "
             "stated perfect (the reference). K0/K: the observer's first guess of the wall "
             "(K_env_initial, B_env_initial) as a factor on the true one. K_env error: the "
             "largest relative error of the hybrid law's estimate over the whole steady window, "
             "leaving out 5 s after a change of the true K_env.", "",
             "| condition | noise (x Gamma) | law | K0/K | steady peak trocar-axis (mm) "
             "| steady RMS trocar-axis (mm) | steady peak x_rcm-trocar (mm) "
             "| steady peak lateral port force (N) | tip RMS error (mm) | K_env error (%) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for x in r["rows"]:
        k = x["K_env"]["steady_max"] if x["K_env"] else None
        lines.append(
            f"| {x['label']} | {x['noise']:g} | {x['law']} | {_guess_cell(x)} "
            f"| {x['rcm_error_mm']['steady_max']:.4f} "
            f"| {x['rcm_error_mm']['steady_rms']:.4f} | {x['rcm_point_offset_mm']['steady_max']:.3f} "
            f"| {x['lateral_port_force_N']['steady_max']:.4f} | {x['tip_error_mm']['rms']:.4f} "
            f"| {_f(None if k is None else 100 * k, '.1f')} |")
    if r.get("spread"):
        lines += ["", "Spread over the observer's first guess (largest minus smallest over "
                  "K0/K = " + ", ".join(f"{g:g}" for g in r.get("guesses", [])) + "):", "",
                  "| condition | noise (x Gamma) | law | trocar-axis (mm) | spread | "
                  "lateral port force (N) | spread | K_env error (%) | spread |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for x in r["spread"]:
            cells = []
            for _, metric, _ in SPREAD_FIGURES:
                d = x[metric]
                scale, fmt = (100.0, ".1f") if metric == "K_env" else (1.0, ".4f")
                cells.append(" / ".join(_f(None if v is None else scale * v, fmt) for v in d["values"]))
                cells.append(_f(None if d["spread"] is None else scale * d["spread"], fmt))
            lines.append(f"| {x['label']} | {x['noise']:g} | {x['law']} | " + " | ".join(cells) + " |")
    if r["extras"]:
        lines += ["", "| extra run (sine, 1 x noise) | law | K0/K | steady peak trocar-axis (mm) "
                  "| steady peak lateral port force (N) | contact: peak RCM error (mm) "
                  "| contact: case 2 |", "|---|---|---|---|---|---|---|"]
        for x in r["extras"]:
            c = x["contact"] or {}
            c2 = x["case2_fraction_contact"]
            lines.append(f"| tip contact 2 N, 6-12 s | {x['law']} | {_guess_cell(x)} "
                         f"| {x['rcm_error_mm']['steady_max']:.4f} "
                         f"| {x['lateral_port_force_N']['steady_max']:.4f} "
                         f"| {_f(c.get('rcm_error_mm_max'), '.4f')} "
                         f"| {_f(None if c2 is None else 100 * c2, '.1f')}{'' if c2 is None else ' %'} |")
    if r["targets"]:
        lines += ["", "| target (issues 10, 18) | measured | met |", "|---|---|---|"]
        for t in r["targets"]:
            lines.append(f"| {t['target']} | {t['measured']} | {'yes' if t['met'] else 'NO'} |")
    lines += ["", f"![RCM error of the controllers]({r['figure']})", ""]
    return "\n".join(lines)


def run_comparison(out_dir, quick: bool = False, workers: int = 1) -> dict:
    """The bench's comparison section: run it and append its table to bench.md."""
    print("controllers side by side (issue 10) ...", flush=True)
    results = compare_laws(out_dir, quick, workers)
    md = comparison_markdown(results)
    bench_md = Path(out_dir) / "bench.md"
    with bench_md.open("a") as f:
        f.write("\n" + md)
    print(md)
    return results


def main(argv=None) -> int:
    """``python -m rcm_drake.studies.compare_laws OUT_DIR [WORKERS] [--observed-set KEY=VALUE ...]``:
    the full comparison (as in ``rcm-drake bench``) alone, its rows in WORKERS processes
    (default 1); ``--observed-set`` an override of the observer's rows only."""
    args = list(sys.argv[1:] if argv is None else argv)
    observed = []
    while "--observed-set" in args:
        i = args.index("--observed-set")
        if i + 1 >= len(args):
            args = []
            break
        observed.append(args.pop(i + 1))
        args.pop(i)
    if not 1 <= len(args) <= 2 or (len(args) == 2 and not args[1].isdigit()):
        print("usage: python -m rcm_drake.studies.compare_laws OUT_DIR [WORKERS] [--observed-set KEY=VALUE ...]",
              file=sys.stderr)
        return 2
    results = compare_laws(args[0], False, int(args[1]) if len(args) == 2 else 1, observed)
    print(comparison_markdown(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
