"""Record the reference figures of every scenario in diagrams/ (shortened runs).

Two baselines, read by tests/test_baseline.py:

- ``figures.json`` (the default): the behaviour the package had before it was
  reshaped, under the OLD defaults (ideal controller inputs, the model's payload, the
  observer's first guess 500 N/m, 5 N s/m). Recorded on the commits named below with the
  defaults of then; re-recorded today it takes :data:`LEGACY_OVERRIDES`, which state
  those defaults explicitly (the paper's IK among them: the law's RCM velocity used as
  given, ``ik.hold_rcm_along_shaft=false``, and its rate limit on the whole vector,
  ``supervisor.rate_limit_across_shaft=false``), so that the same code path is
  compared:
      .venv/bin/python tests/baseline/record_baseline.py [NAME ...]
- ``figures_measured.json`` (``--measured``): today's defaults (measured controller
  inputs, the identified payload, the observer's generic first guess), as the files
  run without overrides, on shorter runs (:data:`MEASURED_DURATION`):
      .venv/bin/python tests/baseline/record_baseline.py --measured [NAME ...]

With scenario names it records only those, into the existing file: a scenario added to
diagrams/ later gets its entry from the commit that adds it (breathing_fr3: the commit
that added the FR3; tissue_*: the commit that added tissue, issue 20). (``noise_std_fresh`` was added later, recorded on ea01044, the last
commit with the old numpy noise table, whose figures are those of 51ded10.)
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
#: The measured baseline's default duration (s; the scripted events keep DURATION's).
MEASURED_DEFAULT_DURATION = 1.0
#: The defaults the first baseline was recorded under, stated explicitly (for every
#: file; the observer's only for the files whose law has one).
LEGACY_OVERRIDES = ["controller_inputs.mode=ideal", "payload.source=model",
                    "ik.hold_rcm_along_shaft=false", "supervisor.rate_limit_across_shaft=false"]
LEGACY_OBSERVER_OVERRIDES = ["law_settings.fallback_until_identified=false",
                             "law_settings.observer.K_env_initial=500.0",
                             "law_settings.observer.B_env_initial=5.0"]
FILES = {False: "figures.json", True: "figures_measured.json"}


def duration(name: str, measured: bool) -> float:
    return DURATION.get(name, MEASURED_DEFAULT_DURATION if measured else DEFAULT_DURATION)


def overrides(path, measured: bool) -> list:
    """The overrides of a baseline run of the scenario file ``path`` (duration aside):
    none for the measured baseline, the old defaults stated for the first."""
    if measured:
        return []
    from rcm_drake.scenario import load_scenario  # noqa: E402 (after sys.path in main)

    extra = list(LEGACY_OVERRIDES)
    if load_scenario(path).controller == "hybrid":
        extra += LEGACY_OBSERVER_OVERRIDES
    return extra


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


def main(args=()):
    sys.path.insert(0, str(ROOT))
    from rcm_drake.outputs.run_folder import run_scenario  # noqa: E402
    from rcm_drake.scenario import load_scenario  # noqa: E402

    measured = "--measured" in args
    only = [a for a in args if a != "--measured"]
    target = HERE / FILES[measured]
    result = json.loads(target.read_text()) if only else {}
    for path in sorted((ROOT / "diagrams").glob("*.yaml")):
        name = path.stem
        if only and name not in only:
            continue
        dur = duration(name, measured)
        s = load_scenario(path, overrides=[f"duration_s={dur}"] + overrides(path, measured))
        r = run_scenario(s, figures=False, replay=False)
        result[name] = dict(duration_s=dur, noisy=bool(s.sensor.enabled),
                            **figures(r.signals, r.metrics))
        if measured:
            # recorded with today's seeded noise: the same realisation, compared exactly
            result[name]["same_realisation"] = True
            result[name]["inputs"] = r.metrics["inputs"]
        print(name, result[name]["rcm_error_mm"], flush=True)
    target.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
