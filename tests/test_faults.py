"""Issue 6 end to end: the real sensor (noise, tare, filter) and the fault
scenarios of diagrams/fault_*.yaml, each run to the end on the full plant:
no NaN reaches the plant, the events say what happened, and the robot is
still or back on task afterwards."""
import functools
import json

import numpy as np
import pytest

from rcm_drake.analysis.metrics import rcm_error_m
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario


@functools.lru_cache(maxsize=None)
def run(name, *overrides):
    scenario = load_scenario(DIAGRAMS_DIR / f"{name}.yaml", list(overrides))
    return run_scenario(scenario)


#: The fault scenarios whose run folder test_events_are_in_metrics_json reads: one
#: full run of each writes its folder (figures, report; no replay) and also serves the
#: test of that fault (the tests sharing it run in one xdist worker: loadgroup).
FOLDER_RUNS = ("fault_sensor_dropout", "fault_nonfinite_burst")


@pytest.fixture(scope="module")
def folder_run(tmp_path_factory):
    runs = {}

    def get(name):
        if name not in runs:
            scenario = load_scenario(DIAGRAMS_DIR / f"{name}.yaml")
            runs[name] = run_scenario(scenario, out_dir=tmp_path_factory.mktemp(name), replay=False)
        return runs[name]
    return get


def names(result):
    return {e["event"] for e in result.metrics["events"]}


def first(result, event):
    return min(e["t"] for e in result.metrics["events"] if e["event"] == event)


def back_on_task(result, last_s=0.5):
    """RCM error (mm) and tip error (mm) over the last ``last_s`` of the run."""
    s = result.signals
    end = s["t"] > s["t"][-1] - last_s
    rcm = 1e3 * rcm_error_m(s)[end].max()
    tip = 1e3 * np.linalg.norm(s["x_ins_W"][end] - s["x_ins_desired_W"][end], axis=1).max()
    return rcm, tip


def assert_safe(result):
    m = result.metrics
    assert m["nan_free"], m["non_finite_signals"]
    s = result.signals
    # What the controller sends to the servo is finite at every sample.
    assert np.all(np.isfinite(s["q_cmd"])) and np.all(np.isfinite(s["qdot_cmd"]))
    assert s["t"][-1] >= result.scenario.duration_s - 0.01  # ran to the end


def test_gamma_level_noise_keeps_breathing_accurate():
    r = run("breathing_iiwa_noisy", "duration_s=8")
    assert r.scenario.sensor.enabled and r.scenario.sensor.noise_scale == 1.0
    assert_safe(r)
    m = r.metrics
    assert m["rcm_error_mm"]["steady_max"] <= 1.0
    assert m["port_force_N"]["steady_max"] <= 0.5
    # The readings really were noisy and quantised.
    raw = r.signals["ft_measured_S"][:, 3:] - r.signals["ft_wrench_S"][:, 3:]
    assert 0.005 < raw[:, 0].std() < 0.05
    assert not m["events"]  # noise alone is not a fault


def test_tare_removes_a_sensor_bias():
    """The start-up tare belongs to the model's payload (payload.source=model, stated):
    with the identified payload (the default) the identification's bias is the tare."""
    bias = "sensor.bias=[0.02, -0.01, 0.0, 0.8, -0.5, 1.2]"
    model = "payload.source=model"
    tared = run("breathing_iiwa_noisy", "duration_s=2", bias, model)
    untared = run("breathing_iiwa_noisy", "duration_s=2", bias, model, "estimator.tare_s=0")
    # Untared, the 1 N lateral bias looks like a port force the RCM follows.
    assert untared.metrics["rcm_error_mm"]["steady_max"] > 1.5
    assert tared.metrics["rcm_error_mm"]["steady_max"] <= 1.0
    # the identified payload (the default) removes the bias without a tare
    identified = run("breathing_iiwa_noisy", "duration_s=2", bias, "estimator.tare_s=0")
    assert identified.metrics["inputs"]["payload"] == "identified"
    assert identified.metrics["rcm_error_mm"]["steady_max"] <= 1.0


@pytest.mark.xdist_group("fault_sensor_dropout")
def test_dropout_holds_the_robot_then_resumes(folder_run):
    r = folder_run("fault_sensor_dropout")
    assert_safe(r)
    drop = r.scenario.sensor.dropouts[0]
    assert {"sensor_stale on", "fault_dropout on", "holding on", "holding off"} <= names(r)
    # The hold starts once the data is older than max_dropout_s, and ends
    # recover_after_s after fresh data returns.
    sup = r.scenario.supervisor
    assert abs(first(r, "fault_dropout on") - (drop.start_s + sup.max_dropout_s)) < 0.006
    assert abs(first(r, "holding off") - (drop.start_s + drop.duration_s + sup.recover_after_s)) < 0.006
    s = r.signals
    held = (s["t"] > drop.start_s + 0.03) & (s["t"] < drop.start_s + drop.duration_s)
    assert np.abs(s["qdot_cmd"][held]).max() == 0.0  # still while held
    rcm, tip = back_on_task(r)
    assert rcm < 1.0 and tip < 0.1


