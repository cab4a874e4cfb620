"""What a robot driver measures of the joints: positions quantised as encoders
are, and the driver's velocity estimate.

The velocity estimate is the one drake-iiwa-driver publishes as
``joint_velocity_estimated``: the backward difference of the measured positions
over one period T, low-passed by a first-order filter with a 40 Hz cutoff,

    v_k = a v_{k-1} + (1 - a) (q_k - q_{k-1}) / T,   a = 1 - T / (T + RC),
    RC = 1 / (2 pi f_c)

(T = 5 ms, f_c = 40 Hz in the driver: a = 0.443). It is a Drake discrete
``LinearSystem`` with state ``[q_prev - q0; v]`` (zero at the start pose) and a
direct feedthrough from q_k, so the value at t_k is computed from the position of
the same sample, as the driver does before it publishes.

Encoder resolution (assumption, a scenario parameter): 2 pi / 2^20 rad, about
6.0e-6 rad, i.e. a 20-bit count per joint revolution. KUKA does not publish the
resolution of the positions FRI reports; at the iiwa's reach (about 1 m) this is
a few micrometres, below the robot's specified pose repeatability.
"""
from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder, ConstantVectorSource, Demultiplexer, LinearSystem, Multiplexer

from rcm_drake.core.tick_timing import plant_callback

__all__ = ["DEFAULT_POSITION_RESOLUTION_RAD", "EncoderQuantiser", "velocity_estimator",
           "velocity_filter_alpha", "MeasuredJointSignals"]

#: 20 bits per joint revolution (an assumption, see the module docstring).
DEFAULT_POSITION_RESOLUTION_RAD = 2.0 * math.pi / 2**20


def velocity_filter_alpha(cutoff_hz: float, period: float) -> float:
    """The driver's filter coefficient ``a = 1 - T / (T + RC)``, RC = 1/(2 pi f_c);
    0 (no filtering) for an infinite cutoff."""
    if math.isinf(cutoff_hz):
        return 0.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return 1.0 - period / (period + rc)


def velocity_estimator(n: int, cutoff_hz: float, period: float) -> LinearSystem:
    """The driver's velocity estimate as a discrete LinearSystem (period T).

    Input u = q - q0 (n); state x = [q_prev - q0; v] (2n), zero at rest at q0;
    output y = v_k = a v + (1 - a)/T (u - (q_prev - q0)), and the update
    x' = [u; y]."""
    a = velocity_filter_alpha(cutoff_hz, period)
    g = (1.0 - a) / period
    eye, zero = np.eye(n), np.zeros((n, n))
    A = np.block([[zero, zero], [-g * eye, a * eye]])
    B = np.vstack([eye, g * eye])
    C = np.hstack([-g * eye, a * eye])
    D = g * eye
    return LinearSystem(A, B, C, D, period)


class EncoderQuantiser(LeafSystem):
    """Joint positions as an encoder reports them: ``q_meas = res round(q / res)``
    per joint (``res`` = 0: exact). Input ``q`` (n, rad); output ``q_measured`` (n),
    direct feedthrough. A non-finite position stays non-finite (a broken encoder
    is not hidden)."""

    def __init__(self, n: int, resolution_rad: float):
        super().__init__()
        if not (math.isfinite(resolution_rad) and resolution_rad >= 0):
            raise ValueError(f"resolution_rad must be a finite number >= 0 rad, got {resolution_rad!r}")
        self.resolution = float(resolution_rad)
        self.q_input = self.DeclareVectorInputPort("q", n)
        self.q_measured_output = self.DeclareVectorOutputPort(
            "q_measured", n, plant_callback(self._calc), prerequisites_of_calc={self.q_input.ticket()})

    def _calc(self, context, output):
        q = self.q_input.Eval(context)
        r = self.resolution
        output.SetFromVector(np.round(q / r) * r if r > 0 else q)


class MeasuredJointSignals(Diagram):
    """The plant-side measurement of the robot's joints, as a driver provides it.

    Input ``robot_state`` (2n, the plant's true [q; v]). Outputs
    ``position_measured`` (n: quantised q), ``velocity_estimated`` (n: the driver's
    filtered difference of the quantised q, see the module docstring) and
    ``robot_state_measured`` (2n: both stacked, what the controller's
    ``robot_state`` input takes in ``controller_inputs: measured``).
    ``q0`` is the start pose (the filter state is zero there: no start-up transient).
    Built from C++ systems but for the quantiser.
    """

    def __init__(self, n: int, q0, period: float, resolution_rad: float = DEFAULT_POSITION_RESOLUTION_RAD,
                 velocity_cutoff_hz: float = 40.0):
        Diagram.__init__(self)
        q0 = np.asarray(q0, float).reshape(-1)
        if q0.shape != (n,):
            raise ValueError(f"q0 must have {n} entries, got {q0.shape}")
        builder = DiagramBuilder()
        split = builder.AddNamedSystem("state_demux", Demultiplexer([n, n]))
        quantiser = builder.AddNamedSystem("encoder", EncoderQuantiser(n, resolution_rad))
        offset = builder.AddNamedSystem("minus_q0", ConstantVectorSource(-q0))
        shifted = builder.AddNamedSystem("q_minus_q0", Adder(2, n))
        velocity = builder.AddNamedSystem("velocity_estimator",
                                          velocity_estimator(n, velocity_cutoff_hz, period))
        stacked = builder.AddNamedSystem("measured_mux", Multiplexer([n, n]))
        c = builder.Connect
        c(split.get_output_port(0), quantiser.q_input)
        c(quantiser.q_measured_output, shifted.get_input_port(0))
        c(offset.get_output_port(), shifted.get_input_port(1))
        c(shifted.get_output_port(), velocity.get_input_port())
        c(quantiser.q_measured_output, stacked.get_input_port(0))
        c(velocity.get_output_port(), stacked.get_input_port(1))
        builder.ExportInput(split.get_input_port(), "robot_state")
        builder.ExportOutput(quantiser.q_measured_output, "position_measured")
        builder.ExportOutput(velocity.get_output_port(), "velocity_estimated")
        builder.ExportOutput(stacked.get_output_port(), "robot_state_measured")
        builder.BuildInto(self)
        self.set_name("measured_joint_signals")
