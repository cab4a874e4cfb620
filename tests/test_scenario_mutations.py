"""Property test: the scenario files of diagrams/, mutated at random, never get
past loading and never give a traceback.

Each example copies diagrams/ to a temporary folder, spoils one file (or, for
mutations that no later layer can mask, its base file) in one way: a wrong type,
an unknown key at any depth, an out-of-range or non-finite number, YAML truncated
inside a flow collection, a missing base file or a cycle of base files. Then
``rcm-drake run`` (in-process, :func:`rcm_drake.cli.main`) must exit with status 2
and print exactly one line on stderr, naming the field where there is one. The
simulation itself is replaced by a failure: nothing is ever simulated, and a
mutation that passed validation would fail the test.
"""

import contextlib
import io
import math
import shutil
import tempfile
import types
import typing
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pydrake.common.yaml import yaml_dump, yaml_load_data

from rcm_drake import cli
from rcm_drake.outputs import run_folder
from rcm_drake.scenario import DIAGRAMS_DIR, Scenario, list_scenarios
from rcm_drake.scenario.schema import config_fields as fields_of

FILES = {p.name: p.read_text() for p in list_scenarios()}
RAW = {name: yaml_load_data(text) for name, text in FILES.items()}
NAMES = sorted(FILES)


def schema_paths(tp=Scenario, prefix=()):
    """Every (path, type) of the schema: mappings, and leaves (scalars and lists)."""
    for name, sub in fields_of(tp).items():
        path = prefix + (name,)
        yield path, sub
        if fields_of(sub) is not None:
            yield from schema_paths(sub, path)


def item_paths(raw, tp=Scenario, prefix=()):
    """(path, type) of the fields of the list items a file actually has, e.g.
    ("sensor", "dropouts", 0, "start_s")."""
    for name, sub in fields_of(tp).items():
        value = raw.get(name) if isinstance(raw, dict) else None
        if value is None:
            continue
        if fields_of(sub) is not None:
            yield from item_paths(value, sub, prefix + (name,))
        elif typing.get_origin(sub) is list and fields_of(typing.get_args(sub)[0]) is not None:
            item_tp = typing.get_args(sub)[0]
            for i, item in enumerate(value):
                yield prefix + (name, i), item_tp
                for field, ftp in fields_of(item_tp).items():
                    yield prefix + (name, i, field), ftp


PATHS = list(schema_paths())
FLOAT_PATHS = [p for p, tp in PATHS if tp is float]
FLOAT_LIST_PATHS = [p for p, tp in PATHS if tp == list[float]]
MAPPING_PATHS = [()] + [p for p, tp in PATHS if fields_of(tp) is not None]


def dotted(path) -> str:
    out = ""
    for key in path:
        out += f"[{key}]" if isinstance(key, int) else (f".{key}" if out else key)
    return out


def set_path(raw, path, value):
    """Set raw[path] = value, creating mappings on the way."""
    node = raw
    for key in path[:-1]:
        if isinstance(key, int):
            node = node[key]
        else:
            if not isinstance(node.get(key), (dict, list)):
                node[key] = {}
            node = node[key]
    node[path[-1]] = value


def wrong_values(tp):
    """Values of the wrong type for a field of type tp (never valid, whatever else)."""
    common = [None, {"x": 1}]
    if tp is float:
        return common + ["abc", [1.0], True]
    if tp is int:
        return common + [1.5, "7", [1], False]
    if tp is bool:
        return common + [1, "yes", 0.0, [True]]
    if tp is str:
        return common + [5, 1.5, ["a"], True]
    if typing.get_origin(tp) is list:
        inner = typing.get_args(tp)[0]
        return [None, 5, "abc", {"x": 1}, [wrong_values(inner)[-1]]]
    if typing.get_origin(tp) in (typing.Union, types.UnionType):  # e.g. robot: a name or a file
        return [None, 5, [1, 2], True]  # wrong for every member (a string or a mapping)
    return [5, "abc", [1, 2], True]  # a mapping


