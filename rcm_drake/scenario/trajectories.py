"""The scenario's time functions (trocar motion, desired tip path, scripted
forces): their configs, as closed-form numpy functions, and as Drake trajectories
so that the per-step path evaluates them in C++ (``TrajectorySource``)."""
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from rcm_drake.core.checks import bad, is_finite, nonneg, one_of, positive, vec3
from rcm_drake.scenario.breathing import (
    breathing_displacement,
    heartbeat_displacement,
    read_recorded_csv,
    validate_trocar_kinds,
)

TROCAR_KINDS = ("none", "sine", "step", "breathing", "breathing_heartbeat", "recorded")
TIP_KINDS = ("hold", "circle", "line", "waypoints")
FORCE_SITES = ("port", "tip")


@dataclass
class TrocarMotionConfig:
    """Trocar displacement d(t) along direction_W, from start_s on (scenario key
    ``trocar_motion``).

    none: d = 0. sine: d = amplitude sin(2 pi f (t - start)) (peak to peak is
    twice the amplitude). step: d rises to amplitude over rise_s (smooth).
    breathing, breathing_heartbeat, recorded: see :mod:`rcm_drake.scenario.breathing`.
    """

    kind: str = "none"
    amplitude_m: float = 0.01
    frequency_hz: float = 0.25
    direction_W: list[float] = field(default_factory=lambda: [1.0, 0.0, 0.0])
    start_s: float = 0.0
    rise_s: float = 0.05
    #: breathing: the exponent n of sin^(2n) (1..3, Lujan et al. 1999; 2 is an assumption).
    breathing_n: int = 2
    #: breathing_heartbeat: cardiac ripple amplitude (m) and rate (Hz) (assumptions).
    heartbeat_amplitude_m: float = 0.0005
    heartbeat_hz: float = 1.2
    #: recorded: CSV file ``t,x,y,z`` (s, m, relative to the start position); a
    #: relative path is relative to the scenario file that sets it.
    file: str = ""


def validate_trocar_motion_config(m: TrocarMotionConfig, where: str = "trocar_motion") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    one_of(f"{where}.kind", m.kind, TROCAR_KINDS)
    nonneg(f"{where}.amplitude_m", m.amplitude_m)
    if m.amplitude_m > 0.1:
        bad(f"{where}.amplitude_m", m.amplitude_m, "at most 0.1 m (the trocar joints' range)")
    positive(f"{where}.frequency_hz", m.frequency_hz)
    vec3(f"{where}.direction_W", m.direction_W, nonzero=True)
    nonneg(f"{where}.start_s", m.start_s)
    positive(f"{where}.rise_s", m.rise_s)
    validate_trocar_kinds(m, where)


@dataclass
class TipWaypoint:
    """The tip's offset from its start position (world axes, m) reached at ``at_s``
    (an item of ``tip_trajectory.waypoints``)."""

    at_s: float = 0.0
    offset_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class TipTrajectoryConfig:
    """Desired tip (``ins``) path, starting where the tip is at t = 0 (scenario key
    ``tip_trajectory``).

    hold: stays. circle: radius_m around a centre, in the plane normal to
    normal_W (empty: the insertion direction), one turn per period_s. line:
    back and forth over length_m along direction_W, 1 - cos profile.
    waypoints: from its start (offset 0) at start_s the tip moves to each
    :class:`TipWaypoint`'s offset in turn, arriving at its ``at_s`` (times
    increasing, after start_s), on a straight line with a minimum-jerk profile
    ``10 x^3 - 15 x^4 + 6 x^5`` (at rest at every waypoint; the same offset twice is
    a hold), and stays at the last (e.g. a palpation: down, hold, up).
    """

    kind: str = "hold"
    radius_m: float = 0.01
    length_m: float = 0.02
    period_s: float = 8.0
    direction_W: list[float] = field(default_factory=lambda: [0.0, 1.0, 0.0])
    normal_W: list[float] = field(default_factory=list)
    start_s: float = 0.0
    waypoints: list[TipWaypoint] = field(default_factory=list)


def validate_tip_trajectory_config(tt: TipTrajectoryConfig, where: str = "tip_trajectory") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    one_of(f"{where}.kind", tt.kind, TIP_KINDS)
    nonneg(f"{where}.radius_m", tt.radius_m)
    nonneg(f"{where}.length_m", tt.length_m)
    positive(f"{where}.period_s", tt.period_s)
    vec3(f"{where}.direction_W", tt.direction_W, nonzero=True)
    vec3(f"{where}.normal_W", tt.normal_W, nonzero=True, allow_empty=True)
    nonneg(f"{where}.start_s", tt.start_s)
    last = tt.start_s
    for i, w in enumerate(tt.waypoints):
        if not (is_finite(w.at_s) and w.at_s > last):
            bad(f"{where}.waypoints[{i}].at_s", w.at_s,
                f"a time after the previous waypoint's (or start_s): > {last} s")
        last = w.at_s
        vec3(f"{where}.waypoints[{i}].offset_m", w.offset_m)
    if tt.kind == "waypoints" and not tt.waypoints:
        bad(f"{where}.waypoints", tt.waypoints, "at least one {at_s, offset_m} with kind: waypoints")


