"""The payload's rotational inertia from a wrist excitation: what the static poses of
:mod:`rcm_drake.sensing.payload_identification` cannot see.

With the instrument out of the port (no force on it) the F/T moment reading is the
payload's Newton-Euler moment about the sensor origin So, in S (the estimator's model,
:class:`rcm_drake.control.estimator.RcmForceEstimator`):

    tau - b_tau = c x m g_S - m c x a_S - (I_SSo alpha_S + omega_S x I_SSo omega_S)

with m, c and b_tau from the static identification, g_S gravity, a_S the acceleration
of So, omega_S and alpha_S the angular velocity and acceleration of S (all in S). It is
linear in the six entries theta = [Ixx, Iyy, Izz, Ixy, Ixz, Iyz] of I_SSo:

    y = c x m g_S - m c x a_S - (tau - b_tau) = (L(alpha) + [omega]x L(omega)) theta,

L(u) theta = I_SSo u. Data: the measured (encoder-quantised) joint positions and the
raw F/T readings under a sum-of-sines excitation of the wrist joints; omega, alpha
and a from the robot's kinematic model at the positions smoothed and differentiated
by a Savitzky-Golay filter (non-causal: the fit runs after the excitation); the
readings go through the same smoothing, so both sides see the same filter.
Weighted least squares (the reading's noise); I_cm = I_SSo - m (|c|^2 1 - c c^T).
"""
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable, RotationalInertia

from rcm_drake.core.checks import bad, integer, one_of, positive

__all__ = ["INERTIA_SOURCES", "InertiaExcitationConfig", "validate_inertia_excitation_config",
           "wrist_excitation", "savitzky_golay_coefficients", "savitzky_golay", "sensor_kinematics", "inertia_regressor",
           "InertiaEstimate", "fit_rotational_inertia", "steiner"]

#: ``payload.inertia.source``: identified (the wrist excitation) | model (the simulated
#: payload's, exactly: an explicit ideal choice).
INERTIA_SOURCES = ("identified", "model")


@dataclass
class InertiaExcitationConfig:
    """The wrist excitation (``payload.inertia``): each of the last three joints
    follows ``amplitude_rad`` (sin(2 pi f t) + 0.5 sin(2 pi 2.3 f t)) with its own f of
    ``frequencies_hz``, faded in and out over ``ramp_s``, for ``duration_s`` s, the
    instrument out of the port and away from the patient (no tissue); the first
    ``settle_s`` s are not fitted; ``smoothing_s``: the Savitzky-Golay window (s,
    cubic); ``seed_offset``: the readings' noise seed is ``sensor.seed + seed_offset``."""

    source: str = "identified"
    amplitude_rad: float = 0.12
    frequencies_hz: list[float] = field(default_factory=lambda: [0.7, 1.1, 1.5])
    ramp_s: float = 0.5
    duration_s: float = 4.0
    settle_s: float = 0.3
    smoothing_s: float = 0.021
    seed_offset: int = 3


def validate_inertia_excitation_config(c: InertiaExcitationConfig, where: str = "payload.inertia") -> None:
    one_of(f"{where}.source", c.source, INERTIA_SOURCES)
    if not (isinstance(c.amplitude_rad, (int, float)) and 0 < c.amplitude_rad <= 0.3):
        bad(f"{where}.amplitude_rad", c.amplitude_rad, "a number in (0, 0.3] rad")
    f = c.frequencies_hz
    if not (isinstance(f, list) and len(f) == 3 and all(isinstance(x, (int, float)) and 0 < x <= 3 for x in f)
            and len(set(f)) == 3):
        bad(f"{where}.frequencies_hz", f, "three different numbers in (0, 3] Hz (one per wrist joint)")
    positive(f"{where}.ramp_s", c.ramp_s)
    positive(f"{where}.duration_s", c.duration_s)
    if not (isinstance(c.duration_s, (int, float)) and c.duration_s >= 2 * c.ramp_s + 1.0):
        bad(f"{where}.duration_s", c.duration_s, f"a number >= 2 ramp_s + 1 s ({2 * c.ramp_s + 1.0:g})")
    if not (isinstance(c.settle_s, (int, float)) and 0 <= c.settle_s < c.duration_s / 2):
        bad(f"{where}.settle_s", c.settle_s, f"a number in [0, duration_s / 2 = {c.duration_s / 2:g}) s")
    if not (isinstance(c.smoothing_s, (int, float)) and 0 < c.smoothing_s <= 0.2):
        bad(f"{where}.smoothing_s", c.smoothing_s, "a number in (0, 0.2] s")
    integer(f"{where}.seed_offset", c.seed_offset)


