"""Run and sweep reports: one ``index.html`` per folder that shows a run (or a
sweep) at a glance.

A run's page: the scenario in words, the metrics table with units, the
supervisor's and the sensor's events (each time links into the replay at that
moment), the figures, the block diagram as a picture, a link to the replay and
to every file of the folder. A sweep's page: its ``summary.md`` (rendered),
``results.csv`` as a table with a link per run, and its figures.

Pages are plain HTML with inline CSS, no script and no network: every link
is relative to the folder, so the folder can be moved or zipped whole.
"""
from __future__ import annotations

import csv
import html
import json
import math
import re
from pathlib import Path

from rcm_drake.outputs.figures import FIGURES
from rcm_drake.plant.robots import robot_label
from rcm_drake.scenario import Scenario

# --------------------------------------------------------------------------------------
# The scenario in words
# --------------------------------------------------------------------------------------


def _get(obj, dotted: str, default=None):
    for part in dotted.split("."):
        if obj is None or not hasattr(obj, part):
            return default
        obj = getattr(obj, part)
    return obj


def _num(x, digits: int = 3) -> str:
    """A number the way a person writes it: 3 significant digits, no trailing zeros."""
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(x):
        return str(x)
    if x == 0:
        return "0"
    if abs(x) >= 1e5 or abs(x) < 1e-3:
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}" if abs(x) < 10 ** digits else f"{x:.0f}"


def _vec(v, scale=1.0) -> str:
    return "[" + ", ".join(_num(scale * float(x)) for x in v) + "]"


def _uniform(v) -> str:
    """'500' for [500, 500, 500], else the vector."""
    v = [float(x) for x in v]
    return _num(v[0]) if v and all(x == v[0] for x in v) else _vec(v)


CONTROLLER_WORDS = {
    "adaptive": "the force-adaptive RCM controller (projected admittance law)",
    "fixed_rcm": "the classic fixed-RCM controller (the baseline: the RCM is held where it started)",
}


