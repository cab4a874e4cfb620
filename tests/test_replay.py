"""The Meshcat replay is built from a run's logged signals: the plant, the
trocar ring, force arrows, x_rcm and the RCM error, animated over the run, in
one self-contained page with a legend and a per-frame read-out that match the
signals. (What a browser shows of it: tests/test_browser.py.)"""
import json
import re

import numpy as np
import pytest

from rcm_drake.analysis import metrics as M
from rcm_drake.outputs.replay import shared_meshcat, write_replay
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario, station_config
from rcm_drake.sim.rcm_scene import (
    RcmScene,
    camera_pose,
    choose_metres_per_newton,
    port_camera_pose,
    rcm_error_foot,
    torus_mesh,
)


@pytest.fixture(scope="module")
def tip_run():
    s = load_scenario(DIAGRAMS_DIR / "tip_contact_iiwa.yaml", [
        "duration_s=1.0", "output.replay=false",
        "external_forces=[{at: tip, force_W: [0, 2, 0], start_s: 0.2, end_s: 0.8}]"])
    return s, run_scenario(s, figures=False).signals


def _hud(page: str) -> dict:
    m = re.search(r'<script id="rcm-data" type="application/json">(.*?)</script>', page, re.S)
    assert m, "the replay page carries its per-frame data"
    return json.loads(m.group(1))


def test_replay_has_the_scene_the_overlay_and_one_frame_per_tick(tip_run, tmp_path):
    s, signals = tip_run
    meshcat = shared_meshcat()
    short = write_replay(s, signals, tmp_path / "short.html", fps=5, meshcat=meshcat)
    for path in ["scene/iiwa14", "scene/trocar", "scene/instrument"] + RcmScene(meshcat).paths():
        assert meshcat.HasPath(path), path
    page = short.read_text()
    assert page.lstrip().lower().startswith("<!doctype html")
    assert 'id="rcm-legend"' in page and "f_port" in page and "mm per N" in page
    # Nothing to load from outside the page: Meshcat's page embeds everything
    # as data: URLs (the browser test checks the requests themselves).
    assert not re.search(r"""<(script|link|img|iframe)[^>]*(src|href)=["']?https?:""", page)
    hud = _hud(page)
    t = signals["t"]
    frame_times = np.arange(t[0], t[-1] + 1e-9, 1 / 5)
    assert hud["t"] == pytest.approx(frame_times, abs=1e-3)
    # Each frame shows the first logged sample at or after its time.
    rows = [min(int(np.searchsorted(t, tf)), len(t) - 1) for tf in frame_times]
    assert hud["f_tip"] == pytest.approx(np.linalg.norm(signals["f_tip_W"][rows], axis=1),
                                         abs=2e-3)
    assert max(hud["f_tip"]) == pytest.approx(2.0, abs=1e-3)  # the scripted contact
    err = 1e3 * M.rcm_error_m({k: signals[k][rows] for k in ("x_trocar_W", "x_ee_W", "x_ins_W")})
    assert hud["rcm_error_mm"] == pytest.approx(err, abs=0.006)
    assert hud["case"] == [float(c) for c in signals["case"][rows]]

    long = write_replay(s, signals, tmp_path / "long.html", fps=50, meshcat=meshcat)
    # Ten times the frames: a clearly larger animation and read-out in the page.
    assert len(long.read_text()) > len(page) + 20_000
    assert len(_hud(long.read_text())["t"]) == len(np.arange(t[0], t[-1] + 1e-9, 1 / 50))


def test_arrow_scale_steps_keep_the_largest_arrow_short():
    assert choose_metres_per_newton(0.2) == 0.05  # adaptive breathing: 1 cm arrows
    assert choose_metres_per_newton(2.0) == 0.05  # 2 N tip contact: 10 cm
    assert choose_metres_per_newton(9.5) == 0.01  # fixed RCM on breathing: 9.5 cm
    assert choose_metres_per_newton(40.0) == 0.002
    for f in (0.01, 0.3, 3.0, 7.0, 30.0):
        assert f * choose_metres_per_newton(f) <= 0.12


def test_rcm_error_foot_is_the_nearest_point_of_the_shaft_axis():
    rng = np.random.default_rng(0)
    for _ in range(20):
        x_ee, x_ins, x_T = rng.normal(size=(3, 3))
        foot = rcm_error_foot(x_T, x_ee, x_ins)
        n = (x_ins - x_ee) / np.linalg.norm(x_ins - x_ee)
        assert np.linalg.norm(np.cross(foot - x_ee, n)) < 1e-12  # on the axis
        assert abs((x_T - foot) @ n) < 1e-12  # the error is normal to it
        assert np.linalg.norm(x_T - foot) == pytest.approx(
            M.rcm_error_m({"x_trocar_W": x_T[None], "x_ee_W": x_ee[None],
                           "x_ins_W": x_ins[None]})[0])


def test_torus_is_a_closed_ring_about_z():
    v, f = torus_mesh(0.01, 0.002, 24, 8)
    rho = np.hypot(v[0], v[1])
    assert v.shape == (3, 24 * 8) and f.shape == (3, 2 * 24 * 8)
    assert rho.min() == pytest.approx(0.008) and rho.max() == pytest.approx(0.012)
    assert np.abs(v[2]).max() == pytest.approx(0.002, rel=1e-2)
    # Closed surface: every edge is shared by exactly two triangles.
    edges = {}
    for a, b, c in f.T:
        for e in ((a, b), (b, c), (c, a)):
            key = tuple(sorted(e))
            edges[key] = edges.get(key, 0) + 1
    assert set(edges.values()) == {2}


def test_camera_looks_at_the_port_with_the_breathing_motion_across_the_view():
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml")
    camera, target = port_camera_pose(station_config(s), s.trocar_motion)
    p_WT = np.array([0.55, 0.0, 0.30])  # iiwa14's default port
    n = np.array([0.15, 0.0, -1.0]) / np.linalg.norm([0.15, 0.0, -1.0])
    assert target == pytest.approx(p_WT + 0.05 * n)
    view = (target - camera) / np.linalg.norm(target - camera)
    assert 0.3 < np.linalg.norm(target - camera) < 0.6
    m = np.array([1.0, 0.0, 0.0])
    # The motion is seen mostly side on (> 50 deg from the line of sight) and
    # the camera looks down on the wall patch (from above the port).
    assert np.degrees(np.arccos(abs(view @ m))) > 50
    assert camera[2] > p_WT[2] + 0.1
    # No motion: still a valid view of the same target.
    c2, t2 = camera_pose(p_WT, n, None)
    assert t2 == pytest.approx(target) and np.linalg.norm(c2 - t2) > 0.3