def wrist_excitation(c: InertiaExcitationConfig, n: int, period: float):
    """The commanded offsets from the start pose and their rates at the samples
    k = 0 .. K-1 (K = duration / period): (t (K), p (K x n) rad, pdot (K x n) rad/s);
    only the last three joints move."""
    K = max(int(round(c.duration_s / period)), 2)
    t = np.arange(K) * period
    s = np.clip(np.minimum(t, c.duration_s - t) / c.ramp_s, 0.0, 1.0)
    w = 0.5 * (1.0 - np.cos(math.pi * s))
    sdot = np.where((t < c.ramp_s), 1.0, np.where(c.duration_s - t < c.ramp_s, -1.0, 0.0)) / c.ramp_s
    wdot = 0.5 * math.pi * np.sin(math.pi * s) * sdot
    p, pdot = np.zeros((K, n)), np.zeros((K, n))
    for j, f in enumerate(c.frequencies_hz):
        i = n - 3 + j
        u = np.sin(2 * math.pi * f * t) + 0.5 * np.sin(2 * math.pi * 2.3 * f * t)
        udot = 2 * math.pi * f * (np.cos(2 * math.pi * f * t) + 1.15 * np.cos(2 * math.pi * 2.3 * f * t))
        p[:, i] = c.amplitude_rad * w * u
        pdot[:, i] = c.amplitude_rad * (wdot * u + w * udot)
    return t, p, pdot


def savitzky_golay_coefficients(window: int, deriv: int, h: float, order: int = 3) -> np.ndarray:
    """The ``window`` (odd) weights of :func:`savitzky_golay`: the ``deriv``-th
    derivative at the centre of the least-squares polynomial of ``order``."""
    half = (int(window) | 1) // 2
    V = np.vander(np.arange(-half, half + 1, dtype=float), order + 1, increasing=True)
    return np.linalg.pinv(V)[deriv] * math.factorial(deriv) / h**deriv


def savitzky_golay(x, window: int, deriv: int, h: float, order: int = 3) -> np.ndarray:
    """The ``deriv``-th derivative of the samples ``x`` (K x ...) along axis 0 by a
    Savitzky-Golay filter: a least-squares polynomial of ``order`` over ``window``
    (odd) samples spaced ``h``, evaluated at the centre; the ends (half a window) are
    NaN (not extrapolated)."""
    window = int(window) | 1
    half = window // 2
    coeffs = savitzky_golay_coefficients(window, deriv, h, order)
    x = np.asarray(x, float)
    out = np.full(x.shape, np.nan)
    K = x.shape[0]
    if K < window:
        return out
    # correlate along axis 0: out[k] = sum_j coeffs[j] x[k - half + j]
    acc = np.zeros((K - 2 * half,) + x.shape[1:])
    for j, cj in enumerate(coeffs):
        acc += cj * x[j:K - 2 * half + j]
    out[half:K - half] = acc
    return out


def sensor_kinematics(plant, plant_context, robot, frame_S, q, v, vdot):
    """Per sample (rows of q, v, vdot: the robot's positions, velocities and
    accelerations): omega_S, alpha_S (the angular velocity and acceleration of S in
    the world), a_S (the translational acceleration of So) and R_WS, from Drake's
    spatial-velocity Jacobian of So and its bias acceleration, expressed in S.
    Returns (omega (K x 3), alpha (K x 3), a (K x 3), R_WS (K x 3 x 3))."""
    world = plant.world_frame()
    K = len(q)
    omega, alpha, a = np.empty((K, 3)), np.empty((K, 3)), np.empty((K, 3))
    R = np.empty((K, 3, 3))
    zero = np.zeros(3)
    cols = plant.GetVelocitiesFromArray(robot, np.arange(plant.num_velocities(), dtype=float)).astype(int)
    for k in range(K):
        plant.SetPositions(plant_context, robot, q[k])
        plant.SetVelocities(plant_context, robot, v[k])
        J = plant.CalcJacobianSpatialVelocity(plant_context, JacobianWrtVariable.kV, frame_S, zero, world,
                                              frame_S)[:, cols]
        b = plant.CalcBiasSpatialAcceleration(plant_context, JacobianWrtVariable.kV, frame_S, zero, world,
                                              frame_S).get_coeffs()
        A = J @ vdot[k] + b
        omega[k] = J[:3] @ v[k]
        alpha[k], a[k] = A[:3], A[3:]
        R[k] = frame_S.CalcPoseInWorld(plant_context).rotation().matrix()
    return omega, alpha, a, R


