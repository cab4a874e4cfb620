"""franky-sim (a MuJoCo simulator that serves the libfranka network protocol, by
others) embedded in a process of its own, with the surgical set-up added: what
``rcm-drake run SCENARIO --via-franka-sim`` talks to through pylibfranka.

The MuJoCo scene is franky-sim's FR3 (its own assets, used through the installed
package, with Franka's hand, which the simulator needs) plus the tool, written here
from the scenario's Drake station: bodies ``rcm_ft_sensor`` (welded to ``fr3_link7``
at the flange), ``rcm_idm`` and ``rcm_shaft``, each with the Drake body's pose in its
parent and its mass, centre of mass and rotational inertia, no collision geometry
(as in the Drake model). The sensor frame S is a site on ``rcm_idm`` (its origin, as
``ft_sensor_frame`` is the ``idm`` body frame); MuJoCo's force and torque sensors on
it give the interaction wrench between ``rcm_idm`` and its parent ``rcm_ft_sensor``.

Per simulator step (1 ms):

* pre-step hook (franky-sim's ``register_pre_step_callback``): the abdominal wall,
  :func:`rcm_drake.plant.abdominal_wall.wall_force` (the station's own function)
  between the trocar centre (the scenario's trocar motion, evaluated at the
  controller's time: at rest until the controller starts) and the shaft line, from
  the shaft's pose and velocity in MuJoCo (kinematics recomputed first), applied to
  ``rcm_shaft`` in ``data.xfrc_applied`` (force at C, moved to the body's centre of
  mass with its moment);
* post-step hook: the F/T reading ``ft_wrench_S`` = [torque; force] the tool exerts
  on the sensor about S, in S (docs/conventions.md; MuJoCo's sensors report the
  parent's wrench on the child, so it is their negative), and the ground truth
  (trocar position, wall force, port point C, K_env) written to a shared-memory
  record (:class:`SimRecord`) stamped with the libfranka message id of the state
  that follows. The reading is that of the step's start state (MuJoCo evaluates
  its sensors before integrating), one message older than that state.

The controller reads only the F/T part of the record; the ground truth goes to the
run folder's signals. Started as ``rcm-drake franka-sim`` (:func:`serve`).
"""
from __future__ import annotations

import math
import os
import signal
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from multiprocessing import resource_tracker, shared_memory

import numpy as np

from rcm_drake.core.checks import ScenarioError
from rcm_drake.plant import names
from rcm_drake.plant.abdominal_wall import wall_force, wall_gains_at
from rcm_drake.plant.station import RcmStation, port_geometry
from rcm_drake.scenario import load_scenario, station_config
from rcm_drake.scenario.trajectories import trocar_knots, trocar_trajectory
from rcm_drake.sim.source_windows import SourceWindows

try:  # the optional extra: pip install 'rcm-drake[franka]'
    import mujoco
    from franky_sim.mujoco_simulator import MUJOCO_DEFAULT_KP, MUJOCO_DEFAULT_KV, MujocoSimulator
    from franky_sim.simulation_server import SimulationServer
    FRANKY_SIM_MISSING = None
except ImportError as e:  # pragma: no cover - depends on the environment
    mujoco = MujocoSimulator = SimulationServer = MUJOCO_DEFAULT_KP = MUJOCO_DEFAULT_KV = None
    FRANKY_SIM_MISSING = f"franky-sim / mujoco not importable ({e}); install rcm-drake[franka]"

__all__ = ["SimRecord", "FrankaSimConfig", "TOOL_BODIES", "build_simulator", "FRANKY_SIM_MISSING",
           "franky_body", "position_law_lag_s", "serve"]

#: The tool's bodies in the MuJoCo scene: Drake body name -> MuJoCo body name.
TOOL_BODIES = {names.SENSOR_BODY: "rcm_ft_sensor", names.IDM_BODY: "rcm_idm", names.SHAFT: "rcm_shaft"}
#: The MuJoCo site at the sensor frame S, and the sensors on it.
FT_SITE, FT_FORCE, FT_TORQUE = "rcm_ft_site", "rcm_ft_force", "rcm_ft_torque"
#: The prefix franky-sim gives the first robot's names.
ROBOT_PREFIX = "robot0_"
#: The simulator's fixed step (franky-sim: 1 kHz).
SIM_STEP_S = 0.001


