"""The bus: every message kept (a burst between two pumps), the URL lockdown,
the stream guard, and rogue publishers that move nothing. udpm tests use
loopback multicast with ttl=0 (nothing leaves this host) on a random port and
are skipped where the host has no multicast route."""
import random
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcm

from rcm_drake.core.checks import ScenarioError
from rcm_drake.hardware.session import LcmSession, lcm_scenario
from rcm_drake.hardware.sim_driver import SimDriver
from rcm_drake.lcm.bus import Bus, StreamGuard, check_bus_url
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario


def _udpm_url():
    url = f"udpm://239.255.76.67:{random.randint(20000, 60000)}?ttl=0"
    try:
        Bus(url).close()
    except OSError as e:
        pytest.skip(f"no loopback multicast here: {e}")
    return url


def _command(q, utime):
    c = lcmt_iiwa_command()
    c.utime, c.num_joints, c.joint_position = int(utime), len(q), [float(x) for x in q]
    c.num_torques, c.joint_torque = 0, []
    return c


def test_a_burst_between_two_pumps_is_delivered_whole_on_udpm():
    """pydrake's own subscription keeps one message of a burst on udpm; the Bus keeps
    all N, in order, with one source and LCM's increasing sequence numbers."""
    url = _udpm_url()
    sender, old = DrakeLcm(url), DrakeLcm(url)
    bus = Bus(url)
    old_got, new_got = [], []
    old.Subscribe("BURST", lambda data: old_got.append(bytes(data)))
    bus.subscribe("BURST", lambda ch, data, source, seqno: new_got.append((data, source, seqno)))
    N = 50
    for i in range(N):
        sender.Publish("BURST", bytes([i]) * 200)
    time.sleep(0.2)
    while old.HandleSubscriptions(0) > 0:
        pass
    assert bus.pump() == N
    assert len(old_got) < N  # the old path (measured: 1 of 50)
    assert [d[0] for d, _, _ in new_got] == list(range(N))
    assert len({s for _, s, _ in new_got}) == 1
    seqnos = [q for _, _, q in new_got]
    assert seqnos == sorted(seqnos) and len(set(seqnos)) == N
    assert bus.received["BURST"] == N
    # a message larger than one datagram (LCM fragments it) arrives whole
    big = bytes(range(256)) * 1000
    sender.Publish("BIG", big)
    got = []
    bus.subscribe("BIG", lambda ch, data, *_: got.append(data))
    time.sleep(0.2)
    bus.pump()
    assert got == [big]


def test_memq_keeps_a_burst_too():
    bus = Bus("memq://")
    got = []
    bus.subscribe("A", lambda ch, data, source, seqno: got.append((data, source)))
    for i in range(30):
        bus.publish("A", bytes([i]))
    assert bus.pump() == 30 and [d[0] for d, _ in got] == list(range(30)) and got[0][1] is None


@pytest.mark.parametrize("url, ok", [
    ("memq://", True),
    ("udpm://239.255.76.67:7667?ttl=0", True),
    ("udpm://239.255.76.67:7667", True),  # LCM's default ttl is 0
    ("udpm://239.255.76.67:7667?ttl=1", False),
    ("udpm://10.0.0.5:7667?ttl=0", False),  # not a multicast group
    ("tcpq://10.0.0.5:7700", False),
])
def test_the_lockdown_refuses_urls_that_leave_the_host(url, ok):
    if ok:
        check_bus_url(url)
        return
    with pytest.raises(ScenarioError, match="IIWA_COMMAND") as e:
        check_bus_url(url)
    assert "--allow-network" in str(e.value) and "\n" not in str(e.value)
    lines = []
    check_bus_url(url, allow_network=True, warn=lines.append)
    assert len(lines) == 1 and "warning" in lines[0] and "no authentication" in lines[0]


