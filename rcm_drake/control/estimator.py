"""RCM force estimation from the F/T sensor at the IDM base (paper, section
"Force Estimation at RCM Location").

``RcmForceEstimator`` turns the raw F/T reading into the paper's IDM-base wrench
``(f_b, m_b)`` (compensating the payload's gravity and inertia with the robot's
measured state and acceleration) and evaluates the case-1 and case-2 estimators and
the case criterion gamma_hat of :mod:`rcm_drake.control.equations`.
"""

from dataclasses import dataclass
from math import isfinite

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex, JacobianWrtVariable, ModelInstanceIndex
from pydrake.systems.framework import BasicVector, LeafSystem

from rcm_drake.control import equations as rm
from rcm_drake.control.equations import _cross
from rcm_drake.core.checks import boolean, nonneg, positive, sample_period
from rcm_drake.core.per_step import all_finite, declare_part_ports, declare_plant_context, plant_context
from rcm_drake.core.tick_timing import controller_callback
from rcm_drake.plant import names

__all__ = ["EstimatorConfig", "validate_estimator_config", "RcmForceEstimator", "ESTIMATE_PARTS",
           "ESTIMATE_LAYOUT", "ESTIMATE_SIZE", "payload_body_indices", "robot_velocity_columns",
           "estimate_noise_covariance", "tip_force_noise_covariance", "lateral_covariance", "held_estimate"]

#: The estimate, part by part: output port name -> size. Each part is an output
#: port and a discrete-state group (its last finite value).
ESTIMATE_PARTS = {
    "f_rcm_case1_W": 3,
    "f_rcm_case2_W": 3,
    "f_ins_case2_W": 3,
    "gamma_hat": 1,
    "lateral_force": 1,
    "d_ins_W": 3,
    "x_ee_W": 3,
}


@dataclass
class EstimatorConfig:
    """Settings of :class:`RcmForceEstimator` (scenario key ``estimator``).

    min_lateral_force_N: floor (N, > 0) of the gamma_hat denominator (see
        equations.gamma_hat); the case selector keeps its case below it.
    compensate_inertia: subtract the payload's inertial wrench (M A + gyroscopic
        bias) computed from the robot's state and acceleration. Gravity is always
        compensated.
    tare_s: start-up tare (s, >= 0): before the run, average the F/T reading over
        this long with the tool at rest and unloaded; the offset from the model's
        payload reading is the estimator's ``tare`` (rcm_drake.sensing.tare). 0:
        no tare.
    """

    min_lateral_force_N: float = 0.05
    compensate_inertia: bool = True
    tare_s: float = 0.0


def validate_estimator_config(config: EstimatorConfig, where: str = "estimator") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    positive(f"{where}.min_lateral_force_N", config.min_lateral_force_N)
    boolean(f"{where}.compensate_inertia", config.compensate_inertia)
    nonneg(f"{where}.tare_s", config.tare_s)


def _steiner(mass, p):
    """Parallel-axis term ``m (|p|^2 I - p p^T)`` (kg m^2)."""
    p = np.asarray(p, dtype=float)
    return mass * (np.dot(p, p) * np.eye(3) - np.outer(p, p))


def _instance(plant: MultibodyPlant, robot_model_instance) -> ModelInstanceIndex:
    if isinstance(robot_model_instance, str):
        return plant.GetModelInstanceByName(robot_model_instance)
    return robot_model_instance


def robot_velocity_columns(plant: MultibodyPlant, instance: ModelInstanceIndex) -> np.ndarray:
    """Indices of ``instance``'s generalized velocities in the plant's velocity vector
    (through the model-instance API: the ordering is not contiguous per instance)."""
    nv = plant.num_velocities()
    return np.round(plant.GetVelocitiesFromArray(instance, np.arange(nv, dtype=float))).astype(int)