#: Values out of range whatever the rest of the scenario says (all diagrams have
#: eta0 = 0.25, ik.eta_max = 0.6, selector.tolerance = 0.1, durations <= 20 s).
OUT_OF_RANGE = {
    "robot": ["ur5"], "robot_source": ["cloud"], "controller": ["pid"],
    "duration_s": [0.0, -1.0], "control_period_s": [0.0, 0.02, 0.0015],
    "plant.time_step": [0.0, -0.001, 0.006], "plant.use_sampled_output_ports": [True],
    "plant.contact_model": ["soft"], "plant.discrete_contact_approximation": ["fast"],
    "plant.penetration_allowance": [0.0], "plant.stiction_tolerance": [-1.0],
    "plant.contact_surface_representation": ["mesh"], "plant.sap_near_rigid_threshold": [-1.0],
    "simulator.integration_scheme": ["magic"], "simulator.max_step_size": [0.0],
    "simulator.accuracy": [-1.0], "simulator.start_time": [1.0],
    "simulator.target_realtime_rate": [-1.0],
    "instrument.length_m": [0.0, -0.4], "instrument.radius_m": [0.0], "instrument.mass_kg": [-1.0],
    "instrument.eta0": [0.0, 1.0, 1.5, 0.7],
    "environment.K_env": [[500.0, -1.0, 500.0], [0.0, 0.0, 0.0], [1.0, 2.0]],
    "environment.B_env": [[-1.0, 0.0, 0.0]], "environment.seal_damping": [-1.0],
    "servo.kp": [0.0], "servo.kd": [-5.0], "servo.delay_s": [-0.001, 0.0015, 0.5],
    "servo.viscous_friction": [-1.0], "servo.coulomb_friction": [-0.1],
    "servo.coulomb_velocity_rad_s": [0.0],
    "controller_inputs.servo_model": ["", "no_such_servo_model.yaml"],
    "controller_inputs.servo_excitation.amplitude_rad": [0.0, 0.5],
    "controller_inputs.servo_excitation.ramp_s": [0.0],
    "controller_inputs.servo_excitation.max_delay_s": [-0.01, 1.0],
    "port.trocar_position_W": [[1.0, 2.0]], "port.insertion_direction_W": [[0.0, 0.0, 0.0]],
    "gains.K_ins": [[1.0, -1.0, 1.0], [1.0, 2.0]], "gains.K_adm": [0.0, -0.1],
    "gains.null_space_gain": [-1.0], "gains.K_rcm": [0.0],
    "trocar_motion.kind": ["zigzag"], "trocar_motion.amplitude_m": [-0.01, 0.2],
    "trocar_motion.frequency_hz": [0.0], "trocar_motion.direction_W": [[0.0, 0.0, 0.0]],
    "trocar_motion.start_s": [-1.0], "trocar_motion.rise_s": [0.0],
    "tip_trajectory.kind": ["spiral"], "tip_trajectory.radius_m": [-1.0],
    "tip_trajectory.length_m": [-1.0], "tip_trajectory.period_s": [0.0],
    "tip_trajectory.direction_W": [[0.0, 0.0, 0.0]], "tip_trajectory.normal_W": [[0.0, 0.0, 0.0], [1.0]],
    "tip_trajectory.start_s": [-1.0],
    "external_forces": [[{"at": "knee"}], [{"end_s": -1.0}], [{"ramp_s": 0.0}], [{"force_W": [1.0]}]],
    "estimator.min_lateral_force_N": [0.0], "estimator.tare_s": [-1.0, 100.0],
    "selector.tolerance": [0.0], "selector.hysteresis": [-1.0, 0.5], "selector.dwell_s": [-0.01],
    "ik.eta_min": [0.0, 0.3], "ik.eta_max": [1.0, 0.2], "ik.damping_threshold": [0.0],
    "ik.max_damping": [-1.0], "ik.joint_limit_margin": [-0.1], "ik.velocity_limit_scale": [0.0],
    "sensor.noise_std": [[-1.0] * 6, [1.0] * 5], "sensor.noise_scale": [-1.0],
    "sensor.bias": [[1.0] * 5], "sensor.drift_rate": [[0.0] * 7], "sensor.resolution": [[-1.0] * 6],
    "sensor.range": [[0.0] * 6], "sensor.seed": [-1, 2**32],
    "sensor.dropouts": [[{"start_s": -1.0, "duration_s": 1.0}], [{"start_s": 1.0, "duration_s": 0.0}]],
    "sensor.nonfinite_bursts": [[{"start_s": 1.0, "duration_s": -1.0}]],
    "filter.cutoff_hz": [-1.0],
    "supervisor.max_rcm_speed": [0.0, -1.0], "supervisor.max_rcm_acceleration": [0.0],
    "supervisor.port_force_limit_N": [-5.0], "supervisor.tip_force_limit_N": [0.0],
    "supervisor.max_dropout_s": [-0.1], "supervisor.recover_after_s": [-1.0, math.inf],
    "output.log_period_s": [0.0, 0.05], "output.replay_fps": [0.0],
}


def test_the_out_of_range_table_names_real_fields():
    known = {dotted(p) for p, _ in PATHS}
    assert set(OUT_OF_RANGE) <= known
    # Every number of the schema can be pushed out of range or made non-finite.
    assert FLOAT_PATHS and FLOAT_LIST_PATHS


