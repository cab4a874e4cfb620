"""The runs of a sweep: the grid, zip rows, random samples and seeds expanded into
runs, each with its id and ``--set`` overrides; every run's scenario validated
before any starts; and which runs are complete on disk already.

The runs are the product grid x zip rows x random samples x seeds, in that order
(the last factor varies fastest). A run's id is a hash of its canonical override
set (``set`` plus its own values), so it does not depend on the order of the
keys in the file nor on where the run falls in the list: adding a grid value
keeps the ids of the runs already done.

A run folder ``DIR/runs/<id>/`` is complete when it holds the completion marker
:data:`MARKER` (written last by the worker, see
:func:`rcm_drake.studies.sweep.execute.execute_run`).
"""

import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rcm_drake.core.checks import ScenarioError
from rcm_drake.scenario import load_scenario
from rcm_drake.studies.sweep.spec import RandomSection, Sweep, SweepError, canonical, short

__all__ = ["MARKER", "RunSpec", "run_id", "override_text", "expand", "plan_runs",
           "scenario_digest", "read_marker", "done_record"]

#: The completion marker of a run folder, written last.
MARKER = "sweep_run.json"


@dataclass
class RunSpec:
    """One run of a sweep: its id, the values it varies and its overrides."""

    id: str
    params: dict  # varied key -> value, in the sweep's column order
    overrides: list[str]  # "key=value" (YAML), set first
    coords: tuple  # index along each Axis
    replicate: int  # index over random samples x seeds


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


def run_id(overrides: dict) -> str:
    """The id of a run: 10 hex digits of the SHA-256 of its canonical override set
    (sorted keys, numbers as floats)."""
    text = json.dumps(canonical(overrides), sort_keys=True, separators=(",", ":"),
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
# What is done already
# --------------------------------------------------------------------------------------
def scenario_digest(scenario_yaml: str) -> str:
    """16 hex digits of the SHA-256 of a resolved scenario's YAML: a run folder is
    reused only for the same scenario."""
    return hashlib.sha256(scenario_yaml.encode()).hexdigest()[:16]


def read_marker(folder: Path) -> dict | None:
    """The completion marker of a run folder, or None if it has none (incomplete)."""
    try:
        return json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return None


def done_record(runs_dir: Path, run: RunSpec, scenario_yaml: str,
                statuses: tuple | None = ("ok", "unstable")) -> dict | None:
    """The record of ``run`` if ``runs_dir/<id>/`` is complete for this very scenario
    (and, unless ``statuses`` is None, has one of ``statuses``): its marker with the
    run's current params (the file may split the same overrides differently now).
    None if the run is to be run."""
    marker = read_marker(Path(runs_dir) / run.id)
    if (marker and (statuses is None or marker.get("status") in statuses)
            and marker.get("scenario_digest") == scenario_digest(scenario_yaml)):
        return dict(marker, params=run.params)
    return None
