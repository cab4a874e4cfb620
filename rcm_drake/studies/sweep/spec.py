"""The sweep file: its dataclasses, read with Drake's ``yaml_load_typed``, and its
checks (one :class:`SweepError` naming the section and key).

A sweep file names a base scenario and what to vary::

    scenario: ../breathing_iiwa.yaml     # relative to the sweep file, or a path
    set: {duration_s: 6}                 # overrides for every run (as --set)
    grid:                                # full factorial, any dotted scenario key
      gains.K_adm: [0.05, 0.1, 0.2]
      controller: "*"                    # "*": every law of the REGISTRY that needs no settings
    zip:                                 # keys varied together (equal lengths)
      environment.K_env: [[250, 250, 250], [1000, 1000, 1000]]
    random: {n: 20, seed: 1, keys: {trocar_motion.amplitude_m: {uniform: [0.005, 0.015]}}}
    seeds: [0, 1, 2]                     # each combination once per sensor.seed

``set``, ``grid`` and ``zip`` hold scenario values of any type and are read as plain
data; the rest is typed (:class:`SweepFile`). The scenarios themselves are checked
when the runs are planned (:func:`rcm_drake.studies.sweep.plan.plan_runs`).
"""

import dataclasses
import json
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_dump, yaml_load_data, yaml_load_typed

from rcm_drake.control.laws import REGISTRY
from rcm_drake.control.laws.registry import settings_schema
from rcm_drake.core.checks import ScenarioError
from rcm_drake.plant.robots import ROBOTS
from rcm_drake.scenario import DIAGRAMS_DIR, Scenario, list_scenarios

__all__ = [
    "SweepError",
    "Distribution",
    "RandomSection",
    "UnstableSection",
    "BoundSection",
    "SweepFile",
    "Axis",
    "Sweep",
    "DEFAULT_METRICS",
    "load_sweep",
    "short",
    "canonical",
    "is_number",
]

#: The columns summary.md and the figures show unless the sweep file says.
DEFAULT_METRICS = ["rcm_error_mm.steady_max", "port_force_N.steady_max"]


class SweepError(ScenarioError):
    """A sweep file that cannot be used; the message names the section and key."""


@dataclass
class Distribution:
    """One of: ``uniform: [low, high]``, ``loguniform: [low, high]`` (0 < low),
    ``normal: [mean, std]``."""

    uniform: list[float] = field(default_factory=list)
    loguniform: list[float] = field(default_factory=list)
    normal: list[float] = field(default_factory=list)


@dataclass
class RandomSection:
    """``n`` samples of ``keys`` from numpy's default_rng(``seed``) (keys in sorted
    order, values rounded to 10 significant digits)."""

    n: int = 0
    seed: int = 0
    keys: dict[str, Distribution] = field(default_factory=dict)


@dataclass
class UnstableSection:
    """A run that completed is ``unstable`` if any signal the loop computes is
    non-finite, or any of these bounds is exceeded (over the whole run)."""

    #: max over joints of |v_i| / velocity_limit_i (the IK commands at most 1).
    joint_speed_factor: float = 1.2
    #: peak distance trocar centre - shaft axis (mm).
    rcm_error_mm: float = 50.0
    #: peak |true force at the port| (N).
    port_force_N: float = 50.0


@dataclass
class BoundSection:
    """A reference curve on a 2-D heatmap: ``x * y * factor = limit`` with x, y the
    first two grid keys (e.g. K_adm * T * K_env = 2). ``factor`` 0: none."""

    factor: float = 0.0
    limit: float = 0.0
    label: str = ""


@dataclass
class SweepFile:
    """The typed part of a sweep file (``set``, ``grid`` and ``zip`` hold scenario
    values of any type and are read as plain data)."""

    scenario: str = ""
    random: RandomSection = field(default_factory=RandomSection)
    seeds: list[int] = field(default_factory=list)
    #: metrics shown in summary.md and drawn (flattened names, see results.csv).
    metrics: list[str] = field(default_factory=lambda: list(DEFAULT_METRICS))
    #: per-run figures (the paper's PNGs) and replay.html: off by default.
    figures: bool = False
    replay: bool = False
    unstable: UnstableSection = field(default_factory=UnstableSection)
    bound: BoundSection = field(default_factory=BoundSection)
    title: str = ""


