"""Payload identification: the mass and centre of mass of what the F/T sensor
carries (IDM + instrument), and the sensor's bias, from readings at a few static
poses, by linear least squares, as is done before surgery.

Model (the reading r = [tau; f] is the load of the tool on the sensor, in S, at
rest; g_S = R_WS^T g is gravity in S at that pose):

    f   = m g_S + b_f
    tau = c x (m g_S) + b_tau = -[g_S]x (m c) + b_tau

linear in theta = [m, m c (3), b_tau (3), b_f (3)]. Each pose gives 6 rows; the
rows are weighted by the standard deviation of the pose's averaged reading
(sigma_axis / sqrt(samples), sigma_axis the readings' measured scatter about their
pose's mean, not the noise the sensor's configuration sets), so Cov(theta) =
(A^T W A)^-1 is the noise's prediction of the parameter errors; c = (m c) / m with
its covariance propagated to first order. At least 4 poses with gravity in 3 independent directions of S
make theta identifiable (12 by default).

Data: the simulated station at each pose at rest (the robot servoed there, no
force on the instrument: the trocar is put on the shaft axis, as before
insertion), its F/T reading from Drake's weld reaction, turned into
``samples_per_pose`` readings by the scenario's sensor model (noise, bias,
quantisation; another seed than the run's), averaged.

Error budget (:func:`identify_for_scenario`): noise -> parameter standard
deviations (covariance) and errors (against the plant's true payload and the
sensor model's bias) -> the RCM force estimate's error at the start pose (the
estimator run with identified against true parameters, the same reading).
"""
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from rcm_drake.core.checks import integer, one_of
from rcm_drake.core.per_step import sample_index
from rcm_drake.plant import names
from rcm_drake.sensing.inertia_identification import (
    InertiaExcitationConfig,
    validate_inertia_excitation_config,
)
from rcm_drake.sensing.sensor_model import FtSensorModel, noise_std_from_scatter

__all__ = ["PayloadConfig", "validate_payload_config", "PayloadEstimate", "identify_payload",
           "identification_poses", "static_readings", "sensed_means", "residual_scatter",
           "estimator_payload_params", "SOURCES"]

SOURCES = ("model", "identified")
MAX_POSES = 12


@dataclass
class PayloadConfig:
    """``source``: identified (the default: identification runs before the loop;
    the estimator uses the identified mass, centre of mass and bias) | model (an
    explicit choice: the estimator uses the simulated payload exactly and the
    start-up tare).
    ``n_poses`` (4..12), ``samples_per_pose`` readings averaged at each pose
    (one per control period), ``seed_offset``: the identification's noise seed
    is ``sensor.seed + seed_offset``.
    ``inertia``: the rotational inertia, from a wrist excitation after the static
    poses (``inertia.source: identified``, the default with ``source: identified``;
    rcm_drake.sensing.inertia_identification) or the model's (``inertia.source:
    model``, an explicit ideal choice; what it matters: docs/hybrid.md "The
    payload's rotational inertia")."""

    source: str = "identified"
    n_poses: int = 12
    samples_per_pose: int = 200
    seed_offset: int = 2
    inertia: InertiaExcitationConfig = field(default_factory=InertiaExcitationConfig)


def validate_payload_config(c: PayloadConfig, where: str = "payload") -> None:
    one_of(f"{where}.source", c.source, SOURCES)
    integer(f"{where}.n_poses", c.n_poses, 4, MAX_POSES)
    integer(f"{where}.samples_per_pose", c.samples_per_pose, 1)
    integer(f"{where}.seed_offset", c.seed_offset)
    validate_inertia_excitation_config(c.inertia, f"{where}.inertia")

@dataclass
class PayloadEstimate:
    """Least-squares result. ``bias`` is [b_tau; b_f] (6, S); ``cov`` the 10 x 10
    covariance of theta = [m, m c, b_tau, b_f]; ``sigma_*`` one standard
    deviation; ``chi2_per_dof`` the weighted residual (about 1 when the noise
    model fits); ``reading_std`` (6) the readings' measured scatter at rest
    (:func:`sensed_means`; zeros when not measured)."""

    mass_kg: float
    com_S: np.ndarray
    bias: np.ndarray
    cov: np.ndarray
    sigma_mass_kg: float
    sigma_com_S: np.ndarray
    sigma_bias: np.ndarray
    chi2_per_dof: float
    n_poses: int
    condition_number: float
    reading_std: np.ndarray = field(default_factory=lambda: np.zeros(6))


