"""System-level checks of the model files under models/ (package rcm_drake_models).

Every model is loaded offline by its package:// URL into a MultibodyPlant and compared
number by number with the published parameters (robot-parameters.md) or with the
numbers chosen in the model file's header comment.
"""

from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Role
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

PACKAGE_XML = Path(__file__).resolve().parents[1] / "models" / "package.xml"
URL = "package://rcm_drake_models/"
TOL = 1e-9
G = 9.81  # MultibodyPlant's default gravity magnitude


# ---------------------------------------------------------------------------------------
# Loading helpers
# ---------------------------------------------------------------------------------------
class Loaded:
    """A finalized plant (with its SceneGraph) holding one model, base welded."""

    def __init__(self, relpath, base, time_step=0.0, X_WBase=None):
        builder = DiagramBuilder()
        self.plant, self.scene_graph = AddMultibodyPlantSceneGraph(builder, time_step)
        parser = Parser(self.plant)
        parser.package_map().AddPackageXml(str(PACKAGE_XML))
        (self.model,) = parser.AddModelsFromUrl(URL + relpath)
        self.plant.WeldFrames(
            self.plant.world_frame(),
            self.plant.GetFrameByName(base, self.model),
            X_WBase if X_WBase is not None else RigidTransform(),
        )
        self.plant.Finalize()
        self.diagram = builder.Build()
        self.root_context = self.diagram.CreateDefaultContext()
        self.context = self.plant.GetMyMutableContextFromRoot(self.root_context)

    def frame(self, name):
        return self.plant.GetFrameByName(name, self.model)

    def X_WF(self, name, q=None):
        if q is not None:
            self.plant.SetPositions(self.context, self.model, q)
        return self.plant.CalcRelativeTransform(
            self.context, self.plant.world_frame(), self.frame(name)
        )

    def query_object(self):
        sg_context = self.scene_graph.GetMyContextFromRoot(self.root_context)
        return self.scene_graph.get_query_output_port().Eval(sg_context)

    def random_q(self, rng):
        lo = self.plant.GetPositionLowerLimits()
        hi = self.plant.GetPositionUpperLimits()
        return rng.uniform(lo, hi)


# ---------------------------------------------------------------------------------------
# Kinematic chains written from robot-parameters.md
# ---------------------------------------------------------------------------------------
def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _trans(x, y, z):
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


IIWA_DH_D = [0.36, 0.0, 0.42, 0.0, 0.40, 0.0, 0.126]
IIWA_DH_A = [0.0] * 7
IIWA_DH_ALPHA_DEG = [-90, 90, 90, -90, -90, 90, 0]


def iiwa_standard_dh(q):
    """Base -> flange by the standard DH chain: A_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)."""
    T = np.eye(4)
    for qi, d, a, alpha in zip(q, IIWA_DH_D, IIWA_DH_A, np.deg2rad(IIWA_DH_ALPHA_DEG)):
        T = T @ _rot_z(qi) @ _trans(0, 0, d) @ _trans(a, 0, 0) @ _rot_x(alpha)
    return T


XARM_A = [0.0, 0.0, 0.0, 0.0525, 0.0775, 0.0, 0.076]  # a_{i-1}
XARM_ALPHA_DEG = [0, -90, 90, 90, 90, 90, -90]  # alpha_{i-1}
XARM_D = [0.267, 0.0, 0.293, 0.0, 0.3425, 0.0, 0.097]  # d_i


def xarm_modified_dh(q):
    """Base -> frame 7 by the modified (Craig) DH chain: Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(q_i) Tz(d_i)."""
    T = np.eye(4)
    for qi, a, alpha, d in zip(q, XARM_A, np.deg2rad(XARM_ALPHA_DEG), XARM_D):
        T = T @ _rot_x(alpha) @ _trans(a, 0, 0) @ _rot_z(qi) @ _trans(0, 0, d)
    return T


#: Franka FR3, modified DH (franka-notes.md, Franka's FCI documentation): per joint
#: (a_{i-1}, d_i, alpha_{i-1}); the flange 0.107 m along joint 7's axis.
FR3_DH = [(0.0, 0.333, 0.0), (0.0, 0.0, -np.pi / 2), (0.0, 0.316, np.pi / 2),
          (0.0825, 0.0, np.pi / 2), (-0.0825, 0.384, -np.pi / 2), (0.0, 0.0, np.pi / 2),
          (0.088, 0.0, np.pi / 2)]