def _L(u):
    """(K x 3 x 6): L(u) theta = I u for theta = [Ixx, Iyy, Izz, Ixy, Ixz, Iyz]."""
    K = len(u)
    L = np.zeros((K, 3, 6))
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    L[:, 0, 0], L[:, 0, 3], L[:, 0, 4] = x, y, z
    L[:, 1, 1], L[:, 1, 3], L[:, 1, 5] = y, x, z
    L[:, 2, 2], L[:, 2, 4], L[:, 2, 5] = z, x, y
    return L


def _skew_rows(w):
    K = len(w)
    S = np.zeros((K, 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -w[:, 2], w[:, 1]
    S[:, 1, 0], S[:, 1, 2] = w[:, 2], -w[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -w[:, 1], w[:, 0]
    return S


def inertia_regressor(omega_S, alpha_S) -> np.ndarray:
    """(K x 3 x 6): I alpha + omega x (I omega) = Y theta, per sample."""
    omega_S, alpha_S = np.asarray(omega_S, float), np.asarray(alpha_S, float)
    return _L(alpha_S) + _skew_rows(omega_S) @ _L(omega_S)


def steiner(mass: float, c) -> np.ndarray:
    """m (|c|^2 1 - c c^T): the shift of a rotational inertia from the centre of
    mass to a point at -c from it."""
    c = np.asarray(c, float)
    return mass * (float(c @ c) * np.eye(3) - np.outer(c, c))


@dataclass
class InertiaEstimate:
    """The fit: ``I_SSo_S`` and ``I_cm_S`` (3 x 3, kg m^2, in S, about So and about the
    centre of mass); ``cov`` (6 x 6) of theta; ``sigma`` one standard deviation of
    each entry of theta; ``chi2_per_dof``; ``samples``; ``physically_valid``
    (Drake's RotationalInertia.CouldBePhysicallyValid of I_cm: positive moments,
    triangle inequality)."""

    I_SSo_S: np.ndarray
    I_cm_S: np.ndarray
    cov: np.ndarray
    sigma: np.ndarray
    chi2_per_dof: float
    samples: int
    condition_number: float
    physically_valid: bool


def _matrix(theta):
    xx, yy, zz, xy, xz, yz = theta
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def fit_rotational_inertia(omega_S, alpha_S, a_S, g_S, tau_S, mass: float, com_S, sigma_tau) -> InertiaEstimate:
    """Weighted least squares of the module's model over the samples (rows).

    ``tau_S`` (K x 3): moment readings minus the bias; ``g_S``: gravity in S per
    sample (m/s^2); ``mass``, ``com_S``: from the static identification;
    ``sigma_tau`` (3): the standard deviation of a moment sample (> 0). Rows with a
    non-finite entry (the smoothing's ends) are left out."""
    omega_S, alpha_S, a_S, g_S, tau_S = (np.asarray(x, float).reshape(-1, 3)
                                         for x in (omega_S, alpha_S, a_S, g_S, tau_S))
    c = np.asarray(com_S, float)
    ok = np.all(np.isfinite(np.hstack([omega_S, alpha_S, a_S, g_S, tau_S])), axis=1)
    if np.count_nonzero(ok) < 10:
        raise ValueError(f"need at least 10 finite samples, got {int(np.count_nonzero(ok))}")
    omega_S, alpha_S, a_S, g_S, tau_S = (x[ok] for x in (omega_S, alpha_S, a_S, g_S, tau_S))
    y = np.cross(c, mass * g_S) - mass * np.cross(c, a_S) - tau_S
    Y = inertia_regressor(omega_S, alpha_S)
    s = np.broadcast_to(np.asarray(sigma_tau, float), (3,))
    if not np.all(s > 0):
        raise ValueError("sigma_tau must be > 0")
    w = np.tile(1.0 / s, len(y))
    A = Y.reshape(-1, 6) * w[:, None]
    b = y.reshape(-1) * w
    theta, *_ = np.linalg.lstsq(A, b, rcond=None)
    cov = np.linalg.inv(A.T @ A)
    r = b - A @ theta
    dof = A.shape[0] - 6
    I_SSo = _matrix(theta)
    I_cm = I_SSo - steiner(mass, c)
    valid = bool(RotationalInertia(I_cm[0, 0], I_cm[1, 1], I_cm[2, 2], I_cm[0, 1], I_cm[0, 2],
                                   I_cm[1, 2]).CouldBePhysicallyValid())
    return InertiaEstimate(I_SSo_S=I_SSo, I_cm_S=I_cm, cov=cov, sigma=np.sqrt(np.diag(cov)),
                           chi2_per_dof=float(r @ r / dof), samples=int(len(y)),
                           condition_number=float(np.linalg.cond(A)), physically_valid=valid)
