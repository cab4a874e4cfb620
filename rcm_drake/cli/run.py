"""``rcm-drake run``, ``resolve`` and ``list``: simulate one scenario into a run
folder, print a scenario as it would run, name the scenarios in diagrams/."""
import argparse
import json
import sys
from pathlib import Path

from rcm_drake.cli.franka import run_via_franka_sim_command
from rcm_drake.cli.lcm import run_via_lcm_command
from rcm_drake.outputs.replay import shared_meshcat
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.plant.robots import robot_label
from rcm_drake.scenario import dump_scenario, list_scenarios, load_scenario

__all__ = ["RUN_HELP", "add_parsers"]

RUN_HELP = """\
Simulate one scenario (a YAML file, see diagrams/) and write to --out DIR:

  scenario.yaml   the scenario as resolved (defaults and --set applied); run it
                  again with `rcm-drake run DIR/scenario.yaml` to reproduce
  signals.npz     logged signals (world frame, SI units), N samples at
                  output.log_period_s: t; x_trocar_W, x_ee_W, x_ins_W,
                  x_ins_desired_W, v_ins_W, v_ins_desired_W (N x 3);
                  f_port_W (true force on the shaft at the port), f_tip_W
                  (true scripted tip force); f_rcm_hat_W, f_ins_hat_W
                  (estimates); gamma_hat, eta, case (N); q, q_cmd (N x n joints);
                  and more (x_rcm_W, port_point_W, ft_wrench_S, ...)
  metrics.json    rcm_error_mm, port_force_N, tip_error_mm,
                  f_rcm_estimate_error_N ({max, rms, steady_max}; steady = the
                  second half of the run), eta {min, max, final},
                  case2_fraction, sim_s, wall_s, real_time_factor, ...
  *.png           the paper's figures for the run
  replay.html     a self-contained Meshcat replay (open it in a browser;
                  replay.html#t=3.5 opens paused at 3.5 s)
  diagram.dot     the block diagram as Graphviz text
  diagram.svg     the same as a picture (when Graphviz's dot is installed)
  index.html      the run report: scenario in words, metrics with units,
                  events, figures, the diagram, a link to the replay

--meshcat shows the run live in Meshcat (it prints the URL; by default in
real time, --realtime-rate 0 for as fast as possible); when the run ends the
same page becomes the replay.

metrics.json also lists the safety supervisor's and the sensor's events
({t, event, reason}: holds, freezes, speed caps, saturation, dropouts, ...).

A scenario file may name a `base:` file (absolute, or relative to the file) and
state only what differs; bases may chain. --set overrides any key with a YAML
value, last, e.g.
  --set duration_s=5 --set gains.K_adm=0.05 --set environment.K_env=[250,250,250]
`rcm-drake resolve FILE [--set ...]` prints the scenario as it would run.
"""


def run_command(args) -> int:

    if args.via_lcm:
        return run_via_lcm_command(args)
    if args.via_franka_sim:
        return run_via_franka_sim_command(args)

    scenario = load_scenario(args.scenario, overrides=args.set or [])
    out = Path(args.out)
    print(f"rcm-drake: {args.scenario}: {robot_label(scenario.robot)}, {scenario.controller}, "
          f"{scenario.duration_s:g} s simulated", file=sys.stderr)
    # --realtime-rate is simulator.target_realtime_rate (Drake's SimulatorConfig);
    # with --meshcat it defaults to real time.
    rate = args.realtime_rate
    if rate is None and args.meshcat:
        rate = 1.0
    if rate is not None:
        scenario.simulator.target_realtime_rate = rate
    meshcat = None
    if args.meshcat:
        meshcat = shared_meshcat()
        rate = scenario.simulator.target_realtime_rate
        print(f"rcm-drake: live view at {meshcat.web_url()} "
              f"({'as fast as possible' if rate == 0 else f'{rate:g}x real time'})",
              file=sys.stderr)
    result = run_scenario(scenario, out_dir=out, progress=not args.quiet,
                          replay=False if args.no_replay else None, meshcat=meshcat)
    m = result.metrics
    print(json.dumps({k: m[k] for k in ("rcm_error_mm", "port_force_N", "tip_error_mm",
                                        "real_time_factor") if k in m}, indent=1))
    print(f"rcm-drake: figures, signals, metrics and replay in {out}/; report: "
          f"{out / 'index.html'}")
    return 0


