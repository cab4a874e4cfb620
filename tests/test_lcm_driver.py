"""The simulated iiwa driver behind Drake's messages (utime -1 start-up, the
command guard, clamping, holding the last command, refusing bad commands) and
the two-process loops, on an in-process memq:// bus only."""
import itertools
import math

import numpy as np
import pytest
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcm

from rcm_drake.hardware.lcm_controller import ControllerStartError, LcmController
from rcm_drake.hardware.session import lcm_scenario, run_control_loop, run_driver_loop
from rcm_drake.hardware.sim_driver import DriverAborted, SimDriver
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario


def _scenario(*extra):
    return lcm_scenario(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml",
                                      overrides=["duration_s=0.3", "lcm.driver.invalid_utime_samples=60",
                                                 *extra]))


_UTIMES = itertools.count(1000, 5000)


def _command(q, utime=None):
    """A command of one controller's stream (utime advancing by one period per call)."""
    utime = next(_UTIMES) if utime is None else utime
    c = lcmt_iiwa_command()
    c.utime, c.num_joints, c.joint_position = utime, len(q), [float(x) for x in q]
    c.num_torques, c.joint_torque = 0, []
    return c


class _Tap:
    """Collects the statuses on a bus."""

    def __init__(self, bus, channel="IIWA_STATUS"):
        self.statuses = []
        bus.Subscribe(channel, lambda data: self.statuses.append(lcmt_iiwa_status.decode(bytes(data))))


@pytest.fixture(scope="module")
def driver_setup():
    s = _scenario()
    bus = DrakeLcm("memq://")
    tap = _Tap(bus)
    driver = SimDriver(s, bus, log=True)
    return s, bus, tap, driver


def test_startup_utime_and_guard_then_clamp_hold_and_refuse(driver_setup):
    s, bus, tap, driver = driver_setup
    n_invalid = s.lcm.driver.invalid_utime_samples
    for _ in range(n_invalid + 2):
        driver.step()
        bus.HandleSubscriptions(0)
    utimes = [m.utime for m in tap.statuses]
    assert utimes[:n_invalid] == [-1] * n_invalid  # the driver's clock is not synchronised yet
    assert utimes[n_invalid:] == [n_invalid * 5000, (n_invalid + 1) * 5000]  # then microseconds, 5 ms apart
    assert driver.t == pytest.approx(0.005)  # the first valid status is the scenario's t = 0
    q0 = np.array(tap.statuses[-1].joint_position_measured)
    np.testing.assert_allclose(q0, driver.station.q0, atol=1e-5)  # quantised measured position
    np.testing.assert_allclose(tap.statuses[-1].joint_position_commanded, driver.station.q0, atol=1e-12)

    # A command beyond the joint limits is clamped to the limits minus 1 degree.
    plant = driver.station.control_plant
    upper = plant.GetPositionsFromArray(driver.station.control_handles.robot, plant.GetPositionUpperLimits())
    target = driver.station.q0.copy()
    target[0] = upper[0] + 0.5
    bus.Publish(s.lcm.channels.command, _command(target).encode())
    bus.HandleSubscriptions(0)
    for _ in range(2):
        driver.step()
        bus.HandleSubscriptions(0)
    clamped = np.array(tap.statuses[-1].joint_position_commanded)
    assert clamped[0] == pytest.approx(upper[0] - math.radians(1.0), abs=1e-12)
    np.testing.assert_allclose(clamped[1:], target[1:], atol=1e-12)
    target = driver.station.q0.copy()
    target[0] += 0.01
    bus.Publish(s.lcm.channels.command, _command(target).encode())
    bus.HandleSubscriptions(0)
    for _ in range(2):
        driver.step()
        bus.HandleSubscriptions(0)
    commanded = np.array(tap.statuses[-1].joint_position_commanded)
    np.testing.assert_array_equal(commanded, target)

    # Bad commands are refused (events), the last one stays in force; utime -1 is "no command".
    events_before = len(driver.events)
    bad_nan = target.copy()
    bad_nan[3] = math.nan
    for bad in (_command(bad_nan), _command(target[:6]), _command(driver.station.q0, utime=-1)):
        bus.Publish(s.lcm.channels.command, bad.encode())
        bus.HandleSubscriptions(0)
        driver.step()
        bus.HandleSubscriptions(0)
    assert [e["event"] for e in driver.events[events_before:]] == [
        "command_refused_nonfinite", "command_refused_num_joints"]
    assert driver.counts["commands_no_utime"] == 1
    np.testing.assert_array_equal(tap.statuses[-1].joint_position_commanded, commanded)
    # No command for a while: the last one stays applied (position mode has no timeout),
    # and the robot goes there.
    for _ in range(30):
        driver.step()
    np.testing.assert_array_equal(tap.statuses[-1].joint_position_commanded, commanded)
    q_true = driver.signals()["robot_state"][1][-1, :7]
    assert q_true[0] == pytest.approx(commanded[0], abs=1e-4)
    assert np.all(np.isfinite(driver.signals()["robot_state"][1]))


