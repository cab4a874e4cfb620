"""docs/conventions.md's tables agree with the code they describe: "Config types" with
the Scenario schema, "Station ports" with RcmStation's ports, "Named state of each
block" with each block's declared state, "RCM laws" with LAW_INPUTS and the law
registry. Every name is read from the code, so a change there that the docs do not
follow fails here (the docs stay prose, checked rather than generated)."""
import dataclasses
import importlib
import inspect
import re
import typing
from pathlib import Path

import pytest

from rcm_drake.control.estimator import ESTIMATE_PARTS, RcmForceEstimator
from rcm_drake.control.ik import AugmentedJacobianIK
from rcm_drake.control.laws import REGISTRY
from rcm_drake.control.laws.interface import LAW_INPUTS
from rcm_drake.control.selector import GammaCaseSelector
from rcm_drake.control.supervisor import SafetySupervisor
from rcm_drake.plant.station import RcmStation, StationConfig
from rcm_drake.scenario import Scenario
from rcm_drake.scenario.schema import config_fields
from rcm_drake.sensing.sensor_model import Dropout, ForceLowPass, FtSensorModel, SensorConfig

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "conventions.md").read_text(encoding="utf-8")


def section(title: str) -> str:
    """The text under the heading that starts with ``title``, up to the next heading
    of the same or a higher level."""
    m = re.search(rf"^(#+) {re.escape(title)}.*$", DOC, flags=re.M)
    assert m, f"docs/conventions.md has no heading {title!r}"
    level = len(m.group(1))
    rest = DOC[m.end():]
    end = re.search(rf"^#{{1,{level}}} ", rest, flags=re.M)
    return rest[:end.start()] if end else rest


