"""How much the F/T sensor can tell about the trocar's position ALONG the shaft
(issue 10's |x_rcm - x_trocar| target): a Cramer-Rao lower bound from a run's
logged signals.

Set-up: the tip is held, the port is frictionless (``environment.seal_damping = 0``).
The wall's force on the shaft (rcm_drake.plant.abdominal_wall.wall_force) is
``f = P (K (p_T - p_C) + B P (v_T - v_C))`` with n the unit shaft axis, P = I - n n^T
and C = x_ee + s n the shaft point nearest the trocar centre T. Write
``p_T = x_ee + s n + d`` with d _|_ n: then ``p_T - p_C = d`` and, since
``P (v_T - v_C) = P d(d)/dt`` (v_C = v_ee + s w x n is the rate of the shaft point at
C), ``f = P (K d + B P d(d)/dt)`` depends on the lateral offset d(t) only, never on s.

(a) Force channel: the sensor's force reading (the weld reaction) is f plus gravity
    and inertia of the payload, none of which depend on s: its Fisher information
    on s is exactly zero.
(b) Moment channel: f acts at C, so the moment about the sensor origin So is
    ``m = (p_SoEe + s n) x f + (gravity, inertia)``, and ``dm/ds = n x f``. With f
    KNOWN exactly (more than the sensor gives, so the bound stays a lower bound),
    and the moment noise white Gaussian with covariance Sigma_m (per axis in the
    sensor frame S: ``noise_std[0:3] * noise_scale``), sample k carries

        I_k = (n x f_k)^T R_WS Sigma_m^-1 R_WS^T (n x f_k)   [1/m^2],

    which for equal torque stds sigma_m is ``|n x f_k|^2 / sigma_m^2`` (frame-free).
    For an axial position s CONSTANT over a window of N sensor samples
    (independent noise draws) the Fisher information adds and any unbiased
    estimator has

        std(s_hat) >= 1 / sqrt(sum_k I_k).

    A time-varying s (breathing) is only harder: :func:`axial_crlb` also gives the
    bound for ``s(t) = s0 + a cos(w t) + b sin(w t)`` at a known breathing frequency
    (Fisher matrix ``J = sum_k I_k phi_k phi_k^T``, ``phi = [1, cos, sin]``; the
    bound on s(t_k) is ``sqrt(phi_k^T J^-1 phi_k)``; its peak over the window).

Left out, each only REMOVING information (so the bound stays valid): quantisation
of the reading, the low-pass filter, and not knowing f (the force channel's own
noise), the wall stiffness, the gravity/inertia terms. Sensor samples flagged stale
(dropouts) carry nothing new and are dropped. With ``seal_damping > 0`` there is an
axial force ``c (v_T - v_C) . n``: information on the axial VELOCITY that this
bound does not count (the result reports the rms axial force so that shows).

The lateral force needed for a bound b over N samples (isotropic sigma_m, f _|_ n):
``f_rms = sigma_m / (b sqrt(N))``.

Reproduce the table of docs/axial_observability.md: ``python -m
rcm_drake.analysis.axial_information`` (:func:`main`).
"""
from __future__ import annotations

import math

import numpy as np

from rcm_drake.analysis.metrics import steady_mask
from rcm_drake.plant import names


def moment_noise_std(sensor) -> np.ndarray | None:
    """The three torque noise stds (N m, sensor frame) of a SensorConfig, or None
    when the sensor adds no noise (disabled, noise_scale 0 or noise_std 0)."""
    if not sensor.enabled:
        return None
    std = np.asarray(sensor.noise_std, dtype=float)[:3] * float(sensor.noise_scale)
    if not np.any(std > 0):
        return None
    if np.any(std <= 0):
        raise ValueError(f"sensor.noise_std torque part {std.tolist()}: a zero-noise axis "
                         "would carry infinite information; give all three axes noise")
    return std


def axial_fisher_per_sample(n_W, f_W, sigma_m, R_WS=None) -> np.ndarray:
    """Fisher information (1/m^2) of one sensor sample on the axial coordinate s,
    row by row: ``(n x f)^T R_WS diag(sigma_m)^-2 R_WS^T (n x f)``.

    ``n_W``, ``f_W``: N x 3 (unit shaft axis, port force on the shaft, world);
    ``sigma_m``: the three torque stds in the sensor frame; ``R_WS``: N x 3 x 3
    sensor orientations, needed only when the stds differ (ValueError otherwise)."""
    n_W = np.atleast_2d(np.asarray(n_W, float))
    f_W = np.atleast_2d(np.asarray(f_W, float))
    sigma_m = np.asarray(sigma_m, float)
    g_W = np.cross(n_W, f_W)  # dm/ds, world
    if np.allclose(sigma_m, sigma_m[0], rtol=1e-12, atol=0.0):
        return np.einsum("ij,ij->i", g_W, g_W) / sigma_m[0] ** 2
    if R_WS is None:
        raise ValueError(f"torque noise stds {sigma_m.tolist()} differ between axes: pass the "
                         "sensor orientations R_WS (sensor_rotations(station, q))")
    g_S = np.einsum("kji,kj->ki", np.asarray(R_WS, float), g_W)  # R_SW g
    return np.einsum("ki,ki->k", g_S / sigma_m ** 2, g_S)


