"""Benchmarks (``rcm-drake bench``): closed-loop speed against the plant
alone, the control chain against Drake's differential IK, accuracy against
the fixed-RCM baseline, cost growth with simulated time, and a profile.

Ratios are measured in one run, interleaved, with medians over repetitions:
the machine is shared and noisy, so absolute times vary between runs.
"""
from __future__ import annotations

import cProfile
import io
import json
import platform
import pstats
import time
from pathlib import Path

import numpy as np
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DoDifferentialInverseKinematics,
)

from rcm_drake.analysis.metrics import first_order_rcm_error
from rcm_drake.outputs.run_folder import run_scenario, simulate
from rcm_drake.plant import names
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario
from rcm_drake.sim.closed_loop import build_closed_loop, build_plant_only
from rcm_drake.sim.controller import RcmController
from rcm_drake.studies.compare_laws import law_overrides, run_comparison
from rcm_drake.studies.lcm_bench import lcm_bench
from rcm_drake.studies.sweep_bench import bench_sweep, sweep_bench_lines

MAIN = DIAGRAMS_DIR / "breathing_iiwa.yaml"
#: The per-tick cost's scenario (issue 19's targets): 2 cm p-p at 0.25 Hz, 1 x ATI Gamma
#: noise, 1 ms control, loggers on (as a direct run).
TICK_SCENARIO = DIAGRAMS_DIR / "compare_sine.yaml"
#: The laws whose per-tick cost the bench reports; a row ``<law> (blocks)`` runs that
#: law with each block a system of its own (``controller_assembly.fused: false``), the
#: assembly the fused one replaces, in the same run.
TICK_LAWS = ("fixed_rcm", "adaptive", "hybrid", "oracle", "adaptive (blocks)", "hybrid (blocks)")
BLOCKS_ROW = " (blocks)"


def _timed_sim(loop):
    _, wall = simulate(loop)
    return loop.scenario.duration_s / wall


def closed_loop_vs_plant(duration, repeats, periods=(0.001, 0.005)):
    """Real-time factors of the closed loop (as breathing_iiwa runs: with the safety
    supervisor) at each control period in ``periods`` (the plant stepping at 1 ms
    throughout), of the paper's four blocks only (no supervisor, 1 ms), and of the
    plant alone (same station, servo, sources and step; constant desired state): all
    interleaved in each repetition, medians over ``repeats``. Returns one entry per
    period (``by_period``) and, at the top level, the 1 ms figures."""
    def scenario(period, *extra):
        return load_scenario(MAIN, [f"duration_s={duration}", f"control_period_s={period}", *extra])

    closed = {p: [] for p in periods}
    blocks, plant = [], []
    four = scenario(periods[0], "supervisor.enabled=false")
    for _ in range(repeats):
        for p in periods:
            closed[p].append(_timed_sim(build_closed_loop(scenario(p), log=False)))
        blocks.append(_timed_sim(build_closed_loop(four, log=False)))
        plant.append(_timed_sim(build_plant_only(scenario(periods[0]))))
    p_med = float(np.median(plant))
    b_med = float(np.median(blocks))
    by_period = [dict(control_period_s=p, closed_loop_rtf=closed[p],
                      closed_loop_rtf_median=float(np.median(closed[p])),
                      ratio_closed_to_plant=float(np.median(closed[p])) / p_med) for p in periods]
    first = by_period[0]
    return dict(duration_s=duration, repeats=repeats, closed_loop_rtf=first["closed_loop_rtf"],
                four_blocks_rtf=blocks, plant_only_rtf=plant,
                closed_loop_rtf_median=first["closed_loop_rtf_median"], four_blocks_rtf_median=b_med,
                plant_only_rtf_median=p_med, ratio_closed_to_plant=first["ratio_closed_to_plant"],
                ratio_four_blocks_to_plant=b_med / p_med, by_period=by_period)