def position_law_lag_s() -> list:
    """Per joint D/K (s) of franky-sim's joint-position law ``tau = K (q_c - q) - D dq``
    (plus Coriolis and gravity): the lag it has tracking a moving command, which the
    client feeds forward (FrankaControlConfig.velocity_feedforward_s)."""
    return [float(d) / float(k) for k, d in zip(MUJOCO_DEFAULT_KP, MUJOCO_DEFAULT_KV)]


def franky_body(name: str) -> str:
    """The MuJoCo name of a link of franky-sim's first robot (e.g. ``fr3_link7``)."""
    return ROBOT_PREFIX + name


class SimRecord:
    """The shared-memory record between the simulator process (writer) and the
    controller's process (reader): float64 fields (``FIELDS``) under a sequence
    counter (odd while a write is in progress; a reader retries)."""

    FIELDS = {"seq": 1, "message_id": 1, "ft_wrench_S": 6, "x_trocar_W": 3, "f_port_W": 3,
              "port_point_W": 3, "K_env_W": 3, "start_message_id": 1, "status": 1}
    #: status values
    STARTING, READY, FAILED = 0.0, 1.0, -1.0
    TRUTH = ("x_trocar_W", "f_port_W", "port_point_W", "K_env_W")

    def __init__(self, name: str | None = None):
        size = sum(self.FIELDS.values())
        self.owner = name is None
        self.shm = shared_memory.SharedMemory(name=name, create=self.owner, size=8 * size)
        if not self.owner:
            # Python < 3.13 registers an attached segment with this process's resource
            # tracker, which would unlink it at exit: the creator owns it.
            resource_tracker.unregister(self.shm._name, "shared_memory")
        self.array = np.ndarray((size,), dtype=np.float64, buffer=self.shm.buf)
        self.slices, i = {}, 0
        for key, n in self.FIELDS.items():
            self.slices[key] = slice(i, i + n)
            i += n
        if self.owner:
            self.array[:] = 0.0
            self.array[self.slices["message_id"]] = -1.0
            self.array[self.slices["start_message_id"]] = math.nan
        self._seq = 0

    @property
    def name(self) -> str:
        return self.shm.name

    def get(self, key: str):
        v = self.array[self.slices[key]]
        return float(v[0]) if v.size == 1 else v.copy()

    def set(self, key: str, value) -> None:
        self.array[self.slices[key]] = value

    def write(self, message_id: int, ft, truth: dict) -> None:
        a, sl = self.array, self.slices
        self._seq += 1
        a[0] = 2 * self._seq - 1
        a[sl["message_id"]] = message_id
        a[sl["ft_wrench_S"]] = ft
        for key in self.TRUTH:
            a[sl[key]] = truth[key]
        a[0] = 2 * self._seq

    def read(self, timeout_s: float = 0.1):
        """(message_id, ft_wrench_S (6), truth {name: 3}) of one consistent write. A
        writer descheduled mid-write (a loaded machine) is waited for, yielding the CPU,
        up to ``timeout_s`` of wall time."""
        a, sl = self.array, self.slices
        deadline = None
        while True:
            for _ in range(100):
                seq = a[0]
                if seq % 2 == 0:
                    mid = a[sl["message_id"]][0]
                    ft = a[sl["ft_wrench_S"]].copy()
                    truth = {key: a[sl[key]].copy() for key in self.TRUTH}
                    if a[0] == seq:
                        return mid, ft, truth
            now = time.monotonic()
            if deadline is None:
                deadline = now + timeout_s
            elif now > deadline:
                raise RuntimeError(f"franky-sim record: no consistent read in {timeout_s:g} s "
                                   "(the writer is stuck mid-write)")
            time.sleep(0)  # let the writer run

    def close(self) -> None:
        self.array = None
        self.shm.close()
        if self.owner:
            self.shm.unlink()


@dataclass
class FrankaSimConfig:
    """``host``: the loopback address the simulator serves on (port 1337, fixed by
    libfranka); ``realtime``: franky-sim's pacing (1: at most real time)."""

    host: str = "127.0.0.2"
    realtime: float = 1.0


def flange_body(station: RcmStation):
    """The robot link that carries the flange frame (the station's control plant)."""
    return station.control_plant.GetFrameByName(names.FLANGE).body()


