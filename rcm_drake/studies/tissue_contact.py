"""The surgical tip tasks on tissue (issue 20): palpation, a slide, a retraction
(``diagrams/tissue_*_iiwa.yaml``), each with the paper's law and the hybrid law, each
run twice with the same noise realisation: as written, and with the tip held at its
start (``tip_trajectory.kind=hold``: the tissue is there, the tip stays clear of it).

What the contact costs the RCM, from the signals only (true trocar, measured robot,
true tip force): over the samples where the tip touches (|f_tip| > 0 in the contact
run), the largest RCM error of each run, their difference, and the largest
sample-by-sample difference ``max |e_contact(t) - e_free(t)|``; and the case
selector's figures contact by contact (:func:`rcm_drake.analysis.metrics.contact_event_metrics`).

``run_study(out_dir)`` writes ``tissue_contact.json``, ``tissue_contact.md`` and one
figure per task, ``tissue_<task>.png`` (true tip force, the selected case and the
test's decision, the RCM error with and without the contact), for the paper's law.
"""
import csv
import json
import time
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rcm_drake.analysis import metrics as M
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario

__all__ = ["TASKS", "LAWS", "run_pair", "pair_metrics", "run_study", "study_markdown", "figure_task",
           "over_seeds", "over_seeds_markdown", "selector_targets_figure"]

#: (key, scenario file stem, label)
TASKS = (
    ("palpation", "tissue_palpation_iiwa", "palpation: 4 mm into moving tissue, held 2.5 s"),
    ("slide", "tissue_slide_iiwa", "slide: 3 mm deep, 20 mm across in 2 s"),
    ("retraction", "tissue_retraction_iiwa", "retraction: an organ's side pushed 4 mm aside"),
)
LAWS = ("adaptive", "hybrid")
#: The no-contact twin of a task: the tip holds its start, clear of the tissue.
NO_CONTACT = "tip_trajectory.kind=hold"


def run_pair(stem: str, law: str, noise: float = 1.0, seed: int = 0, extra=()):
    """The task's run and its no-contact twin (same seed): (signals, signals, wall s)."""
    common = [f"controller={law}", f"sensor.noise_scale={noise}", f"sensor.seed={seed}", *extra]
    t0 = time.perf_counter()
    out = []
    for more in ([], [NO_CONTACT]):
        s = load_scenario(DIAGRAMS_DIR / f"{stem}.yaml", overrides=common + more)
        out.append(run_scenario(s, figures=False, replay=False).signals)
    return out[0], out[1], time.perf_counter() - t0


def pair_metrics(contact: dict, free: dict) -> dict:
    """The contact's cost to the RCM (mm, over the contact samples) and the selector's
    figures (the contact run's events and reduction; the twin's case changes)."""
    mask = M.tip_force_N(contact) > M.CONTACT_THRESHOLD_N
    e_c = M.rcm_error_m(contact) * 1e3
    e_f = M.rcm_error_m(free) * 1e3
    n = min(e_c.size, e_f.size)
    mask, e_c, e_f = mask[:n], e_c[:n], e_f[:n]
    max_c, max_f = float(np.max(e_c[mask])), float(np.max(e_f[mask]))
    return M._clean({
        "rcm_error_contact_max_mm": max_c,
        "rcm_error_free_max_mm": max_f,
        "rcm_error_max_difference_mm": max_c - max_f,
        "rcm_error_max_relative": (max_c - max_f) / max_f,
        "rcm_error_samplewise_max_difference_mm": float(np.max(np.abs(e_c - e_f)[mask])),
        "tip_force_peak_N": float(np.max(M.tip_force_N(contact))),
        "events": M.contact_event_metrics(contact),
        "summary": M.contact_event_summary(contact),
        "free_case_changes": M.case_changes(free),
    })


