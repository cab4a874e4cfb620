"""Scenario files and the command line: every file loads; bad input gives one
clear message naming the field and what is allowed, exit status 2, no
traceback."""
import json
import subprocess
import sys

import numpy as np
import pytest

from rcm_drake.cli import main
from rcm_drake.scenario import (
    DIAGRAMS_DIR,
    ScenarioError,
    dump_scenario,
    list_scenarios,
    load_scenario,
)
from rcm_drake.scenario.trajectories import external_force, tip_path, trocar_displacement

MAIN = DIAGRAMS_DIR / "breathing_iiwa.yaml"

EXPECTED = {"breathing_iiwa", "breathing_iiwa_fixed", "breathing_virtual_arm", "circle_iiwa",
            "line_xarm7", "convergence_iiwa", "tip_contact_iiwa", "breathing_fr3"}


def test_every_scenario_file_loads_and_round_trips():
    names = {p.stem for p in list_scenarios()}
    assert EXPECTED <= names
    for path in list_scenarios():
        s = load_scenario(path)
        again = load_scenario(data=dump_scenario(s))
        assert again == s, path.name


def test_main_job_is_what_the_issue_says():
    s = load_scenario(MAIN)
    assert (s.robot, s.controller, s.duration_s) == ("iiwa14", "adaptive", 20.0)
    assert s.trocar_motion.kind == "sine" and 2 * s.trocar_motion.amplitude_m == 0.02
    assert s.trocar_motion.frequency_hz == 0.25
    assert s.environment.K_env == [500.0] * 3 and s.environment.B_env == [5.0] * 3
    assert s.gains.K_ins == [20.0] * 3 and s.gains.K_adm == 0.1
    assert s.tip_trajectory.kind == "hold"
    fixed = load_scenario(DIAGRAMS_DIR / "breathing_iiwa_fixed.yaml")
    assert fixed.controller == "fixed_rcm"
    assert dump_scenario(fixed).replace("fixed_rcm", "adaptive") == dump_scenario(s)


def test_overrides_set_nested_keys_with_yaml_values():
    s = load_scenario(MAIN, ["duration_s=3", "environment.K_env=[250, 250, 250]",
                             "gains.K_adm=0.05", "trocar_motion.kind=step"])
    assert s.duration_s == 3.0
    assert s.environment.K_env == [250.0, 250.0, 250.0]
    assert s.gains.K_adm == 0.05 and s.trocar_motion.kind == "step"


def test_numbers_in_exponent_form_are_numbers(tmp_path):
    """``6e-6`` (no decimal point: a string to YAML 1.1) is a number in a file and in
    --set, as a user writes it; ``5e`` is not."""
    path = tmp_path / "s.yaml"
    path.write_text("base: " + str(MAIN) + "\ncontroller_inputs: {position_resolution_rad: 6e-6}\n"
                    "sensor: {bias: [1e-2, 0, 0, 0, 0, -2E+0]}\n")
    s = load_scenario(path, ["gains.K_adm=5e-2"])
    assert s.controller_inputs.position_resolution_rad == 6e-6
    assert s.sensor.bias == [0.01, 0.0, 0.0, 0.0, 0.0, -2.0] and s.gains.K_adm == 0.05
    with pytest.raises(ScenarioError, match=r"gains\.K_adm: expected a number; got '5e'"):
        load_scenario(MAIN, ["gains.K_adm=5e"])


@pytest.mark.parametrize("override, field, allowed", [
    ("robot=ur5", "robot", "iiwa14 | xarm7 | virtual_arm | fr3 (built in), or a mapping"),
    ("controller=pid", "controller", "adaptive | fixed_rcm"),
    ("instrument.eta0=1.5", "instrument.eta0", "(0, 1)"),
    ("instrument.eta0=0", "instrument.eta0", "(0, 1)"),
    ("gains.K_adm=-0.1", "gains.K_adm", "> 0"),
    ("environment.K_env=[500, -1, 500]", "environment.K_env", "> 0"),
    ("duration_s=0", "duration_s", "> 0"),
    ("instrument.length_m=-0.4", "instrument.length_m", "> 0"),
    ("trocar_motion.kind=zigzag", "trocar_motion.kind", "none | sine | step | breathing"),
    ("tip_trajectory.kind=spiral", "tip_trajectory.kind", "hold | circle | line"),
    ("gainz.K_adm=1", "gainz", "allowed keys here"),
    ("gains.K_adm=fast", "gains.K_adm", "a number"),
    ("gains.K_ins=[1, 2]", "gains.K_ins", "3 finite numbers"),
    ("external_forces=[{at: knee, force_W: [1, 0, 0]}]", "external_forces[0].at", "port | tip"),
    ("control_period_s=0.0015", "control_period_s", "multiple"),
])
def test_bad_values_name_the_field_and_the_allowed_values(override, field, allowed):
    with pytest.raises(ScenarioError) as e:
        load_scenario(MAIN, [override])
    message = str(e.value)
    assert field in message and allowed in message, message