def payload_body_indices(plant: MultibodyPlant, joint_name: str = names.SENSOR_JOINT) -> list:
    """Bodies carried by the F/T sensor: every body whose path to the world in the
    kinematic tree passes through ``joint_name`` (the IDM, the shaft, ...)."""
    sensor_joint = plant.GetJointByName(joint_name)
    parent_of = {}  # child body index -> (joint index, parent body index)
    for ji in plant.GetJointIndices():
        j = plant.get_joint(ji)
        parent_of[int(j.child_body().index())] = (int(ji), int(j.parent_body().index()))
    world = int(plant.world_body().index())
    payload = []
    for bi in range(plant.num_bodies()):
        b = bi
        while b != world and b in parent_of:
            ji, parent = parent_of[b]
            if ji == int(sensor_joint.index()):
                payload.append(bi)
                break
            b = parent
    return [BodyIndex(i) for i in payload]


class RcmForceEstimator(LeafSystem):
    """Estimates the force at the RCM from the F/T sensor at the IDM base.

    Construction: ``RcmForceEstimator(plant, robot_model_instance, config=None,
    period=1e-3, tare=zeros(6), gravity=(0, 0, -9.81), sampled_inputs_time_step=0,
    payload_mass_kg=None, payload_com_S=None)``;
    ``plant`` is a finalized control plant containing the robot, the ``ft_idm`` tool,
    the ``instrument`` shaft (and the trocar), see docs/conventions.md;
    ``robot_model_instance`` a name (e.g. ``"iiwa14"``) or a ModelInstanceIndex;
    ``config`` an :class:`EstimatorConfig` (default: its defaults). Not user settings:
    ``tare`` the F/T offset (6, ``[torque; force]``, in S) subtracted from the reading
    (the start-up tare's result); ``gravity`` the world gravity (m/s^2) for the
    payload's weight; ``payload_mass_kg``, ``payload_com_S`` (3, in S): the payload's
    mass and centre of mass to use instead of the model's (e.g. identified,
    rcm_drake.sensing.payload_identification; None: the model's);
    ``payload_inertia_cm_S`` (3 x 3, kg m^2, about the centre of mass, in S): the
    rotational inertia to use (None: the model's; its effect on the RCM force
    estimate: rcm_drake.studies.payload_inertia);
    ``sampled_inputs_time_step``: 0 uses ``robot_state`` as given.
    Set it to the plant's time step h when ``ft_wrench_S`` and ``robot_acceleration``
    come from a discrete MultibodyPlant's SAMPLED output ports (Drake's default):
    those hold the results of the step that ENDED at the current ``robot_state`` and
    were computed at the state it started from. The estimator then evaluates
    everything at that state, ``v_prev = v - h vdot``, ``q_prev = q - h v`` (exact for
    Drake's discrete update with qdot = v, i.e. revolute/prismatic joints); all
    outputs then refer to that instant. Each context of the block holds a plant
    context of its own (a scratch cache entry), posed at the measured robot state.

    Inputs:
      ``ft_wrench_S`` (6): ``[torque; force]``, the wrench the TOOL exerts ON the
        sensor, about the origin of S, expressed in S (minus Drake's weld reaction
        on ``idm``);
      ``robot_state`` (14): ``[q; v]`` of the robot instance;
      ``robot_acceleration`` (7): vdot of the robot;
      ``eta`` (1): the RCM interpolation variable.

    Compensation (Newton-Euler of the payload = all bodies beyond the sensor, about
    So; computed with vectors expressed in S, time derivatives taken in the world
    frame, results re-expressed in world): ``W_sens + W_grav + W_ext = M_So A_WS + b`` with
    ``W_sens = -(reading - tare)`` the wrench of the sensor on the payload,
    ``W_grav = [p_SoScm x m g; m g]``, ``A_WS = J_S vdot + Jdot_S v`` (Drake's
    kinematics for the measured vdot: Jacobian and bias acceleration) and the gyroscopic bias
    ``b = [w x I_So w; m w x (w x p_SoScm)]``. The paper's IDM-base wrench is
    ``(f_b, m_b) = -W_ext`` (what the sensor would carry with a massless tool), its
    moment shifted to x_ee: ``m_b = m_b_So + (p_WSo - p_WEe) x f_b``.

    Outputs (world frame, forces BY the environment ON the shaft), the parts of
    :data:`ESTIMATE_PARTS`:
      ``f_rcm_case1_W`` (3), ``f_rcm_case2_W`` (3), ``f_ins_case2_W`` (3): case-1 and
        case-2 estimates (case 2 with the no-axial-load-at-the-trocar prior,
        equations.case2_prior);
      ``gamma_hat`` (1), ``lateral_force`` (1, N: ``|d x f_b|/|d|``);
      ``d_ins_W`` (3), ``x_ee_W`` (3);
    and ``estimate_held`` (1): 1.0 when the current inputs (or the estimate computed
    from them) are non-finite and the last finite estimate is output, else 0.0.

    All outputs are direct feedthrough. The per-step computation is ONE output,
    ``estimate`` (``ESTIMATE_SIZE`` = 18: the parts in the order of
    :data:`ESTIMATE_LAYOUT`, then ``estimate_held``), computed once per input
    change; the named outputs are slices of it (the controller splits ``estimate``
    with a C++ Demultiplexer instead: one Python callback per step, not eight). State (discrete, one group per part of :data:`ESTIMATE_PARTS`,
    indices in ``held_state[name]``): the last finite estimate, updated every
    ``period`` s; initially zero forces and gamma_hat, the default robot pose's
    ``d_ins_W`` and ``x_ee_W``.
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        robot_model_instance,
        config: EstimatorConfig | None = None,
        period: float = 1e-3,
        tare=(0.0,) * 6,
        gravity=(0.0, 0.0, -9.81),
        sampled_inputs_time_step: float = 0.0,
        payload_mass_kg: float | None = None,
        payload_com_S=None,
        payload_inertia_cm_S=None,
    ):
        super().__init__()
        self.config = config if config is not None else EstimatorConfig()
        validate_estimator_config(self.config, "EstimatorConfig")
        sample_period("period", period)
        tare = np.asarray(tare, dtype=float).reshape(-1)
        if tare.shape != (6,) or not np.all(np.isfinite(tare)):
            raise ValueError(f"tare must be 6 finite numbers, got {tare!r}")
        gravity = np.asarray(gravity, dtype=float).reshape(-1)
        if gravity.shape != (3,) or not np.all(np.isfinite(gravity)):
            raise ValueError(f"gravity must be 3 finite numbers, got {gravity!r}")
        if payload_mass_kg is not None and not (np.isfinite(payload_mass_kg) and payload_mass_kg > 0):
            raise ValueError(f"payload_mass_kg must be None (the model's) or a finite number > 0 kg, "
                             f"got {payload_mass_kg!r}")
        if payload_com_S is not None:
            payload_com_S = np.asarray(payload_com_S, dtype=float).reshape(-1)
            if payload_com_S.shape != (3,) or not np.all(np.isfinite(payload_com_S)):
                raise ValueError(f"payload_com_S must be None (the model's) or 3 finite numbers, got {payload_com_S!r}")
        h = sampled_inputs_time_step
        if not (isinstance(h, (int, float)) and np.isfinite(h) and h >= 0):
            raise ValueError(f"sampled_inputs_time_step must be a finite number >= 0 s, got {h!r}")
        self.period = float(period)
        self._plant = plant
        self._robot = _instance(plant, robot_model_instance)
        self._nq = plant.num_positions(self._robot)
        self._nv = plant.num_velocities(self._robot)
        self._cols = robot_velocity_columns(plant, self._robot)
        if np.array_equal(self._cols, np.arange(self._cols[0], self._cols[0] + self._nv)):
            self._cols = slice(int(self._cols[0]), int(self._cols[0]) + self._nv)  # cheaper
        self._world = plant.world_frame()
        tool = plant.GetModelInstanceByName(names.TOOL)
        instrument = plant.GetModelInstanceByName(names.INSTRUMENT)
        self._S = plant.GetFrameByName(names.SENSOR_FRAME, tool)
        ee = plant.GetFrameByName(names.EE, instrument)
        ins = plant.GetFrameByName(names.INS, instrument)

        # Constants of the rigid tool, in S (from a plant context used here only).
        default_context = plant.CreateDefaultContext()
        self._p_SEe = plant.CalcRelativeTransform(default_context, self._S, ee).translation().copy()
        self._p_SIns = plant.CalcRelativeTransform(default_context, self._S, ins).translation().copy()
        self.payload_bodies = payload_body_indices(plant)
        M_SSo_S = plant.CalcSpatialInertia(default_context, self._S, self.payload_bodies)
        self.payload_mass = float(M_SSo_S.get_mass())
        self.p_SScm = np.array(M_SSo_S.get_com()).copy()
        I_SSo_S = M_SSo_S.CalcRotationalInertia().CopyToFullMatrix3().copy()
        if payload_inertia_cm_S is not None:
            payload_inertia_cm_S = np.asarray(payload_inertia_cm_S, dtype=float)
            if payload_inertia_cm_S.shape != (3, 3) or not np.all(np.isfinite(payload_inertia_cm_S)):
                raise ValueError("payload_inertia_cm_S must be None (the model's) or a finite 3 x 3 "
                                 f"matrix, got {payload_inertia_cm_S!r}")
        if payload_mass_kg is not None or payload_com_S is not None or payload_inertia_cm_S is not None:
            # A given payload (e.g. identified): the model's inertia about its centre
            # of mass (or the given one), moved to the given centre of mass.
            I_cm = I_SSo_S - _steiner(self.payload_mass, self.p_SScm)
            if payload_inertia_cm_S is not None:
                I_cm = payload_inertia_cm_S.copy()
            if payload_mass_kg is not None:
                self.payload_mass = float(payload_mass_kg)
            if payload_com_S is not None:
                self.p_SScm = payload_com_S.copy()
            I_SSo_S = I_cm + _steiner(self.payload_mass, self.p_SScm)
        #: the payload's rotational inertia about its centre of mass, in S (kg m^2)
        self.payload_inertia_cm_S = I_SSo_S - _steiner(self.payload_mass, self.p_SScm)
        self._tare = tare.copy()
        #: the F/T offset subtracted from the reading (6, [torque; force], S)
        self.tare = self._tare.copy()
        self._tare_list = self._tare.tolist()
        self._has_tare = bool(np.any(self._tare != 0.0))
        g_W = gravity.copy()
        self._mg_W = tuple((self.payload_mass * g_W).tolist())
        self._p_SScm = tuple(self.p_SScm.tolist())
        self._I_SSo_S = tuple(tuple(row) for row in I_SSo_S.tolist())
        self._d_ins_S = tuple((self._p_SIns - self._p_SEe).tolist())
        self._p_SEe_t = tuple(self._p_SEe.tolist())
        self._min_lat = float(self.config.min_lateral_force_N)
        self._inertia = bool(self.config.compensate_inertia)
        self._zero3 = np.zeros(3)
        # S is the IDM's body frame (docs/conventions.md): its pose is then the
        # body's (EvalBodyPoseInWorld, from the kinematics cache); any other
        # placement takes the frame's CalcPoseInWorld.
        self._S_body = self._S.body() if self._S.GetFixedPoseInBodyFrame().IsExactlyIdentity() else None
        self._h = float(h)
        if self._h > 0 and self._nq != self._nv:
            raise ValueError("sampled_inputs_time_step > 0 needs nq == nv (qdot = v)")

        # Ports.
        self.ft_wrench_input = self.DeclareVectorInputPort("ft_wrench_S", 6)
        self.robot_state_input = self.DeclareVectorInputPort("robot_state", self._nq + self._nv)
        self.robot_acceleration_input = self.DeclareVectorInputPort("robot_acceleration", self._nv)
        self.eta_input = self.DeclareVectorInputPort("eta", 1)

        # Named state: the last finite estimate, one group per part; initially zero
        # forces at the default pose.
        X_WS = self._S.CalcPoseInWorld(default_context)
        p_WEe = X_WS.multiply(self._p_SEe)
        initial = {name: np.zeros(n) for name, n in ESTIMATE_PARTS.items()}
        initial["d_ins_W"] = X_WS.multiply(self._p_SIns) - p_WEe
        initial["x_ee_W"] = p_WEe
        #: name -> DiscreteStateIndex of the last finite value of that output.
        self.held_state = {name: int(self.DeclareDiscreteState(BasicVector(value)))
                           for name, value in initial.items()}
        self._held = [(self.held_state[name], _part_slices()[name]) for name in ESTIMATE_PARTS]
        self._held_groups = [group for group, _ in self._held]
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, controller_callback(self._update))

        # Scratch: a plant context per context of this block, posed at the measured
        # robot state by each estimate.
        self._plant_context = declare_plant_context(self, plant, "plant_context")
        # The whole estimate is one output (one Python callback per step, which the
        # controller splits with a C++ Demultiplexer); the named parts are slices of it.
        self.estimate_output = self.DeclareVectorOutputPort(
            "estimate", ESTIMATE_SIZE, controller_callback(self._calc_estimate),
            prerequisites_of_calc={self.all_input_ports_ticket(), self.xd_ticket()})
        parts = declare_part_ports(self, self.estimate_output, ESTIMATE_LAYOUT)
        self.f_rcm_case1_output = parts["f_rcm_case1_W"]
        self.f_rcm_case2_output = parts["f_rcm_case2_W"]
        self.f_ins_case2_output = parts["f_ins_case2_W"]
        self.gamma_hat_output = parts["gamma_hat"]
        self.lateral_force_output = parts["lateral_force"]
        self.d_ins_output = parts["d_ins_W"]
        self.x_ee_output = parts["x_ee_W"]
        self.estimate_held_output = parts["estimate_held"]

    # -- the computation -----------------------------------------------------
    # Written on tuples of Python floats: for 3-vectors this is several times
    # faster than numpy (whose per-call overhead dominates at this size).
    def _pose(self, pc, x, vdot):
        """``v``: the plant context ``pc`` posed at the robot state ``x`` (the state the
        sampled step started from when sampled_inputs_time_step > 0); returns the
        robot's velocity there."""
        if self._h > 0.0:
            nq, h = self._nq, self._h
            xl = x.tolist()
            v = xl[nq:]
            x = np.array([qi - h * vi for qi, vi in zip(xl[:nq], v)]
                         + [vi - h * ai for vi, ai in zip(v, vdot.tolist())])
        self._plant.SetPositionsAndVelocities(pc, self._robot, x)
        return x[self._nq:]

    def _compensate(self, plant_context, v, vdot, r):
        """Newton-Euler of the payload in S (see the class docstring).

        ``plant_context`` posed at the robot state, v, vdot (arrays: the robot's
        velocity there and its acceleration), r = reading - tare (list of 6 floats).
        Returns (f_b_S, m_b_S, R_WS rows, p_WS): the IDM-base force and its moment
        about So, both expressed in S, plus the pose of S in world.
        """
        plant, S = self._plant, self._S
        X_WS = S.CalcPoseInWorld(plant_context) if self._S_body is None else plant.EvalBodyPoseInWorld(
            plant_context, self._S_body)
        (r00, r01, r02, p0), (r10, r11, r12, p1), (r20, r21, r22, p2) = X_WS.GetAsMatrix34().tolist()
        R_WS = ((r00, r01, r02), (r10, r11, r12), (r20, r21, r22))
        p_WS = (p0, p1, p2)
        g0, g1, g2 = self._mg_W
        mg_S = (r00 * g0 + r10 * g1 + r20 * g2, r01 * g0 + r11 * g1 + r21 * g2, r02 * g0 + r12 * g1 + r22 * g2)
        c = self._p_SScm
        # W_sens = -r; gravity [c x mg; mg]; (f_b, m_b) = -W_ext = W_sens + W_grav - (M A + b)
        cg = _cross(c, mg_S)
        f = [mg_S[0] - r[3], mg_S[1] - r[4], mg_S[2] - r[5]]
        m = [cg[0] - r[0], cg[1] - r[1], cg[2] - r[2]]
        if self._inertia:
            # A_WS = J_S vdot + Jdot_S v and w = J_S[:3] v, expressed in S: Drake's
            # spatial-velocity Jacobian of S and its bias acceleration, both
            # expressed in S (no rotation here).
            J = plant.CalcJacobianSpatialVelocity(
                plant_context, JacobianWrtVariable.kV, S, self._zero3, self._world, S)[:, self._cols]
            b0, b1, b2, b3, b4, b5 = plant.CalcBiasSpatialAcceleration(
                plant_context, JacobianWrtVariable.kV, S, self._zero3, self._world, S).get_coeffs().tolist()
            w = J[:3].dot(v).tolist()  # angular velocity of S in W, in S
            a0, a1, a2, a3, a4, a5 = J.dot(vdot).tolist()
            al = (a0 + b0, a1 + b1, a2 + b2)
            a = (a3 + b3, a4 + b4, a5 + b5)
            mass = self.payload_mass
            wc = _cross(w, c)
            aa = _cross(al, c)
            wwc = _cross(w, wc)
            f[0] -= mass * (a[0] + aa[0] + wwc[0])
            f[1] -= mass * (a[1] + aa[1] + wwc[1])
            f[2] -= mass * (a[2] + aa[2] + wwc[2])
            (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = self._I_SSo_S
            Ial = (i00 * al[0] + i01 * al[1] + i02 * al[2], i10 * al[0] + i11 * al[1] + i12 * al[2],
                   i20 * al[0] + i21 * al[1] + i22 * al[2])
            Iw = (i00 * w[0] + i01 * w[1] + i02 * w[2], i10 * w[0] + i11 * w[1] + i12 * w[2],
                  i20 * w[0] + i21 * w[1] + i22 * w[2])
            gyro = _cross(w, Iw)
            ca = _cross(c, a)
            m[0] -= Ial[0] + gyro[0] + mass * ca[0]
            m[1] -= Ial[1] + gyro[1] + mass * ca[1]
            m[2] -= Ial[2] + gyro[2] + mass * ca[2]
        return f, m, R_WS, p_WS

    def compensated_wrench(self, x, vdot, reading_S):
        """``(f_b_W, m_b_W, X_WS)``: the IDM-base force and its moment about So
        (the paper's f_b, m_b before the shift to x_ee), expressed in world, from the
        robot state ``x = [q; v]``, its acceleration and the raw reading
        ``ft_wrench_S``. For inspection and tests (on a plant context of its own);
        the block computes the same inside its estimate."""
        plant_context = self._plant.CreateDefaultContext()
        x = np.asarray(x, dtype=float)
        self._plant.SetPositionsAndVelocities(plant_context, self._robot, x)
        r = (np.asarray(reading_S, dtype=float) - self._tare).tolist()
        f, m, R_WS, _ = self._compensate(plant_context, x[self._nq:], np.asarray(vdot, dtype=float), r)
        R = np.array(R_WS)
        return R @ np.array(f), R @ np.array(m), self._S.CalcPoseInWorld(plant_context)

    def estimate_at_rest(self, q, reading_S, eta) -> dict:
        """The estimate's parts (name -> array, :data:`ESTIMATE_PARTS`) for the robot
        at rest at joint angles ``q`` (v = vdot = 0), the raw reading ``reading_S``
        and ``eta``: the block's own computation, on a plant context of its own."""
        plant_context = self._plant.CreateDefaultContext()
        zeros = np.zeros(self._nv)
        self._plant.SetPositionsAndVelocities(plant_context, self._robot,
                                              np.concatenate([np.asarray(q, float), zeros]))
        r = (np.asarray(reading_S, dtype=float) - self._tare).tolist()
        out = self._estimate_from(plant_context, zeros, zeros, r, float(eta))
        if out is None:
            raise ValueError("the estimate is not finite at this pose / eta")
        return {name: np.array(out[sl]) for name, sl in _part_slices().items()}

    def estimate_sensitivity(self, q, eta, part: str = "f_ins_case2_W") -> np.ndarray:
        """``M = d part / d reading`` (3 x 6) at rest at ``q`` and ``eta``, ``part`` one
        of the estimate's force outputs (``f_ins_case2_W``, ``f_rcm_case1_W``,
        ``f_rcm_case2_W``): each is linear in the reading at a given pose, so the
        columns are its changes for unit changes of each axis."""
        base = self.estimate_at_rest(q, self._tare, eta)[part]
        M = np.empty((3, 6))
        for j in range(6):
            r = self._tare.copy()
            r[j] += 1.0
            M[:, j] = self.estimate_at_rest(q, r, eta)[part] - base
        return M

    def tip_force_sensitivity(self, q, eta) -> np.ndarray:
        """``d f_ins_case2_W / d reading`` (3 x 6): :meth:`estimate_sensitivity` of the
        case-2 tip-force estimate."""
        return self.estimate_sensitivity(q, eta, "f_ins_case2_W")

    def estimate_values(self, pc, r, x, vdot, eta):
        """The estimate (list of _N floats, the parts of ESTIMATE_PARTS in order)
        from the inputs as values (``r`` the raw reading, a list of 6 floats; ``x``,
        ``vdot`` arrays; ``eta`` a float), with ``pc`` a plant context of the block's
        plant that it poses; None when an input or the result is non-finite."""
        if not (all_finite(r) and all_finite(x.tolist()) and all_finite(vdot.tolist()) and isfinite(eta)):
            return None
        if self._has_tare:
            r = [ri - ti for ri, ti in zip(r, self._tare_list)]
        v = self._pose(pc, x, vdot)
        return self._estimate_from(pc, v, vdot, r, eta)

    def _estimate(self, context):
        """:meth:`estimate_values` of the current inputs, on the block's plant context."""
        (eta,) = self.eta_input.Eval(context).tolist()
        return self.estimate_values(plant_context(self._plant_context, context),
                                    self.ft_wrench_input.Eval(context).tolist(),
                                    self.robot_state_input.Eval(context),
                                    self.robot_acceleration_input.Eval(context), eta)

    def _estimate_from(self, plant_context, v, vdot, r, eta):
        f, m, R_WS, p_WS = self._compensate(plant_context, v, vdot, r)
        # Moment about x_ee: m_b + (p_So - x_ee) x f_b = m_b - p_SEe x f_b (in S).
        pe = _cross(self._p_SEe_t, f)
        m = (m[0] - pe[0], m[1] - pe[1], m[2] - pe[2])
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R_WS

        def in_world(u_S):
            return (
                r00 * u_S[0] + r01 * u_S[1] + r02 * u_S[2],
                r10 * u_S[0] + r11 * u_S[1] + r12 * u_S[2],
                r20 * u_S[0] + r21 * u_S[1] + r22 * u_S[2],
            )

        f_b_W, m_b_W, d_ins_W, p_SEe_W = in_world(f), in_world(m), in_world(self._d_ins_S), in_world(self._p_SEe_t)
        p_WEe = (p_WS[0] + p_SEe_W[0], p_WS[1] + p_SEe_W[1], p_WS[2] + p_SEe_W[2])
        gamma, lateral = rm.gamma_hat(m_b_W, f_b_W, d_ins_W, self._min_lat)
        # Case 2 with the project's prior (equations.case2_prior): [f_ins; f_rcm] = [-f_b; 0].
        prior = (-f_b_W[0], -f_b_W[1], -f_b_W[2], 0.0, 0.0, 0.0)
        f_Ins2_W, f_Rcm2_W = rm.case2_estimate_floats(f_b_W, m_b_W, d_ins_W, eta, prior)
        out = [-f_b_W[0], -f_b_W[1], -f_b_W[2]]  # case 1, equations.case1_estimate
        out += f_Rcm2_W
        out += f_Ins2_W
        out += [gamma, lateral]
        out += d_ins_W
        out += p_WEe
        if not all_finite(out):  # e.g. eta = 1: case 2 is degenerate
            return None
        return out

    # -- callbacks -----------------------------------------------------------
    def _calc_estimate(self, context, output):
        estimate = self._estimate(context)
        if estimate is None:  # hold the last finite estimate, and say so
            held = []
            for group in self._held_groups:
                held += context.get_discrete_state(group).value().tolist()
            output.SetFromVector(held_estimate(None, held))
        else:
            output.SetFromVector(held_estimate(estimate, None))

    def _update(self, context, discrete_state):
        estimate = self.estimate_output.Eval(context)
        if estimate[_N] == 0.0:  # else the state (the last finite estimate) is kept
            for group, sl in self._held:
                discrete_state.set_value(group, estimate[sl])


def estimate_noise_covariance(estimator: RcmForceEstimator, q, eta, reading_std_S,
                              part: str = "f_ins_case2_W") -> np.ndarray:
    """Covariance (3 x 3, N^2, world) of the estimate's ``part`` (a force output) from
    independent reading errors of standard deviation ``reading_std_S`` (6, ``[torque;
    force]`` in S), at rest at ``q`` and ``eta``: ``M diag(std^2) M^T`` with M
    :meth:`RcmForceEstimator.estimate_sensitivity`."""
    M = estimator.estimate_sensitivity(q, eta, part)
    std = np.asarray(reading_std_S, dtype=float).reshape(6)
    return (M * std ** 2) @ M.T


def tip_force_noise_covariance(estimator: RcmForceEstimator, q, eta, reading_std_S) -> np.ndarray:
    """Covariance (3 x 3, N^2, world) of the case-2 tip-force estimate
    ``f_ins_case2_W`` (:func:`estimate_noise_covariance`; ``reading_std_S`` e.g. the
    noise measured at rest, rcm_drake.sensing.sensor_model.noise_std_from_scatter)."""
    return estimate_noise_covariance(estimator, q, eta, reading_std_S, "f_ins_case2_W")


def lateral_covariance(covariance_W, d_ins_W) -> np.ndarray:
    """A force estimate's covariance (3 x 3, N^2, world) across the shaft: ``P Sigma P``,
    ``P = I - Omega`` (eq. ``eqn:Omega_proj``)."""
    P = np.eye(3) - rm.omega(d_ins_W)
    return P @ np.asarray(covariance_W, dtype=float) @ P


def held_estimate(estimate, held) -> list:
    """The ``estimate`` output (:data:`ESTIMATE_LAYOUT`): ``estimate`` (the parts, a
    list) with ``estimate_held`` 0, or, when it is None, the last finite parts
    ``held`` with ``estimate_held`` 1."""
    if estimate is None:
        return held + [1.0]
    return estimate + [0.0]


def _part_slices() -> dict:
    """name -> slice of the part in the estimate vector (ESTIMATE_PARTS in order)."""
    out, k = {}, 0
    for name, n in ESTIMATE_PARTS.items():
        out[name] = slice(k, k + n)
        k += n
    return out


_N = sum(ESTIMATE_PARTS.values())
#: Layout of the ``estimate`` output: the parts, then ``estimate_held``.
ESTIMATE_LAYOUT = {**ESTIMATE_PARTS, "estimate_held": 1}
ESTIMATE_SIZE = _N + 1
