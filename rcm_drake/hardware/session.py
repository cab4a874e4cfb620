"""LCM sessions: both sides in one process on ONE in-process
``DrakeLcm("memq://")`` (``rcm-drake run --via-lcm``, tests, notebooks), and the
two separate processes of ``rcm-drake sim-driver`` and ``rcm-drake control``.

One-process lock step, per status period: the driver advances and publishes
(status, F/T, truth); the bus is pumped; the controller steps if it got a new
usable status and publishes its command (and telemetry); the command link
ticks; the bus is pumped (the driver latches the command at its next period).
Every message on the bus goes to ``DIR/session.lcmlog``.
"""
import dataclasses
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np

from rcm_drake.analysis.metrics import compute_metrics, write_metrics
from rcm_drake.hardware.lcm_controller import LcmController
from rcm_drake.hardware.sim_driver import DriverAborted, SimDriver
from rcm_drake.lcm.bus import Bus, as_bus
from rcm_drake.lcm.log import LcmLogWriter
from rcm_drake.outputs.diagram_picture import write_diagram_svg
from rcm_drake.outputs.figures import write_figures
from rcm_drake.outputs.replay import write_replay
from rcm_drake.outputs.report import write_run_report
from rcm_drake.outputs.run_folder import RunResult, events
from rcm_drake.plant.robots import robot_label
from rcm_drake.scenario import dump_scenario
from rcm_drake.sim.provenance import controller_inputs_record
from rcm_drake.sim.signals import assemble_signals

__all__ = ["lcm_scenario", "LcmSession", "run_via_lcm", "run_driver_loop", "run_control_loop"]


def lcm_scenario(scenario, note=None):
    """The scenario with ``control_period_s`` set to the driver's status period
    (the controller steps on each status). ``note(text)`` is told when it changes."""
    T = scenario.lcm.driver.status_period_s
    if abs(scenario.control_period_s - T) > 1e-12:
        if note:
            note(f"control_period_s set to the driver's status period {T:g} s "
                 f"(was {scenario.control_period_s:g} s)")
        scenario = dataclasses.replace(scenario, control_period_s=T)
    return scenario


class LcmSession:
    """Driver and controller on one bus (see the module docstring)."""

    def __init__(self, scenario, log_path=None, log_signals: bool = True):
        self.scenario = s = scenario
        self.bus = Bus("memq://")
        self.writer = LcmLogWriter(self.bus, log_path) if log_path else None
        self.driver = SimDriver(s, self.bus, log=log_signals)
        # The controller's model of the set-up is the same station description
        # (its control plant and start pose; the driver's plant is not touched).
        self.controller = LcmController(s, self.bus, log=log_signals, station=self.driver.station)
        self.ticks = self.driver.n_invalid + int(round(s.duration_s / s.control_period_s)) + 1

    def pump(self):
        self.bus.pump()

    def tick(self):
        t = self.driver.step()
        self.pump()
        self.controller.poll()
        if not self.controller.received_this_poll:
            self.controller.free_run()  # no status this period: do not stall the command stream
            self.pump()
        if self.controller.link is not None:
            self.controller.link.tick(t)
        self.pump()
        return t

    def run(self, progress: bool = False) -> float:
        """Run the scenario's duration; returns the wall time."""
        wall0 = time.perf_counter()
        last = -1
        for i in range(self.ticks):
            t = self.tick()
            if progress and t >= 0:
                pct = int(100 * t / self.scenario.duration_s)
                if pct // 25 > last:
                    last = pct // 25
                    print(f"  {pct:3d}%  t = {t:.2f} / {self.scenario.duration_s:g} s (via LCM)", file=sys.stderr)
        wall = time.perf_counter() - wall0
        self.flush()
        if self.writer is not None:
            self.writer.close()
        return wall

    def flush(self):
        """Deliver the messages still in the fault links (latency) without stepping
        either side, so that every message sent and not dropped is received."""
        links = [link for link in (self.driver.link, self.controller.link) if link is not None]
        t = self.driver.t
        for _ in range(256):
            if not any(link.pending() for link in links):
                break
            for link in links:
                link.tick(t)
            self.pump()
        self.pump()

    def signals(self) -> dict:
        d = self.driver.signals()
        c = self.controller.signals()
        t = d["robot_state"][0]
        tc = c["f_rcm_hat_W"][0]
        n = min(len(t), len(tc))
        if not np.allclose(t[:n], tc[:n], atol=1e-9):
            raise RuntimeError("driver and controller logs are not on the same time grid")
        plant = {name: data[:n] for name, (_, data) in d.items()}
        control = {name: data[:n] for name, (_, data) in c.items()}
        if "ft_measured_S" in plant:
            pass
        return assemble_signals(self.driver.station, t[:n], plant, control)

    def messages(self) -> dict:
        """Per channel: ``sent`` (by its publisher), ``dropped`` (by the fault model),
        ``received`` (by its subscriber: the controller or the driver) and
        ``logged`` (by the session log): with every message kept, received ==
        sent - dropped (+ the fault model's injected extras) after :meth:`flush`."""
        ch = self.scenario.lcm.channels
        d, c = self.driver.counts, self.controller.counts
        rows = {ch.status: (d["statuses"], c["status_received"]), ch.ft: (d["statuses"], c["ft_received"]),
                ch.truth: (d["statuses"], c["truth_received"] if self.controller.truth_channel else None),
                ch.command: (c["commands"], d["commands_received"]), ch.telemetry: (c["steps"], None)}
        out = {}
        for channel, (sent, received) in rows.items():
            stats = {}
            for link in (self.driver.link, self.controller.link):
                if link is not None and channel in link.stats:
                    stats = link.stats[channel]
            row = dict(sent=sent, dropped=stats.get("dropped", 0),
                       injected=stats.get("delivered", sent - stats.get("dropped", 0)) - sent + stats.get("dropped", 0))
            if received is not None:
                row["received"] = received
            if self.writer is not None:
                row["logged"] = self.writer.per_channel.get(channel, 0)
            out[channel] = row
        return out

    def lcm_report(self) -> dict:
        out = dict(driver=self.driver.counts, controller=self.controller.counts, messages=self.messages())
        for name, link in (("driver_link", self.driver.link), ("controller_link", self.controller.link)):
            if link is not None:
                out[name] = link.stats
        if self.writer is not None:
            out["log_messages"] = self.writer.count
        return out