def describe_scenario(s: Scenario) -> list[str]:
    """The scenario as a few plain sentences (the report's first section)."""
    out = []
    controller = s.controller
    words = CONTROLLER_WORDS.get(controller, f"the {controller} controller")
    gains = []
    if controller == "adaptive" and _get(s, "gains.K_adm") is not None:
        gains.append(f"K_adm = {_num(s.gains.K_adm)} m/(N s)")
    if controller == "fixed_rcm" and _get(s, "gains.K_rcm") is not None:
        gains.append(f"K_rcm = {_num(s.gains.K_rcm)} 1/s")
    source = {"local": "the project's offline model",
              "drake_models": "Drake's model"}.get(_get(s, "robot_source"), "")
    out.append(f"Robot {robot_label(s.robot)}" + (f" ({source})" if source else "")
               + f" under {words}" + (f", {', '.join(gains)}" if gains else "") + ". "
               + f"{_num(s.duration_s)} s simulated, control every "
               + f"{_num(1e3 * s.control_period_s)} ms"
               + (f", plant step {_num(1e3 * s.plant.time_step)} ms"
                  if _get(s, "plant.time_step") else "") + ".")
    m = s.trocar_motion
    if m.kind == "sine":
        out.append(f"The patient breathes: the trocar moves sinusoidally, "
                   f"{_num(2e3 * m.amplitude_m)} mm peak to peak at {_num(m.frequency_hz)} Hz "
                   f"along {_vec(m.direction_W)}, from t = {_num(m.start_s)} s.")
    elif m.kind == "step":
        out.append(f"The trocar steps {_num(1e3 * m.amplitude_m)} mm along "
                   f"{_vec(m.direction_W)} at t = {_num(m.start_s)} s "
                   f"(rise {_num(1e3 * m.rise_s)} ms).")
    else:
        out.append("The trocar stays still.")
    tip = s.tip_trajectory
    if tip.kind == "circle":
        out.append(f"The instrument tip follows a circle of radius {_num(1e3 * tip.radius_m)} mm, "
                   f"one turn per {_num(tip.period_s)} s, from t = {_num(tip.start_s)} s.")
    elif tip.kind == "line":
        out.append(f"The instrument tip moves back and forth over {_num(1e3 * tip.length_m)} mm "
                   f"along {_vec(tip.direction_W)}, period {_num(tip.period_s)} s.")
    elif tip.kind == "waypoints":
        out.append(f"The instrument tip moves through {len(tip.waypoints)} waypoints (offsets from its "
                   f"start, minimum-jerk legs), the last at t = {_num(tip.waypoints[-1].at_s)} s.")
    else:
        out.append("The instrument tip holds its start position.")
    ins, env = s.instrument, s.environment
    out.append(f"Abdominal wall: stiffness K_env = {_uniform(env.K_env)} N/m, damping "
               f"B_env = {_uniform(env.B_env)} N s/m per world axis"
               + (f", seal friction {_num(env.seal_damping)} N s/m"
                  if _get(env, "seal_damping") else "")
               + f". Instrument: {_num(1e3 * ins.length_m)} mm long, radius "
               f"{_num(1e3 * ins.radius_m)} mm, {_num(1e3 * ins.mass_kg)} g, the RCM at "
               f"eta0 = {_num(ins.eta0)} of its length from the proximal end.")
    for block in _get(s, "tissue") or []:
        out.append(f"Tissue {block.name or 'block'}: a compliant hydroelastic box "
                   f"{_vec([1e3 * x for x in block.size_m])} mm, modulus "
                   f"{_num(1e-3 * block.hydroelastic_modulus_Pa)} kPa, friction {_num(block.friction)}, "
                   + ("moving with the patient" if block.moves_with_patient else "fixed")
                   + "; the tip's force on it comes from Drake's contact.")
    for f in s.external_forces or []:
        mag = math.sqrt(sum(float(x) ** 2 for x in f.force_W))
        out.append(f"A scripted force of {_num(mag)} N ({_vec(f.force_W)} N) acts at the "
                   f"{'tip' if f.at == 'tip' else 'port'} from {_num(f.start_s)} s to "
                   f"{_num(f.end_s)} s" + (" (tissue contact: case 2)" if f.at == "tip" else "")
                   + ".")
    sensor = s.sensor
    if _get(sensor, "enabled"):
        faults = len(sensor.dropouts) + len(sensor.nonfinite_bursts)
        out.append(f"F/T sensor model: noise x{_num(sensor.noise_scale)} of an ATI Gamma "
                   f"SI-65-5 (seed {sensor.seed}), quantisation and range"
                   + (f", {faults} injected fault(s)" if faults else "") + ".")
    else:
        out.append("The F/T sensor is ideal (no noise, no quantisation).")
    extras = []
    if _get(s, "estimator.tare_s"):
        extras.append(f"start-up tare over {_num(s.estimator.tare_s)} s")
    if _get(s, "filter.cutoff_hz") and math.isfinite(s.filter.cutoff_hz):
        extras.append(f"{_num(s.filter.cutoff_hz)} Hz low-pass on the RCM force estimate"
                      + (" (lower in case 2, to the case-1 noise)" if s.filter.case2_noise_matched
                         and _get(s, "sensor.enabled") else ""))
    if _get(s, "selector.dwell_s"):
        extras.append(f"{_num(1e3 * s.selector.dwell_s)} ms dwell on the paper's case criterion")
    if _get(s, "selector.tip_force_test"):
        extras.append("a sequential test for a tip force (case 2 while it finds one)")
    if extras:
        out.append("Signal path: " + ", ".join(extras) + ".")
    sup = _get(s, "supervisor")
    if sup is not None and _get(sup, "enabled", True):
        out.append(f"Safety supervisor on: RCM speed cap {_num(1e3 * sup.max_rcm_speed)} mm/s, "
                   f"port force limit {_num(sup.port_force_limit_N)} N, tip force limit "
                   f"{_num(sup.tip_force_limit_N)} N"
                   + (", holds the robot on sensor faults" if _get(sup, "hold_on_fault") else "")
                   + ".")
    elif sup is not None:
        out.append("Safety supervisor off.")
    return out


