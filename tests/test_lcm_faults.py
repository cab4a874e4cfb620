"""The fault table of docs/lcm.md, one test per row: each message-level fault
gives a hold with an event, or one clear error; never a crash or a NaN
command. Short runs of breathing_iiwa through the LCM adapters (memq://), the
fault in [0.30, 0.40) s."""
import numpy as np
import pytest
from drake import lcmt_iiwa_command

from rcm_drake.hardware.session import LcmSession, lcm_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, ScenarioError, load_scenario

WINDOW = "[{start_s: 0.3, duration_s: 0.1}]"


def _run(*overrides, duration=0.8, inputs="ideal", injected_commands=False):
    s = lcm_scenario(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=[
        f"duration_s={duration}", "lcm.driver.invalid_utime_samples=60", f"controller_inputs.mode={inputs}",
        *overrides]))
    session = LcmSession(s)
    commands = []  # (driver time, command) as delivered on the bus
    session.bus.subscribe(s.lcm.channels.command, lambda ch, data, *_: commands.append(
        (session.driver.t, lcmt_iiwa_command.decode(bytes(data)))))
    session.run()
    signals = session.signals()
    events = session.driver.events + session.controller.events
    from rcm_drake.outputs.run_folder import events as flag_events
    events += flag_events(s, signals)
    if not injected_commands:  # the controller never sends a non-finite command
        assert all(np.all(np.isfinite(c.joint_position)) for _, c in commands)
    # nothing non-finite reaches the plant
    assert np.all(np.isfinite(signals["position_commanded"])) and np.all(np.isfinite(signals["q"]))
    assert np.all(np.isfinite(signals["q_cmd"]))
    assert np.all(np.isfinite(signals["f_port_W"]))
    return session, signals, [e["event"] for e in events], commands


def _commands_in(commands, t0, t1):
    return [np.array(c.joint_position) for t, c in commands if t0 <= t < t1 and c.num_joints == 7]


def test_status_latency_steps_late_without_events():
    session, sig, events, _ = _run("lcm.faults.status.latency_periods=2", "lcm.faults.ft.latency_periods=2")
    assert not [e for e in events if e.startswith("lcm_hold")]
    c = session.controller.counts
    assert c["steps"] == len(sig["t"]) and c["free_runs"] == 0
    # the last two were in flight at the end: the session's flush delivers them, nothing is lost
    assert session.driver.link.stats["IIWA_STATUS"]["delivered"] == session.driver.counts["statuses"]
    assert c["status_received"] == session.driver.counts["statuses"]


@pytest.mark.parametrize("latency", [1, 3])
def test_command_latency_delays_each_command_that_many_periods(latency):
    """A command sent at the status of utime u reaches the driver ``latency`` periods
    later (the link ticks once per period; the last ones in flight at the end are
    delivered by the session's flush, without a driver step)."""
    session, _, _, commands = _run(f"lcm.faults.command.latency_periods={latency}", duration=0.4)
    T = session.scenario.control_period_s
    delays = [round((t - c.utime * 1e-6) / T, 6) for t, c in commands if c.utime > 0]
    in_flight = len(delays) - latency
    assert delays[:in_flight] == [float(latency)] * in_flight
    assert delays[in_flight:] == [float(k) for k in range(latency - 1, -1, -1)]  # flushed at the end


def test_lost_statuses_free_run_then_hold_with_an_event():
    session, sig, events, _ = _run("lcm.faults.status.drop_rate=0.5", "lcm.faults.status.seed=4")
    c = session.controller.counts
    assert c["free_runs"] > 0  # a lost status: one step on the controller's own clock
    assert "lcm_hold_status_lost on" in events  # three in a row: hold
    assert sig["t"][-1] >= 0.7


def test_lost_commands_leave_the_last_one_in_force():
    session, sig, events, _ = _run("lcm.faults.command.drop_rate=0.2")
    d = session.driver.counts
    assert d["commands_applied"] < session.controller.counts["commands"]
    assert _held_periods(sig) > 0  # the driver held the last command while the controller moved on


def _held_periods(sig):
    """Periods in which the driver kept the previous command while the controller moved on."""
    pc = sig["position_commanded"]
    return int(np.sum(np.all(pc[1:] == pc[:-1], axis=1) & np.any(sig["q_cmd"][1:] != sig["q_cmd"][:-1], axis=1)))


