"""The trocar filter's Kalman equations (plain numpy, world frame): the
constant-acceleration model, predict / update / innovation, the lateral basis and the
two measurements of the trocar state, the wall force across the shaft and a tracker
frame along it. The model and the choices: :mod:`.observer` and docs/hybrid.md."""
import math

import numpy as np

__all__ = ["ca_model", "kf_predict", "innovation_nis", "kf_update", "kf_update_scalar",
           "lateral_basis", "force_measurement", "tracker_axial_measurement"]


def ca_model(T: float, q: float):
    """(F, Q): constant-acceleration model of a 3-D point, state [x; v; a] (9), white
    jerk of PSD q (m^2/s^5) over a step T (exact discretisation)."""
    F1 = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    Q1 = q * np.array([[T**5 / 20, T**4 / 8, T**3 / 6], [T**4 / 8, T**3 / 3, T**2 / 2],
                       [T**3 / 6, T**2 / 2, T]])
    I3 = np.eye(3)
    return np.kron(F1, I3), np.kron(Q1, I3)


def kf_predict(s, P, F, Q):
    """Time update: ``(F s, F P F^T + Q)``."""
    return F @ s, F @ P @ F.T + Q


def innovation_nis(s, P, y, H, R):
    """(innovation, S, NIS): the innovation ``y - H s``, its covariance
    ``S = H P H^T + R`` and the normalised innovation squared ``nu^T S^-1 nu``
    (chi-square with dim(y) degrees of freedom for a consistent filter)."""
    innovation = y - H @ s
    S = H @ P @ H.T + R
    return innovation, S, float(innovation @ np.linalg.solve(S, innovation))


def kf_update(s, P, y, H, R, innovation=None, S=None):
    """Measurement update ``(s+, P+, innovation, S)``: ``s+ = s + G nu``,
    ``P+ = P - G S G^T`` (symmetrised), ``G = P H^T S^-1``; ``innovation`` and ``S``
    may be passed in from :func:`innovation_nis`."""
    if innovation is None:
        innovation = y - H @ s
        S = H @ P @ H.T + R
    PH = P @ H.T
    G = np.linalg.solve(S, PH.T).T
    P_new = P - G @ PH.T
    return s + G @ innovation, 0.5 * (P_new + P_new.T), innovation, S


def kf_update_scalar(s, P, y: float, h, r: float):
    """Measurement update for one scalar ``y = h . s`` of variance r."""
    Ph = P @ h
    S = float(h @ Ph) + r
    k = Ph / S
    P_new = P - np.outer(k, Ph)
    return s + k * (y - float(h @ s)), 0.5 * (P_new + P_new.T)


def lateral_basis(n, r_ref):
    """``E = [e1 e2]`` (3 x 2): orthonormal basis of the plane normal to the unit axis n,
    e1 along the part of ``r_ref`` normal to n, e2 = n x e1."""
    n0, n1, n2 = float(n[0]), float(n[1]), float(n[2])
    r0, r1, r2 = float(r_ref[0]), float(r_ref[1]), float(r_ref[2])
    k = r0 * n0 + r1 * n1 + r2 * n2
    a0, a1, a2 = r0 - k * n0, r1 - k * n1, r2 - k * n2
    m = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    a0, a1, a2 = a0 / m, a1 / m, a2 / m
    return np.array(((a0, n1 * a2 - n2 * a1), (a1, n2 * a0 - n0 * a2), (a2, n0 * a1 - n1 * a0)))


def force_measurement(f_W, x_c, v_c, E, K, B, tau=0.0):
    """The lateral-force measurement of the trocar state (item 1 of the module
    docstring): ``(y, H)`` with ``y = E^T (f + K x_c + B v_c)`` (2) and
    ``H = E^T [K I, (B - K tau) I, (K tau^2 - B tau) I]`` (2 x 9), so that
    ``y = H [x_T; v_T; a_T]`` for the wall model. With the controller's force low-pass
    ``1 / (1 + tau s)`` f is the low-passed force: then x_c, v_c are the low-passed RCM
    motion (the same filter) and the slow trocar enters to second order,
    ``LP(x_T) = x_T - tau v_T + tau^2 a_T``, ``LP(v_T) = v_T - tau a_T``."""
    y = E.T @ (f_W + K * x_c + B * v_c)
    Et = E.T
    H = np.hstack((K * Et, (B - K * tau) * Et, (K * tau * tau - B * tau) * Et))
    return y, H


def tracker_axial_measurement(x_m, n, age: float):
    """The tracker's position along the shaft as a measurement of the trocar state:
    ``(y, h)`` with ``y = n . x_m`` and ``h = n^T [I, -age I, age^2/2 I]`` (9), so that
    ``y = h . [x_T; v_T; a_T]`` for a frame taken ``age`` seconds ago (its latency plus
    the time since the frame): ``x_T(t - age) = x_T - age v_T + age^2/2 a_T`` in the
    constant-acceleration model."""
    n = np.asarray(n, float)
    return float(n @ np.asarray(x_m, float)), np.concatenate((n, -age * n, 0.5 * age * age * n))
