"""The LCM adapters and the measured-signal blocks, each at system level (fixed
inputs, outputs and discrete updates compared with their equations), the fault
link, message checks and the log format. In-process memq:// only."""
import math

import numpy as np
import pytest
from drake import lcmt_drake_signal, lcmt_force_torque, lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm

from rcm_drake.control.inputs import (
    acceleration_from_command,
    acceleration_from_velocity,
    servo_acceleration_model,
)
from rcm_drake.hardware.sim_driver import DriverClock
from rcm_drake.lcm.alignment import CommandInForce, SampleAlignment, SampleHold
from rcm_drake.lcm.config import LcmConfig
from rcm_drake.lcm.links import FaultWindow, FaultyLink, LinkFaults
from rcm_drake.lcm.log import LcmLogWriter, read_log
from rcm_drake.lcm.messages import (
    FtReceiver,
    FtSender,
    SignalReceiver,
    SignalSender,
    command_problem,
    status_problem,
)
from rcm_drake.plant.measured_signals import MeasuredJointSignals, velocity_filter_alpha
from rcm_drake.scenario import DIAGRAMS_DIR, ScenarioError, load_scenario

T = 0.005


def _step(system, context, t):
    """One periodic discrete update of ``system`` at time t (the context advanced)."""
    context.SetTime(t)
    state = system.EvalUniquePeriodicDiscreteUpdate(context)
    context.SetDiscreteState(state)


def test_velocity_filter_is_the_drivers():
    # drake-iiwa-driver: a = 1 - T / (T + RC), RC = 1 / (2 pi 40 Hz): 0.443 at 5 ms.
    assert velocity_filter_alpha(40.0, 0.005) == pytest.approx(1 - 0.005 / (0.005 + 1 / (2 * math.pi * 40)))
    assert velocity_filter_alpha(40.0, 0.005) == pytest.approx(0.4432, abs=1e-4)


def test_measured_joint_signals_quantise_and_filter():
    n, res = 7, 1e-4
    q0 = np.linspace(-0.5, 0.5, n)
    block = MeasuredJointSignals(n, q0, T, resolution_rad=res, velocity_cutoff_hz=40.0)
    ctx = block.CreateDefaultContext()
    a = velocity_filter_alpha(40.0, T)
    rng = np.random.default_rng(0)
    q_prev_meas, v = np.round(q0 / res) * res, np.zeros(n)
    # The filter starts at rest at q0 (state zero), so use q_prev = q0 for the first difference.
    q_prev_meas = q0.copy()
    for k in range(6):
        q = q0 + 1e-3 * k + rng.normal(0, 1e-5, n)
        block.GetInputPort("robot_state").FixValue(ctx, np.concatenate([q, np.full(n, 9.0)]))
        qm = block.GetOutputPort("position_measured").Eval(ctx)
        np.testing.assert_allclose(qm, np.round(q / res) * res, atol=1e-15)
        v = a * v + (1 - a) * (qm - q_prev_meas) / T
        np.testing.assert_allclose(block.GetOutputPort("velocity_estimated").Eval(ctx), v, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(block.GetOutputPort("robot_state_measured").Eval(ctx),
                                   np.concatenate([qm, v]), atol=1e-12)
        _step(block, ctx, k * T)
        q_prev_meas = qm


def _servo_sim(kp, kd, h, N, p_seq, q0):
    """The station's servo per joint (computed torque: a = kp (q_d - q) + kd (v_d - v),
    v' = v + h a, q' = q + h v'), the reference p_k (rate (p_k - p_{k-1}) / T)
    switching one plant step after sample k; returns the acceleration at each sample."""
    q, v = q0, 0.0
    ref = (q0, 0.0)
    out = []
    prev = q0
    for p in p_seq:
        out.append(kp * (ref[0] - q) + kd * (ref[1] - v))  # the step at the sample uses the old reference
        new = (p, (p - prev) / (N * h))
        prev = p
        for i in range(N):
            r = ref if i == 0 else new
            acc = kp * (r[0] - q) + kd * (r[1] - v)
            v += h * acc
            q += h * v
        ref = new
    return np.array(out)


def test_servo_model_predicts_the_servos_sampled_acceleration():
    kp, kd, h, N = 1e5, 632.0, 0.001, 5
    n = 2
    model = servo_acceleration_model(n, kp, kd, h, N * h)
    ctx = model.CreateDefaultContext()
    p_seq = 0.002 * np.sin(np.arange(30) * 0.3) + 1e-4 * np.arange(30)
    expected = _servo_sim(kp, kd, h, N, p_seq, 0.0)
    # The model's input at sample k is the command in force over the last period:
    # the reference the plant step at the sample still uses (p_{k-1}).
    got = []
    inputs = np.concatenate([[0.0], p_seq[:-1]])
    for k, p in enumerate(inputs):
        model.get_input_port().FixValue(ctx, np.full(n, p))
        got.append(model.get_output_port().Eval(ctx)[0])
        _step(model, ctx, k * N * h)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(expected)) > 1.0  # the transient is large: the test means something