def per_step_counts(duration, period=0.001, scenario=MAIN, overrides=()):
    """Python work per control step of the closed loop (breathing_iiwa, supervisor
    on, or ``scenario`` with ``overrides``): the Python callbacks Drake makes (calls
    of this package's functions from C++: output, cache and update callbacks), and the
    port and cache evaluations made from Python (``Eval``, ``HasValue``), counted by
    cProfile over one run and divided by the number of control steps; with the
    callbacks by function."""
    s = load_scenario(scenario, [f"duration_s={duration}", f"control_period_s={period}", *overrides])
    loop = build_closed_loop(s, log=False)
    prof = cProfile.Profile()
    prof.enable()
    simulate(loop)
    prof.disable()
    steps = duration / period
    callbacks, evaluations = {}, {}
    for (file, line, fn), (_, calls, _, _, callers) in pstats.Stats(prof).stats.items():
        if "rcm_drake" in file:
            from_cpp = sum(c[1] if isinstance(c, tuple) else c for k, c in callers.items() if k[0] == "~")
            if from_cpp:
                name = f"{file.split('rcm_drake/')[-1]}:{fn}"
                callbacks[name] = callbacks.get(name, 0) + from_cpp / steps
        elif file == "~" and "pydrake.systems.framework" in fn and ("Eval" in fn or "HasValue" in fn):
            name = fn.split(" ")[-1].rstrip(">")
            evaluations[name] = evaluations.get(name, 0) + calls / steps
    return dict(duration_s=duration, control_period_s=period,
                callbacks_per_step=sum(callbacks.values()),
                evaluations_per_step=sum(evaluations.values()),
                callbacks=dict(sorted(callbacks.items(), key=lambda kv: -kv[1])),
                evaluations=evaluations)


def control_chain_vs_diff_ik(duration, repeats):
    """Median time per control step of the four blocks (one discrete update
    of the controller subsystem, on inputs recorded from a closed-loop run)
    and of Drake's DoDifferentialInverseKinematics at the same configurations."""
    # The paper's four blocks (estimator, selector, admittance, IK): no supervisor.
    s = load_scenario(MAIN, [f"duration_s={duration}", "output.replay=false",
                             "supervisor.enabled=false"])
    rec = run_scenario(s).signals
    loop = build_closed_loop(s, log=False)
    controller = RcmController(s, loop.station)
    context = controller.CreateDefaultContext()
    ports = {name: controller.GetInputPort(name) for name in
             ("ft_wrench_S", "robot_state", "robot_acceleration", "x_ins_desired_W",
              "v_ins_desired_W")}
    n = len(rec["t"])
    inputs = dict(ft_wrench_S=rec["ft_wrench_S"],
                  robot_state=np.hstack([rec["q"], rec["v"]]),
                  robot_acceleration=rec["robot_acceleration"],
                  x_ins_desired_W=rec["x_ins_desired_W"],
                  v_ins_desired_W=rec["v_ins_desired_W"])
    chain = []
    for _ in range(repeats):
        for i in range(n):
            for name, port in ports.items():
                port.FixValue(context, inputs[name][i])
            context.SetTime(rec["t"][i])
            t0 = time.perf_counter()
            update = controller.EvalUniquePeriodicDiscreteUpdate(context)
            chain.append(time.perf_counter() - t0)
            context.SetDiscreteState(update)

    diff_ik, failures = diff_ik_times(loop, rec, s.control_period_s, repeats)
    c = float(np.median(chain)) * 1e6
    d = float(np.median(diff_ik)) * 1e6
    return dict(samples=n, repeats=repeats, chain_us_median=c, diff_ik_us_median=d,
                ratio_chain_to_diff_ik=c / d, chain_us_p90=float(np.percentile(chain, 90)) * 1e6,
                diff_ik_us_p90=float(np.percentile(diff_ik, 90)) * 1e6,
                diff_ik_failures=int(failures))