def table(text: str) -> list[list[str]]:
    """The cells of the first Markdown table in ``text``, without its header and rule."""
    lines = []
    for ln in text.splitlines():
        if ln.strip().startswith("|"):
            lines.append(ln.strip())
        elif lines:
            break  # the end of the first table
    rows = [[c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", ln.strip("|"))]
            for ln in lines]
    assert len(rows) > 2, "no table"
    return rows[2:]


def ticked(text: str) -> list[str]:
    return re.findall(r"`([^`]+)`", text)


def top_level_ticked(text: str) -> list[str]:
    """The `names` of ``text`` outside any parentheses or brackets (a port list's
    names, not the names inside their descriptions)."""
    names, depth, i = [], 0, 0
    while i < len(text):
        ch = text[i]
        if ch == "`":
            j = text.index("`", i + 1)
            if depth == 0:
                names.append(text[i + 1:j])
            i = j + 1
            continue
        depth += {"(": 1, "[": 1, ")": -1, "]": -1}.get(ch, 0)
        i += 1
    return names


def module_path(module: str) -> str:
    return module.replace(".", "/") + ".py"


@pytest.fixture(scope="module")
def station():
    return RcmStation(StationConfig())


# --- Config types --------------------------------------------------------------

def _declaring_class(name: str):
    """The class of Scenario's hierarchy that declares the field ``name``."""
    return next(c for c in reversed(Scenario.__mro__) if name in inspect.get_annotations(c))


def test_config_types_table_lists_every_scenario_field_with_its_class_and_module():
    rows = {}
    for key_cell, class_cell, module_cell in table(section("Config types")):
        for key in top_level_ticked(key_cell):
            assert key not in rows, f"{key} is in two rows"
            rows[key] = (class_cell, module_cell)
    hints = typing.get_type_hints(Scenario)
    fields = [f.name for f in dataclasses.fields(Scenario)]
    assert sorted(rows) == sorted(fields), (
        f"missing from the table: {sorted(set(fields) - set(rows))}; "
        f"not Scenario fields: {sorted(set(rows) - set(fields))}")
    for name in fields:
        class_cell, module_cell = rows[name]
        tp = hints[name]
        item = typing.get_args(tp)[0] if typing.get_origin(tp) is list else tp
        modules = ticked(module_cell)
        if config_fields(item) is None:  # a number or a name: the declaring class's own
            owner = _declaring_class(name)
            assert owner.__name__ in ticked(class_cell), name
            assert module_path(owner.__module__) in modules, name
        elif item.__module__.startswith("rcm_drake."):
            assert item.__name__ in ticked(class_cell), (name, item.__name__, class_cell)
            assert module_path(item.__module__) in modules, (name, item.__module__, module_cell)
        else:  # a Drake config, nested as it is: the row names the module that checks it
            assert f"Drake's `{item.__name__}`" in class_cell, (name, class_cell)
            checkers = [importlib.import_module(m.removesuffix(".py").replace("/", "."))
                        for m in modules if m.startswith("rcm_drake/")]
            assert any(hasattr(m, f"validate_{name}_config") for m in checkers), (name, module_cell)


def test_config_types_table_names_the_item_class_of_each_list_inside_a_section():
    """e.g. `environment` (items of `changes`: `EnvironmentChange`)."""
    rows = {key: key_cell for key_cell, _, _ in table(section("Config types"))
            for key in top_level_ticked(key_cell)}
    hints = typing.get_type_hints(Scenario)
    for name, cell in rows.items():
        if config_fields(hints[name]) is None:
            continue
        for sub, tp in config_fields(hints[name]).items():
            if typing.get_origin(tp) is list and config_fields(typing.get_args(tp)[0]) is not None:
                item = typing.get_args(tp)[0].__name__
                assert f"`{sub}`" in cell and f"`{item}`" in cell, (name, sub, item, cell)


# --- Station ports -------------------------------------------------------------

def _port_lists():
    text = section("Station ports")
    inputs = text[text.index("Inputs:"):text.index("Outputs:")]
    outputs = text[text.index("Outputs:"):]
    return inputs, outputs


def _documented_size(text: str, name: str):
    """The size written right after the port's name, e.g. (6: ...), (2*7: ...); None
    when none is written."""
    m = re.search(rf"`{re.escape(name)}` \((\d+)(?:\*(\d+))?\b", text)
    if m is None:
        return None
    return int(m.group(1)) * (int(m.group(2)) if m.group(2) else 1)


def test_station_ports_are_rcm_stations(station):
    inputs, outputs = _port_lists()
    actual_in = [station.get_input_port(i) for i in range(station.num_input_ports())]
    actual_out = [station.get_output_port(i) for i in range(station.num_output_ports())]
    assert sorted(top_level_ticked(inputs)) == sorted(p.get_name() for p in actual_in)
    assert sorted(top_level_ticked(outputs)) == sorted(p.get_name() for p in actual_out)
    for text, ports in ((inputs, actual_in), (outputs, actual_out)):
        for port in ports:
            size = _documented_size(text, port.get_name())
            if size is not None:
                assert size == port.size(), (port.get_name(), size, port.size())


# --- Named state of each block -------------------------------------------------

def _blocks(station):
    plant, robot = station.control_plant, station.control_handles.robot
    sensor = SensorConfig(enabled=True, dropouts=[Dropout(start_s=0.1, duration_s=0.01)])
    return {
        "RcmForceEstimator": lambda: RcmForceEstimator(plant, robot),
        "GammaCaseSelector": lambda: GammaCaseSelector(),
        "SafetySupervisor": lambda: SafetySupervisor(),
        "AugmentedJacobianIK": lambda: AugmentedJacobianIK(plant, robot, station.q0),
        "ForceLowPass": lambda: ForceLowPass(10.0),
        "FtSensorModel": lambda: FtSensorModel(sensor),
    }


def _named_state(block) -> dict:
    """label -> discrete-state index of a LeafSystem's named state attributes: an int
    ``*_state``, a dict ``*_state`` of ints (label ``attr[key]``), or a NamedTuple of
    ints (label ``attr.field``)."""
    named = {}
    for attr, v in vars(block).items():
        if attr.endswith("_state") and isinstance(v, int) and not isinstance(v, bool):
            named[attr] = v
        elif attr.endswith("_state") and isinstance(v, dict) and v and all(
                isinstance(i, int) for i in v.values()):
            named.update({f"{attr}[{k}]": i for k, i in v.items()})
        elif isinstance(v, tuple) and hasattr(v, "_fields") and v and all(
                isinstance(i, int) for i in v):
            named.update({f"{attr}.{f}": getattr(v, f) for f in v._fields})
    return named


def _class_name(system) -> str:
    return type(system).__name__.split("_[")[0]  # LinearSystem_[float] -> LinearSystem


def test_named_state_table_is_each_blocks_declared_state(station):
    rows = table(section("Named state of each block"))
    factories = _blocks(station)
    assert sorted(ticked(row[0])[0] for row in rows) == sorted(factories)
    for block_cell, state_cell in rows:
        name = ticked(block_cell)[0]
        block = factories[name]()
        doc = {t.split("[")[0] for t in ticked(state_cell)}
        if hasattr(block, "GetSystems"):  # a Diagram: each subsystem with state is named
            with_state = [s for s in block.GetSystems()
                          if s.num_discrete_state_groups() or s.num_abstract_states()
                          or s.num_continuous_states()]
            assert with_state, name
            classes = [_class_name(s) for s in with_state]
            for s in with_state:  # by its name; by its class when it is the only one of it
                alone = classes.count(_class_name(s)) == 1
                assert s.get_name() in doc or (alone and _class_name(s) in doc), (
                    name, s.get_name(), state_cell)
            continue
        named = _named_state(block)
        # every discrete-state group has exactly one name
        assert sorted(named.values()) == list(range(block.num_discrete_state_groups())), (name, named)
        attrs = {label.split("[")[0].split(".")[0] for label in named}
        parts = {label.split("[")[1].rstrip("]") if "[" in label else label.split(".")[1]
                 for label in named if "[" in label or "." in label}
        for word in attrs | parts:
            assert word in doc, (name, word, state_cell)
        ports = {block.get_output_port(i).get_name() for i in range(block.num_output_ports())}
        methods = {t for t in doc if callable(getattr(block, t, None))}  # get_state, set_state
        documented_attrs = {t for t in doc if t.endswith("_state")} - ports - methods
        assert documented_attrs == {a for a in attrs if a.endswith("_state")}, (name, documented_attrs)
    assert set(ESTIMATE_PARTS) <= {t for row in rows for t in ticked(row[1])}


# --- RCM laws --------------------------------------------------------------------

def test_law_inputs_table_is_law_inputs():
    rows = table(section("RCM laws"))
    documented = {ticked(row[0])[0]: row[1] for row in rows}
    assert sorted(documented) == sorted(LAW_INPUTS), (
        f"missing: {sorted(set(LAW_INPUTS) - set(documented))}; "
        f"not law inputs: {sorted(set(documented) - set(LAW_INPUTS))}")
    for name, spec in LAW_INPUTS.items():
        assert documented[name] == str(_size(spec)), (name, documented[name], spec)


def _size(spec) -> int:
    """A LAW_INPUTS entry's size: the entry itself, its ``size``, or its first item."""
    if isinstance(spec, int):
        return spec
    return spec.size if hasattr(spec, "size") else spec[0]


def test_rcm_laws_section_names_every_registered_law():
    text = section("RCM laws")
    for name in REGISTRY:
        assert f"`{name}`" in text, name


def test_law_settings_table_names_each_laws_settings_class():
    """The second table of "Config types": each registry entry's law_settings class and
    the module that defines it."""
    text = section("Config types")
    second = text[text.index("| `controller` | `law_settings` class | module |"):]
    rows = {}
    for key_cell, class_cell, module_cell in table(second):
        for key in ticked(key_cell):
            rows[key] = (class_cell, module_cell)
    for name, factory in REGISTRY.items():
        schema = factory.settings_schema
        assert name in rows, f"law {name!r} is not in the law_settings table"
        class_cell, module_cell = rows[name]
        assert schema.__name__ in ticked(class_cell), (name, schema.__name__)
        assert module_path(schema.__module__) in ticked(module_cell), (name, schema.__module__)
