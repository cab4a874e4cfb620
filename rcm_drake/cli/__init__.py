"""The ``rcm-drake`` command. One module per group of subcommands, each owning its
parsers and help texts and calling the library:

- :mod:`~rcm_drake.cli.run`: ``run``, ``resolve``, ``list``;
- :mod:`~rcm_drake.cli.bench`: ``bench``;
- :mod:`~rcm_drake.cli.sweep`: ``sweep``;
- :mod:`~rcm_drake.cli.screenshot`: ``screenshot``;
- :mod:`~rcm_drake.cli.lcm`: ``sim-driver``, ``control``, ``from-log``, ``identify``
  and ``run --via-lcm`` (docs/lcm.md);
- :mod:`~rcm_drake.cli.franka`: ``franka-sim``, ``control --franka`` and
  ``run --via-franka-sim`` (docs/franka.md);
- :mod:`~rcm_drake.cli.soak`: ``soak`` (docs/soak.md).

Every command returns its exit status; a :class:`ScenarioError` (bad input) becomes
one line on stderr and exit status 2.
"""
import argparse
import sys

from rcm_drake.cli import bench, franka, lcm, run, screenshot, soak, sweep
from rcm_drake.core.checks import ScenarioError

__all__ = ["make_parser", "main"]


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rcm-drake",
        description="Force-adaptive RCM control for laparoscopic surgery, simulated on Drake.")
    sub = parser.add_subparsers(dest="command", required=True)
    run.add_parsers(sub)
    screenshot.add_parsers(sub)
    bench.add_parsers(sub)
    sweep.add_parsers(sub)
    lcm.add_parsers(sub)
    franka.add_parsers(sub)
    soak.add_parsers(sub)
    return parser


def main(argv=None) -> int:
    """The ``rcm-drake`` entry point: parse ``argv`` (default: sys.argv) and run the
    subcommand; returns its exit status."""
    args = make_parser().parse_args(argv)
    try:
        return args.fn(args)
    except ScenarioError as e:
        print(f"rcm-drake: error: {e}", file=sys.stderr)
        return 2