def _realtime_rate(text: str) -> float:
    try:
        rate = float(text)
    except ValueError:
        rate = float("nan")
    if not (rate >= 0 and rate < float("inf")):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not allowed; allowed: a number >= 0 (0: as fast as possible)")
    return rate


def resolve_command(args) -> int:

    sys.stdout.write(dump_scenario(load_scenario(args.scenario, overrides=args.set or [])))
    return 0


def list_command(args) -> int:

    for path in list_scenarios():
        s = load_scenario(path)
        extras = []
        if s.external_forces:
            extras.append(f"{len(s.external_forces)} scripted force(s)")
        if s.sensor.enabled:
            faults = len(s.sensor.dropouts) + len(s.sensor.nonfinite_bursts)
            extras.append(f"sensor x{s.sensor.noise_scale:g} noise"
                          + (f", {faults} sensor fault(s)" if faults else ""))
        print(f"{path.stem:28s} {robot_label(s.robot):12s} {s.controller:10s} {s.duration_s:5g} s  "
              f"trocar {s.trocar_motion.kind}, tip {s.tip_trajectory.kind}"
              + "".join(f", {e}" for e in extras))
    return 0


def add_parsers(sub) -> None:
    """Register run, resolve and list on the command's subparsers."""
    run = sub.add_parser("run", help="simulate a scenario and write its run folder",
                         description=RUN_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("scenario", help="scenario YAML file (e.g. diagrams/breathing_iiwa.yaml)")
    run.add_argument("--out", required=True, help="output directory (created)")
    run.add_argument("--set", action="append", metavar="KEY.SUB=VALUE",
                     help="override a scenario key (YAML value); repeatable")
    run.add_argument("--no-replay", action="store_true", help="skip replay.html")
    run.add_argument("--quiet", action="store_true", help="no progress display")
    run.add_argument("--meshcat", action="store_true",
                     help="show the run live in Meshcat (prints the URL)")
    run.add_argument("--realtime-rate", type=_realtime_rate, metavar="R",
                     help="simulator.target_realtime_rate: 1 real time (default with "
                          "--meshcat), 0 as fast as possible (the scenario's otherwise)")
    run.add_argument("--via-lcm", action="store_true",
                     help="both sides through Drake's iiwa LCM messages on one in-process bus; "
                          "also writes DIR/session.lcmlog (docs/lcm.md)")
    run.add_argument("--via-franka-sim", action="store_true",
                     help="the controller through pylibfranka at 1 kHz against franky-sim (MuJoCo, "
                          "started on a loopback address), robot fr3; needs rcm-drake[franka] (docs/franka.md)")
    run.add_argument("--over-budget-in-row", type=int, default=None, metavar="N",
                     help="with --via-franka-sim: stop after N controller ticks in a row over the 1 ms "
                          "cycle (default 10)")
    run.set_defaults(fn=run_command)
    resolve = sub.add_parser(
        "resolve", help="print a scenario fully resolved (base files, defaults and --set "
        "applied), as a run folder's scenario.yaml")
    resolve.add_argument("scenario", help="scenario YAML file")
    resolve.add_argument("--set", action="append", metavar="KEY.SUB=VALUE",
                         help="override a scenario key (YAML value); repeatable")
    resolve.set_defaults(fn=resolve_command)
    lst = sub.add_parser("list", help="name the scenarios in diagrams/")
    lst.set_defaults(fn=list_command)