def test_unknown_key_in_a_file_is_named(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: iiwa14\ngains: {K_adm: 0.1, K_amd: 0.2}\n")
    with pytest.raises(ScenarioError, match=r"gains\.K_amd: unknown key; allowed keys here: K_ins"):
        load_scenario(bad)


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(ScenarioError, match="not found; the scenarios are"):
        load_scenario(tmp_path / "nope.yaml")
    bad = tmp_path / "broken.yaml"
    bad.write_text("robot: [iiwa14\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(bad)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"robot: \xff\xfe iiwa14\n")
    with pytest.raises(ScenarioError, match="cannot be read.*UTF-8"):
        load_scenario(binary)
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario(tmp_path)  # a folder is not a scenario file


def cli(*args):
    return subprocess.run([sys.executable, "-m", "rcm_drake.cli", *args],
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("args, field", [
    (["run", "nope.yaml", "--out", "x"], "nope.yaml"),
    (["run", str(MAIN), "--out", "x", "--set", "robot=ur5"], "robot"),
    (["run", str(MAIN), "--out", "x", "--set", "instrument.eta0=2"], "instrument.eta0"),
    (["run", str(MAIN), "--out", "x", "--set", "bogus=1"], "bogus"),
    (["run", str(MAIN), "--out", "x", "--set", "duration_s"], "key.sub=value"),
    (["run", str(MAIN), "--out", "x", "--set", "gains.K_adm=[1, 2"], "gains.K_adm"),
    (["run", str(MAIN), "--out", "x", "--set", "environment.K_env=[-5, 500, 500]"],
     "environment.K_env"),
])
def test_cli_bad_input_exits_2_with_one_line_and_no_traceback(args, field, tmp_path):
    p = cli(*args)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert field in p.stderr
    assert p.stderr.strip().count("\n") == 0  # one message


def test_cli_list_names_every_scenario(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in EXPECTED:
        assert name in out


def test_cli_run_writes_the_run_folder(tmp_path):
    out = tmp_path / "run"
    p = cli("run", str(MAIN), "--out", str(out), "--set", "duration_s=0.5", "--quiet")
    assert p.returncode == 0, p.stderr
    for name in ("scenario.yaml", "signals.npz", "metrics.json", "diagram.dot", "replay.html",
                 "port_force.png", "gamma_eta.png", "tip_errors.png", "rcm_error.png",
                 "paths_3d.png"):
        assert (out / name).is_file(), name
    resolved = load_scenario(out / "scenario.yaml")
    assert resolved.duration_s == 0.5
    assert "base:" not in (out / "scenario.yaml").read_text()  # fully resolved
    assert resolved == load_scenario(MAIN, ["duration_s=0.5"])  # the same scenario again
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["sim_s"] == 0.5 and metrics["nan_free"] is True
    signals = np.load(out / "signals.npz")
    n = len(signals["t"])
    assert n >= 0.5 * 100  # at least 100 Hz
    for key in ("x_trocar_W", "x_ee_W", "x_ins_W", "x_ins_desired_W", "f_port_W", "f_tip_W",
                "f_rcm_hat_W", "f_ins_hat_W"):
        assert signals[key].shape == (n, 3), key
    for key in ("gamma_hat", "eta", "case"):
        assert signals[key].shape == (n,), key
    assert signals["q"].shape == (n, 7) and signals["q_cmd"].shape == (n, 7)
    html = (out / "replay.html").read_text()
    assert html.startswith("<!DOCTYPE html>") or "<html" in html[:200]
    assert "meshcat" in html.lower()
    assert "digraph" in (out / "diagram.dot").read_text()


def test_time_functions():
    s = load_scenario(MAIN)
    m = s.trocar_motion
    d, v = trocar_displacement(m, 1.0)  # a quarter period of 0.25 Hz: the peak
    np.testing.assert_allclose(d, [0.01, 0, 0], atol=1e-12)
    np.testing.assert_allclose(v, [0, 0, 0], atol=1e-12)
    s = load_scenario(DIAGRAMS_DIR / "circle_iiwa.yaml")
    p0 = np.array([0.5, 0.0, 0.1])
    n = np.array([0.0, 0.0, -1.0])
    for t in np.linspace(0, 8, 17):
        p, v = tip_path(s.tip_trajectory, p0, n, t)
        assert abs((p - p0) @ n) < 1e-12  # in the plane normal to n
        assert abs(v @ n) < 1e-12
    centre = tip_path(s.tip_trajectory, p0, n, 4.0)[0] * 0.5 + p0 * 0.5
    for t in np.linspace(0, 8, 9):
        assert abs(np.linalg.norm(tip_path(s.tip_trajectory, p0, n, t)[0] - centre) - 0.01) < 1e-12
    s = load_scenario(DIAGRAMS_DIR / "tip_contact_iiwa.yaml")
    f_tip, f_port = external_force(s.external_forces, 9.0)
    np.testing.assert_allclose(f_tip, [0, 2, 0])
    np.testing.assert_allclose(f_port, 0)
    assert np.allclose(external_force(s.external_forces, 6.05)[0], [0, 1, 0])  # mid-ramp
    assert not external_force(s.external_forces, 12.5)[0].any()


# --- layering: base files, then --set, over the defaults --------------------------

def write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_base_files_chain_relative_to_the_file_that_names_them(tmp_path):
    write(tmp_path / "common" / "root.yaml",
          "robot: xarm7\nduration_s: 9.0\ngains: {K_adm: 0.3, K_rcm: 7.0}\n"
          "external_forces: [{at: tip, force_W: [0, 1, 0]}, {at: port, force_W: [1, 0, 0]}]\n")
    write(tmp_path / "common" / "middle.yaml",
          "base: root.yaml\ngains: {K_adm: 0.2}\nsensor: {enabled: true, seed: 3}\n")
    child = write(tmp_path / "runs" / "child.yaml",
                  "base: ../common/middle.yaml\nduration_s: 2.0\n"
                  "external_forces: [{at: port, force_W: [0, 0, 2]}]\n")
    s = load_scenario(child)
    assert s.robot == "xarm7"  # from the root, through the middle
    assert s.duration_s == 2.0  # the child wins
    assert (s.gains.K_adm, s.gains.K_rcm) == (0.2, 7.0)  # a mapping merges key by key
    assert s.gains.K_ins == [20.0] * 3  # the default where no layer says
    assert s.sensor.enabled and s.sensor.seed == 3
    assert [f.force_W for f in s.external_forces] == [[0.0, 0.0, 2.0]]  # a list is replaced
    # The resolved form has no base and loads back (from anywhere) to the same.
    text = dump_scenario(s)
    assert "base" not in text
    assert load_scenario(data=text) == s


def test_set_layers_over_the_files(tmp_path):
    s = load_scenario(MAIN, ["gains={K_adm: 0.3}", "sensor.enabled=true", "sensor.seed=4"])
    assert s.gains.K_adm == 0.3 and s.gains.K_ins == [20.0] * 3 and s.gains.null_space_gain == 5.0
    assert s.sensor.enabled and s.sensor.seed == 4
    noisy = load_scenario(DIAGRAMS_DIR / "fault_sensor_dropout.yaml", ["sensor.seed=9"])
    assert noisy.sensor.seed == 9 and noisy.sensor.dropouts[0].duration_s == 0.3
    with pytest.raises(ScenarioError, match=r"--set base: unknown key"):
        load_scenario(MAIN, ["base=other.yaml"])


def test_layered_diagrams_state_only_what_differs():
    """breathing_iiwa.yaml is the base of the other scenarios (directly, through
    breathing_iiwa_noisy.yaml, or through one more layer: a comparison scenario),
    breathing_iiwa_noisy.yaml of the fault ones; the fault files keep what the noisy one
    sets."""
    from pydrake.common.yaml import yaml_load_data

    noisy = load_scenario(DIAGRAMS_DIR / "breathing_iiwa_noisy.yaml")
    raw_of = {p.name: yaml_load_data(p.read_text()) for p in list_scenarios()}
    for path in list_scenarios():
        raw = raw_of[path.name]
        if path.stem == "breathing_iiwa":
            assert "base" not in raw
            continue
        chain = [raw["base"]]
        while chain[-1] not in ("breathing_iiwa.yaml", "breathing_iiwa_noisy.yaml"):
            assert chain[-1] in raw_of and len(chain) < 3, (path.name, chain)
            chain.append(raw_of[chain[-1]]["base"])
        if path.stem.startswith("fault_"):
            s = load_scenario(path)
            assert raw["base"] == "breathing_iiwa_noisy.yaml"
            assert (s.estimator, s.filter, s.selector) == (noisy.estimator, noisy.filter, noisy.selector)
            assert s.sensor.enabled and s.sensor.seed != noisy.sensor.seed


def test_base_problems_are_one_clear_error(tmp_path):
    a = write(tmp_path / "a.yaml", "base: b.yaml\nduration_s: 1.0\n")
    write(tmp_path / "b.yaml", "base: sub/c.yaml\n")
    write(tmp_path / "sub" / "c.yaml", "base: ../a.yaml\n")
    with pytest.raises(ScenarioError, match=r"base: the base files form a cycle \(.*a\.yaml -> "
                                            r".*b\.yaml -> .*c\.yaml -> .*a\.yaml\)"):
        load_scenario(a)
    me = write(tmp_path / "me.yaml", "base: me.yaml\n")
    with pytest.raises(ScenarioError, match="cycle"):
        load_scenario(me)
    missing = write(tmp_path / "missing.yaml", "base: nowhere/none.yaml\n")
    with pytest.raises(ScenarioError, match=r"base: file .*none\.yaml.* \(named in .*missing\.yaml\) "
                                            r"not found; allowed: a scenario file"):
        load_scenario(missing)
    for value in ("5", "''", "[a.yaml]"):
        wrong = write(tmp_path / "wrong.yaml", f"base: {value}\n")
        with pytest.raises(ScenarioError, match=r"base \(in .*wrong\.yaml\) = .* allowed: a scenario "
                                                r"file path"):
            load_scenario(wrong)
    write(tmp_path / "typo_base.yaml", "gains: {K_amd: 1.0}\n")
    child = write(tmp_path / "typo_child.yaml", "base: typo_base.yaml\n")
    with pytest.raises(ScenarioError, match=r"gains\.K_amd: unknown key.*\(in the base file "
                                            r".*typo_base\.yaml\)"):
        load_scenario(child)
    # A value out of range is judged on the merged result.
    write(tmp_path / "ok_base.yaml", "estimator: {tare_s: 0.5}\n")
    short = write(tmp_path / "short.yaml", "base: ok_base.yaml\nduration_s: 0.4\n")
    with pytest.raises(ScenarioError, match=r"estimator\.tare_s = 0\.5 .*below duration_s \(0\.4\)"):
        load_scenario(short)


@pytest.mark.parametrize("override, field, allowed", [
    ("plant.time_step=0.01", "plant.time_step", "(0, 0.005]"),
    ("plant.time_step=.nan", "plant.time_step", "(0, 0.005]"),
    ("plant.use_sampled_output_ports=true", "plant.use_sampled_output_ports", "false"),
    ("plant.discrete_contact_approximation=fast", "plant.discrete_contact_approximation",
     "tamsi | sap | similar | lagged"),
    ("plant.contact_model=soft", "plant.contact_model", "point | hydroelastic"),
    ("plant.bogus=1", "plant.bogus", "allowed keys here: time_step"),
    ("plant.time_step=0.002", "control_period_s", "multiple of plant.time_step (0.002)"),
    ("simulator.integration_scheme=magic", "simulator.integration_scheme", "runge_kutta3"),
    ("simulator.target_realtime_rate=-1", "simulator.target_realtime_rate", ">= 0"),
    ("simulator.max_step_size=0", "simulator.max_step_size", "> 0"),
    ("simulator.start_time=1", "simulator.start_time", "0"),
    ("supervisor.max_rcm_acceleration=-1", "supervisor.max_rcm_acceleration", "> 0"),
    ("ik.velocity_limit_scale=0", "ik.velocity_limit_scale", "> 0"),
    ("sensor.seed=-2", "sensor.seed", "[0, 4294967295]"),
    ("gains.K_rcm=0", "gains.K_rcm", "> 0"),
])
def test_drake_configs_and_new_fields_are_checked_at_load(override, field, allowed):
    with pytest.raises(ScenarioError) as e:
        load_scenario(MAIN, [override])
    message = str(e.value)
    assert field in message and allowed in message, message


def test_plant_and_simulator_configs_reach_drake_and_the_blocks_get_their_configs():
    from pydrake.systems.analysis import ExtractSimulatorConfig

    from rcm_drake.outputs.run_folder import make_simulator
    from rcm_drake.sim.closed_loop import build_closed_loop

    s = load_scenario(MAIN, ["duration_s=0.1", "plant.time_step=0.0005",
                             "simulator.target_realtime_rate=3.0", "simulator.max_step_size=0.05",
                             "supervisor.max_rcm_speed=0.04", "ik.joint_limit_margin=0.03"])
    loop = build_closed_loop(s, log=False)
    assert loop.station.plant.time_step() == 0.0005
    extracted = ExtractSimulatorConfig(make_simulator(loop))
    assert (extracted.target_realtime_rate, extracted.max_step_size) == (3.0, 0.05)
    b = loop.blocks
    assert b["supervisor"].config.max_rcm_speed == 0.04
    assert b["ik"].config.joint_limit_margin == 0.03 and b["ik"].gains.K_ins == s.gains.K_ins
    assert b["estimator"].config == s.estimator and b["selector"].config == s.selector
    default = make_simulator(build_closed_loop(load_scenario(MAIN, ["duration_s=0.1"]), log=False))
    assert default.get_target_realtime_rate() == 0.0  # as fast as possible, as before


def test_laws_own_their_settings():
    """A scenario with the paper's law carries no hybrid settings; the hybrid law's
    (gains, observer, tracker) are its law_settings, printed in full by resolve."""
    plain = dump_scenario(load_scenario(MAIN))
    assert "law_settings" not in plain
    for key in ("observer", "hybrid", "oracle", "tracker"):
        assert f"\n{key}:" not in "\n" + plain
    tracked = load_scenario(DIAGRAMS_DIR / "compare_sine_tracked.yaml")
    text = dump_scenario(tracked)
    assert "law_settings:\n" in text and "tracker_fusion: axial" in text
    assert "frame_period_s: 0.004" in text and "K_env_initial:" in text
    assert load_scenario(data=text) == tracked
    with pytest.raises(ScenarioError, match=r"^observer: unknown key; allowed keys here: robot, "):
        load_scenario(data="observer: {K_env_initial: 400}")
    # the hybrid law's settings do not follow a change of law
    assert load_scenario(DIAGRAMS_DIR / "compare_sine_tracked.yaml",
                         ["controller=adaptive"]).law_settings == {}


def test_no_scenario_starts_its_observer_at_the_true_wall():
    """The observer's first guess (a generic wall, ObserverConfig's defaults) is no true
    wall of any file in diagrams/: not a scenario's K_env or B_env, nor a change of them,
    nor a value a sweep file gives them (issue 18)."""
    from pydrake.common.yaml import yaml_load_data

    from rcm_drake.control.laws.hybrid.observer import ObserverConfig

    guess = ObserverConfig()
    walls = []  # (where, K values, B values)
    for path in list_scenarios():
        env = load_scenario(path).environment
        walls.append((path.name, list(env.K_env), list(env.B_env)))
        walls += [(f"{path.name} change", list(c.K_env), list(c.B_env)) for c in env.changes]
    for path in sorted((DIAGRAMS_DIR / "sweeps").glob("*.yaml")):
        data = yaml_load_data(path.read_text())
        for section in ("set", "grid", "zip"):
            for key, values in (data.get(section) or {}).items():
                values = values if section != "set" else [values]
                if key in ("environment.K_env", "environment.B_env"):
                    for v in values:
                        k = list(v) if key.endswith("K_env") else []
                        walls.append((f"{path.name} {section}.{key}", k, [] if k else list(v)))
    assert len(walls) > len(list_scenarios())
    for where, K, B in walls:
        assert guess.K_env_initial not in K, where
        assert guess.B_env_initial not in B, where
