"""The live view (``rcm-drake run --meshcat``) draws the same scene as the
replay in a Meshcat instance while the loop runs, from the diagram's own
ports, and changes nothing in the simulation. No browser: the scene is read
back from the Meshcat instance."""
import struct

import numpy as np
import pytest

from rcm_drake.cli import main
from rcm_drake.outputs.replay import shared_meshcat
from rcm_drake.outputs.run_folder import collect_signals, run_scenario, simulate
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario, station_config
from rcm_drake.sim.closed_loop import build_closed_loop
from rcm_drake.sim.rcm_scene import RcmScene, port_camera_pose

OVERRIDES = ["duration_s=0.5", "output.replay=false", "trocar_motion.frequency_hz=0.5"]


def _doubles(packed: bytes, key: bytes, n: int) -> np.ndarray:
    """The msgpack array of ``n`` doubles after ``key`` in one of Meshcat's
    messages (array header, then 0xcb + 8 big-endian bytes per number)."""
    header = bytes([0x90 | n]) if n < 16 else b"\xdc" + struct.pack(">H", n)
    i = packed.index(key + header) + len(key) + len(header)
    assert all(packed[i + 9 * k] == 0xCB for k in range(n))
    return np.array([struct.unpack(">d", packed[i + 9 * k + 1:i + 9 * k + 9])[0]
                     for k in range(n)])


def transform_in(meshcat, path) -> np.ndarray:
    """The 4x4 pose Meshcat holds for ``path`` (column-major in the message)."""
    return _doubles(meshcat._GetPackedTransform(path), b"matrix", 16).reshape(4, 4).T


#: The tests on the live and plain runs share them: one xdist worker.
SHARES_RUNS = pytest.mark.xdist_group("live_view_runs")


@pytest.fixture(scope="module")
def runs():
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", OVERRIDES)
    meshcat = shared_meshcat()
    loop = build_closed_loop(s, meshcat=meshcat)
    context, _ = simulate(loop)
    live = dict(loop=loop, context=context, signals=collect_signals(loop, context))
    plain = run_scenario(s, figures=False)
    return s, meshcat, live, plain


@SHARES_RUNS
def test_live_view_draws_the_scene_from_the_running_diagram(runs):
    s, meshcat, live, _ = runs
    for path in ["scene/iiwa14", "scene/trocar", "scene/instrument"] + RcmScene(meshcat).paths():
        assert meshcat.HasPath(path), path
    # The port group sits at the trocar centre of the last publish (t = 0.5 s,
    # the run's end, a multiple of the 1/32 s period; the trocar is then
    # 10 mm sin(2 pi 0.5 Hz 0.5 s) = 10 mm off its start).
    sig = live["signals"]
    X_port = transform_in(meshcat, "rcm/port")
    assert X_port[:3, 3] == pytest.approx(sig["x_trocar_W"][-1], abs=1e-9)
    assert np.linalg.norm(X_port[:3, 3] - sig["x_trocar_W"][0]) > 5e-3
    # x_rcm too: the controller's point, not the trocar's.
    assert transform_in(meshcat, "rcm/x_rcm")[:3, 3] == pytest.approx(sig["x_rcm_W"][-1],
                                                                       abs=1e-9)
    # The live system reads the shaft's ends from the plant's body poses: the
    # same tip as the run folder computes from the joint angles.
    view = live["loop"].diagram.GetSubsystemByName("rcm_scene_live")
    context = view.GetMyContextFromRoot(live["context"])
    frame = view.frame(context)
    assert frame.x_ins_W == pytest.approx(sig["x_ins_W"][-1], abs=1e-6)
    assert frame.x_ee_W == pytest.approx(sig["x_ee_W"][-1], abs=1e-6)


@SHARES_RUNS
def test_live_view_changes_nothing_in_the_simulation(runs):
    _, _, live, plain = runs
    for key in ("q", "f_port_W", "f_rcm_hat_W", "x_trocar_W", "eta"):
        np.testing.assert_array_equal(live["signals"][key], plain.signals[key], err_msg=key)


@SHARES_RUNS
def test_camera_of_the_live_view_is_the_replays(runs):
    s, meshcat, _, _ = runs
    camera, _ = port_camera_pose(station_config(s), s.trocar_motion)
    # SetCameraPose leaves /Cameras/default at the identity and puts the
    # camera's position, in three.js's y-up axes (x, z, -y), on its object.
    assert transform_in(meshcat, "/Cameras/default") == pytest.approx(np.eye(4))
    packed = meshcat._GetPackedProperty("/Cameras/default/rotated/<object>", "position")
    assert _doubles(packed, b"value", 3) == pytest.approx(
        [camera[0], camera[2], -camera[1]], abs=1e-9)


def test_cli_realtime_rate_must_be_a_number_at_least_zero(capsys):
    with pytest.raises(SystemExit) as e:
        main(["run", str(DIAGRAMS_DIR / "breathing_iiwa.yaml"), "--out", "/nonexistent",
              "--realtime-rate", "-1"])
    assert e.value.code == 2
    assert "allowed: a number >= 0" in capsys.readouterr().err


def test_cli_realtime_rate_is_the_simulators_target_rate(tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(DIAGRAMS_DIR / "breathing_iiwa.yaml"), "--out", str(out),
                 "--set", "duration_s=0.05", "--realtime-rate", "0.5", "--quiet",
                 "--no-replay"]) == 0
    assert load_scenario(out / "scenario.yaml").simulator.target_realtime_rate == 0.5
