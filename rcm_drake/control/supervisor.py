"""Safety supervisor between the RCM law and the IK.

``SafetySupervisor`` caps the commanded RCM speed, freezes the RCM adaptation when
the estimated port or tip force is too large, and asks the IK to hold the robot
still on a sensor fault (non-finite data, a saturated sensor, a dropout that lasts
too long) until the faults have been absent for a while.

``events_from_status`` turns the logged status flags into the ``events`` list of a
run's metrics.json.
"""

import math
from dataclasses import dataclass
from math import isfinite
from typing import NamedTuple

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from rcm_drake.core.checks import boolean, nonneg, positive, sample_period
from rcm_drake.core.per_step import declare_part_ports, sample_index
from rcm_drake.core.tick_timing import controller_callback

__all__ = [
    "SupervisorConfig",
    "validate_supervisor_config",
    "SafetySupervisor",
    "SupervisorState",
    "SUPERVISION_LAYOUT",
    "next_state",
    "STATUS_NAMES",
    "events_from_status",
]

#: Layout of the supervisor's ``status`` output (1.0 = on, 0.0 = off).
STATUS_NAMES = (
    "rcm_speed_capped",  # 0: the output is the command scaled down to max_rcm_speed
    "adaptation_frozen_port_force",  # 1: |f_rcm_hat| > port_force_limit_N, output zero
    "adaptation_frozen_tip_force",  # 2: |f_ins_hat| > tip_force_limit_N, output zero
    "fault_nonfinite",  # 3: a non-finite input, sensor nonfinite flag or estimate_held
    "fault_saturated",  # 4: the sensor reports saturation
    "fault_dropout",  # 5: the sensor reading has been stale for more than max_dropout_s
    "holding",  # 6: the hold output is 1 (same as the ``hold`` port)
)
N_STATUS = len(STATUS_NAMES)


def _unit(d):
    """d / |d| as a tuple, or None when d is zero or non-finite."""
    d0, d1, d2 = d
    n = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return (d0 / n, d1 / n, d2 / n) if n > 0.0 and isfinite(n) else None


@dataclass
class SupervisorConfig:
    """Settings of :class:`SafetySupervisor` (scenario key ``supervisor``).

    enabled: whether the controller puts the supervisor between the RCM law and the
        IK (read by the controller, not by the block).
    max_rcm_speed: cap (m/s, > 0; .inf: no cap) on |v_rcm_cmd|, keeping the direction.
    max_rcm_acceleration: rate limit (m/s^2, > 0; .inf: none) on the safe command
        while it is neither frozen nor held: a velocity step (a release after a hold,
        a sudden force) would otherwise jerk the robot, and the payload's inertia
        would load the sensor. A hold or a freeze still stops at once.
    port_force_limit_N: above this |f_rcm_hat| (N, > 0; .inf: never) the RCM
        adaptation freezes (the safe command is zero); it releases as soon as the
        force is back at or below the limit.
    tip_force_limit_N: the same for |f_ins_hat| (N).
    max_dropout_s: a stale reading (sensor_status[0]) lasting longer than this (s,
        >= 0; .inf: never) is a fault. The stale time counts samples: n stale samples
        in a row are n periods old.
    hold_on_fault: on a fault, output hold = 1 (the IK holds the robot still). False:
        faults are flagged only (non-finite commands still give zero).
    recover_after_s: the hold is released only after the faults have been absent
        this long (s, >= 0; 0: at the first fault-free sample).
    rate_limit_across_shaft: with the shaft known (input ``d_ins_W``), the rate limit
        acts on the command's part across the shaft, against the last command's part
        across the CURRENT shaft, and the part along the shaft passes as the law gave
        it (not in the paper; docs/lcm.md, "The RCM along the shaft"). False: on the
        whole vector in the world frame; the limited command then has a part along
        the shaft that the law did not ask for (the last command was across the
        shaft of its own sample), and the RCM point walks along the shaft.
    """

    enabled: bool = True
    max_rcm_speed: float = 0.05
    max_rcm_acceleration: float = 0.5
    port_force_limit_N: float = 5.0
    tip_force_limit_N: float = 10.0
    max_dropout_s: float = 0.02
    hold_on_fault: bool = True
    recover_after_s: float = 0.1
    rate_limit_across_shaft: bool = True