# --------------------------------------------------------------------------------------
# Metrics with units
# --------------------------------------------------------------------------------------

#: Statistic metrics ({max, rms, steady_max}): key -> (what, unit).
STAT_METRICS = {
    "rcm_error_mm": ("RCM error: trocar centre to the shaft axis", "mm"),
    "rcm_point_offset_mm": ("trocar centre to the controller's RCM point x_rcm", "mm"),
    "port_force_N": ("true port force |f_port|", "N"),
    "tip_error_mm": ("tip position error |x_ins - x_ins_desired|", "mm"),
    "tip_velocity_error_mm_s": ("tip velocity error", "mm/s"),
    "f_rcm_estimate_error_N": ("RCM force estimate error, lateral |P (f_rcm_hat - f_port)|", "N"),
    "f_ins_estimate_error_N": ("tip force estimate error, lateral |P (f_ins_hat - f_tip)|", "N"),
}
#: Single-number metrics: key -> (what, unit).
SCALAR_METRICS = {
    "rcm_error_amplitude_mm": ("steady amplitude of the signed lateral RCM error", "mm"),
    "case2_fraction": ("fraction of samples in case 2 (tip contact)", "-"),
    "real_time_factor": ("simulated s per wall s", "x"),
    "sim_s": ("simulated time", "s"),
    "wall_s": ("wall time of the simulation", "s"),
    "n_samples": ("logged samples", "-"),
    "steady_fraction": ("steady window: last fraction of the run", "-"),
    "nan_free": ("every logged signal finite (injected faults excepted)", "-"),
}
#: Mappings of single numbers: key -> (what, unit).
GROUP_METRICS = {
    "inputs": ("what the controller had (measured, or the ideal choices listed)", ""),
    "eta": ("eta: the RCM point's place along the shaft (0 at x_ee, 1 at x_ins)", "-"),
    "contact": ("scripted tip contact", ""),
    "control_tick_us": ("the controller's wall time per control tick (its Python blocks and the "
                        "Drake calls they make, not the plant): count, percentiles, the period "
                        "and the fraction of ticks over it", "us"),
}
SKIP_METRICS = {"events", "t_start_s", "t_end_s", "non_finite_signals"}


ACCELERATION_WORDS = {
    "servo": "derived from the controller's own commands through a model of the joint servo",
    "command": "the command's own acceleration",
    "velocity": "a filtered difference of the measured velocity",
    "true": "the plant's true accelerations",
}


def describe_inputs(record: dict | None) -> str | None:
    """The controller's inputs (metrics.json ``inputs``) as one sentence."""
    if not record:
        return None
    if record.get("mode") == "measured":
        joints = ("measured joint signals (quantised positions, the driver's filtered "
                  "velocity), accelerations " + ACCELERATION_WORDS.get(record.get("acceleration"),
                                                                    str(record.get("acceleration"))))
    else:
        joints = "the plant's TRUE joint state and accelerations (controller_inputs.mode: ideal"
        joints += f", over LCM from {record['truth_channel']})" if record.get("truth_channel") else ")"
    payload = ("the payload identified from static poses" if record.get("payload") == "identified"
               else "the simulated payload exactly (payload.source: model)")
    ft = "the F/T sensor model's readings" if record.get("ft_sensor") == "model" else "noise-free F/T readings"
    text = f"Controller inputs: {joints}; {ft}; {payload}"
    tracker = record.get("tracker")
    if tracker:
        text += ("; a trocar tracker with latency {} s, position noise {} m per frame, frame "
                 "period {} s{}").format(_num(tracker.get("latency_s")), _num(tracker.get("position_noise_m")),
                                         _num(tracker.get("frame_period_s")),
                                         " (perfect)" if tracker.get("perfect") else "")
    return text + "."


