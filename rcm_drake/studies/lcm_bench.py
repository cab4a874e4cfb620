"""Full-length figures of the LCM work (issue 11), for ``rcm-drake bench``:
via-LCM against directly wired runs, message faults, measured-only inputs with
an identified payload (and the inertial compensation's residual against the
ideal one), the acceleration-derivation methods, identification statistics, and
from-log reproduction. Tests assert the same things on shortened runs."""
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from rcm_drake.analysis.metrics import lateral, shaft_axis
from rcm_drake.control.estimator import EstimatorConfig, RcmForceEstimator
from rcm_drake.hardware.from_log import from_log
from rcm_drake.hardware.session import run_via_lcm
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario, station_config
from rcm_drake.sim.identification import identify_for_scenario

__all__ = ["compensation_residual", "compare_runs", "lcm_bench", "lcm_markdown", "FAULTS_LATENCY_DROPS",
           "NOISE"]

#: One status period of latency on the driver's messages and 5 % of every channel's messages lost.
FAULTS_LATENCY_DROPS = ["lcm.faults.status.latency_periods=1", "lcm.faults.ft.latency_periods=1",
                        "lcm.faults.status.drop_rate=0.05", "lcm.faults.ft.drop_rate=0.05",
                        "lcm.faults.command.drop_rate=0.05"]
#: ATI Gamma noise (1x), quantisation and range, with a sensor bias to identify.
NOISE = ["sensor.enabled=true", "sensor.noise_scale=1.0", "sensor.seed=1",
         "sensor.bias=[0.01, -0.02, 0.005, 0.3, -0.2, 0.5]"]


def compensation_residual(scenario, station, signals) -> dict:
    """The payload compensation's residual: the estimator block (inputs fixed,
    rcm_drake.control.estimator) evaluated on the same F/T reading with the
    inputs the controller used (``robot_state_measured``,
    ``robot_acceleration_used``) and with the ideal ones (the plant's true q, v,
    vdot); the lateral difference of the RCM force estimate (case 1) is the
    residual. For scale, ``inertial_N``: what the inertial compensation itself
    removes (ideal inputs, with against without it). N, rms and max over the
    run, and their ratio."""

    n = len(station.q0)
    kwargs = dict(period=scenario.control_period_s)
    blocks = {name: RcmForceEstimator(station.control_plant, station.control_handles.robot,
                                      EstimatorConfig(compensate_inertia=inertia), **kwargs)
              for name, inertia in (("with", True), ("without", False))}
    contexts = {name: b.CreateDefaultContext() for name, b in blocks.items()}
    for name, b in blocks.items():
        b.GetInputPort("eta").FixValue(contexts[name], [scenario.instrument.eta0])

    def f_case1(name, reading, state, accel):
        b, c = blocks[name], contexts[name]
        b.GetInputPort("ft_wrench_S").FixValue(c, reading)
        b.GetInputPort("robot_state").FixValue(c, state)
        b.GetInputPort("robot_acceleration").FixValue(c, accel)
        return b.GetOutputPort("f_rcm_case1_W").Eval(c).copy()

    ft = np.asarray(signals["ft_wrench_S"])
    true = np.concatenate([signals["q"], signals["v"]], axis=1)
    used_state = np.asarray(signals.get("robot_state_measured", true))
    used_accel = np.asarray(signals.get("robot_acceleration_used", signals["robot_acceleration"]))
    a_true = np.asarray(signals["robot_acceleration"])
    axis = shaft_axis(signals["x_ee_W"], signals["x_ins_W"])
    res, inert = [], []
    for i in range(len(ft)):
        ideal = f_case1("with", ft[i], true[i], a_true[i])
        used = f_case1("with", ft[i], used_state[i], used_accel[i])
        bare = f_case1("without", ft[i], true[i], np.zeros(n))
        res.append(ideal - used)
        inert.append(ideal - bare)
    res = np.linalg.norm(lateral(np.array(res), axis), axis=1)
    inert = np.linalg.norm(lateral(np.array(inert), axis), axis=1)
    ok = np.isfinite(res)
    out = dict(residual_rms_N=float(np.sqrt(np.mean(res[ok] ** 2))), residual_max_N=float(np.max(res[ok])),
               inertial_rms_N=float(np.sqrt(np.mean(inert ** 2))), inertial_max_N=float(np.max(inert)))
    out["residual_over_inertial_rms"] = out["residual_rms_N"] / out["inertial_rms_N"] if out["inertial_rms_N"] else None
    return out


