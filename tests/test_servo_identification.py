"""A servo that is not the nominal one (servo.kp, kd, delay_s, joint friction), its
identification from the measured positions under a small excitation of the joint
commands, the fitted model in a file, and the controller's acceleration model built
from it."""
import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import Simulator

from rcm_drake.analysis import metrics as M
from rcm_drake.control.inputs import ControllerInputsConfig, servo_acceleration_model
from rcm_drake.control.servo_model import (
    ServoModel,
    excitation,
    fit_servo,
    load_servo_model,
    save_servo_model,
    servo_response,
)
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.plant.measured_signals import DEFAULT_POSITION_RESOLUTION_RAD
from rcm_drake.plant.station import RcmStation, ServoConfig, StationConfig
from rcm_drake.scenario import DIAGRAMS_DIR, ScenarioError, load_scenario
from rcm_drake.sensing.payload_identification import static_readings
from rcm_drake.sim.closed_loop import build_closed_loop
from rcm_drake.sim.identification import identify_servo

SOFT = ServoConfig(kp=5.0e4, kd=316.0)
SOFT_DELAYED = ServoConfig(kp=5.0e4, kd=316.0, delay_s=0.003)
RES = DEFAULT_POSITION_RESOLUTION_RAD


def _step_response(station, offset, steps, inserted=True):
    """The robot's joint positions (minus q0) at each plant step, the station's
    desired state fixed at [q0 + offset; 0] from t = 0 (the trocar held at its start)."""
    sim = Simulator(station)
    ctx = sim.get_mutable_context()
    station.set_instrument_inserted(ctx, inserted)
    n = len(station.q0)
    station.GetInputPort("robot_desired_state").FixValue(ctx, np.concatenate([station.q0 + offset, np.zeros(n)]))
    station.GetInputPort("trocar_desired_state").FixValue(ctx, np.zeros(6))
    station.GetInputPort("external_force_W").FixValue(ctx, np.zeros(6))
    sim.Initialize()
    h = station.config.plant.time_step
    out = []
    for j in range(steps):
        out.append(station.GetOutputPort("robot_state").Eval(ctx)[:n] - station.q0)
        sim.AdvanceTo((j + 1) * h)
    return np.array(out)


def test_servo_delay_delays_the_command_by_exactly_that_many_plant_steps():
    offset = np.full(7, 5e-4)
    direct = _step_response(RcmStation(StationConfig(servo=SOFT)), offset, 30)
    delayed_station = RcmStation(StationConfig(servo=SOFT_DELAYED))
    assert delayed_station.servo_delay_steps == 3
    delayed = _step_response(delayed_station, offset, 30)
    assert np.max(np.abs(direct[1])) > 1e-5  # the direct servo moves on the first step
    assert np.max(np.abs(delayed[:4])) < 1e-9  # the delayed one only from the fourth (at rest before)
    np.testing.assert_allclose(delayed[3:], direct[:-3], rtol=0, atol=1e-9)
    assert np.max(np.abs(direct)) > 3e-4


def test_static_readings_hold_the_pose_through_a_servo_delay():
    """The payload identification's static poses: the delayed command history is held
    at the pose, so the reading is the static one, as without a delay."""
    readings = []
    for servo in (SOFT, SOFT_DELAYED):
        station = RcmStation(StationConfig(servo=servo))
        poses = [station.q0 + 0.3, station.q0 - 0.2]
        readings.append(static_readings(station, poses)[1])
    np.testing.assert_allclose(readings[1], readings[0], rtol=0, atol=1e-9)


