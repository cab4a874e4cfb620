"""Ground truth kept out of the controller by construction (issue 18): the closed loop
of every built-in law on measured inputs (the default) wires no ground-truth output of
the station to anything but the loggers, the instruments that measure it and the live
view (rcm_drake.sim.provenance.ground_truth_reads walks the diagram's connections into
the controller Diagram); the checker reports a planted connection; over LCM the
controller reads the simulated driver's truth channel only in ``ideal``, says so in one
warning line, and refuses to start without it."""
import json

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, PassThrough

from rcm_drake.control.laws import REGISTRY
from rcm_drake.core.checks import ScenarioError
from rcm_drake.hardware.lcm_controller import LcmController
from rcm_drake.hardware.session import lcm_scenario, run_control_loop
from rcm_drake.hardware.sim_driver import SimDriver
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario, station_config
from rcm_drake.sim.closed_loop import build_closed_loop
from rcm_drake.sim.provenance import GROUND_TRUTH_PORTS, ground_truth_reads
from rcm_drake.studies.compare_laws import PERFECT_TRACKER

#: Settings a built-in law needs to run (the oracle states its tracker).
LAW_SETTINGS = {"oracle": [f"law_settings={json.dumps({'tracker': PERFECT_TRACKER})}"]}
#: Every built-in law, and the hybrid law fusing a tracker (compare_sine_tracked).
LOOPS = [("compare_sine", [f"controller={law}", *LAW_SETTINGS.get(law, [])]) for law in REGISTRY]
LOOPS.append(("compare_sine_tracked", []))


@pytest.mark.parametrize("name, overrides", LOOPS, ids=[o[0] if o else n for n, o in LOOPS])
def test_no_ground_truth_reaches_the_controller_on_measured_inputs(name, overrides):
    s = load_scenario(DIAGRAMS_DIR / f"{name}.yaml", overrides=overrides)
    assert s.controller_inputs.mode == "measured"  # the default
    loop = build_closed_loop(s)
    assert ground_truth_reads(loop.diagram, loop.station) == []
    # the walk did see the truth: the loggers read it (true state, trocar, port force)
    cm = loop.diagram.connection_map()
    read = {loop.station.get_output_port(int(o)).get_name() for (_, _), (src, o) in cm.items()
            if src is loop.station}
    assert {"robot_state", "trocar_position_W", "port_force_W", "K_env_W"} <= read


@pytest.mark.parametrize("fused, reader", [(True, "controller_blocks"), (False, "estimator")])
def test_the_checker_reports_ideal_inputs(fused, reader):
    """A loop in ideal mode: the true state and accelerations reach the estimator (the
    fused blocks' system, or the estimator block's)."""
    s = load_scenario(DIAGRAMS_DIR / "compare_sine.yaml", overrides=[
        "controller_inputs.mode=ideal", f"controller_assembly.fused={str(fused).lower()}"])
    loop = build_closed_loop(s)
    assert ground_truth_reads(loop.diagram, loop.station) == [
        f"station.robot_acceleration -> rcm_controller/{reader}.robot_acceleration",
        f"station.robot_state -> rcm_controller/{reader}.robot_state"]


@pytest.mark.parametrize("port", ["trocar_position_W", "K_env_W", "plant_state"])
def test_the_checker_reports_a_planted_connection(port):
    """Ground truth through a pass-through is still reported (at the pass-through),
    and a logger on it is not."""
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml")
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", RcmStation(station_config(s)))
    out = station.GetOutputPort(port)
    planted = builder.AddNamedSystem("planted", PassThrough(out.size()))
    builder.Connect(out, planted.get_input_port())
    LogVectorOutput(station.GetOutputPort("port_force_W"), builder)
    diagram = builder.Build()
    assert port in GROUND_TRUTH_PORTS
    assert ground_truth_reads(diagram, station) == [f"station.{port} -> planted.u"]


def test_a_run_folder_records_what_the_controller_read(tmp_path):
    from rcm_drake.outputs.run_folder import run_scenario

    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=["duration_s=0.05"])
    m = run_scenario(s, figures=False, replay=False).metrics["inputs"]
    assert m["ground_truth_reads"] == [] and m["mode"] == "measured"


