"""The run folder's pages in a real browser: Debian's Chromium, headless,
offline, on file:// URLs, driven over the DevTools protocol on a pipe
(rcm_drake.outputs.browser). Skipped, with the reason printed, where chromium is
not installed (.ci/run installs it).

What is measured: the replay and the report load with no console error and
no request outside the folder; the camera frames the port and the tip; the
replay's first frame shows the robot and the port (pixel counts); two replay
times give different pictures; a fixed-RCM run's misalignment is there on
screen and an adaptive run's is not; every image of the run and sweep reports
loads."""
import csv
import io
import shutil

import numpy as np
import pytest

from rcm_drake.outputs import browser
from rcm_drake.outputs.report import write_sweep_report
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario
from rcm_drake.sim.rcm_scene import ERROR_MAGNIFICATION

if browser.find_chromium() is None:
    pytest.skip("chromium not installed (Debian: apt-get install -y chromium); the browser "
                "tests need it", allow_module_level=True)

#: The run folders and the browser sessions are module fixtures: one xdist worker.
pytestmark = pytest.mark.xdist_group("browser")

Image = pytest.importorskip("PIL.Image", reason="Pillow (matplotlib's dependency) is missing")

SIZE = (900, 600)
#: Breathing at 0.25 Hz, 10 mm amplitude: the trocar is furthest out at 1 s.
PEAK_S = 1.0

#: Scene points projected to pixels by the page's own camera.
PROBE = """(() => {
  const THREE = MeshCat.THREE, cam = viewer.camera, el = viewer.renderer.domElement;
  const w = el.clientWidth, h = el.clientHeight;
  function world(path, local) {
    const o = viewer.scene_tree.find(path.split("/")).object;
    o.updateMatrixWorld(true);
    return new THREE.Vector3(...(local || [0, 0, 0])).applyMatrix4(o.matrixWorld);
  }
  function px(v) {
    const p = v.clone().project(cam);
    return [(p.x + 1) / 2 * w, (1 - p.y) / 2 * h];
  }
  return {size: [w, h], port: px(world("drake/rcm/port")),
          tip: px(world("drake/rcm/forces/f_tip")),
          error_from: px(world("drake/rcm/error", [0, 0, -0.5])),
          error_to: px(world("drake/rcm/error", [0, 0, 0.5])),
          t: viewer.animator.actions[0].time};
})()"""


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """Two short run folders (adaptive and fixed RCM on breathing), written
    as `rcm-drake run` writes them."""
    out = {}
    for name in ("breathing_iiwa", "breathing_iiwa_fixed"):
        s = load_scenario(DIAGRAMS_DIR / f"{name}.yaml", ["duration_s=1.2"])
        out[name] = tmp_path_factory.mktemp(name)
        run_scenario(s, out_dir=out[name])
    return out


def open_replay(b, folder, t, **options):
    load_s = b.open(browser.replay_url(folder / "replay.html", t, **options), size=SIZE)
    ready_s = b.wait_for(browser.REPLAY_READY)
    return load_s, ready_s


def pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def hsv(a: np.ndarray):
    im = Image.fromarray(a.astype(np.uint8)).convert("HSV")
    h = np.asarray(im).astype(float)
    return h[..., 0] * 360 / 255, h[..., 1] / 255, h[..., 2] / 255


def colour_counts(a: np.ndarray) -> dict:
    """Pixels by hue among the saturated ones; the background (Meshcat's grey
    gradient and grid) is unsaturated."""
    h, s, v = hsv(a)
    vivid = (s > 0.45) & (v > 0.3)
    return {"scene": int((s > 0.25).sum()),
            "orange": int((vivid & (h >= 14) & (h <= 45)).sum()),  # the iiwa's links
            "green": int((vivid & (h >= 90) & (h <= 160)).sum()),  # trocar ring
            "red": int((vivid & ((h < 10) | (h > 335))).sum()),  # port force arrow
            # RCM error bar: lit yellow comes out pale (and part lies in the patch)
            "yellow": int(((s > 0.3) & (v > 0.6) & (h >= 36) & (h < 70)).sum())}


