"""Start-up tare of the F/T sensor: before the control loop starts, with the
robot at rest at its start pose and nothing touching the instrument, average
the sensor's readings and keep their offset from the model's payload reading.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from rcm_drake.plant import names
from rcm_drake.sensing.sensor_model import FtSensorModel


def expected_rest_reading(mass, p_S_Scm, R_WS, gravity=(0.0, 0.0, -9.81)):
    """The reading ``[torque; force]`` (load on the sensor, about S, in S) of
    an ideal sensor carrying a payload of ``mass`` with centre of mass
    ``p_S_Scm`` at rest, the sensor at orientation ``R_WS``."""
    f_S = mass * (np.asarray(R_WS).T @ np.asarray(gravity, float))
    return np.concatenate([np.cross(p_S_Scm, f_S), f_S])


def startup_tare(station, sensor_config, tare_s: float, period: float,
                 payload_mass: float, p_S_Scm) -> tuple:
    """``(offset, scatter_std)``: the offset (6) to subtract from the sensor's
    readings, and the readings' standard deviation about their mean (6, the noise
    as the sensor shows it at rest; ddof 1, zeros for a single reading).

    The station is put at its start state (robot at rest at q0, trocar
    centred, no scripted force); its true F/T reading there comes from the
    plant. The sensor model (with its bias, drift, noise and quantisation)
    turns it into ``round(tare_s / period)`` readings, taken before the run
    (a different noise seed than the run's own samples; the samples from
    t = period on, those with noise). The offset is their mean minus the reading
    an ideal sensor would give for the model's payload.
    """
    context = station.CreateDefaultContext()
    station.GetInputPort("robot_desired_state").FixValue(
        context, np.concatenate([station.q0, np.zeros(len(station.q0))]))
    station.GetInputPort("trocar_desired_state").FixValue(context, np.zeros(6))
    station.GetInputPort("external_force_W").FixValue(context, np.zeros(6))
    true_S = station.GetOutputPort("ft_wrench_S").Eval(context)
    plant = station.plant
    pc = station.GetSubsystemContext(plant, context)  # also when the station sits in a diagram
    R_WS = plant.CalcRelativeTransform(
        pc, plant.world_frame(), plant.GetFrameByName(names.SENSOR_FRAME)).rotation().matrix()
    expected = expected_rest_reading(payload_mass, p_S_Scm, R_WS)
    n = max(1, int(round(tare_s / period)))
    # The samples before the run: no scheduled faults, another seed.
    config = dataclasses.replace(sensor_config, dropouts=[], nonfinite_bursts=[],
                                 seed=(sensor_config.seed + 1) % 2**32)
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(np.asarray(true_S, dtype=float).copy()))
    sensor = builder.AddSystem(FtSensorModel(config, period=period))
    builder.Connect(source.get_output_port(), sensor.ft_wrench_true_input)
    logger = LogVectorOutput(sensor.ft_wrench_output, builder, period)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    diagram.SetRandomContext(simulator.get_mutable_context(), RandomGenerator(int(config.seed)))
    simulator.AdvanceTo(n * period)
    readings = logger.FindLog(simulator.get_context()).data().T[1:n + 1]
    mean = np.mean(readings, axis=0)
    if not np.all(np.isfinite(mean)):
        raise ValueError("estimator.tare_s: the sensor gave non-finite readings at rest")
    scatter = np.std(readings, axis=0, ddof=1) if n > 1 else np.zeros(6)
    return mean - expected, scatter
