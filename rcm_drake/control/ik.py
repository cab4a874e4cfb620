"""Augmented-Jacobian inverse kinematics with the RCM constraint (paper, sections
"Kinematic Constraints", "Redundancy Resolution" and "Integrating Admittance Control",
eqs. (1)-(16)).

``AugmentedJacobianIK`` is a kinematic IK integrator: every control period it solves
eq. (16) for ``[qdot; etadot]`` at the integrated command ``q_cmd`` (not at the
measured robot state) and integrates ``q_cmd`` and ``eta`` forward.
"""

import math
from dataclasses import dataclass
from operator import mul

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, DiscreteStateIndex, LeafSystem, ValueProducer

from rcm_drake.control import equations as rm
from rcm_drake.control.gains import GainsConfig, validate_ik_gains
from rcm_drake.core.checks import bad, boolean, is_finite, nonneg, positive, sample_period
from rcm_drake.core.per_step import all_finite, declare_plant_context, plant_context
from rcm_drake.core.tick_timing import controller_callback
from rcm_drake.plant import names
from rcm_drake.plant.station import InstrumentConfig

__all__ = ["IKConfig", "validate_ik_config", "AugmentedJacobianIK", "store_ik_step"]

_ZERO3 = [0.0, 0.0, 0.0]
#: Task velocities above this (m/s) are treated like non-finite input (they could
#: only overflow in the solve): the command holds.
_ABSURD = 1e100


@dataclass
class IKConfig:
    """Settings of :class:`AugmentedJacobianIK` (scenario key ``ik``); its gains are
    the controller's :class:`~rcm_drake.control.gains.GainsConfig` (``K_ins``,
    ``null_space_gain``).

    eta_min, eta_max: the range eta is clamped to, ``0 < eta_min < eta0 < eta_max < 1``.
    damping_threshold (> 0), max_damping (>= 0): damped least squares
        (equations.redundancy_resolution).
    joint_limit_margin: q_cmd is clamped to ``[lower + margin, upper - margin]``
        (rad, >= 0).
    velocity_limit_scale: ``|qdot_i| <= scale * velocity_limit_i`` (> 0; uniform
        scaling of the whole velocity).
    hold_rcm_along_shaft: keep the RCM point from walking along the shaft (not in the
        paper; docs/lcm.md, "The RCM along the shaft"): the law's RCM velocity, computed
        on the measured shaft (input ``d_ins_law_W``), is re-expressed on the IK's own
        shaft before solving (equations.rcm_velocity_on_shaft), and each step's
        second-order error along the shaft (the tip's forward kinematics at the new
        command against its first-order prediction) is taken off eta. False: the
        paper's IK as written; eta then walks along the shaft over long runs.
    """

    eta_min: float = 0.05
    eta_max: float = 0.6
    damping_threshold: float = 0.02
    max_damping: float = 0.05
    joint_limit_margin: float = 0.02
    velocity_limit_scale: float = 1.0
    hold_rcm_along_shaft: bool = True


def validate_ik_config(config: IKConfig, where: str = "ik") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    lo, hi = config.eta_min, config.eta_max
    if not (is_finite(lo) and is_finite(hi) and 0 < lo < hi < 1):
        bad(f"{where}.eta_min / {where}.eta_max", [lo, hi], "0 < eta_min < eta_max < 1")
    positive(f"{where}.damping_threshold", config.damping_threshold)
    nonneg(f"{where}.max_damping", config.max_damping)
    nonneg(f"{where}.joint_limit_margin", config.joint_limit_margin)
    positive(f"{where}.velocity_limit_scale", config.velocity_limit_scale)
    boolean(f"{where}.hold_rcm_along_shaft", config.hold_rcm_along_shaft)


