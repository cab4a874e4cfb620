"""The identification runs on a scenario's station: the payload's (the data and fit
of :mod:`rcm_drake.sensing.payload_identification`) with its error budget against the
plant's true payload, and the servo's (the excitation and fit of
:mod:`rcm_drake.control.servo_model`) against the station's true servo (ground truth:
for reports only)."""
import copy
import dataclasses
import math

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.common.yaml import yaml_dump_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from rcm_drake.control import equations as rm
from rcm_drake.control.estimator import RcmForceEstimator, payload_body_indices
from rcm_drake.control.inputs import (
    ControllerInputsConfig,
    nominal_servo_model,
    servo_model_from_config,
    uses_servo_model,
)
from rcm_drake.control.servo_model import excitation, fit_servo
from rcm_drake.core.checks import ScenarioError, whole_multiple
from rcm_drake.plant import names
from rcm_drake.plant.measured_signals import MeasuredJointSignals
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import station_config
from rcm_drake.sensing.inertia_identification import (
    InertiaEstimate,
    fit_rotational_inertia,
    savitzky_golay,
    savitzky_golay_coefficients,
    sensor_kinematics,
    wrist_excitation,
)
from rcm_drake.sensing.payload_identification import (
    PayloadConfig,
    estimator_payload_params,
    identification_poses,
    identify_payload,
    residual_scatter,
    sensed_means,
    static_readings,
)
from rcm_drake.sensing.sensor_model import FtSensorModel, SensorConfig, noise_std_from_scatter

__all__ = ["identify", "identify_for_scenario", "true_payload", "true_inertia_cm_S",
           "inertia_identification_data", "identify_inertia", "inertia_for", "report_text", "report_dict",
           "servo_identification_data", "identify_servo", "servo_model_for",
           "identify_servo_for_scenario", "servo_report_text", "servo_report_dict"]


def true_payload(station):
    """The plant's payload (ground truth, for metrics only): (mass, p_S_Scm)."""

    plant = station.plant
    pc = plant.CreateDefaultContext()
    M = plant.CalcSpatialInertia(pc, plant.GetFrameByName(names.SENSOR_FRAME), payload_body_indices(plant))
    return float(M.get_mass()), np.array(M.get_com())


def true_inertia_cm_S(station) -> np.ndarray:
    """The plant's payload rotational inertia about its centre of mass, in S (ground
    truth, for metrics only), kg m^2."""
    plant = station.plant
    pc = plant.CreateDefaultContext()
    M = plant.CalcSpatialInertia(pc, plant.GetFrameByName(names.SENSOR_FRAME), payload_body_indices(plant))
    return M.Shift(M.get_com()).CalcRotationalInertia().CopyToFullMatrix3()


def inertia_identification_data(payload: PayloadConfig, sensor: SensorConfig, inputs: ControllerInputsConfig,
                                period: float, station) -> dict:
    """The wrist excitation of ``payload.inertia`` on a copy of ``station`` without
    tissue (before the patient), the instrument out of the port: the command as a
    C++ ``TrajectorySource`` (smooth between the samples), the measured (encoder-quantised) positions from
    ``MeasuredJointSignals`` and the readings from ``FtSensorModel`` (``sensor``, its
    faults left out, seed ``sensor.seed + inertia.seed_offset``), logged every
    ``period``. Returns ``t``, ``q`` (K x n, measured), ``reading`` (K x 6) and the
    station used."""
    c = payload.inertia
    quiet = RcmStation(dataclasses.replace(station.config, tissue=[]))
    q0 = np.asarray(quiet.q0, float)
    n = len(q0)
    t, p, pdot = wrist_excitation(c, n, period)
    # The commanded positions as a C1 cubic through the samples (a joint interpolator's
    # smooth motion between them) with their rates: at a 5 ms period a stepped command
    # would excite the stiff servo far above the sampling's Nyquist rate.
    q_traj = PiecewisePolynomial.CubicHermite(t, (q0 + p).T, pdot.T)
    command = PiecewisePolynomial.CubicHermite(t, np.vstack([(q0 + p).T, pdot.T]),
                                               np.vstack([pdot.T, q_traj.derivative(2).vector_values(t)]))
    builder = DiagramBuilder()
    st = builder.AddSystem(quiet)
    source = builder.AddSystem(TrajectorySource(command))
    builder.Connect(source.get_output_port(), st.GetInputPort("robot_desired_state"))
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(6))).get_output_port(),
                    st.GetInputPort("trocar_desired_state"))
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(6))).get_output_port(),
                    st.GetInputPort("external_force_W"))
    measured = builder.AddSystem(MeasuredJointSignals(n, q0, period, inputs.position_resolution_rad,
                                                      inputs.velocity_cutoff_hz))
    builder.Connect(st.GetOutputPort("robot_state"), measured.GetInputPort("robot_state"))
    noisy = dataclasses.replace(sensor, dropouts=[], nonfinite_bursts=[], seed=sensor.seed + c.seed_offset)
    ft = builder.AddSystem(FtSensorModel(noisy, period=period))
    builder.Connect(st.GetOutputPort("ft_wrench_S"), ft.ft_wrench_true_input)
    q_log = LogVectorOutput(measured.GetOutputPort("position_measured"), builder, period)
    r_log = LogVectorOutput(ft.ft_wrench_output, builder, period)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ctx = simulator.get_mutable_context()
    diagram.SetRandomContext(ctx, RandomGenerator(int(noisy.seed)))
    quiet.set_instrument_inserted(diagram.GetMutableSubsystemContext(quiet, ctx), False)
    simulator.AdvanceTo(t[-1] + 0.5 * period)
    K = len(t)
    q = q_log.FindLog(ctx).data().T[:K]
    reading = r_log.FindLog(ctx).data().T[:K]
    return dict(t=t[:len(q)], q=q, reading=reading, station=quiet)


