"""The controller's per-tick cost in a direct run (issue 19): metrics.json's
``control_tick_us``, what it counts and what it leaves out. Speed itself is measured
by ``rcm-drake bench`` as ratios, never asserted here."""
import json
import time

import numpy as np

from rcm_drake.core.tick_timing import TICK_STATISTICS
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.plant.ft_readout import FtSensor
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario

DURATION = 0.3


def scenario(*extra):
    return load_scenario(DIAGRAMS_DIR / "breathing_iiwa_noisy.yaml",
                         [f"duration_s={DURATION}", "estimator.tare_s=0.05", "output.replay=false",
                          *extra])


def test_run_folder_has_the_control_tick_record(tmp_path):
    s = scenario()
    run_scenario(s, out_dir=tmp_path, figures=False, replay=False)
    tick = json.loads((tmp_path / "metrics.json").read_text())["control_tick_us"]
    assert set(tick) == set(TICK_STATISTICS)
    assert tick["count"] == round(DURATION / s.control_period_s)  # one sample per control tick
    assert tick["period_us"] == 1e6 * s.control_period_s
    assert 0 < tick["p50"] <= tick["p99"] <= tick["max"]
    assert 0.0 <= tick["over_budget"] <= 1.0
    assert 'id="control-tick"' in (tmp_path / "index.html").read_text()  # the report shows it


def test_the_tick_excludes_the_plant(monkeypatch):
    """A plant whose F/T readout costs 4 ms more per evaluation (pulled in by the
    estimator's input every tick) moves the controller's median tick by far less."""
    light = run_scenario(scenario(), figures=False, replay=False).metrics["control_tick_us"]
    slow_ns = 4_000_000
    calc = FtSensor._calc

    def slow_calc(self, context, output):
        calc(self, context, output)
        t0 = time.perf_counter_ns()
        while time.perf_counter_ns() - t0 < slow_ns:
            pass

    monkeypatch.setattr(FtSensor, "_calc", slow_calc)
    r = run_scenario(scenario(), figures=False, replay=False)
    heavy = r.metrics["control_tick_us"]
    wall_per_tick_us = 1e6 * r.metrics["wall_s"] / heavy["count"]
    assert wall_per_tick_us > 1e-3 * slow_ns  # the plant did get heavier
    assert heavy["count"] == light["count"]
    assert heavy["p50"] < light["p50"] + 0.25e-3 * slow_ns
    assert np.isfinite(heavy["p99"])
