"""The ``soak`` subcommand of ``rcm-drake`` (docs/soak.md), and ``soak-process``,
the driver's and the controller's processes it starts (not for direct use)."""
import argparse
import json
import sys

from rcm_drake.hardware.soak import SoakConfig, controller_process, driver_process, run_soak, soak_scenario

__all__ = ["add_parsers"]


def soak_command(args) -> int:
    config = SoakConfig(minutes=args.minutes, restart_controller_at_s=list(args.restart_controller_at or []),
                        decimate=args.decimate, log_piece_mb=args.log_piece_mb,
                        log_keep_pieces=args.log_keep_pieces, figures=not args.no_figures,
                        outage_realtime_rate=args.outage_realtime_rate, outage_s=args.outage)
    record = run_soak(args.scenario, args.out, config, overrides=args.set or [], progress=not args.quiet)
    summary = dict(reason=record["reason"], t_end_s=record["t_end_s"], wall_s=record["wall_s"],
                   per_minute=[{k: m[k] for k in ("minute", "rcm_error_mm_max", "port_force_N_max", "rss_mb")}
                               for m in record["per_minute"]],
                   restarts=[{k: r.get(k) for k in ("t_s", "outage_s", "command_jump_rad", "back_under_s")}
                             for r in record["restarts"]],
                   log_bytes=record["log_bytes"])
    print(json.dumps(summary, indent=1))
    print(f"rcm-drake: run folder, soak.json and session.NNN.lcmlog in {args.out}/", file=sys.stderr)
    return 0 if record["reason"] in ("end", "SIGINT", "SIGTERM") else 1


def soak_process_command(args) -> int:
    config = SoakConfig(minutes=args.minutes, ack_timeout_s=args.ack_timeout,
                        outage_realtime_rate=args.outage_realtime_rate, flow_window_ticks=args.flow_window,
                        outage_s=args.outage_s)
    s = soak_scenario(args.scenario, args.set or [], args.minutes)
    if args.role == "driver":
        return driver_process(s, args.lcm, config)
    return controller_process(s, args.lcm, config, resume_path=args.resume)


def add_parsers(sub) -> None:
    """Register soak and soak-process on the command's subparsers."""
    p = sub.add_parser("soak", help="the driver and the controller as two processes over LCM, for minutes",
                       description="Run the simulated driver and the controller as two processes on a "
                                   "loopback multicast LCM bus (ttl 0, a free port), with the scenario's "
                                   "lcm.faults, for M simulated minutes; write a run folder plus soak.json "
                                   "(per-minute maxima and memory, messages, log size, restarts). Ctrl-C "
                                   "stops with a complete folder; a second Ctrl-C exits at once (docs/soak.md).")
    p.add_argument("scenario", help="scenario YAML file (e.g. diagrams/soak_iiwa.yaml)")
    p.add_argument("--minutes", type=float, required=True, metavar="M", help="simulated minutes")
    p.add_argument("--out", required=True, help="output directory (created)")
    p.add_argument("--restart-controller-at", type=float, action="append", metavar="S",
                   help="kill the controller (SIGKILL) at simulated time S and start it again; repeatable")
    p.add_argument("--set", action="append", metavar="KEY.SUB=VALUE",
                   help="override a scenario key (YAML value); repeatable")
    p.add_argument("--decimate", type=int, default=0, metavar="N",
                   help="keep every N-th sample outside the full-rate windows (default: 1 up to a minute, else 20)")
    p.add_argument("--log-piece-mb", type=float, default=64.0, help="size of one piece of the LCM log (MB)")
    p.add_argument("--log-keep-pieces", type=int, default=16,
                   help="pieces kept on disk: the first and the newest (default 16)")
    p.add_argument("--outage-realtime-rate", type=float, default=1.0, metavar="R",
                   help="the driver's pace while no controller runs, x real time (default 1: the outage lasts "
                        "as long in simulated time as the new controller takes to start)")
    p.add_argument("--outage", type=float, metavar="S",
                   help="instead: the driver goes on alone for S simulated seconds after a kill, then waits "
                        "for the new controller (a restart that takes S, whatever the machine's load)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(fn=soak_command)
    p = sub.add_parser("soak-process", help=argparse.SUPPRESS)
    p.add_argument("role", choices=("driver", "controller"))
    p.add_argument("scenario")
    p.add_argument("--lcm", required=True)
    p.add_argument("--minutes", type=float, required=True)
    p.add_argument("--set", action="append")
    p.add_argument("--resume")
    p.add_argument("--ack-timeout", type=float, default=5.0)
    p.add_argument("--outage-realtime-rate", type=float, default=1.0)
    p.add_argument("--flow-window", type=int, default=20)
    p.add_argument("--outage-s", type=float, default=None)
    p.set_defaults(fn=soak_process_command)
