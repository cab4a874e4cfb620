"""An external trocar tracker (optical markers, as in Sadeghian et al., J Intell Robot
Syst 2019): the trocar's true position and velocity from the plant, delivered with a
latency, Gaussian noise and a frame rate. It feeds ``controller: oracle`` (the
reference row of what a measured trocar gives) and, with ``observer.tracker_fusion:
axial``, the hybrid law's observer (the one direction the F/T sensor cannot see).

All Drake C++ systems: a MatrixGain picks the trocar's joint velocities (world axes:
the port frame is world-aligned) out of the plant state, a Multiplexer stacks
``[p; v]``, a DiscreteTimeDelay (whole control periods) delays them, and a RandomSource
(seeded through the closed loop's context, see ``TrocarTracker.seed_context``) adds the
noise through a MatrixGain and an Adder.
"""
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    Demultiplexer,
    DiscreteTimeDelay,
    MatrixGain,
    Multiplexer,
    PassThrough,
    RandomSource,
    ZeroOrderHold,
)

from rcm_drake.core.checks import ScenarioError, in_range, integer, nonneg, whole_multiple
from rcm_drake.plant.station import port_geometry

__all__ = ["TrackerConfig", "validate_tracker_config", "frame_steps", "TrocarTracker", "REQUIRED"]


#: What a tracker must state (no defaults: there is no generic tracker, and a perfect
#: one is a choice to be written down, all of them 0).
REQUIRED = ("latency_s", "position_noise_m", "frame_period_s")


@dataclass
class TrackerConfig:
    """The trocar tracker. No defaults for what it measures: ``latency_s``,
    ``position_noise_m`` and ``frame_period_s`` must be stated (NaN: not stated; a
    perfect tracker is all three 0, written out); ``velocity_noise_m_s`` too for a law
    that reads the velocity (the oracle; unstated, the velocity output is noise-free
    and a law that reads positions only, the hybrid observer, leaves it unread)."""

    latency_s: float = math.nan  # s, a whole number of control periods
    position_noise_m: float = math.nan  # per-axis standard deviation per frame (m)
    velocity_noise_m_s: float = math.nan  # per-axis standard deviation per frame (m/s)
    #: s between frames, a whole number of control periods (0: every control period).
    frame_period_s: float = math.nan
    seed: int = 0


def frame_steps(config: "TrackerConfig", period: float) -> int:
    """Control periods per tracker frame (1 when ``frame_period_s`` is 0)."""
    return max(int(round(config.frame_period_s / period)), 1)


def _stated(value) -> bool:
    return not (isinstance(value, float) and math.isnan(value))


def validate_tracker_config(c: TrackerConfig, where: str, period: float | None = None,
                            reads_velocity: bool = False) -> None:
    """Range checks naming ``where.field``; every field of :data:`REQUIRED` (and
    ``velocity_noise_m_s`` when ``reads_velocity``) must be stated."""
    required = REQUIRED + (("velocity_noise_m_s",) if reads_velocity else ())
    for name in required:
        if not _stated(getattr(c, name)):
            raise ScenarioError(
                f"{where}.{name}: not stated; allowed: a number (a tracker states its "
                f"{', '.join(required)}: there is no default tracker; a perfect one is all of "
                "them 0)")
    in_range(f"{where}.latency_s", c.latency_s, 0.0, 1.0, "s")
    in_range(f"{where}.frame_period_s", c.frame_period_s, 0.0, 1.0, "s")
    if period is not None:
        whole_multiple(f"{where}.latency_s", c.latency_s, period, "control_period_s", allow_zero=True)
        whole_multiple(f"{where}.frame_period_s", c.frame_period_s, period, "control_period_s",
                       allow_zero=True)
    nonneg(f"{where}.position_noise_m", c.position_noise_m)
    if _stated(c.velocity_noise_m_s):
        nonneg(f"{where}.velocity_noise_m_s", c.velocity_noise_m_s)
    integer(f"{where}.seed", c.seed)