def test_command_and_velocity_differences():
    n = 3
    cmd = acceleration_from_command(n, T)
    ctx = cmd.CreateDefaultContext()
    qdots = [np.zeros(n), np.array([1.0, 2.0, 3.0]), np.array([0.5, 2.0, 4.0])]
    prev = np.zeros(n)
    for k, qd in enumerate(qdots):
        cmd.get_input_port().FixValue(ctx, np.concatenate([np.zeros(n), qd]))
        np.testing.assert_allclose(cmd.get_output_port().Eval(ctx), (qd - prev) / T)
        _step(cmd, ctx, k * T)
        prev = qd
    vel = acceleration_from_velocity(n, T, 40.0)
    ctx = vel.CreateDefaultContext()
    b = velocity_filter_alpha(40.0, T)
    a, prev = np.zeros(n), np.zeros(n)
    for k, v in enumerate(qdots):
        vel.get_input_port().FixValue(ctx, np.concatenate([np.zeros(n), v]))
        a = b * a + (1 - b) * (v - prev) / T
        np.testing.assert_allclose(vel.get_output_port().Eval(ctx), a)
        _step(vel, ctx, k * T)
        prev = v


def _ft_message(ts, f=(1.0, 2.0, 3.0), tau=(0.1, 0.2, 0.3)):
    m = lcmt_force_torque()
    m.timestamp = ts
    m.fx, m.fy, m.fz = f
    m.tx, m.ty, m.tz = tau
    return m


def test_ft_sender_packs_torque_and_force_with_a_millisecond_stamp():
    tx = FtSender(t0=-1.0)
    ctx = tx.CreateDefaultContext()
    ctx.SetTime(0.025)
    tx.ft_input.FixValue(ctx, [0.1, 0.2, 0.3, 1.0, 2.0, 3.0])
    m = tx.message_output.Eval(ctx)
    assert m.timestamp == 1025
    assert (m.fx, m.fy, m.fz, m.tx, m.ty, m.tz) == (1.0, 2.0, 3.0, 0.1, 0.2, 0.3)