def identify_inertia(payload: PayloadConfig, sensor: SensorConfig, inputs: ControllerInputsConfig, period: float,
                     station, static) -> InertiaEstimate:
    """The payload's rotational inertia (rcm_drake.sensing.inertia_identification):
    the data of :func:`inertia_identification_data`, the kinematics from the control
    plant at the smoothed measured positions, the static identification ``static``
    (PayloadEstimate: mass, centre of mass, bias) for the rest of the moment. One
    ScenarioError naming ``payload.inertia`` when the fit is not a physical inertia."""
    c = payload.inertia
    data = inertia_identification_data(payload, sensor, inputs, period, station)
    window = max(int(round(c.smoothing_s / period)) | 1, 7)  # a cubic needs a few more samples
    q = savitzky_golay(data["q"], window, 0, period)
    v = savitzky_golay(data["q"], window, 1, period)
    vdot = savitzky_golay(data["q"], window, 2, period)
    tau = savitzky_golay(data["reading"][:, :3], window, 0, period) - np.asarray(static.bias[:3])
    keep = np.flatnonzero((data["t"] >= c.settle_s) & np.all(np.isfinite(q), axis=1))
    plant, robot = station.control_plant, station.control_handles.robot
    omega, alpha, a, R_WS = sensor_kinematics(plant, plant.CreateDefaultContext(), robot,
                                              plant.GetFrameByName(names.SENSOR_FRAME),
                                              q[keep], v[keep], vdot[keep])
    g_S = np.einsum("kji,j->ki", R_WS, np.array([0.0, 0.0, -9.81]))
    # one smoothed sample's noise: the reading's, reduced by the smoothing's gain
    window_gain = math.sqrt(float(np.sum(savitzky_golay_coefficients(window, 0, period) ** 2)))
    sigma = np.maximum(noise_std_from_scatter(static.reading_std, sensor)[:3] * window_gain, 1e-6)
    est = fit_rotational_inertia(omega, alpha, a, g_S, tau[keep], static.mass_kg, static.com_S, sigma)
    if not est.physically_valid:
        raise ScenarioError(
            f"payload.inertia: the wrist excitation's fit is not a physical rotational inertia "
            f"(moments {np.round(np.linalg.eigvalsh(est.I_cm_S), 6).tolist()} kg m^2); allowed: a larger "
            "amplitude_rad or a longer duration_s, or inertia.source: model")
    return est


#: Start-up inertia identifications already run in this process (as _IDENTIFIED for
#: the servo): the set-up in YAML form and the static fit -> I_cm_S.
_INERTIA = {}