def test_a_command_inside_the_start_guard_aborts_the_driver():
    s = _scenario()
    bus = DrakeLcm("memq://")
    driver = SimDriver(s, bus)
    for _ in range(10):  # 50 ms after the first status: inside the 0.25 s guard
        driver.step()
    bus.Publish(s.lcm.channels.command, _command(driver.station.q0).encode())
    bus.HandleSubscriptions(0)
    with pytest.raises(DriverAborted, match="guard"):
        driver.step()
    assert driver.events[-1]["event"] == "driver_aborted"


def test_two_process_loops_on_one_bus_and_a_clean_stop():
    """The sim-driver and control loops (the CLI's), interleaved on one memq bus:
    the control loop waits, its on_wait hook steps the driver."""
    s = _scenario()
    bus = DrakeLcm("memq://")
    driver = SimDriver(s, bus)
    controller = LcmController(s, bus, station=driver.station)
    code = run_control_loop(controller, bus, duration_s=0.1, wait_s=0.001, on_wait=driver.step,
                            out=open("/dev/null", "w"))
    assert code == 0
    assert controller.started and controller.t == pytest.approx(0.1)
    assert controller.counts["steps"] == 21 and controller.counts["waiting_no_utime"] == 60
    assert driver.counts["commands_applied"] >= 20
    # Ctrl-C (KeyboardInterrupt) in the driver loop: a clean stop, exit code 0.
    def interrupt(t):
        if t > 0.05:
            raise KeyboardInterrupt
    code = run_driver_loop(driver, bus, duration_s=None, realtime_rate=0.0, after_step=interrupt,
                           out=open("/dev/null", "w"))
    assert code == 0 and driver.t > 0.05


def test_controller_refuses_to_start_away_from_the_start_pose():
    s = _scenario()
    bus = DrakeLcm("memq://")
    controller = LcmController(s, bus)
    m = lcmt_iiwa_status()
    q = controller.q0 + 0.1
    m.utime, m.num_joints = 1000, 7
    for name in ("joint_position_measured", "joint_position_commanded", "joint_position_ipo",
                 "joint_velocity_estimated", "joint_torque_measured", "joint_torque_commanded",
                 "joint_torque_external"):
        setattr(m, name, list(q) if "position" in name else [0.0] * 7)
    bus.Publish(s.lcm.channels.status, m.encode())
    bus.HandleSubscriptions(0)
    with pytest.raises(ControllerStartError, match="start pose"):
        controller.poll()


def test_cli_sim_driver_runs_for_a_duration_and_writes_a_log(tmp_path, capsys):
    from rcm_drake.cli import main
    from rcm_drake.lcm.log import read_log

    log = tmp_path / "driver.lcmlog"
    code = main(["sim-driver", str(DIAGRAMS_DIR / "breathing_iiwa.yaml"), "--lcm", "memq://",
                 "--duration", "0.02", "--realtime-rate", "0", "--lcm-log", str(log),
                 "--set", "lcm.driver.invalid_utime_samples=60"])
    assert code == 0
    statuses = [e for e in read_log(log) if e.channel == "IIWA_STATUS"]
    assert len(statuses) == 60 + 5  # t = -0.3 ... 0.02 s every 5 ms
    assert lcmt_iiwa_status.decode(statuses[-1].data).utime == (60 + 4) * 5000
    assert main(["sim-driver", str(DIAGRAMS_DIR / "breathing_iiwa.yaml"), "--lcm", "memq://",
                 "--set", "lcm.driver.command_guard_s=-1"]) == 2
    assert "lcm.driver.command_guard_s" in capsys.readouterr().err