FR3_FLANGE_D = 0.107


def fr3_modified_dh(q):
    """Base -> frame i (i = 1..7) and the flange by Craig's chain, written here from
    the table: Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(q_i) Tz(d_i)."""
    frames, T = [], np.eye(4)
    for qi, (a, d, alpha) in zip(q, FR3_DH):
        T = T @ _rot_x(alpha) @ _trans(a, 0, 0) @ _rot_z(qi) @ _trans(0, 0, d)
        frames.append(T)
    return frames, T @ _trans(0, 0, FR3_FLANGE_D)


# The relationship between the iiwa14 model and the standard DH chain, found once by
# trying all 2^7 joint-sign patterns and a constant end rotation R_c over random q:
# only s = (+1, ..., +1) fits, with R_c = identity. That is, the SDF joint angles ARE the
# DH joint angles (same signs, no offsets) and the flange frame IS DH frame 7:
#     X_W_flange(q) = DH(q) exactly, position and orientation.
IIWA_DH_JOINT_SIGNS = np.ones(7)
R_DH7_FLANGE = np.eye(3)


# ---------------------------------------------------------------------------------------
# Published numbers
# ---------------------------------------------------------------------------------------
IIWA_Q_MAX = [2.9671, 2.0944, 2.9671, 2.0944, 2.9671, 2.0944, 3.0543]
IIWA_V_MAX = [1.4835, 1.4835, 1.7453, 1.3090, 2.2689, 2.3562, 2.3562]
IIWA_EFFORT = [320, 320, 176, 176, 110, 40, 40]
IIWA_MASS = [5, 5.76, 6.35, 3.5, 3.5, 3.5, 1.8, 1.2]
IIWA_INERTIA = [
    (0.05, 0.06, 0.03),
    (0.033, 0.0333, 0.0123),
    (0.0305, 0.011, 0.0304),
    (0.025, 0.0238, 0.0076),
    (0.017, 0.006, 0.0164),
    (0.01, 0.0087, 0.00449),
    (0.0049, 0.0047, 0.0036),
    (0.001, 0.001, 0.001),
]
IIWA_COM = {  # link index -> CoM in the link frame (link 0 is not published)
    1: (0, -0.03, 0.12),
    2: (0.0003, 0.059, 0.042),
    3: (0, 0.03, 0.13),
    4: (0, 0.067, 0.034),
    5: (0.0001, 0.021, 0.076),
    6: (0, 0.0006, 0.0004),
    7: (0, 0, 0.02),
}

XARM_Q_LO = [-2 * np.pi, -2.059, -2 * np.pi, -0.19198, -2 * np.pi, -1.69297, -2 * np.pi]
XARM_Q_HI = [2 * np.pi, 2.0944, 2 * np.pi, 3.927, 2 * np.pi, np.pi, 2 * np.pi]
XARM_V_MAX = [3.14] * 7
XARM_EFFORT = [50, 50, 30, 30, 30, 20, 20]
XARM_MASS = [0.88556, 2.382, 1.869, 1.6383, 1.7269, 1.3203, 1.325, 0.17]

FR3_Q_LO = [-2.9007, -1.8361, -2.9007, -3.0770, -2.8763, 0.4398, -3.0508]
FR3_Q_HI = [2.9007, 1.8361, 2.9007, -0.1169, 2.8763, 4.6216, 3.0508]
FR3_V_MAX = [2.62] * 4 + [5.26] * 3  # FR3 datasheet
FR3_EFFORT = [87] * 4 + [12] * 3
#: Franka's published FR3 link masses (franka_description, robots/fr3/inertials.yaml).
FR3_MASS = [2.3966, 2.9274653454, 2.9355370338, 2.2449013699, 2.6155955791, 2.3271207594,
            1.8170376524, 0.6271432862]
#: ... and two of its centres of mass (link frame, m), as spot checks.
FR3_COM = {1: (0.0000004128, -0.0181251324, -0.0386035970),
           5: (-0.0016039605, 0.0292536262, -0.0972965990)}