def inertia_for(payload: PayloadConfig, sensor: SensorConfig, inputs: ControllerInputsConfig, period: float,
                station, static) -> np.ndarray:
    """The identified rotational inertia about the centre of mass in S that the
    estimator uses (:func:`identify_inertia`, once per set-up and process: the run is
    deterministic, its noise drawn from its seed)."""
    key = (yaml_dump_typed(station.config), yaml_dump_typed(payload), yaml_dump_typed(sensor),
           yaml_dump_typed(inputs), float(period), static.mass_kg, tuple(static.com_S), tuple(static.bias),
           tuple(static.reading_std))
    if key not in _INERTIA:
        _INERTIA[key] = identify_inertia(payload, sensor, inputs, period, station, static).I_cm_S
    return _INERTIA[key].copy()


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
    means, sigma, scatter = sensed_means(true_readings, sensor, payload.samples_per_pose,
                                         period, sensor.seed + payload.seed_offset)
    est = identify_payload(g_S, means, sigma)
    if payload.samples_per_pose == 1:  # no scatter within a pose: the fit's residual shows the noise
        scatter = residual_scatter(g_S, means, est)
        est = identify_payload(g_S, means, noise_std_from_scatter(scatter, sensor) + 1e-9)
    return dataclasses.replace(est, reading_std=scatter), poses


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
        noise_std_per_reading=noise, reading_scatter_measured=est.reading_std.tolist(),
        samples_per_pose=s.payload.samples_per_pose,
        sigma_mass_rel=est.sigma_mass_kg / m_true, sigma_com_mm=(1e3 * est.sigma_com_S).tolist(),
        sigma_bias=est.sigma_bias.tolist(), chi2_per_dof=est.chi2_per_dof,
        condition_number=est.condition_number,
        **_estimate_error_at_start(s, station, est, m_true, c_true, b_true))
    inertia = None
    if s.payload.inertia.source == "identified":
        fit = identify_inertia(s.payload, s.sensor, s.controller_inputs, s.control_period_s, station, est)
        I_true = true_inertia_cm_S(station)
        inertia = dict(I_cm_S=fit.I_cm_S.tolist(), truth_I_cm_S=I_true.tolist(),
                       error_rel=float(np.linalg.norm(fit.I_cm_S - I_true) / np.linalg.norm(I_true)),
                       moments=np.linalg.eigvalsh(fit.I_cm_S).tolist(),
                       truth_moments=np.linalg.eigvalsh(I_true).tolist(),
                       sigma=fit.sigma.tolist(), chi2_per_dof=fit.chi2_per_dof, samples=fit.samples)
    return dict(estimate=est, truth=dict(mass_kg=m_true, com_S=c_true.tolist(), bias=b_true.tolist()),
                errors=errors, budget=budget, poses=[p.tolist() for p in poses], inertia=inertia)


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
    P = np.eye(3) - rm.omega(out["true"]["d_ins_W"])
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
    i = result.get("inertia")
    if i is not None:
        lines += [
            f"rotational inertia (wrist excitation, {i['samples']} samples, chi2/dof {i['chi2_per_dof']:.1f}): "
            f"principal moments {np.round(np.array(i['moments']) * 1e3, 4).tolist()} g m^2 "
            f"(true {np.round(np.array(i['truth_moments']) * 1e3, 4).tolist()}); error {100 * i['error_rel']:.2f} % "
            f"(Frobenius), target 5 %: {'met' if i['error_rel'] <= 0.05 else 'MISSED'}"]
    else:
        lines.append("rotational inertia: the model's (payload.inertia.source: model)")
    return "\n".join(lines)


def report_dict(result: dict) -> dict:
    """The identification as plain data (identification.json): the estimate (mass in
    kg, com_S in m in the sensor frame S, bias [torque; force] in S), the truth, the
    errors, the budget and the poses."""
    e = result["estimate"]
    return dict(mass_kg=e.mass_kg, com_S_m=list(e.com_S), bias=list(e.bias), n_poses=e.n_poses,
                truth=result["truth"], errors=result["errors"], budget=result["budget"], poses=result["poses"],
                inertia=result.get("inertia"))


# --- the servo ---------------------------------------------------------------