def _fmt(v) -> str:
    return " ".join(f"{float(x):.12g}" for x in v)


def _tool_xml(parent: ET.Element, station: RcmStation) -> None:
    """Append the tool's bodies (poses and inertias from the station's control plant)
    below ``parent`` (the MuJoCo element of ``fr3_link7``)."""
    plant = station.control_plant
    ctx = plant.CreateDefaultContext()
    chain = [names.SENSOR_BODY, names.IDM_BODY, names.SHAFT]
    elem, parent_body = parent, flange_body(station)
    for name in chain:
        body = plant.GetBodyByName(name)
        X_PB = parent_body.EvalPoseInWorld(ctx).inverse() @ body.EvalPoseInWorld(ctx)
        q = X_PB.rotation().ToQuaternion()
        child = ET.SubElement(elem, "body", name=TOOL_BODIES[name], pos=_fmt(X_PB.translation()),
                              quat=_fmt([q.w(), q.x(), q.y(), q.z()]))
        M = body.default_spatial_inertia()
        com = M.get_com()
        I = M.Shift(com).CalcRotationalInertia().CopyToFullMatrix3()
        ET.SubElement(child, "inertial", pos=_fmt(com), mass=f"{M.get_mass():.12g}",
                      fullinertia=_fmt([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]))
        if name == names.IDM_BODY:
            X_BS = plant.GetFrameByName(names.SENSOR_FRAME).GetFixedPoseInBodyFrame()
            qs = X_BS.rotation().ToQuaternion()
            ET.SubElement(child, "site", name=FT_SITE, pos=_fmt(X_BS.translation()),
                          quat=_fmt([qs.w(), qs.x(), qs.y(), qs.z()]), size="0.005", group="4")
        if name == names.SHAFT:
            L = plant.GetFrameByName(names.INS).GetFixedPoseInBodyFrame().translation()[2]
            r = station.config.instrument.radius_m
            ET.SubElement(child, "geom", type="capsule", fromto=f"0 0 0 0 0 {L:.12g}", size=f"{r:.6g}",
                          contype="0", conaffinity="0", mass="0", rgba="0.7 0.7 0.7 1")
        elem, parent_body = child, body


def _find_body(root: ET.Element, name: str) -> ET.Element:
    for e in root.iter("body"):
        if e.get("name") == name:
            return e
    raise RuntimeError(f"franky-sim's scene has no body {name!r}")