IIWA_JOINTS = [f"iiwa_joint_{i}" for i in range(1, 8)]
FR3_JOINTS = [f"fr3_joint{i}" for i in range(1, 8)]
XARM_JOINTS = [f"xarm_joint_{i}" for i in range(1, 8)]
VA_JOINTS = ["shoulder_1", "shoulder_2", "shoulder_3", "elbow", "wrist_1", "wrist_2", "wrist_3"]

# Numbers chosen in models/virtual_arm/virtual_arm.sdf and models/tool/ft_idm.sdf.
VA_SHOULDER_Z, VA_UPPER, VA_FORE, VA_HAND = 0.36, 0.42, 0.40, 0.126
VA_MASS = [5.0, 2.0, 2.0, 6.0, 4.0, 1.0, 1.0, 0.5]
FT_MASS, IDM_MASS, FT_HEIGHT, IDM_LENGTH = 0.255, 1.4, 0.0333, 0.12


# ---------------------------------------------------------------------------------------
# Fixtures (module scope: each model is parsed once)
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def iiwa():
    return Loaded("iiwa14/iiwa14.sdf", "iiwa_link_0")


@pytest.fixture(scope="module")
def xarm():
    return Loaded("xarm7/xarm7.sdf", "xarm_link_base")


@pytest.fixture(scope="module")
def varm():
    return Loaded("virtual_arm/virtual_arm.sdf", "va_link_0")


@pytest.fixture(scope="module")
def fr3():
    return Loaded("fr3/fr3.sdf", "fr3_link0")


@pytest.fixture(scope="module")
def ft_idm():
    return Loaded("tool/ft_idm.sdf", "ft_sensor")


@pytest.fixture(scope="module")
def trocar():
    return Loaded("trocar/trocar.sdf", "port_base")


# ---------------------------------------------------------------------------------------
# Loading, DoF, actuators, names
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "relpath, model_name, base, dofs, actuators",
    [
        ("iiwa14/iiwa14.sdf", "iiwa14", "iiwa_link_0", 7, 7),
        ("xarm7/xarm7.sdf", "xarm7", "xarm_link_base", 7, 7),
        ("virtual_arm/virtual_arm.sdf", "virtual_arm", "va_link_0", 7, 7),
        ("fr3/fr3.sdf", "fr3", "fr3_link0", 7, 7),
        ("tool/ft_idm.sdf", "ft_idm", "ft_sensor", 0, 0),
        ("trocar/trocar.sdf", "trocar", "port_base", 3, 3),
    ],
)
def test_model_loads_by_package_url(relpath, model_name, base, dofs, actuators):
    m = Loaded(relpath, base)
    assert m.plant.GetModelInstanceName(m.model) == model_name
    assert m.plant.num_positions(m.model) == dofs
    assert m.plant.num_velocities(m.model) == dofs
    assert m.plant.num_actuators(m.model) == actuators
    assert m.plant.num_actuated_dofs(m.model) == actuators


@pytest.mark.parametrize(
    "fixture, joints, links",
    [
        ("iiwa", IIWA_JOINTS, [f"iiwa_link_{i}" for i in range(8)]),
        ("xarm", XARM_JOINTS, ["xarm_link_base"] + [f"xarm_link_{i}" for i in range(1, 8)]),
        ("varm", VA_JOINTS, [f"va_link_{i}" for i in range(8)]),
        ("fr3", FR3_JOINTS, [f"fr3_link{i}" for i in range(8)]),
    ],
)
def test_robot_names_actuators_and_damping(request, fixture, joints, links):
    m = request.getfixturevalue(fixture)
    plant = m.plant
    # Joints in chain order, each with its own actuator and zero damping.
    actuated = {
        plant.get_joint_actuator(a).joint().name()
        for a in plant.GetJointActuatorIndices(m.model)
    }
    assert actuated == set(joints)
    for i, name in enumerate(joints):
        joint = plant.GetJointByName(name, m.model)
        assert joint.type_name() == "revolute"
        assert joint.parent_body().name() == links[i]
        assert joint.child_body().name() == links[i + 1]
        assert joint.default_damping() == 0.0
        # The joint frame on the child IS the child link frame.
        X_CJc = joint.frame_on_child().GetFixedPoseInBodyFrame()
        assert np.allclose(X_CJc.GetAsMatrix4(), np.eye(4), atol=TOL)
    assert plant.GetFrameByName("flange", m.model).body().name() == links[-1]


