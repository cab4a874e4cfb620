"""Scenario files: the :class:`Scenario` dataclass, loaded in layers with Drake's
``yaml_load_typed``, and its validation with one clear message.

A Scenario is the station's config (:class:`~rcm_drake.plant.station.StationConfig`:
its keys ``robot``, ``robot_source``, ``plant``, ``instrument``, ``environment``,
``servo``, ``port``, ``tissue``, ``tip_contact``) extended with the run's own keys (``duration_s``,
``control_period_s``, ``controller``) and one field per component, each a config
class that lives in the component's module with its defaults and its
``validate_*_config`` (docs/conventions.md, "Config types").

Layers, each merged over the one before by ``yaml_load_typed(defaults=...)``: the
defaults; the ``base:`` file of a file, recursively (a path relative to the file
that names it; bases may chain, a cycle is an error); the file; then each ``--set
key.sub=value``. A mapping merges key by key; a list (``external_forces``,
``sensor.dropouts``, a vector) is replaced as a whole.

``law_settings`` belongs to the law ``controller`` names: plain YAML data, merged key
by key over the layers like any mapping, but started afresh by a layer that names
another controller (so ``--set controller=adaptive`` on a hybrid file carries no
hybrid settings) or that sets it to null; the law loads it into its own dataclass
(:func:`rcm_drake.control.laws.load_law_settings`), checked here when the law
declares its settings type.
"""

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_dump, yaml_dump_typed, yaml_load_data, yaml_load_typed
from pydrake.systems.analysis import SimulatorConfig

from rcm_drake.control.estimator import EstimatorConfig, validate_estimator_config
from rcm_drake.control.fused import AssemblyConfig, validate_assembly_config
from rcm_drake.control.gains import GainsConfig, validate_gains_config
from rcm_drake.control.ik import IKConfig, validate_ik_config
from rcm_drake.control.inputs import SERVO_MODELS, ControllerInputsConfig, validate_controller_inputs_config
from rcm_drake.control.laws.interface import LAW_SETTINGS
from rcm_drake.control.laws.registry import (
    absolute_reference,
    check_law_settings,
    resolve_law,
    settings_schema,
)
from rcm_drake.control.selector import SelectorConfig, validate_selector_config
from rcm_drake.control.supervisor import SupervisorConfig, validate_supervisor_config
from rcm_drake.core.checks import ScenarioError, bad, in_range, positive, whole_multiple
from rcm_drake.core.typed import check_types, config_fields, one_line
from rcm_drake.lcm.config import LcmConfig, validate_lcm_config
from rcm_drake.plant.robots import tag_robot_mapping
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

DIAGRAMS_DIR = Path(__file__).resolve().parents[2] / "diagrams"

#: The key of a scenario file that names the file it is layered on.
BASE_KEY = "base"