def compare_runs(a: dict, b: dict) -> dict:
    """Relative differences of two runs' metrics (b against a) and how often
    their case sequences agree (same sample times)."""
    out = {}
    for key in ("rcm_error_mm", "port_force_N"):
        for stat in ("max", "rms", "steady_max"):
            x, y = a["metrics"][key][stat], b["metrics"][key][stat]
            out[f"{key}.{stat}"] = (y - x) / x if x else None
    n = min(len(a["signals"]["case"]), len(b["signals"]["case"]))
    out["case_agreement"] = float(np.mean(a["signals"]["case"][:n] == b["signals"]["case"][:n]))
    return out


#: The servo model of these tables' measured runs: the station's own (exact), as when
#: docs/lcm.md's figures were made; the identified one is docs/servo_identification.md's.
SERVO_MODEL = "controller_inputs.servo_model=nominal"


def _scenario(name, *overrides):
    return load_scenario(DIAGRAMS_DIR / f"{name}.yaml", overrides=[SERVO_MODEL, *overrides])


def _run(scenario, via_lcm):

    wall = time.perf_counter()
    if via_lcm:
        r = run_via_lcm(scenario, figures=False, replay=False)
    else:
        r = run_scenario(scenario, figures=False, replay=False)
    wall = time.perf_counter() - wall
    return dict(metrics=r.metrics, signals=r.signals, wall_s=wall,
                station=r.loop.driver.station if via_lcm else r.loop.station, scenario=r.scenario)


def _summary(run) -> dict:
    m = run["metrics"]
    return dict(rcm_error_mm=m["rcm_error_mm"], port_force_N=m["port_force_N"],
                rcm_error_amplitude_mm=m["rcm_error_amplitude_mm"], case2_fraction=m["case2_fraction"],
                nan_free=m["nan_free"], wall_s=run["wall_s"], lcm=m.get("lcm", {}).get("controller"))


def _identification_stats(seeds, n_poses=12, samples=200, noise=1.0):

    s = _scenario("breathing_iiwa", *NOISE, f"sensor.noise_scale={noise}", f"payload.n_poses={n_poses}",
                  f"payload.samples_per_pose={samples}")
    station = RcmStation(station_config(s))
    rows = []
    for seed in range(seeds):
        r = identify_for_scenario(dataclasses.replace(s, sensor=dataclasses.replace(s.sensor, seed=seed)), station)
        rows.append((r["errors"]["mass_rel"], r["errors"]["com_mm"], r["budget"]["sigma_mass_rel"],
                     float(np.linalg.norm(r["budget"]["sigma_com_mm"])), r["budget"]["f_rcm_case1_error_N"]))
    a = np.array(rows)
    return dict(n_poses=n_poses, samples_per_pose=samples, noise_scale=noise, seeds=seeds,
                mass_error_rel_max=float(np.max(np.abs(a[:, 0]))), mass_error_rel_rms=float(np.sqrt(np.mean(a[:, 0] ** 2))),
                sigma_mass_rel=float(np.mean(a[:, 2])), com_error_mm_max=float(np.max(a[:, 1])),
                com_error_mm_rms=float(np.sqrt(np.mean(a[:, 1] ** 2))), sigma_com_mm=float(np.mean(a[:, 3])),
                f_rcm_error_N_max=float(np.max(a[:, 4])))


