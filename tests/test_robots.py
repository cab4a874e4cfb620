"""Robots as data (issue 17): the built-in table (models/robots.yaml) and a scenario's
own arm from a model file (``robot: {file, base_link, flange_link, q_nominal}``).

The held-out arm is a URDF this test writes itself (link lengths and offsets drawn
here, nobody's robot, no actuators in the file): it must run the main scenario
(diagrams/breathing_iiwa.yaml) with the paper's law. Every way a model can be unfit
gives one ScenarioError naming the field."""
import os
from pathlib import Path

import numpy as np
import pytest

from rcm_drake.analysis.metrics import first_order_rcm_error
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.plant.robots import MIN_REVOLUTE_JOINTS, ROBOTS, RobotFile, inspect_robot
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import DIAGRAMS_DIR, ScenarioError, dump_scenario, load_scenario, station_config

MAIN = DIAGRAMS_DIR / "breathing_iiwa.yaml"

# ---------------------------------------------------------------------------------------
# The held-out arm: a shoulder-elbow-wrist 7R arm (axes z y z y z y z at q = 0, the arm
# straight up), segment lengths and small lateral offsets drawn from a seeded generator
# in ranges around, but not at, any built-in robot's (iiwa 0.36/0.42/0.40/0.126).
# ---------------------------------------------------------------------------------------
_RNG = np.random.default_rng(1707)
#: base -> joint 2, joint 2 -> joint 4 (upper arm), joint 4 -> joint 6 (forearm), joint 6 -> flange
HELD_OUT_LENGTHS = (float(_RNG.uniform(0.27, 0.33)), float(_RNG.uniform(0.33, 0.39)),
                    float(_RNG.uniform(0.30, 0.36)), float(_RNG.uniform(0.08, 0.11)))
HELD_OUT_OFFSET_Y = float(_RNG.uniform(0.005, 0.02))  # elbow offset across the arm
AXES = ("0 0 1", "0 1 0", "0 0 1", "0 1 0", "0 0 1", "0 1 0", "0 0 1")
#: Where the joints sit along the arm at q = 0: (segment start, fraction of it).
JOINT_ANCHORS = ((0, 1.0), (0, 1.0), (1, 0.5), (1, 1.0), (2, 0.5), (2, 1.0), (3, 0.5))
#: A pose bent like an arm over a table: shoulder forward, elbow down, wrist down.
Q_NOMINAL = [0.0, 0.5, 0.0, 1.5, 0.0, 1.0, 0.0]
#: In the held-out arm's reach with the tool pointing down (its start pose solves).
PORT = [0.50, 0.0, 0.15]


def _inertial(mass, length):
    """A solid cylinder of radius 0.05 m along z, its centre half way up."""
    r = 0.05
    ixx = mass * (3 * r * r + length * length) / 12
    return (f'<inertial><origin xyz="0 0 {length / 2:.6f}"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx:.6g}" iyy="{ixx:.6g}" izz="{mass * r * r / 2:.6g}" '
            'ixy="0" ixz="0" iyz="0"/></inertial>')