@dataclass(eq=False)  # equality: over every field, in YAML form (dump_scenario)
class Scenario(StationConfig):
    """A run: the station (inherited fields), the controller and the run's settings."""

    duration_s: float = 20.0
    #: The control blocks' period (s): a whole multiple of plant.time_step.
    control_period_s: float = 0.001
    #: The RCM law: an entry of rcm_drake.control.laws.REGISTRY, or MODULE:FACTORY.
    controller: str = "adaptive"
    #: The law's own settings (plain YAML data: the law loads them, module docstring).
    law_settings: dict = field(default_factory=dict)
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
    controller_assembly: AssemblyConfig = field(default_factory=AssemblyConfig)
    #: Drake's own simulator config, applied with ApplySimulatorConfig.
    simulator: SimulatorConfig = field(default_factory=SimulatorConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    controller_inputs: ControllerInputsConfig = field(default_factory=ControllerInputsConfig)
    payload: PayloadConfig = field(default_factory=PayloadConfig)
    lcm: LcmConfig = field(default_factory=LcmConfig)

    def __eq__(self, other):
        return type(other) is type(self) and dump_scenario(self) == dump_scenario(other)


#: The Scenario's typed fields (all but law_settings, which its law types): what
#: Drake's YAML loader and dumper see.
_TYPED = dataclasses.make_dataclass(
    "Scenario", [(f.name, typing.get_type_hints(Scenario)[f.name], f)
                 for f in dataclasses.fields(Scenario) if f.name != LAW_SETTINGS])


# --- loading ---------------------------------------------------------------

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
        raise ScenarioError(f"--set {key}: cannot parse {raw!r} as YAML ({one_line(e)}); "
                            "allowed: a YAML value, e.g. 0.1 or [1, 2, 3]") from None
    return keys, value


def _override_layer(keys: list[str], value) -> dict:
    """The nested mapping ``{k0: {k1: ... value}}`` of one ``--set``, its keys checked
    against the schema (below ``law_settings``: by the law, when loaded)."""
    tp, where = Scenario, ""
    for i, key in enumerate(keys):
        if where == LAW_SETTINGS:
            break
        fields = config_fields(tp)
        where = f"{where}.{key}" if where else key
        if key not in fields:
            raise ScenarioError(f"--set {where}: unknown key; allowed keys here: {', '.join(fields)}")
        tp = fields[key]
        if i < len(keys) - 1 and config_fields(tp) is None and where != LAW_SETTINGS:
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
            f"a scenario file, its path absolute or relative to the folder of {_shown(named_in)}")
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"scenario file {str(path)!r} cannot be read: {one_line(e)}; "
                            "allowed: a readable UTF-8 YAML file") from None


def _parse_layer(text: str, path: Path | None, is_base: bool) -> tuple[dict, object]:
    """A file's mapping (types checked, without ``base``) and its ``base`` value."""
    label = _shown(path) if path is not None else ""
    try:
        raw = yaml_load_data(text) if text.strip() else {}
    except Exception as e:  # noqa: BLE001
        raise ScenarioError(f"scenario {label!r} is not valid YAML: {one_line(e)}") from None
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ScenarioError(f"scenario {label!r}: expected a mapping of keys at the top level")
    base = raw.pop(BASE_KEY, None)
    _resolve_relative(raw, path.parent if path is not None else Path.cwd())
    try:
        _check_layer(raw)
    except ScenarioError as e:
        if is_base:
            raise ScenarioError(f"{e} (in the base file {label})") from None
        raise
    return raw, base


def _resolve_relative(layer: dict, folder: Path) -> None:
    """Paths in a layer made absolute against the folder of the file that sets them:
    a recorded trocar motion, a law of one's own (``controller: MODULE:FACTORY``), a
    servo model file (``controller_inputs.servo_model``)."""
    resolve_relative_files(layer, folder)
    inputs = layer.get("controller_inputs")
    if isinstance(inputs, dict) and isinstance(inputs.get("servo_model"), str) and (
            inputs["servo_model"] and inputs["servo_model"] not in SERVO_MODELS
            and not Path(inputs["servo_model"]).is_absolute()):
        inputs["servo_model"] = str((Path(folder) / inputs["servo_model"]).resolve())
    if isinstance(layer.get("controller"), str):
        layer["controller"] = absolute_reference(layer["controller"], folder)


def _check_layer(layer: dict) -> None:
    """A layer's structure against the schema; ``law_settings`` a mapping or null."""
    settings = layer.get(LAW_SETTINGS)
    if settings is not None and not isinstance(settings, dict):
        raise ScenarioError(f"{LAW_SETTINGS}: expected a mapping (the law's settings) or null; "
                            f"got {settings!r}")
    check_types({k: v for k, v in layer.items() if k != LAW_SETTINGS}, Scenario, "")