class AugmentedJacobianIK(LeafSystem):
    """Kinematic IK with the augmented Jacobian and the adaptive RCM (eq. 16).

    Construction: ``AugmentedJacobianIK(plant, robot_model_instance, q0, config=None,
    gains=None, eta0=0.25, period=1e-3)``: an :class:`IKConfig`, the controller's
    :class:`~rcm_drake.control.gains.GainsConfig` (K_ins, null_space_gain), the
    instrument's nominal eta0 (InstrumentConfig.eta0) and the update period (s);
    ``plant`` is a finalized control plant containing the robot, the ``ft_idm`` tool
    and the ``instrument`` shaft (frames ``ee``, ``ins``), docs/conventions.md;
    ``robot_model_instance`` a name (e.g. ``"iiwa14"``) or ModelInstanceIndex;
    ``q0`` the robot's initial joint positions. Each context of the block holds a
    plant context of its own (a scratch cache entry), posed at the command q_cmd.

    Inputs (world frame):
      ``x_ins_desired_W`` (3, m): desired tip (wrist centre) position;
      ``v_ins_desired_W`` (3, m/s): tip velocity feedforward; zero when neither
        connected nor fixed;
      ``v_rcm_cmd_W`` (3, m/s): RCM velocity command (admittance law, or the fixed-RCM
        law);
      ``hold`` (1, optional): a value >= 0.5 (or NaN) holds the command still, as
        on bad input (the safety supervisor's order); unconnected means 0;
      ``d_ins_law_W`` (3, m, optional): the shaft x_ins - x_ee the RCM command was
        computed on (the estimator's, measured); with ``hold_rcm_along_shaft`` the
        command is re-expressed on the IK's own shaft; unconnected: used as given.
    State (discrete, updated every ``period``), one group per meaning:
      ``command_state`` ``[q_cmd; qdot_cmd]`` (2n: the robot command, initially
      ``[q0; 0]``), ``eta_state`` (1, initially eta0), ``etadot_state`` (1, 0),
      ``sigma_min_state`` (1: smallest singular value of J_total at the last update,
      initially at (q0, eta0)) and ``held_state`` (1: 1.0 when the last update held
      the command, initially 0).
    Update: at ``q = q_cmd`` (the integrated command, as in a kinematic IK
    integrator, not the measured state): the translational Jacobians (world, kV
    columns of the robot) of the shaft points x_ins and x_rcm, which for the rigid
    shaft are ``Jv_ins`` and ``Jv_ee + eta (Jv_ins - Jv_ee)``, so J_rcm (eq. 4) and
    J_total (eq. 9); ``xdot_cmd = [K_ins (x_ins_des - x_ins) + v_ins_des;
    v_rcm_cmd]``; eq. (16) with damped least squares and the null-space descent
    vector ``w = -gain (eta - eta0) e_{n+1}``. Then: uniform scaling of
    ``[qdot; etadot]`` so that ``|qdot_i| <= velocity_limit_scale * limit_i``; Euler
    step; ``q`` clamped to the joint limits minus ``joint_limit_margin`` (that
    joint's velocity set to zero when clamped); ``eta`` clamped to
    ``[eta_min, eta_max]`` (likewise). Non-finite inputs, a task velocity above
    1e100 m/s, or a non-finite solution hold the command (zero velocity) for that
    step, and say so in ``held``.
    Outputs (all computed from the state only, so they break algebraic loops):
      ``robot_desired_state`` (2n: ``[q_cmd; qdot_cmd]``), ``eta`` (1),
      ``sigma_min`` (1), ``held`` (1): the state groups as they are;
      ``x_rcm_W`` (3), ``x_ins_W`` (3): forward kinematics at q_cmd, eta.

    Note: with a rigid shaft and the full 3-row RCM task, ``e_{n+1}`` lies in the row
    space of J_total, so eta is determined by the task (it follows the insertion
    depth) and the null-space vector on eta only acts through the damping near
    singularities (see equations.null_space_vector).
    """

    def __init__(self, plant: MultibodyPlant, robot_model_instance, q0,
                 config: IKConfig | None = None, gains: GainsConfig | None = None,
                 eta0: float = InstrumentConfig.eta0, period: float = 1e-3):
        super().__init__()
        self.config = p = config if config is not None else IKConfig()
        self.gains = gains if gains is not None else GainsConfig()
        validate_ik_config(p, "IKConfig")
        validate_ik_gains(self.gains, "GainsConfig")
        if not (is_finite(eta0) and p.eta_min < eta0 < p.eta_max):
            bad("eta0", eta0, f"a number in (eta_min, eta_max) = ({p.eta_min}, {p.eta_max})")
        self.eta0 = float(eta0)
        self.period = sample_period("period", period)
        self._plant = plant
        self._robot = (
            plant.GetModelInstanceByName(robot_model_instance)
            if isinstance(robot_model_instance, str)
            else robot_model_instance
        )
        n = plant.num_positions(self._robot)
        if plant.num_velocities(self._robot) != n:
            raise ValueError("robot_model_instance: the IK needs nq == nv (revolute/prismatic joints)")
        self._n = n
        q0 = np.asarray(q0, dtype=float).reshape(-1)
        if q0.shape != (n,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"q0 must be {n} finite numbers, got {q0!r}")
        nv = plant.num_velocities()
        cols = np.round(plant.GetVelocitiesFromArray(self._robot, np.arange(nv, dtype=float))).astype(int)
        contiguous = np.array_equal(cols, np.arange(cols[0], cols[0] + n))
        self._cols = slice(int(cols[0]), int(cols[0]) + n) if contiguous else cols
        self._world = plant.world_frame()
        instrument = plant.GetModelInstanceByName(names.INSTRUMENT)
        self._ee = plant.GetFrameByName(names.EE, instrument)
        ins = plant.GetFrameByName(names.INS, instrument)
        default_context = plant.CreateDefaultContext()  # for the constants only
        self._p_EeIns = plant.CalcRelativeTransform(default_context, self._ee, ins).translation().copy()

        self._lower = plant.GetPositionsFromArray(self._robot, plant.GetPositionLowerLimits()) + p.joint_limit_margin
        self._upper = plant.GetPositionsFromArray(self._robot, plant.GetPositionUpperLimits()) - p.joint_limit_margin
        narrow = self._lower > self._upper  # joint range narrower than two margins
        mid = 0.5 * (self._lower + self._upper)
        self._lower[narrow] = mid[narrow]
        self._upper[narrow] = mid[narrow]
        vlim = plant.GetVelocitiesFromArray(self._robot, plant.GetVelocityUpperLimits())
        vlim = np.minimum(vlim, -plant.GetVelocitiesFromArray(self._robot, plant.GetVelocityLowerLimits()))
        if np.any(~(vlim > 0)):
            raise ValueError(f"robot velocity limits must be > 0, got {vlim!r}")
        self._inv_vmax = 1.0 / (p.velocity_limit_scale * vlim)  # 0 where unlimited

        self._K_ins = np.asarray(self.gains.K_ins, dtype=float).copy()
        self._K_list = self._K_ins.tolist()
        self._dt = self.period
        self._inv_vmax_list = self._inv_vmax.tolist()
        self._limits = list(zip(self._lower.tolist(), self._upper.tolist()))
        self._P_ee = np.column_stack([np.zeros(3), self._p_EeIns])  # ee origin, ins, in ee
        self._p_EeIns_t = tuple(self._p_EeIns.tolist())
        self._eta_min, self._eta_max = float(p.eta_min), float(p.eta_max)
        self._zero_rates = [0.0] * n

        self.x_ins_desired_input = self.DeclareVectorInputPort("x_ins_desired_W", 3)
        self.v_ins_desired_input = self.DeclareVectorInputPort("v_ins_desired_W", 3)
        self.v_rcm_cmd_input = self.DeclareVectorInputPort("v_rcm_cmd_W", 3)
        # Optional: >= 0.5 holds the robot still (the safety supervisor's order).
        self.hold_input = self.DeclareVectorInputPort("hold", 1)
        # Optional: the shaft the law's v_rcm_cmd_W refers to (x_ins - x_ee, measured).
        self.d_ins_law_input = self.DeclareVectorInputPort("d_ins_law_W", 3)

        # Named state.
        plant.SetPositions(default_context, self._robot, q0)
        p_WEe, p_WIns = self._fk(default_context)
        J, _ = self._jacobian(default_context, self.eta0, p_WEe, p_WIns)
        sigma_min0 = math.sqrt(max(np.linalg.eigvalsh(J @ J.T)[0], 0.0))
        #: [q_cmd; qdot_cmd] (2n), the robot command.
        self.command_state = int(self.DeclareDiscreteState(BasicVector(np.concatenate([q0, np.zeros(n)]))))
        self.eta_state = int(self.DeclareDiscreteState(BasicVector([self.eta0])))
        self.etadot_state = int(self.DeclareDiscreteState(BasicVector([0.0])))
        self.sigma_min_state = int(self.DeclareDiscreteState(BasicVector([sigma_min0])))
        #: 1.0 when the last update held the command (hold order or numeric trouble).
        self.held_state = int(self.DeclareDiscreteState(BasicVector([0.0])))
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, controller_callback(self._update))

        # Scratch: a plant context per context of this block, posed at q_cmd by the
        # update and by the outputs' forward kinematics.
        self._plant_context = declare_plant_context(self, plant, "plant_context")
        self._fk_cache = self.DeclareCacheEntry(
            "ik_forward_kinematics",
            ValueProducer(allocate=AbstractValue.Make(np.zeros(6)).Clone, calc=controller_callback(self._calc_fk)),
            {self.discrete_state_ticket(DiscreteStateIndex(self.command_state)),
             self.discrete_state_ticket(DiscreteStateIndex(self.eta_state))},
        )
        self.robot_desired_state_output = self.DeclareStateOutputPort("robot_desired_state", DiscreteStateIndex(self.command_state))
        self.eta_output = self.DeclareStateOutputPort("eta", DiscreteStateIndex(self.eta_state))
        self.x_rcm_output = self.DeclareVectorOutputPort(
            "x_rcm_W", 3, controller_callback(self._calc_x_rcm), prerequisites_of_calc={self._fk_cache.ticket()}
        )
        self.x_ins_output = self.DeclareVectorOutputPort(
            "x_ins_W", 3, controller_callback(self._calc_x_ins), prerequisites_of_calc={self._fk_cache.ticket()}
        )
        self.sigma_min_output = self.DeclareStateOutputPort("sigma_min", DiscreteStateIndex(self.sigma_min_state))
        self.held_output = self.DeclareStateOutputPort("held", DiscreteStateIndex(self.held_state))

    # -- kinematics on a plant context posed at q ---------------------------
    # Small-vector arithmetic is done on Python floats (faster than numpy at this
    # size).
    def _fk(self, plant_context):
        """(p_WEe, p_WIns) at the context's q, as tuples of floats."""
        (e0, i0), (e1, i1), (e2, i2) = self._plant.CalcPointsPositions(
            plant_context, self._ee, self._P_ee, self._world
        ).tolist()
        return (e0, e1, e2), (i0, i1, i2)

    def _jacobian(self, plant_context, eta, p_WEe, p_WIns):
        """(J_total 6x(n+1), d_ins_W) at the context's q, eqs. (4) and (9): for the
        rigid shaft, ``Jv_ee + eta (Jv_ins - Jv_ee)`` (eq. 4) is the translational
        Jacobian of the shaft's material point at x_rcm, so one Drake call gives the
        first n columns of both row blocks, ``[Jv_ins; Jv_rcm]``; the last column is
        ``[0; d_ins]``."""
        px, py, pz = self._p_EeIns_t
        p_EeInsRcm = np.array(((px, px * eta), (py, py * eta), (pz, pz * eta)))  # ins, rcm in ee
        Jt = self._plant.CalcJacobianTranslationalVelocity(
            plant_context, JacobianWrtVariable.kV, self._ee, p_EeInsRcm, self._world, self._world)
        d = (p_WIns[0] - p_WEe[0], p_WIns[1] - p_WEe[1], p_WIns[2] - p_WEe[2])
        J = np.concatenate((Jt[:, self._cols], np.array(((0.0,), (0.0,), (0.0,), d[0:1], d[1:2], d[2:3]))), axis=1)
        return J, d

    def _task(self, p_WIns, p_WIns_desired, v_WIns_desired, v_WRcm_cmd):
        """xdot_cmd (list of 6 floats), eq. (new_command)."""
        K0, K1, K2 = self._K_list
        return [
            K0 * (p_WIns_desired[0] - p_WIns[0]) + v_WIns_desired[0],
            K1 * (p_WIns_desired[1] - p_WIns[1]) + v_WIns_desired[1],
            K2 * (p_WIns_desired[2] - p_WIns[2]) + v_WIns_desired[2],
            v_WRcm_cmd[0],
            v_WRcm_cmd[1],
            v_WRcm_cmd[2],
        ]

    def _solve_floats(self, plant_context, eta, p_WIns_desired, v_WIns_desired, v_WRcm_cmd, d_law=None):
        """eq. (16) on lists of floats at the context's q: ``([qdot; etadot] list,
        sigma_min, J, xdot, p_WIns)`` (p_WIns: the tip at q), the solution None when the
        task velocity is non-finite or absurd. ``d_law``: the shaft v_WRcm_cmd refers to (see
        IKConfig.hold_rcm_along_shaft), or None."""
        p_WEe, p_WIns = self._fk(plant_context)
        J, d = self._jacobian(plant_context, eta, p_WEe, p_WIns)
        if d_law is not None and self.config.hold_rcm_along_shaft:
            v_WRcm_cmd = rm.rcm_velocity_on_shaft(tuple(v_WRcm_cmd), tuple(d_law), d)
        xdot = self._task(p_WIns, p_WIns_desired, v_WIns_desired, v_WRcm_cmd)
        if not (all_finite(xdot) and max(map(abs, xdot)) < _ABSURD):  # overflow risk
            return None, math.nan, J, xdot, p_WIns
        p = self.config
        # w = -gain (eta - eta0) e_{n+1} (equations.null_space_vector): only its
        # last entry is non-zero, which redundancy_resolution_eta exploits.
        w_eta = -float(self.gains.null_space_gain) * (float(eta) - self.eta0)
        sol, smin = rm.redundancy_resolution_eta(J, xdot, w_eta, p.damping_threshold, p.max_damping)
        return sol, smin, J, xdot, p_WIns

    def solve(self, q, eta, x_ins_des, v_ins_des, v_rcm_cmd, d_law=None):
        """One IK step's velocity ``([qdot; etadot], sigma_min, J_total, xdot_cmd)`` at
        (q, eta), before velocity scaling and limits (eq. 16). For inspection and
        tests (on a plant context of its own); the update computes the same."""
        plant_context = self._plant.CreateDefaultContext()
        self._plant.SetPositions(plant_context, self._robot, np.asarray(q, dtype=float))
        tl = lambda v: np.asarray(v, dtype=float).tolist()  # noqa: E731
        sol, smin, J, xdot, _ = self._solve_floats(plant_context, float(eta), tl(x_ins_des), tl(v_ins_des),
                                                tl(v_rcm_cmd), None if d_law is None else tl(d_law))
        sol = np.full(self._n + 1, math.nan) if sol is None else np.array(sol)
        return sol, smin, J, np.array(xdot)

    # -- callbacks ----------------------------------------------------------
    def _plant_context_at_q_cmd(self, context):
        pc = plant_context(self._plant_context, context)
        self._plant.SetPositions(pc, self._robot, context.get_discrete_state(self.command_state).value()[: self._n])
        return pc

    def step(self, pc, q, eta, hold: bool, p_WIns_desired, v_WIns_desired, v_WRcm_cmd, d_law=None):
        """One update from the command ``q`` (list of n floats), ``eta`` and the inputs
        (lists of floats; the task inputs are not read while ``hold``; ``d_law`` the
        shaft the RCM velocity refers to, or None), with ``pc`` a plant context of the
        block's plant posed at ``q``. Returns ``(command [q; qdot] (list of 2n), eta,
        etadot, sigma_min, held)``; sigma_min is None when held (the stored one is
        kept)."""
        n = self._n
        sol = None
        if not hold:
            if all_finite(p_WIns_desired) and all_finite(v_WRcm_cmd) and all_finite(v_WIns_desired):
                sol, smin, J, _, p_WIns = self._solve_floats(pc, eta, p_WIns_desired, v_WIns_desired,
                                                             v_WRcm_cmd, d_law)
                if sol is not None and not all_finite(sol):
                    sol = None  # e.g. an overflow in the solve
        if sol is None:  # hold the command: same q and eta, zero velocity; say so
            return q + self._zero_rates, eta, 0.0, None, 1.0
        # Joint velocity limits: uniform scaling keeps the task direction.
        ratio = max(map(mul, map(abs, sol[:n]), self._inv_vmax_list))
        if ratio > 1.0:
            sol = [v / ratio for v in sol]
        dt = self._dt
        qdot = sol[:n]
        q_next = [qi + dt * vi for qi, vi in zip(q, qdot)]
        for i, (lo, hi) in enumerate(self._limits):
            if q_next[i] < lo:
                q_next[i], qdot[i] = lo, 0.0
            elif q_next[i] > hi:
                q_next[i], qdot[i] = hi, 0.0
        etadot = sol[n]
        eta_next = eta + dt * etadot
        if self.config.hold_rcm_along_shaft:
            # The Euler step's second-order error moves the shaft along itself, and the
            # RCM point (the material point at eta) with it; the tip's position feedback
            # then moves the shaft back and, through eq. (16), eta with it: the RCM point
            # walks along the shaft. Undo it at once: the tip's FK at q_next against its
            # first-order prediction, its part along the shaft taken off eta.
            v_tip = J[:3, :n] @ np.array(qdot)
            d = J[3:, n]  # eq. (9)'s last column: x_ins - x_ee at q
            self._plant.SetPositions(pc, self._robot, q_next)
            _, p_WIns_next = self._fk(pc)
            a = sum((p_WIns_next[k] - p_WIns[k] - dt * v_tip[k]) * d[k] for k in range(3)) / (
                d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            eta_next -= a
            etadot -= a / dt
        if eta_next < self._eta_min:
            eta_next, etadot = self._eta_min, 0.0
        elif eta_next > self._eta_max:
            eta_next, etadot = self._eta_max, 0.0
        return q_next + qdot, eta_next, etadot, smin, 0.0

    def fk_values(self, pc, eta) -> list:
        """``[x_ins_W; x_rcm_W]`` (list of 6) at ``pc``'s q and ``eta``, eq. (1):
        x_rcm = x_ee + eta (x_ins - x_ee)."""
        p_WEe, p_WIns = self._fk(pc)
        return list(p_WIns) + [e + eta * (i - e) for e, i in zip(p_WEe, p_WIns)]

    def _update(self, context, discrete_state):
        q = context.get_discrete_state(self.command_state).value()[:self._n].tolist()
        eta = context.get_discrete_state(self.eta_state).value()[0]
        # The hold order first: while it holds, the task inputs are not needed.
        hold = self.hold_input.HasValue(context) and not (
            self.hold_input.Eval(context)[0] < 0.5)  # NaN holds too
        if hold:
            result = self.step(None, q, eta, True, None, None, None)
        else:
            result = self.step(
                self._plant_context_at_q_cmd(context), q, eta, False,
                self.x_ins_desired_input.Eval(context).tolist(),
                self.v_ins_desired_input.Eval(context).tolist()
                if self.v_ins_desired_input.HasValue(context) else _ZERO3,
                self.v_rcm_cmd_input.Eval(context).tolist(),
                self.d_ins_law_input.Eval(context).tolist() if self.d_ins_law_input.HasValue(context) else None)
        store_ik_step(self, discrete_state, result)

    def _calc_fk(self, context, value):
        eta = context.get_discrete_state(self.eta_state).value()[0]
        value.set_value(np.array(self.fk_values(self._plant_context_at_q_cmd(context), eta)))

    def _calc_x_ins(self, context, output):
        output.SetFromVector(self._fk_cache.Eval(context)[:3])

    def _calc_x_rcm(self, context, output):
        output.SetFromVector(self._fk_cache.Eval(context)[3:])


def store_ik_step(groups, discrete_state, result) -> None:
    """Write an :meth:`AugmentedJacobianIK.step` result into ``discrete_state``, at the
    state groups ``groups.command_state``, ``eta_state``, ``etadot_state``,
    ``sigma_min_state`` and ``held_state`` (the IK's own, or a fused controller's)."""
    command, eta, etadot, smin, held = result
    discrete_state.set_value(groups.command_state, np.array(command))
    discrete_state.get_mutable_value(groups.eta_state)[0] = eta
    discrete_state.get_mutable_value(groups.etadot_state)[0] = etadot
    if smin is not None:
        discrete_state.get_mutable_value(groups.sigma_min_state)[0] = smin
    discrete_state.get_mutable_value(groups.held_state)[0] = held