def test_command_copies_make_a_lost_command_rare():
    """lcm.command_copies = 2 against 30 % of the command datagrams lost (independently):
    a period without a fresh command goes from about 30 % to about 9 %; the driver
    applies one copy and counts the other as a repeat; nothing is lost uncounted."""
    drop = "lcm.faults.command.drop_rate=0.3"
    one, sig1, _, _ = _run(drop)
    two, sig2, _, commands = _run(drop, "lcm.command_copies=2")
    steps = two.controller.counts["steps"]
    assert two.controller.counts["commands"] == 2 * one.controller.counts["commands"]
    held1, held2 = _held_periods(sig1) / len(sig1["t"]), _held_periods(sig2) / len(sig2["t"])
    assert 0.15 < held1 < 0.45 and held2 < 0.5 * held1, (held1, held2)
    d = two.driver.counts
    assert d["commands_repeated"] > 0.3 * steps  # both copies arrived: the second is a repeat
    assert d["commands_applied"] + d["commands_repeated"] == d["commands_received"] == len(commands)
    stats = two.controller.link.stats[two.scenario.lcm.channels.command]
    assert stats["sent"] == two.controller.counts["commands"]
    assert stats["delivered"] + stats["dropped"] == stats["sent"]
    with pytest.raises(ScenarioError, match=r"lcm\.command_copies"):
        lcm_scenario(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=["lcm.command_copies=0"]))


def test_stale_status_holds_and_repeats_the_last_command():
    session, sig, events, commands = _run(f"lcm.faults.status.stale={WINDOW}")
    assert "lcm_hold_stale on" in events and "lcm_hold_stale off" in events
    held = _commands_in(commands, 0.305, 0.395)
    assert len(held) > 10 and all(np.array_equal(h, held[0]) for h in held)


def test_stale_ft_makes_the_supervisor_hold():
    session, sig, events, _ = _run(f"lcm.faults.ft.stale={WINDOW}")
    assert "sensor_stale on" in events and "fault_dropout on" in events and "holding on" in events
    t = sig["t"]
    holding = sig["supervisor_status"][:, 6] > 0.5
    assert np.any(holding & (t > 0.33) & (t < 0.4))
    first = int(np.argmax(holding))
    last = first + int(np.argmin(holding[first:]))
    q = sig["q_cmd"][first + 1:last]  # the commands decided while holding (logged one sample later)
    assert np.max(np.abs(q - q[0])) <= 1e-12  # the IK holds: the command repeats
    assert last - first > 10


@pytest.mark.parametrize("kind, event", [("wrong_num_joints", "lcm_hold_num_joints on"),
                                         ("nonfinite", "lcm_hold_nonfinite on"),
                                         ("out_of_order", "lcm_hold_out_of_order on")])
def test_bad_statuses_hold_with_an_event(kind, event):
    session, sig, events, commands = _run(f"lcm.faults.status.{kind}={WINDOW}")
    assert event in events
    assert session.controller.counts[{"wrong_num_joints": "num_joints"}.get(kind, kind)] > 0
    assert sig["t"][-1] == pytest.approx(0.8)  # it went on after the fault


def test_nonfinite_ft_holds_through_the_supervisor():
    session, sig, events, _ = _run(f"lcm.faults.ft.nonfinite={WINDOW}")
    assert "sensor_nonfinite on" in events and "fault_nonfinite on" in events and "holding on" in events
    assert np.all(np.isfinite(sig["f_rcm_hat_W"]))  # the last finite reading was used


@pytest.mark.parametrize("kind, event", [("wrong_num_joints", "command_refused_num_joints"),
                                         ("nonfinite", "command_refused_nonfinite")])
def test_bad_commands_are_refused_by_the_driver(kind, event):
    session, sig, events, commands = _run(f"lcm.faults.command.{kind}={WINDOW}", injected_commands=True)
    assert event in events
    assert session.driver.counts["commands_refused"] > 10
    assert np.all(np.isfinite(sig["position_commanded"]))


def test_jitter_reorders_statuses_and_the_controller_skips_the_old_ones():
    session, sig, events, _ = _run("lcm.faults.status.jitter_periods=3.0", "lcm.faults.status.seed=2")
    c = session.controller.counts
    assert c["out_of_order"] + c["late"] > 0
    assert np.all(np.diff(sig["t"]) > 0)


def test_measured_inputs_survive_each_fault():
    for fault in (f"lcm.faults.status.stale={WINDOW}", f"lcm.faults.ft.nonfinite={WINDOW}",
                  "lcm.faults.status.drop_rate=0.2"):
        session, sig, events, _ = _run(fault, inputs="measured")
        from rcm_drake.analysis.metrics import rcm_error_m
        e = rcm_error_m(sig)
        assert np.max(e) < 5e-3, fault  # it held while the trocar moved on
        assert np.max(e[sig["t"] > 0.65]) < 0.6e-3, fault  # and caught up afterwards