# ---------------------------------------------------------------------------------------
# Limits (published, to 1e-9)
# ---------------------------------------------------------------------------------------
def _limits(m, joints):
    plant = m.plant
    lo, hi, vmax, effort = [], [], [], []
    effort_by_joint = {
        plant.get_joint_actuator(a).joint().name(): plant.get_joint_actuator(a).effort_limit()
        for a in plant.GetJointActuatorIndices(m.model)
    }
    for name in joints:
        j = plant.GetJointByName(name, m.model)
        lo.append(j.position_lower_limits()[0])
        hi.append(j.position_upper_limits()[0])
        assert j.velocity_lower_limits()[0] == -j.velocity_upper_limits()[0]
        vmax.append(j.velocity_upper_limits()[0])
        effort.append(effort_by_joint[name])
    return map(np.array, (lo, hi, vmax, effort))


def test_iiwa14_limits_as_published(iiwa):
    lo, hi, vmax, effort = _limits(iiwa, IIWA_JOINTS)
    np.testing.assert_allclose(hi, IIWA_Q_MAX, rtol=0, atol=TOL)
    np.testing.assert_allclose(lo, -np.array(IIWA_Q_MAX), rtol=0, atol=TOL)
    np.testing.assert_allclose(vmax, IIWA_V_MAX, rtol=0, atol=TOL)
    np.testing.assert_allclose(effort, IIWA_EFFORT, rtol=0, atol=TOL)


def test_xarm7_limits_as_published(xarm):
    lo, hi, vmax, effort = _limits(xarm, XARM_JOINTS)
    np.testing.assert_allclose(lo, XARM_Q_LO, rtol=0, atol=TOL)
    np.testing.assert_allclose(hi, XARM_Q_HI, rtol=0, atol=TOL)
    np.testing.assert_allclose(vmax, XARM_V_MAX, rtol=0, atol=TOL)
    np.testing.assert_allclose(effort, XARM_EFFORT, rtol=0, atol=TOL)


def test_virtual_arm_limits_as_chosen(varm):
    lo, hi, vmax, effort = _limits(varm, VA_JOINTS)
    np.testing.assert_allclose(hi, [2.9] * 7, rtol=0, atol=TOL)
    np.testing.assert_allclose(lo, [-2.9] * 7, rtol=0, atol=TOL)
    np.testing.assert_allclose(vmax, [2.0] * 7, rtol=0, atol=TOL)
    np.testing.assert_allclose(effort, [300, 300, 300, 150, 50, 50, 50], rtol=0, atol=TOL)


def test_fr3_limits_as_published(fr3):
    lo, hi, vmax, effort = _limits(fr3, FR3_JOINTS)
    np.testing.assert_allclose(lo, FR3_Q_LO, rtol=0, atol=TOL)
    np.testing.assert_allclose(hi, FR3_Q_HI, rtol=0, atol=TOL)
    np.testing.assert_allclose(vmax, FR3_V_MAX, rtol=0, atol=TOL)
    np.testing.assert_allclose(effort, FR3_EFFORT, rtol=0, atol=TOL)
    # As the station sees them: the plant's limit vectors in joint order.
    plant = fr3.plant
    np.testing.assert_allclose(plant.GetPositionLowerLimits(), FR3_Q_LO, rtol=0, atol=TOL)
    np.testing.assert_allclose(plant.GetVelocityUpperLimits(), FR3_V_MAX, rtol=0, atol=TOL)


# ---------------------------------------------------------------------------------------
# Mass properties
# ---------------------------------------------------------------------------------------
def test_iiwa14_mass_properties_as_published(iiwa):
    plant = iiwa.plant
    assert plant.CalcTotalMass(iiwa.context, [iiwa.model]) == pytest.approx(30.61, abs=TOL)
    for i in range(8):
        body = plant.GetBodyByName(f"iiwa_link_{i}", iiwa.model)
        assert body.default_mass() == pytest.approx(IIWA_MASS[i], abs=TOL)
        com = body.default_com()
        if i in IIWA_COM:
            np.testing.assert_allclose(com, IIWA_COM[i], rtol=0, atol=TOL)
        I_Bcm = body.default_spatial_inertia().Shift(com).CalcRotationalInertia()
        np.testing.assert_allclose(I_Bcm.CopyToFullMatrix3(), np.diag(IIWA_INERTIA[i]),
                                   rtol=0, atol=TOL)