def _skew(v):
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def regressor(g_S) -> np.ndarray:
    """The 6 x 10 rows of one pose: [tau; f] = A theta."""
    g_S = np.asarray(g_S, float)
    A = np.zeros((6, 10))
    A[:3, 1:4] = -_skew(g_S)
    A[:3, 4:7] = np.eye(3)
    A[3:, 0] = g_S
    A[3:, 7:10] = np.eye(3)
    return A


def identify_payload(g_S_list, readings, sigma) -> PayloadEstimate:
    """Weighted linear least squares of the module's model.

    g_S_list (P x 3): gravity in S at each pose (m/s^2); readings (P x 6):
    averaged readings [tau; f]; sigma (6 or P x 6): standard deviation of each
    averaged reading component (> 0)."""
    g = np.asarray(g_S_list, float).reshape(-1, 3)
    y = np.asarray(readings, float).reshape(-1, 6)
    if g.shape[0] != y.shape[0] or g.shape[0] < 4:
        raise ValueError(f"need the same number (>= 4) of gravity vectors and readings, got {g.shape[0]}, {y.shape[0]}")
    if not (np.all(np.isfinite(g)) and np.all(np.isfinite(y))):
        raise ValueError("identification data must be finite")
    s = np.broadcast_to(np.asarray(sigma, float), y.shape)
    if not np.all(s > 0):
        raise ValueError("sigma must be > 0")
    A = np.vstack([regressor(gi) for gi in g])
    w = 1.0 / s.reshape(-1)
    Aw, yw = A * w[:, None], y.reshape(-1) * w
    theta, *_ = np.linalg.lstsq(Aw, yw, rcond=None)
    info = Aw.T @ Aw
    cov = np.linalg.inv(info)
    dof = A.shape[0] - A.shape[1]
    r = yw - Aw @ theta
    m, mc = theta[0], theta[1:4]
    J = np.zeros((3, 10))  # d c / d theta
    J[:, 0] = -mc / m**2
    J[:, 1:4] = np.eye(3) / m
    cov_c = J @ cov @ J.T
    return PayloadEstimate(
        mass_kg=float(m), com_S=mc / m, bias=theta[4:10].copy(), cov=cov,
        sigma_mass_kg=float(math.sqrt(cov[0, 0])), sigma_com_S=np.sqrt(np.diag(cov_c)),
        sigma_bias=np.sqrt(np.diag(cov)[4:10]), chi2_per_dof=float(r @ r / dof) if dof > 0 else float("nan"),
        n_poses=int(g.shape[0]), condition_number=float(np.linalg.cond(Aw)))


def residual_scatter(g_S_list, readings, estimate: PayloadEstimate) -> np.ndarray:
    """The readings' noise per axis (6) as the fit's residual shows it: the rms of
    each axis's residual over the poses, scaled by rows / (rows - parameters) (the
    noise measured when each pose has a single reading)."""
    g = np.asarray(g_S_list, float).reshape(-1, 3)
    y = np.asarray(readings, float).reshape(-1, 6)
    theta = np.concatenate([[estimate.mass_kg], estimate.mass_kg * np.asarray(estimate.com_S),
                            np.asarray(estimate.bias)])
    r = np.array([yi - regressor(gi) @ theta for gi, yi in zip(g, y)])
    rows = r.size
    return np.sqrt(np.mean(r**2, axis=0) * rows / (rows - theta.size))


def identification_poses(q0, lower, upper, n: int = MAX_POSES) -> list:
    """``n`` poses around the start pose q0 (7 joints): the last joint turned by
    0, 90, 180, -90 degrees and the sixth tilted by -0.9, 0, +0.8 rad (the
    sensor's z axis over a cone, gravity all round it), kept 0.05 rad inside the
    joint limits. The first poses spread the most."""
    q0 = np.asarray(q0, float)
    tilts = (0.0, 0.8, -0.9)
    turns = (0.0, math.pi / 2, math.pi, -math.pi / 2)
    order = [(t, r) for r in turns for t in tilts]
    # interleave so that a prefix still spans the directions
    order = order[0::3] + order[1::3] + order[2::3]
    poses = []
    for tilt, turn in order[:n]:
        q = q0.copy()
        q[-2] += tilt
        q[-1] += turn
        poses.append(np.clip(q, np.asarray(lower) + 0.05, np.asarray(upper) - 0.05))
    return poses


