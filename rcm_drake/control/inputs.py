"""What the controller reads: ``measured`` (the default: what a driver and an F/T
sensor give: quantised joint positions, the driver's filtered velocity estimate, the
F/T reading) or ``ideal`` (an explicit choice for the paper-faithful check: the
plant's true joint state and accelerations). In ``measured`` the joint accelerations that the
payload's inertial compensation needs are derived on the control side
(``acceleration``), from what the controller knows:

* ``servo`` (the default): the controller's OWN command stream through a model of
  the robot's joint position servo, sampled when the F/T is read. The servo
  tracks the command, but at a 5 ms command period a stiff servo (here
  omega_n = 316 rad/s) does most of each step's motion inside the period: the
  acceleration at the sample instant is the tail of that transient, not the
  command's mean acceleration (it even has the opposite sign for a ZOH command).
  The model is the servo law per joint, ``a = kp (q_d - q) + kd (v_d - v)``, stepped
  at the plant's time step h with the plant's update (``v' = v + h a``,
  ``q' = q + h v'``), the reference switching to a new command one plant step
  after the controller's update, as it does in the station and behind the
  simulated driver. With ``T = N h`` its state is the model's [q - q0; v] one
  plant step after the last update; per joint

      F = [[1 - h^2 kp, h - h^2 kd], [-h kp, 1 - h kd]],  G = [[h^2 kp, h^2 kd], [h kp, h kd]],
      S_m = sum_{j<m} F^j G,   K = [-kp, -kd],  L = [kp, kd],
      x' = F^N x + S_N u,   a = K F^{N-1} x + (K S_{N-1} + L) u,

  with u = [p - q0; (p - p_prev) / T], p the commanded position in force at the
  sample (the servo's reference over the last period): the IK's q_cmd before its
  update when wired directly; the driver's ``joint_position_commanded`` over LCM,
  which also accounts for late or lost commands; the rate is that of the
  driver's latched command, as the servo gets it. Per joint gains, and a delay
  of d whole control periods (the reference in force d periods later: the model
  reads the command of d samples before), come from ``servo_model``:
  ``identified`` (the default: a start-up identification on the station before
  the loop, :func:`rcm_drake.sim.identification.identify_servo`, from the
  measured positions against a small excitation of the commands), ``nominal``
  (the station's own ``servo`` kp, kd and delay_s: exact for a simulated station
  but for its friction; a real robot does not tell you these) or a FILE written
  by ``rcm-drake identify`` (:class:`~rcm_drake.control.servo_model.ServoModel`,
  relative to the scenario file). ``servo_model_scale`` scales kp and kd (a
  sensitivity knob).
* ``command``: the command's own acceleration ``(qdot_cmd_k - qdot_cmd_{k-1}) / T``:
  what a servo with no transient would do.
* ``velocity``: a filtered backward difference of the driver's velocity estimate,
  ``a_k = b a_{k-1} + (1 - b) (v_k - v_{k-1}) / T``: sees the real motion, late and noisy.

All three are Drake discrete LinearSystems (period = the control period) with a
direct feedthrough, so the value at t_k uses the sample of t_k.
"""
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource, Demultiplexer, LinearSystem

from rcm_drake.control.servo_model import (
    ServoExcitationConfig,
    ServoModel,
    load_servo_model,
    validate_servo_excitation_config,
)
from rcm_drake.core.checks import ScenarioError, bad, one_of, positive, whole_multiple
from rcm_drake.plant.measured_signals import (
    DEFAULT_POSITION_RESOLUTION_RAD,
    MeasuredJointSignals,
    velocity_filter_alpha,
)

__all__ = ["ControllerInputsConfig", "validate_controller_inputs_config", "MODES",
           "ACCELERATION_METHODS", "SERVO_MODELS", "servo_acceleration_model", "acceleration_from_command",
           "acceleration_from_velocity", "nominal_servo_model", "servo_model_from_config",
           "uses_servo_model", "connect_derived_acceleration", "wire_controller_inputs"]

MODES = ("ideal", "measured")
ACCELERATION_METHODS = ("servo", "command", "velocity")
#: ``servo_model`` keywords; anything else is a servo model file.
SERVO_MODELS = ("identified", "nominal")


