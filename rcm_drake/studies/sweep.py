"""Sweeps and Monte Carlo studies (``rcm-drake sweep``) on Dask ``distributed``.

A sweep file names a base scenario and what to vary::

    scenario: ../breathing_iiwa.yaml     # relative to the sweep file, or a path
    set: {duration_s: 6}                 # overrides for every run (as --set)
    grid:                                # full factorial, any dotted scenario key
      gains.K_adm: [0.05, 0.1, 0.2]
      controller: "*"                    # "*": every entry of the law REGISTRY
    zip:                                 # keys varied together (equal lengths)
      environment.K_env: [[250, 250, 250], [1000, 1000, 1000]]
    random: {n: 20, seed: 1, keys: {trocar_motion.amplitude_m: {uniform: [0.005, 0.015]}}}
    seeds: [0, 1, 2]                     # each combination once per sensor.seed

The runs are the product grid x zip rows x random samples x seeds, in that order
(the last factor varies fastest). A run's id is a hash of its canonical override
set (``set`` plus its own values), so it does not depend on the order of the
keys in the file nor on where the run falls in the list: adding a grid value
keeps the ids of the runs already done.

Every run's scenario is built and validated (:func:`load_scenario`) before any
run starts; a bad key or value raises :class:`SweepError` (a ScenarioError: the
CLI prints one line and exits 2).

Each run is an ordinary run folder ``DIR/runs/<id>/`` (scenario.yaml,
signals.npz, metrics.json, diagram.dot; figures and replay only if asked). A
worker writes it into ``DIR/runs/.tmp-<id>-<nonce>/``, writes the completion
marker ``sweep_run.json`` last (atomically, by rename) and then renames the
folder to its id, so a folder under its id is always complete. ``--out`` must
therefore be a folder the workers can write (on a cluster: a shared file
system).

Status of a run (``status`` in results.csv): ``failed`` if it raised (the
message is in ``error``, the traceback in the folder's error.txt);
``unstable`` if it ran but diverged, detected by (:class:`UnstableSection`)
any non-finite computed signal, a robot joint speed beyond
``joint_speed_factor`` x that joint's velocity limit (the IK never commands
more, so only an oscillating servo gets there), the peak RCM error above
``rcm_error_mm`` or the peak true port force above ``port_force_N``;
else ``ok``.

Execution: a Dask ``LocalCluster`` of worker processes (one thread each) by
default, or an existing scheduler (``--scheduler tcp://host:8786``, e.g. a
dask-jobqueue SLURMCluster's). Runs are submitted with ``retries=1`` and the
embedded scheduler allows one worker death per run (a run whose worker dies
twice is a ``failed`` row). Seeds come from the sweep file only, so metrics do
not depend on the number or kind of workers.
"""

import dataclasses
import hashlib
import itertools
import json
import math
import os
import shutil
import signal
import sys
import threading
import time
import traceback
import typing
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump, yaml_load_data, yaml_load_typed

from rcm_drake.analysis.metrics import _clean, contact_mask
from rcm_drake.control.laws import REGISTRY
from rcm_drake.core.checks import ScenarioError
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.plant.robots import ROBOTS
from rcm_drake.scenario import DIAGRAMS_DIR, dump_scenario, list_scenarios, load_scenario
from rcm_drake.studies.sweep_figures import short, write_report

__all__ = [
    "SweepError",
    "Distribution",
    "RandomSection",
    "UnstableSection",
    "BoundSection",
    "SweepFile",
    "Sweep",
    "Axis",
    "RunSpec",
    "load_sweep",
    "expand",
    "run_id",
    "override_text",
    "plan_runs",
    "execute_run",
    "classify",
    "flatten_metrics",
    "run_sweep",
    "sweep_command",
    "bench_sweep",
    "sweep_bench_lines",
    "MARKER",
    "WALL_TIME_FIELDS",
]

#: The completion marker of a run folder, written last.
MARKER = "sweep_run.json"
#: Fields that measure the machine, not the run: left out when comparing runs.
WALL_TIME_FIELDS = ("wall_s", "real_time_factor", "run_wall_s")
#: The columns summary.md and the figures show unless the sweep file says.
DEFAULT_METRICS = ["rcm_error_mm.steady_max", "port_force_N.steady_max"]


class SweepError(ScenarioError):
    """A sweep file that cannot be used; the message names the section and key."""


# --------------------------------------------------------------------------------------
# The sweep file
# --------------------------------------------------------------------------------------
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