def test_joint_friction_is_the_plants_and_not_the_servos():
    station = RcmStation(StationConfig(servo=ServoConfig(viscous_friction=0.1, coulomb_friction=0.05,
                                                          coulomb_velocity_rad_s=0.2)))
    plant, control = station.plant, station.control_plant
    for name in [plant.get_joint(j).name() for j in plant.GetJointIndices(station.handles.robot)
                 if plant.get_joint(j).num_velocities() == 1]:
        assert plant.GetJointByName(name).default_damping() == pytest.approx(0.1)
        assert control.GetJointByName(name).default_damping() == 0.0  # the servo does not know it
    # Coulomb: -tau_c sat(v / v_s) on the robot's joints, on the plant's applied generalized force.
    ctx = station.CreateDefaultContext()
    pc = plant.GetMyMutableContextFromRoot(ctx)
    v = np.array([0.1, -0.1, 1.0, -1.0, 0.0, 0.02, -5.0])
    plant.SetVelocities(pc, station.handles.robot, v)
    tau = plant.get_applied_generalized_force_input_port().Eval(pc)
    np.testing.assert_allclose(plant.GetVelocitiesFromArray(station.handles.robot, tau),
                               -0.05 * np.clip(v / 0.2, -1.0, 1.0), atol=1e-15)
    np.testing.assert_array_equal(plant.GetVelocitiesFromArray(station.handles.trocar, tau), 0.0)


def test_the_acceleration_model_predicts_the_stations_sampled_acceleration_with_gains_and_delay():
    """Per-joint kp, kd and a delay of d periods: the servo method's LinearSystem fed
    the command in force at each sample gives the station's own acceleration there
    (the instrument out of the port, so the servo law is the whole dynamics)."""
    h, N, d = 0.001, 2, 2
    T = N * h
    station = RcmStation(StationConfig(servo=ServoConfig(kp=5.0e4, kd=316.0, delay_s=d * T)))
    n = len(station.q0)
    p = 3e-4 * np.sin(np.outer(np.arange(60) * T, 2 * np.pi * np.arange(1, n + 1) * 3.0))
    sim = Simulator(station)
    ctx = sim.get_mutable_context()
    station.set_instrument_inserted(ctx, False)
    for name in ("trocar_desired_state", "external_force_W"):
        station.GetInputPort(name).FixValue(ctx, np.zeros(6))
    cmd = station.GetInputPort("robot_desired_state")
    cmd.FixValue(ctx, np.concatenate([station.q0, np.zeros(n)]))
    sim.Initialize()
    actual, prev = [], np.zeros(n)
    for j in range(len(p) * N):
        if j % N == 0:
            actual.append(station.GetOutputPort("robot_acceleration").Eval(ctx).copy())
        if j >= 1 and (j - 1) % N == 0:  # command m from the plant step after sample m
            m = (j - 1) // N
            cmd.FixValue(ctx, np.concatenate([station.q0 + p[m], (p[m] - prev) / T]))
            prev = p[m]
        sim.AdvanceTo((j + 1) * h)
    model = servo_acceleration_model(n, [5.0e4] * n, np.full(n, 316.0), h, T, d)
    mctx = model.CreateDefaultContext()
    predicted = []
    for k in range(len(p)):
        model.get_input_port().FixValue(mctx, p[k - 1] if k else np.zeros(n))  # the command in force
        predicted.append(model.get_output_port().Eval(mctx).copy())
        mctx.SetDiscreteState(model.EvalUniquePeriodicDiscreteUpdate(mctx).get_vector().value())
        mctx.SetTime((k + 1) * T)
    actual, predicted = np.array(actual), np.array(predicted)
    assert np.max(np.abs(actual)) > 1.0
    np.testing.assert_allclose(predicted, actual, rtol=0, atol=1e-6 * np.max(np.abs(actual)))
    # Without the delay the model is wrong by much more.
    wrong = servo_acceleration_model(n, 5.0e4, 316.0, h, T, 0)
    wctx = wrong.CreateDefaultContext()
    off = []
    for k in range(len(p)):
        wrong.get_input_port().FixValue(wctx, p[k - 1] if k else np.zeros(n))
        off.append(wrong.get_output_port().Eval(wctx).copy())
        wctx.SetDiscreteState(wrong.EvalUniquePeriodicDiscreteUpdate(wctx).get_vector().value())
    assert np.max(np.abs(np.array(off) - actual)) > 0.2 * np.max(np.abs(actual))