@dataclass
class ControllerInputsConfig:
    """``mode``: measured (the default) | ideal (the plant's true joint state and
    accelerations: an explicit choice, see the module docstring).
    ``position_resolution_rad``: encoder resolution of the measured positions (0: exact).
    ``velocity_cutoff_hz``: the driver's velocity filter (40 Hz in drake-iiwa-driver).
    ``acceleration``: servo | command | velocity, how the controller derives accelerations.
    ``servo_model``: identified | nominal | FILE, the ``servo`` method's model
    (module docstring). ``servo_excitation``: the start-up identification's
    excitation (:class:`~rcm_drake.control.servo_model.ServoExcitationConfig`).
    ``servo_model_scale``: factor on the servo model's kp and kd (1: as the model says).
    ``acceleration_cutoff_hz``: low-pass of the ``velocity`` method's difference."""

    mode: str = "measured"
    position_resolution_rad: float = DEFAULT_POSITION_RESOLUTION_RAD
    velocity_cutoff_hz: float = 40.0
    acceleration: str = "servo"
    servo_model: str = "identified"
    servo_excitation: ServoExcitationConfig = field(default_factory=ServoExcitationConfig)
    servo_model_scale: float = 1.0
    acceleration_cutoff_hz: float = 40.0


def validate_controller_inputs_config(c: ControllerInputsConfig, where: str = "controller_inputs") -> None:
    one_of(f"{where}.mode", c.mode, MODES)
    one_of(f"{where}.acceleration", c.acceleration, ACCELERATION_METHODS)
    r = c.position_resolution_rad
    if not (isinstance(r, (int, float)) and not isinstance(r, bool) and math.isfinite(r) and 0 <= r <= 1e-2):
        bad(f"{where}.position_resolution_rad", r, "a number in [0, 0.01] rad (0: exact)")
    positive(f"{where}.velocity_cutoff_hz", c.velocity_cutoff_hz)
    positive(f"{where}.servo_model_scale", c.servo_model_scale)
    positive(f"{where}.acceleration_cutoff_hz", c.acceleration_cutoff_hz)
    if not isinstance(c.servo_model, str) or not c.servo_model:
        bad(f"{where}.servo_model", c.servo_model, " | ".join(SERVO_MODELS) + " | a servo model file")
    if c.servo_model not in SERVO_MODELS:
        load_servo_model(c.servo_model, f"{where}.servo_model")
    validate_servo_excitation_config(c.servo_excitation, f"{where}.servo_excitation")


def uses_servo_model(c: ControllerInputsConfig) -> bool:
    """Whether the controller's inputs need a servo model (measured, servo method)."""
    return c.mode == "measured" and c.acceleration == "servo"


def servo_acceleration_model(n: int, kp, kd, plant_time_step: float,
                             period: float, delay_periods: int = 0) -> LinearSystem:
    """The ``servo`` method's LinearSystem (see the module docstring); ``kp``,
    ``kd`` one number for every joint or one per joint; the servo's step
    ``plant_time_step``; the reference ``delay_periods`` whole periods late.
    Input the commanded position in force minus q0 (n); state [the model's
    q - q0, v per joint (2n); the previous input (n), or with a delay d the last
    d + 1 inputs, newest first ((d + 1) n)], zero at rest at q0; output the joint
    accelerations at the sample (n)."""
    h = float(plant_time_step)
    N = whole_multiple("period", period, h, "the plant time step")
    kp = np.broadcast_to(np.asarray(kp, float), (n,))
    kd = np.broadcast_to(np.asarray(kd, float), (n,))
    d = int(delay_periods)
    if d < 0:
        raise ValueError(f"delay_periods must be >= 0, got {delay_periods}")

    def per_joint(kp, kd):
        F = np.array([[1.0 - h * h * kp, h - h * h * kd], [-h * kp, 1.0 - h * kd]])
        G = np.array([[h * h * kp, h * h * kd], [h * kp, h * kd]])
        K = np.array([[-kp, -kd]])
        L = np.array([[kp, kd]])
        total, P = np.zeros((2, 2)), np.eye(2)
        S = {}
        for m in range(N + 1):
            S[m] = total.copy()
            total += P @ G
            P = F @ P
        F_N1 = np.linalg.matrix_power(F, N - 1)
        return F @ F_N1, S[N], K @ F_N1, K @ S[N - 1] + L

    blocks = [per_joint(kp[i], kd[i]) for i in range(n)]
    # Per joint i the model state is [q_i, v_i]; u = [p; (p - p_prev)/T] = Mu p + Mp p_prev.
    eye = np.eye(n)
    P_u = np.zeros((2 * n, 2 * n))  # [q (n); v (n)] -> per-joint interleaved
    for i in range(n):
        P_u[2 * i, i] = 1.0
        P_u[2 * i + 1, n + i] = 1.0
    A, B, C, D = (np.zeros((2 * n, 2 * n)), np.zeros((2 * n, 2 * n)),
                  np.zeros((n, 2 * n)), np.zeros((n, 2 * n)))
    for i, (A1, B1, C1, D1) in enumerate(blocks):
        sl = slice(2 * i, 2 * i + 2)
        A[sl, sl], B[sl, sl], C[i, sl], D[i, sl] = A1, B1, C1, D1
    B, D = B @ P_u, D @ P_u
    Mu = np.vstack([eye, eye / period])
    Mp = np.vstack([np.zeros((n, n)), -eye / period])
    if d == 0:
        # State [model (2n); p_prev (n)], input p - q0 (n).
        A_aug = np.block([[A, B @ Mp], [np.zeros((n, 2 * n)), np.zeros((n, n))]])
        B_aug = np.vstack([B @ Mu, eye])
        C_aug = np.hstack([C, D @ Mp])
        return LinearSystem(A_aug, B_aug, C_aug, D @ Mu, period)
    # State [model (2n); b_1 .. b_{d+1}] with b_j the input of j samples before; the
    # servo's reference is the input of d samples before (b_d) and its rate (b_d - b_{d+1})/T.
    Z = (d + 1) * n

    def E(j):  # selects b_j from the buffer
        out = np.zeros((n, Z))
        out[:, (j - 1) * n:j * n] = eye
        return out

    U = Mu @ E(d) + Mp @ E(d + 1)  # buffer -> the reference [p; rate]
    shift = np.zeros((Z, Z))
    shift[n:, :Z - n] = np.eye(Z - n)
    A_aug = np.block([[A, B @ U], [np.zeros((Z, 2 * n)), shift]])
    B_aug = np.vstack([np.zeros((2 * n, n)), E(1).T])
    C_aug = np.hstack([C, D @ U])
    return LinearSystem(A_aug, B_aug, C_aug, np.zeros((n, n)), period)


