"""``rcm-drake from-log``: an LCM log of a session -> the run folder's
signals.npz, metrics.json (those computable from what was logged) and figures,
so that a hardware session is analysed with the same tools as a simulation.

What the log gives (channels of the scenario's ``lcm.channels``):

* ``IIWA_STATUS``: measured joint positions and velocity estimates, the command
  in force; the time base (t = 0 at the first status with a valid utime);
* the controller's telemetry (``RCM_CONTROL``): the estimates, case, eta, the
  IK's command, the desired tip path, the supervisor's flags, one message per
  controller step, matched to its status by ``status_utime``;
* the simulated driver's ground truth (``RCM_SIM_TRUTH``, absent on hardware):
  trocar position, true port and tip forces, the plant's true q and v.

Without ground truth the RCM error, port force and estimate errors cannot be
computed: those signals are NaN and their metrics null (``ground_truth: false``);
the joint state is then the measured one. One sample per controller step (a
lost status or telemetry message leaves a gap).
"""
from pathlib import Path

import numpy as np
from drake import lcmt_drake_signal, lcmt_force_torque, lcmt_iiwa_command, lcmt_iiwa_status

from rcm_drake.analysis.metrics import compute_metrics, write_metrics
from rcm_drake.lcm.log import read_log
from rcm_drake.lcm.messages import ft_vector, signal_values
from rcm_drake.outputs.figures import write_figures
from rcm_drake.outputs.run_folder import events
from rcm_drake.plant.robots import robot_label
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import ScenarioError, load_scenario, station_config
from rcm_drake.sim.signals import GROUND_TRUTH_SIGNALS, assemble_signals

__all__ = ["read_session", "signals_from_log", "from_log"]


def read_session(path, channels) -> dict:
    """Decode a log's messages by channel: ``statuses`` {utime: msg} (valid utime
    only), ``telemetry`` {status_utime: values}, ``truth`` {utime: values},
    ``ft`` [(timestamp_ms, [torque; force])], ``commands`` (count), ``other``
    {channel: count}, ``undecodable`` (count)."""
    out = dict(statuses={}, telemetry={}, truth={}, ft=[], commands=0, other={}, undecodable=0)
    for event in read_log(path):
        ch = event.channel
        try:
            if ch == channels.status:
                msg = lcmt_iiwa_status.decode(event.data)
                if msg.utime >= 0:
                    out["statuses"].setdefault(msg.utime, msg)
            elif ch == channels.telemetry:
                values = signal_values(lcmt_drake_signal.decode(event.data))
                out["telemetry"][int(round(values["status_utime"][0] * 1e6))] = values
            elif ch == channels.truth:
                values = signal_values(lcmt_drake_signal.decode(event.data))
                out["truth"][int(values["utime"][0])] = values
            elif ch == channels.ft:
                msg = lcmt_force_torque.decode(event.data)
                out["ft"].append((msg.timestamp, ft_vector(msg)))
            elif ch == channels.command:
                lcmt_iiwa_command.decode(event.data)
                out["commands"] += 1
            else:
                out["other"][ch] = out["other"].get(ch, 0) + 1
        except (ValueError, KeyError, IndexError):
            out["undecodable"] += 1
    return out


def signals_from_log(path, scenario, station=None):
    """(signals, info) from a log (see the module docstring)."""

    station = station or RcmStation(station_config(scenario))
    n = len(station.q0)
    session = read_session(path, scenario.lcm.channels)
    statuses = session["statuses"]
    if not statuses:
        raise ValueError(f"{path}: no {scenario.lcm.channels.status} message with a valid utime in the log")
    utime0 = min(statuses)
    telemetry = session["telemetry"]
    truth = session["truth"]
    # One sample per controller step (its telemetry); a log without telemetry: one per status.
    utimes = sorted(u for u in telemetry if u in statuses) or sorted(statuses)
    have_truth = bool(truth) and all(u in truth for u in utimes)
    N = len(utimes)
    t = np.array([(u - utime0) * 1e-6 for u in utimes])
    plant = {}
    if have_truth:
        rows = [truth[u] for u in utimes]
        plant["robot_state"] = np.array([np.concatenate([r["q"], r["v"]]) for r in rows])
        for name in GROUND_TRUTH_SIGNALS:
            plant[name] = np.array([r[name] for r in rows])
        plant["robot_acceleration"] = np.array([r["vdot"] for r in rows])
        plant["ft_wrench_S"] = np.array([r["ft_true_S"] for r in rows])
    else:
        plant["robot_state"] = np.array([np.concatenate([statuses[u].joint_position_measured,
                                                         statuses[u].joint_velocity_estimated])
                                         for u in utimes])
    plant["position_commanded"] = np.array([statuses[u].joint_position_commanded for u in utimes])
    plant["robot_state_measured"] = np.array([np.concatenate([statuses[u].joint_position_measured,
                                                              statuses[u].joint_velocity_estimated])
                                              for u in utimes])
    control = {}
    sizes = dict(f_rcm_hat_W=3, f_ins_hat_W=3, f_rcm_case1_W=3, f_rcm_case2_W=3, x_rcm_W=3, gamma_hat=1,
                 eta=1, case=1, estimate_held=1, lateral_force=1, robot_desired_state=2 * n, tip_desired=6)
    for name, size in sizes.items():
        control[name] = np.array([telemetry[u][name] if u in telemetry and name in telemetry[u]
                                  else np.full(size, np.nan) for u in utimes]).reshape(N, size)
    for name in ("f_rcm_selected_W", "supervisor_status", "sensor_status", "robot_acceleration_used"):
        if utimes and all(u in telemetry and name in telemetry[u] for u in utimes):
            control[name] = np.array([telemetry[u][name] for u in utimes])
    signals = assemble_signals(station, t, plant, control)
    info = dict(ground_truth=have_truth, samples=N, statuses=len(statuses), telemetry=len(telemetry),
                truth=len(truth), ft=len(session["ft"]), commands=session["commands"],
                undecodable=session["undecodable"], other_channels=session["other"])
    return signals, info


def from_log(log_path, out_dir, scenario=None, figures: bool = True) -> dict:
    """Write signals.npz, metrics.json (with ``from_log`` info) and the figures
    for a log. ``scenario``: the set-up's scenario (default: scenario.yaml next
    to the log). Returns the metrics."""

    log_path = Path(log_path)
    if not log_path.is_file():
        raise ScenarioError(f"log file {str(log_path)!r} not found; allowed: an LCM log (e.g. DIR/session.lcmlog)")
    if scenario is None:
        candidate = log_path.parent / "scenario.yaml"
        if not candidate.is_file():
            raise ScenarioError(f"from-log needs the set-up's scenario: none at {str(candidate)!r}; "
                                "allowed: --scenario FILE")
        scenario = load_scenario(candidate)
    try:
        signals, info = signals_from_log(log_path, scenario)
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    t = signals["t"]
    metrics = compute_metrics(signals, sim_s=float(t[-1] - t[0]) if len(t) > 1 else 0.0, wall_s=0.0)
    metrics["events"] = events(scenario, signals) if "supervisor_status" in signals else []
    metrics["from_log"] = dict(log=str(log_path), **info)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out_dir / "signals.npz", **signals)
    write_metrics(out_dir / "metrics.json", metrics)
    if figures:
        write_figures(signals, out_dir, title=f"{robot_label(scenario.robot)}, from {log_path.name}")
    return metrics
