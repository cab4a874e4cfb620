"""``rcm-drake run SCENARIO --via-franka-sim``: franky-sim in a process of its own
(:mod:`rcm_drake.hardware.franka_sim`, ``rcm-drake franka-sim``, on a loopback
address, port 1337), the
controller through pylibfranka in this one (:mod:`rcm_drake.hardware.franka_controller`),
the F/T reading and the ground truth handed over in a shared-memory record, and an
ordinary run folder (signals with a direct run's names, metrics, figures, report)."""
from __future__ import annotations

import json
import math
import os
import random
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rcm_drake.analysis.metrics import compute_metrics, write_metrics
from rcm_drake.core.checks import ScenarioError
from rcm_drake.hardware.franka_controller import (
    PYLIBFRANKA_MISSING,
    TRUTH_SIGNALS,
    FrankaControlConfig,
    FrankaController,
    FrankaStop,
    connect_robot,
    franka_scenario,
)
from rcm_drake.hardware.franka_sim import FRANKY_SIM_MISSING, SIM_STEP_S, SimRecord, position_law_lag_s
from rcm_drake.outputs.diagram_picture import write_diagram_svg
from rcm_drake.outputs.figures import write_figures
from rcm_drake.outputs.replay import write_replay
from rcm_drake.outputs.report import write_run_report
from rcm_drake.outputs.run_folder import RunResult, events
from rcm_drake.plant.robots import robot_label
from rcm_drake.scenario import dump_scenario
from rcm_drake.sim.provenance import controller_inputs_record

__all__ = ["franka_missing", "free_loopback_host", "FrankaSim", "SimRecordFtSource", "run_via_franka_sim",
           "SIM_START_TIMEOUT_S"]

#: How long the simulator process may take to serve (imports, the station, MuJoCo).
SIM_START_TIMEOUT_S = 180.0
#: The simulator process's niceness increment (see FrankaSim): 0. A niced simulator
#: starves beside other full-load processes (a test suite on every core) and then
#: cannot even start; its slowness never breaks the loop, its starvation does.
SIM_NICE = 0
#: libfranka's port (fixed).
FRANKA_PORT = 1337


def franka_missing() -> str | None:
    """Why the libfranka path cannot run here (None: it can)."""
    return PYLIBFRANKA_MISSING or FRANKY_SIM_MISSING


def free_loopback_host(rng=None) -> str:
    """A loopback address 127.0.0.x (x in 2..254) whose port 1337 is free now."""
    rng = rng or random.Random()
    for x in rng.sample(range(2, 255), 253):
        host = f"127.0.0.{x}"
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            try:
                sock.bind((host, FRANKA_PORT))
            except OSError:
                continue
        return host
    raise RuntimeError("no loopback address 127.0.0.2..254 has port 1337 free")


class SimRecordFtSource:
    """The F/T reading from franky-sim's record (:class:`~rcm_drake.hardware.franka_sim.SimRecord`),
    stamped with the libfranka message id it was written before; its age is the
    robot time since then. The ground truth comes with it (logged only)."""

    def __init__(self, record: SimRecord):
        self.record = record
        self._truth = np.empty(3 * len(TRUTH_SIGNALS))

    def start(self, now_s: float) -> None:
        """The controller's t = 0: the simulator starts the trocar's motion there."""
        self.record.set("start_message_id", round(now_s / SIM_STEP_S))

    def read(self, now_s: float):
        mid, ft, truth = self.record.read()
        if mid < 0:
            return None, math.inf, None
        for i, name in enumerate(TRUTH_SIGNALS):
            self._truth[3 * i:3 * i + 3] = truth[name]
        return ft, now_s - mid * SIM_STEP_S, self._truth