def test_xarm7_masses_as_published(xarm):
    for i, name in enumerate(["xarm_link_base"] + [f"xarm_link_{k}" for k in range(1, 8)]):
        body = xarm.plant.GetBodyByName(name, xarm.model)
        assert body.default_mass() == pytest.approx(XARM_MASS[i], abs=TOL)
    assert xarm.plant.CalcTotalMass(xarm.context, [xarm.model]) == pytest.approx(
        sum(XARM_MASS), abs=TOL)


def test_virtual_arm_masses_as_chosen(varm):
    for i in range(8):
        body = varm.plant.GetBodyByName(f"va_link_{i}", varm.model)
        assert body.default_mass() == pytest.approx(VA_MASS[i], abs=TOL)
    assert varm.plant.CalcTotalMass(varm.context, [varm.model]) == pytest.approx(21.5, abs=TOL)


def test_fr3_mass_properties_as_published(fr3):
    plant = fr3.plant
    for i in range(8):
        body = plant.GetBodyByName(f"fr3_link{i}", fr3.model)
        assert body.default_mass() == pytest.approx(FR3_MASS[i], abs=TOL)
        assert body.default_spatial_inertia().IsPhysicallyValid()
    for i, com in FR3_COM.items():
        np.testing.assert_allclose(plant.GetBodyByName(f"fr3_link{i}").default_com(), com,
                                   rtol=0, atol=TOL)
    assert plant.CalcTotalMass(fr3.context, [fr3.model]) == pytest.approx(sum(FR3_MASS), abs=TOL)


# ---------------------------------------------------------------------------------------
# Forward kinematics
# ---------------------------------------------------------------------------------------
def test_iiwa14_flange_at_q0(iiwa):
    X = iiwa.X_WF("flange", np.zeros(7))
    np.testing.assert_allclose(X.translation(), [0, 0, 1.306], rtol=0, atol=TOL)
    np.testing.assert_allclose(X.rotation().matrix(), np.eye(3), rtol=0, atol=TOL)
    np.testing.assert_allclose(iiwa_standard_dh(np.zeros(7))[:3, 3], [0, 0, 1.306], atol=TOL)


def test_iiwa14_fk_equals_standard_dh(iiwa):
    rng = np.random.default_rng(20240601)
    configurations = [np.zeros(7)] + [iiwa.random_q(rng) for _ in range(20)]
    for q in configurations:
        X = iiwa.X_WF("flange", q).GetAsMatrix4()
        T = iiwa_standard_dh(IIWA_DH_JOINT_SIGNS * q)
        np.testing.assert_allclose(X[:3, 3], T[:3, 3], rtol=0, atol=TOL)
        np.testing.assert_allclose(X[:3, :3], T[:3, :3] @ R_DH7_FLANGE, rtol=0, atol=TOL)


def test_iiwa14_joint_origins_as_published(iiwa):
    """Each link pose in its parent is the published joint-origin xyz/rpy, at q = 0."""
    published = [
        ((0, 0, 0.1575), (0, 0, 0)),
        ((0, 0, 0.2025), (np.pi / 2, 0, np.pi)),
        ((0, 0.2045, 0), (np.pi / 2, 0, np.pi)),
        ((0, 0, 0.2155), (np.pi / 2, 0, 0)),
        ((0, 0.1845, 0), (-np.pi / 2, np.pi, 0)),
        ((0, 0, 0.2155), (np.pi / 2, 0, 0)),
        ((0, 0.081, 0), (-np.pi / 2, np.pi, 0)),
    ]
    iiwa.plant.SetPositions(iiwa.context, iiwa.model, np.zeros(7))
    for i, (xyz, rpy) in enumerate(published, start=1):
        X_PC = iiwa.plant.CalcRelativeTransform(
            iiwa.context, iiwa.frame(f"iiwa_link_{i - 1}"), iiwa.frame(f"iiwa_link_{i}"))
        expected = RigidTransform(RollPitchYaw(rpy), xyz)
        np.testing.assert_allclose(X_PC.GetAsMatrix4(), expected.GetAsMatrix4(),
                                   rtol=0, atol=TOL)
    X_7F = iiwa.plant.CalcRelativeTransform(
        iiwa.context, iiwa.frame("iiwa_link_7"), iiwa.frame("flange"))
    np.testing.assert_allclose(X_7F.GetAsMatrix4(), _trans(0, 0, 0.045), rtol=0, atol=TOL)


