"""SafetySupervisor (system level: FixValue, Eval, periodic update) and events_from_status."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcm_drake.control.supervisor import (
    STATUS_NAMES,
    SafetySupervisor,
    SupervisorConfig,
    SupervisorState,
    events_from_status,
)
from rcm_drake.sensing.sensor_model import SENSOR_STATUS_NAMES

IDX = {name: i for i, name in enumerate(STATUS_NAMES)}
V_OK = np.array([0.01, -0.02, 0.005])  # 2.3 cm/s, below the cap
F_SMALL = np.array([1.0, -2.0, 0.5])


def unlimited_rate(**kwargs) -> SupervisorConfig:
    """A config without the acceleration limit (unless given): the tests of the other
    rules see each command at once."""
    return SupervisorConfig(**{"max_rcm_acceleration": math.inf, **kwargs})


class Harness:
    """A supervisor and its context; ``step`` fixes inputs, reads outputs, updates."""

    def __init__(self, config=None, connect_optional=True, period=1e-3):
        self.sup = SafetySupervisor(config if config is not None else unlimited_rate(), period=period)
        self.ctx = self.sup.CreateDefaultContext()
        self.connect_optional = connect_optional
        self.k = 0

    def step(self, v=V_OK, f_rcm=F_SMALL, f_ins=F_SMALL, sensor_status=(0.0, 0.0, 0.0), estimate_held=0.0):
        sup, ctx = self.sup, self.ctx
        ctx.SetTime(self.k * sup.period)
        sup.v_rcm_cmd_input.FixValue(ctx, v)
        sup.f_rcm_hat_input.FixValue(ctx, f_rcm)
        sup.f_ins_hat_input.FixValue(ctx, f_ins)
        if self.connect_optional:
            sup.sensor_status_input.FixValue(ctx, sensor_status)
            sup.estimate_held_input.FixValue(ctx, [estimate_held])
        out = (
            sup.v_rcm_cmd_safe_output.Eval(ctx).copy(),
            sup.hold_output.Eval(ctx)[0],
            sup.status_output.Eval(ctx).copy(),
        )
        ctx.SetDiscreteState(sup.EvalUniquePeriodicDiscreteUpdate(ctx))
        self.k += 1
        return out


def test_ports_and_status_layout():
    sup = SafetySupervisor()
    for name, n in (("v_rcm_cmd_W", 3), ("f_rcm_hat_W", 3), ("f_ins_hat_W", 3), ("sensor_status", 3),
                    ("estimate_held", 1)):
        assert sup.GetInputPort(name).size() == n
    for name, n in (("v_rcm_cmd_safe_W", 3), ("hold", 1), ("status", 7)):
        assert sup.GetOutputPort(name).size() == n
    assert STATUS_NAMES == ("rcm_speed_capped", "adaptation_frozen_port_force", "adaptation_frozen_tip_force",
                            "fault_nonfinite", "fault_saturated", "fault_dropout", "holding")


def test_nominal_passes_the_command_unchanged():
    h = Harness()
    v, hold, status = h.step()
    np.testing.assert_array_equal(v, V_OK)
    assert hold == 0.0 and not status.any()


def test_unconnected_optional_inputs_read_as_no_fault():
    h = Harness(connect_optional=False)
    for _ in range(3):
        v, hold, status = h.step()
        np.testing.assert_array_equal(v, V_OK)
        assert hold == 0.0 and not status.any()


@pytest.mark.parametrize("seed", range(5))
def test_speed_cap_keeps_direction(seed):
    rng = np.random.default_rng(seed)
    h = Harness()
    for scale in (0.2, 3.0, 1e300):
        v_in = rng.normal(size=3)
        v_in *= scale / math.hypot(*v_in)
        v, hold, status = h.step(v=v_in)
        assert math.hypot(*v) == pytest.approx(0.05, rel=1e-12)
        np.testing.assert_allclose(v / math.hypot(*v), v_in / math.hypot(*v_in), rtol=0, atol=1e-12)
        assert status[IDX["rcm_speed_capped"]] == 1.0 and hold == 0.0
        assert status.sum() == 1.0
    # Just below the cap: unchanged, not flagged.
    v_in = np.array([0.0, 0.0499, 0.0])
    v, _, status = h.step(v=v_in)
    np.testing.assert_array_equal(v, v_in)
    assert status[IDX["rcm_speed_capped"]] == 0.0


@pytest.mark.parametrize("which, limit", [("f_rcm", 5.0), ("f_ins", 10.0)])
def test_adaptation_freezes_above_the_force_limit_and_releases_below(which, limit):
    flag = IDX["adaptation_frozen_port_force" if which == "f_rcm" else "adaptation_frozen_tip_force"]
    h = Harness()
    direction = np.array([3.0, -4.0, 12.0]) / 13.0
    for magnitude, frozen in ((0.99 * limit, 0), (1.01 * limit, 1), (50 * limit, 1), (0.99 * limit, 0)):
        v, hold, status = h.step(**{which: magnitude * direction})
        if frozen:
            np.testing.assert_array_equal(v, [0.0, 0.0, 0.0])
        else:
            np.testing.assert_array_equal(v, V_OK)
        assert status[flag] == frozen
        assert hold == 0.0 and status.sum() == frozen  # a freeze is not a fault


def _stale_run(h, n_stale, n_after=5):
    holds, dropouts = [], []
    for i in range(n_stale + n_after):
        _, hold, status = h.step(sensor_status=(1.0 if i < n_stale else 0.0, 0.0, 0.0))
        holds.append(hold)
        dropouts.append(status[IDX["fault_dropout"]])
    return np.array(holds), np.array(dropouts)


def test_dropout_up_to_max_dropout_s_is_tolerated():
    # 20 stale samples at 1 kHz: the reading is at most 20 ms old = max_dropout_s.
    holds, dropouts = _stale_run(Harness(), 20)
    assert not holds.any() and not dropouts.any()


def test_dropout_longer_than_max_dropout_s_is_a_fault_and_holds():
    h = Harness()
    holds, dropouts = _stale_run(h, 25, n_after=3)
    np.testing.assert_array_equal(np.flatnonzero(dropouts), range(20, 25))  # the 21st stale sample on
    np.testing.assert_array_equal(np.flatnonzero(holds), range(20, 28))  # held into the recovery
    holds = [h.step()[1] for _ in range(100)]  # 0.1 s after the first fresh sample (25)
    assert holds.index(0.0) == 125 - 28
    # Two short dropouts separated by a fresh sample do not add up.
    h2 = Harness()
    for i in range(31):
        _, hold, status = h2.step(sensor_status=(0.0 if i == 15 else 1.0, 0.0, 0.0))
        assert hold == 0.0 and status[IDX["fault_dropout"]] == 0.0


@pytest.mark.parametrize(
    "bad",
    [
        dict(v=[np.nan, 0.0, 0.0]),
        dict(f_rcm=[0.0, np.inf, 0.0]),
        dict(f_ins=[0.0, 0.0, -np.inf]),
        dict(sensor_status=(0.0, 0.0, 1.0)),
        dict(sensor_status=(np.nan, 0.0, 0.0)),
        dict(estimate_held=1.0),
    ],
)
def test_nonfinite_holds_at_once(bad):
    h = Harness()
    h.step()
    v, hold, status = h.step(**bad)
    assert hold == 1.0
    np.testing.assert_array_equal(v, [0.0, 0.0, 0.0])
    assert status[IDX["fault_nonfinite"]] == 1.0 and status[IDX["holding"]] == 1.0


def test_saturation_holds():
    h = Harness()
    v, hold, status = h.step(sensor_status=(0.0, 1.0, 0.0))
    assert hold == 1.0 and status[IDX["fault_saturated"]] == 1.0 and not v.any()


def test_recovery_only_after_recover_after_s():
    h = Harness()  # recover_after_s = 0.1 s = 100 samples
    holds = []
    for i in range(200):
        bad = 5 <= i < 10 or i == 60  # a second fault during the recovery restarts it
        v, hold, status = h.step(v=[np.nan, 0, 0] if bad else V_OK)
        holds.append(hold)
        assert np.all(np.isfinite(v))
        if hold:
            np.testing.assert_array_equal(v, [0.0, 0.0, 0.0])
        else:
            np.testing.assert_array_equal(v, V_OK)
    holds = np.array(holds)
    # Fault-free from sample 61 on: released 100 samples (0.1 s) later, at 161.
    np.testing.assert_array_equal(np.flatnonzero(holds), range(5, 161))
    assert h.sup.get_state(h.ctx).holding == 0.0


def test_zero_recovery_time_releases_at_the_first_good_sample():
    h = Harness(unlimited_rate(recover_after_s=0.0))
    holds = [h.step(v=[np.nan, 0, 0] if i == 2 else V_OK)[1] for i in range(5)]
    assert holds == [0.0, 0.0, 1.0, 0.0, 0.0]


def test_hold_on_fault_false_flags_without_holding():
    h = Harness(unlimited_rate(hold_on_fault=False))
    v, hold, status = h.step(sensor_status=(0.0, 1.0, 0.0))
    assert hold == 0.0 and status[IDX["fault_saturated"]] == 1.0 and status[IDX["holding"]] == 0.0
    np.testing.assert_array_equal(v, V_OK)
    v, hold, status = h.step(v=[np.inf, 0.0, 0.0])
    assert hold == 0.0 and status[IDX["fault_nonfinite"]] == 1.0
    np.testing.assert_array_equal(v, [0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(max_rcm_speed=0.0), "max_rcm_speed"),
        (dict(port_force_limit_N=-1.0), "port_force_limit_N"),
        (dict(tip_force_limit_N=math.nan), "tip_force_limit_N"),
        (dict(max_dropout_s=-0.01), "max_dropout_s"),
        (dict(hold_on_fault=1), "hold_on_fault"),
        (dict(recover_after_s=math.inf), "recover_after_s"),
        (dict(max_rcm_speed="fast"), "max_rcm_speed"),
        (dict(max_rcm_acceleration=-1.0), "max_rcm_acceleration"),
        (dict(max_rcm_acceleration=math.nan), "max_rcm_acceleration"),
        (dict(enabled="yes"), "enabled"),
    ],
)
def test_config_validated(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SafetySupervisor(SupervisorConfig(**kwargs))


def test_period_validated():
    with pytest.raises(ValueError, match="period"):
        SafetySupervisor(SupervisorConfig(), period=0.0)


def test_infinite_limits_disable():
    h = Harness(unlimited_rate(max_rcm_speed=math.inf, port_force_limit_N=math.inf, max_dropout_s=math.inf))
    for _ in range(50):
        v, hold, status = h.step(v=[1e3, 0.0, 0.0], f_rcm=[1e6, 0.0, 0.0], sensor_status=(1.0, 0.0, 0.0))
    np.testing.assert_array_equal(v, [1e3, 0.0, 0.0])
    assert hold == 0.0 and not status.any()


_H = Harness()
_wild = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, 1.0, -1e308, 1e308, 5e-324, np.nan, np.inf]),
)
_vec3 = st.lists(_wild, min_size=3, max_size=3)


@settings(max_examples=200, deadline=None)
@given(_vec3, _vec3, _vec3, _vec3, _wild,
       st.tuples(st.integers(-1, 400), st.integers(-200, 400), st.sampled_from([0.0, 1.0]),
                 st.integers(-1, 400), *[st.floats(-0.05, 0.05)] * 3))
def test_no_input_gives_a_non_finite_output(v, f_rcm, f_ins, sensor_status, held, state):
    _H.sup.set_state(_H.ctx, SupervisorState(*map(float, state[:4]), tuple(map(float, state[4:]))))
    v_out, hold, status = _H.step(v, f_rcm, f_ins, sensor_status, held)
    assert np.isfinite(v_out).all() and hold in (0.0, 1.0)
    assert np.isfinite(status).all() and set(status.tolist()) <= {0.0, 1.0}
    assert np.linalg.norm(v_out) <= 0.05 * (1 + 1e-12)
    stored = _H.sup.get_state(_H.ctx)
    assert np.isfinite(list(stored[:4]) + list(stored.last_command_W)).all()
    if not all(map(math.isfinite, list(v) + list(f_rcm) + list(f_ins))):
        assert hold == 1.0 and not v_out.any()


def test_outputs_unchanged_when_evaluated_again_after_the_update():
    """Evaluated again at the same sample after the update (e.g. by a plant stepping
    between control ticks), the outputs are those the update used (time-stamped state)."""
    h = Harness()
    sup, ctx = h.sup, h.ctx
    rng = np.random.default_rng(0)
    for k in range(300):
        ctx.SetTime(k * sup.period)
        stale = 1.0 if 50 <= k < 80 or 200 <= k < 210 else 0.0
        sup.v_rcm_cmd_input.FixValue(ctx, rng.normal(size=3) * 0.05)
        sup.f_rcm_hat_input.FixValue(ctx, rng.normal(size=3) * 3.0)
        sup.f_ins_hat_input.FixValue(ctx, F_SMALL if k != 150 else [np.nan, 0, 0])
        sup.sensor_status_input.FixValue(ctx, [stale, 0.0, 0.0])
        sup.estimate_held_input.FixValue(ctx, [0.0])
        before = [p.Eval(ctx).copy() for p in (sup.v_rcm_cmd_safe_output, sup.hold_output, sup.status_output)]
        ctx.SetDiscreteState(sup.EvalUniquePeriodicDiscreteUpdate(ctx))
        after = [p.Eval(ctx).copy() for p in (sup.v_rcm_cmd_safe_output, sup.hold_output, sup.status_output)]
        for a, b in zip(before, after):
            np.testing.assert_array_equal(a, b)


# -- events_from_status ------------------------------------------------------
def test_events_at_every_edge():
    t = np.arange(10) * 0.01
    s = np.zeros((10, len(STATUS_NAMES)))
    s[2:5, IDX["rcm_speed_capped"]] = 1.0  # on at 0.02, off at 0.05
    s[0:3, IDX["fault_saturated"]] = 1.0  # on from the start
    s[3:, IDX["holding"]] = 1.0  # still on at the end: no off event
    s[7, IDX["fault_nonfinite"]] = np.nan  # NaN counts as off
    s[8, IDX["fault_nonfinite"]] = 0.7  # above the threshold
    events = events_from_status(t, s, config=SupervisorConfig())
    got = [(e["t"], e["event"]) for e in events]
    assert got == [
        (0.0, "fault_saturated on"),
        (0.02, "rcm_speed_capped on"),
        (0.03, "fault_saturated off"),
        (0.03, "holding on"),
        (0.05, "rcm_speed_capped off"),
        (0.08, "fault_nonfinite on"),
        (0.09, "fault_nonfinite off"),
    ]
    reasons = {e["event"]: e["reason"] for e in events}
    assert "0.05 m/s" in reasons["rcm_speed_capped on"]
    assert reasons["rcm_speed_capped off"].endswith("It lasted 0.03 s.")
    assert reasons["fault_saturated off"].endswith("It lasted 0.03 s.")
    assert all(isinstance(e["t"], float) and len(e["reason"]) > 20 for e in events)
    json.dumps(events)  # goes into metrics.json as is


def test_events_for_sensor_status_and_unknown_names():
    t = np.array([0.0, 0.5, 1.0])
    s = np.array([[0, 0, 0, 0], [1, 0, 1, 1], [0, 0, 1, 0]], dtype=float)
    names = list(SENSOR_STATUS_NAMES) + ["my_flag"]
    events = events_from_status(t, s, names)
    assert [(e["t"], e["event"]) for e in events] == [
        (0.5, "sensor_stale on"), (0.5, "sensor_nonfinite on"), (0.5, "my_flag on"),
        (1.0, "sensor_stale off"), (1.0, "my_flag off"),
    ]
    assert "dropout" in events[0]["reason"]
    assert events_from_status(t, np.zeros((3, 4)), names) == []


def test_events_reject_a_transposed_log():
    with pytest.raises(ValueError, match="data"):
        events_from_status(np.arange(10.0), np.zeros((len(STATUS_NAMES), 10)))


def test_events_from_a_supervised_run():
    """Log the status of a run with a NaN burst and turn it into events."""
    h = Harness()
    t, rows = [], []
    for i in range(150):
        _, _, status = h.step(v=[np.nan, 0, 0] if 10 <= i < 13 else V_OK)
        t.append(i * 1e-3)
        rows.append(status)
    events = events_from_status(t, np.array(rows))
    got = [(round(e["t"], 9), e["event"]) for e in events]
    assert got == [(0.01, "fault_nonfinite on"), (0.01, "holding on"), (0.013, "fault_nonfinite off"),
                   (0.113, "holding off")]  # recover_after_s after the fault's off edge


def test_in_a_simulator_with_the_sensor_model():
    """FtSensorModel -> SafetySupervisor: a 30 ms dropout holds, a 10 ms one does not."""
    from pydrake.common import RandomGenerator
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

    from rcm_drake.sensing.sensor_model import Dropout, FtSensorModel, SensorConfig

    b = DiagramBuilder()
    src = b.AddSystem(ConstantVectorSource(np.array([0.0, 0.0, 0.0, 1.0, 2.0, -5.0])))
    sensor = b.AddSystem(FtSensorModel(SensorConfig(enabled=True, dropouts=[Dropout(0.05, 0.01), Dropout(0.1, 0.03)]),
                                       1e-3))
    sup = b.AddSystem(SafetySupervisor(unlimited_rate()))
    b.Connect(src.get_output_port(), sensor.ft_wrench_true_input)
    b.Connect(sensor.sensor_status_output, sup.sensor_status_input)
    for port, value in ((sup.v_rcm_cmd_input, V_OK), (sup.f_rcm_hat_input, F_SMALL), (sup.f_ins_hat_input, F_SMALL)):
        c = b.AddSystem(ConstantVectorSource(value))
        b.Connect(c.get_output_port(), port)
    log = LogVectorOutput(sup.status_output, b, 1e-3)
    diagram = b.Build()
    sim = Simulator(diagram)
    diagram.SetRandomContext(sim.get_mutable_context(), RandomGenerator(0))
    sim.AdvanceTo(0.4)
    data = log.FindLog(sim.get_context())
    t = data.sample_times()
    assert np.all(np.diff(t) > 0)
    events = events_from_status(t, data.data().T)
    got = [(round(e["t"], 9), e["event"]) for e in events]
    # Stale from k = 100: the 21st stale sample (k = 120) is more than 20 ms old.
    assert got == [(0.12, "fault_dropout on"), (0.12, "holding on"), (0.13, "fault_dropout off"),
                   (0.23, "holding off")]


def test_rate_limit_ramps_the_command_and_stops_at_once():
    """max_rcm_acceleration: a velocity step ramps at a_max; a freeze stops at once."""
    h = Harness(unlimited_rate(max_rcm_acceleration=2.0), period=1e-3)
    out = [h.step(v=[0.04, 0.0, 0.0])[0] for _ in range(30)]
    ramp = np.array([o[0] for o in out])
    np.testing.assert_allclose(ramp[:20], 2.0 * 1e-3 * np.arange(1, 21), rtol=0, atol=1e-15)
    np.testing.assert_allclose(ramp[20:], 0.04, rtol=0, atol=1e-15)  # reached, then held
    v, _, status = h.step(v=[0.04, 0.0, 0.0], f_rcm=[6.0, 0.0, 0.0])  # above the 5 N limit
    assert not v.any() and status[1] == 1.0
    v, _, _ = h.step(v=[0.04, 0.0, 0.0])  # released: ramps again from zero
    np.testing.assert_allclose(v, [2e-3, 0.0, 0.0], rtol=0, atol=1e-15)


@pytest.mark.parametrize("across", [True, False])
def test_rate_limit_acts_across_the_current_shaft(across):
    """With the shaft given (``d_ins_W``) the rate limit acts on the command's part across
    the CURRENT shaft, against the last command's part across it, and passes the part
    along the shaft as the law gave it. The shaft tilts 5 mrad between two samples while
    the law asks for a velocity across it: across the shaft, the limited command has no
    part along it; on the whole vector (``rate_limit_across_shaft: false``, or the input
    unconnected) it keeps part of the last command along the new shaft."""
    h = Harness(SupervisorConfig(max_rcm_acceleration=2.0, rate_limit_across_shaft=across), period=1e-3)
    d0 = np.array([0.0, 0.0, -0.4])
    d1 = 0.4 * np.array([5e-3, 0.0, -1.0]) / np.hypot(5e-3, 1.0)
    n1 = d1 / np.linalg.norm(d1)
    h.sup.d_ins_input.FixValue(h.ctx, d0)
    for _ in range(30):  # the command ramps to 0.04 m/s across the shaft d0, along x
        h.step(v=[0.04, 0.0, 0.0])
    h.sup.d_ins_input.FixValue(h.ctx, d1)
    v_law = np.cross(n1, [0.0, 1.0, 0.0])
    v_law = -0.01 * v_law / np.linalg.norm(v_law)  # a sudden change, across d1
    v, _, _ = h.step(v=list(v_law))
    b = np.array([0.04, 0.0, 0.0])
    world = b + 2e-3 * (v_law - b) / np.linalg.norm(v_law - b)  # the old, whole-vector limit
    if across:
        assert abs(v @ n1) < 1e-15
        lateral_b = b - (b @ n1) * n1
        np.testing.assert_allclose(v, lateral_b + 2e-3 * (v_law - lateral_b) / np.linalg.norm(v_law - lateral_b),
                                   atol=1e-15)
        axial = 0.003 * n1  # a law's part along the shaft passes as it is
        v2, _, _ = h.step(v=list(v_law + axial))
        assert v2 @ n1 == pytest.approx(0.003, abs=1e-15)
    else:
        np.testing.assert_allclose(v, world, atol=1e-15)
        assert abs(v @ n1) > 1e-4  # 0.04 m/s x 5 mrad of the last command along the new shaft