@dataclass
class ExternalForceConfig:
    """A scripted force on the shaft (an item of the scenario key
    ``external_forces``): ``at`` port (the shaft point in the trocar) or tip
    (``ins``), world frame, on from start_s to end_s with a ramp_s linear ramp at
    each end."""

    at: str = "port"
    force_W: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    start_s: float = 0.0
    end_s: float = 1.0
    ramp_s: float = 0.05


def validate_external_force_config(f: ExternalForceConfig, where: str) -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    one_of(f"{where}.at", f.at, FORCE_SITES)
    vec3(f"{where}.force_W", f.force_W)
    nonneg(f"{where}.start_s", f.start_s)
    if not (is_finite(f.end_s) and f.end_s > f.start_s):
        bad(f"{where}.end_s", f.end_s, f"a number > start_s ({f.start_s})")
    positive(f"{where}.ramp_s", f.ramp_s)

#: Knot spacing of the sampled trajectories (cubic Hermite with exact rates).
KNOT_DT = 0.005


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def trocar_displacement(m: TrocarMotionConfig, t: float):
    """Trocar displacement from its start and its rate, world frame (m, m/s)."""
    u = _unit(m.direction_W)
    tau = t - m.start_s
    if m.kind == "none" or tau <= 0.0:
        return np.zeros(3), np.zeros(3)
    if m.kind == "sine":
        w = 2 * np.pi * m.frequency_hz
        return m.amplitude_m * np.sin(w * tau) * u, m.amplitude_m * w * np.cos(w * tau) * u
    if m.kind in ("breathing", "breathing_heartbeat"):
        d, v = breathing_displacement(m.amplitude_m, m.frequency_hz, m.breathing_n, tau)
        if m.kind == "breathing_heartbeat":
            dh, vh = heartbeat_displacement(m.heartbeat_amplitude_m, m.heartbeat_hz, tau)
            d, v = d + dh, v + vh
        return d * u, v * u
    if m.kind == "recorded":
        t_rec, d_rec = read_recorded_csv(m.file)
        d = np.array([np.interp(tau, t_rec, d_rec[:, i]) for i in range(3)])
        k = np.searchsorted(t_rec, tau, side="right") - 1
        v = ((d_rec[k + 1] - d_rec[k]) / (t_rec[k + 1] - t_rec[k]) if k < len(t_rec) - 1
             else np.zeros(3))
        return d, v
    # step: smoothstep 3x^2 - 2x^3 over rise_s.
    x = min(tau / m.rise_s, 1.0)
    s = 3 * x**2 - 2 * x**3
    ds = (6 * x - 6 * x**2) / m.rise_s if x < 1.0 else 0.0
    return m.amplitude_m * s * u, m.amplitude_m * ds * u