def test_xarm7_link7_at_q0(xarm):
    X = xarm.X_WF("xarm_link_7", np.zeros(7))
    np.testing.assert_allclose(X.translation(), [0.206, 0, 0.1205], rtol=0, atol=TOL)
    # Folded zero pose: the flange faces down.
    np.testing.assert_allclose(X.rotation().matrix(), np.diag([1.0, -1.0, -1.0]),
                               rtol=0, atol=TOL)
    np.testing.assert_allclose(xarm_modified_dh(np.zeros(7))[:3, 3], [0.206, 0, 0.1205],
                               atol=TOL)


def test_xarm7_fk_equals_modified_dh(xarm):
    rng = np.random.default_rng(7)
    configurations = [np.zeros(7)] + [xarm.random_q(rng) for _ in range(20)]
    for q in configurations:
        X = xarm.X_WF("xarm_link_7", q).GetAsMatrix4()
        np.testing.assert_allclose(X, xarm_modified_dh(q), rtol=0, atol=TOL)
        # The flange frame is the link-7 origin (d7 = 97 mm already reaches the flange).
        np.testing.assert_allclose(xarm.X_WF("flange").GetAsMatrix4(), X, rtol=0, atol=TOL)


def test_fr3_fk_equals_modified_dh(fr3):
    """Drake's frames of the FR3 model against the DH product written in this test:
    every link frame and the flange, position and orientation, at random poses."""
    rng = np.random.default_rng(19)
    for q in [np.zeros(7)] + [fr3.random_q(rng) for _ in range(20)]:
        frames, T_flange = fr3_modified_dh(q)
        for i, T in enumerate(frames, start=1):
            np.testing.assert_allclose(fr3.X_WF(f"fr3_link{i}", q).GetAsMatrix4(), T,
                                       rtol=0, atol=TOL)
        np.testing.assert_allclose(fr3.X_WF("flange").GetAsMatrix4(), T_flange, rtol=0, atol=TOL)


def test_fr3_flange_at_q0(fr3):
    """At q = 0 (outside joints 4 and 6's ranges, but a pose) the arm stands up with
    the wrist offsets: flange at (0.088, 0, 0.333 + 0.316 + 0.384 - 0.107)."""
    X = fr3.X_WF("flange", np.zeros(7))
    np.testing.assert_allclose(X.translation(), [0.088, 0, 0.926], rtol=0, atol=TOL)
    np.testing.assert_allclose(X.rotation().matrix(), np.diag([1.0, -1.0, -1.0]),
                               rtol=0, atol=TOL)


def test_virtual_arm_flange_at_q0(varm):
    X = varm.X_WF("flange", np.zeros(7))
    height = VA_SHOULDER_Z + VA_UPPER + VA_FORE + VA_HAND
    assert height == pytest.approx(1.306)
    np.testing.assert_allclose(X.translation(), [0, 0, height], rtol=0, atol=TOL)
    np.testing.assert_allclose(X.rotation().matrix(), np.eye(3), rtol=0, atol=TOL)


def test_virtual_arm_is_shoulder_elbow_spherical_wrist(varm):
    """Shoulder and wrist axes intersect: segment lengths are invariant, and the wrist
    centre does not move with the wrist joints."""
    rng = np.random.default_rng(3)
    shoulder = np.array([0, 0, VA_SHOULDER_Z])
    for _ in range(10):
        q = varm.random_q(rng)
        p_elbow = varm.X_WF("va_link_4", q).translation()
        p_wrist = varm.X_WF("va_link_5").translation()
        p_flange = varm.X_WF("flange").translation()
        for name in ("va_link_1", "va_link_2", "va_link_3"):
            np.testing.assert_allclose(varm.X_WF(name).translation(), shoulder, atol=TOL)
        assert np.linalg.norm(p_elbow - shoulder) == pytest.approx(VA_UPPER, abs=TOL)
        assert np.linalg.norm(p_wrist - p_elbow) == pytest.approx(VA_FORE, abs=TOL)
        assert np.linalg.norm(p_flange - p_wrist) == pytest.approx(VA_HAND, abs=TOL)
        q2 = q.copy()
        q2[4:] = varm.random_q(rng)[4:]
        np.testing.assert_allclose(varm.X_WF("va_link_5", q2).translation(), p_wrist,
                                   atol=TOL)


