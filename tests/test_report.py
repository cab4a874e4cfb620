"""Run and sweep reports (index.html) and the diagram picture: what the pages
say, that every link stays inside the folder and resolves, and that a run
folder gets them. (The pages in a real browser: tests/test_browser.py.)"""
import csv
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rcm_drake.outputs import diagram_picture
from rcm_drake.outputs.figures import FIGURES
from rcm_drake.outputs.report import (
    describe_scenario,
    markdown_to_html,
    write_run_report,
    write_sweep_report,
)
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario

HAVE_DOT = shutil.which("dot") is not None
NO_DOT = "Graphviz's dot is not installed (Debian: apt-get install -y graphviz)"


class Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links, self.images, self.tags = [], [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append(tag)
        if tag == "a" and "href" in a:
            self.links.append(a["href"])
        if tag == "img":
            self.images.append(a["src"])


def parse(path: Path) -> Links:
    p = Links()
    p.feed(path.read_text())
    return p


def assert_links_resolve(page: Path):
    p = parse(page)
    assert "script" not in p.tags  # plain pages
    for ref in p.links + p.images:
        assert not re.match(r"[a-z]+:", ref), f"{ref}: links stay inside the folder"
        target = page.parent / ref.split("#")[0]
        assert target.exists(), f"{page.name}: {ref} does not resolve"
    return p


def _png(path: Path, text: str):
    fig = Figure(figsize=(2, 1), dpi=50)
    FigureCanvasAgg(fig)
    fig.text(0.1, 0.5, text)
    fig.savefig(path)


METRICS = {
    "rcm_error_mm": {"max": 9.71, "rms": 6.5, "steady_max": 9.69},
    "port_force_N": {"max": 4.86, "rms": 3.2, "steady_max": 4.85},
    "tip_error_mm": {"max": 0.0034, "rms": 0.0023, "steady_max": 0.0031},
    "eta": {"min": 0.25, "max": 0.26, "final": 0.255},
    "case2_fraction": 0.125,
    "contact": None,
    "rcm_error_amplitude_mm": 9.6,
    "steady_fraction": 0.5,
    "sim_s": 2.0, "wall_s": 1.5, "real_time_factor": 1.333,
    "nan_free": True, "non_finite_signals": [],
    "events": [{"t": 0.5, "event": "hold on", "reason": "sensor dropout longer than 20 ms"},
               {"t": 0.62, "event": "hold off", "reason": "recovered after 0.12 s"}],
}


def run_folder(tmp_path, with_svg=True):
    d = tmp_path / "run"
    d.mkdir()
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa_fixed.yaml", [
        "external_forces=[{at: tip, force_W: [0, 2, 0], start_s: 6, end_s: 12}]"])
    for name in ["paths_3d", "port_force", "extra_plot"]:
        _png(d / f"{name}.png", name)
    (d / "replay.html").write_text("<!DOCTYPE html><title>replay</title>")
    (d / "scenario.yaml").write_text("robot: iiwa14\n")
    (d / "metrics.json").write_text("{}")
    (d / "diagram.dot").write_text("digraph { a -> b }")
    if with_svg:
        (d / "diagram.svg").write_text('<svg xmlns="http://www.w3.org/2000/svg"/>')
    return s, d


def test_run_report_says_the_scenario_metrics_events_and_shows_the_files(tmp_path):
    s, d = run_folder(tmp_path)
    page = write_run_report(d, s, METRICS)
    assert page == d / "index.html"
    text = page.read_text()
    p = assert_links_resolve(page)
    # The scenario in words.
    assert "fixed-RCM controller" in text and "K_rcm = 20 1/s" in text
    assert "control every 1 ms, plant step 1 ms" in text
    assert "20 mm peak to peak at 0.25 Hz" in text
    assert "2 N ([0, 2, 0] N) acts at the tip from 6 s to 12 s" in text
    assert "K_env = 500 N/m" in text and "The F/T sensor is ideal" in text
    # The metrics with their units, rounded as written.
    row = re.search(r"<code>rcm_error_mm</code></td><td>([^<]*)</td><td>([^<]*)</td>"
                    r"<td>([^<]*)</td><td>([^<]*)</td><td>([^<]*)</td>", text)
    assert row and row.groups() == ("RCM error: trocar centre to the shaft axis", "mm",
                                    "9.71", "6.5", "9.69")
    assert re.search(r"<code>port_force_N</code></td><td>[^<]*</td><td>N</td>", text)
    assert re.search(r"<code>eta.final</code></td><td>[^<]*</td><td>-</td><td>0.255</td>", text)
    assert "0.00340" not in text and "0.0034<" in text
    # Events, each linked to the replay at its time.
    assert "replay.html#t=0.500" in p.links and "replay.html#t=0.620" in p.links
    assert "sensor dropout longer than 20 ms" in text
    # Figures in the order of FIGURES, then the others; the diagram picture.
    known = [n for n in FIGURES if (d / f"{n}.png").exists()]
    assert [i for i in p.images if i.endswith(".png")] == [f"{n}.png" for n in known] + [
        "extra_plot.png"]
    assert "diagram.svg" in p.images and "diagram.dot" in p.links
    assert "replay.html" in p.links