class _Hooks:
    """The pre-step wall and post-step readout (see the module docstring)."""

    def __init__(self, sim, robot, station: RcmStation, scenario, record: SimRecord):
        self.sim, self.robot, self.record = sim, robot, record
        self.L = station.control_plant.GetFrameByName(names.INS).GetFixedPoseInBodyFrame().translation()[2]
        env = station.config.environment
        self.K0, self.B0, self.changes, self.c_seal = env.K_env, env.B_env, env.changes, env.seal_damping
        self.p_WP = port_geometry(station.config)[0]
        motion = scenario.trocar_motion  # a long run's, a window at a time (sim.source_windows)
        self.trocar_window = SourceWindows().window(
            trocar_knots(motion), lambda: trocar_trajectory(motion, scenario.duration_s), scenario.duration_s)
        self.trocar = self.trocar_window.trajectory
        self.trocar_rate = self.trocar.derivative(1)
        self.vel = np.zeros(6)
        self.messages = 0  # the id of the next state message (libfranka's clock)
        self.truth = {key: np.zeros(3) for key in SimRecord.TRUTH}
        self.parent = os.getppid()
        self.model = None

    def _bind(self) -> None:
        """The MuJoCo ids, once the simulator has built its model."""
        m = self.model = self.sim.model
        self.data = self.sim.data
        self.shaft = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TOOL_BODIES[names.SHAFT])
        sensor = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, n)  # noqa: E731
        self.force_adr = int(m.sensor_adr[sensor(FT_FORCE)])
        self.torque_adr = int(m.sensor_adr[sensor(FT_TORQUE)])

    def _t(self) -> float:
        start = self.record.get("start_message_id")
        return 0.0 if math.isnan(start) else max(0.0, (self.messages - start) * SIM_STEP_S)

    def pre_step(self, _sim) -> None:
        if self.model is None:
            self._bind()
        m, d = self.model, self.data
        server = self.robot.server
        if server is None or not server.udp_connected:
            self.messages = 0
        t = self._t()
        if (trocar := self.trocar_window.advance(t)) is not None:
            self.trocar, self.trocar_rate = trocar, trocar.derivative(1)
        p_WT = self.p_WP + self.trocar.value(t).ravel()
        v_WT = self.trocar_rate.value(t).ravel() if t > 0 else np.zeros(3)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        b = self.shaft
        p_ee = d.xpos[b]
        n = d.xmat[b].reshape(3, 3)[:, 2]
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, self.vel, 0)
        K, B = wall_gains_at(t, self.K0, self.B0, self.changes)
        f, p_C, _ = wall_force(p_WT.tolist(), v_WT.tolist(), p_ee.tolist(), n.tolist(), self.vel[3:].tolist(),
                               self.vel[:3].tolist(), self.L, K, B, self.c_seal)
        f = np.array(f)
        d.xfrc_applied[b, :3] = f
        d.xfrc_applied[b, 3:] = np.cross(np.array(p_C) - d.xipos[b], f)
        self.truth["x_trocar_W"][:] = p_WT
        self.truth["f_port_W"][:] = f
        self.truth["port_point_W"][:] = p_C
        self.truth["K_env_W"][:] = K

    def post_step(self, _sim) -> None:
        d = self.data
        ft = np.empty(6)
        # MuJoCo's sensors: the parent's (sensor side's) wrench on the child (rcm_idm);
        # the sensor reports the tool's wrench on it.
        ft[:3] = -d.sensordata[self.torque_adr:self.torque_adr + 3]
        ft[3:] = -d.sensordata[self.force_adr:self.force_adr + 3]
        server = self.robot.server
        connected = server is not None and server.udp_connected
        self.record.write(self.messages if connected else -1, ft, self.truth)
        if connected:
            self.messages += 1
        if self.messages % 500 == 0 and os.getppid() != self.parent:
            raise SystemExit(0)  # the controller's process is gone


def build_simulator(scenario, station: RcmStation | None = None, record: SimRecord | None = None,
                    start: bool = True):
    """franky-sim's MujocoSimulator with the tool and the hooks; ``start``: built
    (else franky-sim's SimulationServer starts it). Returns (sim, robot, hooks);
    hooks is None without a ``record``."""
    if FRANKY_SIM_MISSING:
        raise ScenarioError(f"--via-franka-sim: {FRANKY_SIM_MISSING}")
    station = station or RcmStation(station_config(scenario))
    sim = MujocoSimulator()
    sim.init()
    robot = sim.add_robot(initial_q=tuple(float(x) for x in station.q0))
    _tool_xml(_find_body(sim.worldbody, franky_body(flange_body(station).name())), station)
    sensors = ET.SubElement(sim.scene, "sensor")
    ET.SubElement(sensors, "force", name=FT_FORCE, site=FT_SITE)
    ET.SubElement(sensors, "torque", name=FT_TORQUE, site=FT_SITE)
    if start:
        sim.start()
    hooks = None
    if record is not None:
        hooks = _Hooks(sim, robot, station, scenario, record)
        sim.register_pre_step_callback(hooks.pre_step)
        sim.register_post_step_callback(hooks.post_step)
    return sim, robot, hooks


def serve(scenario_file, host: str, record_name: str, realtime: float = 1.0) -> int:
    """The simulator process (``rcm-drake franka-sim``, which ``run --via-franka-sim``
    starts): the scenario's set-up on franky-sim at ``host``:1337 until SIGTERM, the
    record in the shared memory ``record_name`` (created by the caller). Returns the
    exit status."""
    record = SimRecord(record_name)
    try:
        scenario = load_scenario(scenario_file)
        sim, robot, hooks = build_simulator(scenario, record=record, start=False)
        server = SimulationServer(sim, hostname_candidates=[host])
        server.init()
    except Exception as e:
        record.set("status", SimRecord.FAILED)
        print(f"rcm-drake franky-sim: error: {e}", file=sys.stderr)
        record.close()
        return 1

    def stop(*_):
        server.running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    record.set("status", SimRecord.READY)
    try:
        server.run_forever(realtime=realtime)
    except SystemExit:
        pass
    finally:
        server.cleanup()
        sim.cleanup()
        record.close()
    return 0

