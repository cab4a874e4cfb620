"""Scenario files: the :class:`Scenario` dataclass, loaded in layers with Drake's
``yaml_load_typed``, and its validation with one clear message.

A Scenario is the station's config (:class:`~rcm_drake.plant.station.StationConfig`:
its keys ``robot``, ``robot_source``, ``plant``, ``instrument``, ``environment``,
``servo``, ``port``) extended with the run's own keys (``duration_s``,
``control_period_s``, ``controller``) and one field per component, each a config
class that lives in the component's module with its defaults and its
``validate_*_config`` (docs/conventions.md, "Config types").

Layers, each merged over the one before by ``yaml_load_typed(defaults=...)``: the
defaults; the ``base:`` file of a file, recursively (a path relative to the file
that names it; bases may chain, a cycle is an error); the file; then each ``--set
key.sub=value``. A mapping merges key by key; a list (``external_forces``,
``sensor.dropouts``, a vector) is replaced as a whole.
"""

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_dump, yaml_dump_typed, yaml_load_data, yaml_load_typed
from pydrake.systems.analysis import SimulatorConfig

from rcm_drake.control.estimator import EstimatorConfig, validate_estimator_config
from rcm_drake.control.gains import GainsConfig, validate_gains_config
from rcm_drake.control.ik import IKConfig, validate_ik_config
from rcm_drake.control.inputs import ControllerInputsConfig, validate_controller_inputs_config
from rcm_drake.control.laws import REGISTRY as LAWS
from rcm_drake.control.laws.hybrid.law import HybridConfig, validate_hybrid_config
from rcm_drake.control.laws.hybrid.observer import ObserverConfig, validate_observer_config
from rcm_drake.control.laws.oracle import OracleConfig, validate_oracle_config
from rcm_drake.control.selector import SelectorConfig, validate_selector_config
from rcm_drake.control.supervisor import SupervisorConfig, validate_supervisor_config
from rcm_drake.core.checks import ScenarioError, bad, in_range, one_of, positive, whole_multiple
from rcm_drake.lcm.config import LcmConfig, validate_lcm_config
from rcm_drake.plant.station import StationConfig, validate_station_config
from rcm_drake.scenario.breathing import resolve_relative_files
from rcm_drake.scenario.run_config import OutputConfig, validate_output_config, validate_simulator_config
from rcm_drake.scenario.trajectories import (
    ExternalForceConfig,
    TipTrajectoryConfig,
    TrocarMotionConfig,
    validate_external_force_config,
    validate_tip_trajectory_config,
    validate_trocar_motion_config,
)
from rcm_drake.sensing.payload_identification import PayloadConfig, validate_payload_config
from rcm_drake.sensing.sensor_model import (
    FilterConfig,
    SensorConfig,
    validate_filter_config,
    validate_sensor_config,
)
from rcm_drake.sensing.trocar_tracker import TrackerConfig, validate_tracker_config

DIAGRAMS_DIR = Path(__file__).resolve().parents[2] / "diagrams"

#: The key of a scenario file that names the file it is layered on.
BASE_KEY = "base"


