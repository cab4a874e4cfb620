"""``rcm-drake sweep``: a sweep or Monte Carlo study on Dask (rcm_drake.studies.sweep)."""
import argparse

from rcm_drake.studies.sweep import run_sweep

__all__ = ["SWEEP_HELP", "add_parsers", "sweep_command"]

SWEEP_HELP = """\
Run a sweep or Monte Carlo study: every combination of the sweep file's grid,
zip, random samples and seeds, each an ordinary run folder DIR/runs/<id>/
(id: a hash of the run's parameters). Writes DIR/results.csv (one row per
run: id, the varied keys, status ok|failed|unstable, error, flattened
metrics), DIR/summary.md, DIR/<metric>.png figures and the report page
DIR/index.html. A second call skips complete runs and re-runs missing or
failed ones. Every run is validated before any starts.

Runs on a local Dask cluster of --workers processes (default: one per core),
or on an existing Dask scheduler (--scheduler tcp://host:8786; DIR must be
on a file system the workers share). See docs/sweeps.md.
"""


def sweep_command(args) -> int:
    """0 when every run is ok or unstable, 1 if any failed, 130 when interrupted."""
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


def add_parsers(sub) -> None:
    """Register sweep on the command's subparsers."""
    parser = sub.add_parser("sweep", help="sweeps and Monte Carlo studies on Dask",
                            description=SWEEP_HELP,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweep_file", help="sweep YAML file (e.g. diagrams/sweeps/*.yaml)")
    parser.add_argument("--out", required=True, help="output directory (created; resumable)")
    parser.add_argument("--workers", type=int, default=None,
                        help="local worker processes (default: one per core)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="address of an existing Dask scheduler instead of a local cluster")
    parser.add_argument("--quiet", action="store_true", help="no progress display")
    parser.set_defaults(fn=sweep_command)
