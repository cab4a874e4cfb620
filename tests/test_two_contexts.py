"""One built closed-loop diagram simulated in two contexts at once: each gives
exactly what it gives alone (no state or scratch shared through the systems)."""
import numpy as np
from pydrake.systems.analysis import Simulator

from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario
from rcm_drake.sim.closed_loop import build_closed_loop, seed_context

DURATION = 1.0
CHUNK = 0.05


def _simulator(loop, seed, q_offset):
    """A simulator on a new context of the loop's diagram: the sensor's noise from
    ``seed``, the robot (plant and controller command) started ``q_offset`` away
    from q0 on its first joint."""
    context = loop.diagram.CreateDefaultContext()
    seed_context(loop.diagram.GetSubsystemByName("ft_sensor_model"), context, seed)
    if q_offset:
        station = loop.station
        q0 = station.q0 + np.eye(len(station.q0))[0] * q_offset
        plant = station.plant
        plant.SetPositions(plant.GetMyMutableContextFromRoot(context), station.handles.robot, q0)
        controller = loop.diagram.GetSubsystemByName("rcm_controller")
        ik_context, ik = controller.ik_state(context)
        ik_context.SetDiscreteState(ik.command_state, np.concatenate([q0, np.zeros(len(q0))]))
    simulator = Simulator(loop.diagram, context)
    simulator.Initialize()
    return simulator


def _logs(loop, simulator):
    context = simulator.get_context()
    return {name: sink.FindLog(context).data().copy() for name, sink in loop.loggers.items()}


def test_one_diagram_two_contexts_interleaved_give_what_each_gives_alone():
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa_noisy.yaml", [f"duration_s={DURATION}"])
    loop = build_closed_loop(s)
    assert loop.blocks and "ft_measured_S" in loop.loggers and "filter" in loop.blocks  # sensor, low-pass in
    # Drake's C++ systems in the loop keep it discrete: nothing for the simulator to integrate.
    assert loop.diagram.CreateDefaultContext().num_continuous_states() == 0
    setups = [(1, 0.0), (2, 0.002)]
    alone = []
    for seed, q_offset in setups:
        sim = _simulator(loop, seed, q_offset)
        sim.AdvanceTo(DURATION)
        alone.append(_logs(loop, sim))
    together = [_simulator(loop, seed, q_offset) for seed, q_offset in setups]
    t = 0.0
    while t < DURATION - 1e-12:
        t = min(t + CHUNK, DURATION)
        for sim in together:  # one after the other, chunk by chunk
            sim.AdvanceTo(t)
    for sim, ref in zip(together, alone):
        got = _logs(loop, sim)
        assert got.keys() == ref.keys()
        for name in ref:
            np.testing.assert_array_equal(got[name], ref[name], err_msg=name)
    # The two runs are different runs (noise and start), so sharing would show.
    for name in ("ft_measured_S", "f_rcm_hat_W", "robot_desired_state", "eta"):
        assert not np.array_equal(alone[0][name], alone[1][name]), name