def validate_supervisor_config(config: SupervisorConfig, where: str = "supervisor") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    boolean(f"{where}.enabled", config.enabled)
    for name in ("max_rcm_speed", "max_rcm_acceleration", "port_force_limit_N",
                 "tip_force_limit_N"):
        positive(f"{where}.{name}", getattr(config, name), allow_inf=True)
    nonneg(f"{where}.max_dropout_s", config.max_dropout_s, allow_inf=True)
    boolean(f"{where}.hold_on_fault", config.hold_on_fault)
    boolean(f"{where}.rate_limit_across_shaft", config.rate_limit_across_shaft)
    nonneg(f"{where}.recover_after_s", config.recover_after_s)


_ZERO3 = [0.0, 0.0, 0.0]


class SupervisorState(NamedTuple):
    """The supervisor's state, one discrete-state group per field (time-stamped with
    sample indices ``k = floor(t / period + 1e-6)``, floats)."""

    stale_since: float  #: k where the current run of stale samples began (-1: not stale)
    last_fault: float  #: k of the last fault
    holding: float  #: 1.0 while the hold is on
    last_command_k: float  #: k of the last safe command (-1: none yet)
    last_command_W: tuple  #: the last safe command (3, m/s, world)


class SafetySupervisor(LeafSystem):
    """Safety layer between the RCM law (``v_rcm_cmd_W``) and the IK.

    Construction: ``SafetySupervisor(config=None, period=1e-3)``: a
    :class:`SupervisorConfig` and the period (s) of the discrete update of its state.

    Inputs (world frame):
      ``v_rcm_cmd_W`` (3, m/s): the command of the admittance law;
      ``f_rcm_hat_W`` (3, N), ``f_ins_hat_W`` (3, N): estimated forces at the RCM and
        at the tip;
      ``sensor_status`` (3, optional: zeros when neither connected nor fixed): the
        ``[stale, saturated, nonfinite]`` flags of ``FtSensorModel``;
      ``estimate_held`` (1, optional: zero when unconnected): the estimator's flag.
      ``d_ins_W`` (3, m, optional): the shaft x_ins - x_ee the command refers to (for
        the rate limit across it, ``rate_limit_across_shaft``); unconnected: the rate
        limit acts on the whole vector.
    Outputs (direct feedthrough from the inputs and the state):
      ``v_rcm_cmd_safe_W`` (3, m/s): the command, scaled to ``max_rcm_speed`` if
        faster (same direction); zero while the adaptation is frozen, while holding,
        or if the command is non-finite. Always finite.
      ``hold`` (1): 1.0 tells the IK to hold the robot still.
      ``status`` (7): flags in the order of STATUS_NAMES:
        ``[rcm_speed_capped, adaptation_frozen_port_force, adaptation_frozen_tip_force,
        fault_nonfinite, fault_saturated, fault_dropout, holding]``.
    Faults: ``fault_nonfinite`` (any input component non-finite, the sensor's
    nonfinite flag or ``estimate_held``), ``fault_saturated`` (the sensor's saturated
    flag), ``fault_dropout`` (more than ``max_dropout_s`` of stale samples in a row).
    A flag input counts as on when > 0.5 (a NaN flag is a non-finite fault).

    State (discrete, updated every ``period`` from t = 0 to what the outputs used),
    the fields of :class:`SupervisorState`, one group each (indices in
    ``state_groups``; read and written whole with ``get_state`` / ``set_state``),
    time-stamped with the sample index ``k = floor(t / period + 1e-6)``: where the
    current stale run began, the last fault, the hold flag, the last command and
    its sample; initially not stale, no recent fault, not holding, a zero command
    at k = -1. With a finite
    ``max_rcm_acceleration`` the safe command moves from the last one by at most
    ``max_rcm_acceleration * period`` per sample (before the speed cap). Being time-stamped,
    the outputs evaluated again after the update at the same sample (e.g. by a plant
    stepping between control ticks) are unchanged. With ``hold_on_fault``, a fault sets the hold at once; it is released
    ``recover_after_s`` after the first fault-free sample (at the sample
    ``ceil(recover_after_s / period)`` periods after it, the faults absent throughout),
    so in a log the "holding off" edge comes ``recover_after_s`` after the fault's
    "off" edge. A dropout is a fault from its ``floor(max_dropout_s / period) + 1``-th
    stale sample in a row.
    """

    def __init__(self, config: SupervisorConfig | None = None, period: float = 1e-3):
        super().__init__()
        self.config = p = config if config is not None else SupervisorConfig()
        validate_supervisor_config(p, "SupervisorConfig")
        self.period = sample_period("period", period)
        self._vmax = float(p.max_rcm_speed)
        self._f_port = float(p.port_force_limit_N)
        self._f_tip = float(p.tip_force_limit_N)
        # Sample counts (exact integers in floats); 1e-9 absorbs the round-off of ratios.
        mx = float(p.max_dropout_s) / self.period
        self._max_stale = math.floor(mx + 1e-9) if isfinite(mx) else math.inf
        # Release when k - k_last_fault >= ceil(recover_after_s / period) + 1, i.e.
        # recover_after_s after the first fault-free sample.
        self._recover = float(math.ceil(float(p.recover_after_s) / self.period - 1e-9)) + 1.0
        self._hold_on_fault = bool(p.hold_on_fault)

        self.v_rcm_cmd_input = self.DeclareVectorInputPort("v_rcm_cmd_W", 3)
        self.f_rcm_hat_input = self.DeclareVectorInputPort("f_rcm_hat_W", 3)
        self.f_ins_hat_input = self.DeclareVectorInputPort("f_ins_hat_W", 3)
        self.sensor_status_input = self.DeclareVectorInputPort("sensor_status", 3)
        self.estimate_held_input = self.DeclareVectorInputPort("estimate_held", 1)

        # Not stale, the last fault long enough ago, not holding.
        self._dv_max = float(p.max_rcm_acceleration) * self.period  # per sample
        self._across_shaft = bool(p.rate_limit_across_shaft)
        # Optional: the shaft x_ins - x_ee the command refers to (for the rate limit).
        self.d_ins_input = self.DeclareVectorInputPort("d_ins_W", 3)
        initial = SupervisorState(stale_since=-1.0, last_fault=-self._recover, holding=0.0,
                                  last_command_k=-1.0, last_command_W=(0.0, 0.0, 0.0))
        #: Named state: field of SupervisorState -> DiscreteStateIndex.
        self.state_groups = SupervisorState(*(
            int(self.DeclareDiscreteState(BasicVector(list(value) if isinstance(value, tuple) else [value])))
            for value in initial))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, controller_callback(self._update))

        # The per-step computation is ONE output, ``supervision`` = [v_rcm_cmd_safe_W
        # (3); hold; status (7)] (one Python callback per step; the controller splits
        # it with a C++ Demultiplexer); the named outputs are slices of it.
        self.supervision_output = self.DeclareVectorOutputPort(
            "supervision", 4 + N_STATUS, controller_callback(self._calc_supervision),
            prerequisites_of_calc={self.all_input_ports_ticket(), self.xd_ticket(), self.time_ticket()})
        parts = declare_part_ports(self, self.supervision_output, SUPERVISION_LAYOUT)
        self.v_rcm_cmd_safe_output = parts["v_rcm_cmd_safe_W"]
        self.hold_output = parts["hold"]
        self.status_output = parts["status"]

    # -- logic ---------------------------------------------------------------
    def supervise(self, k, state, v_WRcm, f_Rcm_W, f_Ins_W, sensor_status=(0.0, 0.0, 0.0), estimate_held=0.0,
                  d_W=None):
        """The rule, a pure function of the sample index k, the stored
        :class:`SupervisorState` and the inputs (sequences of floats: the law's RCM velocity
        command, the estimated forces at the RCM and at the tip, world frame; ``d_W`` the
        shaft x_ins - x_ee the command refers to, or None). Returns
        ``(v_safe (3), hold, status (7), next SupervisorState)`` as lists/floats.

        The state is time-stamped (sample indices, not counters), so evaluating the
        rule again at the same k with the state it produced gives the same result."""
        stale_start, last_fault, held, k_last, (b0, b1, b2) = state
        s0, s1, s2 = sensor_status
        v_ok = isfinite(v_WRcm[0]) and isfinite(v_WRcm[1]) and isfinite(v_WRcm[2])
        fr_ok = isfinite(f_Rcm_W[0]) and isfinite(f_Rcm_W[1]) and isfinite(f_Rcm_W[2])
        fi_ok = isfinite(f_Ins_W[0]) and isfinite(f_Ins_W[1]) and isfinite(f_Ins_W[2])
        nonfinite = not (
            v_ok and fr_ok and fi_ok and isfinite(s0) and isfinite(s1) and isfinite(s2)
            and isfinite(estimate_held)
        ) or s2 > 0.5 or estimate_held > 0.5
        saturated = s1 > 0.5
        stale = s0 > 0.5
        stale_start = _stale_since(k, stale_start, stale)
        dropout = stale and k - stale_start + 1.0 > self._max_stale  # stale samples in a row
        if nonfinite or saturated or dropout:
            hold = 1.0 if self._hold_on_fault else 0.0
        else:
            # k - last_fault: fault-free samples in a row, this one included.
            hold = 1.0 if (held > 0.5 and k - last_fault < self._recover) else 0.0

        frozen_port = 1.0 if fr_ok and math.hypot(f_Rcm_W[0], f_Rcm_W[1], f_Rcm_W[2]) > self._f_port else 0.0
        frozen_tip = 1.0 if fi_ok and math.hypot(f_Ins_W[0], f_Ins_W[1], f_Ins_W[2]) > self._f_tip else 0.0

        capped = 0.0
        if hold or frozen_port or frozen_tip or not v_ok:
            out = _ZERO3
        else:
            v0, v1, v2 = v_WRcm
            if isfinite(self._dv_max):
                # Rate limit from the last command (zero before the first one;
                # time-stamped: no change when evaluated again at the sample
                # that produced it).
                allowed = self._dv_max * max(k - k_last, 0.0)
                m = _unit(d_W) if self._across_shaft and d_W is not None else None
                a = 0.0
                if m is not None:  # across the current shaft; the law's part along it as given
                    a = m[0] * v0 + m[1] * v1 + m[2] * v2
                    v0, v1, v2 = v0 - a * m[0], v1 - a * m[1], v2 - a * m[2]
                    c = m[0] * b0 + m[1] * b1 + m[2] * b2
                    b0, b1, b2 = b0 - c * m[0], b1 - c * m[1], b2 - c * m[2]
                d0, d1, d2 = v0 - b0, v1 - b1, v2 - b2
                dn = math.hypot(d0, d1, d2)
                if dn > allowed:
                    r = allowed / dn
                    v0, v1, v2 = b0 + r * d0, b1 + r * d1, b2 + r * d2
                if m is not None:
                    v0, v1, v2 = v0 + a * m[0], v1 + a * m[1], v2 + a * m[2]
            out = [v0, v1, v2]
            if math.hypot(v0, v1, v2) > self._vmax:
                # Scale by the largest component first: no overflow for huge commands.
                m = max(abs(v0), abs(v1), abs(v2))
                v0, v1, v2 = v0 / m, v1 / m, v2 / m
                scale = self._vmax / math.hypot(v0, v1, v2)
                out = [v0 * scale, v1 * scale, v2 * scale]
                capped = 1.0
        status = [capped, frozen_port, frozen_tip, 1.0 if nonfinite else 0.0,
                  1.0 if saturated else 0.0, 1.0 if dropout else 0.0, hold]
        return out, hold, status, next_state(k, state.stale_since, state.last_fault, stale, status, hold, out)

    # -- state ---------------------------------------------------------------
    def get_state(self, context) -> SupervisorState:
        """The stored state of ``context``."""
        g = self.state_groups
        return SupervisorState(*(context.get_discrete_state(i).value()[0] for i in g[:4]),
                               tuple(context.get_discrete_state(g.last_command_W).value().tolist()))

    def set_state(self, context, state: SupervisorState) -> None:
        """Store ``state`` in ``context``."""
        for group, value in zip(self.state_groups, state):
            context.SetDiscreteState(group, list(value) if isinstance(value, tuple) else [value])

    # -- callbacks -----------------------------------------------------------
    def _sensor_status(self, context):
        port = self.sensor_status_input
        return port.Eval(context).tolist() if port.HasValue(context) else _ZERO3

    def _calc_supervision(self, context, output):
        eh = self.estimate_held_input
        v_safe, hold, status, _ = self.supervise(
            float(sample_index(context.get_time(), self.period)),
            self.get_state(context),
            self.v_rcm_cmd_input.Eval(context).tolist(),
            self.f_rcm_hat_input.Eval(context).tolist(),
            self.f_ins_hat_input.Eval(context).tolist(),
            self._sensor_status(context),
            eh.Eval(context)[0] if eh.HasValue(context) else 0.0,
            self.d_ins_input.Eval(context).tolist() if self.d_ins_input.HasValue(context) else None,
        )
        output.SetFromVector(v_safe + [hold] + status)

    def _update(self, context, discrete_state):
        # The state the output used, advanced (discrete_state starts as a copy of
        # the current state).
        out = self.supervision_output.Eval(context).tolist()
        g = self.state_groups
        stale_since = discrete_state.get_mutable_value(g.stale_since)
        last_fault = discrete_state.get_mutable_value(g.last_fault)
        nxt = next_state(float(sample_index(context.get_time(), self.period)), stale_since[0], last_fault[0],
                         self._sensor_status(context)[0] > 0.5, out[4:], out[3], out[:3])
        stale_since[0] = nxt.stale_since
        last_fault[0] = nxt.last_fault
        discrete_state.get_mutable_value(g.holding)[0] = nxt.holding
        discrete_state.get_mutable_value(g.last_command_k)[0] = nxt.last_command_k
        discrete_state.set_value(g.last_command_W, np.array(out[:3]))


