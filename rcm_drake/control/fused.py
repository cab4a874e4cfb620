"""The controller's blocks in one LeafSystem: the same arithmetic, fewer Python
callbacks and Drake calls per control tick.

:class:`FusedBlocks` holds the estimator, the case selector, the optional force
low-pass and safety supervisor and the IK (each a LeafSystem tested alone) and runs
their per-tick functions (``estimate_values``, ``selection_values``, the low-pass's
recursion, ``supervise``, ``step``) on its own ports and state: per tick one
periodic update and two packed outputs instead of about nine callbacks, and one
system whose discrete update invalidates the diagram's caches instead of five. The
RCM law stays a System of its own between the two outputs (any law of the law
interface, a user's included). Inputs, outputs and numbers are those of the block
diagram (``tests/test_fused.py`` runs both).
"""

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from pydrake.systems.framework import BasicVector, DiscreteStateIndex, LeafSystem

from rcm_drake.control.estimator import ESTIMATE_LAYOUT, ESTIMATE_PARTS, held_estimate
from rcm_drake.control.ik import store_ik_step
from rcm_drake.control.selector import SELECTION_LAYOUT, SELECTION_STORED
from rcm_drake.control.supervisor import SUPERVISION_LAYOUT, SupervisorState, next_state
from rcm_drake.core.checks import boolean
from rcm_drake.core.per_step import declare_plant_context, layout_slice, plant_context, sample_index
from rcm_drake.core.tick_timing import controller_callback

__all__ = ["AssemblyConfig", "validate_assembly_config", "FusedBlocks", "FRONT_LAYOUT", "BACK_LAYOUT"]


@dataclass
class AssemblyConfig:
    """How the controller's blocks are put together (scenario key ``controller_assembly``).

    fused: true (the default), the estimator, selector, low-pass, supervisor and IK
        run in one system (:class:`FusedBlocks`), the law beside it; false, each
        block is a system of the controller diagram with its own ports and state
        (to inspect a block inside a run). The same numbers either way.
    """

    fused: bool = True


def validate_assembly_config(config: AssemblyConfig, where: str = "controller_assembly") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    boolean(f"{where}.fused", config.fused)

_ZERO3 = [0.0, 0.0, 0.0]
_N_EST = sum(ESTIMATE_PARTS.values())

#: The ``front`` output, what the law reads (computed from the plant's signals and the
#: state): the estimate (:data:`ESTIMATE_LAYOUT`), the selection (``selection.`` +
#: :data:`SELECTION_LAYOUT`), the filtered RCM force ``f_rcm_hat_W`` and the IK's
#: forward kinematics at its command ``x_ins_W``, ``x_rcm_W``.
FRONT_LAYOUT = {**ESTIMATE_LAYOUT, **{f"selection.{k}": n for k, n in SELECTION_LAYOUT.items()},
                "f_rcm_hat_W": 3, "x_ins_W": 3, "x_rcm_W": 3}
#: The ``back`` output, the supervisor's (with one): :data:`SUPERVISION_LAYOUT`.
BACK_LAYOUT = dict(SUPERVISION_LAYOUT)

_SEL = sum(ESTIMATE_LAYOUT.values())  # where the selection starts in ``front``
_F = _SEL + sum(SELECTION_LAYOUT.values())  # f_rcm_hat_W
_D_INS = layout_slice(FRONT_LAYOUT, "d_ins_W")  # the estimate's shaft, what the law reads


