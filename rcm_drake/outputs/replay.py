"""A self-contained Meshcat replay of a run, built from its logged signals
after the simulation (so the closed loop never pays for visualisation).

``replay.html`` is Drake's ``Meshcat.StaticHtml()`` of a recording: the plant
(robot, tool, shaft, trocar with its translucent wall patch) as Drake
illustrates it, plus :class:`rcm_drake.sim.rcm_scene.RcmScene` (trocar ring,
force arrows, x_rcm, the RCM-error segment), the camera framed on the
instrument and the port, and Meshcat's own animation controls (Open Controls
-> Animations: play, pause, reset, time). Two things are added to the page:

* a legend (colours, the arrow scale) with a read-out of the current frame
  (t, |f_port|, |f_rcm_hat|, |f_tip|, RCM error, case, eta);
* ``replay.html#t=3.5`` opens paused at t = 3.5 s (and a change of the hash
  seeks again); ``&controls=0`` leaves Meshcat's control panel closed,
  ``&legend=0`` hides the legend; ``body[data-rcm-ready="1"]`` marks that the
  animation is loaded and the requested time is drawn (the browser tests and
  ``rcm-drake screenshot`` wait for it).

Nothing in the page loads from the network.
"""
from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role
from pydrake.multibody.plant import AddMultibodyPlant
from pydrake.systems.framework import DiagramBuilder

from rcm_drake.analysis import metrics as M
from rcm_drake.plant.robots import robot_label
from rcm_drake.plant.station import StationConfig, add_surgical_setup
from rcm_drake.scenario import Scenario, station_config
from rcm_drake.sim.rcm_scene import (
    ARROWS,
    ERROR_MAGNIFICATION,
    ERROR_RGBA,
    RING_RGBA,
    WALL_RGBA,
    X_RCM_RGBA,
    RcmScene,
    SceneFrame,
    choose_metres_per_newton,
    frame_camera,
    local_meshcat,
)

_meshcat = None


def shared_meshcat() -> Meshcat:
    """One Meshcat server per process (each one holds a port), on localhost."""
    global _meshcat
    if _meshcat is None:
        _meshcat = local_meshcat()
    return _meshcat


#: Force arrow -> the logged signal it draws (their peak sets the arrow scale).
FORCE_SIGNALS = {"f_port": "f_port_W", "f_rcm_hat": "f_rcm_hat_W", "f_tip": "f_tip_W"}