def inputs_badge(record: dict | None) -> str:
    """The badge of a run that used anything ideal or an oracle (empty otherwise)."""
    if not record or not record.get("ideal"):
        return ""
    items = "".join(f"<li>{html.escape(x)}</li>" for x in record["ideal"])
    return ('<div class="badge-ideal" id="ideal-inputs"><strong>Ideal or oracle inputs</strong>: '
            "this run's controller had more than a real robot and sensor give:"
            f"<ul>{items}</ul></div>")


def unit_of(key: str) -> str:
    """The unit a metric's name ends with (the project's naming rule)."""
    for suffix, unit in (("_mm_s", "mm/s"), ("_mm", "mm"), ("_N", "N"), ("_s", "s"),
                         ("_hz", "Hz"), ("_fraction", "-")):
        if key.endswith(suffix):
            return unit
    return ""


def _table(header, rows, cls="") -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "\n".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return (f'<table class="{cls}"><thead><tr>{head}</tr></thead>\n'
            f"<tbody>\n{body}\n</tbody></table>")


def metrics_tables(metrics: dict) -> str:
    stat_rows, other_rows = [], []
    for key, value in metrics.items():
        if key in SKIP_METRICS:
            continue
        if isinstance(value, dict) and set(value) >= {"max", "rms"}:
            what, unit = STAT_METRICS.get(key, (key, unit_of(key)))
            stat_rows.append([f"<code>{html.escape(key)}</code>", html.escape(what),
                              html.escape(unit), _num(value.get("max")), _num(value.get("rms")),
                              _num(value.get("steady_max"))])
        elif isinstance(value, dict):
            what, unit = GROUP_METRICS.get(key, ("", ""))
            for sub, v in value.items():
                if isinstance(v, (dict, list)):
                    v = json.dumps(v)
                other_rows.append([f"<code>{html.escape(key)}.{html.escape(str(sub))}</code>",
                                   html.escape(what), html.escape(unit_of(str(sub)) or unit),
                                   html.escape(_num(v)) if not isinstance(v, str)
                                   else html.escape(v)])
        elif value is None:
            what, unit = SCALAR_METRICS.get(key, ("", unit_of(key)))
            other_rows.append([f"<code>{html.escape(key)}</code>", html.escape(what),
                               html.escape(unit), "none"])
        elif isinstance(value, list):
            other_rows.append([f"<code>{html.escape(key)}</code>", "", "",
                               html.escape(json.dumps(value))])
        else:
            what, unit = SCALAR_METRICS.get(key, ("", unit_of(key)))
            other_rows.append([f"<code>{html.escape(key)}</code>", html.escape(what),
                               html.escape(unit), html.escape(_num(value))])
    out = _table(["metric", "what", "unit", "max", "rms", "steady max"], stat_rows, "metrics")
    steady = metrics.get("steady_fraction")
    if isinstance(steady, (int, float)):
        out += (f'\n<p class="note">steady max: the largest value over the last '
                f"{_num(100 * steady)} % of the run.</p>\n")
    out += _table(["metric", "what", "unit", "value"], other_rows, "metrics")
    return out


def at_a_glance(metrics: dict) -> str:
    """The few numbers a reader looks at first."""
    def stat(key, field="steady_max"):
        v = metrics.get(key)
        return v.get(field) if isinstance(v, dict) else None

    items = [("RCM error, steady max", stat("rcm_error_mm"), "mm"),
             ("port force, max", stat("port_force_N", "max"), "N"),
             ("tip error, max", stat("tip_error_mm", "max"), "mm"),
             ("RCM force estimate error, rms", stat("f_rcm_estimate_error_N", "rms"), "N"),
             ("events", len(metrics.get("events") or []), ""),
             ("real-time factor", metrics.get("real_time_factor"), "x"),
             ("control tick, p99", (metrics.get("control_tick_us") or {}).get("p99"), "us")]
    cells = "".join(f'<div class="kv"><div class="v">{html.escape(_num(v))}'
                    f'<span class="u"> {html.escape(u)}</span></div>'
                    f'<div class="k">{html.escape(k)}</div></div>'
                    for k, v, u in items if v is not None)
    return f'<div class="glance">{cells}</div>'


