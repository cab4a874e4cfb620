"""The libfranka path (hardware/franka_*): the FR3 model against franky-sim's, the F/T
derived in MuJoCo, the controller through pylibfranka against franky-sim end to end,
and its stops (stale F/T, a missed tick, a libfranka error). Skipped, with the reason,
without the optional extra ``rcm-drake[franka]``. Every test that serves starts its
own franky-sim on a loopback address (127.0.0.x, port 1337)."""
import json
import math
import os
import signal
import time

import numpy as np
import pytest

from rcm_drake.hardware.franka_controller import (
    FrankaControlConfig,
    FrankaController,
    FrankaStop,
    connect_robot,
    franka_scenario,
    payload_load,
)
from rcm_drake.hardware.franka_session import (
    FrankaSim,
    SimRecordFtSource,
    franka_missing,
    run_via_franka_sim,
)
from rcm_drake.plant import names
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import ScenarioError, dump_scenario, load_scenario, station_config

MISSING = franka_missing()
if MISSING:
    print(f"tests/test_franka.py: skipped: {MISSING}")
pytestmark = [pytest.mark.skipif(bool(MISSING), reason=str(MISSING)),
              # one worker: each test runs a simulator process of about one core
              pytest.mark.xdist_group("franka")]

SCENARIO = "diagrams/breathing_fr3.yaml"
#: The stops a test does not test, loosened: a loaded test machine runs late ticks and
#: the niced simulator may skip cycles (the path is tested, not the machine).
LOADED_MACHINE = dict(over_budget_in_row=10_000, missed_cycles_allowed=50)


@pytest.fixture(scope="module")
def scenario():
    return franka_scenario(load_scenario(SCENARIO, overrides=["duration_s=3"]))


@pytest.fixture(scope="module")
def station(scenario):
    return RcmStation(station_config(scenario))


def test_fr3_kinematics_match_franky_sim(station):
    """Drake's FR3 (models/fr3) and franky-sim's MuJoCo FR3: the same link-7 and
    flange poses (franky-sim's hand sits on the flange turned by -pi/4 about z)."""
    import mujoco  # noqa: F401 (the optional extra; the module is skipped without it)

    from rcm_drake.hardware.franka_sim import build_simulator, franky_body

    sim, robot, _ = build_simulator(load_scenario(SCENARIO), station)
    m, d = sim.model, sim.data
    link7 = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, franky_body("fr3_link7"))
    hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, franky_body("hand"))
    plant, ctx = station.control_plant, station.control_plant.CreateDefaultContext()
    c, s = math.cos(-math.pi / 4), math.sin(-math.pi / 4)
    R_flange_hand = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    lo = np.array([-2.7, -1.7, -2.8, -3.0, -2.8, 0.6, -3.0])
    hi = np.array([2.7, 1.7, 2.8, -0.2, 2.8, 4.5, 3.0])
    poses = [station.q0] + list(np.random.default_rng(1).uniform(lo, hi, (5, 7)))
    for q in poses:
        d.qpos[robot._qpos_addrs] = q
        mujoco.mj_kinematics(m, d)
        plant.SetPositions(ctx, station.control_handles.robot, q)
        X7 = plant.GetBodyByName("fr3_link7").EvalPoseInWorld(ctx)
        XF = plant.GetFrameByName(names.FLANGE).CalcPoseInWorld(ctx)
        np.testing.assert_allclose(d.xpos[link7], X7.translation(), atol=1e-9)
        np.testing.assert_allclose(d.xmat[link7].reshape(3, 3), X7.rotation().matrix(), atol=1e-9)
        np.testing.assert_allclose(d.xpos[hand], XF.translation(), atol=1e-9)
        np.testing.assert_allclose(d.xmat[hand].reshape(3, 3), XF.rotation().matrix() @ R_flange_hand, atol=1e-6)
    sim.cleanup()