def sensor_rotations(station, q) -> np.ndarray:
    """R_WS (N x 3 x 3) of the sensor frame for each row of the robot's logged
    positions ``q``, from the station's control plant (Drake's kinematics)."""

    plant, robot = station.control_plant, station.control_handles.robot
    pc = plant.CreateDefaultContext()
    S = plant.GetFrameByName(names.SENSOR_FRAME)
    out = np.empty((len(q), 3, 3))
    for i, qi in enumerate(np.atleast_2d(q)):
        plant.SetPositions(pc, robot, qi)
        out[i] = S.CalcPoseInWorld(pc).rotation().matrix()
    return out


def sensor_sample_count(t0: float, t1: float, period: float) -> int:
    """Sensor samples k (at t = k period) with t0 <= k period <= t1."""
    eps = 1e-9 * period
    return int(math.floor((t1 + eps) / period) - math.ceil((t0 - eps) / period) + 1)


def axial_crlb(signals: dict, sensor, sensor_period_s: float, steady_fraction: float = 0.5,
               target_std_m: float = 1e-4, frequency_hz: float | None = None,
               R_WS=None) -> dict:
    """The Cramer-Rao bound on the trocar's axial position over the steady window.

    ``signals``: a run's signals (run_scenario(...).signals: ``t``, ``x_ee_W``,
    ``x_ins_W``, ``f_port_W``, optionally ``sensor_status``); ``sensor``: the run's
    SensorConfig; ``sensor_period_s``: its sample period (the scenario's
    control_period_s). The log may be coarser than the sensor: the sum over sensor
    samples is the mean per-row information times the number of SENSOR samples in
    the window (exact when the log period is the sensor period).

    Returns a dict: ``n_samples`` (sensor samples in the window), ``sigma_m_Nm``
    (torque stds), ``info_per_row`` (1/m^2, the window's rows), ``info_total``,
    ``crlb_std_m`` (constant axial position), ``crlb_std_breathing_m`` (peak bound of
    a sinusoid at ``frequency_hz``, if given), ``f_lat_rms_N`` and ``f_axial_rms_N``
    (port force across / along the shaft, rms over the window), ``f_lat_peak_N``,
    ``f_lat_needed_N`` (the rms lateral force for ``target_std_m``, constant position),
    ``f_lat_needed_breathing_N`` (the same for the sinusoid: the run's force history
    scaled until its peak bound is the target). Bounds and
    needed force are None without sensor noise (no bound)."""
    t = np.asarray(signals["t"], float)
    window = steady_mask(t, steady_fraction)
    n_W = np.asarray(signals["x_ins_W"], float) - np.asarray(signals["x_ee_W"], float)
    n_W = n_W[window] / np.linalg.norm(n_W[window], axis=1, keepdims=True)
    f_W = np.asarray(signals["f_port_W"], float)[window]
    f_ax = np.einsum("ij,ij->i", f_W, n_W)
    f_lat = f_W - f_ax[:, None] * n_W
    n_samples = sensor_sample_count(t[window][0], t[window][-1], sensor_period_s)
    out = dict(n_samples=n_samples, target_std_m=target_std_m,
               f_lat_rms_N=float(np.sqrt(np.mean(np.sum(f_lat ** 2, axis=1)))),
               f_lat_peak_N=float(np.max(np.linalg.norm(f_lat, axis=1))),
               f_axial_rms_N=float(np.sqrt(np.mean(f_ax ** 2))),
               sigma_m_Nm=None, info_per_row=None, info_total=0.0, crlb_std_m=None,
               crlb_std_breathing_m=None, f_lat_needed_N=None, f_lat_needed_breathing_N=None)
    sigma_m = moment_noise_std(sensor)
    if sigma_m is None:
        return out
    info = axial_fisher_per_sample(n_W, f_W, sigma_m,
                                   None if R_WS is None else np.asarray(R_WS)[window])
    if "sensor_status" in signals:  # stale samples (dropouts) repeat an old reading
        info = np.where(np.asarray(signals["sensor_status"])[window, 0] > 0.5, 0.0, info)
    weight = n_samples / len(info)  # sensor samples per log row
    total = float(np.sum(info) * weight)
    out.update(sigma_m_Nm=sigma_m.tolist(), info_per_row=info, info_total=total,
               crlb_std_m=1.0 / math.sqrt(total) if total > 0 else math.inf)
    # Lateral force for the target (isotropic form; the geometric mean std otherwise).
    s_eq = float(np.exp(np.mean(np.log(sigma_m))))
    out["f_lat_needed_N"] = s_eq / (target_std_m * math.sqrt(n_samples))
    if frequency_hz is not None:
        w = 2.0 * math.pi * frequency_hz
        phi = np.stack([np.ones_like(t[window]), np.cos(w * t[window]), np.sin(w * t[window])], 1)
        J = weight * (phi * info[:, None]).T @ phi
        var = np.einsum("ki,ij,kj->k", phi, np.linalg.inv(J), phi)
        out["crlb_std_breathing_m"] = float(np.sqrt(np.max(var)))
        # the bound scales as 1 / force: the run's force history scaled to reach the target
        out["f_lat_needed_breathing_N"] = out["f_lat_rms_N"] * out["crlb_std_breathing_m"] / target_std_m
    return out