def acceleration_from_command(n: int, period: float) -> LinearSystem:
    """Input ``robot_desired_state`` [q_cmd; qdot_cmd] (2n); state qdot_prev (n,
    zero: the command starts at rest); output ``(qdot_cmd - qdot_prev) / T``."""
    eye, zero = np.eye(n), np.zeros((n, n))
    return LinearSystem(A=zero, B=np.hstack([zero, eye]), C=-eye / period,
                        D=np.hstack([zero, eye / period]), time_period=period)


def acceleration_from_velocity(n: int, period: float, cutoff_hz: float) -> LinearSystem:
    """Input the measured ``robot_state`` [q; v] (2n); state [v_prev; a] (2n,
    zero: at rest); output ``a_k = b a_{k-1} + (1 - b)(v_k - v_prev)/T``."""
    b = velocity_filter_alpha(cutoff_hz, period)
    g = (1.0 - b) / period
    eye, zero = np.eye(n), np.zeros((n, n))
    A = np.block([[zero, zero], [-g * eye, b * eye]])
    B = np.block([[zero, eye], [zero, g * eye]])
    C = np.hstack([-g * eye, b * eye])
    D = np.hstack([zero, g * eye])
    return LinearSystem(A, B, C, D, period)


def nominal_servo_model(station, period: float) -> ServoModel:
    """``servo_model: nominal``: the station's own servo (``station.config.servo``:
    kp, kd for every robot joint, delay_s in periods of ``period``) at its plant
    step. Exact for a simulated station but for its joint friction; a real robot
    does not tell you these numbers."""
    servo, n = station.config.servo, len(station.q0)
    d = whole_multiple("servo.delay_s", servo.delay_s, period, "control_period_s", allow_zero=True)
    return ServoModel(kp=[float(servo.kp)] * n, kd=[float(servo.kd)] * n, delay_periods=d,
                      control_period_s=float(period), servo_time_step_s=float(station.config.plant.time_step),
                      note="nominal: the station's own servo")


def servo_model_from_config(config: ControllerInputsConfig, station, period: float) -> ServoModel:
    """The model ``config.servo_model`` names when it needs no identification run:
    ``nominal`` or a FILE. ``identified`` is run by the assembly
    (:func:`rcm_drake.sim.identification.servo_model_for`), which hands the
    result to :func:`connect_derived_acceleration`."""
    where = "controller_inputs.servo_model"
    if config.servo_model == "nominal":
        return nominal_servo_model(station, period)
    if config.servo_model == "identified":
        raise ScenarioError(f"{where} = 'identified': the model comes from the identification "
                            "before the loop (rcm_drake.sim.identification.servo_model_for), not "
                            "given here; allowed here: nominal | a servo model file")
    return load_servo_model(config.servo_model, where)


