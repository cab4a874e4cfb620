"""The fused controller (rcm_drake.control.fused.FusedBlocks, the default assembly)
against the block diagram it replaces: the same logged signals, to the bit, over
closed loops of every built-in law, through a non-finite burst (the estimator's hold,
the supervisor's hold, the IK's) and a sensor dropout; at system level, one output
evaluation and one discrete update on fixed inputs; and the assembly's setting checked
where the scenario is loaded."""
import json

import numpy as np
import pytest

from rcm_drake.control.fused import FRONT_LAYOUT
from rcm_drake.core.checks import ScenarioError
from rcm_drake.outputs.run_folder import simulate
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario, station_config
from rcm_drake.sim.closed_loop import build_closed_loop
from rcm_drake.sim.controller import RcmController
from rcm_drake.studies.compare_laws import PERFECT_TRACKER

ORACLE = f"law_settings={json.dumps({'tracker': PERFECT_TRACKER})}"
RUNS = {
    "adaptive": ("compare_sine", ["controller=adaptive"]),
    "hybrid": ("compare_sine", ["controller=hybrid"]),
    "fixed_rcm": ("compare_sine", ["controller=fixed_rcm"]),
    "oracle": ("compare_sine", ["controller=oracle", ORACLE]),
    "hybrid_tracked": ("compare_sine_tracked", []),
    # NaN readings for 50 ms: the estimate held, the supervisor holding, the IK held
    "nonfinite_burst": ("fault_nonfinite_burst", ["sensor.nonfinite_bursts=[{start_s: 0.3, duration_s: 0.05}]"]),
    "dropout": ("fault_sensor_dropout", ["sensor.dropouts=[{start_s: 0.3, duration_s: 0.2}]"]),
    # a tip contact: case 2, and the low-pass's case-2 cutoff (CaseLowPass in the blocks)
    "tip_contact": ("compare_sine", ["controller=adaptive",
                                     "external_forces=[{at: tip, force_W: [0.0, 2.0, 0.0], start_s: 0.2, "
                                     "end_s: 0.5, ramp_s: 0.05}]"]),
    # the optional blocks left out: no low-pass, no supervisor
    "no_filter_no_supervisor": ("compare_sine", ["filter.cutoff_hz=0", "supervisor.enabled=false"]),
}


def _logs(name, overrides, fused, duration):
    s = load_scenario(DIAGRAMS_DIR / f"{name}.yaml", [f"duration_s={duration}", "output.replay=false",
                                                       *overrides, f"controller_assembly.fused={str(fused).lower()}"])
    loop = build_closed_loop(s)
    context, _ = simulate(loop)
    controller = loop.diagram.GetSubsystemByName("rcm_controller")
    assert controller.fused is fused and (controller.core is not None) is fused
    logs = {key: log.FindLog(context).data().copy() for key, log in loop.loggers.items()}
    lowpass = controller.blocks.get("filter")
    logs["_cutoffs_hz"] = None if lowpass is None else (lowpass.cutoff_hz, getattr(lowpass, "case2_cutoff_hz", None))
    return logs


@pytest.mark.parametrize("run", list(RUNS))
def test_fused_controller_logs_what_the_block_diagram_logs(run):
    name, overrides = RUNS[run]
    duration = 0.8 if run in ("nonfinite_burst", "dropout") else 0.6
    blocks = _logs(name, overrides, False, duration)
    fused = _logs(name, overrides, True, duration)
    assert set(fused) == set(blocks)
    for key, value in blocks.items():
        np.testing.assert_array_equal(fused[key], value, err_msg=key)
    cutoffs = blocks.pop("_cutoffs_hz")
    assert np.linalg.norm(blocks["f_port_W"], axis=0).max() > 0.01  # the moving wall pushed the shaft
    if run == "nonfinite_burst":
        assert blocks["estimate_held"].max() == 1.0 and blocks["supervisor_status"][6].max() == 1.0
        assert np.all(np.isfinite(blocks["robot_desired_state"]))
    if run == "dropout":
        assert blocks["sensor_status"][0].max() == 1.0
    if run == "tip_contact":
        assert blocks["case"].max() == 2.0 and blocks["case"][0, -1] == 1.0  # in case 2, and back
        assert cutoffs[0] == 20.0 and 4.0 < cutoffs[1] < 10.0  # the case-2 cutoff (noise matched)