def test_saturation_from_a_bump_is_flagged_and_survived():
    r = run("fault_sensor_saturation")
    assert_safe(r)
    assert {"sensor_saturated on", "fault_saturated on", "holding on", "holding off"} <= names(r)
    bump = r.scenario.external_forces[0]
    assert bump.start_s <= first(r, "fault_saturated on") <= bump.end_s
    sat = r.scenario.sensor.range[4]
    assert np.abs(r.signals["ft_measured_S"][:, 4]).max() <= sat  # clipped at the range
    rcm, tip = back_on_task(r)
    assert rcm < 1.0 and tip < 0.1


@pytest.mark.xdist_group("fault_nonfinite_burst")
def test_non_finite_burst_never_reaches_the_plant(folder_run):
    r = folder_run("fault_nonfinite_burst")
    assert_safe(r)  # q_cmd finite although the readings were NaN
    s = r.signals
    burst = r.scenario.sensor.nonfinite_bursts[0]
    during = (s["t"] >= burst.start_s) & (s["t"] < burst.start_s + burst.duration_s)
    assert np.isnan(s["ft_measured_S"][during]).all()
    assert "ft_measured_S" in r.metrics["non_finite_signals"]
    assert (s["estimate_held"][during] == 1.0).all()  # the estimator says so
    assert np.all(np.isfinite(s["f_rcm_hat_W"]))
    assert {"sensor_nonfinite on", "fault_nonfinite on", "holding on", "holding off"} <= names(r)
    rcm, tip = back_on_task(r)
    assert rcm < 1.0 and tip < 0.1


def test_trocar_jump_is_followed_at_the_capped_speed():
    r = run("fault_trocar_jump")
    assert_safe(r)
    assert "rcm_speed_capped on" in names(r)
    s = r.signals
    # The RCM catches up: the port force peaks, then returns to near zero.
    f = np.linalg.norm(s["f_port_W"], axis=1)
    assert f.max() > 1.0
    rcm, tip = back_on_task(r)
    assert rcm < 0.1 and tip < 0.1
    # The IK's RCM point never moved faster than the cap (plus the tip's
    # small motion).
    dt = np.diff(s["t"])
    v_rcm = np.linalg.norm(np.diff(s["x_rcm_W"], axis=0), axis=1) / dt
    assert v_rcm.max() <= r.scenario.supervisor.max_rcm_speed * 1.1


def test_tip_collision_freezes_the_adaptation_and_the_rcm_does_not_follow():
    r = run("fault_tip_collision")
    assert_safe(r)
    assert {"adaptation_frozen_tip_force on", "adaptation_frozen_tip_force off"} <= names(r)
    s = r.signals
    spike = r.scenario.external_forces[0]
    during = (s["t"] > spike.start_s + 0.02) & (s["t"] < spike.end_s - 0.01)
    assert (s["case"][during] == 2).mean() >= 0.9  # separated as a tip force
    assert r.metrics["rcm_error_mm"]["max"] <= 2.5
    rcm, tip = back_on_task(r)
    assert rcm < 1.0 and tip < 0.1


def test_start_near_a_singularity_stays_bounded_and_on_task():
    r = run("fault_near_singular")
    assert_safe(r)
    ik = r.loop.blocks["ik"]
    # The start is below the damping threshold: damped least squares is active.
    context = ik.CreateDefaultContext()
    assert ik.GetOutputPort("sigma_min").Eval(context)[0] < r.scenario.ik.damping_threshold
    # Bounded joint velocity commands, and the task is still done.
    assert np.abs(r.signals["qdot_cmd"]).max() < 1.0
    assert r.metrics["rcm_error_mm"]["max"] < 1.0
    assert r.metrics["tip_error_mm"]["max"] < 0.1


@pytest.mark.parametrize("name", [pytest.param(name, marks=pytest.mark.xdist_group(name))
                                  for name in FOLDER_RUNS])
def test_events_are_in_metrics_json(name, folder_run):
    events = json.loads((folder_run(name).out_dir / "metrics.json").read_text())["events"]
    assert events and all({"t", "event", "reason"} <= set(e) for e in events)
    assert all(isinstance(e["reason"], str) and len(e["reason"]) > 10 for e in events)
