"""The LCM and identification subcommands of ``rcm-drake``: ``sim-driver``,
``control``, ``from-log``, ``identify``, and ``run --via-lcm`` (see docs/lcm.md)."""
import json
import sys
from pathlib import Path

from rcm_drake.cli.franka import control_franka_command
from rcm_drake.control.servo_model import save_servo_model
from rcm_drake.hardware.from_log import from_log
from rcm_drake.hardware.lcm_controller import ControllerStartError, LcmController
from rcm_drake.hardware.session import lcm_scenario, run_control_loop, run_driver_loop, run_via_lcm
from rcm_drake.hardware.sim_driver import DriverAborted, SimDriver
from rcm_drake.lcm.bus import Bus
from rcm_drake.lcm.log import LcmLogWriter
from rcm_drake.plant.robots import robot_label
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import ScenarioError, load_scenario, station_config
from rcm_drake.sim.identification import (
    identify_for_scenario,
    identify_servo_for_scenario,
    report_dict,
    report_text,
    servo_report_dict,
    servo_report_text,
)

__all__ = ["LCM_URL_HELP", "SERVO_MODEL_FILE", "add_parsers", "run_via_lcm_command"]

#: The servo model ``identify --out DIR`` writes in DIR.
SERVO_MODEL_FILE = "servo_model.yaml"

LCM_URL_HELP = ("LCM URL, e.g. udpm://239.255.76.67:7667?ttl=0 (multicast that stays on this host; "
                "a multicast route is needed) or memq:// (in-process only); another host only with "
                "--allow-network")


def _scenario(args):

    s = load_scenario(args.scenario, overrides=args.set or [])
    return lcm_scenario(s, note=lambda text: print(f"rcm-drake: {text}", file=sys.stderr))


def _bus(url, allow_network: bool = False) -> Bus:
    """The bus of ``--lcm URL``: refused (ScenarioError: exit 2, one line) unless it stays
    on this host (memq://, udpm with ttl=0) or ``--allow-network`` is given (then a
    warning line names the risk)."""
    try:
        return Bus(url, allow_network=allow_network)
    except (RuntimeError, OSError) as e:
        raise ScenarioError(f"--lcm {url!r}: {' '.join(str(e).split())}; allowed: {LCM_URL_HELP}") from None


def sim_driver_command(args) -> int:

    s = _scenario(args)
    bus = _bus(args.lcm, args.allow_network)
    writer = LcmLogWriter(bus, args.lcm_log) if args.lcm_log else None
    driver = SimDriver(s, bus)
    print(f"rcm-drake sim-driver: {robot_label(s.robot)} on {args.lcm}: status every {driver.period * 1e3:g} ms on "
          f"{s.lcm.channels.status}, commands on {s.lcm.channels.command}; Ctrl-C stops", file=sys.stderr)
    code = run_driver_loop(driver, bus, duration_s=args.duration, realtime_rate=args.realtime_rate)
    if writer:
        writer.close()
    return code


def control_command(args) -> int:

    if args.franka:
        return control_franka_command(args)
    s = _scenario(args)
    bus = _bus(args.lcm, args.allow_network)
    writer = LcmLogWriter(bus, args.lcm_log) if args.lcm_log else None
    controller = LcmController(s, bus)
    print(f"rcm-drake control: {s.controller} on {args.lcm}, paced by {s.lcm.channels.status}; Ctrl-C stops",
          file=sys.stderr)
    ci = s.controller_inputs
    if ci.mode == "measured" and ci.acceleration == "servo" and ci.servo_model in ("identified", "nominal"):
        print(f"rcm-drake control: controller_inputs.servo_model: {s.controller_inputs.servo_model} takes "
              "the servo model from the scenario's simulated station (identified on it before the loop, "
              "or its own gains), not from the robot on the bus; on a robot record one with "
              "`rcm-drake identify` and pass the FILE", file=sys.stderr)
    try:
        code = run_control_loop(controller, bus, duration_s=args.duration)
    except ControllerStartError as e:
        print(f"rcm-drake control: error: {e}", file=sys.stderr)
        code = 1
    if writer:
        writer.close()
    return code


def run_via_lcm_command(args) -> int:
    """``rcm-drake run SCENARIO --via-lcm --out DIR``."""

    s = _scenario(args)
    out = Path(args.out)
    print(f"rcm-drake: {args.scenario}: {robot_label(s.robot)}, {s.controller}, {s.duration_s:g} s simulated, "
          "both sides over one in-process LCM (memq://)", file=sys.stderr)
    try:
        result = run_via_lcm(s, out_dir=out, progress=not args.quiet,
                             replay=False if args.no_replay else None)
    except DriverAborted as e:
        print(f"rcm-drake: error: the simulated driver aborted: {e}", file=sys.stderr)
        return 1
    m = result.metrics
    print(json.dumps({k: m[k] for k in ("rcm_error_mm", "port_force_N", "tip_error_mm") if k in m}, indent=1))
    print(f"rcm-drake: run folder and session.lcmlog in {out}/")
    return 0