def around(a, centre, half=90):
    x, y = int(round(centre[0])), int(round(centre[1]))
    return a[max(0, y - half):y + half, max(0, x - half):x + half]


@pytest.fixture(scope="module")
def first_page(folders):
    """The adaptive run's replay as a user opens it (legend and panel shown)."""
    with browser.Browser() as b:
        load_s, ready_s = open_replay(b, folders["breathing_iiwa"], None)
        yield dict(b=b, load_s=load_s, ready_s=ready_s, log=b.log)


@pytest.fixture(scope="module")
def views(folders):
    """Clean views (no legend, panel closed) of both replays at t = 0 and at
    the breathing peak: screenshot pixels and the probe of each."""
    out = {}
    with browser.Browser() as b:
        for name, folder in folders.items():
            for t in (0.0, PEAK_S):
                open_replay(b, folder, t, legend=0, controls=0)
                out[name, t] = dict(pixels=pixels(b.screenshot()), probe=b.evaluate(PROBE),
                                    errors=b.log.errors())
        # The hash seeks an open page too.
        b.evaluate(f"location.hash = 't={PEAK_S / 2}&legend=0&controls=0'")
        b.wait_for(f"{browser.REPLAY_READY} && "
                   f"Math.abs(viewer.animator.actions[0].time - {PEAK_S / 2}) < 1e-6")
    return out


def test_replay_loads_offline_with_no_console_error(first_page):
    b, log = first_page["b"], first_page["log"]
    print(f"replay.html: load {first_page['load_s']:.2f} s, animation ready "
          f"{first_page['ready_s']:.2f} s later; {len(log.requests)} requests, "
          f"{len(log.console)} console messages")
    assert log.errors() == []
    assert log.remote_requests() == []
    assert any(u.startswith("file:") for u in log.requests)
    # Meshcat's animation (play, pause, time) is loaded and its panel open;
    # without #t= it plays from the start.
    assert b.evaluate("viewer.animator.actions.length") > 0
    assert b.evaluate("viewer.animator.duration") == pytest.approx(1.2, abs=0.05)
    assert b.evaluate("!viewer.gui.closed")
    assert "arrows:" in b.evaluate("document.getElementById('rcm-legend').innerText")


def test_camera_frames_the_port_and_the_instrument(views):
    p = views["breathing_iiwa", 0.0]["probe"]
    w, h = p["size"]
    port, tip = np.array(p["port"]), np.array(p["tip"])
    # The port near the middle, the tip inside the picture, the shaft between
    # them a good part of the height (the old view showed it a few pixels long).
    assert abs(port[0] - w / 2) < 0.15 * w and abs(port[1] - h / 2) < 0.2 * h
    assert 0 < tip[0] < w and 0 < tip[1] < h
    assert np.linalg.norm(tip - port) > 0.3 * h


def test_first_frame_shows_the_robot_and_the_port(views):
    v = views["breathing_iiwa", 0.0]
    a = v["pixels"]
    whole, port = colour_counts(a), colour_counts(around(a, v["probe"]["port"]))
    print(f"first frame {SIZE[0]}x{SIZE[1]}: {whole}; around the port: {port}")
    assert v["errors"] == []
    assert whole["scene"] > 0.05 * a.shape[0] * a.shape[1]  # not blank
    assert whole["orange"] > 5000  # the robot's links
    assert port["green"] > 40  # the trocar ring, at the port


def test_two_replay_times_give_two_pictures(views):
    v0, v1 = views["breathing_iiwa_fixed", 0.0], views["breathing_iiwa_fixed", PEAK_S]
    assert v0["probe"]["t"] == pytest.approx(0.0, abs=1e-6)
    assert v1["probe"]["t"] == pytest.approx(PEAK_S, abs=1e-6)
    changed = np.abs(v0["pixels"] - v1["pixels"]).sum(axis=-1) > 30
    print(f"pixels changed between t = 0 and {PEAK_S} s: {int(changed.sum())}")
    assert changed.sum() > 500