# --- over LCM -------------------------------------------------------------------


def _lcm(*extra):
    return lcm_scenario(load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=[
        "duration_s=0.3", "lcm.driver.invalid_utime_samples=60", *extra]))


def _subscribers(controller) -> set:
    """The LCM channels read on the controller's bus, by role (without the command
    channel, which a simulated driver on the same bus reads)."""
    ch = controller.scenario.lcm.channels
    roles = {ch.status: "status", ch.ft: "ft", ch.truth: "truth"}
    return {roles.get(c, c) for c in controller.bus.subscribed_channels - {ch.command}}


def test_over_lcm_measured_reads_no_truth_channel(capsys):
    s = _lcm()
    controller = LcmController(s, DrakeLcm("memq://"))
    assert controller.truth_channel is None
    assert _subscribers(controller) == {"status", "ft"}
    assert "warning" not in capsys.readouterr().err


def test_over_lcm_ideal_reads_the_truth_channel_with_one_warning_line(capsys):
    s = _lcm("controller_inputs.mode=ideal")
    bus = DrakeLcm("memq://")
    driver = SimDriver(s, bus)
    capsys.readouterr()
    controller = LcmController(s, bus, station=driver.station)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "warning" in err[0] and "RCM_SIM_TRUTH" in err[0] and "ideal" in err[0]
    assert controller.truth_channel == "RCM_SIM_TRUTH"
    assert _subscribers(controller) == {"status", "ft", "truth"}
    code = run_control_loop(controller, bus, duration_s=0.05, wait_s=0.001, on_wait=driver.step,
                            out=open("/dev/null", "w"))
    assert code == 0 and controller.started  # with the simulated driver's truth: it runs
    assert np.isfinite(controller.t)


def _driver_without_truth(s, bus):
    """A driver that sends no ground truth (as a real one): the simulated driver with
    its truth on a channel nobody reads."""
    import dataclasses

    channels = dataclasses.replace(s.lcm.channels, truth="NOBODY_READS_THIS")
    return SimDriver(dataclasses.replace(s, lcm=dataclasses.replace(s.lcm, channels=channels)), bus)


def test_over_lcm_ideal_without_a_truth_channel_refuses_to_start():
    s = _lcm("controller_inputs.mode=ideal")
    bus = DrakeLcm("memq://")
    driver = _driver_without_truth(s, bus)
    controller = LcmController(s, bus, station=driver.station, warn=lambda text: None)
    with pytest.raises(ScenarioError, match=r"controller_inputs.mode = 'ideal' .*RCM_SIM_TRUTH"
                                            r".*allowed with this driver: controller_inputs.mode = measured"):
        run_control_loop(controller, bus, duration_s=0.2, wait_s=0.001, on_wait=driver.step,
                         out=open("/dev/null", "w"))
    assert not controller.started and driver.counts["commands_applied"] == 0


def test_cli_control_in_ideal_without_truth_exits_2_with_one_line(monkeypatch, capsys):
    """``rcm-drake control`` against a driver that sends no truth: exit 2, one error line
    (besides the warning), no traceback."""
    from rcm_drake import cli
    from rcm_drake.cli import lcm as cli_lcm

    s = _lcm("controller_inputs.mode=ideal")
    bus = DrakeLcm("memq://")
    driver = _driver_without_truth(s, bus)
    monkeypatch.setattr(cli_lcm, "_bus", lambda url, allow_network=False: bus)
    monkeypatch.setattr(cli_lcm, "run_control_loop", lambda controller, bus, duration_s=None: run_control_loop(
        controller, bus, duration_s=duration_s, wait_s=0.001, on_wait=driver.step, out=open("/dev/null", "w")))
    capsys.readouterr()
    code = cli.main(["control", str(DIAGRAMS_DIR / "breathing_iiwa.yaml"), "--lcm", "memq://",
                     "--duration", "0.2", "--set", "controller_inputs.mode=ideal",
                     "--set", "lcm.driver.invalid_utime_samples=60"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err[-1].startswith("rcm-drake: error: controller_inputs.mode = 'ideal'") and "RCM_SIM_TRUTH" in err[-1]
    assert sum("warning" in line for line in err) == 1
    assert "Traceback" not in "\n".join(err)