def add_plant_illustration(config: StationConfig, meshcat: Meshcat, prefix: str = "scene"):
    """A plant with the station's set-up (no physics run), illustrated in
    ``meshcat`` under ``prefix``. Returns (diagram, plant, handles, visualizer)."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(config.plant, builder)
    handles = add_surgical_setup(plant, config)
    plant.Finalize()
    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat,
        MeshcatVisualizerParams(role=Role.kIllustration, prefix=prefix))
    return builder.Build(), plant, handles, visualizer


def write_replay(scenario: Scenario, signals: dict, path: Path, fps: float = 25.0,
                 meshcat: Meshcat | None = None,
                 metres_per_newton: float | None = None) -> Path:
    """Replay the run from ``signals`` and write ``path``, a static HTML page
    that opens in a browser with no server. ``metres_per_newton`` (arrow
    scale): None picks one from the run's peak force
    (:func:`~rcm_drake.sim.rcm_scene.choose_metres_per_newton`)."""
    meshcat = meshcat or shared_meshcat()
    meshcat.Delete()
    meshcat.DeleteRecording()
    station = station_config(scenario)
    diagram, plant, handles, visualizer = add_plant_illustration(station, meshcat)
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)

    forces = np.concatenate([np.asarray(signals[s], float) for s in FORCE_SIGNALS.values()])
    peak = float(np.nanmax(np.linalg.norm(forces, axis=1))) if forces.size else 0.0
    if metres_per_newton is None:
        metres_per_newton = choose_metres_per_newton(peak)
    scene = RcmScene(meshcat, metres_per_newton)
    scene.add_objects()
    frame_camera(meshcat, station, scenario.trocar_motion)

    t = np.asarray(signals["t"], float)
    q = signals["q"]
    p_WP = handles.X_WP.translation()
    frame_times = np.arange(t[0], t[-1] + 1e-9, 1.0 / fps)
    rows = []
    visualizer.StartRecording(set_transforms_while_recording=False)
    for tf in frame_times:
        i = min(int(np.searchsorted(t, tf)), len(t) - 1)
        plant.SetPositions(plant_context, handles.robot, q[i])
        plant.SetPositions(plant_context, handles.trocar, signals["x_trocar_W"][i] - p_WP)
        context.SetTime(tf)
        diagram.ForcedPublish(context)
        scene.update(SceneFrame.from_signals(signals, i), time_in_recording=tf)
        rows.append(i)
    visualizer.StopRecording()
    visualizer.PublishRecording()
    page = meshcat.StaticHtml()
    page = _with_overlay(page, scenario, signals, rows, frame_times, fps, metres_per_newton)
    path = Path(path)
    path.write_text(page)
    return path


def _hud_data(signals, rows, frame_times, fps) -> dict:
    sig = {k: signals[k] for k in ("f_port_W", "f_rcm_hat_W", "f_tip_W", "x_trocar_W",
                                   "x_ee_W", "x_ins_W", "case", "eta")}
    idx = np.asarray(rows, int)

    def norm(k):
        return np.linalg.norm(np.asarray(sig[k], float)[idx], axis=1)

    err_mm = 1e3 * M.rcm_error_m({k: np.asarray(sig[k], float)[idx]
                                  for k in ("x_trocar_W", "x_ee_W", "x_ins_W")})

    def clean(a, digits):
        return [None if not np.isfinite(x) else round(float(x), digits) for x in a]

    return {"t0": float(frame_times[0]), "fps": float(fps),
            "t": clean(frame_times, 3),
            "f_port": clean(norm("f_port_W"), 3), "f_rcm_hat": clean(norm("f_rcm_hat_W"), 3),
            "f_tip": clean(norm("f_tip_W"), 3), "rcm_error_mm": clean(err_mm, 2),
            "case": clean(np.asarray(sig["case"], float)[idx], 0),
            "eta": clean(np.asarray(sig["eta"], float)[idx], 3)}


def _css_rgba(rgba, alpha=None) -> str:
    r, g, b, a = rgba
    return f"rgba({int(255 * r)},{int(255 * g)},{int(255 * b)},{a if alpha is None else alpha})"


def legend_html(scenario: Scenario, metres_per_newton: float) -> str:
    items = [(_css_rgba(s.rgba, 1.0), "arrow", s.label) for s in ARROWS.values()]
    items += [
        (_css_rgba(RING_RGBA), "ring", "trocar ring and centre (moves with the patient)"),
        (_css_rgba(WALL_RGBA, 0.6), "patch", "abdominal wall (translucent, moves with the trocar)"),
        (_css_rgba(X_RCM_RGBA), "dot", "x_rcm: the controller's RCM point on the shaft"),
        (_css_rgba(ERROR_RGBA), "bar",
         f"RCM error x{ERROR_MAGNIFICATION:g}: trocar centre towards the shaft axis"),
    ]
    rows = "\n".join(
        f'<div class="rcm-item"><span class="rcm-swatch rcm-{kind}" '
        f'style="--c:{colour}"></span>{html.escape(text)}</div>'
        for colour, kind, text in items)
    mm_per_N = metres_per_newton * 1e3
    title = (f"{robot_label(scenario.robot)}, {scenario.controller} controller, "
             f"trocar {scenario.trocar_motion.kind}, tip {scenario.tip_trajectory.kind}")
    return f"""
<div id="rcm-legend">
  <div class="rcm-title">rcm-drake replay: {html.escape(title)}</div>
  {rows}
  <div class="rcm-scale">arrows: {mm_per_N:g} mm per N</div>
  <div id="rcm-hud">t = 0.00 s</div>
  <div class="rcm-hint">Controls (top right) &rarr; Animations: play, pause, time.
  <code>replay.html#t=3.5</code> opens paused at 3.5 s.</div>
</div>"""


_STYLE = """
<style>
#rcm-legend { position: fixed; left: 8px; bottom: 8px; z-index: 10; max-width: 330px;
  background: rgba(255,255,255,0.82); border-radius: 6px; padding: 6px 9px;
  font: 11px/1.3 system-ui, sans-serif; color: #222; pointer-events: none; }