def test_fixed_rcm_misalignment_is_on_screen_and_adaptive_is_not(views):
    seen = {}
    for name in ("breathing_iiwa_fixed", "breathing_iiwa"):
        v = views[name, PEAK_S]
        p = v["probe"]
        bar_px = float(np.linalg.norm(np.subtract(p["error_to"], p["error_from"])))
        seen[name] = dict(colour_counts(around(v["pixels"], p["port"], 120)),
                          error_bar_px=round(bar_px, 2),
                          misalignment_px=round(bar_px / ERROR_MAGNIFICATION, 2))
    print(seen)
    fixed, adaptive = seen["breathing_iiwa_fixed"], seen["breathing_iiwa"]
    # ~10 mm of RCM error: ~8 px at true scale (the shaft outside the
    # cannula), a 5x error bar ~40 px and a ~10 cm port-force arrow.
    assert fixed["misalignment_px"] > 6 and adaptive["misalignment_px"] < 1
    assert fixed["yellow"] > 40 + adaptive["yellow"]
    assert fixed["red"] > 300 + adaptive["red"]


def test_report_loads_with_every_image(folders):
    folder = folders["breathing_iiwa"]
    with browser.Browser() as b:
        load_s = b.open(browser.file_url(folder / "index.html"), size=(1200, 900))
        b.wait_for(browser.IMAGES_LOADED)
        images = b.evaluate("Array.from(document.images).map(i => "
                            "[i.getAttribute('src'), i.naturalWidth, i.naturalHeight])")
        replay_link = b.evaluate("document.querySelector('a[href=\"replay.html\"]').href")
        assert b.log.errors() == [] and b.log.remote_requests() == []
    print(f"index.html: load {load_s:.2f} s, images {images}")
    expected = {p.name for p in folder.glob("*.png")} | (
        {"diagram.svg"} if (folder / "diagram.svg").exists() else set())
    assert {src for src, _, _ in images} == expected
    assert all(w > 0 and h > 0 for _, w, h in images), images
    assert replay_link == browser.file_url(folder / "replay.html")


def test_sweep_report_loads_with_every_image(folders, tmp_path):
    # A hand-made sweep folder holding one of the real run folders.
    (tmp_path / "runs").mkdir()
    shutil.copytree(folders["breathing_iiwa"], tmp_path / "runs" / "r0")
    shutil.copy(folders["breathing_iiwa"] / "rcm_error.png", tmp_path / "rcm_error_lines.png")
    with (tmp_path / "results.csv").open("w", newline="") as f:
        csv.writer(f).writerows([["id", "status", "rcm_error_mm.steady_max"],
                                 ["r0", "ok", "0.3"], ["r1", "failed", ""]])
    (tmp_path / "summary.md").write_text("# Study\n\n| a | b |\n|---|---|\n| 1 | 2 |\n")
    page = write_sweep_report(tmp_path)
    with browser.Browser() as b:
        b.open(browser.file_url(page), size=(1000, 800))
        b.wait_for(browser.IMAGES_LOADED)
        images = b.evaluate("Array.from(document.images).map(i => i.naturalWidth)")
        run_link = b.evaluate("document.querySelector('a[href=\"runs/r0/index.html\"]') !== null")
        assert b.log.errors() == [] and b.log.remote_requests() == []
    assert len(images) == 1 and images[0] > 0
    assert run_link


def test_the_harness_sees_console_errors_exceptions_and_remote_requests(tmp_path):
    """So that "no error" above means something: a page that errs is caught."""
    page = tmp_path / "bad.html"
    page.write_text("<!DOCTYPE html><body><img src='http://example.invalid/x.png'>"
                    "<script>console.error('boom'); console.log('fine');"
                    "setTimeout(() => { throw new Error('thrown'); }, 0);</script></body>")
    with browser.Browser() as b:
        b.open(browser.file_url(page), size=(400, 300))
        b.wait_for("document.readyState === 'complete'")
        b.evaluate("new Promise(r => setTimeout(r, 100))", await_promise=True)
        errors = b.log.errors()
        remote = b.log.remote_requests()
    assert any("boom" in e for e in errors), errors
    assert any("thrown" in e for e in errors), errors
    assert not any("fine" in e for e in errors)
    assert remote == ["http://example.invalid/x.png"]