def tick_cost_sentence(tick: dict | None) -> str | None:
    """metrics.json's ``control_tick_us`` as one sentence (None without it)."""
    if not tick or not tick.get("count"):
        return None
    over = tick.get("over_budget")
    return (f"Controller cost per control tick ({tick['count']} ticks): p50 {_num(tick.get('p50'))} us, "
            f"p99 {_num(tick.get('p99'))} us, max {_num(tick.get('max'))} us against a period of "
            f"{_num(tick.get('period_us'))} us; {_num(100 * over if over is not None else None)} % "
            "of the ticks over it. The wall time of the controller's Python blocks and the "
            "Drake calls they make, not the plant's; on a shared machine the max includes "
            "the process being descheduled.")


def events_table(events: list, replay: bool) -> str:
    if not events:
        return "<p>No events: the supervisor and the sensor raised no flag.</p>"
    rows = []
    for e in events:
        t = float(e.get("t", float("nan")))
        when = f"{t:.3f} s"
        if replay and math.isfinite(t):
            when = f'<a href="replay.html#t={t:.3f}">{when}</a>'
        rows.append([when, html.escape(str(e.get("event", ""))),
                     html.escape(str(e.get("reason", "")))])
    return _table(["t", "event", "reason"], rows, "events")


# --------------------------------------------------------------------------------------
# Pages
# --------------------------------------------------------------------------------------

_CSS = """
body { font: 15px/1.45 system-ui, sans-serif; color: #1d1d1f; margin: 0; background: #fafafa; }
main { max-width: 1100px; margin: 0 auto; padding: 16px 24px 48px; }
h1 { font-size: 22px; margin: 8px 0 4px; } h2 { font-size: 18px; margin: 28px 0 8px; }
.sub { color: #555; margin: 0 0 12px; }
.buttons a { display: inline-block; margin: 4px 8px 4px 0; padding: 6px 12px; border-radius: 6px;
  background: #1f5fbf; color: white; text-decoration: none; font-weight: 600; }
.buttons a.plain { background: #e6e9ef; color: #1d1d1f; font-weight: 400; }
table { border-collapse: collapse; margin: 6px 0 10px; background: white; font-size: 13.5px; }
th, td { border: 1px solid #d8dbe0; padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: #eef1f5; } td:nth-child(n+4) { font-variant-numeric: tabular-nums; }
table.results td { white-space: nowrap; }
.note { color: #555; font-size: 13px; margin: 2px 0 10px; }
figure { margin: 10px 0 18px; } figure img { max-width: 100%; border: 1px solid #d8dbe0;
  background: white; } figcaption { color: #444; font-size: 13px; }
.glance { display: flex; flex-wrap: wrap; gap: 10px; margin: 8px 0 4px; }
.glance .kv { background: white; border: 1px solid #d8dbe0; border-radius: 8px; padding: 6px 12px;
  min-width: 120px; } .glance .v { font-size: 20px; font-weight: 600; }
.glance .u { font-size: 13px; font-weight: 400; color: #555; } .glance .k { font-size: 12.5px; color: #555; }
.figures { display: grid; grid-template-columns: repeat(auto-fill, minmax(480px, 1fr)); gap: 14px; }
.figures figure { margin: 0; }
.badge-ideal { background: #fff4e5; border: 2px solid #c25e00; border-radius: 8px; color: #6b3400;
  padding: 6px 12px; margin: 8px 0; } .badge-ideal ul { margin: 4px 0 0; }
ul.scenario li { margin: 3px 0; }
img.diagram { width: 100%; max-height: 640px; object-fit: contain; }
.ok { color: #17703a; } .failed, .unstable { color: #b3261e; font-weight: 600; }
pre { background: #f1f3f6; padding: 8px; overflow-x: auto; font-size: 12.5px; }
code { font-size: 12.5px; }
"""