def test_ft_in_mujoco_is_the_tool_wrench_on_the_sensor_in_S(station):
    """The F/T derived in MuJoCo (the tool's wrench on the sensor, about S, in S):
    at rest the weight of IDM and shaft at their centre of mass from Drake's model
    of them; a force pushing on the shaft adds itself and its moment about S."""
    import mujoco

    from rcm_drake.control.estimator import payload_body_indices
    from rcm_drake.hardware.franka_sim import FT_FORCE, FT_TORQUE, TOOL_BODIES, build_simulator

    sim, robot, _ = build_simulator(load_scenario(SCENARIO), station)  # no hooks: no wall
    m, d = sim.model, sim.data
    mass, com, inertia = payload_load(station)
    robot.set_load(mass, tuple(com), tuple(inertia))
    shaft = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TOOL_BODIES[names.SHAFT])
    adr = {n: int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, n)]) for n in (FT_FORCE, FT_TORQUE)}

    def settle(f_W, p_W):
        for _ in range(600):
            robot.joint_position_control(station.q0)
            d.xfrc_applied[shaft, :3] = f_W
            d.xfrc_applied[shaft, 3:] = np.cross(p_W - d.xipos[shaft], f_W)
            sim.step()
        return -np.concatenate([d.sensordata[adr[FT_TORQUE]:adr[FT_TORQUE] + 3],
                                d.sensordata[adr[FT_FORCE]:adr[FT_FORCE] + 3]])

    ft0 = settle(np.zeros(3), np.zeros(3))
    plant, ctx = station.control_plant, station.control_plant.CreateDefaultContext()
    plant.SetPositions(ctx, station.control_handles.robot, np.asarray(robot.inner_state.q))
    S = plant.GetFrameByName(names.SENSOR_FRAME)
    M = plant.CalcSpatialInertia(ctx, S, payload_body_indices(plant))
    X_WS = S.CalcPoseInWorld(ctx)
    R_SW = X_WS.rotation().inverse().matrix()
    f_S = R_SW @ np.array([0, 0, -9.81 * M.get_mass()])
    np.testing.assert_allclose(ft0, np.concatenate([np.cross(M.get_com(), f_S), f_S]), atol=2e-3)
    assert ft0[5] > 0.9 * np.linalg.norm(f_S)  # S's z points down the tool: the weight along +z
    p_W = d.xpos[shaft] + d.xmat[shaft].reshape(3, 3)[:, 2] * 0.1  # 0.1 m down the shaft
    f_W = np.array([2.0, 1.0, 0.0])
    ft1 = settle(f_W, p_W.copy())
    expected = np.concatenate([np.cross(R_SW @ (p_W - X_WS.translation()), R_SW @ f_W), R_SW @ f_W])
    np.testing.assert_allclose(ft1 - ft0, expected, atol=0.02)
    sim.cleanup()


def test_franka_scenario_refuses_other_robots():
    with pytest.raises(ScenarioError, match="robot = 'iiwa14'.*allowed: fr3"):
        franka_scenario(load_scenario("diagrams/breathing_iiwa.yaml"))