class FusedBlocks(LeafSystem):
    """The estimator, selector, [low-pass,] [supervisor,] IK of ``blocks`` (the dict
    of :func:`rcm_drake.sim.controller.make_blocks`, law excluded) as one system.

    Inputs: ``ft_wrench_S`` (6), ``robot_state`` (2n), ``robot_acceleration`` (n),
    ``x_ins_desired_W``, ``v_ins_desired_W`` (3; the tip's path), ``v_rcm_cmd_W`` (3,
    the law's output) and, with a supervisor, ``sensor_status`` (3, optional).
    Outputs: ``front`` (:data:`FRONT_LAYOUT`; direct feedthrough of the plant's
    signals, not of ``v_rcm_cmd_W``), ``back`` (:data:`BACK_LAYOUT`, with a
    supervisor: feedthrough of ``v_rcm_cmd_W``), and the IK's state outputs
    ``robot_desired_state``, ``eta``, ``sigma_min``, ``held``. Each part means what
    the block's port of that name means (frames, signs: the blocks' docstrings).

    State (named groups, ``state_groups``): ``estimate`` (the estimator's last finite
    parts), ``selection`` (the selector's stored vote, switch_since, tip-force
    decision and CUSUMs), ``filter`` (the low-pass's last output), ``supervisor``
    (:class:`SupervisorState`, flattened), and the IK's ``command_state``,
    ``eta_state``, ``etadot_state``, ``sigma_min_state``, ``held_state``; initially
    each block's own initial state. One periodic update at the control period
    advances them all from the outputs at the sample, as the blocks' updates do.
    """

    def __init__(self, blocks: dict):
        super().__init__()
        self._est = est = blocks["estimator"]
        self._sel = sel = blocks["selector"]
        self._ik = ik = blocks["ik"]
        self._sup = sup = blocks.get("supervisor")
        lowpass = blocks.get("filter")
        self.period = period = ik.period
        for key, block in blocks.items():
            if getattr(block, "period", period) != period:
                raise ValueError(f"blocks[{key!r}].period = {block.period}: all blocks need the IK's {period}")
        self._alpha = None if lowpass is None or lowpass.passthrough else lowpass.alpha
        self._alpha_case2 = None if self._alpha is None else lowpass.alpha_case2  # the gain in case 2
        self._test = sel._test
        n = ik._n

        self.ft_wrench_input = self.DeclareVectorInputPort("ft_wrench_S", 6)
        self.robot_state_input = self.DeclareVectorInputPort("robot_state", est.robot_state_input.size())
        self.robot_acceleration_input = self.DeclareVectorInputPort(
            "robot_acceleration", est.robot_acceleration_input.size())
        self.x_ins_desired_input = self.DeclareVectorInputPort("x_ins_desired_W", 3)
        self.v_ins_desired_input = self.DeclareVectorInputPort("v_ins_desired_W", 3)
        self.v_rcm_cmd_input = self.DeclareVectorInputPort("v_rcm_cmd_W", 3)
        self.sensor_status_input = self.DeclareVectorInputPort("sensor_status", 3) if sup else None

        # Named state, each block's initial values.
        est_initial = est.CreateDefaultContext()
        estimate0 = np.concatenate([est_initial.get_discrete_state(est.held_state[name]).value()
                                    for name in ESTIMATE_PARTS])
        selection0 = sel.stored_state(sel.CreateDefaultContext())
        ik_context = ik.CreateDefaultContext()
        groups = dict(
            estimate=estimate0, selection=np.array(selection0),
            command_state=ik_context.get_discrete_state(ik.command_state).value(),
            eta_state=ik_context.get_discrete_state(ik.eta_state).value(),
            etadot_state=ik_context.get_discrete_state(ik.etadot_state).value(),
            sigma_min_state=ik_context.get_discrete_state(ik.sigma_min_state).value(),
            held_state=ik_context.get_discrete_state(ik.held_state).value())
        if self._alpha is not None:
            groups["filter"] = np.array(lowpass.initial, dtype=float)
        if sup:
            state = sup.get_state(sup.CreateDefaultContext())
            groups["supervisor"] = np.array(list(state[:4]) + list(state.last_command_W))
        #: name -> discrete state group index
        self.state_groups = {name: int(self.DeclareDiscreteState(BasicVector(np.asarray(value, float))))
                             for name, value in groups.items()}
        g = self.state_groups
        #: the IK's state groups here, by the IK's attribute names (ik.store_ik_step)
        self.ik_groups = SimpleNamespace(**{k: g[k] for k in (
            "command_state", "eta_state", "etadot_state", "sigma_min_state", "held_state")})
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, controller_callback(self._update))

        # Scratch plant contexts: the estimator's (posed at the measured state) and the
        # IK's (at its command), one per context of this system.
        self._est_pc = declare_plant_context(self, est._plant, "estimator_plant_context")
        self._ik_pc = declare_plant_context(self, ik._plant, "ik_plant_context")

        plant_inputs = {self.ft_wrench_input.ticket(), self.robot_state_input.ticket(),
                        self.robot_acceleration_input.ticket(), self.xd_ticket(), self.time_ticket()}
        self.front_output = self.DeclareVectorOutputPort(
            "front", sum(FRONT_LAYOUT.values()), controller_callback(self._calc_front),
            prerequisites_of_calc=plant_inputs)
        self.back_output = None
        if sup:
            self.back_output = self.DeclareVectorOutputPort(
                "back", sum(BACK_LAYOUT.values()), controller_callback(self._calc_back),
                prerequisites_of_calc={self.front_output.cache_entry().ticket(), self.v_rcm_cmd_input.ticket(),
                                       self.sensor_status_input.ticket(), self.xd_ticket(),
                                       self.time_ticket()})
        for name in ("command_state", "eta_state", "sigma_min_state", "held_state"):
            port = "robot_desired_state" if name == "command_state" else name[:-len("_state")]
            setattr(self, f"{port}_output", self.DeclareStateOutputPort(port, DiscreteStateIndex(g[name])))
        self._n = n

    # -- the blocks' arithmetic ------------------------------------------------
    def _calc_front(self, context, output):
        xd = context.get_discrete_state()
        g = self.state_groups
        eta = xd.get_value(g["eta_state"])[0]
        estimate = self._est.estimate_values(
            plant_context(self._est_pc, context), self.ft_wrench_input.Eval(context).tolist(),
            self.robot_state_input.Eval(context), self.robot_acceleration_input.Eval(context), eta)
        front = held_estimate(estimate, None if estimate is not None else xd.get_value(g["estimate"]).tolist())
        selection = self._sel.selection_values(
            tuple(xd.get_value(g["selection"]).tolist()), sample_index(context.get_time(), self.period),
            self._test, front[10], front[9], eta, front[0:3], front[3:6], front[6:9])
        front += selection
        u = selection[0:3]
        if self._alpha is None:
            front += u
        else:  # the low-pass, as Drake's LinearSystem (or CaseLowPass) computes y = C x + D u
            a = self._alpha_case2 if selection[3] == 2.0 else self._alpha
            b = 1.0 - a
            x0, x1, x2 = xd.get_value(g["filter"]).tolist()
            front += (b * x0 + a * u[0], b * x1 + a * u[1], b * x2 + a * u[2])
        ik = self._ik
        pc = plant_context(self._ik_pc, context)
        ik._plant.SetPositions(pc, ik._robot, xd.get_value(g["command_state"])[:self._n])
        front += ik.fk_values(pc, eta)
        output.SetFromVector(front)

    def _supervision(self, context, front):
        """The supervisor's rule at this sample: (v_safe, hold, status)."""
        v_safe, hold, status, _ = self._sup.supervise(
            float(sample_index(context.get_time(), self.period)), self._supervisor_state(context),
            self.v_rcm_cmd_input.Eval(context).tolist(), front[_F:_F + 3], front[6:9],
            self._sensor_status(context), front[_N_EST], front[_D_INS])
        return v_safe, hold, status

    def _calc_back(self, context, output):
        v_safe, hold, status = self._supervision(context, self.front_output.Eval(context).tolist())
        output.SetFromVector(v_safe + [hold] + status)

    def _supervisor_state(self, context) -> SupervisorState:
        s = context.get_discrete_state(self.state_groups["supervisor"]).value().tolist()
        return SupervisorState(s[0], s[1], s[2], s[3], tuple(s[4:7]))

    def _sensor_status(self, context):
        port = self.sensor_status_input
        return port.Eval(context).tolist() if port.HasValue(context) else _ZERO3

    # -- the update --------------------------------------------------------------
    def _update(self, context, discrete_state):
        g = self.state_groups
        front = self.front_output.Eval(context).tolist()
        if front[_N_EST] == 0.0:  # else the last finite estimate is kept
            discrete_state.set_value(g["estimate"], front[:_N_EST])
        selection = front[_SEL:_F]
        discrete_state.set_value(g["selection"], [selection[i] for i in SELECTION_STORED])
        if self._alpha is not None:  # the low-pass's state is its output
            discrete_state.set_value(g["filter"], front[_F:_F + 3])
        if self._sup is not None:
            back = self.back_output.Eval(context).tolist()
            v_cmd, hold = back[:3], back[3] >= 0.5 or back[3] != back[3]  # NaN holds too
            k = float(sample_index(context.get_time(), self.period))
            state = self._supervisor_state(context)
            nxt = next_state(k, state.stale_since, state.last_fault, self._sensor_status(context)[0] > 0.5,
                             back[4:], back[3], back[:3])
            discrete_state.set_value(g["supervisor"], list(nxt[:4]) + list(nxt.last_command_W))
        else:
            v_cmd, hold = self.v_rcm_cmd_input.Eval(context).tolist(), False
        ik = self._ik
        xd = context.get_discrete_state()
        q = xd.get_value(g["command_state"])[:self._n].tolist()
        eta = xd.get_value(g["eta_state"])[0]
        if hold:
            result = ik.step(None, q, eta, True, None, None, None)
        else:
            # The front evaluated above posed the IK's plant context at this command (a
            # valid front was computed at this state, and nothing poses it elsewhere).
            result = ik.step(plant_context(self._ik_pc, context), q, eta, False, self.x_ins_desired_input.Eval(context).tolist(),
                             self.v_ins_desired_input.Eval(context).tolist()
                             if self.v_ins_desired_input.HasValue(context) else _ZERO3, v_cmd,
                             front[_D_INS])
        store_ik_step(self.ik_groups, discrete_state, result)