FREE_SECTIONS = ("set", "grid", "zip")
SECTIONS = tuple(f.name for f in dataclasses.fields(SweepFile)) + FREE_SECTIONS


def is_number(v) -> bool:
    """An int or float, not a bool."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def short(v) -> str:
    """A value as a compact label (lists of numbers without spaces)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(short(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ",".join(f"{k}:{short(x)}" for k, x in v.items()) + "}"
    return str(v)


def canonical(value):
    """JSON-able canonical form: numbers as floats (6 and 6.0 are one value)."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if is_number(value):
        return float(value)
    if isinstance(value, (list, tuple)):
        return [canonical(v) for v in value]
    if isinstance(value, dict):
        return {str(k): canonical(v) for k, v in value.items()}
    raise SweepError(f"value {value!r} of type {type(value).__name__} is not allowed; "
                     "allowed: YAML numbers, strings, booleans, lists and mappings")


def _runs_on_its_defaults(factory) -> bool:
    """Whether a law runs with no ``law_settings`` of its own (the oracle does not: it
    must state the tracker it assumes)."""
    schema = settings_schema(factory)
    validate = getattr(factory, "validate_settings", None)
    if schema is None or validate is None:
        return True
    try:
        validate(schema(), "law_settings", Scenario())
    except ScenarioError:
        return False
    return True


def _every_value(key: str) -> list | None:
    """What ``"*"`` stands for in a grid: every allowed value of ``key`` (for
    ``controller``: every law of the REGISTRY that runs on its default settings)."""
    if key == "controller":
        return [name for name, factory in REGISTRY.items() if _runs_on_its_defaults(factory)]
    if key == "robot":
        return list(ROBOTS)
    return None


@dataclass
class Axis:
    """One varied dimension: a grid key, or the keys of ``zip`` together."""

    name: str
    keys: list[str]
    values: list  # grid: the values; zip: one tuple of values per row
    kind: str  # "grid" or "zip"

    @property
    def labels(self) -> list[str]:
        if self.kind == "grid":
            return [short(v) for v in self.values]
        return [", ".join(short(v) for v in row) for row in self.values]

    @property
    def numeric(self) -> bool:
        return self.kind == "grid" and all(is_number(v) for v in self.values)


@dataclass
class Sweep:
    """A loaded, checked sweep file."""

    path: Path
    spec: SweepFile
    scenario_path: Path
    set: dict
    axes: list[Axis]
    random_keys: list[str]

    @property
    def varied_keys(self) -> list[str]:
        keys = [k for a in self.axes for k in a.keys] + list(self.random_keys)
        return keys + (["sensor.seed"] if self.spec.seeds else [])


def _describe(tp) -> str:
    if dataclasses.is_dataclass(tp):
        return "a mapping with keys " + ", ".join(f.name for f in dataclasses.fields(tp))
    origin = typing.get_origin(tp)
    if origin is list:
        return "a list of " + _describe(typing.get_args(tp)[0]).removeprefix("a ")
    if origin is dict:
        return "a mapping of names to " + _describe(typing.get_args(tp)[1]).removeprefix("a ")
    return {float: "a number", int: "an integer", bool: "true or false",
            str: "a string"}.get(tp, str(tp))


def _check_typed(value, tp, where: str) -> None:
    """Raise SweepError naming ``where`` if plain YAML data ``value`` does not fit ``tp``."""
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise SweepError(f"{where}: expected {_describe(tp)}; got {value!r}")
        hints = typing.get_type_hints(tp)
        for key, sub in value.items():
            if key not in hints:
                raise SweepError(f"{where}.{key}: unknown key; allowed keys here: "
                                 + ", ".join(hints))
            _check_typed(sub, hints[key], f"{where}.{key}")
        return
    origin = typing.get_origin(tp)
    if origin in (list, dict):
        kind = list if origin is list else dict
        if not isinstance(value, kind):
            raise SweepError(f"{where}: expected {_describe(tp)}; got {value!r}")
        inner = typing.get_args(tp)[-1]
        items = enumerate(value) if kind is list else value.items()
        for k, sub in items:
            _check_typed(sub, inner, f"{where}[{k}]" if kind is list else f"{where}.{k}")
        return
    ok = {float: is_number, int: lambda v: isinstance(v, int) and not isinstance(v, bool),
          bool: lambda v: isinstance(v, bool), str: lambda v: isinstance(v, str)}[tp](value)
    if not ok:
        raise SweepError(f"{where}: expected {_describe(tp)}; got {value!r}")


def _find_scenario(text: str, sweep_dir: Path) -> Path:

    for candidate in (sweep_dir / text, Path(text), DIAGRAMS_DIR / text):
        if candidate.is_file():
            return candidate.resolve()
    raise SweepError(f"scenario: file {text!r} not found (relative to {sweep_dir} or the "
                     "working folder); the scenarios are: "
                     + ", ".join(p.name for p in list_scenarios()))


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file (its structure; the scenarios are checked by
    :func:`rcm_drake.studies.sweep.plan.plan_runs`). Raises SweepError naming the
    section and key."""
    path = Path(path)
    if not path.is_file():
        raise SweepError(f"sweep file {str(path)!r} not found; allowed: a YAML file "
                         "(see diagrams/sweeps/)")
    try:
        raw = yaml_load_data(path.read_text(encoding="utf-8"))
    except Exception as e:  # noqa: BLE001 - a YAML syntax error, reported as ours
        raise SweepError(f"sweep file {str(path)!r} is not valid YAML: "
                         + " ".join(str(e).split())) from None
    try:
        return _load(path, raw)
    except SweepError as e:
        raise SweepError(f"{path.name}: {e}") from None


def _load(path: Path, raw) -> Sweep:
    if not isinstance(raw, dict):
        raise SweepError("expected a mapping with keys " + ", ".join(SECTIONS))
    for key in raw:
        if key not in SECTIONS:
            raise SweepError(f"{key}: unknown key; allowed keys here: {', '.join(SECTIONS)}")
    free = {name: raw.pop(name, None) or {} for name in FREE_SECTIONS}
    for name, section in free.items():
        if not isinstance(section, dict):
            raise SweepError(f"{name}: expected a mapping of dotted scenario keys to "
                             f"values; got {section!r}")
    if "scenario" not in raw:
        raise SweepError("scenario: missing; allowed: the base scenario file (relative "
                         "to the sweep file, or a path)")
    _check_typed(raw, SweepFile, "sweep")
    spec = yaml_load_typed(schema=SweepFile, data=yaml_dump(raw))
    scenario_path = _find_scenario(spec.scenario, path.parent)

    seen = {}
    for name in FREE_SECTIONS + ("random",):
        keys = free[name] if name != "random" else spec.random.keys
        for key in keys:
            if key in seen:
                raise SweepError(f"{name}.{key}: already set in {seen[key]}; allowed: each "
                                 "key in one section")
            seen[key] = name
    if spec.seeds and "sensor.seed" in seen:
        raise SweepError(f"{seen['sensor.seed']}.sensor.seed: set by seeds: as well; "
                         "allowed: one of the two")
    for i, s in enumerate(spec.seeds):
        if s < 0:
            raise SweepError(f"seeds[{i}] = {s} is not allowed; allowed: integers >= 0")
    if len(set(spec.seeds)) != len(spec.seeds):
        raise SweepError(f"seeds = {spec.seeds} is not allowed; allowed: distinct integers")

    axes = []
    for key, values in free["grid"].items():
        if values == "*":
            values = _every_value(key)
            if values is None:
                raise SweepError(f"grid.{key}: '*' (every allowed value) is not known for "
                                 "this key; allowed: a list of values, or '*' for "
                                 "controller, robot")
        if not isinstance(values, list) or not values:
            raise SweepError(f"grid.{key}: expected a non-empty list of values; got {values!r}")
        _no_duplicates(f"grid.{key}", values)
        axes.append(Axis(name=key, keys=[key], values=list(values), kind="grid"))
    if free["zip"]:
        lengths = {key: len(v) if isinstance(v, list) else None for key, v in free["zip"].items()}
        for key, n in lengths.items():
            if not n:
                raise SweepError(f"zip.{key}: expected a non-empty list of values; "
                                 f"got {free['zip'][key]!r}")
        if len(set(lengths.values())) != 1:
            raise SweepError("zip: lists of different lengths "
                             + ", ".join(f"{k}: {n}" for k, n in lengths.items())
                             + "; allowed: lists of one length (the keys vary together)")
        keys = list(free["zip"])
        rows = [tuple(free["zip"][k][i] for k in keys) for i in range(next(iter(lengths.values())))]
        _no_duplicates("zip", rows)
        axes.append(Axis(name=" + ".join(keys), keys=keys, values=rows, kind="zip"))
    r = spec.random
    if r.n < 0 or (r.n > 0) != bool(r.keys):
        raise SweepError(f"random: n = {r.n} with {len(r.keys)} key(s) is not allowed; "
                         "allowed: n >= 1 with at least one key, or no random section")
    if r.seed < 0:
        raise SweepError(f"random.seed = {r.seed} is not allowed; allowed: an integer >= 0")
    for key, d in r.keys.items():
        _check_distribution(f"random.keys.{key}", d)
    u = spec.unstable
    for name in ("joint_speed_factor", "rcm_error_mm", "port_force_N"):
        v = getattr(u, name)
        if not v > 0:  # inf allowed (never), NaN not
            raise SweepError(f"unstable.{name} = {v!r} is not allowed; allowed: a number > 0 "
                             "(.inf: never)")
    b = spec.bound
    if b.factor and not (math.isfinite(b.factor) and b.factor > 0 and b.limit > 0
                         and math.isfinite(b.limit)):
        raise SweepError(f"bound: factor {b.factor!r}, limit {b.limit!r} is not allowed; "
                         "allowed: factor > 0 and limit > 0 (x * y * factor = limit)")
    if b.factor and not (len(axes) >= 2 and axes[0].numeric and axes[1].numeric):
        raise SweepError("bound: needs the first two grid keys to be numbers (x and y of "
                         "the heatmap)")
    return Sweep(path=path.resolve(), spec=spec, scenario_path=scenario_path,
                 set=dict(free["set"]), axes=axes, random_keys=sorted(r.keys))


def _no_duplicates(where, values):
    canon = [json.dumps(canonical(v), sort_keys=True) for v in values]
    if len(set(canon)) != len(canon):
        raise SweepError(f"{where}: a value is listed twice; allowed: distinct values")


def _check_distribution(where: str, d: Distribution) -> None:
    given = [(name, getattr(d, name)) for name in ("uniform", "loguniform", "normal")
             if getattr(d, name)]
    if len(given) != 1 or len(given[0][1]) != 2 or not all(map(math.isfinite, given[0][1])):
        raise SweepError(f"{where}: expected one of uniform: [low, high], loguniform: "
                         "[low, high], normal: [mean, std] (finite numbers)")
    name, (a, b) = given[0]
    if name == "uniform" and not a < b:
        raise SweepError(f"{where}.uniform = {[a, b]} is not allowed; allowed: low < high")
    if name == "loguniform" and not 0 < a < b:
        raise SweepError(f"{where}.loguniform = {[a, b]} is not allowed; allowed: 0 < low < high")
    if name == "normal" and not b >= 0:
        raise SweepError(f"{where}.normal = {[a, b]} is not allowed; allowed: std >= 0")