def run_via_lcm(scenario, out_dir=None, progress: bool = False, figures: bool = True,
                replay: bool | None = None, log_path=None):
    """Run a scenario through the LCM adapters in one process; with ``out_dir``
    write the usual run folder plus ``session.lcmlog``. Returns a
    :class:`rcm_drake.outputs.run_folder.RunResult` (``loop`` is the session)."""

    s = lcm_scenario(scenario)
    out_dir = Path(out_dir) if out_dir is not None else None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        log_path = log_path or out_dir / "session.lcmlog"
    session = LcmSession(s, log_path=log_path)
    wall = session.run(progress=progress)
    signals = session.signals()
    metrics = compute_metrics(signals, sim_s=s.duration_s, wall_s=wall)
    metrics["events"] = sorted(events(s, signals) + session.driver.events + session.controller.events,
                               key=lambda e: e["t"])
    metrics["lcm"] = session.lcm_report()
    metrics["control_tick_us"] = session.controller.tick_clock.statistics()
    metrics["inputs"] = controller_inputs_record(
        s, session.controller.controller.blocks.get("rcm_law"),
        truth_channel=session.controller.truth_channel)
    result = RunResult(scenario=s, signals=signals, metrics=metrics, loop=session)
    if out_dir is not None:
        (out_dir / "scenario.yaml").write_text(dump_scenario(s))
        np.savez_compressed(out_dir / "signals.npz", **signals)
        write_metrics(out_dir / "metrics.json", metrics)
        # diagram.dot: the controller side (the control code behind its adapters);
        # diagram_driver.dot: the simulated driver.
        for name, diagram in (("diagram.dot", session.controller.diagram),
                              ("diagram_driver.dot", session.driver.diagram)):
            (out_dir / name).write_text(diagram.GetGraphvizString(max_depth=2))
            write_diagram_svg(out_dir / name)
        if figures:
            write_figures(signals, out_dir, title=f"{robot_label(s.robot)}, {s.controller}, via LCM")
        if s.output.replay if replay is None else replay:
            write_replay(s, signals, out_dir / "replay.html", fps=s.output.replay_fps)
        write_run_report(out_dir, s, metrics)
        result.out_dir = out_dir
    return result


# --- two processes ---------------------------------------------------------------

class _Stop:
    """SIGINT/SIGTERM -> a clean stop at the next loop iteration."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, *_):
        self.requested = True

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


def run_driver_loop(driver: SimDriver, bus, duration_s=None, realtime_rate: float = 1.0,
                    after_step=None, out=sys.stderr) -> int:
    """The sim-driver process: a status every period (paced at
    ``realtime_rate`` x wall clock; 0: as fast as possible) until
    ``duration_s`` of scenario time (None: forever) or Ctrl-C. Commands are
    handled while it waits. Returns the exit code (0; 1 if the driver aborted)."""
    bus = as_bus(bus)
    T = driver.period
    wall0 = time.monotonic()
    k = 0
    with _Stop() as stop:
        try:
            while not stop.requested:
                t = driver.step()
                if after_step is not None:
                    after_step(t)
                k += 1
                if duration_s is not None and t >= duration_s - 1e-12:
                    bus.pump()  # deliver the last messages (e.g. to a log)
                    break
                if realtime_rate > 0:
                    due = wall0 + k * T / realtime_rate
                    while not stop.requested:
                        left = due - time.monotonic()
                        if left <= 0:
                            break
                        bus.pump(max(1, int(left * 1e3)))
                bus.pump()
        except DriverAborted as e:
            print(f"rcm-drake sim-driver: error: {e}", file=out)
            return 1
        except KeyboardInterrupt:
            pass
    print(f"rcm-drake sim-driver: stopped at t = {driver.t:.3f} s; {json.dumps(driver.counts)}", file=out)
    return 0


def run_control_loop(controller: LcmController, bus, duration_s=None, wait_s: float = 0.1,
                     on_wait=None, out=sys.stderr) -> int:
    """The control process: wait for statuses (pumping ``bus``), step on each,
    until ``duration_s`` of controller time (None: forever) or Ctrl-C.
    ``on_wait()`` is called whenever a wait timed out with nothing received
    (e.g. a test's driver). Returns the exit code."""
    bus = as_bus(bus)
    waited = 0.0
    with _Stop() as stop:
        try:
            while not stop.requested:
                received = bus.pump(int(wait_s * 1e3))
                if received == 0:
                    waited += wait_s
                    if on_wait is not None:
                        on_wait()
                    elif waited >= 5.0 and not controller.started:
                        print(f"rcm-drake control: waiting for {controller.config.channels.status} ...", file=out)
                        waited = 0.0
                    continue
                waited = 0.0
                controller.poll()
                if controller.link is not None:
                    controller.link.tick(controller.t)
                if duration_s is not None and controller.started and controller.t >= duration_s - 1e-12:
                    break
        except KeyboardInterrupt:
            pass
    print(f"rcm-drake control: stopped at t = {controller.t:.3f} s; {json.dumps(controller.counts)}", file=out)
    return 0