def test_fit_recovers_a_synthetic_servo_from_quantised_positions():
    h, N = 0.001, 1
    inputs = ControllerInputsConfig()
    p = excitation(inputs.servo_excitation, 3, N * h)
    kp, kd = np.array([3e4, 1e5, 2e5]), np.array([400.0, 632.0, 894.0])
    q = np.round(servo_response(kp, kd, h, N, p, delay=4) / RES) * RES
    fit = fit_servo(p, q, h, N, max_delay=10)
    assert fit.model.delay_periods == 4 and fit.best_delay_per_joint == [4, 4, 4]
    np.testing.assert_allclose(fit.model.kp, kp, rtol=0.02)
    np.testing.assert_allclose(fit.model.kd, kd, rtol=0.02)
    assert max(fit.model.residual_rms_rad) < 2 * RES  # about the quantisation's RMS (RES / sqrt 12)
    assert np.all(fit.residual_per_delay[3] > 2 * fit.residual_per_delay[4])


@pytest.mark.parametrize("period, servo, rtol", [
    (0.001, SOFT_DELAYED, 0.02),
    # a stiff servo seen every 5 ms: its lag is a few encoder counts, the hard case
    (0.005, ServoConfig(kp=2.0e5, kd=894.0, delay_s=0.01), 0.05)])
def test_identification_recovers_the_stations_servo_from_measured_positions(period, servo, rtol):
    station = RcmStation(StationConfig(servo=servo))
    inputs = ControllerInputsConfig(mode="measured")
    if servo.kp > 1.5e5:  # a stiff servo on 5 ms command steps: half the amplitude, for the torque limits
        inputs.servo_excitation.amplitude_rad = 5e-4
    r = identify_servo(inputs, period, station)
    m, data = r["model"], r["data"]
    # The data are the measured (quantised) positions, not the true state.
    q_abs = data["q"] + station.q0
    np.testing.assert_allclose(q_abs / RES, np.round(q_abs / RES), atol=1e-6)
    assert np.max(np.abs(data["q"] - data["q_true"])) > 0.1 * RES
    assert np.max(np.abs(data["p"])) == pytest.approx(inputs.servo_excitation.amplitude_rad, rel=0.5)
    assert data["saturated"] == []
    assert m.delay_periods == round(servo.delay_s / period)
    np.testing.assert_allclose(m.kp, servo.kp, rtol=rtol)
    np.testing.assert_allclose(m.kd, servo.kd, rtol=rtol)
    assert (m.control_period_s, m.servo_time_step_s) == (period, 0.001)
    # An excitation that asks for more torque than the joints give is refused, by name.
    big = ControllerInputsConfig(mode="measured")
    big.servo_excitation.amplitude_rad, big.servo_excitation.ramp_s = 0.01, 0.005
    with pytest.raises(ScenarioError, match=r"controller_inputs\.servo_excitation\.amplitude_rad"):
        identify_servo(big, period, station)


def test_the_file_round_trips_and_a_run_with_it_uses_its_numbers(tmp_path):
    model = ServoModel(kp=[4.1e4, 5.2e4, 6.3e4, 7.4e4, 8.5e4, 9.6e4, 1.07e5],
                       kd=[301.0, 312.0, 323.0, 334.0, 345.0, 356.0, 367.0], delay_periods=3,
                       control_period_s=0.001, servo_time_step_s=0.001,
                       residual_rms_rad=[1e-6] * 7, note="made up")
    path = save_servo_model(model, tmp_path / "servo_model.yaml")
    assert yaml_load_typed(schema=ServoModel, filename=str(path)) == model
    assert load_servo_model(path) == model
    scenario_file = tmp_path / "run.yaml"
    scenario_file.write_text(f"base: {DIAGRAMS_DIR / 'breathing_iiwa.yaml'}\nduration_s: 0.1\n"
                             "controller_inputs: {mode: measured, servo_model: servo_model.yaml}\n")
    s = load_scenario(scenario_file)  # relative to the scenario file, made absolute
    assert s.controller_inputs.servo_model == str(path.resolve())
    loop = build_closed_loop(s, log=False)
    assert loop.servo_model == model
    block = loop.diagram.GetSubsystemByName("acceleration_servo_model")
    expected = servo_acceleration_model(7, model.kp, model.kd, 0.001, 0.001, 3)
    for name in ("A", "B", "C", "D"):
        np.testing.assert_array_equal(getattr(block, name)(), getattr(expected, name)(), err_msg=name)
    # The same model at a 3 ms period: the delay is one period; at 2 ms it does not fit.
    s3 = load_scenario(scenario_file, ["control_period_s=0.003"])
    block3 = build_closed_loop(s3, log=False).diagram.GetSubsystemByName("acceleration_servo_model")
    np.testing.assert_array_equal(block3.A(), servo_acceleration_model(7, model.kp, model.kd, 0.001,
                                                                       0.003, 1).A())
    with pytest.raises(ScenarioError, match=r"controller_inputs\.servo_model: the model's delay"):
        build_closed_loop(load_scenario(scenario_file, ["control_period_s=0.002"]), log=False)