@st.composite
def mutations(draw):
    """(file name, {file name: new text}, field the message must name or None)."""
    name = draw(st.sampled_from(NAMES))
    raw = yaml_load_data(FILES[name])
    base = raw.get("base")
    kind = draw(st.sampled_from(["wrong_type", "unknown_key", "out_of_range", "non_finite",
                                 "truncated", "missing_base", "cyclic_base"]))
    event(kind)
    # Per-layer checks (types, keys, YAML) cannot be masked by a later layer, so
    # those may spoil the base file instead.
    target = name
    if base and kind in ("wrong_type", "unknown_key", "truncated") and draw(st.booleans()):
        target = base
        raw = yaml_load_data(FILES[target])
    field = None
    if kind == "wrong_type":
        path, tp = draw(st.sampled_from(PATHS + list(item_paths(raw))))
        set_path(raw, path, draw(st.sampled_from(wrong_values(tp))))
        field = dotted(path)
    elif kind == "unknown_key":
        paths = [(p, tp) for p, tp in PATHS if fields_of(tp) is not None]
        paths += [(p, tp) for p, tp in item_paths(raw) if isinstance(p[-1], int)]
        path, tp = draw(st.sampled_from([((), Scenario)] + paths))
        taken = set(fields_of(tp)) | {"base"}
        key = draw(st.from_regex(r"[a-z][a-z_]{0,11}", fullmatch=True).filter(lambda k: k not in taken))
        node = raw
        for k in path:  # down to the mapping, created where the file has none
            if isinstance(k, int):
                node = node[k]
            else:
                if not isinstance(node.get(k), (dict, list)):
                    node[k] = {}
                node = node[k]
        node[key] = draw(st.sampled_from([1.0, "x", [1], {"y": 2}]))
        field = dotted(path + (key,))
    elif kind == "out_of_range":
        key = draw(st.sampled_from(sorted(OUT_OF_RANGE)))
        set_path(raw, tuple(key.split(".")), draw(st.sampled_from(OUT_OF_RANGE[key])))
        field = key
    elif kind == "non_finite":
        value = draw(st.sampled_from([math.nan, -math.inf]))
        choice = draw(st.sampled_from(["scalar", "list", "item"]))
        items = [(p, tp) for p, tp in item_paths(raw) if tp is float]
        if choice == "item" and items:
            path, _ = draw(st.sampled_from(items))
            set_path(raw, path, value)
            field = dotted(path)
        elif choice == "list":
            path = draw(st.sampled_from(FLOAT_LIST_PATHS))
            i = draw(st.integers(0, 2))
            vector = [0.01] * 6 if path[0] == "sensor" else [1.0, 0.0, 0.0]
            vector[i] = value
            set_path(raw, path, vector)
            field = dotted(path)
        else:
            path = draw(st.sampled_from(FLOAT_PATHS))
            set_path(raw, path, value)
            field = dotted(path)
    elif kind == "truncated":
        text = FILES[target]
        inside, depth = [], 0
        for line_start, line in zip(_line_starts(text), text.splitlines(keepends=True)):
            for j, ch in enumerate(line.split("#", 1)[0]):
                if ch in "[{":
                    depth += 1
                elif ch in "]}":
                    depth -= 1
                elif depth > 0:
                    inside.append(line_start + j)
        if not inside:  # a file with no flow collection: open one and cut it
            text += "\nduration_s: [1.0, 2"
            inside = [len(text)]
        cut = draw(st.sampled_from(inside))
        return name, {target: text[:cut]}, None
    elif kind == "missing_base":
        raw["base"] = draw(st.sampled_from(["nowhere.yaml", "sub/none.yaml", "../no_such_folder_rcm_drake/none.yaml"]))
        field = "base"
    else:  # cyclic_base: the root of the chain (or the file itself) names the file
        root = name
        while yaml_load_data(FILES[root]).get("base"):
            root = yaml_load_data(FILES[root])["base"]
        if root == name:
            raw["base"] = name
            return name, {name: yaml_dump(raw)}, "cycle"
        root_raw = yaml_load_data(FILES[root])
        root_raw["base"] = name
        return name, {root: yaml_dump(root_raw)}, "cycle"
    return name, {target: yaml_dump(raw)}, field


def _line_starts(text):
    pos = 0
    for line in text.splitlines(keepends=True):
        yield pos
        pos += len(line)


def _never_simulate(*args, **kwargs):
    raise AssertionError("a mutated scenario passed validation and would have been simulated")


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutations())
def test_every_mutation_exits_2_with_one_line(mutation):
    name, files, field = mutation
    with tempfile.TemporaryDirectory() as folder, pytest.MonkeyPatch.context() as mp:
        folder = Path(folder)
        for other in NAMES:
            shutil.copy(DIAGRAMS_DIR / other, folder / other)
        for target, text in files.items():
            (folder / target).write_text(text)
        mp.setattr(run_folder, "run_scenario", _never_simulate)
        err, out = io.StringIO(), io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            status = cli.main(["run", str(folder / name), "--out", str(folder / "out"), "--quiet"])
    message = err.getvalue()
    assert status == 2, (files, message)
    assert message.endswith("\n") and message.count("\n") == 1, message  # exactly one line
    assert message.startswith("rcm-drake: error: ") and "Traceback" not in message
    assert "allowed" in message or "expected" in message or "not valid YAML" in message, message
    if field is not None:
        assert field.split("[")[0] in message, (field, message)
    assert not (folder / "out").exists()
