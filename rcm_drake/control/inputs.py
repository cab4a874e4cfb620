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
  driver's latched command, as the servo gets it. For a simulated station kp, kd,
  h are its servo's; on a robot they are those of its position controller (to be
  identified); ``servo_model_scale`` scales kp and kd (a sensitivity knob).
* ``command``: the command's own acceleration ``(qdot_cmd_k - qdot_cmd_{k-1}) / T``:
  what a servo with no transient would do.
* ``velocity``: a filtered backward difference of the driver's velocity estimate,
  ``a_k = b a_{k-1} + (1 - b) (v_k - v_{k-1}) / T``: sees the real motion, late and noisy.

All three are Drake discrete LinearSystems (period = the control period) with a
direct feedthrough, so the value at t_k uses the sample of t_k.
"""
import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource, Demultiplexer, LinearSystem

from rcm_drake.core.checks import bad, one_of, positive, whole_multiple
from rcm_drake.plant.measured_signals import (
    DEFAULT_POSITION_RESOLUTION_RAD,
    MeasuredJointSignals,
    velocity_filter_alpha,
)

__all__ = ["ControllerInputsConfig", "validate_controller_inputs_config", "MODES",
           "ACCELERATION_METHODS", "servo_acceleration_model", "acceleration_from_command",
           "acceleration_from_velocity", "connect_derived_acceleration", "wire_controller_inputs"]

MODES = ("ideal", "measured")
ACCELERATION_METHODS = ("servo", "command", "velocity")


@dataclass
class ControllerInputsConfig:
    """``mode``: measured (the default) | ideal (the plant's true joint state and
    accelerations: an explicit choice, see the module docstring).
    ``position_resolution_rad``: encoder resolution of the measured positions (0: exact).
    ``velocity_cutoff_hz``: the driver's velocity filter (40 Hz in drake-iiwa-driver).
    ``acceleration``: servo | command | velocity, how the controller derives accelerations.
    ``servo_model_scale``: factor on the servo model's kp and kd (1: the nominal servo).
    ``acceleration_cutoff_hz``: low-pass of the ``velocity`` method's difference."""

    mode: str = "measured"
    position_resolution_rad: float = DEFAULT_POSITION_RESOLUTION_RAD
    velocity_cutoff_hz: float = 40.0
    acceleration: str = "servo"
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


def servo_acceleration_model(n: int, kp: float, kd: float, plant_time_step: float,
                             period: float) -> LinearSystem:
    """The ``servo`` method's LinearSystem (see the module docstring). Input the
    commanded position in force minus q0 (n); state [the model's q - q0, v per
    joint (2n); the previous input (n)], zero at rest at q0; output the joint
    accelerations at the sample (n)."""
    h = float(plant_time_step)
    N = whole_multiple("period", period, h, "the plant time step")
    F = np.array([[1.0 - h * h * kp, h - h * h * kd], [-h * kp, 1.0 - h * kd]])
    G = np.array([[h * h * kp, h * h * kd], [h * kp, h * kd]])
    K = np.array([[-kp, -kd]])
    L = np.array([[kp, kd]])

    def S(m):
        total, P = np.zeros((2, 2)), np.eye(2)
        for _ in range(m):
            total += P @ G
            P = F @ P
        return total

    F_N1 = np.linalg.matrix_power(F, N - 1)
    A1, B1, C1, D1 = F @ F_N1, S(N), K @ F_N1, K @ S(N - 1) + L
    # Per joint i the model state is [q_i, v_i]; u = [p; (p - p_prev)/T] = Mu p + Mp p_prev.
    eye = np.eye(n)
    P_u = np.zeros((2 * n, 2 * n))  # [q (n); v (n)] -> per-joint interleaved
    for i in range(n):
        P_u[2 * i, i] = 1.0
        P_u[2 * i + 1, n + i] = 1.0
    A, B, C, D = np.kron(eye, A1), np.kron(eye, B1) @ P_u, np.kron(eye, C1), np.kron(eye, D1) @ P_u
    Mu = np.vstack([eye, eye / period])
    Mp = np.vstack([np.zeros((n, n)), -eye / period])
    # State [model (2n); p_prev (n)], input p - q0 (n).
    A_aug = np.block([[A, B @ Mp], [np.zeros((n, 2 * n)), np.zeros((n, n))]])
    B_aug = np.vstack([B @ Mu, eye])
    C_aug = np.hstack([C, D @ Mp])
    return LinearSystem(A_aug, B_aug, C_aug, D @ Mu, period)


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


def connect_derived_acceleration(builder: DiagramBuilder, controller, config: ControllerInputsConfig,
                                 period: float, station, robot_state_source,
                                 command_position_source=None, connect: bool = True):
    """Add the acceleration-derivation block that ``config.acceleration`` names
    (period: the control period, s) and connect it to the controller's
    ``robot_acceleration`` input: from the commanded position in force (servo:
    ``command_position_source``, e.g. the driver's reported command, else the
    controller's own q_cmd), the controller's ``robot_desired_state`` (command),
    or ``robot_state_source`` (the measured [q; v]: velocity). The servo model's
    kp, kd, plant time step and start pose q0 are the station's
    (``station.config``, ``station.q0``). Returns the block (its output port 0 is
    the derived acceleration; ``connect=False`` leaves it unconnected)."""
    c = config
    n = controller.GetInputPort("robot_acceleration").size()
    command = controller.GetOutputPort("robot_desired_state")
    if c.acceleration == "servo":
        k, servo, q0 = c.servo_model_scale, station.config.servo, station.q0
        block = builder.AddNamedSystem("acceleration_servo_model", servo_acceleration_model(
            n, k * servo.kp, k * servo.kd, station.config.plant.time_step, period))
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
                           config: ControllerInputsConfig, period: float) -> dict:
    """Connect the station's joint signals to the controller (its control period
    ``period``, s) as ``config`` (the scenario's ``controller_inputs``) says.
    ideal: the true ``robot_state`` and
    ``robot_acceleration`` (today's wiring, nothing added). measured: the
    station's true state through
    :class:`~rcm_drake.plant.measured_signals.MeasuredJointSignals` (plant side),
    and the derived acceleration (control side). Returns the added systems by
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
    accel = connect_derived_acceleration(builder, controller, c, period, station, state)
    return {"measured": measured, "acceleration": accel}