@pytest.mark.parametrize("command", ["sim-driver", "control"])
def test_cli_refuses_a_network_url_with_exit_2(command, capsys):
    from rcm_drake.cli import main

    code = main([command, str(DIAGRAMS_DIR / "breathing_iiwa.yaml"), "--lcm",
                 "udpm://239.255.76.67:7667?ttl=1", "--duration", "0.01"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert "ttl=1" in err[-1] and "--allow-network" in err[-1] and "Traceback" not in "\n".join(err)


def test_stream_guard_keeps_one_stream():
    g = StreamGuard(max_jump_us=1_000_000, relock_after=3)
    assert g.check(1000, b"a", "h:1") is None
    assert g.check(1000, b"a", "h:1") == "repeat"
    assert g.check(1000, b"b", "h:1") == "foreign"  # the same utime, other content: a second stream
    assert g.check(500, b"c", "h:1") == "older"
    assert g.check(6000, b"d", "h:2") == "foreign"  # another sender
    assert g.check(5_000_000, b"e", "h:1") == "foreign"  # a utime jump
    assert g.check(6000, b"f", "h:1") is None
    for _ in range(3):
        g.tick()
    assert not g.locked and g.check(10, b"g", "h:3") is None  # silent long enough: a new stream
    assert g.counts == dict(accepted=3, repeat=1, older=1, foreign=3, relocks=1)


def _session(*extra):
    s = lcm_scenario(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=[
        "duration_s=0.6", "lcm.driver.invalid_utime_samples=60", *extra]))
    return LcmSession(s)


def test_a_rogue_publisher_on_memq_moves_nothing():
    """A second publisher on the bus sends commands (another utime stream, and
    the controller's own utime with other positions) and statuses (another
    stream) every period: the driver and the controller ignore and count them, and
    the run is the same as without it, to the bit."""
    clean = _session()
    clean.run()
    session = _session()
    q_rogue = session.driver.station.q0 + np.array([0.3, -0.2, 0, 0.2, 0, 0, 0])
    sent = []
    def on_command(channel, data, *_):
        msg = lcmt_iiwa_command.decode(data)
        if msg.joint_position[0] != q_rogue[0]:  # the controller's
            sent.append(msg)
    session.bus.subscribe("IIWA_COMMAND", on_command)
    status = lcmt_iiwa_status()
    tick = session.tick

    def rogue_tick():
        t = tick()
        k = len(sent)
        if not sent:  # from the controller's first command on (the first stream is the one kept)
            return t
        session.bus.publish("IIWA_COMMAND", _command(q_rogue, 10**12 + 5000 * k).encode())
        # the controller's own last utime, other positions
        session.bus.publish("IIWA_COMMAND", _command(q_rogue, sent[-1].utime).encode())
        status.utime, status.num_joints = 10**12 + 5000 * k, 7
        for name in ("joint_position_measured", "joint_position_commanded", "joint_position_ipo",
                     "joint_velocity_estimated", "joint_torque_measured", "joint_torque_commanded",
                     "joint_torque_external"):
            setattr(status, name, list(q_rogue) if "position" in name else [0.0] * 7)
        session.bus.publish("IIWA_STATUS", status.encode())
        return t

    session.tick = rogue_tick
    session.run()
    d, c = session.driver.counts, session.controller.counts
    assert d["commands_foreign"] > 100 and c["foreign"] > 100
    events = [e["event"] for e in session.driver.events + session.controller.events]
    assert "command_foreign" in events and "lcm_foreign_status" in events
    assert not [e for e in events if e.startswith("lcm_hold")]
    a, b = clean.signals(), session.signals()
    for name in ("q", "q_cmd", "position_commanded", "f_port_W"):
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_a_rogue_process_on_loopback_multicast_moves_nothing():
    """The driver on udpm (ttl=0) holding the controller's stream; another process
    publishes IIWA_COMMAND with advancing utimes and another position: it is
    another source, so the driver ignores it and the robot stays."""
    url = _udpm_url()
    s = lcm_scenario(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=[
        "duration_s=1", "lcm.driver.invalid_utime_samples=60"]))
    bus = Bus(url)
    driver = SimDriver(s, bus, log=True)
    q0 = driver.station.q0
    rogue = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from drake import lcmt_iiwa_command
        from pydrake.lcm import DrakeLcm
        lcm = DrakeLcm({url!r})
        c = lcmt_iiwa_command()
        c.num_joints, c.joint_position = 7, {[float(x) for x in q0 + 0.3]}
        c.num_torques, c.joint_torque = 0, []
        sys.stdin.readline()  # go
        for k in range(3000):
            c.utime = 300000 + 1000 * k
            lcm.Publish("IIWA_COMMAND", c.encode())
            time.sleep(0.001)
        """)], stdin=subprocess.PIPE, text=True)
    try:
        utime = 0
        for k in range(400):
            if k >= 120:  # after the start-up guard: the controller's stream (this process)
                bus.publish("IIWA_COMMAND", _command(q0, utime).encode())
                utime += 5000
            bus.pump(2)
            driver.step()
            time.sleep(0.002)
            if k == 150:  # the controller's stream is held: the rogue starts
                rogue.stdin.write("go\n")
                rogue.stdin.flush()
            if k == 399:
                assert rogue.poll() is None, "the rogue ended too soon"
    finally:
        rogue.kill()
        rogue.wait()
    assert driver.counts["commands_foreign"] > 100, driver.counts
    held = driver.signals()["position_commanded"][1]
    np.testing.assert_allclose(held, np.tile(q0, (len(held), 1)), atol=1e-9)
    q = driver.signals()["robot_state"][1][:, :7]
    assert np.max(np.abs(q - q0)) < 1e-3