def _page(title: str, body: str) -> str:
    return (f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n"
            f"<body>\n<main>\n{body}\n</main>\n</body>\n</html>\n")


def _figure_captions() -> dict:

    return {name: (make.__doc__ or name).strip().split("\n\n")[0].replace("\n", " ")
            for name, make in FIGURES.items()}


def _figures_html(folder: Path, captions: dict | None = None) -> str:
    captions = captions or {}
    order = {name: i for i, name in enumerate(captions)}
    pngs = sorted(folder.glob("*.png"), key=lambda p: (order.get(p.stem, len(order)), p.name))
    if not pngs:
        return "<p>No figures in this folder.</p>"
    return '<div class="figures">' + "\n".join(
        f'<figure><a href="{html.escape(p.name)}"><img src="{html.escape(p.name)}" '
        f'alt="{html.escape(p.stem)}"></a><figcaption><code>{html.escape(p.name)}</code>: '
        f'{html.escape(captions.get(p.stem, ""))}</figcaption></figure>'
        for p in pngs) + "</div>"


def _files_html(folder: Path) -> str:
    items = [f'<a class="plain" href="{html.escape(p.name)}">{html.escape(p.name)}</a>'
             for p in sorted(folder.iterdir()) if p.is_file() and p.name != "index.html"]
    return '<p class="buttons">' + " ".join(items) + "</p>"


def run_title(s: Scenario) -> str:
    return f"{robot_label(s.robot)}, {s.controller} controller"


def write_run_report(out_dir: Path, scenario: Scenario, metrics: dict | None = None) -> Path:
    """Write ``out_dir/index.html`` from the scenario and the metrics (read
    from ``metrics.json`` when not given) and the files already in the folder
    (figures, replay.html, diagram.svg / diagram.dot). Returns its path."""
    out_dir = Path(out_dir)
    if metrics is None:
        metrics = json.loads((out_dir / "metrics.json").read_text())
    replay = (out_dir / "replay.html").exists()
    parts = [f"<h1>rcm-drake run: {html.escape(run_title(scenario))}</h1>",
             f'<p class="sub">folder <code>{html.escape(out_dir.name)}</code> &middot; '
             f"{_num(metrics.get('sim_s'))} s simulated in {_num(metrics.get('wall_s'))} s "
             f"wall time</p>"]
    buttons = []
    if replay:
        buttons.append('<a href="replay.html">Open the 3-D replay</a>')
    buttons.append('<a class="plain" href="scenario.yaml">scenario.yaml</a>')
    buttons.append('<a class="plain" href="metrics.json">metrics.json</a>')
    parts.append('<p class="buttons">' + " ".join(buttons) + "</p>")
    if not replay:
        parts.append('<p class="note">No replay in this run (output.replay: false or '
                     "--no-replay).</p>")

    parts.append(inputs_badge(metrics.get("inputs")))
    parts.append(at_a_glance(metrics))
    parts.append("<h2>Scenario</h2>")
    sentences = describe_scenario(scenario)
    inputs = describe_inputs(metrics.get("inputs"))
    if inputs:
        sentences.append(inputs)
    parts.append('<ul class="scenario">' + "".join(
        f"<li>{html.escape(sentence)}</li>" for sentence in sentences) + "</ul>")
    parts.append('<p class="note">Reproduce: <code>rcm-drake run scenario.yaml --out DIR'
                 "</code> (the scenario as resolved, every default written out).</p>")

    parts.append("<h2>Metrics</h2>")
    parts.append(metrics_tables(metrics))

    tick = tick_cost_sentence(metrics.get("control_tick_us"))
    if tick:
        parts.append(f'<p class="note" id="control-tick">{html.escape(tick)}</p>')

    parts.append("<h2>Events</h2>")
    parts.append(events_table(metrics.get("events") or [], replay))

    parts.append("<h2>Figures</h2>")
    parts.append(_figures_html(out_dir, _figure_captions()))

    parts.append("<h2>Block diagram</h2>")
    if (out_dir / "diagram.svg").exists():
        parts.append('<figure><a href="diagram.svg"><img class="diagram" src="diagram.svg" '
                     'alt="block diagram"></a><figcaption>The closed-loop Drake diagram '
                     '(two levels deep; click for full size). Text form: '
                     '<a href="diagram.dot">diagram.dot</a>.</figcaption></figure>')
    elif (out_dir / "diagram.dot").exists():
        parts.append('<p>Graphviz (<code>dot</code>) was not installed when this run was '
                     'written, so there is no picture: the diagram is in '
                     '<a href="diagram.dot">diagram.dot</a> (Debian: '
                     '<code>apt-get install graphviz</code>).</p>')

    parts.append("<h2>Files</h2>")
    parts.append(_files_html(out_dir))
    path = out_dir / "index.html"
    path.write_text(_page(f"rcm-drake run: {run_title(scenario)}", "\n".join(parts)))
    return path


