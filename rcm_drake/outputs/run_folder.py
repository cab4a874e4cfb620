"""Simulate a scenario and write its run folder: scenario.yaml, signals.npz,
metrics.json, the paper's figures, replay.html, diagram.dot (and diagram.svg
when Graphviz is installed) and index.html (the run report)."""
from __future__ import annotations

import sys
import time
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from rcm_drake.analysis.metrics import compute_metrics, write_metrics
from rcm_drake.control.supervisor import STATUS_NAMES, events_from_status
from rcm_drake.outputs.diagram_picture import write_diagram_svg
from rcm_drake.outputs.figures import write_figures
from rcm_drake.outputs.replay import write_replay
from rcm_drake.outputs.report import write_run_report
from rcm_drake.plant.robots import robot_label
from rcm_drake.scenario import Scenario, dump_scenario
from rcm_drake.sensing.sensor_model import SENSOR_STATUS_NAMES
from rcm_drake.sim.closed_loop import ClosedLoop, build_closed_loop
from rcm_drake.sim.provenance import controller_inputs_record, ground_truth_reads
from rcm_drake.sim.signals import collect_signals, shaft_kinematics  # noqa: F401 (re-exported)


@dataclass
class RunResult:
    scenario: Scenario
    signals: dict
    metrics: dict
    loop: ClosedLoop
    out_dir: Path | None = None


def make_simulator(loop: ClosedLoop) -> Simulator:
    """Drake's Simulator for the loop's diagram, set up by the scenario's
    ``simulator`` (Drake's SimulatorConfig, ApplySimulatorConfig; by default as fast
    as possible), its context initialised by the loop's ``initializers`` (the random
    systems' seeds, :func:`~rcm_drake.sim.closed_loop.seed_context`)."""
    simulator = Simulator(loop.diagram)
    ApplySimulatorConfig(loop.scenario.simulator, simulator)
    for initialize in loop.initializers:
        initialize(simulator.get_mutable_context())
    return simulator


def simulate(loop: ClosedLoop, progress: bool = False):
    """Run the loop's diagram for the scenario's duration (:func:`make_simulator`),
    with the controller's per-tick cost on the loop's ``tick_clock`` (when it has
    one). Returns (context, wall seconds of the simulation proper)."""
    simulator = make_simulator(loop)
    context = simulator.get_mutable_context()
    duration = loop.scenario.duration_s
    chunk = max(duration / 50, 0.1)
    if loop.windows is not None:  # a long run's time functions are re-sampled as it goes
        chunk = min(chunk, loop.windows.max_advance_s)
    # One clock over the run (its first tick's outputs are computed by Initialize).
    with loop.tick_clock.running() if loop.tick_clock is not None else nullcontext():
        simulator.Initialize()
        wall0 = time.perf_counter()
        t = 0.0
        last_report = -1
        while t < duration - 1e-12:
            if loop.windows is not None:
                loop.windows.refresh(t)
            t = min(t + chunk, duration)
            simulator.AdvanceTo(t)
            if progress:
                wall = time.perf_counter() - wall0
                pct = int(100 * t / duration)
                if sys.stderr.isatty():
                    bar = "=" * (pct // 4)
                    sys.stderr.write(f"\r  [{bar:<25}] {pct:3d}%  t = {t:6.2f} / {duration:g} s"
                                     f"  {t / max(wall, 1e-9):5.1f}x real time")
                    sys.stderr.flush()
                elif pct // 25 > last_report:
                    last_report = pct // 25
                    print(f"  {pct:3d}%  t = {t:.2f} / {duration:g} s  "
                          f"{t / max(wall, 1e-9):.1f}x real time", file=sys.stderr)
        if loop.tick_clock is not None:
            loop.tick_clock.drop_open_tick_from(context.get_time())
    wall = time.perf_counter() - wall0
    if progress and sys.stderr.isatty():
        sys.stderr.write("\n")
    return context, wall


def run_scenario(scenario: Scenario, out_dir: Path | None = None, progress: bool = False,
                 figures: bool = True, replay: bool | None = None,
                 meshcat=None) -> RunResult:
    """Build, simulate and (if out_dir) write the run folder. With a
    ``meshcat``, the run is shown live in it (see :mod:`rcm_drake.sim.live_view`)
    and the replay is then written through the same Meshcat."""

    loop = build_closed_loop(scenario, meshcat=meshcat)
    context, wall = simulate(loop, progress=progress)
    signals = collect_signals(loop, context)
    metrics = compute_metrics(signals, sim_s=scenario.duration_s, wall_s=wall)
    metrics["events"] = events(scenario, signals)
    if loop.tick_clock is not None:
        metrics["control_tick_us"] = loop.tick_clock.statistics()
    metrics["inputs"] = controller_inputs_record(
        scenario, loop.blocks.get("rcm_law"), truth_reads=ground_truth_reads(loop.diagram, loop.station))
    result = RunResult(scenario=scenario, signals=signals, metrics=metrics, loop=loop)
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "scenario.yaml").write_text(dump_scenario(scenario))
        np.savez_compressed(out_dir / "signals.npz", **signals)
        write_metrics(out_dir / "metrics.json", metrics)
        (out_dir / "diagram.dot").write_text(loop.diagram.GetGraphvizString(max_depth=2))
        write_diagram_svg(out_dir / "diagram.dot")
        if figures:
            write_figures(signals, out_dir, title=_title(scenario))
        if scenario.output.replay if replay is None else replay:
            write_replay(scenario, signals, out_dir / "replay.html",
                         fps=scenario.output.replay_fps, meshcat=meshcat)
        write_run_report(out_dir, scenario, metrics)
        result.out_dir = out_dir
    return result


def events(scenario: Scenario, signals: dict) -> list:
    """The supervisor's and the sensor's flags as timed events with reasons."""

    out = []
    if "supervisor_status" in signals:
        out += events_from_status(signals["t"], signals["supervisor_status"], STATUS_NAMES,
                                  config=scenario.supervisor)
    if "sensor_status" in signals:
        out += events_from_status(signals["t"], signals["sensor_status"],
                                  SENSOR_STATUS_NAMES)
    return sorted(out, key=lambda e: e["t"])


def _title(s: Scenario) -> str:
    m = s.trocar_motion
    motion = (f"trocar {m.kind} {2 * m.amplitude_m * 1e3:g} mm p-p @ {m.frequency_hz:g} Hz"
              if m.kind == "sine" else f"trocar {m.kind}")
    return f"{robot_label(s.robot)}, {s.controller}, {motion}, tip {s.tip_trajectory.kind}"