def lcm_bench(out_dir=None, quick: bool = False) -> dict:
    """The figures (full scenario durations unless ``quick``). Writes
    ``lcm_bench.json`` and ``lcm_bench.md`` to ``out_dir`` if given."""
    import tempfile


    dur = {"breathing_iiwa": 0.5, "tip_contact_iiwa": 0.5} if quick else {"breathing_iiwa": 20.0,
                                                                          "tip_contact_iiwa": 16.0}
    names = ("breathing_iiwa",) if quick else ("breathing_iiwa", "tip_contact_iiwa")
    T5 = "control_period_s=0.005"
    res = dict(quick=quick)
    print("LCM: via-LCM against directly wired ...", flush=True)
    res["via_lcm_vs_direct"] = rows = []
    for name in names:
        for mode in ("ideal",) if quick else ("ideal", "measured"):
            s = _scenario(name, f"duration_s={dur[name]}", T5, f"controller_inputs.mode={mode}")
            direct, lcm = _run(s, False), _run(s, True)
            rows.append(dict(scenario=name, inputs=mode, direct=_summary(direct), via_lcm=_summary(lcm),
                             difference=compare_runs(direct, lcm)))
    print("LCM: latency and drops ...", flush=True)
    res["faults"] = rows = []
    for mode in ("ideal",) if quick else ("ideal", "measured"):
        for seed in range(1 if quick else 3):
            seeds = [f"lcm.faults.status.seed={seed}", f"lcm.faults.ft.seed={seed + 10}",
                     f"lcm.faults.command.seed={seed + 20}"]
            s = _scenario("breathing_iiwa", f"duration_s={dur['breathing_iiwa']}", T5,
                          f"controller_inputs.mode={mode}", *FAULTS_LATENCY_DROPS, *seeds)
            rows.append(dict(inputs=mode, seed=seed, **_summary(_run(s, True))))
    print("LCM: measured-only inputs, identified payload, Gamma noise ...", flush=True)
    res["measured_identified"] = rows = []
    wirings = (("via LCM, 5 ms", 0.005, True),) if quick else (
        ("direct, 1 ms", 0.001, False), ("direct, 5 ms", 0.005, False), ("via LCM, 5 ms", 0.005, True))
    for label, period, via in wirings:
        for inputs in ("measured",) if quick else ("ideal", "measured"):
            # ideal: the model's payload, the bias removed by the start-up tare (today's practice)
            extra = (["payload.source=identified"] if inputs == "measured"
                     else ["payload.source=model", "estimator.tare_s=0.1"])
            s = _scenario("breathing_iiwa", f"duration_s={dur['breathing_iiwa']}", f"control_period_s={period}",
                          f"controller_inputs.mode={inputs}", *NOISE, *extra)
            run = _run(s, via)
            row = dict(wiring=label, inputs=inputs, **_summary(run))
            if inputs == "measured":
                row["compensation"] = compensation_residual(run["scenario"], run["station"], run["signals"])
            rows.append(row)
    print("LCM: acceleration derivation methods ...", flush=True)
    res["acceleration_methods"] = rows = []
    for method in ("servo",) if quick else ("servo", "command", "velocity"):
        for period in (0.005,) if quick else (0.001, 0.005):
            s = _scenario("breathing_iiwa", f"duration_s={min(dur['breathing_iiwa'], 8.0)}",
                          f"control_period_s={period}", "controller_inputs.mode=measured",
                          f"controller_inputs.acceleration={method}")
            run = _run(s, False)
            rows.append(dict(method=method, period_s=period, **_summary(run),
                             compensation=compensation_residual(run["scenario"], run["station"], run["signals"])))
    print("LCM: identification statistics ...", flush=True)
    res["identification"] = [_identification_stats(1 if quick else 20, n_poses=p, samples=k)
                             for p, k in (((12, 200),) if quick else ((12, 200), (6, 200), (12, 1)))]
    print("LCM: from-log reproduction ...", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        s = _scenario("breathing_iiwa", f"duration_s={dur['breathing_iiwa']}")
        run = run_via_lcm(s, out_dir=Path(tmp) / "run", figures=False, replay=False)
        m = from_log(Path(tmp) / "run" / "session.lcmlog", Path(tmp) / "log", figures=False)
        a, b = run.metrics["rcm_error_mm"], m["rcm_error_mm"]
        res["from_log"] = dict(run=a, from_log=b, relative_difference={k: (b[k] - a[k]) / a[k] for k in a},
                               samples=m["from_log"]["samples"])
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "lcm_bench.json").write_text(json.dumps(res, indent=1, default=float))
        (out_dir / "lcm_bench.md").write_text(lcm_markdown(res))
    print(lcm_markdown(res))
    return res