# --------------------------------------------------------------------------------------
# Sweeps
# --------------------------------------------------------------------------------------


def markdown_to_html(text: str) -> str:
    """The Markdown of the project's summaries: headings, paragraphs, lists,
    pipe tables, fenced code, inline code, bold, italics, links and images."""
    lines = text.splitlines()
    out, i = [], 0

    def inline(s):
        codes = []

        def keep(m):
            codes.append(m.group(1))
            return f"\0{len(codes) - 1}\0"

        s = re.sub(r"`([^`]+)`", keep, s)
        s = html.escape(s, quote=False)
        s = re.sub(r"!\[([^\]]*)\]\(([^)\s]+)\)",
                   lambda m: f'<img src="{html.escape(m.group(2))}" alt="{m.group(1)}">', s)
        s = re.sub(r"\[([^\]]+)\]\(([^)\s]+)\)",
                   lambda m: f'<a href="{html.escape(m.group(2))}">{m.group(1)}</a>', s)
        s = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", s)
        s = re.sub(r"(?<![\w*])\*([^*\s][^*]*)\*(?![\w*])", r"<em>\1</em>", s)
        return re.sub(r"\0(\d+)\0", lambda m: f"<code>{html.escape(codes[int(m.group(1))])}"
                      "</code>", s)

    def cells(row):
        row = row.strip()
        row = row[1:] if row.startswith("|") else row
        row = row[:-1] if row.endswith("|") else row
        return [c.strip() for c in row.split("|")]

    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
        elif line.startswith("```"):
            j = i + 1
            while j < len(lines) and not lines[j].startswith("```"):
                j += 1
            out.append("<pre>" + html.escape("\n".join(lines[i + 1:j])) + "</pre>")
            i = j + 1
        elif re.match(r"#{1,6} ", line):
            level = len(line) - len(line.lstrip("#"))
            level = min(level + 1, 6)  # the page's own h1 is the title
            out.append(f"<h{level}>{inline(line[level - 1:].strip())}</h{level}>")
            i += 1
        elif (line.lstrip().startswith("|") and i + 1 < len(lines)
              and re.match(r"^\s*\|?\s*:?-{2,}", lines[i + 1])):
            header = cells(line)
            i += 2
            rows = []
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                rows.append([inline(c) for c in cells(lines[i])])
                i += 1
            head = "".join(f"<th>{inline(h)}</th>" for h in header)
            body = "\n".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>"
                             for r in rows)
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif re.match(r"\s*([-*]|\d+\.) ", line):
            ordered = bool(re.match(r"\s*\d+\. ", line))
            items = []
            while i < len(lines) and re.match(r"\s*([-*]|\d+\.) ", lines[i]):
                item = re.sub(r"^\s*([-*]|\d+\.) ", "", lines[i])
                i += 1
                while (i < len(lines) and lines[i].startswith("  ") and lines[i].strip()
                       and not re.match(r"\s*([-*]|\d+\.) ", lines[i])):
                    item += " " + lines[i].strip()
                    i += 1
                items.append(f"<li>{inline(item)}</li>")
            tag = "ol" if ordered else "ul"
            out.append(f"<{tag}>" + "".join(items) + f"</{tag}>")
        else:
            para = [line.strip()]
            i += 1
            while (i < len(lines) and lines[i].strip()
                   and not re.match(r"(#{1,6} |```|\s*\||\s*([-*]|\d+\.) )", lines[i])):
                para.append(lines[i].strip())
                i += 1
            out.append(f"<p>{inline(' '.join(para))}</p>")
    return "\n".join(out)


