"""The payload identification run (the data and fit of
:mod:`rcm_drake.sensing.payload_identification`) on a scenario's station, and its error
budget against the plant's true payload (ground truth: for metrics and reports only)."""
import numpy as np

from rcm_drake.control.estimator import RcmForceEstimator, payload_body_indices
from rcm_drake.plant import names
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import station_config
from rcm_drake.sensing.payload_identification import (
    PayloadConfig,
    estimator_payload_params,
    identification_poses,
    identify_payload,
    sensed_means,
    static_readings,
)
from rcm_drake.sensing.sensor_model import SensorConfig

__all__ = ["identify", "identify_for_scenario", "true_payload", "report_text", "report_dict"]


def true_payload(station):
    """The plant's payload (ground truth, for metrics only): (mass, p_S_Scm)."""

    plant = station.plant
    pc = plant.CreateDefaultContext()
    M = plant.CalcSpatialInertia(pc, plant.GetFrameByName(names.SENSOR_FRAME), payload_body_indices(plant))
    return float(M.get_mass()), np.array(M.get_com())


def identify(payload: PayloadConfig, sensor: SensorConfig, period: float, station) -> tuple:
    """Run the payload identification that ``payload`` describes on ``station``,
    read through the sensor model ``sensor`` sampled every ``period`` s (the data
    and the fit of the module docstring). Returns (PayloadEstimate, poses)."""
    plant = station.control_plant
    robot = station.control_handles.robot
    lower = plant.GetPositionsFromArray(robot, plant.GetPositionLowerLimits())
    upper = plant.GetPositionsFromArray(robot, plant.GetPositionUpperLimits())
    poses = identification_poses(station.q0, lower, upper, payload.n_poses)
    g_S, true_readings, _ = static_readings(station, poses)
    means, sigma = sensed_means(true_readings, sensor, payload.samples_per_pose,
                                period, sensor.seed + payload.seed_offset)
    return identify_payload(g_S, means, sigma), poses


def identify_for_scenario(scenario, station=None) -> dict:
    """Identify the scenario's payload (see the module docstring) and its error
    budget. Returns a dict: ``estimate`` (PayloadEstimate), ``truth`` (mass,
    com, bias), ``errors`` (relative mass, com mm, bias), ``budget`` (noise per
    axis, parameter 1-sigma, and the RCM force estimate error at the start pose
    caused by the identified parameters), ``poses``."""

    s = scenario
    station = station or RcmStation(station_config(s))
    est, poses = identify(s.payload, s.sensor, s.control_period_s, station)
    m_true, c_true = true_payload(station)
    b_true = np.asarray(s.sensor.bias, float) if s.sensor.enabled else np.zeros(6)
    errors = dict(mass_rel=(est.mass_kg - m_true) / m_true,
                  com_mm=1e3 * float(np.linalg.norm(est.com_S - c_true)),
                  com_error_S_mm=(1e3 * (est.com_S - c_true)).tolist(),
                  bias_torque_Nm=float(np.linalg.norm(est.bias[:3] - b_true[:3])),
                  bias_force_N=float(np.linalg.norm(est.bias[3:] - b_true[3:])))
    noise = (np.asarray(s.sensor.noise_std, float) * s.sensor.noise_scale).tolist() if s.sensor.enabled else [0.0] * 6
    budget = dict(
        noise_std_per_reading=noise, samples_per_pose=s.payload.samples_per_pose,
        sigma_mass_rel=est.sigma_mass_kg / m_true, sigma_com_mm=(1e3 * est.sigma_com_S).tolist(),
        sigma_bias=est.sigma_bias.tolist(), chi2_per_dof=est.chi2_per_dof,
        condition_number=est.condition_number,
        **_estimate_error_at_start(s, station, est, m_true, c_true, b_true))
    return dict(estimate=est, truth=dict(mass_kg=m_true, com_S=c_true.tolist(), bias=b_true.tolist()),
                errors=errors, budget=budget, poses=[p.tolist() for p in poses])