def _merged_data(old: dict, new: dict) -> dict:
    """Plain YAML data ``new`` merged over ``old``: mappings key by key, the rest replaced."""
    out = dict(old)
    for key, value in new.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged_data(out[key], value)
        else:
            out[key] = value
    return out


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
                "a scenario file path, absolute or relative to the folder of the file that names it")
        folder = path.parent if path is not None else Path.cwd()
        named_in, path, data = (path if path is not None else Path("<text>")), folder / base, None
        if path.resolve() in seen:
            cycle = " -> ".join(_shown(p) for p in seen + [path.resolve()])
            raise ScenarioError(f"{BASE_KEY}: the base files form a cycle ({cycle}); allowed: "
                                "a chain of base files that never comes back to a file in it")


def _merge(defaults: Scenario, layer: dict, label: str) -> Scenario:
    """Drake's loader: ``layer`` merged over ``defaults`` (a new Scenario); its
    ``law_settings`` as the module docstring says."""
    layer = dict(layer)
    tag_robot_mapping(layer)  # Drake takes a Union's non-first member from its tag only
    settings = defaults.law_settings
    if "controller" in layer and layer["controller"] != defaults.controller:
        settings = {}  # the settings belong to the law: another law starts afresh
    if LAW_SETTINGS in layer:
        value = layer.pop(LAW_SETTINGS)
        settings = {} if value is None else _merged_data(settings, value)
    try:
        merged = yaml_load_typed(schema=_TYPED, data=yaml_dump(layer) if layer else "{}",
                                 defaults=defaults)
    except Exception as e:  # noqa: BLE001 - the types were checked; report anything left as ours
        raise ScenarioError(f"{label}: {one_line(e)}") from None
    merged.law_settings = settings
    return merged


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
        _resolve_relative(layer, Path.cwd())
        try:
            _check_layer(layer)
        except ScenarioError as e:
            raise ScenarioError(f"--set {e}") from None
        scenario = _merge(scenario, layer, f"--set {'.'.join(keys)}")
    validate_scenario(scenario)
    return scenario


def dump_scenario(scenario: Scenario) -> str:
    """The scenario fully resolved (no base), as YAML: loads back to an equal one. The
    law's settings in full (every field, defaults included) when the law declares
    their type, else as given."""
    text = yaml_dump_typed(scenario, schema=_TYPED)
    try:
        factory = resolve_law(scenario.controller)
    except ScenarioError:
        factory = None  # not a law: validate_scenario says so; dump what is there
    schema = settings_schema(factory) if factory is not None else None
    if schema is not None:
        if not dataclasses.fields(schema):
            return text  # a law without settings of its own
        return text + yaml_dump_typed(check_law_settings(factory, scenario), child_name=LAW_SETTINGS)
    if scenario.law_settings:
        text += yaml_dump({LAW_SETTINGS: scenario.law_settings})
    return text


def list_scenarios() -> list[Path]:
    return sorted(DIAGRAMS_DIR.glob("*.yaml"))


# --- ranges ----------------------------------------------------------------

def validate_scenario(s: Scenario) -> None:
    """Check every range; raise one ScenarioError naming field and allowed values.
    Each component checks its own config; what links two of them is checked here."""

    validate_station_config(s)  # robot, robot_source, plant, instrument, environment, servo, port, tissue
    check_law_settings(resolve_law(s.controller), s)  # the law, and its own settings
    positive("duration_s", s.duration_s)
    in_range("control_period_s", s.control_period_s, 0.0, 0.01, "s", open_lo=True)
    whole_multiple("control_period_s", s.control_period_s, s.plant.time_step, "plant.time_step")
    whole_multiple("servo.delay_s", s.servo.delay_s, s.control_period_s, "control_period_s", allow_zero=True)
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
    validate_assembly_config(s.controller_assembly)
    validate_simulator_config(s.simulator)
    validate_output_config(s.output)
    validate_controller_inputs_config(s.controller_inputs)
    validate_payload_config(s.payload)
    validate_lcm_config(s.lcm)


def station_config(s: Scenario) -> StationConfig:
    """The scenario's station part, as a StationConfig."""
    return StationConfig(**{f.name: getattr(s, f.name) for f in dataclasses.fields(StationConfig)})