def _acceleration_model_system(model: ServoModel, n: int, scale: float, period: float) -> LinearSystem:
    """The servo method's LinearSystem of ``model`` at the run's control period,
    with one ScenarioError naming ``controller_inputs.servo_model`` when the model
    does not fit the run (joints, period, delay)."""
    where = "controller_inputs.servo_model"
    if len(model.kp) != n:
        raise ScenarioError(f"{where}: the model has {len(model.kp)} joints; allowed: a model of "
                            f"this robot's {n} joints")
    N = period / model.servo_time_step_s
    if round(N) < 1 or abs(N - round(N)) > 1e-9 * N:
        raise ScenarioError(f"{where}: control_period_s {period:g} is not a whole multiple of the "
                            f"model's servo_time_step_s {model.servo_time_step_s:g}; allowed: a model "
                            "identified with this servo step")
    d = model.delay_s / period
    if abs(d - round(d)) > 1e-9 * max(1.0, d):
        raise ScenarioError(f"{where}: the model's delay ({model.delay_s:g} s) is not a whole number "
                            f"of control periods ({period:g} s); allowed: a model whose delay is")
    return servo_acceleration_model(n, scale * np.asarray(model.kp), scale * np.asarray(model.kd),
                                    model.servo_time_step_s, period, int(round(d)))


def connect_derived_acceleration(builder: DiagramBuilder, controller, config: ControllerInputsConfig,
                                 period: float, station, robot_state_source,
                                 command_position_source=None, connect: bool = True,
                                 servo_model: ServoModel | None = None):
    """Add the acceleration-derivation block that ``config.acceleration`` names
    (period: the control period, s) and connect it to the controller's
    ``robot_acceleration`` input: from the commanded position in force (servo:
    ``command_position_source``, e.g. the driver's reported command, else the
    controller's own q_cmd), the controller's ``robot_desired_state`` (command),
    or ``robot_state_source`` (the measured [q; v]: velocity). The servo model is
    ``servo_model`` (e.g. the start-up identification's) or, when None, the one
    ``config.servo_model`` names (:func:`servo_model_from_config`), scaled by
    ``config.servo_model_scale``; the start pose q0 is the station's. Returns the
    block (its output port 0 is the derived acceleration; ``connect=False`` leaves
    it unconnected)."""
    c = config
    n = controller.GetInputPort("robot_acceleration").size()
    command = controller.GetOutputPort("robot_desired_state")
    if c.acceleration == "servo":
        model = servo_model if servo_model is not None else servo_model_from_config(c, station, period)
        q0 = station.q0
        block = builder.AddNamedSystem("acceleration_servo_model", _acceleration_model_system(
            model, n, c.servo_model_scale, period))
        if command_position_source is None:
            split = builder.AddNamedSystem("command_position", Demultiplexer([n, n]))
            builder.Connect(command, split.get_input_port())
            command_position_source = split.get_output_port(0)
        offset = builder.AddNamedSystem("minus_q0_cmd", ConstantVectorSource(-np.asarray(q0, float)))
        shifted = builder.AddNamedSystem("command_minus_q0", Adder(2, n))
        builder.Connect(command_position_source, shifted.get_input_port(0))
        builder.Connect(offset.get_output_port(), shifted.get_input_port(1))
        builder.Connect(shifted.get_output_port(), block.get_input_port())
    elif c.acceleration == "command":
        block = builder.AddNamedSystem("acceleration_from_command", acceleration_from_command(n, period))
        builder.Connect(command, block.get_input_port())
    else:
        block = builder.AddNamedSystem("acceleration_from_velocity",
                                       acceleration_from_velocity(n, period, c.acceleration_cutoff_hz))
        builder.Connect(robot_state_source, block.get_input_port())
    if connect:
        builder.Connect(block.get_output_port(), controller.GetInputPort("robot_acceleration"))
    return block


def wire_controller_inputs(builder: DiagramBuilder, station, controller,
                           config: ControllerInputsConfig, period: float,
                           servo_model: ServoModel | None = None) -> dict:
    """Connect the station's joint signals to the controller (its control period
    ``period``, s) as ``config`` (the scenario's ``controller_inputs``) says.
    ideal: the true ``robot_state`` and
    ``robot_acceleration`` (today's wiring, nothing added). measured: the
    station's true state through
    :class:`~rcm_drake.plant.measured_signals.MeasuredJointSignals` (plant side),
    and the derived acceleration (control side; ``servo_model`` as in
    :func:`connect_derived_acceleration`). Returns the added systems by
    name: ``measured``, ``acceleration`` (empty for ideal)."""

    c = config
    if c.mode == "ideal":
        for name in ("robot_state", "robot_acceleration"):
            builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
        return {}
    measured = builder.AddNamedSystem("measured_joint_signals", MeasuredJointSignals(
        len(station.q0), station.q0, period, c.position_resolution_rad,
        c.velocity_cutoff_hz))
    builder.Connect(station.GetOutputPort("robot_state"), measured.GetInputPort("robot_state"))
    state = measured.GetOutputPort("robot_state_measured")
    builder.Connect(state, controller.GetInputPort("robot_state"))
    accel = connect_derived_acceleration(builder, controller, c, period, station, state,
                                         servo_model=servo_model)
    return {"measured": measured, "acceleration": accel}