def static_readings(station, poses, gravity=(0.0, 0.0, -9.81)):
    """True F/T readings [tau; f] and gravity in S at each static pose, from the
    station (Drake's weld reaction with the robot servoed at rest there and the
    trocar on the shaft axis, so the wall exerts no force). Returns (g_S (P x 3),
    readings (P x 6), R_WS list)."""
    plant = station.plant
    handles = station.handles
    context = station.CreateDefaultContext()
    pc = station.GetMutableSubsystemContext(plant, context)
    shaft = plant.GetBodyByName(names.SHAFT, handles.instrument)
    S = plant.GetFrameByName(names.SENSOR_FRAME)
    s_port = station.config.instrument.eta0 * station.config.instrument.length_m
    station.GetInputPort("external_force_W").FixValue(context, np.zeros(6))
    nq = len(station.q0)
    g_list, readings, rotations = [], [], []
    for q in poses:
        plant.SetPositions(pc, handles.robot, q)
        plant.SetVelocities(pc, handles.robot, np.zeros(nq))
        X_WShaft = plant.EvalBodyPoseInWorld(pc, shaft)
        d = X_WShaft.multiply([0.0, 0.0, s_port]) - handles.X_WP.translation()
        plant.SetPositions(pc, handles.trocar, d)
        plant.SetVelocities(pc, handles.trocar, np.zeros(3))
        station.GetInputPort("robot_desired_state").FixValue(context, np.concatenate([q, np.zeros(nq)]))
        station.hold_robot_command(context, np.concatenate([q, np.zeros(nq)]))  # held there (a servo delay)
        station.GetInputPort("trocar_desired_state").FixValue(context, np.concatenate([d, np.zeros(3)]))
        R_WS = plant.CalcRelativeTransform(pc, plant.world_frame(), S).rotation().matrix()
        readings.append(station.GetOutputPort("ft_wrench_S").Eval(context).copy())
        g_list.append(R_WS.T @ np.asarray(gravity, float))
        rotations.append(R_WS)
    return np.array(g_list), np.array(readings), rotations


class _PoseByPose(LeafSystem):
    """The true reading of pose i on the samples 1 + i samples .. (i + 1) samples
    (sample index of the time, per_step.sample_index)."""

    def __init__(self, readings, samples, period):
        super().__init__()
        self._readings, self._samples, self._period = readings, int(samples), float(period)
        self.DeclareVectorOutputPort("ft_wrench_true_S", 6, self._calc)

    def _calc(self, context, output):
        k = max(sample_index(context.get_time(), self._period) - 1, 0) // self._samples
        output.SetFromVector(self._readings[min(k, len(self._readings) - 1)])


def sensed_means(true_readings, sensor_params, samples: int, period: float, seed: int):
    """The sensor model's readings of each true reading, ``samples`` per pose at
    ``period``, averaged; no scheduled faults. The sensor model runs in a Simulator
    (its noise is Drake's RandomSource, drawn from ``seed``), fed pose after pose;
    the readings from t = period on (those with noise). Returns (means (P x 6),
    sigma of a mean (6), scatter (6)): ``scatter`` is the readings' standard
    deviation about their pose's mean, pooled over the poses (what the sensor shows
    of its noise; zeros for one sample per pose), and ``sigma`` follows from it
    (:func:`~rcm_drake.sensing.sensor_model.noise_std_from_scatter` over the samples),
    not from the noise the configuration sets."""
    params = dataclasses.replace(sensor_params, dropouts=[], nonfinite_bursts=[], seed=seed)
    true_readings = np.asarray(true_readings, dtype=float)
    P = len(true_readings)
    builder = DiagramBuilder()
    source = builder.AddSystem(_PoseByPose(true_readings, samples, period))
    sensor = builder.AddSystem(FtSensorModel(params, period=period))
    builder.Connect(source.get_output_port(), sensor.ft_wrench_true_input)
    logger = LogVectorOutput(sensor.ft_wrench_output, builder, period)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    diagram.SetRandomContext(simulator.get_mutable_context(), RandomGenerator(int(seed)))
    simulator.AdvanceTo(P * samples * period)
    log = logger.FindLog(simulator.get_context()).data().T[1:P * samples + 1].reshape(P, samples, 6)
    means = log.mean(axis=1)
    scatter = (np.sqrt(np.mean(np.var(log, axis=1, ddof=1), axis=0)) if samples > 1
               else np.zeros(6))
    # Each mean's standard deviation: the measured noise (floored at the
    # quantisation) over the samples, and a floor for the numerics.
    sigma = noise_std_from_scatter(scatter, params) / math.sqrt(samples) + 1e-9
    return means, sigma, scatter


def estimator_payload_params(estimate: PayloadEstimate) -> dict:
    """RcmForceEstimator keyword arguments for an identified payload: mass,
    centre of mass and the bias as the tare."""
    return dict(payload_mass_kg=estimate.mass_kg, payload_com_S=list(estimate.com_S),
                tare=list(estimate.bias))