def diff_ik_times(loop, rec, period, repeats):
    """(seconds per call, failures) of Drake's DoDifferentialInverseKinematics on the
    loop's control plant at each recorded configuration of ``rec`` (signals: q,
    x_ins_desired_W, v_ins_desired_W, x_ins_W), asking for the tip's velocity (a
    proportional correction of 20 1/s) with the robot at its velocity limits and the
    trocar's joints held: the same job as the IK's, Drake's way."""
    n = len(rec["t"])
    plant = loop.station.control_plant
    robot = loop.station.control_handles.robot
    pc = plant.CreateDefaultContext()
    params = DifferentialInverseKinematicsParameters(plant.num_positions(),
                                                    plant.num_velocities())
    params.set_time_step(period)
    # The robot at its published velocity limits; the trocar's joints held.
    lower = plant.GetVelocityLowerLimits().copy()
    upper = plant.GetVelocityUpperLimits().copy()
    trocar = loop.station.control_handles.trocar
    plant.SetVelocitiesInArray(trocar, np.zeros(plant.num_velocities(trocar)), lower)
    plant.SetVelocitiesInArray(trocar, np.zeros(plant.num_velocities(trocar)), upper)
    params.set_joint_velocity_limits((lower, upper))
    frame = plant.GetFrameByName(names.INS)
    diff_ik = []
    failures = 0
    for _ in range(repeats):
        for i in range(n):
            plant.SetPositions(pc, robot, rec["q"][i])
            V = np.concatenate([np.zeros(3), rec["v_ins_desired_W"][i]
                                + 20.0 * (rec["x_ins_desired_W"][i] - rec["x_ins_W"][i])])
            t0 = time.perf_counter()
            result = DoDifferentialInverseKinematics(plant, pc, V, frame, params)
            diff_ik.append(time.perf_counter() - t0)
            failures += result.status.name != "kSolutionFound"
    return diff_ik, failures


def control_tick_by_law(duration, repeats, laws=TICK_LAWS):
    """The controller's per-tick cost per law on :data:`TICK_SCENARIO` (1 ms control,
    the sensor model on, loggers on: a direct run): each law's closed loop and the
    plant alone interleaved, their real-time factors and ratio (medians over
    ``repeats``), the run's ``control_tick_us`` (each statistic's median over the
    repetitions) and its p99 against Drake's DoDifferentialInverseKinematics per call
    on the same machine (at the paper's law's recorded configurations). The ratios
    also in process CPU time (``*_cpu``), which a shared machine's other jobs disturb
    less than wall time. ``clock``: what measuring costs, the paper's law with and
    without the clock, interleaved."""
    def scenario(row):
        law = row.removesuffix(BLOCKS_ROW)
        assembly = ["controller_assembly.fused=false"] if row.endswith(BLOCKS_ROW) else []
        return load_scenario(TICK_SCENARIO, [f"duration_s={duration}", "output.replay=false",
                                             *law_overrides(law), *assembly])

    def timed(loop, clock=True):
        if not clock:
            loop.tick_clock = None
        cpu0 = time.process_time()
        _, wall = simulate(loop)
        cpu = time.process_time() - cpu0
        return (duration / wall, duration / cpu), loop.tick_clock.statistics() if clock else None

    runs = {law: [] for law in laws}
    plant, untimed, timed_adaptive = [], [], []
    for _ in range(repeats):
        for law in laws:
            plant.append(timed(build_plant_only(scenario(law)), clock=False)[0])
            runs[law].append(timed(build_closed_loop(scenario(law))))
        timed_adaptive.append(timed(build_closed_loop(scenario("adaptive")))[0])
        untimed.append(timed(build_closed_loop(scenario("adaptive")), clock=False)[0])
    p_med = float(np.median([w for w, _ in plant]))
    p_cpu = float(np.median([c for _, c in plant]))
    rec = run_scenario(load_scenario(TICK_SCENARIO, [f"duration_s={min(duration, 2.0)}",
                                                     "output.replay=false", "controller=adaptive"]),
                       figures=False, replay=False)
    ik_times, failures = diff_ik_times(rec.loop, rec.signals, rec.scenario.control_period_s,
                                       max(repeats, 2))
    diff_ik_us = float(np.median(ik_times)) * 1e6
    rows = []
    for law, results in runs.items():
        rtf = [w for (w, _), _ in results]
        cpu = float(np.median([c for (_, c), _ in results]))
        tick = {key: float(np.median([t[key] for _, t in results]))
                for key in ("count", "p50", "p99", "max", "mean", "period_us", "over_budget")}
        rows.append(dict(law=law, closed_loop_rtf=rtf, closed_loop_rtf_median=float(np.median(rtf)),
                         ratio_closed_to_plant=float(np.median(rtf)) / p_med,
                         ratio_closed_to_plant_cpu=cpu / p_cpu, control_tick_us=tick,
                         p99_over_diff_ik=tick["p99"] / diff_ik_us))
    return dict(scenario=TICK_SCENARIO.stem, duration_s=duration, repeats=repeats,
                plant_only_rtf=[w for w, _ in plant], plant_only_rtf_median=p_med, diff_ik_us_median=diff_ik_us,
                diff_ik_failures=int(failures), rows=rows,
                clock=dict(timed_rtf_median=float(np.median([w for w, _ in timed_adaptive])),
                           untimed_rtf_median=float(np.median([w for w, _ in untimed])),
                           ratio_timed_to_untimed=float(np.median([w for w, _ in timed_adaptive])
                                                        / np.median([w for w, _ in untimed])),
                           ratio_timed_to_untimed_cpu=float(np.median([c for _, c in timed_adaptive])
                                                            / np.median([c for _, c in untimed]))))