def _stale_since(k: float, stale_since: float, stale: bool) -> float:
    """Where the current run of stale samples began, after sample k."""
    if not stale:
        return -1.0
    return k if stale_since < 0.0 else stale_since


def next_state(k: float, stale_since: float, last_fault: float, stale: bool, status, hold: float,
               v_safe) -> SupervisorState:
    """The supervisor's state after sample k, from the state's ``stale_since`` and
    ``last_fault`` before it, the sensor's stale flag and what the rule output
    (``status`` in the order of STATUS_NAMES, ``hold``, the safe command ``v_safe``).
    A sample with a fault (non-finite, saturated, dropout) becomes the last fault."""
    faulted = status[3] > 0.5 or status[4] > 0.5 or status[5] > 0.5
    return SupervisorState(_stale_since(k, stale_since, stale), k if faulted else last_fault, hold, k,
                           tuple(v_safe))


#: Layout of the ``supervision`` output.
SUPERVISION_LAYOUT = {"v_rcm_cmd_safe_W": 3, "hold": 1, "status": N_STATUS}


# -- events ------------------------------------------------------------------
def _fmt(x) -> str:
    return f"{x:g}"


def _reasons(config: SupervisorConfig | None) -> dict:
    """name -> (sentence when it turns on, sentence when it turns off)."""
    p = config
    vmax = f" ({_fmt(p.max_rcm_speed)} m/s)" if p else ""
    fport = f" ({_fmt(p.port_force_limit_N)} N)" if p else ""
    ftip = f" ({_fmt(p.tip_force_limit_N)} N)" if p else ""
    drop = f" ({_fmt(p.max_dropout_s)} s)" if p else ""
    rec = f" for {_fmt(p.recover_after_s)} s" if p else ""
    return {
        "rcm_speed_capped": (
            f"The commanded RCM speed exceeded the limit{vmax}; it is scaled down to the limit, keeping its direction.",
            "The commanded RCM speed is back within the limit.",
        ),
        "adaptation_frozen_port_force": (
            f"The estimated force at the port exceeded its limit{fport}; the RCM adaptation is frozen.",
            "The estimated force at the port is back within its limit; the RCM adaptation resumes.",
        ),
        "adaptation_frozen_tip_force": (
            f"The estimated force at the instrument tip exceeded its limit{ftip}; the RCM adaptation is frozen.",
            "The estimated force at the instrument tip is back within its limit; the RCM adaptation resumes.",
        ),
        "fault_nonfinite": (
            "A non-finite value (NaN or inf) reached the supervisor: F/T reading, force estimate or RCM command.",
            "All supervised signals are finite again.",
        ),
        "fault_saturated": (
            "The F/T sensor is saturated: at least one axis is at the end of its range.",
            "The F/T sensor is back within its range.",
        ),
        "fault_dropout": (
            f"The F/T reading has been stale for longer than the allowed dropout{drop}.",
            "The F/T sensor delivers fresh readings again.",
        ),
        "holding": (
            "A fault (see the fault_* events at the same time): the robot is held still.",
            f"The faults have been absent{rec}; the hold is released.",
        ),
        "sensor_stale": (
            "The F/T sensor repeats its last sample (dropout).",
            "The F/T sensor delivers fresh samples again.",
        ),
        "sensor_saturated": (
            "An F/T sensor axis is at the end of its range.",
            "The F/T sensor is back within its range.",
        ),
        "sensor_nonfinite": (
            "The F/T sensor delivers non-finite readings.",
            "The F/T sensor delivers finite readings again.",
        ),
    }


