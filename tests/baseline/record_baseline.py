"""Record the reference figures of every scenario in diagrams/ (shortened runs).

Run once on the commit whose behaviour the refactor must keep:
    .venv/bin/python tests/baseline/record_baseline.py
It writes tests/baseline/figures.json, read by tests/test_baseline.py. With scenario
names (``record_baseline.py breathing_fr3``) it records only those, into the existing
file: a scenario added to diagrams/ later gets its entry from the commit that adds it
(breathing_fr3: the commit that added the FR3; tissue_*: the commit that added
tissue, issue 20).
(``noise_std_fresh`` was added later, recorded on ea01044, the last commit with
the old numpy noise table, whose figures are those of 51ded10.)
"""
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
#: Shortened durations (s): long enough for each scenario's scripted event.
DURATION = {"fault_sensor_dropout": 4.6, "fault_sensor_saturation": 4.3,
            "fault_tip_collision": 4.3, "fault_nonfinite_burst": 4.3,
            "fault_trocar_jump": 3.0, "breathing_virtual_arm": 7.0,
            "tip_contact_iiwa": 7.0,
            # the tissue tasks: into the contact (the tip touches at 3.1-3.2 s)
            "tissue_palpation_iiwa": 3.8, "tissue_slide_iiwa": 3.8, "tissue_retraction_iiwa": 3.8}
DEFAULT_DURATION = 2.5


def figures(signals, metrics) -> dict:
    out = {k: metrics[k] for k in ("rcm_error_mm", "port_force_N", "tip_error_mm")}
    out["q_final"] = [float(x) for x in signals["q"][-1]]
    if "ft_measured_S" in signals:
        # The sensor's noise: measured minus true reading, after the tare window.
        t = signals["t"]
        d = signals["ft_measured_S"] - signals["ft_wrench_S"]
        ok = np.all(np.isfinite(d), axis=1) & (t > 0.2)
        out["noise_std"] = [float(x) for x in np.std(d[ok], axis=0)]
        # The same on fresh readings only (not stale, not saturated, finite): the
        # noise proper, without the held readings of a dropout or a clipped axis,
        # which depend on the realisation far more than the noise does.
        fresh = ok & ~np.any(signals["sensor_status"] > 0.5, axis=1)
        out["noise_std_fresh"] = [float(x) for x in np.std(d[fresh], axis=0)]
    return out


def main(only=()):
    sys.path.insert(0, str(ROOT))
    from rcm_drake.outputs.run_folder import run_scenario  # noqa: E402
    from rcm_drake.scenario import load_scenario  # noqa: E402

    result = json.loads((HERE / "figures.json").read_text()) if only else {}
    for path in sorted((ROOT / "diagrams").glob("*.yaml")):
        name = path.stem
        if only and name not in only:
            continue
        dur = DURATION.get(name, DEFAULT_DURATION)
        s = load_scenario(path, overrides=[f"duration_s={dur}"])
        r = run_scenario(s, figures=False, replay=False)
        result[name] = dict(duration_s=dur, noisy=bool(s.sensor.enabled),
                            **figures(r.signals, r.metrics))
        print(name, result[name]["rcm_error_mm"], flush=True)
    (HERE / "figures.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