def test_ft_receiver_flags_missing_stale_nonfinite_and_saturated():
    rx = FtReceiver(T, range_S=[5.0] * 3 + [65.0, 65.0, 200.0])
    ctx = rx.CreateDefaultContext()
    port = rx.message_input
    port.FixValue(ctx, AbstractValue.Make(lcmt_force_torque()))  # nothing received yet
    assert np.all(np.isnan(rx.ft_output.Eval(ctx)))
    np.testing.assert_array_equal(rx.status_output.Eval(ctx), [1, 0, 1])
    _step(rx, ctx, 0.0)
    port.FixValue(ctx, AbstractValue.Make(_ft_message(5)))
    ctx.SetTime(T)
    np.testing.assert_array_equal(rx.ft_output.Eval(ctx), [0.1, 0.2, 0.3, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(rx.status_output.Eval(ctx), [0, 0, 0])
    _step(rx, ctx, T)
    # after its update the sample reads the same (time-stamped)
    np.testing.assert_array_equal(rx.status_output.Eval(ctx), [0, 0, 0])
    ctx.SetTime(2 * T)  # the same message again: stale
    np.testing.assert_array_equal(rx.status_output.Eval(ctx), [1, 0, 0])
    _step(rx, ctx, 2 * T)
    port.FixValue(ctx, AbstractValue.Make(_ft_message(15, f=(math.nan, 0.0, 0.0))))
    ctx.SetTime(3 * T)
    np.testing.assert_array_equal(rx.ft_output.Eval(ctx), [0.1, 0.2, 0.3, 1.0, 2.0, 3.0])  # last finite
    np.testing.assert_array_equal(rx.status_output.Eval(ctx), [0, 0, 1])
    _step(rx, ctx, 3 * T)
    port.FixValue(ctx, AbstractValue.Make(_ft_message(20, f=(70.0, 0.0, 0.0))))
    ctx.SetTime(4 * T)
    np.testing.assert_array_equal(rx.status_output.Eval(ctx), [0, 1, 0])


def test_signal_sender_and_receiver_round_trip():
    tx = SignalSender({"a": 3, "b": 1}, t0=-1.0)
    ctx = tx.CreateDefaultContext()
    ctx.SetTime(0.5)
    tx.GetInputPort("a").FixValue(ctx, [1.0, 2.0, 3.0])
    tx.GetInputPort("b").FixValue(ctx, [4.0])
    msg = tx.message_output.Eval(ctx)
    assert msg.coord == ["a[0]", "a[1]", "a[2]", "b", "t"] and msg.timestamp == 1500
    decoded = lcmt_drake_signal.decode(msg.encode())
    rx = SignalReceiver({"a": 3, "b": 1, "missing": 2})
    rc = rx.CreateDefaultContext()
    rx.message_input.FixValue(rc, AbstractValue.Make(decoded))
    np.testing.assert_array_equal(rx.GetOutputPort("a").Eval(rc), [1, 2, 3])
    np.testing.assert_array_equal(rx.GetOutputPort("b").Eval(rc), [4])
    assert np.all(np.isnan(rx.GetOutputPort("missing").Eval(rc)))


def test_sample_hold_keeps_the_last_coherent_value():
    hold = SampleHold(2, T, initial=[math.nan, math.nan])
    ctx = hold.CreateDefaultContext()
    hold.u_input.FixValue(ctx, [1.0, 2.0])
    hold.hold_input.FixValue(ctx, [1.0])
    assert np.all(np.isnan(hold.y_output.Eval(ctx)))
    hold.hold_input.FixValue(ctx, [0.0])
    np.testing.assert_array_equal(hold.y_output.Eval(ctx), [1, 2])
    _step(hold, ctx, 0.0)
    hold.u_input.FixValue(ctx, [5.0, 6.0])
    hold.hold_input.FixValue(ctx, [math.nan])  # NaN holds too
    np.testing.assert_array_equal(hold.y_output.Eval(ctx), [1, 2])


def test_sample_alignment_holds_on_stale_ft_and_foreign_statuses():
    align = SampleAlignment(T, with_reference=True)
    ctx = align.CreateDefaultContext()
    utime0 = 1_000_000
    align.time_input.FixValue(ctx, [utime0 * 1e-6])
    align.status_input.FixValue(ctx, [0.0, 0.0, 0.0])
    align.reference_input.FixValue(ctx, [utime0])
    assert align.hold_output.Eval(ctx)[0] == 0.0
    _step(align, ctx, 0.0)  # sample 0 fixes utime0
    ctx.SetTime(T)
    align.time_input.FixValue(ctx, [(utime0 + 5000) * 1e-6])
    align.reference_input.FixValue(ctx, [utime0 + 5000])
    assert align.hold_output.Eval(ctx)[0] == 0.0
    align.status_input.FixValue(ctx, [1.0, 0.0, 0.0])  # stale F/T
    assert align.hold_output.Eval(ctx)[0] == 1.0
    align.status_input.FixValue(ctx, [0.0, 0.0, 0.0])
    align.time_input.FixValue(ctx, [(utime0 + 10000) * 1e-6])  # a status of the next sample
    align.reference_input.FixValue(ctx, [utime0 + 10000])
    assert align.hold_output.Eval(ctx)[0] == 1.0
    align.time_input.FixValue(ctx, [(utime0 + 5000) * 1e-6])
    align.reference_input.FixValue(ctx, [utime0])  # truth of another status
    assert align.hold_output.Eval(ctx)[0] == 1.0


@pytest.mark.parametrize("settle", [0, 1, 3])
def test_sample_alignment_holds_settle_samples_after_a_predicted_command(settle):
    """A sample whose command in force was predicted holds, and so do the next
    ``settle`` samples (their servo-model accelerations still carry a possibly wrong
    command); then the data are used again. The LCM controller's default is
    LcmConfig.predicted_settle_samples."""
    align = SampleAlignment(T, with_uncertain=True, settle_samples=settle)
    ctx = align.CreateDefaultContext()
    utime0 = 1_000_000
    align.status_input.FixValue(ctx, [0.0, 0.0, 0.0])
    holds = []
    for k in range(12):
        align.time_input.FixValue(ctx, [(utime0 + 5000 * k) * 1e-6])
        align.uncertain_input.FixValue(ctx, [1.0 if k == 4 else 0.0])
        ctx.SetTime(k * T)
        holds.append(align.hold_output.Eval(ctx)[0])
        _step(align, ctx, k * T)
    expected = [1.0 if 4 <= k <= 4 + settle else 0.0 for k in range(12)]
    assert holds == expected
    assert SampleAlignment(T, with_uncertain=True).settle_samples == LcmConfig().predicted_settle_samples


def test_lcm_predicted_settle_samples_out_of_range_is_one_clear_error():
    with pytest.raises(ScenarioError, match=r"lcm\.predicted_settle_samples"):
        load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=["lcm.predicted_settle_samples=11"])


def test_command_in_force_reports_then_predicts_with_the_observed_lag():
    n = 2
    q0 = np.zeros(n)
    block = CommandInForce(n, T, q0)
    ctx = block.CreateDefaultContext()
    utime0 = 2_000_000
    sent = [np.full(n, 0.01 * k) for k in range(10)]  # command sent after update k
    # Status k reports the command sent after update k - 2 (one period of latency).
    for k in range(6):
        ctx.SetTime(k * T)
        block.command_input.FixValue(ctx, np.concatenate([sent[k - 1] if k else q0, np.zeros(n)]))
        block.time_input.FixValue(ctx, [(utime0 + 5000 * k) * 1e-6])
        reported = sent[k - 2] if k >= 2 else q0
        block.pc_input.FixValue(ctx, reported)
        np.testing.assert_array_equal(block.p_output.Eval(ctx), reported)
        _step(block, ctx, k * T)
    # Sample 6 without its status (the status still says sample 5): predicted sent[4].
    k = 6
    ctx.SetTime(k * T)
    block.command_input.FixValue(ctx, np.concatenate([sent[5], np.zeros(n)]))
    np.testing.assert_array_equal(block.p_output.Eval(ctx), sent[4])


def _status(utime, n=7, q=0.1):
    m = lcmt_iiwa_status()
    m.utime, m.num_joints = utime, n
    for name in ("joint_position_measured", "joint_position_commanded", "joint_position_ipo",
                 "joint_velocity_estimated", "joint_torque_measured", "joint_torque_commanded",
                 "joint_torque_external"):
        setattr(m, name, [q] * n)
    return m


def test_message_checks():
    assert status_problem(_status(5), 7) is None
    assert status_problem(_status(-1), 7) == "no_utime"
    assert status_problem(_status(5, n=6), 7) == "num_joints"
    assert status_problem(_status(5, q=math.nan), 7) == "nonfinite"
    c = lcmt_iiwa_command()
    c.utime, c.num_joints, c.joint_position, c.num_torques, c.joint_torque = 5, 7, [0.0] * 7, 0, []
    assert command_problem(c, 7) is None
    c.joint_position = [0.0] * 6 + [math.inf]
    assert command_problem(c, 7) == "nonfinite"
    c.num_joints, c.joint_position = 6, [0.0] * 6
    assert command_problem(c, 7) == "num_joints"


def test_driver_clock_sends_minus_one_then_microseconds():
    clock = DriverClock(t0=-1.0)
    ctx = clock.CreateDefaultContext()
    for t, utime in ((-1.0, -1), (-0.005, -1), (0.0, 1_000_000), (0.035, 1_035_000)):
        ctx.SetTime(t)
        assert clock.GetOutputPort("utime").Eval(ctx)[0] == utime
        # IiwaStatusSender truncates time_measured * 1e6 to an integer
        assert int(clock.GetOutputPort("time_measured").Eval(ctx)[0] * 1e6) == utime


def _relay(faults, messages, ticks):
    """Publish messages[i] (channel, bytes) at tick i through a link; returns
    [(tick, channel, bytes)] as delivered on the bus."""
    src, bus = DrakeLcm("memq://"), DrakeLcm("memq://")
    got = []
    tick = [0]
    bus.SubscribeAllChannels(lambda ch, data: got.append((tick[0], ch, bytes(data))))
    link = FaultyLink(src, bus, faults)
    for i in range(ticks):
        tick[0] = i
        if i < len(messages):
            src.Publish(*messages[i])
        link.tick(i * T, pump=lambda: bus.HandleSubscriptions(0))
    return got, link


def test_link_latency_drop_and_jitter():
    msgs = [("S", _status(1000 * i).encode()) for i in range(200)]
    got, _ = _relay({"S": (LinkFaults(latency_periods=2), lcmt_iiwa_status)}, msgs[:5], 10)
    assert [t for t, _, _ in got] == [2, 3, 4, 5, 6]
    got, link = _relay({"S": (LinkFaults(drop_rate=0.2, seed=3), lcmt_iiwa_status)}, msgs, 200)
    assert link.stats["S"]["dropped"] == 200 - len(got)
    assert 20 <= link.stats["S"]["dropped"] <= 60
    got, _ = _relay({"S": (LinkFaults(jitter_periods=3.0, seed=1), lcmt_iiwa_status)}, msgs[:50], 60)
    utimes = [lcmt_iiwa_status.decode(d).utime for _, _, d in got]
    assert sorted(utimes) == [1000 * i for i in range(50)]
    assert utimes != sorted(utimes)  # a delay spread over 3 periods reorders
    got, _ = _relay({}, [("X", b"abc")], 2)  # an unlisted channel passes at once
    assert got == [(0, "X", b"abc")]


def test_link_injected_message_faults():
    msgs = [("S", _status(1000 * i, q=0.01 * i).encode()) for i in range(12)]
    w = [FaultWindow(start_s=3 * T, duration_s=2 * T)]  # ticks 3 and 4
    for kind, check in (
            ("stale", lambda m: [x.utime for x in m][2:6] == [2000, 2000, 2000, 5000]),
            ("nonfinite", lambda m: math.isnan(m[3].joint_position_measured[0]) and math.isnan(m[4].joint_position_measured[0])
             and not math.isnan(m[5].joint_position_measured[0])),
            ("wrong_num_joints", lambda m: [x.num_joints for x in m][2:6] == [7, 6, 6, 7]
             and len(m[3].joint_position_measured) == 6),
            ("out_of_order", lambda m: [x.utime for x in m][2:8] == [2000, 3000, 1000, 4000, 2000, 5000])):
        got, link = _relay({"S": (LinkFaults(**{kind: w}), lcmt_iiwa_status)}, msgs, 14)
        decoded = [lcmt_iiwa_status.decode(d) for _, _, d in got]
        assert check(decoded), kind
        assert link.stats["S"][kind] == 2


def test_lcm_log_round_trip_and_drakes_own_reader(tmp_path):
    bus = DrakeLcm("memq://")
    path = tmp_path / "x.lcmlog"
    writer = LcmLogWriter(bus, path)
    sent = [("IIWA_STATUS", _status(7).encode()), ("FT_SENSOR", _ft_message(3).encode()), ("A", b"")]
    for ch, data in sent:
        bus.Publish(ch, data)
    bus.HandleSubscriptions(0)
    writer.close()
    events = list(read_log(path))
    assert [(e.channel, e.data) for e in events] == sent
    assert [e.number for e in events] == [0, 1, 2]
    assert events[0].timestamp_us <= events[1].timestamp_us <= events[2].timestamp_us
    # LCM's own log reader (the file:// provider through DrakeLcm) sees the same events.
    reader = DrakeLcm(f"file://{path}?speed=0")
    seen = []
    reader.SubscribeAllChannels(lambda ch, data: seen.append((ch, bytes(data))))
    for _ in range(20):
        reader.HandleSubscriptions(20)
        if len(seen) == len(sent):
            break
    assert seen == sent
    path.write_bytes(b"not a log at all, not at all")
    with pytest.raises(ValueError, match="not an LCM log"):
        list(read_log(path))