def _controllers():
    """The controller of compare_sine in each assembly, on one station."""
    station = None
    controllers = {}
    for fused in (False, True):
        s = load_scenario(DIAGRAMS_DIR / "compare_sine.yaml", [f"controller_assembly.fused={str(fused).lower()}"])
        station = station or RcmStation(station_config(s))
        controllers[fused] = RcmController(s, station)
    return station, controllers


@pytest.mark.parametrize("reading", ["finite", "nan"])
def test_one_evaluation_and_one_update_on_fixed_inputs(reading):
    """Both assemblies' outputs and next command from the same fixed inputs: a pushed
    shaft (a lateral reading) at a moving robot state, or a NaN reading (the estimate
    held, the command held: no NaN reaches the command)."""
    station, controllers = _controllers()
    n = len(station.q0)
    rng = np.random.default_rng(3)
    x = np.concatenate([station.q0 + 0.01 * rng.standard_normal(n), 0.05 * rng.standard_normal(n)])
    ft = np.array([0.05, -0.1, 0.02, 1.5, -0.8, 2.0]) if reading == "finite" else np.full(6, np.nan)
    fixed = {"ft_wrench_S": ft, "robot_state": x, "robot_acceleration": 0.1 * rng.standard_normal(n),
             "x_ins_desired_W": [0.6, 0.01, 0.0], "v_ins_desired_W": [0.0, 0.0, 0.01],
             "sensor_status": [0.0, 0.0, 0.0]}
    results = {}
    for fused, controller in controllers.items():
        context = controller.CreateDefaultContext()
        context.SetTime(0.003)
        for port, value in fixed.items():
            controller.GetInputPort(port).FixValue(context, value)
        outputs = {controller.get_output_port(i).get_name(): controller.get_output_port(i).Eval(context).copy()
                   for i in range(controller.num_output_ports())}
        system = controller.core if fused else controller.blocks["ik"]
        update = system.EvalUniquePeriodicDiscreteUpdate(system.GetMyContextFromRoot(context))
        _, groups = controller.ik_state(context)
        outputs["next_command"] = update.get_vector(groups.command_state).value().copy()
        outputs["next_held"] = update.get_vector(groups.held_state).value().copy()
        results[fused] = outputs
    assert set(results[True]) == set(results[False])
    for key, value in results[False].items():
        np.testing.assert_array_equal(results[True][key], value, err_msg=key)
    out = results[True]
    q_cmd0 = np.concatenate([station.q0, np.zeros(n)])
    assert np.all(np.isfinite(out["next_command"]))
    if reading == "finite":
        assert np.linalg.norm(out["f_rcm_case1_W"]) > 0.5 and out["estimate_held"][0] == 0.0
        assert np.linalg.norm(out["v_rcm_cmd_W"]) > 0 and out["next_held"][0] == 0.0
        assert np.abs(out["next_command"] - q_cmd0).max() > 0  # it moved
    else:
        assert out["estimate_held"][0] == 1.0 and out["supervisor_status"][3] == 1.0
        assert out["next_held"][0] == 1.0
        np.testing.assert_array_equal(out["next_command"], q_cmd0)  # held where it was, at rest


def test_front_layout_names_each_part_once():
    assert len(FRONT_LAYOUT) == len(set(FRONT_LAYOUT))
    assert sum(FRONT_LAYOUT.values()) == 18 + 9 + 9


@pytest.mark.parametrize("value", ["maybe", 1, 0.5])
def test_the_assembly_setting_is_checked(value):
    with pytest.raises(ScenarioError, match=r"controller_assembly\.fused.*true"):
        load_scenario(DIAGRAMS_DIR / "compare_sine.yaml", [f"controller_assembly.fused={value}"])