def tick_markdown(t: dict) -> list:
    """bench.md's per-tick table (:func:`control_tick_by_law`)."""
    lines = ["", f"## The controller's cost per control tick ({t['scenario']}, 1 x ATI Gamma noise, "
             f"1 ms control, {t['duration_s']:g} s, median of {t['repeats']})", "",
             "The wall time of the controller's own Python blocks per tick (metrics.json "
             "`control_tick_us`: the estimator, selector, filter, law, supervisor and IK and the "
             "Drake calls they make; not the plant), beside the closed loop's speed against the "
             f"plant alone ({t['plant_only_rtf_median']:.2f}x real time here) and Drake's "
             f"DoDifferentialInverseKinematics per call ({t['diff_ik_us_median']:.0f} us).", "",
             "| law | closed loop (x real time) | closed loop / plant alone (wall; CPU) | tick p50 (us) "
             "| tick p99 (us) | tick max (us) | over budget | p99 / diff-IK |",
             "|---|---|---|---|---|---|---|---|"]
    for row in t["rows"]:
        k = row["control_tick_us"]
        lines.append(f"| {row['law']} | {row['closed_loop_rtf_median']:.2f} | {row['ratio_closed_to_plant']:.3f}; "
                     f"{row['ratio_closed_to_plant_cpu']:.3f} "
                     f"| {k['p50']:.0f} | {k['p99']:.0f} | {k['max']:.0f} | {k['over_budget']:.1%} "
                     f"| {row['p99_over_diff_ik']:.2f} |")
    c = t["clock"]
    lines += ["", f"Measuring costs: the paper's law runs at {c['timed_rtf_median']:.2f}x real time with "
              f"the clock and {c['untimed_rtf_median']:.2f}x without (ratio "
              f"{c['ratio_timed_to_untimed']:.3f}; in CPU time {c['ratio_timed_to_untimed_cpu']:.3f}). On a shared machine the max (and a p99 near it) "
              "includes the process being descheduled."]
    return lines