def test_via_franka_sim_end_to_end(tmp_path):
    """3 s of the breathing scenario on franky-sim through pylibfranka: an ordinary
    run folder, finite signals under a direct run's names, the trocar moved as the
    scenario says, the estimate follows the true wall force, the RCM holds, the
    per-tick cost recorded, and a clean stop at the end."""
    s = load_scenario(SCENARIO, overrides=["duration_s=3"])
    # The path, not the machine: a loaded test machine may run late ticks.
    config = FrankaControlConfig(velocity_feedforward_s=0.1, **LOADED_MACHINE)
    result = run_via_franka_sim(s, out_dir=tmp_path, figures=True, replay=False, config=config)
    m = json.loads((tmp_path / "metrics.json").read_text())
    for name in ("signals.npz", "index.html", "scenario.yaml", "diagram.dot"):
        assert (tmp_path / name).exists(), name
    assert m["franka"]["stop"] is None
    assert m["events"][-1]["event"] == "franka_stop"
    sig = dict(np.load(tmp_path / "signals.npz"))
    for name in ("t", "q", "q_cmd", "x_ee_W", "x_ins_W", "x_rcm_W", "x_trocar_W", "f_port_W", "port_point_W",
                 "f_rcm_hat_W", "ft_wrench_S", "eta", "case", "gamma_hat", "x_ins_desired_W"):
        assert name in sig, name
        assert np.all(np.isfinite(sig[name])), name
    assert sig["t"][-1] == pytest.approx(3.0, abs=0.01)
    # the trocar: the scenario's 1 cm sine at 0.25 Hz along x, from the controller's t = 0
    x0 = result.loop.station.config.port.trocar_position_W or [0.55, 0.0, 0.30]
    expected = x0[0] + 0.01 * np.sin(2 * np.pi * 0.25 * sig["t"])
    np.testing.assert_allclose(sig["x_trocar_W"][:, 0], expected, atol=2e-4)
    # the F/T reading carries the wall force: averaged over 1 s (the payload's vibration
    # accelerations, which the command's acceleration does not see, averaged out), the
    # case-1 estimate's error is below the force itself (docs/franka.md; over 0.2 s the
    # ratio was 0.36 to 0.67 in most runs here and up to 1.4 in one of about eight, over
    # 1 s 0.11 to 0.46, 0.99 at worst)
    box = np.ones(200) / 200  # samples of 5 ms

    def smooth(x):
        return np.stack([np.convolve(x[:, i], box, "valid") for i in range(3)], axis=1)[len(x) // 3:]

    err = smooth(sig["f_rcm_case1_W"] - sig["f_port_W"])
    assert np.sqrt(np.mean(np.sum(err ** 2, axis=1))) < np.sqrt(np.mean(np.sum(smooth(sig["f_port_W"]) ** 2, axis=1)))
    assert np.max(np.linalg.norm(sig["f_port_W"], axis=1)) > 0.1  # the wall did push
    assert m["rcm_error_mm"]["steady_max"] < 3.0  # a 1 cm motion of the trocar, followed
    tick = m["control_tick_us"]
    # every 1 ms cycle of the 3 s is either a tick run or a cycle the loaded machine missed
    missed = m["franka"]["missed_cycles"]
    assert missed < 600  # the path ran at the robot's rate, not a run of misses (seen: 0 to 276)
    assert tick["count"] + missed == pytest.approx(3000, abs=5)
    assert 0 < tick["p50"] <= tick["p99"] <= tick["max"]
    assert tick["period_us"] == pytest.approx(1000.0)


def _serve(scenario, tmp_path):
    path = tmp_path / "scenario.yaml"
    path.write_text(dump_scenario(scenario))
    sim = FrankaSim(path)
    sim.wait_ready()
    return sim


class _FtSource:
    """The simulator's F/T source, with ``after(t)`` called at each read (t: robot
    time since the start); returns True to stop handing over new readings."""

    def __init__(self, record, after):
        self.inner, self.after, self.t0, self.frozen = SimRecordFtSource(record), after, None, None

    def start(self, now_s):
        self.t0 = now_s
        self.inner.start(now_s)

    def read(self, now_s):
        if self.frozen is not None:
            ft, _, truth = self.frozen
            return ft, now_s - self.frozen_at, truth
        reading = self.inner.read(now_s)
        if self.after(now_s - self.t0):
            self.frozen, self.frozen_at = reading, now_s
        return reading


def _run_with(scenario, tmp_path, after, config=None):
    """The controller against a fresh franky-sim with an F/T source hook; returns
    (controller, the FrankaStop raised, the simulator)."""
    config = config or FrankaControlConfig(velocity_feedforward_s=0.1, **LOADED_MACHINE)
    controller = FrankaController(scenario, config=config)
    with _serve(scenario, tmp_path) as sim:
        robot = connect_robot(sim.host, config, controller.station)
        with pytest.raises(FrankaStop) as info:
            controller.run(robot, _FtSource(sim.record, lambda t: after(t, sim)))
        mode = None
        if info.value.kind != "libfranka_error":
            mode = robot.read_once().robot_mode
        del robot
    return controller, info.value, mode


def test_stale_ft_stops_the_motion(scenario, tmp_path):
    """No new F/T reading after 0.5 s: the motion stops within ft_timeout_s, with
    one message naming the setting; the robot is idle afterwards."""
    import pylibfranka

    controller, stop, mode = _run_with(scenario, tmp_path, lambda t, sim: t >= 0.5)
    assert stop.kind == "stale_ft"
    assert "stale F/T" in str(stop) and "ft_timeout_s" in str(stop)
    assert 0.5 < stop.t <= 0.5 + controller.config.ft_timeout_s + 0.003
    assert controller.events[-1]["event"] == "franka_stop_stale_ft"
    assert mode == pylibfranka.RobotMode.Idle
    assert controller.signals()["t"][-1] == pytest.approx(stop.t, abs=0.006)


def test_missed_tick_stops_the_motion(scenario, tmp_path):
    """The controller's process stalls 50 ms once: libfranka's period shows missed
    cycles beyond missed_cycles_allowed (10 here: above the 4 to 7 ms gaps two processes
    on a 2-core machine give now and then, docs/franka.md), and the motion stops."""
    import pylibfranka

    stalled = []

    def after(t, sim):
        if t >= 0.3 and not stalled:
            stalled.append(t)
            time.sleep(0.05)
        return False

    config = FrankaControlConfig(velocity_feedforward_s=0.1, over_budget_in_row=10_000, missed_cycles_allowed=10)
    controller, stop, mode = _run_with(scenario, tmp_path, after, config=config)
    assert stop.kind == "missed_tick"
    assert "missed_cycles_allowed" in str(stop)
    assert stalled and stalled[0] < stop.t <= stalled[0] + 0.06  # libfranka's clock ran on meanwhile
    assert mode == pylibfranka.RobotMode.Idle


def test_libfranka_error_stops_with_one_message(scenario, tmp_path):
    """The robot goes away (the simulator is killed) at 0.3 s: libfranka raises, the
    controller reports it as one libfranka_error and ends."""
    def after(t, sim):
        if t >= 0.3 and sim.process.poll() is None:
            os.kill(sim.process.pid, signal.SIGKILL)
        return False

    controller, stop, _ = _run_with(scenario, tmp_path, after)
    assert stop.kind == "libfranka_error"
    assert str(stop).startswith("libfranka error at t = ")
    assert stop.t >= 0.3
    assert [e["event"] for e in controller.events].count("franka_stop_libfranka_error") == 1


def test_start_pose_is_checked(tmp_path):
    """The robot away from the scenario's start pose: refused before any motion."""
    s = franka_scenario(load_scenario(SCENARIO, overrides=["duration_s=1"]))
    controller = FrankaController(s, config=FrankaControlConfig(start_tolerance_rad=1e-9))
    with _serve(s, tmp_path) as sim:
        robot = connect_robot(sim.host, controller.config, controller.station)
        with pytest.raises(FrankaStop, match="from the scenario's start pose") as info:
            controller.run(robot, SimRecordFtSource(sim.record))
        del robot
    assert info.value.kind == "start_pose"
    assert controller.counts["steps"] == 0


def test_cli_via_franka_sim_refuses_another_robot(tmp_path, capsys):
    """`rcm-drake run --via-franka-sim` on the iiwa: one line naming robot and fr3, exit 2."""
    from rcm_drake import cli

    code = cli.main(["run", "diagrams/breathing_iiwa.yaml", "--via-franka-sim", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert "robot = 'iiwa14'" in err[-1] and "allowed: fr3" in err[-1]


class _LcmRelay:
    """The lab's F/T path in one process: each read publishes the simulator's reading
    as an ``lcmt_force_torque`` on an in-process bus (as a sensor node would) and reads
    it back through :class:`LcmFtSource`; after ``stop_at`` s nothing is published."""

    def __init__(self, record, stop_at=math.inf):
        from drake import lcmt_force_torque
        from pydrake.lcm import DrakeLcm

        from rcm_drake.hardware.franka_controller import LcmFtSource

        self.msg_type = lcmt_force_torque
        self.bus = DrakeLcm("memq://")
        self.sim = SimRecordFtSource(record)
        self.lcm = LcmFtSource(self.bus, "FT_SENSOR")
        self.stop_at, self.t0, self.published = stop_at, None, 0

    def start(self, now_s):
        self.t0 = now_s
        self.sim.start(now_s)
        self.lcm.start(now_s)

    def read(self, now_s):
        ft, _, _ = self.sim.read(now_s)
        if ft is not None and now_s - self.t0 < self.stop_at:
            msg = self.msg_type()
            msg.timestamp = int(round((now_s - self.t0) * 1e3))
            msg.tx, msg.ty, msg.tz, msg.fx, msg.fy, msg.fz = (float(x) for x in ft)
            self.bus.Publish("FT_SENSOR", msg.encode())
            self.published += 1
        return self.lcm.read(now_s)


def test_ft_over_lcm_drives_the_controller_and_its_loss_stops_it(scenario, tmp_path):
    """The F/T reading over the LCM channel (lcmt_force_torque) as in a lab: the
    controller runs on it, and when the sensor node goes quiet at 0.6 s the motion
    stops as stale F/T."""
    config = FrankaControlConfig(velocity_feedforward_s=0.1, **LOADED_MACHINE)
    controller = FrankaController(scenario, config=config)
    with _serve(scenario, tmp_path) as sim:
        robot = connect_robot(sim.host, config, controller.station)
        relay = _LcmRelay(sim.record, stop_at=0.6)
        with pytest.raises(FrankaStop) as info:
            controller.run(robot, relay)
        del robot
    assert info.value.kind == "stale_ft"
    assert "no new F/T reading for" in str(info.value)
    assert 0.6 < info.value.t <= 0.6 + config.ft_timeout_s + 0.003
    assert relay.published >= 550
    sig = controller.signals()
    assert np.all(np.isfinite(sig["f_rcm_hat_W"])) and np.all(np.isfinite(sig["q_cmd"]))
    # the payload's weight (about 15 N along S's z) came over LCM; a loaded machine's
    # missed cycles shake the payload (once a sample fell under 10 N beside the suite)
    fz = sig["ft_wrench_S"][:, 5]
    assert np.all(np.isfinite(fz)) and 13.0 < np.median(fz) < 17.0 and np.mean(fz > 10.0) > 0.95
    assert np.all(np.isnan(sig["x_trocar_W"]))  # no ground truth on this path


def test_cli_control_franka_without_an_ft_reading_stops_at_once(scenario, tmp_path, capsys):
    """`rcm-drake control SCENARIO --franka HOST --lcm memq://`: no sensor node on the
    bus, so the motion stops at its first tick with one message; exit status 1."""
    from rcm_drake import cli

    with _serve(scenario, tmp_path) as sim:
        code = cli.main(["control", SCENARIO, "--franka", sim.host, "--lcm", "memq://", "--duration", "1"])
    err = capsys.readouterr().err
    assert code == 1
    assert "rcm-drake control: stopped: stale F/T at t = 0.000 s: no F/T reading yet" in err
    assert "control_tick_us" in err
