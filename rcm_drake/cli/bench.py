"""``rcm-drake bench``: the benchmarks (rcm_drake.studies.bench)."""
from pathlib import Path

from rcm_drake.studies.bench import run_bench, run_tick_bench

__all__ = ["add_parsers"]


def bench_command(args) -> int:
    if args.control_tick:
        run_tick_bench(Path(args.out), quick=args.quick)
    else:
        run_bench(Path(args.out), quick=args.quick)
    return 0


def add_parsers(sub) -> None:
    bench = sub.add_parser("bench", help="benchmarks: speed and accuracy")
    bench.add_argument("--out", required=True, help="output directory")
    bench.add_argument("--quick", action="store_true", help="short smoke-test form")
    bench.add_argument("--control-tick", action="store_true",
                       help="only the controller's cost per tick, by law (control_tick.json, .md)")
    bench.set_defaults(fn=bench_command)
