"""The per-tick cost record (core/tick_timing)."""
import math

import numpy as np

from rcm_drake.core.tick_timing import TICK_STATISTICS, TickTimer, tick_statistics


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
