"""The controller against Drake's own simulated iiwa driver (pydrake.manipulation
``BuildIiwaControl`` with ``IiwaDriver(control_mode="position_only")``, on memq),
the F/T on the project's sensor channel: it starts on Drake's statuses, steps on
each, Drake's driver applies its commands; ``ideal`` inputs without a truth
channel refuse to start with one clear error."""
import numpy as np
import pytest
from drake import lcmt_iiwa_command, lcmt_iiwa_status

from rcm_drake.core.checks import ScenarioError
from rcm_drake.hardware.drake_peer import DrakeIiwaPeer
from rcm_drake.hardware.lcm_controller import LcmController
from rcm_drake.hardware.session import lcm_scenario
from rcm_drake.lcm.bus import Bus
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario, station_config


def _setup(*extra):
    s = lcm_scenario(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=["duration_s=1", *extra]))
    bus = Bus("memq://")
    station = RcmStation(station_config(s))
    peer = DrakeIiwaPeer(s, bus, station.q0)
    return s, bus, station, peer


def test_the_controller_runs_against_drakes_simulated_driver():
    s, bus, station, peer = _setup()
    statuses, commands = [], []
    bus.subscribe(s.lcm.channels.status, lambda ch, data, *_: statuses.append(lcmt_iiwa_status.decode(data)))
    bus.subscribe(s.lcm.channels.command, lambda ch, data, *_: commands.append(lcmt_iiwa_command.decode(data)))
    controller = LcmController(s, bus, station=station)
    port_force = []
    for _ in range(100):
        controller.poll()
        peer.step()
        port_force.append(np.linalg.norm(peer.port_force_W()))
    bus.pump()
    c = controller.counts
    assert controller.started and c["steps"] == c["statuses"] == 100 and c["foreign"] == 0
    assert c["ft_received"] == c["status_received"] == 101 and c["free_runs"] == 0  # t = 0 .. 0.5 s
    # Drake's driver applied the controller's commands: its status reports the last one
    last = statuses[-1]
    np.testing.assert_array_equal(last.joint_position_commanded, commands[-1].joint_position)
    assert np.max(np.abs(np.subtract(last.joint_position_measured, last.joint_position_commanded))) < 1e-3
    # its status carries the servo's torques (gravity: tens of N m), not zeros
    assert np.max(np.abs(last.joint_torque_measured)) > 5.0
    assert np.all(np.isfinite(last.joint_position_measured))
    assert max(port_force) < 0.5  # the shaft stays in the port


def test_ideal_inputs_without_a_truth_channel_refuse_to_start_against_drakes_driver():
    s, bus, station, peer = _setup("controller_inputs.mode=ideal")
    controller = LcmController(s, bus, station=station, warn=lambda text: None)
    with pytest.raises(ScenarioError, match="RCM_SIM_TRUTH.*allowed with this driver: controller_inputs.mode = measured"):
        for _ in range(50):
            controller.poll()
            peer.step()
    assert not controller.started
