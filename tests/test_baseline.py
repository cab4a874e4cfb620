"""Every scenario in diagrams/ gives the figures recorded from main before the
package was reshaped (tests/baseline/figures.json, recorded by
tests/baseline/record_baseline.py on shortened runs): noise-free scenarios to
1e-9 relative, noisy ones statistically (noise std and steady RCM error within 5 %),
except those recorded with today's seeded noise (``same_realisation``: the compare_*
files, recorded on c4a3bb7, the commit before the package's layers), which must give the
same figures to 1e-9 too.

The noise std is taken on fresh readings (not stale, saturated or non-finite) and
compared as the mean over the six axes of its ratio to the recorded one (each axis
within 15 %): the noise is a new realisation (Drake's RandomSource), and per axis
the std of a run this short varies by up to ~10 % from one seed to the next (the
quantisation error follows the slowly varying true reading), in the old model too."""
import json
from pathlib import Path

import numpy as np
import pytest

from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario

BASELINE = json.loads((Path(__file__).parent / "baseline" / "figures.json").read_text())


def _figures(signals, metrics):
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        "record_baseline", Path(__file__).parent / "baseline" / "record_baseline.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.figures(signals, metrics)


def test_every_scenario_has_a_baseline():
    names = {p.stem for p in DIAGRAMS_DIR.glob("*.yaml")}
    assert set(BASELINE) <= names, "a scenario with a recorded baseline is gone"
    assert names <= set(BASELINE), f"no recorded baseline for {sorted(names - set(BASELINE))}"


@pytest.mark.parametrize("name", sorted(BASELINE))
def test_same_figures_as_before_the_refactor(name):
    ref = BASELINE[name]
    s = load_scenario(DIAGRAMS_DIR / f"{name}.yaml", overrides=[f"duration_s={ref['duration_s']}"])
    r = run_scenario(s, figures=False, replay=False)
    got = _figures(r.signals, r.metrics)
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