def arm_urdf(*, n=7, joint_type=None, limit=None, branch=False, name="held_out_arm"):
    """URDF text of the held-out arm (or a broken variant: ``n`` joints, joint 3's
    ``joint_type`` replaced, joint 3's ``limit`` element replaced, a ``branch``: a
    revolute finger on link 2)."""
    lengths = HELD_OUT_LENGTHS
    # Joint i's origin in link i-1 (the previous joint's frame), from the anchors.
    z_at = [sum(lengths[:seg]) + frac * lengths[seg] for seg, frac in JOINT_ANCHORS]
    links = [f'<link name="base">{_inertial(4.0, 0.1)}</link>']
    joints = []
    for i in range(1, n + 1):
        dz = z_at[i - 1] - (z_at[i - 2] if i > 1 else 0.0)
        dy = HELD_OUT_OFFSET_Y if i == 4 else (-HELD_OUT_OFFSET_Y if i == 5 else 0.0)
        to_next = (z_at[i] if i < 7 else sum(lengths)) - z_at[i - 1]
        links.append(f'<link name="link_{i}">{_inertial(round(3.0 - 0.3 * i, 2), to_next)}</link>')
        kind = joint_type if (joint_type and i == 3) else "revolute"
        lim = limit if (limit is not None and i == 3) else \
            '<limit lower="-2.8" upper="2.8" effort="200" velocity="1.9"/>'
        joints.append(f'<joint name="joint_{i}" type="{kind}"><parent link="{"base" if i == 1 else f"link_{i - 1}"}"/>'
                      f'<child link="link_{i}"/><origin xyz="0 {dy:.6f} {dz:.6f}"/>'
                      f'<axis xyz="{AXES[i - 1]}"/>{lim}</joint>')
    last = f"link_{n}"
    links.append('<link name="tool_plate"/>')
    hand = sum(HELD_OUT_LENGTHS) - z_at[n - 1] if n == 7 else 0.05
    joints.append(f'<joint name="plate_fixed" type="fixed"><parent link="{last}"/>'
                  f'<child link="tool_plate"/><origin xyz="0 0 {hand:.6f}"/></joint>')
    if branch:
        links.append(f'<link name="finger">{_inertial(0.1, 0.05)}</link>')
        joints.append('<joint name="finger_joint" type="revolute"><parent link="link_2"/>'
                      '<child link="finger"/><origin xyz="0.05 0 0.1"/><axis xyz="1 0 0"/>'
                      '<limit lower="-1" upper="1" effort="10" velocity="1"/></joint>')
    return (f'<?xml version="1.0"?>\n<robot name="{name}">\n  ' + "\n  ".join(links + joints)
            + "\n</robot>\n")


def robot_override(path, **fields):
    model = dict(file=str(path), base_link="base", flange_link="tool_plate",
                 q_nominal=Q_NOMINAL)
    model.update(fields)
    items = ", ".join(f"{k}: {v!r}" if isinstance(v, str) else f"{k}: {v}" for k, v in model.items())
    return "robot={" + items.replace("'", '"') + "}"


PORT_OVERRIDE = f"port.trocar_position_W={PORT}"


@pytest.fixture(scope="module")
def held_out(tmp_path_factory):
    path = tmp_path_factory.mktemp("arm") / "held_out_arm.urdf"
    path.write_text(arm_urdf())
    return path


def assert_the_main_scenario_behaves(r):
    """The figures of breathing_iiwa (a few seconds of it) a robot must reach."""
    s, m = r.scenario, r.metrics
    assert m["nan_free"]
    for key, value in r.signals.items():
        assert np.all(np.isfinite(value)), key
    # The RCM error of the admittance law is the law's, not the arm's: the first-order
    # model (drake-notes.md) predicts it from K_adm and the wall; the iiwa's run of the
    # same scenario comes within 1.1 % of it (0.310 mm against 0.314 mm predicted,
    # tests/baseline), and tests/test_closed_loop.py holds the iiwa to 15 %. The same
    # 15 % here: an arm whose IK or servo did not keep up would add to the law's error.
    predicted_mm = 1e3 * first_order_rcm_error(
        s.trocar_motion.amplitude_m, s.trocar_motion.frequency_hz, s.gains.K_adm,
        s.environment.K_env[0], s.environment.B_env[0])
    assert abs(m["rcm_error_mm"]["steady_max"] - predicted_mm) <= 0.15 * predicted_mm
    # The bounds tests/test_closed_loop.py sets the iiwa on this scenario.
    assert m["port_force_N"]["steady_max"] <= 0.3
    assert m["tip_error_mm"]["rms"] <= 0.5
    assert 0.2 <= m["eta"]["min"] and m["eta"]["max"] <= 0.3
    # The trocar really moved (2 cm peak to peak): the small error is the RCM following.
    assert np.ptp(r.signals["x_trocar_W"][:, 0]) >= 0.015


