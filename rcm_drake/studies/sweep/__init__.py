"""Sweeps and Monte Carlo studies (``rcm-drake sweep``) on Dask ``distributed``.

One module per step, each importing only the ones before it:

- :mod:`~rcm_drake.studies.sweep.spec`: the sweep file (dataclasses, loading, checks);
- :mod:`~rcm_drake.studies.sweep.plan`: the runs (grid x zip x random x seeds), their
  ids and overrides, every scenario validated before any run starts, what is done;
- :mod:`~rcm_drake.studies.sweep.results`: a run's metrics as a row, results.csv,
  summary.md;
- :mod:`~rcm_drake.studies.sweep.figures`: the figures and the report (index.html);
- :mod:`~rcm_drake.studies.sweep.execute`: one run on a worker, the Dask cluster or
  scheduler, progress, and :func:`run_sweep`.

A bad sweep file, key or value raises :class:`SweepError` (a ScenarioError: the CLI
prints one line and exits 2). The cost of the machinery is measured by
:mod:`rcm_drake.studies.sweep_bench`. See docs/sweeps.md.
"""
from rcm_drake.studies.sweep.execute import (
    RunTask,
    SweepOutcome,
    classify,
    execute_run,
    run_sweep,
    sweep_metrics,
)
from rcm_drake.studies.sweep.figures import write_report
from rcm_drake.studies.sweep.plan import MARKER, RunSpec, expand, override_text, plan_runs, run_id
from rcm_drake.studies.sweep.results import WALL_TIME_FIELDS, flatten_metrics
from rcm_drake.studies.sweep.spec import (
    Axis,
    BoundSection,
    Distribution,
    RandomSection,
    Sweep,
    SweepError,
    SweepFile,
    UnstableSection,
    load_sweep,
)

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
    "RunTask",
    "execute_run",
    "classify",
    "sweep_metrics",
    "flatten_metrics",
    "SweepOutcome",
    "run_sweep",
    "write_report",
    "MARKER",
    "WALL_TIME_FIELDS",
]
