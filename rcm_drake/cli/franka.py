"""The libfranka commands of ``rcm-drake`` (docs/franka.md): ``control SCENARIO
--franka HOST --lcm URL`` (the controller on a Franka FR3 at 1 kHz, the F/T reading
on the project's LCM channel) and ``run SCENARIO --via-franka-sim --out DIR`` (the
same controller against franky-sim on a loopback address), and ``franka-sim``, the
simulator process that ``run --via-franka-sim`` starts."""
import json
import sys
from pathlib import Path

import numpy as np
from pydrake.lcm import DrakeLcm

from rcm_drake.analysis.metrics import compute_metrics, write_metrics
from rcm_drake.core.checks import ScenarioError
from rcm_drake.hardware.franka_controller import (
    FrankaControlConfig,
    FrankaController,
    FrankaStop,
    LcmFtSource,
    connect_robot,
    franka_scenario,
)
from rcm_drake.hardware.franka_session import franka_missing, run_via_franka_sim, summary
from rcm_drake.hardware.franka_sim import position_law_lag_s, serve
from rcm_drake.lcm.bus import check_bus_url
from rcm_drake.plant.robots import robot_label
from rcm_drake.scenario import dump_scenario, load_scenario

__all__ = ["run_via_franka_sim_command", "control_franka_command", "add_parsers"]


def _note(text: str) -> None:
    print(f"rcm-drake: {text}", file=sys.stderr)


def run_via_franka_sim_command(args) -> int:
    """``rcm-drake run SCENARIO --via-franka-sim --out DIR``."""
    missing = franka_missing()
    if missing:
        print(f"rcm-drake: error: --via-franka-sim: {missing}", file=sys.stderr)
        return 2
    s = load_scenario(args.scenario, overrides=args.set or [])
    out = Path(args.out)
    print(f"rcm-drake: {args.scenario}: {robot_label(s.robot)}, {s.controller}, {s.duration_s:g} s, "
          "through pylibfranka against franky-sim (MuJoCo) on a loopback address", file=sys.stderr)
    config = None
    if args.over_budget_in_row is not None:
        config = FrankaControlConfig(velocity_feedforward_s=position_law_lag_s(),
                                     over_budget_in_row=args.over_budget_in_row)
    result = run_via_franka_sim(s, out_dir=out, progress=not args.quiet, note=_note,
                                replay=False if args.no_replay else None, config=config)
    print(summary(result.metrics))
    stop = result.metrics["franka"]["stop"]
    print(f"rcm-drake: run folder in {out}/" + (f" (motion stopped: {stop['kind']})" if stop else ""),
          file=sys.stderr)
    return 1 if stop else 0


def control_franka_command(args) -> int:
    """``rcm-drake control SCENARIO --franka HOST --lcm URL [--out DIR]``: the
    controller on the robot, the F/T reading from the scenario's ``lcm.channels.ft``."""
    missing = franka_missing()
    if missing:
        print(f"rcm-drake control: error: --franka: {missing}", file=sys.stderr)
        return 2
    s = franka_scenario(load_scenario(args.scenario, overrides=args.set or []), note=_note)
    if args.duration is not None:
        s.duration_s = float(args.duration)
    check_bus_url(args.lcm, getattr(args, "allow_network", False))  # the lockdown, as for the LCM controller
    try:
        bus = DrakeLcm(args.lcm)
    except RuntimeError as e:
        raise ScenarioError(f"--lcm {args.lcm!r}: {' '.join(str(e).split())}") from None
    config = FrankaControlConfig()
    if args.over_budget_in_row is not None:
        config.over_budget_in_row = args.over_budget_in_row
    controller = FrankaController(s, config=config)
    print(f"rcm-drake control: {s.controller} on the Franka at {args.franka} (1 kHz, joint positions), F/T on "
          f"{s.lcm.channels.ft} over {args.lcm}; {s.duration_s:g} s; Ctrl-C stops", file=sys.stderr)
    robot = connect_robot(args.franka, config, controller.station)
    code = 0
    try:
        controller.run(robot, LcmFtSource(bus, s.lcm.channels.ft))
    except FrankaStop as stop:
        print(f"rcm-drake control: stopped: {stop}", file=sys.stderr)
        code = 1
    stats = controller.timer.statistics()
    print(f"rcm-drake control: {json.dumps(controller.counts)}; control_tick_us p50 {stats['p50']:.0f}, "
          f"p99 {stats['p99']:.0f}, max {stats['max']:.0f}, over_budget {stats['over_budget']:.4f}", file=sys.stderr)
    if args.out and controller.counts["steps"] > 1:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        signals = controller.signals()
        metrics = compute_metrics(signals, sim_s=float(signals["t"][-1]), wall_s=float("nan"))
        metrics["control_tick_us"] = stats
        metrics["franka"] = dict(controller.report(), host=args.franka)
        metrics["events"] = controller.events
        (out / "scenario.yaml").write_text(dump_scenario(s))
        np.savez_compressed(out / "signals.npz", **signals)
        write_metrics(out / "metrics.json", metrics)
        print(f"rcm-drake control: signals.npz and metrics.json in {out}/", file=sys.stderr)
    return code


def franka_sim_command(args) -> int:

    missing = franka_missing()
    if missing:
        print(f"rcm-drake franka-sim: error: {missing}", file=sys.stderr)
        return 2
    return serve(args.scenario, args.host, args.record, realtime=args.realtime)


def add_parsers(sub) -> None:
    """Register franka-sim (``control --franka`` and ``run --via-franka-sim`` are
    options of control and run)."""
    p = sub.add_parser("franka-sim", help="the scenario's set-up on franky-sim (what run --via-franka-sim starts)",
                       description="Serve the scenario's FR3 with the tool and the abdominal wall on franky-sim "
                                   "(MuJoCo) at HOST:1337 until SIGTERM, the F/T reading and the ground truth in "
                                   "the shared-memory record RECORD, created by the caller (docs/franka.md).")
    p.add_argument("scenario", help="scenario YAML file (resolved; robot fr3)")
    p.add_argument("--host", required=True, help="loopback address to serve on, e.g. 127.0.0.2")
    p.add_argument("--record", required=True, help="name of the shared-memory record (SimRecord)")
    p.add_argument("--realtime", type=float, default=1.0, help="franky-sim's pacing (1: at most real time)")
    p.set_defaults(fn=franka_sim_command)