# ---------------------------------------------------------------------------------------
# The held-out arm runs the main scenario with the paper's law
# ---------------------------------------------------------------------------------------
def test_held_out_arm_runs_the_main_scenario_with_the_papers_law(held_out, tmp_path):
    # A scenario file of the user's: base by absolute path, the arm by a relative one.
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "arm.urdf").write_text(held_out.read_text())
    scenario_file = tmp_path / "scenarios" / "mine.yaml"
    scenario_file.parent.mkdir()
    scenario_file.write_text(
        f"base: {MAIN}\n"
        "robot:\n  file: ../models/arm.urdf\n  base_link: base\n  flange_link: tool_plate\n"
        f"  q_nominal: {Q_NOMINAL}\n"
        f"port: {{trocar_position_W: {PORT}}}\n"
        "duration_s: 4.0\n")
    s = load_scenario(scenario_file)
    assert s.controller == "adaptive" and s.trocar_motion.kind == "sine"  # the main scenario's
    assert isinstance(s.robot, RobotFile)
    assert Path(s.robot.file) == (tmp_path / "models" / "arm.urdf").resolve()
    r = run_scenario(s, figures=False, replay=False)
    station = r.loop.station
    plant = station.plant
    assert plant.GetModelInstanceName(station.handles.robot) == "held_out_arm"
    assert plant.num_positions(station.handles.robot) == 7
    assert plant.num_actuated_dofs(station.handles.robot) == 7  # added: the file has none
    assert_the_main_scenario_behaves(r)


def test_the_fr3_runs_its_breathing_scenario():
    s = load_scenario(DIAGRAMS_DIR / "breathing_fr3.yaml", ["duration_s=4.0"])
    assert s.robot == "fr3" and dump_scenario(s) == dump_scenario(
        load_scenario(MAIN, ["robot=fr3", "duration_s=4.0"]))  # only the arm differs
    r = run_scenario(s, figures=False, replay=False)
    station = r.loop.station
    assert station.plant.GetModelInstanceName(station.handles.robot) == "fr3"
    assert_the_main_scenario_behaves(r)


# ---------------------------------------------------------------------------------------
# A robot from a file: loading, layering, the resolved form
# ---------------------------------------------------------------------------------------
def test_a_relative_file_is_relative_to_the_scenario_file_and_resolves_to_an_absolute_one(
        held_out, tmp_path, monkeypatch):
    common = tmp_path / "common"
    common.mkdir()
    (common / "arm.urdf").write_text(held_out.read_text())
    (common / "root.yaml").write_text(
        f"base: {MAIN}\nrobot: {{file: arm.urdf, base_link: base, flange_link: tool_plate, "
        f"q_nominal: {Q_NOMINAL}}}\nport: {{trocar_position_W: {PORT}}}\n")
    child = tmp_path / "runs" / "child.yaml"
    child.parent.mkdir()
    child.write_text("base: ../common/root.yaml\nrobot: {flange_offset_m: 0.01}\n")
    s = load_scenario(child)
    # The file is relative to the file naming it (root.yaml), and the child's mapping
    # merged key by key over the root's.
    assert s.robot.file == str((common / "arm.urdf").resolve())
    assert s.robot.flange_offset_m == 0.01 and s.robot.base_link == "base"
    # The resolved form names the file absolutely, loads back equal from anywhere.
    text = dump_scenario(s)
    assert "base:" not in text and "!RobotFile" in text
    monkeypatch.chdir(tmp_path / "runs")
    assert load_scenario(data=text) == s
    # A built-in name replaces the mapping; the resolved form is the plain name.
    named = load_scenario(child, ["robot=xarm7"])
    assert named.robot == "xarm7" and "robot: xarm7\n" in dump_scenario(named)


def test_base_may_be_absolute_or_relative(tmp_path):
    (tmp_path / "absolute.yaml").write_text(f"base: {MAIN}\nduration_s: 3.0\n")
    (tmp_path / "relative.yaml").write_text(f"base: {os.path.relpath(MAIN, tmp_path)}\n"
                                            "duration_s: 3.0\n")
    expected = load_scenario(MAIN, ["duration_s=3.0"])
    assert load_scenario(tmp_path / "absolute.yaml") == expected
    assert load_scenario(tmp_path / "relative.yaml") == expected