def _estimate_error_at_start(s, station, est, m_true, c_true, b_true) -> dict:
    """The RCM force estimate's error at rest at the start pose caused by the
    identified parameters: the estimator block evaluated (inputs fixed) with the
    identified and with the true payload and bias, on the same noise-free
    reading (the true static reading plus the true bias)."""

    g_S, true_reading, _ = static_readings(station, [station.q0])
    reading = true_reading[0] + b_true
    out = {}
    for name, params in (("identified", estimator_payload_params(est)),
                         ("true", dict(payload_mass_kg=m_true, payload_com_S=list(c_true),
                                                  tare=list(b_true)))):
        e = RcmForceEstimator(station.control_plant, station.control_handles.robot,
                              period=s.control_period_s, **params)
        ctx = e.CreateDefaultContext()
        e.GetInputPort("ft_wrench_S").FixValue(ctx, reading)
        e.GetInputPort("robot_state").FixValue(ctx, np.concatenate([station.q0, np.zeros(len(station.q0))]))
        e.GetInputPort("robot_acceleration").FixValue(ctx, np.zeros(len(station.q0)))
        e.GetInputPort("eta").FixValue(ctx, [s.instrument.eta0])
        out[name] = {k: e.GetOutputPort(k).Eval(ctx).copy() for k in ("f_rcm_case1_W", "f_rcm_case2_W", "d_ins_W")}
    n = out["true"]["d_ins_W"] / np.linalg.norm(out["true"]["d_ins_W"])
    P = np.eye(3) - np.outer(n, n)
    err1 = out["identified"]["f_rcm_case1_W"] - out["true"]["f_rcm_case1_W"]
    err2 = out["identified"]["f_rcm_case2_W"] - out["true"]["f_rcm_case2_W"]
    return dict(f_rcm_case1_error_N=float(np.linalg.norm(P @ err1)),
                f_rcm_case2_error_N=float(np.linalg.norm(P @ err2)))


def report_text(result: dict) -> str:
    """The identification and its error budget as a short text table."""
    e, t, err, b = result["estimate"], result["truth"], result["errors"], result["budget"]
    noise = b["noise_std_per_reading"]
    lines = [
        f"payload identification: {e.n_poses} static poses, {b['samples_per_pose']} readings each "
        f"(condition number {b['condition_number']:.0f}, chi2/dof {b['chi2_per_dof']:.2f})",
        f"  noise per reading: torque {noise[0] * 1e3:.2f} mN m, force {noise[3] * 1e3:.1f} / {noise[5] * 1e3:.1f} mN",
        f"  mass      {e.mass_kg:.5f} kg  (true {t['mass_kg']:.5f}; error {100 * err['mass_rel']:+.4f} %, "
        f"1 sigma {100 * b['sigma_mass_rel']:.4f} %)",
        f"  com_S     {np.round(1e3 * e.com_S, 3).tolist()} mm  (true {np.round(1e3 * np.array(t['com_S']), 3).tolist()}; "
        f"error {err['com_mm']:.4f} mm, 1 sigma {np.round(b['sigma_com_mm'], 4).tolist()} mm)",
        f"  bias      torque {np.round(e.bias[:3], 5).tolist()} N m, force {np.round(e.bias[3:], 4).tolist()} N "
        f"(errors {err['bias_torque_Nm']:.2e} N m, {err['bias_force_N']:.2e} N)",
        f"  -> RCM force estimate error at the start pose: case 1 {b['f_rcm_case1_error_N'] * 1e3:.2f} mN, "
        f"case 2 {b['f_rcm_case2_error_N'] * 1e3:.2f} mN (lateral)",
        f"  target (mass 1 %, CoM 2 mm): {'met' if abs(err['mass_rel']) <= 0.01 and err['com_mm'] <= 2.0 else 'MISSED'}",
    ]
    return "\n".join(lines)


def report_dict(result: dict) -> dict:
    """The identification as plain data (identification.json): the estimate (mass in
    kg, com_S in m in the sensor frame S, bias [torque; force] in S), the truth, the
    errors, the budget and the poses."""
    e = result["estimate"]
    return dict(mass_kg=e.mass_kg, com_S_m=list(e.com_S), bias=list(e.bias), n_poses=e.n_poses,
                truth=result["truth"], errors=result["errors"], budget=result["budget"], poses=result["poses"])
