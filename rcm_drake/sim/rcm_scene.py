"""What the replay and the live view draw in Meshcat on top of Drake's own
illustration of the plant: the port, the forces and the RCM point, and a
camera framed on the instrument and the port.

One :class:`RcmScene` serves both: :mod:`rcm_drake.outputs.replay` feeds it the
logged signals frame by frame (into a Meshcat recording), and
:mod:`rcm_drake.sim.live_view` feeds it the diagram's ports during a run.

Objects (Meshcat paths under ``rcm/``, world frame W):

* ``rcm/port``: moves with the trocar centre x_trocar (translation only, as
  the trocar's three prismatic joints do); holds ``ring`` (the trocar ring, a
  torus around the cannula axis, which is the world z axis of the port frame),
  ``centre`` (a small sphere at the trocar centre). The translucent
  abdominal-wall patch and the cannula are the trocar model's own visuals.
* ``rcm/error``: a bar from the trocar centre towards the nearest point of
  the shaft axis, ERROR_MAGNIFICATION times as long as the RCM error (at
  true scale a 10 mm error is about 10 pixels of a full-instrument view; the
  legend says the factor).
* ``rcm/x_rcm``: the controller's RCM point x_rcm = x_ee + eta (x_ins - x_ee).
* ``rcm/forces/<name>``: arrows (cylinder + cone head) for the true port force
  f_port (at the port point, wide and translucent), the controller's RCM force
  estimate f_rcm_hat (at x_rcm, thin and opaque: inside the true arrow when the
  estimate is right) and the tip force f_tip (at x_ins). Length = |f| times
  ``metres_per_newton``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, MeshcatCone, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix

from rcm_drake.plant.station import StationConfig, port_geometry
from rcm_drake.scenario.trajectories import TrocarMotionConfig

ROOT = "rcm"


@dataclass(frozen=True)
class ArrowStyle:
    label: str
    rgba: tuple
    radius_m: float
    where: str  # the point it starts at, in words


#: Force arrows: name -> style. Colours kept apart from the iiwa's orange and
#: the grey of the IDM and shaft, so that a screenshot's pixels can be told apart.
ARROWS = {
    "f_port": ArrowStyle("f_port: true force of the wall on the shaft at the port",
                         (0.92, 0.08, 0.08, 0.55), 0.0045, "port point"),
    "f_rcm_hat": ArrowStyle("f_rcm_hat: the controller's RCM force estimate",
                            (0.10, 0.30, 1.00, 1.0), 0.0018, "x_rcm"),
    "f_tip": ArrowStyle("f_tip: force on the tip (tissue contact)",
                        (0.00, 0.75, 0.80, 1.0), 0.0030, "tip x_ins"),
}
RING_RGBA = (0.10, 0.80, 0.20, 1.0)
CENTRE_RGBA = (0.10, 0.80, 0.20, 1.0)
ERROR_RGBA = (1.00, 0.85, 0.00, 1.0)
X_RCM_RGBA = (0.85, 0.10, 0.85, 1.0)
WALL_RGBA = (0.90, 0.60, 0.55, 0.35)  # the trocar model's wall patch (models/trocar)

RING_MAJOR_RADIUS_M = 0.0085
ERROR_MAGNIFICATION = 5.0
RING_MINOR_RADIUS_M = 0.0016
HEAD_LENGTH_M = 0.010
HEAD_RADIUS_M = 0.005
TINY = 1e-6

#: Arrow scales to choose from (m/N), largest first.
SCALES_M_PER_N = (0.05, 0.02, 0.01, 0.005, 0.002, 0.001)


def choose_metres_per_newton(peak_force_N: float, longest_m: float = 0.12) -> float:
    """The largest scale of :data:`SCALES_M_PER_N` that draws ``peak_force_N``
    no longer than ``longest_m`` (1-2-5 steps, so the legend reads well)."""
    for scale in SCALES_M_PER_N:
        if not np.isfinite(peak_force_N) or peak_force_N * scale <= longest_m:
            return scale
    return SCALES_M_PER_N[-1]


def local_meshcat() -> Meshcat:
    """A Meshcat server bound to the loopback interface only."""
    params = MeshcatParams()
    params.host = "localhost"
    return Meshcat(params)


def _rgba(t) -> Rgba:
    return Rgba(*t)


def torus_mesh(major: float, minor: float, n_major: int = 48, n_minor: int = 12):
    """Vertices (3 x N) and faces (3 x M, int32) of a torus about z, centred at 0."""
    u = np.linspace(0, 2 * np.pi, n_major, endpoint=False)
    v = np.linspace(0, 2 * np.pi, n_minor, endpoint=False)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    r = major + minor * np.cos(vv)
    vertices = np.stack([r * np.cos(uu), r * np.sin(uu), minor * np.sin(vv)]).reshape(3, -1)
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    a = i * n_minor + j
    b = ((i + 1) % n_major) * n_minor + j
    c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
    d = i * n_minor + (j + 1) % n_minor
    faces = np.concatenate([np.stack([a, b, c]).reshape(3, -1),
                            np.stack([a, c, d]).reshape(3, -1)], axis=1)
    return np.asfortranarray(vertices, float), np.asfortranarray(faces, np.int32)


@dataclass
class SceneFrame:
    """One instant of the scene, world frame, SI units."""

    x_trocar_W: np.ndarray
    x_ee_W: np.ndarray
    x_ins_W: np.ndarray
    x_rcm_W: np.ndarray
    port_point_W: np.ndarray
    f_port_W: np.ndarray
    f_rcm_hat_W: np.ndarray
    f_tip_W: np.ndarray

    @staticmethod
    def from_signals(signals, i: int) -> "SceneFrame":
        return SceneFrame(**{k: np.asarray(signals[k][i], float)
                             for k in SceneFrame.__dataclass_fields__})


def rcm_error_foot(x_trocar, x_ee, x_ins) -> np.ndarray:
    """The point of the shaft axis (line x_ee -> x_ins) nearest the trocar centre."""
    n = x_ins - x_ee
    nn = float(n @ n)
    if not nn > 0:
        return np.array(x_ee, float)
    return x_ee + ((x_trocar - x_ee) @ n) / nn * n


def _segment(p, q):
    """Pose of a unit cylinder (z, centred) from p to q, and its length."""
    d = np.asarray(q, float) - np.asarray(p, float)
    length = float(np.linalg.norm(d))
    if not np.isfinite(length) or length < 1e-9:
        return RigidTransform(np.asarray(p, float) if np.isfinite(p).all() else np.zeros(3)), 0.0
    R = RotationMatrix.MakeFromOneVector(d / length, 2)
    return RigidTransform(R, 0.5 * (np.asarray(p) + np.asarray(q))), length


class RcmScene:
    """The port, force arrows and RCM point in one Meshcat instance."""

    def __init__(self, meshcat: Meshcat, metres_per_newton: float = 0.05):
        self.meshcat = meshcat
        self.metres_per_newton = float(metres_per_newton)

    def add_objects(self) -> None:
        mc = self.meshcat
        mc.Delete(ROOT)
        vertices, faces = torus_mesh(RING_MAJOR_RADIUS_M, RING_MINOR_RADIUS_M)
        mc.SetTriangleMesh(f"{ROOT}/port/ring", vertices, faces, _rgba(RING_RGBA))
        mc.SetObject(f"{ROOT}/port/centre", Sphere(0.0022), _rgba(CENTRE_RGBA))
        mc.SetObject(f"{ROOT}/error", Cylinder(0.0025, 1.0), _rgba(ERROR_RGBA))
        mc.SetObject(f"{ROOT}/x_rcm", Sphere(0.0035), _rgba(X_RCM_RGBA))
        for name, style in ARROWS.items():
            mc.SetObject(f"{ROOT}/forces/{name}/shaft", Cylinder(style.radius_m, 1.0),
                         _rgba(style.rgba))
            head = MeshcatCone(HEAD_LENGTH_M, max(HEAD_RADIUS_M, 2.2 * style.radius_m),
                               max(HEAD_RADIUS_M, 2.2 * style.radius_m))
            mc.SetObject(f"{ROOT}/forces/{name}/head", head, _rgba(style.rgba))

    def paths(self) -> list[str]:
        """Every path :meth:`add_objects` creates."""
        return ([f"{ROOT}/port/ring", f"{ROOT}/port/centre", f"{ROOT}/error", f"{ROOT}/x_rcm"]
                + [f"{ROOT}/forces/{n}/{part}" for n in ARROWS for part in ("shaft", "head")])

    def _arrow(self, name, p_W, f_W, t):
        """Arrow group at p along f; the shaft and head inside are set in the
        group frame (z along f)."""
        mc = self.meshcat
        f_W = np.asarray(f_W, float)
        n = float(np.linalg.norm(f_W)) if np.isfinite(f_W).all() else 0.0
        length = n * self.metres_per_newton
        if length < 1e-5 or not np.isfinite(p_W).all():
            # No force: the arrow shrinks to nothing where it starts.
            p = np.asarray(p_W, float) if np.isfinite(p_W).all() else np.zeros(3)
            mc.SetTransform(f"{ROOT}/forces/{name}", RigidTransform(p), time_in_recording=t)
            for part in ("shaft", "head"):
                mc.SetProperty(f"{ROOT}/forces/{name}/{part}", "scale", [TINY] * 3,
                               time_in_recording=t)
            return
        R = RotationMatrix.MakeFromOneVector(f_W / n, 2)
        mc.SetTransform(f"{ROOT}/forces/{name}", RigidTransform(R, p_W), time_in_recording=t)
        head = min(HEAD_LENGTH_M, 0.5 * length)
        shaft = length - head
        mc.SetTransform(f"{ROOT}/forces/{name}/shaft", RigidTransform([0, 0, 0.5 * shaft]),
                        time_in_recording=t)
        mc.SetProperty(f"{ROOT}/forces/{name}/shaft", "scale", [1.0, 1.0, max(shaft, TINY)],
                       time_in_recording=t)
        # The cone's apex is at its origin and it opens along its +z: apex at
        # the arrow's tip, opening back towards the start.
        mc.SetTransform(f"{ROOT}/forces/{name}/head",
                        RigidTransform(RotationMatrix.MakeXRotation(np.pi), [0, 0, length]),
                        time_in_recording=t)
        s = head / HEAD_LENGTH_M
        mc.SetProperty(f"{ROOT}/forces/{name}/head", "scale", [s, s, s], time_in_recording=t)

    def update(self, frame: SceneFrame, time_in_recording: float | None = None) -> None:
        mc, t = self.meshcat, time_in_recording
        x_T = frame.x_trocar_W
        if np.isfinite(x_T).all():
            mc.SetTransform(f"{ROOT}/port", RigidTransform(x_T), time_in_recording=t)
        foot = rcm_error_foot(x_T, frame.x_ee_W, frame.x_ins_W)
        X, length = _segment(x_T, x_T + ERROR_MAGNIFICATION * (foot - x_T))
        mc.SetTransform(f"{ROOT}/error", X, time_in_recording=t)
        mc.SetProperty(f"{ROOT}/error", "scale", [1.0, 1.0, max(length, TINY)],
                       time_in_recording=t)
        if np.isfinite(frame.x_rcm_W).all():
            mc.SetTransform(f"{ROOT}/x_rcm", RigidTransform(frame.x_rcm_W), time_in_recording=t)
        self._arrow("f_port", frame.port_point_W, frame.f_port_W, t)
        self._arrow("f_rcm_hat", frame.x_rcm_W, frame.f_rcm_hat_W, t)
        self._arrow("f_tip", frame.x_ins_W, frame.f_tip_W, t)


def camera_pose(p_W_trocar, n_W, motion_W=None, distance_m: float = 0.38,
                elevation_deg: float = 35.0, azimuth_deg: float = 35.0):
    """(camera position, target) framing the instrument and the port.

    The target is on the shaft a little distal of the trocar centre. The camera
    looks across the plane that holds the shaft axis n and the trocar's motion
    m (so the motion, and any misalignment it causes, is seen side on), turned
    ``azimuth_deg`` towards m and raised ``elevation_deg`` above the
    horizontal, so the wall patch and the trocar ring show as ellipses with the
    shaft through them; from the -y side when that leaves a choice, as Drake's
    default view does."""
    n = np.asarray(n_W, float) / np.linalg.norm(n_W)
    m = np.asarray(motion_W if motion_W is not None else [1.0, 0.0, 0.0], float)
    up = np.array([0.0, 0.0, 1.0])
    side = np.cross(n, m)
    if np.linalg.norm(side) < 1e-6:
        side = np.cross(n, [1.0, 0.0, 0.0])
    if np.linalg.norm(side) < 1e-6:
        side = np.array([0.0, 1.0, 0.0])
    side -= (side @ up) * up
    side /= np.linalg.norm(side)
    if side[1] > 0:
        side = -side
    towards_m = m - (m @ up) * up - (m @ side) * side
    towards_m = (towards_m / np.linalg.norm(towards_m) if np.linalg.norm(towards_m) > 1e-9
                 else np.cross(up, side))
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    horizontal = np.cos(az) * side + np.sin(az) * towards_m
    direction = np.cos(el) * horizontal + np.sin(el) * up
    target = np.asarray(p_W_trocar, float) + 0.05 * n
    return target + distance_m * direction, target


def port_camera_pose(station: StationConfig, trocar_motion: TrocarMotionConfig) -> tuple:
    """:func:`camera_pose` for the station's port and insertion direction and the
    trocar's motion (the scenario's ``trocar_motion``)."""

    p_WT, n_W, _, _ = port_geometry(station)
    m = trocar_motion
    return camera_pose(p_WT, n_W, None if m.kind == "none" else np.asarray(m.direction_W))


def frame_camera(meshcat: Meshcat, station: StationConfig, trocar_motion: TrocarMotionConfig) -> tuple:
    """Point Meshcat's camera at the station's port (:func:`port_camera_pose`);
    returns (camera, target)."""
    camera, target = port_camera_pose(station, trocar_motion)
    meshcat.SetCameraPose(camera, target)
    return camera, target