def servo_identification_data(inputs: ControllerInputsConfig, period: float, station) -> dict:
    """Excite the station's robot around its start pose as ``inputs.servo_excitation``
    says (the instrument out of the port: no wall force; the trocar held at its
    start) and record, at every sample of period ``period``, the command sent
    and the measured positions (``inputs``' encoder resolution: the
    MeasuredJointSignals block's quantised positions). The station runs in a
    context of its own (Drake's Simulator on the station, its inputs fixed step by
    step: the command sent at sample k reaches the servo from the next plant step
    on, as from the IK or the driver). Returns ``p``, ``q`` (K x n, offsets from
    q0: commands and measured positions), ``q_true`` (the plant's, for reports),
    ``h``, ``N`` (period = N h) and ``saturated`` (the robot joints whose torque
    hit its limit at some step)."""
    h = station.config.plant.time_step
    N = whole_multiple("control_period_s", period, h, "plant.time_step")
    q0 = np.asarray(station.q0, float)
    n = len(q0)
    p = excitation(inputs.servo_excitation, n, period)
    K = len(p)
    simulator = Simulator(station)
    ctx = simulator.get_mutable_context()
    station.set_instrument_inserted(ctx, False)
    station.GetInputPort("trocar_desired_state").FixValue(ctx, np.zeros(6))
    station.GetInputPort("external_force_W").FixValue(ctx, np.zeros(6))
    command = station.GetInputPort("robot_desired_state")
    command.FixValue(ctx, np.concatenate([q0, np.zeros(n)]))
    measured = MeasuredJointSignals(n, q0, period, inputs.position_resolution_rad, inputs.velocity_cutoff_hz)
    mctx = measured.CreateDefaultContext()
    measured_in = measured.GetInputPort("robot_state")
    measured_out = measured.GetOutputPort("position_measured")
    state = station.GetOutputPort("robot_state")
    plant = station.plant
    pc = station.GetSubsystemContext(plant, ctx)  # the station may be part of a built diagram
    robot_act = plant.GetActuationFromArray(station.handles.robot, np.arange(
        plant.num_actuated_dofs(), dtype=float)).astype(int)
    asked, given = plant.get_actuation_input_port(), plant.get_net_actuation_output_port()
    simulator.Initialize()
    q, q_true = np.empty((K, n)), np.empty((K, n))
    saturated = np.zeros(n, dtype=bool)
    p_prev = np.zeros(n)
    for j in range(K * N):
        if j % N == 0:
            x = state.Eval(ctx)
            measured_in.FixValue(mctx, x)
            q[j // N] = measured_out.Eval(mctx) - q0
            q_true[j // N] = x[:n] - q0
        if j >= 1 and (j - 1) % N == 0:  # command m, sent at sample m, from this step on
            m = (j - 1) // N
            command.FixValue(ctx, np.concatenate([q0 + p[m], (p[m] - p_prev) / period]))
            p_prev = p[m]
        a, b = asked.Eval(pc)[robot_act], given.Eval(pc)[robot_act]
        saturated |= np.abs(a - b) > 1e-9 * np.maximum(1.0, np.abs(a))
        simulator.AdvanceTo((j + 1) * h)
    return dict(p=p, q=q, q_true=q_true, h=h, N=N, saturated=np.flatnonzero(saturated).tolist())


def identify_servo(inputs: ControllerInputsConfig, period: float, station) -> dict:
    """The servo identification (data: :func:`servo_identification_data`; fit:
    :func:`rcm_drake.control.servo_model.fit_servo`, delays up to
    ``servo_excitation.max_delay_s``). Returns a dict: ``model`` (ServoModel),
    ``fit`` (ServoFit), ``data``. One ScenarioError naming the excitation when it
    asked a joint for more torque than it gives (the fit would then model the
    limit, not the servo)."""
    ex = inputs.servo_excitation
    data = servo_identification_data(inputs, period, station)
    if data["saturated"]:
        joints = ", ".join(str(i + 1) for i in data["saturated"])
        raise ScenarioError(
            f"controller_inputs.servo_excitation.amplitude_rad = {ex.amplitude_rad!r}: the "
            f"excitation asked joint(s) {joints} for more torque than they give (the fit would "
            "model the torque limit, not the servo); allowed: a smaller amplitude_rad or a "
            "longer ramp_s")
    max_delay = int(math.floor(ex.max_delay_s / period + 1e-9))
    fit = fit_servo(data["p"], data["q"], data["h"], data["N"], max_delay)
    fit.model.note = (f"identified: {ex.duration_s:g} s of {ex.amplitude_rad * 1e3:g} mrad steps "
                      f"({ex.ramp_s * 1e3:g} ms ramps) at a {period * 1e3:g} ms period, measured "
                      "positions, the instrument out of the port")
    return dict(model=fit.model, fit=fit, data=data)


#: Start-up identifications already run in this process: (station config, inputs,
#: period) in YAML form -> the fitted model. The run is deterministic (the station
#: is built from its config, the excitation from its seed), so a second run of the
#: same set-up gets the same model without simulating again.
_IDENTIFIED = {}


def servo_model_for(inputs: ControllerInputsConfig, period: float, station):
    """The servo model the controller's inputs use (the assembly hands it to
    :func:`~rcm_drake.control.inputs.wire_controller_inputs`): None when they use
    none (ideal, or another acceleration method); the start-up identification on
    ``station`` for ``identified`` (once per set-up and process, see _IDENTIFIED);
    else nominal or the FILE."""
    if not uses_servo_model(inputs):
        return None
    if inputs.servo_model == "identified":
        key = (yaml_dump_typed(station.config), yaml_dump_typed(inputs), float(period))
        if key not in _IDENTIFIED:
            _IDENTIFIED[key] = identify_servo(inputs, period, station)["model"]
        return copy.deepcopy(_IDENTIFIED[key])
    return servo_model_from_config(inputs, station, period)


def identify_servo_for_scenario(scenario, station=None) -> dict:
    """The scenario's servo identification (:func:`identify_servo`) against the
    station's true servo (for reports only): ``model``, ``truth`` (kp, kd, delay
    in periods, the friction the model does not have), ``errors`` (per joint
    relative kp, kd; the delay in periods), ``per_delay`` (each tried delay's
    residual summed over the joints)."""
    s = scenario
    station = station or RcmStation(station_config(s))
    r = identify_servo(s.controller_inputs, s.control_period_s, station)
    m = r["model"]
    true = nominal_servo_model(station, s.control_period_s)
    kp, kd = np.asarray(m.kp), np.asarray(m.kd)
    servo = station.config.servo
    truth = dict(kp=true.kp, kd=true.kd, delay_periods=true.delay_periods,
                 viscous_friction=servo.viscous_friction, coulomb_friction=servo.coulomb_friction)
    errors = dict(kp_rel=(kp / np.asarray(true.kp) - 1.0).tolist(), kd_rel=(kd / np.asarray(true.kd) - 1.0).tolist(),
                  delay_periods=m.delay_periods - true.delay_periods)
    fit = r["fit"]
    return dict(model=m, truth=truth, errors=errors, best_delay_per_joint=fit.best_delay_per_joint,
                residual_per_delay_rad=fit.residual_per_delay.tolist(),
                quantisation_rms_rad=s.controller_inputs.position_resolution_rad / math.sqrt(12.0),
                period=s.control_period_s)


def servo_report_text(result: dict) -> str:
    """The servo identification against the truth as a short text table."""
    m, t, e = result["model"], result["truth"], result["errors"]
    T = result["period"]
    lines = [f"servo identification: {m.note}",
             f"  delay     {m.delay_periods} periods ({m.delay_s * 1e3:g} ms; true {t['delay_periods']}, "
             f"per joint {result['best_delay_per_joint']})",
             "  joint   kp fitted (true, error)        kd fitted (true, error)     residual (quantisation rms "
             f"{result['quantisation_rms_rad'] * 1e6:.1f} urad)"]
    for i in range(len(m.kp)):
        lines.append(f"  {i + 1:5d}   {m.kp[i]:9.4g} ({t['kp'][i]:.4g}, {100 * e['kp_rel'][i]:+6.2f} %)   "
                     f"{m.kd[i]:7.4g} ({t['kd'][i]:.4g}, {100 * e['kd_rel'][i]:+6.2f} %)   "
                     f"{m.residual_rms_rad[i] * 1e6:.2f} urad")
    if t["viscous_friction"] or t["coulomb_friction"]:
        lines.append(f"  (the station's joints have friction the servo law does not: viscous "
                     f"{t['viscous_friction']:g} N m s/rad, Coulomb {t['coulomb_friction']:g} N m; "
                     "the fit is the effective servo)")
    ok = e["delay_periods"] == 0 and max(map(abs, e["kp_rel"] + e["kd_rel"])) <= 0.05
    lines.append(f"  target (kp, kd within 5 %, the delay exact, at {T * 1e3:g} ms): {'met' if ok else 'MISSED'}")
    return "\n".join(lines)


def servo_report_dict(result: dict) -> dict:
    """The servo identification as plain data (in identification.json)."""
    m = result["model"]
    return dict(kp=m.kp, kd=m.kd, delay_periods=m.delay_periods, control_period_s=m.control_period_s,
                servo_time_step_s=m.servo_time_step_s, residual_rms_rad=m.residual_rms_rad, note=m.note,
                truth=result["truth"], errors=result["errors"],
                best_delay_per_joint=result["best_delay_per_joint"],
                residual_per_delay_rad=result["residual_per_delay_rad"])