# ---------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("fixture", ["iiwa", "xarm"])
def test_robot_collision_geometry_clear_at_q0(request, fixture):
    m = request.getfixturevalue(fixture)
    m.plant.SetPositions(m.context, m.model, np.zeros(7))
    inspector = m.scene_graph.model_inspector()
    # Every moving link has collision geometry ...
    for body_index in m.plant.GetBodyIndices(m.model):
        body = m.plant.get_body(body_index)
        assert len(m.plant.GetCollisionGeometriesForBody(body)) > 0, body.name()
    # ... and no pair that Drake does not filter penetrates at q = 0.
    pairs = m.query_object().ComputePointPairPenetration()
    assert pairs == [], [(inspector.GetName(p.id_A), inspector.GetName(p.id_B)) for p in pairs]


@pytest.mark.parametrize("fixture", ["ft_idm", "trocar", "varm"])
def test_visual_only_models_have_no_collision_geometry(request, fixture):
    """The tool (the shaft passes through the trocar), the trocar (a force model, not
    contact) and the virtual arm (an abstraction whose working poses fold the wrist onto
    the forearm) carry illustration geometry only."""
    m = request.getfixturevalue(fixture)
    inspector = m.scene_graph.model_inspector()
    assert inspector.NumGeometriesWithRole(Role.kProximity) == 0
    assert inspector.NumGeometriesWithRole(Role.kIllustration) > 0


def test_trocar_visuals_are_semi_transparent(trocar):
    inspector = trocar.scene_graph.model_inspector()
    body = trocar.plant.GetBodyByName("trocar", trocar.model)
    alphas = []
    for gid in inspector.GetGeometries(trocar.plant.GetBodyFrameIdOrThrow(body.index()),
                                       Role.kIllustration):
        alphas.append(inspector.GetIllustrationProperties(gid).GetProperty("phong", "diffuse").a())
    assert len(alphas) >= 2
    assert all(0 < a < 1 for a in alphas)


# ---------------------------------------------------------------------------------------
# F/T sensor + IDM
# ---------------------------------------------------------------------------------------
def test_ft_idm_mass_and_frames(ft_idm):
    plant = ft_idm.plant
    assert plant.CalcTotalMass(ft_idm.context, [ft_idm.model]) == pytest.approx(
        FT_MASS + IDM_MASS, abs=TOL)
    assert plant.GetBodyByName("ft_sensor", ft_idm.model).default_mass() == pytest.approx(FT_MASS)
    idm = plant.GetBodyByName("idm", ft_idm.model)
    assert idm.default_mass() == pytest.approx(IDM_MASS)
    np.testing.assert_allclose(idm.default_com(), [0, 0, IDM_LENGTH / 2], atol=TOL)

    def X_SensorF(name):
        return plant.CalcRelativeTransform(ft_idm.context, ft_idm.frame("ft_sensor"),
                                           ft_idm.frame(name)).GetAsMatrix4()

    np.testing.assert_allclose(X_SensorF("instrument_mount"),
                               _trans(0, 0, FT_HEIGHT + IDM_LENGTH), rtol=0, atol=TOL)
    np.testing.assert_allclose(X_SensorF("instrument_mount")[2, 3], 0.1533, atol=TOL)
    np.testing.assert_allclose(X_SensorF("ft_sensor_frame"), _trans(0, 0, FT_HEIGHT),
                               rtol=0, atol=TOL)
    np.testing.assert_allclose(X_SensorF("idm"), _trans(0, 0, FT_HEIGHT), rtol=0, atol=TOL)
    assert ft_idm.frame("ft_sensor_frame").body().name() == "idm"
    assert ft_idm.frame("instrument_mount").body().name() == "idm"

    joint = plant.GetJointByName("ft_sensor_joint", ft_idm.model)
    assert joint.type_name() == "weld"
    assert joint.parent_body().name() == "ft_sensor"
    assert joint.child_body().name() == "idm"
    # Jc is the idm body frame, i.e. the sensor frame S.
    np.testing.assert_allclose(joint.frame_on_child().GetFixedPoseInBodyFrame().GetAsMatrix4(),
                               np.eye(4), atol=TOL)