def tip_path(tt: TipTrajectoryConfig, p_W_tip0, n_W_insertion, t: float):
    """Desired tip position and velocity, world frame; starts at p_W_tip0."""
    p0 = np.asarray(p_W_tip0, float)
    tau = t - tt.start_s
    if tt.kind == "hold" or tau <= 0.0:
        return p0.copy(), np.zeros(3)
    if tt.kind == "waypoints":
        return waypoint_path(tt, p0, t)
    w = 2 * np.pi / tt.period_s
    if tt.kind == "line":
        u = _unit(tt.direction_W)
        half = tt.length_m / 2
        return p0 + half * (1 - np.cos(w * tau)) * u, half * w * np.sin(w * tau) * u
    # circle in the plane normal to `normal`, through p0 at tau = 0.
    normal = _unit(tt.normal_W if len(tt.normal_W) else n_W_insertion)
    a = _unit(np.cross(normal, [0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9
              else np.cross(normal, [1.0, 0.0, 0.0]))
    b = np.cross(normal, a)
    r = tt.radius_m
    centre = p0 - r * a
    p = centre + r * (np.cos(w * tau) * a + np.sin(w * tau) * b)
    v = r * w * (-np.sin(w * tau) * a + np.cos(w * tau) * b)
    return p, v


def minimum_jerk(x: float) -> tuple[float, float]:
    """``s = 10 x^3 - 15 x^4 + 6 x^5`` on [0, 1] and ``ds/dx``: 0 to 1 with zero
    velocity and acceleration at both ends."""
    x = min(max(x, 0.0), 1.0)
    return x ** 3 * (10 - 15 * x + 6 * x * x), 30 * x * x * (1 - x) ** 2


def waypoint_path(tt: TipTrajectoryConfig, p0, t: float):
    """Position and velocity (world) of the ``waypoints`` path at time t: the leg
    from the previous offset (0 at start_s) to the waypoint whose time is next."""
    t_prev, o_prev = tt.start_s, np.zeros(3)
    for w in tt.waypoints:
        o = np.asarray(w.offset_m, float)
        if t < w.at_s:
            T = w.at_s - t_prev
            s, ds = minimum_jerk((t - t_prev) / T)
            return p0 + o_prev + s * (o - o_prev), (ds / T) * (o - o_prev)
        t_prev, o_prev = w.at_s, o
    return p0 + o_prev, np.zeros(3)


def external_force(forces: list[ExternalForceConfig], t: float):
    """Scripted forces at time t: (f_tip_W, f_port_W), trapezoidal in time."""
    out = {"tip": np.zeros(3), "port": np.zeros(3)}
    for f in forces:
        if t <= f.start_s or t >= f.end_s:
            continue
        ramp = min(f.ramp_s, (f.end_s - f.start_s) / 2)
        scale = min(1.0, (t - f.start_s) / ramp, (f.end_s - t) / ramp)
        out[f.at] = out[f.at] + scale * np.asarray(f.force_W, float)
    return out["tip"], out["port"]


def knot_times(t_end: float, t_start: float = 0.0):
    """The knots of the one grid every sampled time function uses, ``k KNOT_DT``:
    from the last one at or before ``t_start`` to past ``t_end`` (the same floats
    whatever the window, so a window's segments are those of the whole run's)."""
    k0 = int(math.floor(t_start / KNOT_DT + 1e-9))
    return KNOT_DT * np.arange(k0, _knots_to(t_end))


def _knots_to(t_end: float) -> int:
    """One past the index of the last knot of a run of ``t_end`` s."""
    return int(math.ceil((t_end + 2 * KNOT_DT) / KNOT_DT))


def hermite_through(t, pv) -> PiecewisePolynomial:
    """The cubic Hermite trajectory through knots ``t`` with values and rates ``pv``
    (a list of ``(p, v)``, one per knot)."""
    p = np.array([x[0] for x in pv]).T
    v = np.array([x[1] for x in pv]).T
    return PiecewisePolynomial.CubicHermite(t, p, v)


def _sample_hermite(fn, duration):
    t = knot_times(duration)
    return hermite_through(t, [fn(ti) for ti in t])


def trocar_trajectory(m: TrocarMotionConfig, duration: float) -> PiecewisePolynomial:
    """The trocar's displacement (3) as a trajectory (the TrajectorySource adds its
    rate). ``recorded``: piecewise linear through the file's rows (shifted by
    start_s), held after the last one; the others: cubic Hermite knots every KNOT_DT
    (:func:`knot_times`) with exact rates."""
    if m.kind == "recorded":
        t_rec, d_rec = read_recorded_csv(m.file)
        t, d = m.start_s + t_rec, d_rec
        if m.start_s > 0:
            t, d = np.concatenate(([0.0], t)), np.vstack((np.zeros(3), d))
        end = max(duration, t[-1]) + 2 * KNOT_DT
        t, d = np.append(t, end), np.vstack((d, d[-1]))
        return PiecewisePolynomial.FirstOrderHold(t, d.T)
    return _sample_hermite(lambda t: trocar_displacement(m, t), duration)


def tip_trajectory(tt: TipTrajectoryConfig, p_W_tip0, n_W, duration) -> PiecewisePolynomial:
    """The desired tip path ([p], 3): cubic Hermite knots every KNOT_DT with exact
    rates; ``hold``, a constant, as two knots."""
    if tt.kind == "hold":
        p0 = np.asarray(p_W_tip0, float).reshape(3, 1)
        t = KNOT_DT * np.array([0, _knots_to(duration) - 1])  # the whole run's first and last knots
        return PiecewisePolynomial.CubicHermite(t, np.hstack((p0, p0)), np.zeros((3, 2)))
    return _sample_hermite(lambda t: tip_path(tt, p_W_tip0, n_W, t), duration)


def trocar_knots(m: TrocarMotionConfig):
    """The function a long run samples a window at a time (:mod:`rcm_drake.sim.source_windows`):
    ``t -> (d, d_dot)`` on the knot grid; None for ``recorded`` (the file's rows, whose
    size does not grow with the run)."""
    return None if m.kind == "recorded" else (lambda t: trocar_displacement(m, t))


def tip_knots(tt: TipTrajectoryConfig, p_W_tip0, n_W):
    """As :func:`trocar_knots` for the tip path; None for ``hold`` (two knots)."""
    return None if tt.kind == "hold" else (lambda t: tip_path(tt, p_W_tip0, n_W, t))


def force_trajectory(forces: list[ExternalForceConfig], duration) -> PiecewisePolynomial:
    """Piecewise linear [f_tip_W; f_port_W] with knots at every ramp corner,
    so it is exact."""
    knots = {0.0, duration + KNOT_DT}
    for f in forces:
        ramp = min(f.ramp_s, (f.end_s - f.start_s) / 2)
        knots |= {f.start_s, f.start_s + ramp, f.end_s - ramp, f.end_s}
    t = np.array(sorted(k for k in knots if 0.0 <= k <= duration + KNOT_DT))
    samples = np.array([np.concatenate(external_force(forces, ti)) for ti in t]).T
    if len(t) < 2:
        t = np.array([0.0, 1.0])
        samples = np.zeros((6, 2))
    return PiecewisePolynomial.FirstOrderHold(t, samples)
