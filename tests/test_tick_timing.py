"""The per-tick cost record (core/tick_timing)."""
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

import rcm_drake.core.tick_timing as tt
from rcm_drake.core.tick_timing import (
    TICK_STATISTICS,
    TickClock,
    TickTimer,
    controller_callback,
    plant_callback,
    tick_statistics,
)


def test_statistics_of_known_samples():
    samples = np.arange(1, 1001, dtype=float)  # 1 .. 1000 us
    s = tick_statistics(samples, 0.0009)  # 900 us budget
    assert set(s) == set(TICK_STATISTICS)
    assert s["count"] == 1000
    assert s["p50"] == np.percentile(samples, 50)
    assert s["p99"] == np.percentile(samples, 99)
    assert s["max"] == 1000.0
    assert math.isclose(s["over_budget"], 100 / 1000)
    assert s["period_us"] == 900.0


def test_empty_is_nan_not_zero():
    s = tick_statistics([], 0.001)
    assert s["count"] == 0 and math.isnan(s["p99"]) and math.isnan(s["over_budget"])


def test_timer_keeps_counting_beyond_its_capacity():
    timer = TickTimer(0.001, capacity=4)
    for dt_us in (10, 20, 30, 40, 2000, 50):
        timer.add_ns(dt_us * 1000)
    s = timer.statistics()
    assert s["count"] == 6
    assert s["max"] == 2000.0
    assert math.isclose(s["over_budget"], 1 / 6)
    assert np.allclose(timer.samples_us(), [10, 20, 30, 40])


def test_timer_measures_wall_time():
    timer = TickTimer(0.001)
    timer.start()
    sum(range(20000))
    dt = timer.stop()
    assert dt > 0 and timer.count == 1 and timer.samples_us()[0] == dt / 1e3


# --- the clock over a simulation: what it counts (a fake nanosecond clock that the
# blocks advance, so the expected samples are exact; no timed assertion) -------------

class FakeNs:
    """Stands in for time.perf_counter_ns: advanced by the blocks' "work"."""

    def __init__(self):
        self.now = 0

    def __call__(self):
        return self.now


def _plant_block(fake, cost_ns):
    class Plant(LeafSystem):
        """A plant-side block whose output costs ``cost_ns`` and evaluates its
        ``inner`` output (a plant callback nested in a plant callback), which costs
        as much again."""

        def __init__(self):
            super().__init__()
            self.inner = self.DeclareVectorOutputPort("inner", 1, plant_callback(self._calc_inner))
            self.DeclareVectorOutputPort("y", 1, plant_callback(self._calc))

        def _calc_inner(self, context, output):
            fake.now += cost_ns
            output.SetAtIndex(0, context.get_time())

        def _calc(self, context, output):
            fake.now += cost_ns
            output.SetAtIndex(0, self.inner.Eval(context)[0])

    return Plant()


def _controller_block(fake, update_ns, output_ns, period):
    class Controller(LeafSystem):
        """A controller block: its update evaluates its own output (nested: counted
        once) and the plant's (excluded)."""

        def __init__(self):
            super().__init__()
            self.u = self.DeclareVectorInputPort("u", 1)
            self.DeclareDiscreteState(BasicVector([0.0]))
            self.y = self.DeclareVectorOutputPort("y", 1, controller_callback(self._calc))
            self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, controller_callback(self._update))

        def _calc(self, context, output):
            fake.now += output_ns
            output.SetAtIndex(0, self.u.Eval(context)[0])

        def _update(self, context, state):
            fake.now += update_ns
            state.get_mutable_vector(0).SetAtIndex(0, self.y.Eval(context)[0])

    return Controller()


def _run(monkeypatch, plant_ns, update_ns=300_000, output_ns=200_000, period=0.001, duration=0.05):
    fake = FakeNs()
    monkeypatch.setattr(tt, "_perf_ns", fake)
    builder = DiagramBuilder()
    plant = builder.AddSystem(_plant_block(fake, plant_ns))
    controller = builder.AddSystem(_controller_block(fake, update_ns, output_ns, period))
    builder.Connect(plant.GetOutputPort("y"), controller.u)
    simulator = Simulator(builder.Build())
    clock = TickClock(period)
    with clock.running():
        simulator.AdvanceTo(duration)
    return clock


def test_clock_counts_the_controller_callbacks_once_per_tick(monkeypatch):
    clock = _run(monkeypatch, plant_ns=0)
    s = clock.statistics()
    assert s["count"] == 50  # the updates at 0, 1, ..., 49 ms
    # update (300 us) + its nested output (200 us), one sample per tick
    assert np.allclose(clock.timer.samples_us(), 500.0)
    assert s["over_budget"] == 0.0


def test_clock_excludes_the_plant_callbacks_a_controller_pulls_in(monkeypatch):
    light = _run(monkeypatch, plant_ns=0).timer.samples_us()
    heavy = _run(monkeypatch, plant_ns=5_000_000).timer.samples_us()  # a 5 ms plant output
    assert np.array_equal(light, heavy)


def test_clock_counts_over_budget_ticks(monkeypatch):
    s = _run(monkeypatch, plant_ns=0, update_ns=900_000).statistics()  # 1.1 ms per 1 ms tick
    assert s["over_budget"] == 1.0 and s["p50"] == 1100.0


def test_callbacks_run_unchanged_without_a_clock():
    calls = []

    def f(context, out):
        calls.append((context, out))
        return 7

    assert controller_callback(f)("c", "o") == 7 and plant_callback(f)("c", "o") == 7
    assert calls == [("c", "o"), ("c", "o")]


def test_one_clock_at_a_time():
    with TickClock(0.001).running():
        with pytest.raises(RuntimeError, match="another TickClock"):
            with TickClock(0.001).running():
                pass