def run_study(out_dir, noise: float = 1.0, seed: int = 0, laws=LAWS, tasks=TASKS, progress: bool = True,
              extra=()):
    """Every task with every law (and its twin); writes the JSON, the markdown table and
    the figures into ``out_dir``. ``extra``: scenario overrides of every run (``--set``
    form). Returns the results dict."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = {"noise_scale": noise, "seed": seed, "overrides": list(extra), "rows": []}
    for key, stem, label in tasks:
        for law in laws:
            contact, free, wall = run_pair(stem, law, noise, seed, extra)
            row = {"task": key, "scenario": stem, "label": label, "law": law, "wall_s": wall,
                   **pair_metrics(contact, free)}
            results["rows"].append(row)
            if progress:
                print(f"{key:10s} {law:8s} RCM error max {row['rcm_error_contact_max_mm']:.3f} mm "
                      f"(free {row['rcm_error_free_max_mm']:.3f}), {wall:.0f} s", flush=True)
            if law == laws[0]:
                figure_task(contact, free, f"{label} ({law}, {noise:g} x Gamma noise)",
                            out / f"tissue_{key}.png")
    (out / "tissue_contact.json").write_text(json.dumps(results, indent=1, allow_nan=False) + "\n")
    (out / "tissue_contact.md").write_text(study_markdown(results))
    return results


def study_markdown(results: dict) -> str:
    """The study's table (one row per task and law) and the selector's per-contact figures."""
    lines = [f"Tip tasks on tissue, {results['noise_scale']:g} x Gamma noise, seed {results['seed']}: "
             "RCM error over the contact samples, with the contact and in the no-contact twin.", "",
             "| task | law | peak tip force (N) | RCM error, contact (mm) | no contact (mm) | difference (mm) "
             "| relative | largest sample-wise difference (mm) | onset (ms) | release (ms) | onset / release "
             "from 0.1 N (ms) | wrong case, during / after |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]

    def ms(v):
        return "-" if v is None else f"{1e3 * v:.0f}"

    for r in results["rows"]:
        ev = r["events"][0] if r["events"] else {}
        lines.append(
            f"| {r['task']} | {r['law']} | {r['tip_force_peak_N']:.2f} | {r['rcm_error_contact_max_mm']:.3f} "
            f"| {r['rcm_error_free_max_mm']:.3f} | {r['rcm_error_max_difference_mm']:+.3f} "
            f"| {100 * r['rcm_error_max_relative']:+.1f} % | {r['rcm_error_samplewise_max_difference_mm']:.3f} "
            f"| {ms(ev.get('onset_delay_s'))} | {ms(ev.get('release_delay_s'))} "
            f"| {ms(ev.get('onset_delay_resolved_s'))} / {ms(ev.get('release_delay_resolved_s'))} "
            f"| {100 * ev.get('wrong_during', 0):.1f} % / {100 * (ev.get('wrong_after') or 0):.1f} % |")
    return "\n".join(lines) + "\n"


def figure_task(contact: dict, free: dict, title: str, path) -> Path:
    """Three panels: the true tip force (|f| and its components), the selected case with
    the test's decision and the criterion's vote, the RCM error with and without the
    contact."""
    t = np.asarray(contact["t"]).ravel()
    fig = Figure(figsize=(8.0, 7.0))
    FigureCanvasAgg(fig)
    ax = fig.subplots(3, 1, sharex=True)
    f = np.asarray(contact["f_tip_W"])
    for i, c in enumerate("xyz"):
        ax[0].plot(t, f[:, i], lw=0.8, label=f"f_tip {c}")
    ax[0].plot(t, M.tip_force_N(contact), "k", lw=1.2, label="|f_tip| (Drake's contact)")
    ax[0].set_ylabel("true tip force [N]")
    ax[0].legend(fontsize=7, ncol=4, loc="upper right")
    ax[1].plot(t, np.asarray(contact["case"]).ravel(), "k", lw=1.2, label="selected case")
    for name, style, label in (("tip_force_present", "C3--", "test: tip force present (+1)"),
                               ("gamma_case", "C0:", "criterion's case")):
        if name in contact:
            v = np.asarray(contact[name]).ravel()
            ax[1].plot(t, v + (1.0 if name == "tip_force_present" else 0.0), style, lw=1.0, label=label)
    truth = np.where(M.tip_force_N(contact) > M.CONTACT_THRESHOLD_N, 2.0, 1.0)
    ax[1].fill_between(t, 1.0, truth, color="C1", alpha=0.2, step="post", label="true: tip touches")
    ax[1].set_ylabel("case")
    ax[1].set_yticks([1, 2])
    ax[1].legend(fontsize=7, ncol=2, loc="upper right")
    n = min(t.size, np.asarray(free["t"]).size)
    ax[2].plot(t[:n], 1e3 * M.rcm_error_m(free)[:n], "C7", lw=1.0, label="no contact (tip held)")
    ax[2].plot(t, 1e3 * M.rcm_error_m(contact), "C3", lw=1.0, label="with the contact")
    ax[2].set_ylabel("RCM error [mm]")
    ax[2].set_xlabel("t [s]")
    ax[2].legend(fontsize=7, loc="upper right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return Path(path)


def over_seeds(results_csv, group_by, metrics) -> list[dict]:
    """A sweep's rows (results.csv) grouped by the values of ``group_by`` (column
    names), each metric reduced over the group's seeds to its median and WORST (the
    largest; a missing value, e.g. a release never detected, makes the worst None) and
    the number of runs: for targets that must hold in every seed."""
    with open(results_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    groups = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in group_by), []).append(r)
    out = []
    for key, members in groups.items():
        entry = dict(zip(group_by, key), runs=len(members),
                     ok=sum(r["status"] == "ok" for r in members))
        for m in metrics:
            values = [r.get(m, "") for r in members]
            numbers = [float(v) for v in values if v not in ("", None)]
            entry[m] = {"median": float(np.median(numbers)) if numbers else None,
                        "worst": (max(numbers) if numbers and len(numbers) == len(values) else None)}
        out.append(entry)
    return out


def over_seeds_markdown(results_csv, group_by, metrics, labels=None) -> str:
    """:func:`over_seeds` as a markdown table: median / worst per metric."""
    labels = labels or {}
    head = [labels.get(k, k) for k in group_by] + ["runs (ok)"] + [labels.get(m, m) for m in metrics]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in over_seeds(results_csv, group_by, metrics):
        cells = [e[k] for k in group_by] + [f"{e['runs']} ({e['ok']})"]
        for m in metrics:
            md, worst = e[m]["median"], e[m]["worst"]
            cells.append(f"{_fmt(md)} / {_fmt(worst) if worst is not None else 'none (some run: no value)'}")
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.4g}"


#: The selector's studies (diagrams/sweeps/) and how their rows are told apart.
TARGET_SWEEPS = (
    ("contact_force_noise", ("external_forces", "sensor.noise_scale")),
    ("noise_monte_carlo", ("sensor.noise_scale",)),
    ("tissue_palpation_mc", ("sensor.noise_scale",)),
    ("tissue_slide_mc", ("sensor.noise_scale",)),
    ("tissue_retraction_mc", ("sensor.noise_scale",)),
)


def _nan(v) -> float:
    return np.nan if v is None else float(v)


def _label(name, entry):
    noise = float(entry["sensor.noise_scale"])
    if name == "contact_force_noise":
        force = json.loads(entry["external_forces"])[0]["force_W"][1]
        return f"{force:g} N", noise
    if name == "noise_monte_carlo":
        return "2 N", noise
    return name.split("_")[1], noise


def selector_targets_figure(sweeps_dir, path) -> Path:
    """The issue's targets against the studies' worst seed: wrong-case fraction (any
    contact; and with contacts under 0.1 N counted either way), onset and release delay
    (from the first and last sample with any tip force), per contact and noise level
    (1 and 3 x Gamma), from each sweep's results.csv under ``sweeps_dir``."""
    metrics = ("wrong_case_fraction", "selector.wrong_case_resolved_fraction",
               "selector.onset_delay_max_s", "selector.release_delay_max_s")
    bars = {1.0: [], 3.0: []}
    for name, keys in TARGET_SWEEPS:
        csv_path = Path(sweeps_dir) / name / "results.csv"
        if not csv_path.exists():
            continue
        for e in over_seeds(csv_path, list(keys), list(metrics)):
            label, noise = _label(name, e)
            if noise in bars:
                bars[noise].append((label, {m: e[m]["worst"] for m in metrics}))
    for rows in bars.values():  # scripted contacts by force, then the tissue tasks
        rows.sort(key=lambda r: (0, float(r[0][:-2])) if r[0].endswith(" N") else (1, 0.0))
    fig = Figure(figsize=(10.0, 6.5))
    FigureCanvasAgg(fig)
    ax = fig.subplots(2, 2)
    for col, noise in enumerate((1.0, 3.0)):
        rows = bars[noise]
        x = np.arange(len(rows))
        labels = [r[0] for r in rows]
        wrong = [100 * _nan(r[1]["wrong_case_fraction"]) for r in rows]
        resolved = [100 * _nan(r[1]["selector.wrong_case_resolved_fraction"]) for r in rows]
        a = ax[0, col]
        a.bar(x - 0.2, wrong, 0.4, label="any contact counts")
        a.bar(x + 0.2, resolved, 0.4, label="contacts under 0.1 N: either case")
        a.axhline(0.5 if noise == 1.0 else 2.0, color="C3", ls="--", lw=1, label="target")
        a.set_xticks(x, labels)
        a.set_ylabel("wrong case, worst of 20 seeds [%]")
        a.set_title(f"{noise:g} x Gamma noise", fontsize=10)
        a.legend(fontsize=7)
        b = ax[1, col]
        onset = [1e3 * _nan(r[1]["selector.onset_delay_max_s"]) for r in rows]
        release = [1e3 * _nan(r[1]["selector.release_delay_max_s"]) for r in rows]
        b.bar(x - 0.2, onset, 0.4, label="onset (from the first touch)")
        b.bar(x + 0.2, release, 0.4, label="release (from the force's end; < 0: before it)")
        if noise == 1.0:
            b.axhline(50, color="C3", ls="--", lw=1, label="targets: onset 50, release 150 ms")
            b.axhline(150, color="C3", ls=":", lw=1)
        b.axhline(0, color="k", lw=0.5)
        b.set_xticks(x, labels)
        b.set_ylabel("delay, worst of 20 seeds [ms]")
        b.legend(fontsize=7)
    fig.suptitle("Case selector: scripted contacts (0.5-3 N) and tissue contacts, breathing 2 cm p-p, "
                 "tare, 20 Hz low-pass", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return Path(path)