def from_log_command(args) -> int:

    scenario = load_scenario(args.scenario, overrides=args.set or []) if args.scenario else None
    m = from_log(args.log, args.out, scenario=scenario, figures=not args.no_figures)
    print(json.dumps({k: m[k] for k in ("rcm_error_mm", "port_force_N", "tip_error_mm", "case2_fraction")},
                     indent=1))
    info = m["from_log"]
    print(f"rcm-drake: {info['samples']} samples, ground truth {'yes' if info['ground_truth'] else 'no'}; "
          f"signals, metrics and figures in {args.out}/", file=sys.stderr)
    return 0


def identify_command(args) -> int:
    """The payload (static poses) and the servo (a small excitation of the joint
    commands, the instrument out of the port); with --out, identification.json
    (both, with the truth of a simulated station) and servo_model.yaml (the fitted
    servo model, for ``controller_inputs.servo_model: FILE``)."""

    s = load_scenario(args.scenario, overrides=args.set or [])
    station = RcmStation(station_config(s))
    result = identify_for_scenario(s, station)
    print(report_text(result))
    servo = identify_servo_for_scenario(s, station)
    print(servo_report_text(servo))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        data = dict(report_dict(result), servo=servo_report_dict(servo))
        (out / "identification.json").write_text(json.dumps(data, indent=1))
        save_servo_model(servo["model"], out / SERVO_MODEL_FILE)
        print(f"rcm-drake: identification.json and {SERVO_MODEL_FILE} in {out}/ (use the servo model "
              f"with --set controller_inputs.servo_model={out / SERVO_MODEL_FILE})", file=sys.stderr)
    return 0


def add_parsers(sub) -> None:
    """Register sim-driver, control, from-log and identify on the command's subparsers."""
    def common(p, duration=True):
        p.add_argument("scenario", help="scenario YAML file (e.g. diagrams/breathing_iiwa.yaml)")
        p.add_argument("--set", action="append", metavar="KEY.SUB=VALUE",
                       help="override a scenario key (YAML value); repeatable")
        if duration:
            p.add_argument("--lcm", required=True, metavar="URL", help=LCM_URL_HELP)
            p.add_argument("--duration", type=float, default=None, metavar="S",
                           help="stop after S seconds of scenario time (default: run until Ctrl-C)")
            p.add_argument("--lcm-log", metavar="PATH", help="write every message seen to an LCM log")
            p.add_argument("--allow-network", action="store_true",
                           help="accept an LCM URL that reaches other hosts (udpm ttl > 0, other "
                                "providers): LCM has no authentication, anyone there can move the robot")

    p = sub.add_parser("sim-driver", help="the simulated station behind Drake's iiwa driver messages",
                       description="Run the station (robot, F/T, trocar motion) behind IIWA_STATUS / "
                                   "IIWA_COMMAND with drake-iiwa-driver's behaviour (docs/lcm.md).")
    common(p)
    p.add_argument("--realtime-rate", type=float, default=1.0,
                   help="pace statuses at this multiple of real time (0: as fast as possible)")
    p.set_defaults(fn=sim_driver_command)
    p = sub.add_parser("control", help="the controller paced by IIWA_STATUS messages",
                       description="Run the scenario's controller behind IiwaStatusReceiver / "
                                   "IiwaCommandSender, one step per status (docs/lcm.md).")
    common(p)
    p.add_argument("--franka", metavar="HOST",
                   help="drive a Franka FR3 at HOST through libfranka instead (1 kHz, joint positions; the "
                        "F/T reading on the scenario's lcm.channels.ft over --lcm; docs/franka.md)")
    p.add_argument("--out", metavar="DIR", help="with --franka: write signals.npz and metrics.json here")
    p.add_argument("--over-budget-in-row", type=int, default=None, metavar="N",
                   help="with --franka: stop after N controller ticks in a row over the 1 ms cycle (default 10)")
    p.set_defaults(fn=control_command)
    p = sub.add_parser("from-log", help="an LCM log -> signals.npz, metrics.json, figures")
    p.add_argument("log", help="LCM log file (e.g. DIR/session.lcmlog)")
    p.add_argument("--out", required=True, help="output directory (created)")
    p.add_argument("--scenario", help="the set-up's scenario (default: scenario.yaml next to the log)")
    p.add_argument("--set", action="append", metavar="KEY.SUB=VALUE", help="override a scenario key")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.set_defaults(fn=from_log_command)
    p = sub.add_parser("identify", help="the payload (mass, centre of mass, F/T bias) and the joint servo",
                       description="Least squares on F/T readings at up to 12 static poses "
                                   "(sensing/payload_identification.py), and a per-joint servo model "
                                   "(kp, kd, delay) fitted to the measured positions under a small "
                                   "excitation of the joint commands (control/servo_model.py); prints "
                                   "both against the simulated station's truth.")
    common(p, duration=False)
    p.add_argument("--out", help=f"write identification.json and {SERVO_MODEL_FILE} here")
    p.set_defaults(fn=identify_command)
