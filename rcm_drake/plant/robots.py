"""The robots: the built-in table (``models/robots.yaml``) and a scenario's own arm
from a model file (scenario key ``robot`` as a mapping, :class:`RobotFile`), both
checked and added to a plant by the same code.

A robot is a model file (URDF or SDF) and the chain in it from ``base_link`` (welded
to the world at the origin) to ``flange_link``; the station mounts the F/T sensor on
the frame ``flange`` (:data:`rcm_drake.plant.names.FLANGE`): ``flange_link``'s frame
displaced by ``flange_offset_m`` along its z (a model with a frame of that name of its
own must have it there). The chain must be serial: only revolute joints (or fixed
ones) between the two links, at least :data:`MIN_REVOLUTE_JOINTS` of them, every other
joint of the model fixed; each revolute joint with finite position and velocity
limits in the file (Drake's parser reads them; nothing here supplies them). A joint
without an actuator in the file gets one (no effort limit), since the station servos
every joint. ``q_nominal`` (one angle per revolute joint, base to flange) is where the
station's start-pose solve starts and what it stays close to.
"""

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame

from rcm_drake import MODELS_PACKAGE_XML
from rcm_drake.core.checks import ScenarioError, bad, is_finite
from rcm_drake.plant import names

__all__ = ["RobotFile", "BuiltinRobot", "ROBOTS", "ROBOTS_TABLE", "MIN_REVOLUTE_JOINTS",
           "MODEL_SUFFIXES", "RobotChain", "robot_model", "robot_label", "validate_robot",
           "add_robot", "inspect_robot", "resolve_relative_robot_file", "tag_robot_mapping"]

#: The table of built-in robots.
ROBOTS_TABLE = MODELS_PACKAGE_XML.parent / "robots.yaml"
#: The fewest revolute joints a robot's chain may have (the RCM task takes 3, the
#: tip 3; the paper's arms have 7).
MIN_REVOLUTE_JOINTS = 6
#: Model file kinds the station reads (Drake's parser picks by suffix).
MODEL_SUFFIXES = (".urdf", ".sdf")
#: Joint types allowed on the chain; ``weld`` (URDF ``fixed``) is skipped over.
_REVOLUTE, _WELD = "revolute", "weld"


@dataclass
class RobotFile:
    """A serial arm from a model file: the scenario key ``robot`` as a mapping, and
    the ``model`` of each row of the built-in table.

    ``file``: a URDF (.urdf) or SDF (.sdf) file; relative: to the scenario file that
    names it (to ``models/`` in the table). ``base_link``, ``flange_link``: link names
    in it. ``q_nominal``: one angle (rad) per revolute joint, base to flange.
    ``flange_offset_m``: the flange frame on ``flange_link``, along its z (m)."""

    file: str = ""
    base_link: str = ""
    flange_link: str = ""
    q_nominal: list[float] = field(default_factory=list)
    flange_offset_m: float = 0.0


@dataclass
class BuiltinRobot:
    """One row of the table: the model and the robot's default port (world frame):
    the trocar centre at t = 0 and the insertion direction (ee -> ins). With
    ``drake_models_url``, ``robot_source: drake_models`` loads that model instead."""

    model: RobotFile = field(default_factory=RobotFile)
    trocar_position_W: list[float] = field(default_factory=list)
    insertion_direction_W: list[float] = field(default_factory=list)
    drake_models_url: str = ""


@dataclass
class _Table:
    robots: dict[str, BuiltinRobot] = field(default_factory=dict)


def _load_table(path: Path) -> dict:
    table = yaml_load_typed(schema=_Table, filename=str(path)).robots
    for row in table.values():  # files relative to the table's folder, like a scenario's
        row.model.file = str((path.parent / row.model.file).resolve())
    return table


#: name -> :class:`BuiltinRobot`, the built-in robots (models/robots.yaml).
ROBOTS = _load_table(ROBOTS_TABLE)


def robot_model(robot) -> RobotFile:
    """The :class:`RobotFile` of ``robot`` (a built-in name or a RobotFile)."""
    return ROBOTS[robot].model if isinstance(robot, str) else robot


def robot_label(robot) -> str:
    """A short name for titles: the built-in name, or the model file's name."""
    return robot if isinstance(robot, str) else Path(robot.file).name


def resolve_relative_robot_file(layer: dict, folder) -> None:
    """In one layer of a scenario (plain YAML data), make a relative ``robot.file``
    absolute against ``folder`` (the folder of the file that sets it)."""
    robot = layer.get("robot")
    if isinstance(robot, dict) and isinstance(robot.get("file"), str) and robot["file"]:
        if not Path(robot["file"]).is_absolute():
            robot["file"] = str((Path(folder) / robot["file"]).resolve())