@dataclass(eq=False)  # equality: StationConfig's, over every field (YAML form)
class Scenario(StationConfig):
    """A run: the station (inherited fields), the controller and the run's settings."""

    duration_s: float = 20.0
    #: The control blocks' period (s): a whole multiple of plant.time_step.
    control_period_s: float = 0.001
    #: An entry of rcm_drake.control.laws.REGISTRY.
    controller: str = "adaptive"
    gains: GainsConfig = field(default_factory=GainsConfig)
    trocar_motion: TrocarMotionConfig = field(default_factory=TrocarMotionConfig)
    tip_trajectory: TipTrajectoryConfig = field(default_factory=TipTrajectoryConfig)
    external_forces: list[ExternalForceConfig] = field(default_factory=list)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    selector: SelectorConfig = field(default_factory=SelectorConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    #: Drake's own simulator config, applied with ApplySimulatorConfig.
    simulator: SimulatorConfig = field(default_factory=SimulatorConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    hybrid: HybridConfig = field(default_factory=HybridConfig)
    oracle: OracleConfig = field(default_factory=OracleConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    controller_inputs: ControllerInputsConfig = field(default_factory=ControllerInputsConfig)
    payload: PayloadConfig = field(default_factory=PayloadConfig)
    lcm: LcmConfig = field(default_factory=LcmConfig)


# --- structure and types, checked before Drake's loader sees the data -------

def config_fields(tp) -> dict | None:
    """name -> type of a config class (a dataclass, or a Drake C++ config bound
    with DefAttributesUsingSerialize, e.g. MultibodyPlantConfig); None otherwise."""
    if dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp)
        return {f.name: hints[f.name] for f in dataclasses.fields(tp)}
    if isinstance(tp, type) and hasattr(tp, "__fields__"):
        return {f.name: f.type for f in tp.__fields__}
    return None


def _describe(tp) -> str:
    fields = config_fields(tp)
    if fields is not None:
        return "a mapping with keys " + ", ".join(fields)
    if typing.get_origin(tp) is list:
        (inner,) = typing.get_args(tp)
        return f"a list of {_describe(inner).removeprefix('a ').removeprefix('an ')}"
    return {float: "a number", int: "an integer", bool: "true or false",
            str: "a string"}.get(tp, str(tp))


_SCALAR_OK = {
    float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    int: lambda v: isinstance(v, int) and not isinstance(v, bool),
    bool: lambda v: isinstance(v, bool),
    str: lambda v: isinstance(v, str),
}


def _check_types(value, tp, where: str) -> None:
    """Raise ScenarioError naming ``where`` if ``value`` (plain YAML data) does not
    fit ``tp``: unknown keys at any depth, wrong types."""
    fields = config_fields(tp)
    if fields is not None:
        if not isinstance(value, dict):
            raise ScenarioError(f"{where or 'scenario'}: expected {_describe(tp)}; got {value!r}")
        for key, sub in value.items():
            path = f"{where}.{key}" if where else str(key)
            if key not in fields:
                raise ScenarioError(
                    f"{path}: unknown key; allowed keys here: {', '.join(fields)}")
            _check_types(sub, fields[key], path)
        return
    if typing.get_origin(tp) is list:
        (inner,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ScenarioError(f"{where}: expected {_describe(tp)}; got {value!r}")
        for i, item in enumerate(value):
            _check_types(item, inner, f"{where}[{i}]")
        return
    if not _SCALAR_OK[tp](value):
        raise ScenarioError(f"{where}: expected {_describe(tp)}; got {value!r}")


# --- loading ---------------------------------------------------------------

def _one_line(error) -> str:
    return " ".join(str(error).split())


def parse_override(text: str) -> tuple[list[str], object]:
    """``key.sub=value`` -> (["key", "sub"], value parsed as YAML)."""
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected key.sub=value")
    key, raw = text.split("=", 1)
    keys = key.strip().split(".")
    if not all(keys):
        raise ScenarioError(f"--set {text!r}: expected key.sub=value")
    try:
        value = yaml_load_data(f"value: {raw}")["value"]
    except Exception as e:  # noqa: BLE001 - report the YAML problem as ours
        raise ScenarioError(f"--set {key}: cannot parse {raw!r} as YAML ({_one_line(e)}); "
                            "allowed: a YAML value, e.g. 0.1 or [1, 2, 3]") from None
    return keys, value


def _override_layer(keys: list[str], value) -> dict:
    """The nested mapping ``{k0: {k1: ... value}}`` of one ``--set``, its keys checked
    against the schema."""
    tp, where = Scenario, ""
    for i, key in enumerate(keys):
        fields = config_fields(tp)
        where = f"{where}.{key}" if where else key
        if key not in fields:
            raise ScenarioError(f"--set {where}: unknown key; allowed keys here: {', '.join(fields)}")
        tp = fields[key]
        if i < len(keys) - 1 and config_fields(tp) is None:
            raise ScenarioError(f"--set {where}: {key} has no sub-keys")
    layer = value
    for key in reversed(keys):
        layer = {key: layer}
    return layer


def _shown(path: Path) -> str:
    try:
        return str(Path(path).relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _read_file(path: Path, named_in: Path | None) -> str:
    if not path.is_file():
        if named_in is None:
            raise ScenarioError(
                f"scenario file {str(path)!r} not found; the scenarios are: "
                + ", ".join(_shown(p) for p in list_scenarios()))
        raise ScenarioError(
            f"{BASE_KEY}: file {str(path)!r} (named in {_shown(named_in)}) not found; allowed: "
            f"a scenario file, its path relative to the folder of {_shown(named_in)}")
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"scenario file {str(path)!r} cannot be read: {_one_line(e)}; "
                            "allowed: a readable UTF-8 YAML file") from None


def _parse_layer(text: str, path: Path | None, is_base: bool) -> tuple[dict, object]:
    """A file's mapping (types checked, without ``base``) and its ``base`` value."""
    label = _shown(path) if path is not None else ""
    try:
        raw = yaml_load_data(text) if text.strip() else {}
    except Exception as e:  # noqa: BLE001
        raise ScenarioError(f"scenario {label!r} is not valid YAML: {_one_line(e)}") from None
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ScenarioError(f"scenario {label!r}: expected a mapping of keys at the top level")
    base = raw.pop(BASE_KEY, None)
    resolve_relative_files(raw, path.parent if path is not None else Path.cwd())
    try:
        _check_types(raw, Scenario, "")
    except ScenarioError as e:
        if is_base:
            raise ScenarioError(f"{e} (in the base file {label})") from None
        raise
    return raw, base


def _layers(path: Path | None, data: str | None) -> list[tuple[str, dict]]:
    """The file and its chain of base files as (label, mapping), the deepest base first."""
    chain, seen = [], []
    named_in = None
    while True:
        if data is None:
            data = _read_file(path, named_in)
        raw, base = _parse_layer(data, path, is_base=named_in is not None)
        chain.append((_shown(path) if path is not None else "scenario", raw))
        if path is not None:
            seen.append(path.resolve())
        if base is None:
            return chain[::-1]
        if not isinstance(base, str) or not base.strip():
            bad(f"{BASE_KEY} (in {chain[-1][0]})", base,
                "a scenario file path, relative to the folder of the file that names it")
        folder = path.parent if path is not None else Path.cwd()
        named_in, path, data = (path if path is not None else Path("<text>")), folder / base, None
        if path.resolve() in seen:
            cycle = " -> ".join(_shown(p) for p in seen + [path.resolve()])
            raise ScenarioError(f"{BASE_KEY}: the base files form a cycle ({cycle}); allowed: "
                                "a chain of base files that never comes back to a file in it")


def _merge(defaults: Scenario, layer: dict, label: str) -> Scenario:
    """Drake's loader: ``layer`` merged over ``defaults`` (a new Scenario)."""
    try:
        return yaml_load_typed(schema=Scenario, data=yaml_dump(layer) if layer else "{}",
                               defaults=defaults)
    except Exception as e:  # noqa: BLE001 - the types were checked; report anything left as ours
        raise ScenarioError(f"{label}: {_one_line(e)}") from None


def load_scenario(path: str | Path | None = None, overrides: list[str] = (),
                  data: str | None = None) -> Scenario:
    """Load a scenario file (or YAML text, its ``base:`` relative to the current
    folder) over its base files and the defaults, apply ``key.sub=value`` overrides,
    check and return it. Raises ScenarioError on any problem."""
    scenario = Scenario()
    for label, layer in _layers(Path(path) if data is None else None, data):
        scenario = _merge(scenario, layer, label)
    for text in overrides:
        keys, value = parse_override(text)
        layer = _override_layer(keys, value)
        resolve_relative_files(layer, Path.cwd())
        try:
            _check_types(layer, Scenario, "")
        except ScenarioError as e:
            raise ScenarioError(f"--set {e}") from None
        scenario = _merge(scenario, layer, f"--set {'.'.join(keys)}")
    validate_scenario(scenario)
    return scenario


def dump_scenario(scenario: Scenario) -> str:
    """The scenario fully resolved (no base), as YAML: loads back to an equal one."""
    return yaml_dump_typed(scenario)


def list_scenarios() -> list[Path]:
    return sorted(DIAGRAMS_DIR.glob("*.yaml"))


# --- ranges ----------------------------------------------------------------

def validate_scenario(s: Scenario) -> None:
    """Check every range; raise one ScenarioError naming field and allowed values.
    Each component checks its own config; what links two of them is checked here."""

    validate_station_config(s)  # robot, robot_source, plant, instrument, environment, servo, port
    one_of("controller", s.controller, tuple(LAWS))
    positive("duration_s", s.duration_s)
    in_range("control_period_s", s.control_period_s, 0.0, 0.01, "s", open_lo=True)
    whole_multiple("control_period_s", s.control_period_s, s.plant.time_step, "plant.time_step")
    validate_gains_config(s.gains)
    validate_trocar_motion_config(s.trocar_motion)
    validate_tip_trajectory_config(s.tip_trajectory)
    for i, f in enumerate(s.external_forces):
        validate_external_force_config(f, f"external_forces[{i}]")
    validate_estimator_config(s.estimator)
    if s.estimator.tare_s >= s.duration_s:
        bad("estimator.tare_s", s.estimator.tare_s, f"a number below duration_s ({s.duration_s})")
    validate_selector_config(s.selector)
    validate_ik_config(s.ik)
    if not s.ik.eta_min < s.instrument.eta0 < s.ik.eta_max:
        bad("instrument.eta0", s.instrument.eta0,
            f"a number in (ik.eta_min, ik.eta_max) = ({s.ik.eta_min}, {s.ik.eta_max})")
    validate_sensor_config(s.sensor)
    validate_filter_config(s.filter)
    validate_supervisor_config(s.supervisor)
    validate_simulator_config(s.simulator)
    validate_output_config(s.output)
    validate_observer_config(s.observer, "observer")
    validate_hybrid_config(s.hybrid, "hybrid")
    validate_oracle_config(s.oracle, "oracle")
    validate_tracker_config(s.tracker, "tracker", s.control_period_s)
    validate_controller_inputs_config(s.controller_inputs)
    validate_payload_config(s.payload)
    validate_lcm_config(s.lcm)


def station_config(s: Scenario) -> StationConfig:
    """The scenario's station part, as a StationConfig."""
    return StationConfig(**{f.name: getattr(s, f.name) for f in dataclasses.fields(StationConfig)})
