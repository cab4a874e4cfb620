"""Which inputs a run's controller had: the ``inputs`` entry of ``metrics.json``, the
badge and sentence of the run report (rcm_drake.outputs.report).

The rule: the controller gets only what a real robot and sensor give, except under an
explicit choice. What is listed under ``ideal`` is each such choice in force: the
plant's true joint state and accelerations (``controller_inputs.mode: ideal``; over LCM
read from the simulated driver's truth channel), the simulated payload exactly
(``payload.source: model``), a noise-free F/T sensor (``sensor.enabled: false``, or
the sensor model at ``noise_scale`` 0), the
oracle law (the trocar measured by a tracker, the comparison's reference) and a tracker
with no latency and no noise.
"""
from __future__ import annotations

import math

from pydrake.geometry import MeshcatVisualizer
from pydrake.systems.framework import Diagram, InputPortIndex
from pydrake.systems.primitives import VectorLogSink

from rcm_drake.plant.measured_signals import MeasuredJointSignals
from rcm_drake.sensing.sensor_model import FtSensorModel
from rcm_drake.sensing.trocar_tracker import TrocarTracker
from rcm_drake.sim.live_view import RcmSceneLive
from rcm_drake.sim.signals import SignalLogger

__all__ = ["controller_inputs_record", "tracker_record", "ground_truth_reads",
           "GROUND_TRUTH_PORTS", "TRUTH_READERS"]

#: The station's ground-truth outputs: what no controller may read. (``ft_wrench_S``,
#: the F/T weld's reaction, is not one: it is the sensor's own reading, through the
#: sensor model, or noise-free with ``sensor.enabled: false``, which the record lists
#: as ideal.)
GROUND_TRUTH_PORTS = ("robot_state", "robot_acceleration", "port_force_W", "tip_force_W",
                      "trocar_position_W", "port_point_W", "K_env_W", "plant_state",
                      "body_poses", "query_object")
#: What may read them: the loggers (for the metrics), the instruments that measure them
#: (the joint signals a driver measures, the F/T sensor model, a trocar tracker) and
#: the live view.
TRUTH_READERS = (VectorLogSink, SignalLogger, MeasuredJointSignals, FtSensorModel, TrocarTracker,
                 RcmSceneLive, MeshcatVisualizer)


def _readers(system, index: int, path: str) -> list[str]:
    """The leaf input ports (``path/name.port``) input ``index`` of ``system`` feeds,
    through Diagrams; the allowed readers left out."""
    if isinstance(system, TRUTH_READERS):
        return []
    name = f"{path}/{system.get_name()}" if path else system.get_name()
    if isinstance(system, Diagram):
        out = []
        for inner, inner_index in system.GetInputPortLocators(InputPortIndex(index)):
            out += _readers(inner, int(inner_index), name)
        return out
    return [f"{name}.{system.get_input_port(index).get_name()}"]


def ground_truth_reads(diagram, station) -> list[str]:
    """Every connection of ``diagram`` (a closed loop) from a ground-truth output of
    ``station`` (:data:`GROUND_TRUTH_PORTS`) to anything but :data:`TRUTH_READERS`,
    followed into Diagrams (e.g. the controller) to the block that reads it, as
    ``"station.<port> -> <system path>.<input>"``; empty when the controller is kept from
    ground truth by construction."""
    truth = {int(station.GetOutputPort(name).get_index()): name
             for name in GROUND_TRUTH_PORTS if station.HasOutputPort(name)}
    out = []
    for (dst, in_index), (src, out_index) in diagram.connection_map().items():
        if src is station and int(out_index) in truth:
            out += [f"station.{truth[int(out_index)]} -> {reader}"
                    for reader in _readers(dst, int(in_index), "")]
    return sorted(out)


def tracker_record(config, reads_velocity: bool) -> dict | None:
    """The tracker a law assumes (its ``tracker_config``) as plain data, with
    ``perfect``: no latency and no noise on what the law reads (None: no tracker)."""
    if config is None:
        return None
    fields = ("latency_s", "position_noise_m", "velocity_noise_m_s", "frame_period_s", "seed")
    out = {}
    for name in fields:
        value = getattr(config, name)
        out[name] = None if isinstance(value, float) and math.isnan(value) else value
    read = ["latency_s", "position_noise_m"] + (["velocity_noise_m_s"] if reads_velocity else [])
    out["perfect"] = all(out[name] == 0 for name in read)
    return out


def controller_inputs_record(scenario, law=None, truth_channel: str | None = None,
                             truth_reads: list | None = None) -> dict:
    """The ``inputs`` entry of metrics.json for a run of ``scenario`` whose RCM law is
    ``law`` (the built system, for the tracker it reads; None: unknown). ``mode``,
    ``acceleration`` (how the controller's accelerations were had: ``servo`` /
    ``command`` / ``velocity`` model, or ``true`` in ideal), ``payload`` (identified |
    model), ``payload_inertia`` (its rotational inertia: identified | model),
    ``ft_sensor`` (model | noise-free), ``controller``, ``tracker`` (what the
    law assumed, :func:`tracker_record`, or None), ``truth_channel`` (the LCM channel of
    ground truth the controller read, or None), ``ground_truth_reads`` (the closed
    loop's connections of ground truth to the controller, :func:`ground_truth_reads`;
    None when not checked), ``ideal`` (the ideal or oracle
    choices in force, in words; empty for a run on measured inputs only) and
    ``ideal_or_oracle`` (``ideal`` not empty)."""
    s = scenario
    c = s.controller_inputs
    ideal = []
    if c.mode == "ideal":
        where = f" (over LCM from {truth_channel})" if truth_channel else ""
        ideal.append("true joint state and accelerations (controller_inputs.mode: ideal)" + where)
    if s.payload.source == "model":
        ideal.append("the simulated payload exactly (payload.source: model)"
                     + ("" if s.estimator.tare_s > 0 else
                        "; the case selector assumes the sensor configuration's noise (nothing read at rest)"))
    elif s.payload.inertia.source == "model":
        ideal.append("the simulated payload's rotational inertia (payload.inertia.source: model)")
    if not s.sensor.enabled:
        ideal.append("a noise-free F/T sensor (sensor.enabled: false)")
    elif s.sensor.noise_scale == 0:
        ideal.append("the F/T sensor model without noise (sensor.noise_scale: 0)")
    if c.mode == "measured" and c.acceleration == "servo" and c.servo_model == "nominal":
        ideal.append("the station's own servo gains and delay (controller_inputs.servo_model: nominal)")
    reference = getattr(law, "reference_law", None)  # a law that is a reference says so itself
    if reference:
        ideal.append(reference)
    config = getattr(law, "tracker_config", None) if law is not None else None
    tracker = tracker_record(config, reads_velocity=bool(getattr(law, "tracker_reads_velocity", False)))
    if tracker is not None and tracker["perfect"]:
        ideal.append("a perfect trocar tracker (no latency, no noise)")
    if truth_reads and c.mode != "ideal":
        ideal.append("ground truth wired to the controller: " + "; ".join(truth_reads))
    return dict(
        mode=c.mode,
        acceleration="true" if c.mode == "ideal" else c.acceleration,
        payload=s.payload.source,
        payload_inertia="model" if s.payload.source == "model" else s.payload.inertia.source,
        ft_sensor="model" if s.sensor.enabled else "noise-free",
        controller=s.controller,
        tracker=tracker,
        truth_channel=truth_channel,
        ground_truth_reads=truth_reads,
        ideal=ideal,
        ideal_or_oracle=bool(ideal),
    )