def test_run_report_without_graphviz_points_to_the_text_form(tmp_path):
    s, d = run_folder(tmp_path, with_svg=False)
    text = write_run_report(d, s, dict(METRICS, events=[])).read_text()
    assert "diagram.svg" not in text and "apt-get install graphviz" in text
    assert "No events" in text


def test_scenario_words_follow_the_scenario():
    s = load_scenario(DIAGRAMS_DIR / "convergence_iiwa.yaml")
    words = " ".join(describe_scenario(s))
    assert f"steps {s.trocar_motion.amplitude_m * 1e3:g} mm" in words
    s = load_scenario(DIAGRAMS_DIR / "circle_iiwa.yaml")
    assert f"circle of radius {s.tip_trajectory.radius_m * 1e3:g} mm" in " ".join(
        describe_scenario(s))
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa_noisy.yaml", ["supervisor.enabled=false"])
    words = " ".join(describe_scenario(s))
    assert "ATI Gamma" in words and "Safety supervisor off" in words
    assert f"{s.filter.cutoff_hz:g} Hz low-pass" in words


SUMMARY = """# Breathing grid

The adaptive RCM error stays below **1 mm**; see `rcm_error_mm.steady_max`.

| K_adm | steady max (mm) |
|---|---|
| 0.05 | 0.81 |
| 0.1 | 0.41 |

- two runs failed: *unstable*
- a <script>alert(1)</script> in a note stays text

```
rcm-drake sweep diagrams/sweeps/breathing.yaml --out DIR
```
"""