#rcm-legend .rcm-title { font-weight: 600; margin-bottom: 4px; }
#rcm-legend .rcm-item { display: flex; align-items: center; gap: 6px; }
#rcm-legend .rcm-swatch { display: inline-block; flex: none; width: 22px; height: 10px; }
#rcm-legend .rcm-arrow { height: 4px; background: var(--c); position: relative; }
#rcm-legend .rcm-arrow::after { content: ""; position: absolute; right: -6px; top: -4px;
  border-left: 7px solid var(--c); border-top: 6px solid transparent;
  border-bottom: 6px solid transparent; }
#rcm-legend .rcm-ring { width: 10px; height: 10px; border: 2px solid var(--c); border-radius: 50%;
  margin: 0 5px; }
#rcm-legend .rcm-patch { background: var(--c); border-radius: 3px; }
#rcm-legend .rcm-dot { width: 10px; height: 10px; border-radius: 50%; background: var(--c);
  margin: 0 6px; }
#rcm-legend .rcm-bar { height: 3px; background: var(--c); }
#rcm-legend .rcm-scale { margin-top: 4px; }
#rcm-hud { margin-top: 4px; font-family: ui-monospace, monospace; white-space: pre; }
#rcm-legend .rcm-hint { margin-top: 3px; color: #555; font-size: 10px; }
</style>
"""

_SCRIPT = """
<script>
(function () {
  const D = JSON.parse(document.getElementById("rcm-data").textContent);
  const hud = document.getElementById("rcm-hud");
  const fmt = (x, d) => (x === null || x === undefined) ? "  -  " : x.toFixed(d);
  function now() {
    const a = viewer.animator;
    return a.actions.length ? a.actions[0].time + D.t0 : D.t0;
  }
  function show() {
    const i = Math.min(D.t.length - 1, Math.max(0, Math.round((now() - D.t0) * D.fps)));
    hud.textContent =
      "t = " + fmt(D.t[i], 2) + " s   case " + fmt(D.case[i], 0) + "   eta " + fmt(D.eta[i], 3) +
      "\\n|f_port| " + fmt(D.f_port[i], 2) + " N   |f_rcm_hat| " + fmt(D.f_rcm_hat[i], 2) +
      " N\\n|f_tip| " + fmt(D.f_tip[i], 2) + " N   RCM error " + fmt(D.rcm_error_mm[i], 2) + " mm";
    requestAnimationFrame(show);
  }
  function requested() {
    const m = /(?:^#|[#&?])t=([-+0-9.eE]+)/.exec(location.hash);
    return m ? parseFloat(m[1]) : null;
  }
  function apply() {
    const t = requested();
    if (t === null || !isFinite(t)) return;
    const a = viewer.animator;
    a.pause();
    a.seek(t - D.t0);
    a.display_progress(t - D.t0);
    viewer.set_dirty();
  }
  function loaded(callback) {
    if (viewer.animator.actions.length) callback();
    else setTimeout(() => loaded(callback), 20);
  }
  function mark_ready() {
    document.body.dataset.rcmReady = "0";
    requestAnimationFrame(() => requestAnimationFrame(() => {
      document.body.dataset.rcmReady = "1";
    }));
  }
  function open_controls() {
    // Meshcat's own panel, with the animation's play / pause / time open and
    // the scene tree folded; "#...&controls=0" leaves it closed.
    if (/controls=0/.test(location.hash)) return;
    const gui = viewer.gui;
    gui.open();
    if (gui.__folders && gui.__folders["Scene"]) gui.__folders["Scene"].close();
  }
  if (/legend=0/.test(location.hash)) document.getElementById("rcm-legend").style.display = "none";
  loaded(() => { open_controls(); apply(); mark_ready(); });
  window.addEventListener("hashchange", () => loaded(() => { apply(); mark_ready(); }));
  requestAnimationFrame(show);
})();
</script>
"""


def _with_overlay(page: str, scenario, signals, rows, frame_times, fps, metres_per_newton):
    data = json.dumps(_hud_data(signals, rows, frame_times, fps), separators=(",", ":"))
    extra = (_STYLE + legend_html(scenario, metres_per_newton)
             + f'\n<script id="rcm-data" type="application/json">{data}</script>\n' + _SCRIPT)
    end = page.rfind("</body>")
    if end < 0:
        raise RuntimeError("Meshcat's static page has no </body>: cannot add the legend")
    page = page[:end] + extra + page[end:]
    return page.replace("<title>Drake MeshCat</title>",
                        f"<title>rcm-drake replay: {html.escape(robot_label(scenario.robot))}, "
                        f"{html.escape(scenario.controller)}</title>", 1)