def _every_value(key: str) -> list | None:
    """What ``"*"`` stands for in a grid: every allowed value of ``key``."""
    if key == "controller":
        return list(REGISTRY)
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
        return self.kind == "grid" and all(_is_number(v) for v in self.values)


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


@dataclass
class RunSpec:
    """One run of a sweep: its id, the values it varies and its overrides."""

    id: str
    params: dict  # varied key -> value, in the sweep's column order
    overrides: list[str]  # "key=value" (YAML), set first
    coords: tuple  # index along each Axis
    replicate: int  # index over random samples x seeds


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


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
    ok = {float: _is_number, int: lambda v: isinstance(v, int) and not isinstance(v, bool),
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
    :func:`plan_runs`). Raises SweepError naming the section and key."""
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
    canon = [json.dumps(_canonical(v), sort_keys=True) for v in values]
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


def _samples(r: RandomSection) -> list[dict]:
    rng = np.random.default_rng(r.seed)
    columns = {}
    for key in sorted(r.keys):
        d = r.keys[key]
        if d.uniform:
            x = rng.uniform(d.uniform[0], d.uniform[1], r.n)
        elif d.loguniform:
            x = np.exp(rng.uniform(math.log(d.loguniform[0]), math.log(d.loguniform[1]), r.n))
        else:
            x = rng.normal(d.normal[0], d.normal[1], r.n)
        columns[key] = [float(f"{v:.10g}") for v in x]
    return [{k: columns[k][i] for k in columns} for i in range(r.n)]


# --------------------------------------------------------------------------------------
# Expansion and ids
# --------------------------------------------------------------------------------------
def _canonical(value):
    """JSON-able canonical form: numbers as floats (6 and 6.0 are one value)."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if _is_number(value):
        return float(value)
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    raise SweepError(f"value {value!r} of type {type(value).__name__} is not allowed; "
                     "allowed: YAML numbers, strings, booleans, lists and mappings")