def sweep_folder(tmp_path):
    d = tmp_path / "sweep"
    (d / "runs" / "a1").mkdir(parents=True)
    (d / "runs" / "a1" / "index.html").write_text("<html></html>")
    (d / "runs" / "b2").mkdir()  # a failed run: folder without a report
    (d / "summary.md").write_text(SUMMARY)
    rows = [{"id": "a1", "gains.K_adm": "0.05", "status": "ok", "error": "",
             "rcm_error_mm.steady_max": "0.81234567"},
            {"id": "b2", "gains.K_adm": "0.1", "status": "failed",
             "error": "RuntimeError: boom", "rcm_error_mm.steady_max": ""},
            {"id": "c3", "gains.K_adm": "0.2", "status": "unstable", "error": "",
             "rcm_error_mm.steady_max": "1e9"}]
    with (d / "results.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    _png(d / "heatmap_rcm_error.png", "heatmap")
    return d


def test_sweep_report_has_the_summary_the_table_a_link_per_run_and_the_figures(tmp_path):
    d = sweep_folder(tmp_path)
    page = write_sweep_report(d)
    assert page == d / "index.html"
    p = assert_links_resolve(page)
    text = page.read_text()
    assert "runs/a1/index.html" in p.links and "runs/b2/" in p.links
    assert not any("c3" in link for link in p.links)  # no folder: no link
    assert p.images == ["heatmap_rcm_error.png"]
    # One table row per run (plus the summary's own table), values rounded.
    results = text[text.index("<h2>Runs</h2>"):]
    assert results.count("<tr>") == 1 + 3
    assert "0.8123" in results and "0.81234567" not in results
    assert '<span class="failed">failed</span>' in results
    assert "RuntimeError: boom" in results
    assert "1 ok, 1 failed, 1 unstable" in results
    # summary.md rendered, not pasted.
    assert "<h2>Breathing grid</h2>" in text and "<strong>1 mm</strong>" in text
    assert "<code>rcm_error_mm.steady_max</code>" in text
    assert "<td>0.41</td>" in text and "<em>unstable</em>" in text
    assert "&lt;script&gt;" in text and "<pre>rcm-drake sweep" in text


def test_sweep_report_of_an_empty_folder_says_what_is_missing(tmp_path):
    text = write_sweep_report(tmp_path).read_text()
    assert "No results.csv yet" in text and "No figures" in text


def test_markdown_escapes_html_and_keeps_code_literal():
    out = markdown_to_html("a `x*y*z <b>` and *it* and [doc](docs/a.md)")
    assert "<code>x*y*z &lt;b&gt;</code>" in out
    assert "<em>it</em>" in out and '<a href="docs/a.md">doc</a>' in out


@pytest.mark.skipif(not HAVE_DOT, reason=NO_DOT)
def test_diagram_svg_is_rendered_by_graphviz_and_the_text_is_kept(tmp_path):
    dot = tmp_path / "diagram.dot"
    dot.write_text('digraph { estimator -> selector [label="f_rcm_hat_W"] }')
    svg = diagram_picture.write_diagram_svg(dot)
    assert svg == tmp_path / "diagram.svg" and dot.exists()
    text = svg.read_text()
    assert "<svg" in text and ">estimator<" in text and ">f_rcm_hat_W<" in text
    with pytest.raises(diagram_picture.GraphvizError, match="syntax error"):
        diagram_picture.render_svg("digraph { a -> }")
    # In a run folder a failing dot costs the picture, not the folder.
    dot.write_text("digraph { a -> }")
    (tmp_path / "diagram.svg").unlink()
    assert diagram_picture.write_diagram_svg(dot) is None
    assert not (tmp_path / "diagram.svg").exists()
    with pytest.raises(diagram_picture.GraphvizError):
        diagram_picture.write_diagram_svg(dot, strict=True)


def test_without_dot_there_is_no_picture(tmp_path, monkeypatch):
    monkeypatch.setattr(diagram_picture.shutil, "which", lambda name: None)
    dot = tmp_path / "diagram.dot"
    dot.write_text("digraph { a -> b }")
    assert diagram_picture.write_diagram_svg(dot) is None
    assert not (tmp_path / "diagram.svg").exists()


def test_a_run_folder_gets_its_report_replay_and_diagram(tmp_path):
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", ["duration_s=0.2"])
    out = tmp_path / "breathing_iiwa"
    run_scenario(s, out_dir=out)
    for name in ("index.html", "replay.html", "diagram.dot", "metrics.json"):
        assert (out / name).exists(), name
    assert (out / "diagram.svg").exists() == HAVE_DOT
    p = assert_links_resolve(out / "index.html")
    assert sorted(i for i in p.images if i.endswith(".png")) == sorted(
        f"{n}.png" for n in FIGURES)


def _inputs_page(tmp_path, name, *overrides):
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa_noisy.yaml", ["duration_s=0.2", *overrides])
    out = tmp_path / name
    r = run_scenario(s, out_dir=out, figures=False, replay=False)
    return r.metrics["inputs"], (out / "index.html").read_text(), out


ORACLE = ("controller=oracle", "law_settings.tracker={latency_s: 0.0, position_noise_m: 0.0, "
          "velocity_noise_m_s: 0.0, frame_period_s: 0.0}")


def test_the_run_folder_says_which_inputs_the_controller_had(tmp_path):
    """metrics.json ``inputs`` and index.html: a badge when anything ideal or an oracle
    was used (ideal inputs, an oracle with its perfect tracker), none on measured inputs
    with the paper's law and the real sensor model; the report states the inputs."""
    import json

    measured, page, out = _inputs_page(tmp_path, "measured")
    assert measured["mode"] == "measured" and measured["payload"] == "identified"
    assert measured["acceleration"] == "servo" and measured["ideal"] == []
    assert not measured["ideal_or_oracle"] and measured["tracker"] is None
    assert json.loads((out / "metrics.json").read_text())["inputs"] == measured
    assert 'id="ideal-inputs"' not in page
    assert "Controller inputs: measured joint signals" in page and "identified" in page

    ideal, page, _ = _inputs_page(tmp_path, "ideal", "controller_inputs.mode=ideal", "payload.source=model")
    assert ideal["ideal_or_oracle"] and ideal["acceleration"] == "true"
    assert any("controller_inputs.mode: ideal" in x for x in ideal["ideal"])
    assert any("payload.source: model" in x for x in ideal["ideal"])
    assert 'id="ideal-inputs"' in page and "TRUE joint state" in page

    oracle, page, _ = _inputs_page(tmp_path, "oracle", *ORACLE)
    assert oracle["mode"] == "measured" and oracle["tracker"]["perfect"]
    assert any("oracle" in x for x in oracle["ideal"]) and any("perfect" in x for x in oracle["ideal"])
    assert 'id="ideal-inputs"' in page and "oracle law" in page