class TrocarTracker(Diagram):
    """Inputs ``trocar_position_W`` (3, the station's) and ``plant_state`` (the
    station's full plant state); outputs ``x_trocar_measured_W`` (3, m) and
    ``v_trocar_measured_W`` (3, m/s): ``[p; v](t - latency) + noise``, the noise white
    Gaussian, sampled every ``period``. No latency: the measurement is the current
    one (direct feedthrough); latency L: the sample of ``round(L / period)`` periods
    ago (DiscreteTimeDelay). With ``frame_period_s`` > 0 each frame (taken at the
    multiples of it) is held until the next (ZeroOrderHold): a discrete update at the
    same instant as a frame still sees the previous one (Drake's simultaneous
    events), so a frame taken at t_j is first read at t_j + period."""

    def __init__(self, station, config: TrackerConfig, period: float):
        Diagram.__init__(self)
        validate_tracker_config(config, "tracker", period)
        self.config = config
        self._first_frame = np.concatenate((port_geometry(station.config)[0], np.zeros(3)))
        plant = station.plant
        nq = plant.num_positions()
        trocar = station.handles.trocar
        S = np.zeros((3, plant.num_multibody_states()))
        for i, name in enumerate(("trocar_x", "trocar_y", "trocar_z")):
            S[i, nq + plant.GetJointByName(name, trocar).velocity_start()] = 1.0
        b = DiagramBuilder()
        p_in = b.AddNamedSystem("position_in", PassThrough(3))
        v_sel = b.AddNamedSystem("trocar_velocity", MatrixGain(S))
        mux = b.AddNamedSystem("stack", Multiplexer([3, 3]))
        b.Connect(p_in.get_output_port(), mux.get_input_port(0))
        b.Connect(v_sel.get_output_port(), mux.get_input_port(1))
        out = mux.get_output_port()
        steps = int(round(config.latency_s / period))
        if steps > 0:
            delay = b.AddNamedSystem("latency", DiscreteTimeDelay(period, steps, 6))
            b.Connect(out, delay.get_input_port())
            out = delay.get_output_port()
        self.random_source = None
        v_noise = config.velocity_noise_m_s if _stated(config.velocity_noise_m_s) else 0.0
        sigma = [config.position_noise_m] * 3 + [v_noise] * 3
        if any(sigma):
            self.random_source = b.AddNamedSystem(
                "noise", RandomSource(RandomDistribution.kGaussian, 6, period))
            scale = b.AddNamedSystem("noise_std", MatrixGain(np.diag(sigma)))
            add = b.AddNamedSystem("add_noise", Adder(2, 6))
            b.Connect(self.random_source.get_output_port(), scale.get_input_port())
            b.Connect(out, add.get_input_port(0))
            b.Connect(scale.get_output_port(), add.get_input_port(1))
            out = add.get_output_port()
        k = frame_steps(config, period)
        self.hold = None
        if config.frame_period_s > 0 and k > 1:
            self.hold = hold = b.AddNamedSystem("frames", ZeroOrderHold(k * period, 6))
            b.Connect(out, hold.get_input_port())
            out = hold.get_output_port()
        demux = b.AddNamedSystem("split", Demultiplexer([3, 3]))
        b.Connect(out, demux.get_input_port())
        b.ExportInput(p_in.get_input_port(), "trocar_position_W")
        b.ExportInput(v_sel.get_input_port(), "plant_state")
        b.ExportOutput(demux.get_output_port(0), "x_trocar_measured_W")
        b.ExportOutput(demux.get_output_port(1), "v_trocar_measured_W")
        b.BuildInto(self)
        self.set_name("trocar_tracker")

    def seed_context(self, root_context) -> None:
        """Seed the noise from ``config.seed`` in the diagram's context (Drake's
        RandomSource draws from its context's generator; without this each instance
        takes the next of a process-wide sequence of seeds), and start the frame hold
        at the trocar's registered position at rest (what is read before the frame
        taken at t = 0 arrives)."""
        if self.hold is not None:
            self.hold.SetVectorState(self.hold.GetMyMutableContextFromRoot(root_context),
                                     self._first_frame)
        if self.random_source is not None:
            sub = self.random_source.GetMyMutableContextFromRoot(root_context)
            self.random_source.SetRandomContext(sub, RandomGenerator(self.config.seed))