def run_tick_bench(out_dir: Path, quick: bool = False) -> dict:
    """Only the per-tick cost (``rcm-drake bench --control-tick``): control_tick.json
    and control_tick.md."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t = control_tick_by_law(*((1.0, 1) if quick else (16.0, 1)))
    (out_dir / "control_tick.json").write_text(json.dumps(t, indent=1, default=float))
    md = "\n".join(["# rcm-drake: the controller's cost per tick" + (" (quick)" if quick else "")]
                   + tick_markdown(t)) + "\n"
    (out_dir / "control_tick.md").write_text(md)
    print(md)
    return t


def accuracy_sweep(duration, frequencies=(0.17, 0.25, 0.33), stiffnesses=(250.0, 1000.0)):
    """adaptive and fixed_rcm on breathing: steady peak RCM error and peak port
    force, with the first-order prediction beside each adaptive figure."""
    rows = []
    for f in frequencies:
        for k in stiffnesses:
            row = dict(frequency_hz=f, K_env=k)
            for controller in ("adaptive", "fixed_rcm"):
                s = load_scenario(MAIN, [f"duration_s={duration}", f"controller={controller}",
                                         f"trocar_motion.frequency_hz={f}",
                                         f"environment.K_env=[{k}, {k}, {k}]",
                                         "output.replay=false"])
                m = run_scenario(s).metrics
                row[controller] = dict(rcm_error_mm_steady_max=m["rcm_error_mm"]["steady_max"],
                                       rcm_error_amplitude_mm=m["rcm_error_amplitude_mm"],
                                       port_force_N_steady_max=m["port_force_N"]["steady_max"])
            tm = s.trocar_motion
            row["adaptive"]["first_order_mm"] = 1e3 * first_order_rcm_error(
                tm.amplitude_m, f, s.gains.K_adm, k, s.environment.B_env[0])
            rows.append(row)
    return dict(duration_s=duration, rows=rows)


def noise_report(duration, levels=(0.0, 1.0, 3.0, 10.0)):
    """What sensor noise costs: tip contact during breathing with the sensor
    model at ``levels`` x ATI Gamma noise (start-up tare, 20 Hz low-pass, 20 ms
    selector dwell):
    steady peak RCM error and port force, and how often the case selector
    picks the wrong case (truth: case 2 while the tip is loaded, else 1)."""
    base = DIAGRAMS_DIR / "tip_contact_iiwa.yaml"
    contact = (0.4 * duration, 0.75 * duration)
    rows = []
    for level in levels:
        s = load_scenario(base, [
            f"duration_s={duration}", "sensor.enabled=true", f"sensor.noise_scale={level}",
            "estimator.tare_s=0.1", "filter.cutoff_hz=20", "selector.dwell_s=0.02",
            "output.replay=false",
            f"external_forces=[{{at: tip, force_W: [0, 2, 0], start_s: {contact[0]}, "
            f"end_s: {contact[1]}, ramp_s: 0.1}}]"])
        r = run_scenario(s)
        sig, m = r.signals, r.metrics
        loaded = np.linalg.norm(sig["f_tip_W"], axis=1) > 1e-9
        truth = np.where(loaded, 2.0, 1.0)
        wrong = sig["case"] != truth
        # Below the selector's lateral-force threshold gamma_hat says nothing
        # and the selector keeps its case; both estimates are then ~zero.
        informative = sig["lateral_force"] >= s.estimator.min_lateral_force_N
        rows.append(dict(
            noise_scale=level, rcm_error_mm_steady_max=m["rcm_error_mm"]["steady_max"],
            port_force_N_steady_max=m["port_force_N"]["steady_max"],
            wrong_case_fraction=float(wrong.mean()),
            case2_without_contact=float(wrong[~loaded].mean()),
            case1_during_contact=float(wrong[loaded].mean()) if loaded.any() else None,
            wrong_case_informative=float(wrong[informative].mean()) if informative.any() else None,
            f_rcm_estimate_rms_N=m["f_rcm_estimate_error_N"]["rms"],
            events=len(m["events"])))
    return dict(duration_s=duration, contact_s=list(contact), rows=rows)


def cost_growth(durations):
    """Wall time of whole runs (build + simulate) against simulated time; the
    start-up cost (building and initialising) is reported apart."""
    rows = []
    for d in durations:
        s = load_scenario(MAIN, [f"duration_s={d}"])
        t0 = time.perf_counter()
        loop = build_closed_loop(s, log=False)
        build = time.perf_counter() - t0
        _, wall = simulate(loop)
        rows.append(dict(sim_s=d, startup_s=build, simulate_s=wall, per_sim_s=wall / d))
    sims = np.array([r["sim_s"] for r in rows])
    walls = np.array([r["simulate_s"] for r in rows])
    slope, intercept = np.polyfit(sims, walls, 1)
    return dict(rows=rows, fit_wall_per_sim_s=float(slope), fit_intercept_s=float(intercept))


def profile(duration, top=15):
    """cProfile of one closed-loop simulation: the top entries by own time."""
    s = load_scenario(MAIN, [f"duration_s={duration}"])
    loop = build_closed_loop(s, log=False)
    prof = cProfile.Profile()
    prof.enable()
    simulate(loop)
    prof.disable()
    stream = io.StringIO()
    stats = pstats.Stats(prof, stream=stream)
    stats.sort_stats("tottime")
    rows = []
    for (file, line, fn), (cc, nc, tt, ct, _) in sorted(
            stats.stats.items(), key=lambda kv: -kv[1][2])[:top]:
        rows.append(dict(function=f"{Path(file).name}:{line}({fn})", calls=nc,
                         own_us_per_step=1e6 * tt / (duration / s.control_period_s),
                         cumulative_s=ct))
    return dict(duration_s=duration, rows=rows)


def run_bench(out_dir: Path, quick: bool = False) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if quick:
        cfg = dict(loop=(0.5, 1), counts=0.5, chain=(0.5, 1), tick=(0.5, 1), sweep=2.0, noise=2.0,
                   growth=(0.5, 1.0), prof=0.5, frequencies=(0.25,), levels=(0.0, 3.0))
    else:
        cfg = dict(loop=(5.0, 5), counts=2.0, chain=(4.0, 3), tick=(16.0, 1), sweep=12.0, noise=12.0,
                   growth=(10.0, 20.0, 40.0), prof=5.0, frequencies=(0.17, 0.25, 0.33),
                   levels=(0.0, 1.0, 3.0, 10.0))
    results = dict(quick=quick, machine=dict(python=platform.python_version(),
                                             processor=platform.processor() or platform.machine()))
    print("closed loop against the plant alone ...", flush=True)
    results["closed_loop_vs_plant"] = closed_loop_vs_plant(*cfg["loop"])
    print("Python callbacks and evaluations per control step ...", flush=True)
    results["per_step"] = per_step_counts(cfg["counts"])
    print("control chain against Drake's differential IK ...", flush=True)
    results["control_chain_vs_diff_ik"] = control_chain_vs_diff_ik(*cfg["chain"])
    print("the controller's cost per tick, by law ...", flush=True)
    results["control_tick"] = control_tick_by_law(*cfg["tick"])
    print("accuracy against the fixed-RCM baseline ...", flush=True)
    results["accuracy"] = accuracy_sweep(cfg["sweep"], cfg["frequencies"])
    print("noise ...", flush=True)
    results["noise"] = noise_report(cfg["noise"], cfg["levels"])
    print("cost growth ...", flush=True)
    results["cost_growth"] = cost_growth(cfg["growth"])
    print("profile ...", flush=True)
    results["profile"] = profile(cfg["prof"])
    print("sweeps on Dask: 2 workers against 1 ...", flush=True)
    results["sweep"] = bench_sweep(out_dir / "sweep", quick=quick)
    results["lcm"] = lcm_bench(out_dir, quick=quick)
    (out_dir / "bench.json").write_text(json.dumps(results, indent=1, default=float))
    md = bench_markdown(results)
    (out_dir / "bench.md").write_text(md)
    print(md)
    results["compare_laws"] = run_comparison(out_dir, quick)
    return results


def bench_markdown(r: dict) -> str:
    c = r["closed_loop_vs_plant"]
    k = r["control_chain_vs_diff_ik"]
    lines = [
        "# rcm-drake benchmarks" + (" (quick)" if r["quick"] else ""), "",
        "Measured in one run on this machine; ratios are what to compare.", "",
        "| measure | value |", "|---|---|",
        f"| closed loop, real-time factor (median of {c['repeats']}, {c['duration_s']:g} s) "
        f"| {c['closed_loop_rtf_median']:.2f}x |",
        f"| plant alone (same station, constant desired state) | {c['plant_only_rtf_median']:.2f}x |",
        f"| closed loop / plant alone (1 ms control period) | {c['ratio_closed_to_plant']:.2f} |",
        *[f"| closed loop / plant alone ({1e3 * row['control_period_s']:g} ms control period, "
          f"closed loop {row['closed_loop_rtf_median']:.2f}x) | {row['ratio_closed_to_plant']:.2f} |"
          for row in c.get("by_period", [])[1:]],
        f"| closed loop with the four blocks only (no supervisor) | {c['four_blocks_rtf_median']:.2f}x |",
        f"| four blocks only / plant alone | {c['ratio_four_blocks_to_plant']:.2f} |",
        f"| control chain (4 blocks) per step, median | {k['chain_us_median']:.0f} us |",
        f"| Drake DoDifferentialInverseKinematics per step, median | {k['diff_ik_us_median']:.0f} us |",
        f"| chain / differential IK | {k['ratio_chain_to_diff_ik']:.2f} |",
    ]
    n = r.get("per_step")
    if n:
        lines += [
            f"| Python callbacks per control step (closed loop, supervisor on) | {n['callbacks_per_step']:.1f} |",
            f"| port/cache evaluations from Python per control step | {n['evaluations_per_step']:.1f} |",
            "", "Python callbacks per control step, by function "
            f"({n['duration_s']:g} s, cProfile call counts / steps):", "",
            "| callback | per step |", "|---|---|",
            *[f"| `{name}` | {count:.2f} |" for name, count in n["callbacks"].items()],
        ]
    if "control_tick" in r:
        lines += tick_markdown(r["control_tick"])
    lines += [
        "", "## Accuracy against the fixed-RCM baseline (breathing, 2 cm p-p)", "",
        "| f (Hz) | K_env (N/m) | adaptive RCM error amp. (mm) | first-order (mm) "
        "| adaptive peak port force (N) | fixed RCM error (mm) | fixed port force (N) |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in r["accuracy"]["rows"]:
        a, f = row["adaptive"], row["fixed_rcm"]
        lines.append(f"| {row['frequency_hz']:g} | {row['K_env']:g} | {a['rcm_error_amplitude_mm']:.3f} "
                     f"| {a['first_order_mm']:.3f} | {a['port_force_N_steady_max']:.3f} "
                     f"| {f['rcm_error_mm_steady_max']:.2f} | {f['port_force_N_steady_max']:.2f} |")
    nz = r["noise"]
    lines += ["", f"## What sensor noise costs (tip contact during breathing, {nz['duration_s']:g} s, "
              "tare, 20 Hz low-pass, 20 ms selector dwell)", "",
              "| noise (x ATI Gamma) | steady RCM error (mm) | steady port force (N) "
              "| wrong case | wrong where the lateral force is informative "
              "| case 2 without contact | case 1 during contact | supervisor events |",
              "|---|---|---|---|---|---|---|---|"]
    for row in nz["rows"]:
        c1 = row["case1_during_contact"]
        lines.append(f"| {row['noise_scale']:g} | {row['rcm_error_mm_steady_max']:.3f} "
                     f"| {row['port_force_N_steady_max']:.3f} | {row['wrong_case_fraction']:.1%} "
                     f"| {row['wrong_case_informative'] or 0.0:.1%} "
                     f"| {row['case2_without_contact']:.1%} | "
                     + (f"{c1:.1%}" if c1 is not None else "-") + f" | {row['events']} |")
    g = r["cost_growth"]
    lines += ["", "## Cost growth", "", "| simulated (s) | start-up (s) | simulate (s) | per simulated s |",
              "|---|---|---|---|"]
    for row in g["rows"]:
        lines.append(f"| {row['sim_s']:g} | {row['startup_s']:.2f} | {row['simulate_s']:.2f} "
                     f"| {row['per_sim_s']:.3f} |")
    lines.append(f"\nLinear fit: {g['fit_wall_per_sim_s']:.3f} s of wall time per simulated "
                 f"second, intercept {g['fit_intercept_s']:.2f} s.")
    lines += ["", "## Where the time goes (cProfile, own time per control step)", "",
              "| function | calls | own us/step |", "|---|---|---|"]
    for row in r["profile"]["rows"]:
        lines.append(f"| `{row['function']}` | {row['calls']} | {row['own_us_per_step']:.1f} |")
    lines += sweep_bench_lines(r["sweep"]) if "sweep" in r else []
    return "\n".join(lines) + "\n"
