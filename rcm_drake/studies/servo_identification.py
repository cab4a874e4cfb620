"""The servo identified, not assumed (docs/servo_identification.md):
``python -m rcm_drake.studies.servo_identification [OUT_DIR]``.

For each true servo of the station (:data:`TRUE_SERVOS`: the nominal one, 50 %
softer, 50 % softer with a 3 ms delay, stiffer, with joint friction): the
identification's fit against the truth (kp, kd per joint, the delay), and the RCM
error of the paper's law (``adaptive``) and the hybrid law on the
diagrams/compare_sine.yaml conditions in measured mode, with the controller's
servo model

* ``exact``: ``servo_model: nominal``, the station's own servo law (kp, kd, delay;
  not its friction), which a simulation knows and a robot does not tell you;
* ``identified``: the start-up identification (the default);
* ``assumed``: the catalogue servo (kp 1e5, kd 632, no delay) as a file: what a
  user who does not identify would assume.

Every figure comes from :func:`rcm_drake.analysis.metrics.comparison_metrics` of the
logged signals (true trocar, true port force). Writes servo_identification.json and
.md in OUT_DIR.
"""
import json
import sys
import time
from pathlib import Path

import numpy as np

from rcm_drake.analysis import metrics as M
from rcm_drake.control.servo_model import ServoModel, save_servo_model
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.plant.station import ServoConfig
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario
from rcm_drake.sim.identification import identify_servo_for_scenario

__all__ = ["TRUE_SERVOS", "LAWS", "MODELS", "TARGET", "servo_overrides", "run_study", "study_markdown", "main"]

_NOMINAL = ServoConfig()
#: (key, label, the station's servo section as --set overrides)
TRUE_SERVOS = (
    ("nominal", "nominal (kp 1e5, kd 632)", {}),
    ("soft", "50 % softer (kp 5e4, kd 316)", {"kp": 5.0e4, "kd": 316.0}),
    ("soft_delay", "50 % softer, 3 ms delay", {"kp": 5.0e4, "kd": 316.0, "delay_s": 0.003}),
    ("stiff", "stiffer (kp 2e5, kd 894)", {"kp": 2.0e5, "kd": 894.0}),
    ("friction", "nominal + friction (0.1 N m s/rad, 0.05 N m)",
     {"viscous_friction": 0.1, "coulomb_friction": 0.05}),
)
LAWS = ("adaptive", "hybrid")
MODELS = ("exact", "identified", "assumed")
SCENARIO = "compare_sine"


def servo_overrides(servo: dict) -> list:
    return [f"servo.{k}={float(v)}" for k, v in servo.items()]


def _assumed_file(out_dir: Path) -> Path:
    """The catalogue servo as a model file (what one assumes without identifying)."""
    n = 7
    return save_servo_model(ServoModel(kp=[_NOMINAL.kp] * n, kd=[_NOMINAL.kd] * n,
                                       note="assumed: the catalogue servo, not identified"),
                            out_dir / "assumed_servo_model.yaml")