class FrankaSim:
    """franky-sim in a child process (``rcm-drake franka-sim``)
    serving the scenario at ``host``; a context manager (SIGTERM and wait on exit)."""

    def __init__(self, scenario_file, host: str | None = None, realtime: float = 1.0):
        self.host = host or free_loopback_host()
        self.record = SimRecord()
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
        self.process = subprocess.Popen(
            [sys.executable, "-m", "rcm_drake.cli", "franka-sim", str(scenario_file),
             "--host", self.host, "--record", self.record.name, "--realtime", str(realtime)],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            # libfranka's clock is the simulator's message counter, so a slower
            # simulator only lengthens the run (on a robot it is other hardware).
            preexec_fn=(lambda: os.nice(SIM_NICE)) if SIM_NICE else None)

    def wait_ready(self, timeout_s: float = SIM_START_TIMEOUT_S) -> None:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            status = self.record.get("status")
            if status == SimRecord.READY:
                return
            if status == SimRecord.FAILED or self.process.poll() is not None:
                err = self.process.communicate(timeout=5)[1] if self.process.poll() is not None else ""
                self.terminate()
                raise RuntimeError(f"franky-sim did not start: {err.strip()[-800:]}")
            time.sleep(0.05)
        self.terminate()  # never leave a server behind
        raise RuntimeError(f"franky-sim did not serve at {self.host}:{FRANKA_PORT} within {timeout_s:g} s")

    def terminate(self) -> int | None:
        """Stop the simulator (SIGTERM, then SIGKILL after 10 s); returns its exit code."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.process.stderr is not None:
            self.process.stderr.close()
        return self.process.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.terminate()
        self.record.close()
        return False


def run_via_franka_sim(scenario, out_dir=None, progress: bool = False, figures: bool = True,
                       replay: bool | None = None, config: FrankaControlConfig | None = None,
                       note=None, on_running=None):
    """Run ``scenario`` on franky-sim through pylibfranka (module docstring); with
    ``out_dir`` write the run folder. Returns a RunResult (``loop``: the
    FrankaController) whose metrics have ``control_tick_us`` and ``franka`` (counts,
    the stop); a stop of the motion is in ``metrics["franka"]["stop"]`` and the events.
    ``on_running(sim, controller)``: called once the controller is connected (tests).
    Without a ``config``: the defaults, with franky-sim's position-law lag fed forward
    (:func:`~rcm_drake.hardware.franka_sim.position_law_lag_s`)."""
    missing = franka_missing()
    if missing:
        raise ScenarioError(f"--via-franka-sim: {missing}")
    s = franka_scenario(scenario, note=note)
    if s.external_forces or getattr(s, "tissue", None):
        raise ScenarioError("external_forces / tissue: not simulated by the franky-sim path (the wall only); "
                            "allowed via franky-sim: none")
    out_dir = Path(out_dir) if out_dir is not None else None
    tmp = None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        scenario_file = out_dir / "scenario.yaml"
    else:
        tmp = tempfile.TemporaryDirectory()
        scenario_file = Path(tmp.name) / "scenario.yaml"
    scenario_file.write_text(dump_scenario(s))
    if config is None:
        config = FrankaControlConfig(velocity_feedforward_s=position_law_lag_s())
    controller = FrankaController(s, config=config)
    wall = math.nan
    with FrankaSim(scenario_file) as sim:
        sim.wait_ready()
        robot = connect_robot(sim.host, controller.config, controller.station)
        if on_running is not None:
            on_running(sim, controller)
        report = None
        if progress:
            def report(t, duration):
                print(f"  {int(100 * t / duration):3d}%  t = {t:.2f} / {duration:g} s (via franky-sim)",
                      file=sys.stderr)
        wall0 = time.perf_counter()
        try:
            controller.run(robot, SimRecordFtSource(sim.record), progress=report)
        except FrankaStop as stop:
            print(f"rcm-drake: stopped: {stop}", file=sys.stderr)
        wall = time.perf_counter() - wall0
        del robot
    if tmp is not None:
        tmp.cleanup()
    signals = controller.signals()
    sim_s = float(signals["t"][-1]) if len(signals["t"]) else 0.0
    metrics = compute_metrics(signals, sim_s=sim_s, wall_s=wall)
    metrics["control_tick_us"] = controller.timer.statistics()
    metrics["franka"] = dict(controller.report(), simulator="franky-sim (MuJoCo)", host=sim.host)
    metrics["events"] = sorted(events(s, signals) + controller.events, key=lambda e: e["t"])
    metrics["inputs"] = controller_inputs_record(s, controller.controller.blocks.get("rcm_law"))
    result = RunResult(scenario=s, signals=signals, metrics=metrics, loop=controller)
    if out_dir is not None:
        np.savez_compressed(out_dir / "signals.npz", **signals)
        write_metrics(out_dir / "metrics.json", metrics)
        (out_dir / "diagram.dot").write_text(controller.diagram.GetGraphvizString(max_depth=2))
        write_diagram_svg(out_dir / "diagram.dot")
        if figures:
            write_figures(signals, out_dir, title=f"{robot_label(s.robot)}, {s.controller}, via franky-sim")
        if s.output.replay if replay is None else replay:
            write_replay(s, signals, out_dir / "replay.html", fps=s.output.replay_fps)
        write_run_report(out_dir, s, metrics)
        result.out_dir = out_dir
    return result


def summary(metrics: dict) -> str:
    """One JSON line of the numbers the CLI prints."""
    keys = ("rcm_error_mm", "port_force_N", "tip_error_mm", "control_tick_us")
    return json.dumps({k: metrics[k] for k in keys if k in metrics}, indent=1)
