"""Two behaviour baselines of every scenario in diagrams/ (shortened runs, recorded by
tests/baseline/record_baseline.py):

1. ``figures.json``: the PROOF THAT THE CODE'S BEHAVIOUR IS UNCHANGED. Recorded from
   main before the package was reshaped, under the old defaults (ideal controller
   inputs, the model's payload, the observer's first guess 500 N/m): each file runs
   with those stated explicitly (record_baseline.LEGACY_OVERRIDES: ``controller_inputs.mode=ideal``,
   ``payload.source=model``, ``ik.hold_rcm_along_shaft=false``,
   ``supervisor.rate_limit_across_shaft=false``, and the
   observer's old guess for the hybrid files), so the
   same code path is compared. Noise-free scenarios to 1e-9 relative, noisy ones
   statistically (noise std and steady RCM error within 5 %), except those recorded
   with today's seeded noise (``same_realisation``: the compare_* files, recorded on
   c4a3bb7, the commit before the package's layers), which must give the same figures
   to 1e-9 too.
2. ``figures_measured.json``: TODAY'S DEFAULTS (measured controller inputs, the
   identified payload, the observer's generic first guess), each file as it runs
   without overrides, on shorter runs: recorded with today's seeded noise, so every
   file, noisy or not, to 1e-9 (the statistical comparison is kept for an entry
   recorded with another realisation, ``same_realisation`` false).

The noise std is taken on fresh readings (not stale, saturated or non-finite) and
compared as the mean over the six axes of its ratio to the recorded one (each axis
within 15 %): the noise is a new realisation (Drake's RandomSource), and per axis
the std of a run this short varies by up to ~10 % from one seed to the next (the
quantisation error follows the slowly varying true reading), in the old model too."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario

HERE = Path(__file__).parent / "baseline"
BASELINE = json.loads((HERE / "figures.json").read_text())
MEASURED = json.loads((HERE / "figures_measured.json").read_text())


def _recorder():
    spec = importlib.util.spec_from_file_location("record_baseline", HERE / "record_baseline.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


RECORD = _recorder()


@pytest.mark.parametrize("baseline", [BASELINE, MEASURED], ids=["ideal", "measured"])
def test_every_scenario_has_a_baseline(baseline):
    names = {p.stem for p in DIAGRAMS_DIR.glob("*.yaml")}
    assert set(baseline) <= names, "a scenario with a recorded baseline is gone"
    assert names <= set(baseline), f"no recorded baseline for {sorted(names - set(baseline))}"


def _compare(ref, got):
    if not ref["noisy"] or ref.get("same_realisation"):
        # noise-free, or recorded with the same seeded RandomSource: the same figures
        for key in ("rcm_error_mm", "port_force_N", "tip_error_mm"):
            for stat in ("max", "rms", "steady_max"):
                assert got[key][stat] == pytest.approx(ref[key][stat], rel=1e-9, abs=1e-12), (key, stat)
        np.testing.assert_allclose(got["q_final"], ref["q_final"], rtol=1e-9, atol=1e-12)
    else:
        ratio = np.array(got["noise_std_fresh"]) / np.array(ref["noise_std_fresh"])
        assert abs(ratio.mean() - 1.0) < 0.05, ratio
        assert np.all(np.abs(ratio - 1.0) < 0.15), ratio
        assert got["rcm_error_mm"]["steady_max"] == pytest.approx(
            ref["rcm_error_mm"]["steady_max"], rel=0.05)


@pytest.mark.parametrize("name", sorted(BASELINE))
def test_same_figures_as_before_the_refactor(name):
    """Baseline 1: the old defaults stated explicitly (ideal inputs, model payload)."""
    ref = BASELINE[name]
    path = DIAGRAMS_DIR / f"{name}.yaml"
    s = load_scenario(path, overrides=[f"duration_s={ref['duration_s']}"]
                      + RECORD.overrides(path, measured=False))
    assert s.controller_inputs.mode == "ideal" and s.payload.source == "model"
    r = run_scenario(s, figures=False, replay=False)
    _compare(ref, RECORD.figures(r.signals, r.metrics))


@pytest.mark.parametrize("name", sorted(MEASURED))
def test_same_figures_on_the_measured_defaults(name):
    """Baseline 2: each file on today's defaults (measured inputs, identified payload)."""
    ref = MEASURED[name]
    s = load_scenario(DIAGRAMS_DIR / f"{name}.yaml", overrides=[f"duration_s={ref['duration_s']}"])
    r = run_scenario(s, figures=False, replay=False)
    assert r.metrics["inputs"]["mode"] == "measured" and r.metrics["inputs"]["payload"] == "identified"
    _compare(ref, RECORD.figures(r.signals, r.metrics))