def lcm_markdown(r: dict) -> str:
    f3 = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    pct = lambda x: "-" if x is None else f"{100 * x:+.2f} %"  # noqa: E731
    L = ["# LCM, measured inputs, identification" + (" (quick)" if r["quick"] else ""), "",
         "## Via LCM against directly wired (5 ms control period, same inputs)", "",
         "| scenario | inputs | RCM error max / steady (mm), direct | via LCM | port force max (N) direct / via LCM "
         "| RCM max diff | port max diff | case agreement |", "|---|---|---|---|---|---|---|---|"]
    for row in r["via_lcm_vs_direct"]:
        d, v, x = row["direct"], row["via_lcm"], row["difference"]
        L.append(f"| {row['scenario']} | {row['inputs']} | {f3(d['rcm_error_mm']['max'])} / "
                 f"{f3(d['rcm_error_mm']['steady_max'])} | {f3(v['rcm_error_mm']['max'])} / "
                 f"{f3(v['rcm_error_mm']['steady_max'])} | {f3(d['port_force_N']['max'])} / "
                 f"{f3(v['port_force_N']['max'])} | {pct(x['rcm_error_mm.max'])} | {pct(x['port_force_N.max'])} "
                 f"| {100 * x['case_agreement']:.1f} % |")
    L += ["", "## One status period of latency, 5 % of the messages of every channel lost (breathing_iiwa)", "",
          "| inputs | seed | RCM error steady max (mm) | amplitude (mm) | port force steady max (N) | free runs | nan-free |",
          "|---|---|---|---|---|---|---|"]
    for row in r["faults"]:
        L.append(f"| {row['inputs']} | {row['seed']} | {f3(row['rcm_error_mm']['steady_max'])} | "
                 f"{f3(row['rcm_error_amplitude_mm'])} | {f3(row['port_force_N']['steady_max'])} | "
                 f"{(row['lcm'] or {}).get('free_runs', '-')} | {row['nan_free']} |")
    L += ["", "## Measured-only inputs with the identified payload, ATI Gamma noise and a sensor bias "
              "(breathing_iiwa; ideal: the model's payload and the start-up tare)", "",
          "| wiring | inputs | RCM error steady max (mm) | amplitude (mm) | compensation residual rms / max (N) "
          "| inertial compensation rms (N) |", "|---|---|---|---|---|---|"]
    for row in r["measured_identified"]:
        c = row.get("compensation")
        L.append(f"| {row['wiring']} | {row['inputs']} | {f3(row['rcm_error_mm']['steady_max'])} | "
                 f"{f3(row['rcm_error_amplitude_mm'])} | "
                 + (f"{c['residual_rms_N']:.4f} / {c['residual_max_N']:.4f} | {c['inertial_rms_N']:.4f} |" if c else "- | - |"))
    L += ["", "## Acceleration derivation (measured inputs, no sensor noise, directly wired)", "",
          "| method | control period | RCM error steady max (mm) | compensation residual rms (N) | residual / inertial |",
          "|---|---|---|---|---|"]
    for row in r["acceleration_methods"]:
        c = row["compensation"]
        L.append(f"| {row['method']} | {1e3 * row['period_s']:g} ms | {f3(row['rcm_error_mm']['steady_max'])} | "
                 f"{c['residual_rms_N']:.4f} | {f3(c['residual_over_inertial_rms'])} |")
    L += ["", "## Payload identification (1x Gamma noise, sensor bias identified)", "",
          "| poses | readings per pose | seeds | mass error max / rms | predicted 1 sigma | CoM error max / rms (mm) "
          "| predicted 1 sigma (mm) | RCM force error max (mN) |", "|---|---|---|---|---|---|---|---|"]
    for row in r["identification"]:
        L.append(f"| {row['n_poses']} | {row['samples_per_pose']} | {row['seeds']} | "
                 f"{100 * row['mass_error_rel_max']:.4f} / {100 * row['mass_error_rel_rms']:.4f} % | "
                 f"{100 * row['sigma_mass_rel']:.4f} % | {row['com_error_mm_max']:.4f} / {row['com_error_mm_rms']:.4f} | "
                 f"{row['sigma_com_mm']:.4f} | {1e3 * row['f_rcm_error_N_max']:.2f} |")
    fl = r["from_log"]
    L += ["", f"from-log of a via-LCM run ({fl['samples']} samples): RCM error max "
              f"{fl['run']['max']:.4f} mm (run) / {fl['from_log']['max']:.4f} mm (log), "
              f"relative difference {pct(fl['relative_difference']['max'])}."]
    return "\n".join(L) + "\n"