@pytest.mark.parametrize("overrides, field", [
    (["servo.delay_s=-0.001"], "servo.delay_s"),
    (["servo.delay_s=0.0015"], r"servo.delay_s = 0.0015 is not allowed; allowed: 0 or a whole multiple of plant.time_step"),
    (["control_period_s=0.002", "servo.delay_s=0.003"], r"servo.delay_s = 0.003 .* whole multiple of control_period_s"),
    (["servo.viscous_friction=-0.1"], "servo.viscous_friction"),
    (["servo.coulomb_friction=-0.1"], "servo.coulomb_friction"),
    (["servo.coulomb_velocity_rad_s=0.0"], "servo.coulomb_velocity_rad_s"),
    (["controller_inputs.servo_model=no_such_model.yaml"], r"controller_inputs.servo_model = .*no_such_model.yaml.*not found"),
    (["controller_inputs.servo_excitation.amplitude_rad=0.5"], "controller_inputs.servo_excitation.amplitude_rad"),
    (["controller_inputs.servo_excitation.hold_max_s=0.01"], "controller_inputs.servo_excitation.hold_max_s"),
])
def test_bad_values_name_the_field(overrides, field):
    with pytest.raises(ScenarioError, match=field):
        load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides)


def test_a_bad_model_file_or_a_too_steep_friction_ramp_names_the_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("kp: [1.0e+5, -1.0]\nkd: [600.0, 600.0]\n")
    with pytest.raises(ScenarioError, match=r"controller_inputs.servo_model \(bad.yaml\).kp"):
        load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", [f"controller_inputs.servo_model={bad}"])
    bad.write_text("kp: [1.0e+5]\nkd: [600.0]\ngain: 2\n")
    with pytest.raises(ScenarioError, match=r"gain: unknown key"):
        load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", [f"controller_inputs.servo_model={bad}"])
    bad.write_text("kp: [1.0e+5]\nkd: [600.0]\n")  # one joint: loads, but not for a 7-joint arm
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", [f"controller_inputs.servo_model={bad}",
                                                             "controller_inputs.mode=measured"])
    with pytest.raises(ScenarioError, match=r"controller_inputs.servo_model: the model has 1 joints"):
        build_closed_loop(s, log=False)
    with pytest.raises(ScenarioError, match=r"servo.coulomb_velocity_rad_s = 0.01 .* at least"):
        RcmStation(StationConfig(servo=ServoConfig(coulomb_friction=0.2, coulomb_velocity_rad_s=0.01)))


def test_softer_delayed_servo_identified_keeps_the_paper_law_within_20_percent_of_the_exact_model(tmp_path):
    """compare_sine in measured mode (short run), the true servo 50 % softer with a 3 ms
    delay: the paper's law with the identified servo is within 20 % of its RCM error
    with the exact model (servo_model: nominal, the station's own); with the
    catalogue servo assumed (1e5, 632, no delay) it is much worse."""
    assumed = save_servo_model(ServoModel(kp=[1.0e5] * 7, kd=[632.0] * 7), tmp_path / "assumed.yaml")
    base = ["controller=adaptive", "duration_s=2.0", "controller_inputs.mode=measured", "output.replay=false",
            "servo.kp=50000.0", "servo.kd=316.0", "servo.delay_s=0.003"]
    err = {}
    for model in ("nominal", "identified", str(assumed)):
        s = load_scenario(DIAGRAMS_DIR / "compare_sine.yaml", base + [f"controller_inputs.servo_model={model}"])
        r = run_scenario(s, figures=False, replay=False)
        assert r.metrics["nan_free"]
        err[model] = M.comparison_metrics(r.signals)["rcm_error_mm"]["steady_max"]
    assert abs(err["identified"] / err["nominal"] - 1.0) <= 0.2, err
    assert err[str(assumed)] > 1.5 * err["nominal"], err