def _weld_reaction(m):
    plant = m.plant
    joint = plant.GetJointByName("ft_sensor_joint", m.model)
    forces = plant.get_reaction_forces_output_port().Eval(m.context)
    return forces[int(joint.index())]


def test_ft_idm_weld_reaction_is_taken_at_idm_origin():
    """At rest the weld reaction (on idm, at Jc = idm origin, in Jc) holds the IDM weight.
    With the tool axis horizontal the moment arm is the idm CoM offset (0.06 m), which
    shows the reaction point is the idm origin (not the CoM, not the mounting face).

    A continuous plant is used: a discrete plant has sampled output ports in Drake 1.51,
    so its reaction port reads all zeros until the first step has been taken."""
    up = Loaded("tool/ft_idm.sdf", "ft_sensor", time_step=0.0)
    F = _weld_reaction(up)
    np.testing.assert_allclose(F.translational(), [0, 0, IDM_MASS * G], atol=1e-6)
    np.testing.assert_allclose(F.rotational(), [0, 0, 0], atol=1e-6)

    # Tool axis z_S along world +x: pitch +90 deg about world y.
    X_W = RigidTransform(RollPitchYaw(0, np.pi / 2, 0), [0, 0, 0])
    side = Loaded("tool/ft_idm.sdf", "ft_sensor", time_step=0.0, X_WBase=X_W)
    F = _weld_reaction(side)
    R_WS = side.X_WF("idm").rotation().matrix()
    np.testing.assert_allclose(R_WS[:, 2], [1, 0, 0], atol=TOL)
    f_W = R_WS @ F.translational()
    tau_W = R_WS @ F.rotational()
    np.testing.assert_allclose(f_W, [0, 0, IDM_MASS * G], atol=1e-6)
    # Support torque about the idm origin: -(r_com x m g (-z)) with r_com = 0.06 x_W.
    expected_tau = -np.cross([IDM_LENGTH / 2, 0, 0], [0, 0, -IDM_MASS * G])
    np.testing.assert_allclose(tau_W, expected_tau, atol=1e-6)
    assert abs(tau_W[1]) == pytest.approx(IDM_MASS * G * 0.06, abs=1e-6)


# ---------------------------------------------------------------------------------------
# Trocar
# ---------------------------------------------------------------------------------------
def test_trocar_joints_limits_and_kinematics(trocar):
    plant = trocar.plant
    chain = [("trocar_x", "port_base", "trocar_slider_x", [1, 0, 0]),
             ("trocar_y", "trocar_slider_x", "trocar_slider_y", [0, 1, 0]),
             ("trocar_z", "trocar_slider_y", "trocar", [0, 0, 1])]
    for name, parent, child, axis in chain:
        j = plant.GetJointByName(name, trocar.model)
        assert j.type_name() == "prismatic"
        assert (j.parent_body().name(), j.child_body().name()) == (parent, child)
        np.testing.assert_allclose(j.translation_axis(), axis, atol=TOL)
        assert j.position_lower_limits()[0] == pytest.approx(-0.1, abs=TOL)
        assert j.position_upper_limits()[0] == pytest.approx(0.1, abs=TOL)
        assert j.default_damping() == 0.0
    np.testing.assert_allclose(plant.GetEffortUpperLimits(), [500] * 3, atol=TOL)
    masses = {n: plant.GetBodyByName(n, trocar.model).default_mass()
              for n in ("port_base", "trocar_slider_x", "trocar_slider_y", "trocar")}
    assert masses == pytest.approx(
        {"port_base": 0.1, "trocar_slider_x": 0.05, "trocar_slider_y": 0.05, "trocar": 0.3})
    for n in ("trocar_slider_x", "trocar_slider_y", "trocar"):
        I = plant.GetBodyByName(n, trocar.model).default_rotational_inertia()
        assert np.all(I.CopyToFullMatrix3().diagonal() > 0)

    # Joint positions are the displacement from the port frame P (here = world), axes fixed.
    d = np.array([0.013, -0.02, 0.007])
    X = trocar.X_WF("trocar", d)
    np.testing.assert_allclose(X.translation(), d, atol=TOL)
    np.testing.assert_allclose(X.rotation().matrix(), np.eye(3), atol=TOL)