def test_a_robot_file_given_by_set_is_relative_to_the_current_folder(held_out, tmp_path,
                                                                      monkeypatch):
    (tmp_path / "arm.urdf").write_text(held_out.read_text())
    monkeypatch.chdir(tmp_path)
    s = load_scenario(MAIN, [robot_override("arm.urdf"), PORT_OVERRIDE])
    assert s.robot.file == str((tmp_path / "arm.urdf").resolve())
    assert s.robot.q_nominal == Q_NOMINAL and s.robot.flange_link == "tool_plate"


# ---------------------------------------------------------------------------------------
# An unfit model or robot value: one ScenarioError naming the field
# ---------------------------------------------------------------------------------------
def _write(tmp_path, text, name="arm.urdf"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("urdf, fields, field, allowed", [
    (dict(), dict(base_link="bass"), "robot.base_link", "a link of the model: base, link_1"),
    (dict(), dict(flange_link="tool"), "robot.flange_link", "a link of the model"),
    # flange_link upstream of base_link: no chain from base to it
    (dict(), dict(base_link="link_3", flange_link="link_1"), "robot.base_link", "root link"),
    (dict(branch=True), dict(), "robot.file", "not a serial chain: joint 'finger_joint'"),
    (dict(joint_type="prismatic"), dict(), "robot.file", "joint 'joint_3' between base_link "
     "and flange_link is prismatic"),
    (dict(n=MIN_REVOLUTE_JOINTS - 1), dict(q_nominal=Q_NOMINAL[:5]), "robot.file",
     f"5 revolute joints between base_link and flange_link; allowed: a serial arm of "
     f"{MIN_REVOLUTE_JOINTS} or more"),
    (dict(limit=""), dict(), "robot.file", "joint 'joint_3' has no position limits"),
    (dict(limit='<limit lower="-1" upper="1" effort="10"/>'), dict(), "robot.file",
     "joint 'joint_3' has no velocity limit"),
    (dict(joint_type="continuous", limit='<limit effort="10" velocity="1"/>'), dict(),
     "robot.file", "joint 'joint_3' has no position limits"),
    (dict(), dict(q_nominal=[0.0, 0.5]), "robot.q_nominal", "7 angles (rad), one per revolute "
     "joint: joint_1, joint_2"),
    (dict(name="trocar"), dict(), "robot.file", "a name the station uses"),
])
def test_an_unfit_model_names_the_field(tmp_path, urdf, fields, field, allowed):
    path = _write(tmp_path, arm_urdf(**urdf))
    with pytest.raises(ScenarioError) as e:
        load_scenario(MAIN, [robot_override(path, **fields), PORT_OVERRIDE])
    message = str(e.value)
    assert message.startswith(field) and allowed in message, message
    assert "\n" not in message


@pytest.mark.parametrize("value, field, allowed", [
    ("ur5", "robot", "iiwa14 | xarm7 | virtual_arm | fr3 (built in), or a mapping {file"),
    ("7", "robot", "a string or a mapping with keys file, base_link"),
    ("{file: arm.urdf, base: b}", "robot.base", "unknown key; allowed keys here: file, "
     "base_link, flange_link, q_nominal, flange_offset_m"),
    ('{file: nope.urdf, base_link: base, flange_link: tool_plate, q_nominal: [0, 0, 0, 0, 0, 0]}',
     "robot.file", "file not found"),
    ('{file: arm.xml, base_link: base, flange_link: tool_plate, q_nominal: [0, 0, 0, 0, 0, 0]}',
     "robot.file", "a URDF (.urdf) or SDF (.sdf) file"),
    ('{file: arm.urdf, flange_link: tool_plate, q_nominal: [0, 0, 0, 0, 0, 0]}',
     "robot.base_link", "the name of a link"),
    ('{file: arm.urdf, base_link: base, flange_link: tool_plate}', "robot.q_nominal",
     "one finite angle"),
    ('{file: broken.urdf, base_link: base, flange_link: tool_plate, q_nominal: [0, 0, 0, 0, 0, 0]}',
     "robot.file", "Drake cannot parse it"),
])
def test_a_bad_robot_value_names_the_field(tmp_path, monkeypatch, value, field, allowed):
    _write(tmp_path, arm_urdf())
    _write(tmp_path, "<robot name='x'><link name='a'>", "broken.urdf")
    _write(tmp_path, "<mujoco/>", "arm.xml")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioError) as e:
        load_scenario(MAIN, [f"robot={value}", PORT_OVERRIDE])
    message = str(e.value)
    assert field in message and allowed in message, message