def _cell(value: str) -> str:
    try:
        x = float(value)
    except ValueError:
        return html.escape(value)
    return html.escape(_num(x, 4)) if value.strip() else ""


def _run_link(sweep_dir: Path, row: dict) -> str | None:
    """Relative link to the run folder of a results.csv row: the ``id``
    column under ``runs/`` (issue 12's layout), else any column naming a
    sub-folder that holds a run."""
    candidates = []
    if row.get("id"):
        candidates.append(Path("runs") / row["id"])
    candidates += [Path(v) for v in row.values() if v and "/" in v]
    for rel in candidates:
        folder = sweep_dir / rel
        if (folder / "index.html").exists():
            return (rel / "index.html").as_posix()
        if folder.is_dir():
            return rel.as_posix() + "/"
    return None


def write_sweep_report(sweep_dir: Path) -> Path:
    """Write ``sweep_dir/index.html`` from ``results.csv`` (a table, a link
    per run), ``summary.md`` (rendered) and the folder's ``*.png`` figures,
    whichever are present. Returns its path."""
    sweep_dir = Path(sweep_dir)
    parts = [f"<h1>rcm-drake sweep: {html.escape(sweep_dir.resolve().name)}</h1>"]
    summary = sweep_dir / "summary.md"
    results = sweep_dir / "results.csv"
    buttons = [f'<a class="plain" href="{n}">{n}</a>' for n in ("summary.md", "results.csv")
               if (sweep_dir / n).exists()]
    if buttons:
        parts.append('<p class="buttons">' + " ".join(buttons) + "</p>")
    if summary.exists():
        parts.append("<h2>Summary</h2>")
        parts.append(markdown_to_html(summary.read_text()))
    parts.append("<h2>Runs</h2>")
    if results.exists():
        with results.open(newline="") as f:
            rows = list(csv.DictReader(f))
        header = list(rows[0].keys()) if rows else []
        table_rows, statuses = [], {}
        for row in rows:
            link = _run_link(sweep_dir, row)
            status = row.get("status", "")
            statuses[status] = statuses.get(status, 0) + 1
            cells = []
            for key in header:
                value = row.get(key) or ""
                text = _cell(value)
                if key == "status":
                    text = f'<span class="{html.escape(value)}">{text}</span>'
                cells.append(text)
            run = f'<a href="{html.escape(link)}">open</a>' if link else "-"
            table_rows.append([run] + cells)
        if statuses and any(statuses):
            parts.append('<p class="note">' + ", ".join(
                f"{n} {html.escape(k)}" for k, n in statuses.items() if k) + "</p>")
        parts.append(_table(["run"] + header, table_rows, "results"))
    else:
        parts.append("<p>No results.csv yet.</p>")
    parts.append("<h2>Figures</h2>")
    parts.append(_figures_html(sweep_dir))
    path = sweep_dir / "index.html"
    path.write_text(_page(f"rcm-drake sweep: {sweep_dir.resolve().name}", "\n".join(parts)))
    return path