def run_study(out_dir, duration_s: float = 16.0, servos=TRUE_SERVOS, laws=LAWS) -> dict:
    """Run the grid (module docstring); returns and writes the results."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    assumed = _assumed_file(out_dir)
    base = [f"duration_s={float(duration_s)}", "controller_inputs.mode=measured", "output.replay=false"]
    fits, rows = {}, []
    for key, label, servo in servos:
        s = load_scenario(DIAGRAMS_DIR / f"{SCENARIO}.yaml", base + servo_overrides(servo))
        r = identify_servo_for_scenario(s)
        fits[key] = dict(label=label, kp=r["model"].kp, kd=r["model"].kd, delay_periods=r["model"].delay_periods,
                         residual_rms_rad=r["model"].residual_rms_rad, truth=r["truth"], errors=r["errors"])
        print(f"  servo {label}: delay {r['model'].delay_periods} (true {r['truth']['delay_periods']}), "
              f"kp error up to {100 * max(map(abs, r['errors']['kp_rel'])):.2f} %, kd up to "
              f"{100 * max(map(abs, r['errors']['kd_rel'])):.2f} %", flush=True)
        for law in laws:
            for model in MODELS:
                if key == "nominal" and model == "assumed":
                    continue  # the assumed servo is the nominal one: the exact row
                source = {"exact": "nominal", "identified": "identified", "assumed": str(assumed)}[model]
                s = load_scenario(DIAGRAMS_DIR / f"{SCENARIO}.yaml", base + servo_overrides(servo) + [
                    f"controller={law}", f"controller_inputs.servo_model={source}"])
                t0 = time.perf_counter()
                run = run_scenario(s, figures=False, replay=False)
                m = M.comparison_metrics(run.signals)
                row = dict(servo=key, label=label, law=law, model=model,
                           rcm_error_mm=m["rcm_error_mm"]["steady_max"],
                           lateral_port_force_N=m["lateral_port_force_N"]["steady_max"],
                           K_env_steady_max_rel=(m["K_env"] or {}).get("steady_max"),
                           nan_free=run.metrics["nan_free"], wall_s=time.perf_counter() - t0)
                rows.append(row)
                print(f"  {label}, {law}, {model}: {row['rcm_error_mm']:.4f} mm, "
                      f"{row['lateral_port_force_N']:.4f} N ({row['wall_s']:.0f} s)", flush=True)
    result = dict(scenario=SCENARIO, duration_s=duration_s, fits=fits, rows=rows)
    (out_dir / "servo_identification.json").write_text(json.dumps(result, indent=1))
    (out_dir / "servo_identification.md").write_text(study_markdown(result))
    return result


def study_markdown(result: dict) -> str:
    """The fit table and the RCM-error table (Markdown)."""
    lines = [f"Fit against the truth ({result['scenario']} station, measured positions, "
             "worst joint; the delay in 1 ms periods):", "",
             "| true servo | delay fitted (true) | kp error, worst joint | kd error, worst joint | "
             "residual, worst joint (urad) |", "|---|---|---|---|---|"]
    for f in result["fits"].values():
        e = f["errors"]
        worst = lambda v: max(v, key=abs)  # noqa: E731
        lines.append(f"| {f['label']} | {f['delay_periods']} ({f['truth']['delay_periods']}) | "
                     f"{100 * worst(e['kp_rel']):+.2f} % | {100 * worst(e['kd_rel']):+.2f} % | "
                     f"{1e6 * max(f['residual_rms_rad']):.1f} |")
    lines += ["", f"Steady peak trocar-to-axis RCM error (mm) and lateral port force (N), "
              f"{result['duration_s']:g} s runs, the second half:", "",
              "| true servo | law | exact model | identified | identified / exact | assumed (catalogue) | "
              "assumed / exact |", "|---|---|---|---|---|---|---|"]
    by = {(r["servo"], r["law"], r["model"]): r for r in result["rows"]}
    for key, f in result["fits"].items():
        for law in LAWS:
            ex, idf, asm = (by.get((key, law, m)) for m in MODELS)
            if ex is None:
                continue
            cell = lambda r: (f"{r['rcm_error_mm']:.4f} mm, {r['lateral_port_force_N']:.4f} N"  # noqa: E731
                              if r else "= exact")
            ratio = lambda r: f"{r['rcm_error_mm'] / ex['rcm_error_mm']:.2f}" if r else ""  # noqa: E731
            lines.append(f"| {f['label']} | {law} | {cell(ex)} | {cell(idf)} | {ratio(idf)} | "
                         f"{cell(asm)} | {ratio(asm)} |")
    return "\n".join(lines) + "\n"


#: The table's run length (s) and the target's (the issue's reference, 16 s).
TABLE_DURATION_S, TARGET_DURATION_S = 8.0, 16.0
#: The target condition: the true servo 50 % softer with a 3 ms delay.
TARGET = "soft_delay"


def main(argv=None) -> int:
    """``python -m rcm_drake.studies.servo_identification [OUT_DIR]`` (default
    out/servo_identification): the table at 8 s runs (every true servo), then the
    target condition at 16 s (in OUT_DIR/target); prints both."""
    argv = sys.argv[1:] if argv is None else list(argv)
    out = Path(argv[0] if argv else "out/servo_identification")
    table = run_study(out, TABLE_DURATION_S)
    target = run_study(out / "target", TARGET_DURATION_S, servos=[s for s in TRUE_SERVOS if s[0] == TARGET])
    print(study_markdown(table))
    print(study_markdown(target))
    rows = table["rows"] + target["rows"]
    return 0 if all(np.isfinite(r["rcm_error_mm"]) for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