def test_a_robot_from_a_file_needs_a_port(held_out):
    with pytest.raises(ScenarioError, match=r"^port\.trocar_position_W = \[\].*no default port"):
        load_scenario(MAIN, [robot_override(held_out)])


def test_a_port_out_of_reach_names_port_and_the_robot(held_out):
    s = load_scenario(MAIN, [robot_override(held_out), "port.trocar_position_W=[1.6, 0.0, 0.2]"])
    with pytest.raises(ScenarioError) as e:
        RcmStation(station_config(s))
    message = str(e.value)
    assert message.startswith("port.trocar_position_W") and "robot held_out_arm.urdf" in message
    assert "allowed: a port within the robot's reach" in message


def test_drake_models_is_only_for_a_robot_whose_row_names_one(held_out):
    with pytest.raises(ScenarioError, match=r"^robot_source = 'drake_models'.*robot: iiwa14$"):
        load_scenario(MAIN, ["robot=fr3", "robot_source=drake_models"])
    with pytest.raises(ScenarioError, match=r"^robot_source"):
        load_scenario(MAIN, [robot_override(held_out), PORT_OVERRIDE, "robot_source=drake_models"])


# ---------------------------------------------------------------------------------------
# The table: every built-in robot is a row of the same data, checked the same way
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_every_built_in_robot_passes_the_checks_of_a_file(name):
    row = ROBOTS[name]
    chain = inspect_robot(row.model)
    assert len(chain.joints) == len(row.model.q_nominal) >= MIN_REVOLUTE_JOINTS
    assert Path(row.model.file).is_file() and Path(row.model.file).parent.parent.name == "models"
    assert len(row.trocar_position_W) == 3 and len(row.insertion_direction_W) == 3
    # The same robot given as a file: the same scenario but for the name.
    by_file = load_scenario(MAIN, [
        "robot={" + ", ".join(f"{k}: {v!r}" for k, v in vars(row.model).items()).replace("'", '"')
        + "}", f"port.trocar_position_W={row.trocar_position_W}",
        f"port.insertion_direction_W={row.insertion_direction_W}"])
    assert by_file.robot == row.model


def test_the_built_in_robots_are_the_table():
    """No robot-specific code: the robots the package knows are the rows of
    models/robots.yaml, and the package's code names none of them."""
    assert set(ROBOTS) == {"iiwa14", "xarm7", "virtual_arm", "fr3"}
    package = Path(__file__).resolve().parents[1] / "rcm_drake"
    for path in package.rglob("*.py"):
        if path.name.startswith("franka_"):  # the libfranka path is the FR3's by nature
            continue
        text = path.read_text(encoding="utf-8")
        for name in ("xarm", "virtual_arm", "va_link", "fr3_", "iiwa_link"):
            assert name not in text, (path, name)


def test_a_six_joint_arm_builds_and_holds_the_shaft_in_the_port(tmp_path):
    """Six revolute joints are enough (the minimum): the station solves a start
    pose and the closed loop keeps the RCM in the moving trocar for a second."""
    path = _write(tmp_path, arm_urdf(n=6))
    s = load_scenario(MAIN, [robot_override(path, q_nominal=Q_NOMINAL[:6]),
                             "port.trocar_position_W=[0.45, 0.0, 0.2]", "duration_s=1.0"])
    r = run_scenario(s, figures=False, replay=False)
    assert r.loop.station.plant.num_positions(r.loop.station.handles.robot) == 6
    assert r.metrics["nan_free"]
    assert r.metrics["rcm_error_mm"]["max"] <= 0.5