def run_id(overrides: dict) -> str:
    """The id of a run: 10 hex digits of the SHA-256 of its canonical override set
    (sorted keys, numbers as floats)."""
    text = json.dumps(_canonical(overrides), sort_keys=True, separators=(",", ":"),
                      allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def _yaml(value) -> str:
    """``value`` as YAML flow text that Drake's YAML reader reads back as the same
    value (floats always with a dot: YAML 1.1 reads 1e-05 as a string)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return ".nan"
        if math.isinf(value):
            return ".inf" if value > 0 else "-.inf"
        text = repr(value)
        if "e" in text and "." not in text:
            mantissa, exponent = text.split("e")
            text = f"{mantissa}.0e{exponent}"
        return text
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_yaml(v)}" for k, v in value.items()) + "}"
    raise SweepError(f"value {value!r} is not allowed; allowed: YAML data")


def override_text(key: str, value) -> str:
    """``key=value`` as ``--set`` takes it."""
    return f"{key}={_yaml(value)}"


def expand(sweep: Sweep) -> list[RunSpec]:
    """Every run of the sweep, in order: grid (last key fastest) x zip rows x random
    samples x seeds."""
    samples = _samples(sweep.spec.random) if sweep.spec.random.n else [{}]
    seeds = sweep.spec.seeds or [None]
    runs = []
    for coords in itertools.product(*(range(len(a.values)) for a in sweep.axes)):
        varied = {}
        for axis, i in zip(sweep.axes, coords):
            row = axis.values[i] if axis.kind == "zip" else (axis.values[i],)
            varied.update(zip(axis.keys, row))
        for r, (sample, seed) in enumerate(itertools.product(samples, seeds)):
            params = dict(varied)
            params.update(sample)
            if seed is not None:
                params["sensor.seed"] = seed
            overrides = dict(sweep.set)
            overrides.update(params)
            runs.append(RunSpec(id=run_id(overrides), params=params,
                                overrides=[override_text(k, v) for k, v in overrides.items()],
                                coords=coords, replicate=r))
    ids = [r.id for r in runs]
    if len(set(ids)) != len(ids):  # only if two runs have the same overrides
        raise SweepError("two runs have the same parameters; allowed: distinct runs")
    return runs


def plan_runs(sweep: Sweep, runs: list[RunSpec]) -> list:
    """Build and validate every run's Scenario before any run starts. Returns the
    scenarios; raises SweepError naming the sweep section of the bad key."""

    section = {k: "set" for k in sweep.set}
    for axis in sweep.axes:
        section.update({k: axis.kind for k in axis.keys})
    section.update({k: "random" for k in sweep.random_keys})
    section["sensor.seed"] = "seeds"
    scenarios = []
    for run in runs:
        try:
            scenarios.append(load_scenario(sweep.scenario_path, overrides=run.overrides))
        except ScenarioError as e:
            msg = str(e).removeprefix("--set ")
            key = max((k for k in section if msg.startswith(k)), key=len, default=None)
            where = section[key] if key else "run " + run.id + " (" + ", ".join(
                f"{k}={short(v)}" for k, v in run.params.items()) + ")"
            raise SweepError(f"{sweep.path.name}: {where}: {msg}") from None
    return scenarios


# --------------------------------------------------------------------------------------
# One run (on a worker)
# --------------------------------------------------------------------------------------
@dataclass
class RunTask:
    """What a worker needs for one run; plain data, pickled to the worker."""

    id: str
    params: dict
    #: the validated scenario, fully resolved, as YAML (dump_scenario): plain text,
    #: so that nothing of Drake's needs pickling and any worker can read it
    scenario_yaml: str
    runs_dir: str
    figures: bool
    replay: bool
    unstable: UnstableSection


def flatten_metrics(metrics: dict, prefix: str = "") -> dict:
    """Nested metrics -> ``{"rcm_error_mm.steady_max": x, ...}``: numbers, booleans
    and strings; lists become counts (``events`` -> ``n_events``) except
    ``non_finite_signals`` (joined with ';'); None stays None."""
    out = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten_metrics(value, name + "."))
        elif value is None and key == "contact":  # no tip contact in the run
            continue
        elif isinstance(value, list):
            if key == "non_finite_signals":
                out[name] = ";".join(value)
            elif key == "events":
                out[f"{prefix}n_events"] = len(value)
        else:
            out[name] = value
    return out


def _joint_speed(signals, loop) -> tuple[float, str, float, float]:
    """max_i |v_i| / limit_i over the run, with the joint's name, speed and limit."""
    plant = loop.station.control_plant
    robot = loop.station.control_handles.robot
    upper = plant.GetVelocitiesFromArray(robot, plant.GetVelocityUpperLimits())
    lower = plant.GetVelocitiesFromArray(robot, plant.GetVelocityLowerLimits())
    limit = np.minimum(upper, -lower)
    joints = sorted((plant.get_joint(j) for j in plant.GetJointIndices(robot)
                     if plant.get_joint(j).num_velocities() == 1),
                    key=lambda j: j.velocity_start())
    speed = np.max(np.abs(np.asarray(signals["v"], dtype=float)), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(np.isfinite(limit), speed / limit, 0.0)
    i = int(np.nanargmax(ratio)) if np.any(np.isfinite(ratio)) else 0
    return float(ratio[i]), joints[i].name(), float(speed[i]), float(limit[i])


def sweep_metrics(signals, scenario) -> dict:
    """Metrics a study needs beyond metrics.json, from the run's signals:

    ``wrong_case_fraction``: fraction of samples whose case is not the true one
    (2 while a scripted tip force acts, else 1); ``wrong_case_informative_fraction``:
    the same over the samples whose lateral force is at least
    ``estimator.min_lateral_force_N`` (below it gamma_hat says nothing)."""

    case = np.asarray(signals["case"]).ravel()
    truth = np.where(contact_mask(signals), 2.0, 1.0)
    wrong = case != truth
    informative = (np.asarray(signals["lateral_force"]).ravel()
                   >= scenario.estimator.min_lateral_force_N)
    return {"wrong_case_fraction": float(wrong.mean()),
            "wrong_case_informative_fraction":
                float(wrong[informative].mean()) if informative.any() else None}


def classify(metrics: dict, joint_speed: tuple, unstable: UnstableSection) -> tuple[str, str]:
    """``("ok", "")`` or ``("unstable", reasons)`` for a completed run."""
    reasons = []
    if not metrics.get("nan_free", True):
        reasons.append("non-finite signals: " + ", ".join(metrics.get("non_finite_signals", [])))
    ratio, name, speed, limit = joint_speed
    if not ratio <= unstable.joint_speed_factor:
        reasons.append(f"joint {name} speed {speed:.3g} rad/s > {unstable.joint_speed_factor:g}"
                       f" x its limit {limit:.3g} rad/s")
    for key, bound, unit in (("rcm_error_mm", unstable.rcm_error_mm, "mm"),
                             ("port_force_N", unstable.port_force_N, "N")):
        peak = metrics[key]["max"]
        if peak is None or not peak <= bound:
            reasons.append(f"peak {key} {peak if peak is None else f'{peak:.3g}'} {unit} "
                           f"> {bound:g} {unit}")
    return ("unstable", "; ".join(reasons)) if reasons else ("ok", "")


def _write_json_atomic(path: Path, data: dict) -> None:
    part = path.with_name(path.name + ".part")
    part.write_text(json.dumps(data, indent=1, allow_nan=False, default=str) + "\n")
    os.replace(part, path)


def _digest(scenario_yaml: str) -> str:
    return hashlib.sha256(scenario_yaml.encode()).hexdigest()[:16]


def execute_run(task: RunTask) -> dict:
    """Run one scenario into ``runs_dir/<id>/`` (via a temporary folder renamed when
    complete) and return its completion marker: id, params, status, error, the
    flattened metrics (with :func:`sweep_metrics` and ``joint_speed_ratio_max``)."""

    t0 = time.perf_counter()
    runs_dir = Path(task.runs_dir)
    tmp = runs_dir / f".tmp-{task.id}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir(parents=True)
    marker = dict(id=task.id, params=task.params, scenario_digest=_digest(task.scenario_yaml),
                  status="failed", error="", metrics={})
    try:
        scenario = load_scenario(data=task.scenario_yaml)
        result = run_scenario(scenario, out_dir=tmp, figures=task.figures, replay=task.replay)
        speed = _joint_speed(result.signals, result.loop)
        metrics = flatten_metrics(result.metrics)
        metrics.update(sweep_metrics(result.signals, scenario))
        metrics["joint_speed_ratio_max"] = speed[0]
        marker["status"], marker["error"] = classify(result.metrics, speed, task.unstable)
        marker["metrics"] = metrics
    except Exception as e:  # noqa: BLE001 - failure isolation: a run that raises is a row
        marker["error"] = " ".join(f"{type(e).__name__}: {e}".split())
        (tmp / "error.txt").write_text(traceback.format_exc())
    marker["run_wall_s"] = time.perf_counter() - t0
    marker["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    marker = _clean(marker)
    _write_json_atomic(tmp / MARKER, marker)
    final = runs_dir / task.id
    if final.exists():
        shutil.rmtree(final)
    os.rename(tmp, final)
    return marker


def _read_marker(folder: Path) -> dict | None:
    try:
        return json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return None


# --------------------------------------------------------------------------------------
# Execution
# --------------------------------------------------------------------------------------
@dataclass
class SweepOutcome:
    out_dir: Path
    records: list  # one marker per run with a result, in plan order
    ran: list  # ids run by this call
    skipped: list  # ids complete before this call
    interrupted: bool
    timings: dict


class _Progress:
    """One status line on stderr (rewritten in place on a terminal, one line per
    finished run otherwise)."""

    def __init__(self, total: int, todo: int, enabled: bool):
        self.total, self.todo, self.enabled = total, todo, enabled
        self.counts = {"ok": 0, "unstable": 0, "failed": 0}
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty()

    def update(self, record: dict) -> None:
        self.counts[record["status"]] = self.counts.get(record["status"], 0) + 1
        if not self.enabled:
            return
        done = sum(self.counts.values())
        elapsed = time.perf_counter() - self.t0
        left = elapsed / done * (self.todo - done)
        text = (f"sweep: {done}/{self.todo} runs  ok {self.counts['ok']}  unstable "
                f"{self.counts['unstable']}  failed {self.counts['failed']}  "
                f"{_clock(elapsed)} elapsed, ~{_clock(left)} left")
        if self.tty:
            sys.stderr.write("\r" + text.ljust(100) + ("\n" if done == self.todo else ""))
        else:
            params = ", ".join(f"{k}={short(v)}" for k, v in record["params"].items())
            sys.stderr.write(f"{text}  [{record['id']} {record['status']}: {params}]\n")
        sys.stderr.flush()

    def finish(self) -> None:
        if self.enabled and self.tty and sum(self.counts.values()) < self.todo:
            sys.stderr.write("\n")


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 60}:{seconds % 60:02d}"


def _start_client(workers: int | None, scheduler: str | None):
    """A Dask client: on ``scheduler`` if given, else on a new LocalCluster of
    ``workers`` processes with one thread each. Returns (client, cluster or None)."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as e:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({e}); allowed: the "
                             "address of a running Dask scheduler, e.g. tcp://host:8786") from None
    # One worker death per run is retried; a second one makes the run a failed row.
    dask.config.set({"distributed.scheduler.allowed-failures": 1})
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _term_as_interrupt():
    """SIGTERM (a batch system's stop, ``kill``) ends the sweep as Ctrl-C does.
    Returns the previous handler (None off the main thread, where signals cannot
    be handled)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, interrupt)


def run_sweep(sweep_path, out_dir, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True) -> SweepOutcome:
    """Validate every run, run the missing or failed ones on Dask, and write
    DIR/results.csv, DIR/summary.md and the figures DIR/<metric>.png. Ctrl-C (or
    SIGTERM) cancels the runs, stops the local workers and leaves only complete
    run folders."""
    from distributed import as_completed

    t_start = time.perf_counter()
    sweep = load_sweep(sweep_path)
    runs = expand(sweep)
    scenarios = plan_runs(sweep, runs)
    if workers is not None and workers < 1:
        raise SweepError(f"--workers {workers} is not allowed; allowed: an integer >= 1")
    if workers is not None and scheduler:
        raise SweepError("--workers with --scheduler is not allowed; allowed: one of them "
                         "(the scheduler's cluster has its own workers)")
    out_dir = Path(out_dir)
    runs_dir = out_dir / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    for stale in runs_dir.glob(".tmp-*"):  # left by a worker killed mid-run
        shutil.rmtree(stale, ignore_errors=True)
    shutil.copyfile(sweep.path, out_dir / "sweep.yaml")


    texts = [dump_scenario(s) for s in scenarios]
    records, todo = {}, []
    for run, text in zip(runs, texts):
        marker = _read_marker(runs_dir / run.id)
        if (marker and marker.get("status") in ("ok", "unstable")
                and marker.get("scenario_digest") == _digest(text)):
            # same overrides; the file may split them differently now
            records[run.id] = dict(marker, params=run.params)
        else:
            todo.append(RunTask(id=run.id, params=run.params, scenario_yaml=text,
                                runs_dir=str(runs_dir.resolve()), figures=sweep.spec.figures,
                                replay=sweep.spec.replay, unstable=sweep.spec.unstable))
    skipped = list(records)
    timings = dict(validate_s=time.perf_counter() - t_start)
    if progress:
        print(f"sweep: {sweep.path.name}: {len(runs)} runs, {len(skipped)} complete "
              f"already, {len(todo)} to run", file=sys.stderr)
    interrupted = False
    ran = []
    if todo:
        t0 = time.perf_counter()
        client, cluster = _start_client(workers, scheduler)
        timings["cluster_start_s"] = time.perf_counter() - t0
        if progress:
            n = len(client.scheduler_info().get("workers", {}))
            print(f"sweep: on {'scheduler ' + scheduler if scheduler else 'a local cluster'}"
                  f" with {n} worker(s)", file=sys.stderr)
        bar = _Progress(len(runs), len(todo), progress)
        futures = {}
        t1 = time.perf_counter()
        previous = _term_as_interrupt()
        try:
            for task in todo:
                futures[client.submit(execute_run, task, key=f"rcm-run-{task.id}",
                                      retries=1, pure=False)] = task
            for future in as_completed(futures):
                task = futures[future]
                try:
                    record = future.result()
                except Exception as e:  # noqa: BLE001 - a dead worker (twice) is a row
                    record = dict(id=task.id, params=task.params, status="failed",
                                  error=" ".join(f"{type(e).__name__}: {e}".split()),
                                  metrics={})
                records[task.id] = record
                ran.append(task.id)
                bar.update(record)
        except KeyboardInterrupt:
            interrupted = True
            bar.finish()
            print("sweep: interrupted: cancelling the runs and stopping the workers",
                  file=sys.stderr)
            client.cancel(list(futures), force=True)
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
            timings["execute_s"] = time.perf_counter() - t1
            t2 = time.perf_counter()
            client.close()
            if cluster is not None:
                cluster.close()
                for stale in runs_dir.glob(".tmp-*"):
                    shutil.rmtree(stale, ignore_errors=True)
            timings["cluster_close_s"] = time.perf_counter() - t2
    for run, text in zip(runs, texts):  # complete on disk, result not received
        if run.id not in records:
            marker = _read_marker(runs_dir / run.id)
            if marker and marker.get("scenario_digest") == _digest(text):
                records[run.id] = dict(marker, params=run.params)
    ordered = [records[r.id] for r in runs if r.id in records]
    t3 = time.perf_counter()
    write_report(out_dir, sweep, runs, ordered, interrupted=interrupted)
    timings["report_s"] = time.perf_counter() - t3
    timings["total_s"] = time.perf_counter() - t_start
    return SweepOutcome(out_dir=out_dir, records=ordered, ran=ran, skipped=skipped,
                        interrupted=interrupted, timings=timings)


SWEEP_HELP = """\
Run a sweep or Monte Carlo study: every combination of the sweep file's grid,
zip, random samples and seeds, each an ordinary run folder DIR/runs/<id>/
(id: a hash of the run's parameters). Writes DIR/results.csv (one row per
run: id, the varied keys, status ok|failed|unstable, error, flattened
metrics), DIR/summary.md, DIR/<metric>.png figures and (with the report
module) DIR/index.html. A second call skips complete runs
and re-runs missing or failed ones. Every run is validated before any starts.

Runs on a local Dask cluster of --workers processes (default: one per core),
or on an existing Dask scheduler (--scheduler tcp://host:8786; DIR must be
on a file system the workers share). See docs/sweeps.md.
"""


def add_arguments(parser) -> None:
    parser.add_argument("sweep_file", help="sweep YAML file (e.g. diagrams/sweeps/*.yaml)")
    parser.add_argument("--out", required=True, help="output directory (created; resumable)")
    parser.add_argument("--workers", type=int, default=None,
                        help="local worker processes (default: one per core)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="address of an existing Dask scheduler instead of a local cluster")
    parser.add_argument("--quiet", action="store_true", help="no progress display")


def sweep_command(args) -> int:
    """``rcm-drake sweep``: 0 when every run is ok or unstable, 1 if any failed,
    130 when interrupted."""
    outcome = run_sweep(args.sweep_file, args.out, workers=args.workers,
                        scheduler=args.scheduler, progress=not args.quiet)
    counts = {s: sum(r["status"] == s for r in outcome.records) for s in ("ok", "unstable",
                                                                          "failed")}
    print(f"rcm-drake: sweep: {len(outcome.records)} runs ({len(outcome.ran)} run now, "
          f"{len(outcome.skipped)} complete before): ok {counts['ok']}, unstable "
          f"{counts['unstable']}, failed {counts['failed']}; {outcome.out_dir}/results.csv, "
          f"summary.md")
    if outcome.interrupted:
        return 130
    return 1 if counts["failed"] else 0


# --------------------------------------------------------------------------------------
# Cost (rcm-drake bench)
# --------------------------------------------------------------------------------------
def _spin(n: int) -> float:
    t0 = time.perf_counter()
    total = 0
    for i in range(n):
        total += i
    return time.perf_counter() - t0


def machine_parallelism(n: int = 20_000_000) -> float:
    """The speed-up this machine gives two CPU-bound processes over one (the ceiling of
    any 2-worker sweep): the same pure-Python loop run once alone, then twice at once
    in two processes; ``2 * t_alone / t_both``. 2.0 on two free physical cores."""
    import multiprocessing

    alone = _spin(n)
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(2) as pool:
        pool.map(_spin, [1000, 1000])  # start-up outside the timing
        t0 = time.perf_counter()
        pool.map(_spin, [n, n])
        both = time.perf_counter() - t0
    return 2.0 * alone / both


def bench_sweep(out_dir, quick: bool = False) -> dict:
    """What the sweep machinery costs, on the same runs: a sweep on a local cluster
    with 1 and with 2 workers (fresh folders, nothing skipped), and the same tasks
    run in this process one after the other (no Dask), interleaved.

    - speed-up = wall(1 worker) / wall(2 workers), walls from cluster start to
      cluster closed (summary and figures apart);
    - overhead per run = (wall(1 worker) - sum of the runs' own times measured
      inside the workers) / runs: the cluster's start and stop, the workers'
      imports, scheduling, the transfer of tasks and results, measured within
      one sweep (robust to the machine's load, unlike the difference of two
      sweeps' walls, also reported);
    - slowdown with 2 workers = mean run time with 2 workers / with 1: 1.0 when
      two cores are free; on a shared machine it says how much of the ideal 2x
      the machine allowed.
    """

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    n, duration = (4, 0.3) if quick else (8, 4.0)
    k_adm = [round(0.05 + 0.01 * i, 3) for i in range(n)]
    sweep_file = out_dir / "bench_sweep.yaml"
    sweep_file.write_text(
        f"scenario: {json.dumps(str(DIAGRAMS_DIR / 'breathing_iiwa.yaml'))}\n"
        f"set: {{duration_s: {duration}}}\ngrid: {{gains.K_adm: {k_adm}}}\n")
    sweep = load_sweep(sweep_file)
    runs = expand(sweep)

    texts = [dump_scenario(s) for s in plan_runs(sweep, runs)]
    rows = []
    for repeat in range(1 if quick else 2):
        row = {}
        for w in (1, 2):
            d = out_dir / f"workers{w}-{repeat}"
            shutil.rmtree(d, ignore_errors=True)
            outcome = run_sweep(sweep_file, d, workers=w, progress=False)
            t = outcome.timings
            row[f"workers{w}_s"] = t["cluster_start_s"] + t["execute_s"] + t["cluster_close_s"]
            row[f"workers{w}_cluster_start_s"] = t["cluster_start_s"]
            row[f"workers{w}_in_run_s"] = sum(r["run_wall_s"] for r in outcome.records)
        serial_dir = out_dir / f"serial-{repeat}" / "runs"
        shutil.rmtree(serial_dir.parent, ignore_errors=True)
        serial_dir.mkdir(parents=True)
        t0 = time.perf_counter()
        for run, text in zip(runs, texts):
            execute_run(RunTask(id=run.id, params=run.params, scenario_yaml=text,
                                runs_dir=str(serial_dir), figures=False, replay=False,
                                unstable=sweep.spec.unstable))
        row["serial_s"] = time.perf_counter() - t0
        row["speedup"] = row["workers1_s"] / row["workers2_s"]
        row["overhead_per_run_s"] = (row["workers1_s"] - row["workers1_in_run_s"]) / n
        row["slowdown_2_workers"] = row["workers2_in_run_s"] / row["workers1_in_run_s"]
        rows.append(row)
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    return dict(runs=n, sim_s_per_run=duration, repeats=len(rows), rows=rows,
                serial_s=med["serial_s"], workers1_s=med["workers1_s"],
                workers2_s=med["workers2_s"], speedup_2_over_1=med["speedup"],
                overhead_per_run_s=med["overhead_per_run_s"],
                overhead_vs_serial_per_run_s=(med["workers1_s"] - med["serial_s"]) / n,
                slowdown_2_workers=med["slowdown_2_workers"],
                cluster_start_s=med["workers1_cluster_start_s"], cpu_count=os.cpu_count(),
                machine_parallelism=machine_parallelism(2_000_000 if quick else 20_000_000),
                load_average=list(os.getloadavg()))


def sweep_bench_lines(r: dict) -> list[str]:
    """The bench.md section of :func:`bench_sweep`'s result."""
    return [
        "", f"## Sweeps on Dask ({r['runs']} runs of {r['sim_s_per_run']:g} s simulated, "
        f"{r['cpu_count']} cores, median of {r['repeats']}; load average at the end "
        f"{r['load_average'][0]:.1f}: the machine is shared, so walls are noisy)", "",
        "| measure | value |", "|---|---|",
        f"| sweep, local cluster, 1 worker (cluster start to stop) | {r['workers1_s']:.2f} s |",
        f"| sweep, local cluster, 2 workers | {r['workers2_s']:.2f} s |",
        f"| speed-up 2 workers / 1 (target >= 1.7) | {r['speedup_2_over_1']:.2f} |",
        f"| the machine's ceiling: two CPU-bound processes / one (2.0 on two free cores) "
        f"| {r.get('machine_parallelism', float('nan')):.2f} |",
        f"| a run's own time with 2 workers / with 1 (1.0: two free cores) "
        f"| {r['slowdown_2_workers']:.2f} |",
        f"| overhead per run: (1-worker wall - runs' own times) / runs (target <= 1 s) "
        f"| {r['overhead_per_run_s']:.2f} s |",
        f"| of which cluster start (once per sweep) | {r['cluster_start_s']:.2f} s |",
        f"| same runs in-process, one after the other | {r['serial_s']:.2f} s |",
        f"| (1-worker wall - in-process) / runs | {r['overhead_vs_serial_per_run_s']:.2f} s |",
    ]