def events_from_status(t, status, names=STATUS_NAMES, config: SupervisorConfig | None = None,
                       threshold: float = 0.5) -> list:
    """Edges of logged flags as events for metrics.json.

    ``t`` (N,) sample times; ``status`` (N, k) flags (a Drake log's ``data().T``);
    ``names`` (k) their names (default: the supervisor's STATUS_NAMES; the sensor's
    SENSOR_STATUS_NAMES also have sentences). A flag is on when > ``threshold`` (NaN:
    off); before the first sample every flag is taken as off, so a flag on at t[0]
    gives an "on" event at t[0]. ``config`` (optional) puts the limits into the
    sentences.

    Returns ``[{"t": float, "event": "<name> on" | "<name> off", "reason": str}]`` in
    time order (ties in the order of ``names``); an "off" reason ends with how long
    the flag was on.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    names = [str(n) for n in names]
    s = np.asarray(status, dtype=float)
    if s.ndim == 1 and len(names) == 1:
        s = s.reshape(-1, 1)
    if s.ndim != 2 or s.shape != (t.size, len(names)):
        raise ValueError(
            f"status must have shape (len(t), len(names)) = ({t.size}, {len(names)}), got "
            f"{s.shape} (a Drake log's data() is (k, N): pass data().T)"
        )
    with np.errstate(invalid="ignore"):
        on = (s > threshold).astype(np.int8)
    edges = np.diff(on, axis=0, prepend=np.zeros((1, len(names)), dtype=np.int8))
    reasons = _reasons(config)
    since = {}
    events = []
    for i, j in zip(*np.nonzero(edges)):  # row-major: time order, then name order
        name, ti = names[j], float(t[i])
        on_text, off_text = reasons.get(name, (f"{name} turned on.", f"{name} turned off."))
        if edges[i, j] > 0:
            since[j] = ti
            events.append({"t": ti, "event": f"{name} on", "reason": on_text})
        else:
            lasted = ti - since.pop(j, float(t[0]))
            events.append({"t": ti, "event": f"{name} off", "reason": f"{off_text} It lasted {lasted:.6g} s."})
    return events