def tag_robot_mapping(layer: dict) -> None:
    """Tag a ``robot`` mapping of one layer (plain YAML data) ``!RobotFile``: Drake's
    ``yaml_load_typed`` reads a mapping into ``StationConfig.robot`` (``str |
    RobotFile``) only with the tag of the member it is."""
    robot = layer.get("robot")
    if isinstance(robot, dict) and "_tag" not in robot:
        robot["_tag"] = f"!{RobotFile.__name__}"


# --- checks ----------------------------------------------------------------------

def _validate_fields(model: RobotFile, where: str) -> None:
    """The fields on their own (no parsing)."""
    allowed = "a URDF (.urdf) or SDF (.sdf) file of a serial arm; relative: to the scenario file"
    if not isinstance(model.file, str) or not model.file:
        bad(f"{where}.file", model.file, allowed)
    path = Path(model.file)
    if path.suffix.lower() not in MODEL_SUFFIXES:
        bad(f"{where}.file", model.file, allowed)
    if not path.is_file():
        raise ScenarioError(f"{where}.file = {model.file!r}: file not found; allowed: {allowed}")
    for name in ("base_link", "flange_link"):
        value = getattr(model, name)
        if not isinstance(value, str) or not value:
            bad(f"{where}.{name}", value, "the name of a link of the model file")
    q = model.q_nominal
    if not isinstance(q, (list, tuple)) or not q or not all(is_finite(x) for x in q):
        bad(f"{where}.q_nominal", q, "one finite angle (rad) per revolute joint, base to flange")
    if not is_finite(model.flange_offset_m):
        bad(f"{where}.flange_offset_m", model.flange_offset_m, "a finite number (m)")


def validate_robot(robot, where: str = "robot") -> None:
    """Raise one ScenarioError naming ``where`` (or ``where.<field>``) unless ``robot``
    is a built-in name or a :class:`RobotFile` whose model passes every check of
    :func:`add_robot` (the file is parsed once per content)."""
    if isinstance(robot, str):
        if robot not in ROBOTS:
            bad(where, robot, " | ".join(ROBOTS) + " (built in), or a mapping {file: PATH, "
                "base_link: NAME, flange_link: NAME, q_nominal: [...]}")
        return
    if not isinstance(robot, RobotFile):
        bad(where, robot, "a built-in name or a mapping {file, base_link, flange_link, q_nominal}")
    _validate_fields(robot, where)
    stat = Path(robot.file).stat()
    _inspect_cached(robot.file, stat.st_mtime_ns, stat.st_size, robot.base_link,
                    robot.flange_link, tuple(robot.q_nominal), float(robot.flange_offset_m), where)


@functools.lru_cache(maxsize=64)
def _inspect_cached(file, _mtime, _size, base_link, flange_link, q_nominal, offset, where):
    model = RobotFile(file=file, base_link=base_link, flange_link=flange_link,
                      q_nominal=list(q_nominal), flange_offset_m=offset)
    return inspect_robot(model, where).joints


@dataclass(frozen=True)
class RobotChain:
    """What :func:`add_robot` found and added: the robot's model instance, its
    flange frame (where the tool is mounted) and its revolute joints' names, base to
    flange."""

    instance: object  # ModelInstanceIndex
    flange: object  # Frame
    joints: tuple


def inspect_robot(model: RobotFile, where: str = "robot") -> RobotChain:
    """Every check of :func:`add_robot` on a scratch plant (the model parsed alone)."""
    plant = MultibodyPlant(0.0)
    chain = add_robot(plant, model, where)
    plant.Finalize()
    return chain


def _parse(plant: MultibodyPlant, model: RobotFile, url: str, where: str):
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(MODELS_PACKAGE_XML))
    if url:
        return parser.AddModelsFromUrl(url)  # Drake's own model (robot_source: drake_models)
    try:
        instances = parser.AddModels(model.file)
    except Exception as e:  # noqa: BLE001 - Drake's parse error, reported as ours
        raise ScenarioError(f"{where}.file = {model.file!r}: Drake cannot parse it "
                            f"({' '.join(str(e).split())}); allowed: a URDF or SDF file "
                            "Drake reads, with one serial arm") from None
    if len(instances) != 1:
        raise ScenarioError(f"{where}.file = {model.file!r}: {len(instances)} models in it; "
                            "allowed: a file with one model, the arm")
    return instances


def add_robot(plant: MultibodyPlant, model: RobotFile, where: str = "robot",
              url: str = "") -> RobotChain:
    """Parse the robot into ``plant`` (not finalized), check its chain, weld
    ``base_link`` to the world at the origin, add an actuator to each revolute joint
    of the chain that has none, and add (or check) its ``flange`` frame. ``url``: load
    that model instead of ``model.file`` (Drake's own iiwa14), with the same link
    names. Raises one ScenarioError naming ``where.<field>``."""
    (robot,) = _parse(plant, model, url, where)
    name = plant.GetModelInstanceName(robot)
    file = f"{where}.file = {model.file!r}"
    if name in (names.TOOL, names.INSTRUMENT, names.TROCAR):
        raise ScenarioError(f"{file}: its model is named {name!r}, a name the station uses "
                            "for its own parts; allowed: any other model name")
    bodies = [plant.get_body(b) for b in plant.GetBodyIndices(robot)]
    link_names = ", ".join(b.name() for b in bodies)
    for key in ("base_link", "flange_link"):
        if not plant.HasBodyNamed(getattr(model, key), robot):
            bad(f"{where}.{key}", getattr(model, key), f"a link of the model: {link_names}")
    base = plant.GetBodyByName(model.base_link, robot)
    tip = plant.GetBodyByName(model.flange_link, robot)

    # The multibody graph: each body's inboard joint (the model is a tree).
    joints = [plant.get_joint(j) for j in plant.GetJointIndices(robot)]
    inboard = {j.child_body().index(): j for j in joints}
    if base.index() in inboard:
        j = inboard[base.index()]
        bad(f"{where}.base_link", model.base_link,
            f"the model's root link (joint {j.name()!r} connects it to {j.parent_body().name()!r})")
    path, body = [], tip
    while body.index() != base.index():
        j = inboard.get(body.index())
        if j is None:
            bad(f"{where}.flange_link", model.flange_link,
                f"a link outboard of base_link {model.base_link!r} (joints lead from it to "
                f"{body.name()!r}, which is not base_link)")
        path.append(j)
        body = j.parent_body()
    path.reverse()
    for j in path:
        if j.type_name() not in (_REVOLUTE, _WELD):
            raise ScenarioError(
                f"{file}: joint {j.name()!r} between base_link and flange_link is "
                f"{j.type_name()}; allowed: a serial arm of revolute joints (fixed ones "
                "skipped)")
    revolute = [j for j in path if j.type_name() == _REVOLUTE]
    on_path = {j.index() for j in path}
    for j in joints:
        if j.index() not in on_path and j.num_positions() > 0:
            raise ScenarioError(
                f"{file}: not a serial chain: joint {j.name()!r} ({j.type_name()}, "
                f"{j.parent_body().name()!r} -> {j.child_body().name()!r}) is off the path "
                f"{model.base_link} -> {model.flange_link}; allowed: a serial arm, every "
                "other joint fixed")
    if len(revolute) < MIN_REVOLUTE_JOINTS:
        raise ScenarioError(
            f"{file}: {len(revolute)} revolute joints between base_link and flange_link; "
            f"allowed: a serial arm of {MIN_REVOLUTE_JOINTS} or more")
    for j in revolute:
        lo, hi = j.position_lower_limits()[0], j.position_upper_limits()[0]
        vlo, vhi = j.velocity_lower_limits()[0], j.velocity_upper_limits()[0]
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ScenarioError(
                f"{file}: joint {j.name()!r} has no position limits (lower {lo}, upper {hi}); "
                "allowed: a model with finite position and velocity limits on every joint "
                "of the chain (URDF <limit lower upper velocity>, SDF <limit>)")
        if not (math.isfinite(vlo) and math.isfinite(vhi) and vlo < 0 < vhi):
            raise ScenarioError(
                f"{file}: joint {j.name()!r} has no velocity limit (lower {vlo}, upper {vhi}); "
                "allowed: a model with finite position and velocity limits on every joint "
                "of the chain (URDF <limit velocity>, SDF <limit><velocity>)")
    joint_names = tuple(j.name() for j in revolute)
    if len(model.q_nominal) != len(revolute):
        bad(f"{where}.q_nominal", list(model.q_nominal),
            f"{len(revolute)} angles (rad), one per revolute joint: {', '.join(joint_names)}")

    plant.WeldFrames(plant.world_frame(), base.body_frame(), RigidTransform())
    actuated = {plant.get_joint_actuator(a).joint().index()
                for a in plant.GetJointActuatorIndices()}  # the instance's: empty before Finalize
    for j in revolute:
        if j.index() not in actuated:
            plant.AddJointActuator(f"{j.name()}_actuator", j)

    X_LF = RigidTransform([0.0, 0.0, float(model.flange_offset_m)])
    if plant.HasFrameNamed(names.FLANGE, robot):
        flange = plant.GetFrameByName(names.FLANGE, robot)
        X_LF_file = flange.GetFixedPoseInBodyFrame()
        if flange.body().index() != tip.index() or not X_LF_file.IsNearlyEqualTo(X_LF, 1e-9):
            bad(f"{where}.flange_link / {where}.flange_offset_m",
                [model.flange_link, model.flange_offset_m],
                f"where the model's own frame {names.FLANGE!r} is (on link "
                f"{flange.body().name()!r} at {X_LF_file.translation().round(6).tolist()}), "
                "or a model without a frame of that name")
    else:
        flange = plant.AddFrame(FixedOffsetFrame(names.FLANGE, tip.body_frame(), X_LF))
    return RobotChain(instance=robot, flange=flange, joints=joint_names)
