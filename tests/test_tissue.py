"""Tissue the tip touches: the contact force from Drake's hydroelastic contact (against
the model's closed form and the plant's own contact results, and in the F/T reading),
the sign of a point contact, the scenario keys, the waypoint path, and a short
closed-loop palpation end to end."""

import numpy as np
import pytest
from pydrake.geometry import AddContactMaterial, Box, ProximityProperties, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from rcm_drake.analysis import metrics as M
from rcm_drake.core.checks import ScenarioError
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.plant import names
from rcm_drake.plant.station import RcmStation, StationConfig, port_geometry
from rcm_drake.plant.tissue import TissueConfig, contact_force_on_bodies, sphere_indentation_force
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario
from rcm_drake.scenario.trajectories import TipTrajectoryConfig, TipWaypoint, tip_path

E, SIZE = 1.0e5, (0.06, 0.06, 0.03)


def _held_station(config, duration=0.15):
    """The station alone, the robot servoed to q0 and the trocar still, simulated for
    ``duration``: (station, its context)."""
    station = RcmStation(config)
    sim = Simulator(station)
    ctx = sim.get_mutable_context()
    station.GetInputPort("robot_desired_state").FixValue(ctx, np.concatenate([station.q0, np.zeros(7)]))
    station.GetInputPort("trocar_desired_state").FixValue(ctx, np.zeros(6))
    station.GetInputPort("external_force_W").FixValue(ctx, np.zeros(6))
    sim.AdvanceTo(duration)
    return station, ctx


def _sphere_bottom_z(station, ctx):
    """z of the tip sphere's lowest point in world (the shaft's actual pose)."""
    plant = station.plant
    pc = plant.GetMyContextFromRoot(ctx)
    X = plant.EvalBodyPoseInWorld(pc, plant.GetBodyByName(names.SHAFT))
    R = station.config.tip_contact.radius_m
    centre = X.multiply([0.0, 0.0, station.config.instrument.length_m - R])
    return centre[2] - R


def test_pressed_tip_force_is_drakes_contact_the_models_and_the_ft_readings():
    """The tip held 1.5 mm deep in a block: tip_force_W is the plant's hydroelastic
    contact force on the shaft, close to the closed form of the model at the actual
    depth, and the F/T reading carries it (against the same station without tissue)."""
    depth0 = 0.0015
    cfg = StationConfig(tissue=[TissueConfig(relative_to="tip", position_m=[0.0, 0.0, depth0],
                                             size_m=list(SIZE), hydroelastic_modulus_Pa=E)])
    station, ctx = _held_station(cfg)
    free, free_ctx = _held_station(StationConfig())
    f_tip = station.GetOutputPort("tip_force_W").Eval(ctx)
    # (1) the plant's own contact results, summed here on the shaft's tip geometry
    plant = station.plant
    pc = plant.GetMyContextFromRoot(ctx)
    results = plant.get_contact_results_output_port().Eval(pc)
    assert results.num_hydroelastic_contacts() == 1 and results.num_point_pair_contacts() == 0
    info = results.hydroelastic_contact_info(0)
    (tip_id,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName(names.SHAFT))
    assert station.scene_graph.model_inspector().GetName(tip_id).endswith(names.TIP_GEOMETRY)
    sign = 1.0 if info.contact_surface().id_M() == tip_id else -1.0
    np.testing.assert_allclose(f_tip, sign * info.F_Ac_W().translational(), rtol=1e-12, atol=1e-12)
    # (2) the model: top face at z_top, the pressure E depth / h, h half the smallest size
    _, _, _, p_tip0 = port_geometry(cfg)
    z_top = p_tip0[2] + depth0
    depth = z_top - _sphere_bottom_z(station, ctx)
    assert 0.001 < depth < 0.002  # the servo holds the tip where it was put
    model = sphere_indentation_force(E, SIZE[2] / 2, cfg.tip_contact.radius_m, depth)
    assert f_tip[2] == pytest.approx(model, rel=0.10)  # the tip sphere's mesh: within a few %
    assert abs(f_tip[2]) > 3 * np.hypot(f_tip[0], f_tip[1])  # a normal force, up
    # (3) the F/T reading: the tool's wrench on the sensor (its weight at rest) changes
    #     by the contact force on the tip (in world), up to the servo's small difference
    X_WS = plant.CalcRelativeTransform(pc, plant.world_frame(), plant.GetFrameByName(names.SENSOR_FRAME))
    d_ft = X_WS.rotation().matrix() @ (station.GetOutputPort("ft_wrench_S").Eval(ctx)[3:]
                                       - free.GetOutputPort("ft_wrench_S").Eval(free_ctx)[3:])
    np.testing.assert_allclose(d_ft, f_tip, atol=0.03 * np.linalg.norm(f_tip))
    assert np.all(free.GetOutputPort("tip_force_W").Eval(free_ctx) == 0.0)


def test_point_contact_force_has_the_sign_of_a_force_on_the_body():
    """contact_force_on_bodies: a ball resting on a box under point contact is pushed up
    (the force ON the ball), whichever of the pair Drake calls A."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=1e-3, contact_model="point",
                                                      use_sampled_output_ports=False), builder)
    props = ProximityProperties()
    AddContactMaterial(dissipation=1.0, point_stiffness=1e4, friction=CoulombFriction(0.5, 0.5),
                       properties=props)
    table = plant.AddRigidBody("table", SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.1, 0.1))
    plant.WeldFrames(plant.world_frame(), table.body_frame())
    plant.RegisterCollisionGeometry(table, RigidTransform([0, 0, -0.05]), Box(0.1, 0.1, 0.1), "table", props)
    ball = plant.AddRigidBody("ball", SpatialInertia.SolidSphereWithMass(0.5, 0.01))
    ball_id = plant.RegisterCollisionGeometry(ball, RigidTransform(), Sphere(0.01), "ball", props)
    plant.Finalize()
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    pc = plant.GetMyContextFromRoot(ctx)
    plant.SetFreeBodyPose(pc, ball, RigidTransform([0, 0, 0.01 - 0.0005]))  # 0.5 mm deep
    results = plant.get_contact_results_output_port().Eval(pc)
    assert results.num_point_pair_contacts() == 1
    f_ball = contact_force_on_bodies(results, {int(ball.index())}, {ball_id})
    f_table = contact_force_on_bodies(results, {int(table.index())}, set())
    assert f_ball[2] > 0.5 * 1e4 * 0.0005 and abs(f_ball[0]) < 1e-9
    np.testing.assert_allclose(f_table, -f_ball)


@pytest.mark.parametrize("override, field", [
    ("tissue=[{size_m: [0.06, 0.0, 0.03]}]", "tissue[0].size_m"),
    ("tissue=[{relative_to: patient}]", "tissue[0].relative_to"),
    ("tissue=[{hydroelastic_modulus_Pa: -1.0}]", "tissue[0].hydroelastic_modulus_Pa"),
    ("tissue=[{name: a}, {name: a}]", "tissue[1].name"),
    ("tip_contact.compliance=soft", "tip_contact.compliance"),
    ("tip_contact.radius_m=0.0", "tip_contact.radius_m"),
    ("plant.contact_model=point", "plant.contact_model"),
    ("tip_trajectory.waypoints=[{at_s: 3.0}, {at_s: 2.0}]", "tip_trajectory.waypoints[1].at_s"),
    ("tip_trajectory.waypoints=[]", "tip_trajectory.waypoints"),
    ("selector.min_decision_samples=0", "selector.min_decision_samples"),
    ("selector.mean_time_between_false_alarms_s=0.0", "selector.mean_time_between_false_alarms_s"),
])
def test_bad_tissue_and_selector_keys_give_one_error_naming_the_field(override, field):
    with pytest.raises(ScenarioError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_scenario(DIAGRAMS_DIR / "tissue_palpation_iiwa.yaml", overrides=[override])


def test_waypoint_path_reaches_each_waypoint_at_rest_and_holds_the_last():
    tt = TipTrajectoryConfig(kind="waypoints", start_s=1.0, waypoints=[
        TipWaypoint(2.0, [0.0, 0.0, -0.004]), TipWaypoint(3.0, [0.0, 0.004, -0.004])])
    p0 = np.array([0.5, 0.0, 0.3])
    for t, offset in ((0.5, [0, 0, 0]), (1.0, [0, 0, 0]), (2.0, [0, 0, -0.004]),
                      (3.0, [0, 0.004, -0.004]), (9.0, [0, 0.004, -0.004])):
        p, v = tip_path(tt, p0, [0, 0, -1], t)
        np.testing.assert_allclose(p, p0 + np.array(offset), atol=1e-15)
        np.testing.assert_allclose(v, 0.0, atol=1e-15)
    # in between: on the straight leg, the velocity the derivative of the position
    p, v = tip_path(tt, p0, [0, 0, -1], 1.5)
    np.testing.assert_allclose(p, p0 + [0, 0, -0.002], atol=1e-12)  # half way at mid-time
    dt = 1e-6
    fd = (tip_path(tt, p0, [0, 0, -1], 2.4 + dt)[0] - tip_path(tt, p0, [0, 0, -1], 2.4 - dt)[0]) / (2 * dt)
    np.testing.assert_allclose(tip_path(tt, p0, [0, 0, -1], 2.4)[1], fd, atol=1e-9)


@pytest.mark.xdist_group("palpation")
def test_closed_loop_palpation_end_to_end():
    """A short palpation at 1 x Gamma noise: the true force is Drake's contact, the
    estimator sees it through the F/T reading only, and the selector's test finds the
    contact and its end (onset within 50 ms of the true force reaching 0.1 N, release
    within 150 ms of its end), with no chatter."""
    s = load_scenario(DIAGRAMS_DIR / "tissue_palpation_iiwa.yaml", overrides=[
        "duration_s=1.7", "output.log_period_s=0.002",
        "tip_trajectory.waypoints=[{at_s: 0.3, offset_m: [0, 0, 0]}, {at_s: 0.6, offset_m: [0, 0, -0.005]},"
        " {at_s: 1.1, offset_m: [0, 0, -0.005]}, {at_s: 1.4, offset_m: [0, 0, 0]}]"])
    r = run_scenario(s, figures=False, replay=False)
    sig = r.signals
    t, f = sig["t"], M.tip_force_N(sig)
    hold = (t > 0.7) & (t < 1.05)
    assert 0.8 < f[hold].min() and f[hold].max() < 1.8  # about 4 mm into 100 kPa
    # the estimator's case-2 tip force (from the F/T reading alone) is the true one
    err = np.linalg.norm(sig["f_ins_hat_W"][hold] - sig["f_tip_W"][hold], axis=1)
    assert np.median(err) < 0.1
    (event,) = M.contact_event_metrics(sig)
    assert 0.0 <= event["onset_delay_resolved_s"] <= 0.05
    assert event["release_delay_s"] is not None and event["release_delay_s"] <= 0.15
    assert event["interruptions"] == 0 and event["wrong_after"] == 0.0
    assert r.metrics["contact_events"][0]["start_s"] == event["start_s"]
    assert M.case_changes(sig) == 2


def test_several_blocks_fixed_and_moving_with_the_patient():
    """Two blocks: one welded to the world at a world position, one carried by the trocar
    (placed relative to the port); they do not collide with each other, the tip collides
    with both, the arm with neither of its own parts; the control plant carries their
    mass too (the trocar servo's inverse dynamics)."""
    cfg = StationConfig(tissue=[
        TissueConfig(name="liver", relative_to="world", position_m=[0.6, 0.1, 0.2]),
        TissueConfig(name="bowel", relative_to="port", position_m=[0.0, 0.0, -0.2], moves_with_patient=True,
                     size_m=[0.05, 0.04, 0.02], density_kg_m3=1050.0)])
    station = RcmStation(cfg)
    plant, inspector = station.plant, station.scene_graph.model_inspector()
    liver, bowel = (plant.GetBodyByName(n, plant.GetModelInstanceByName(names.TISSUE)) for n in ("liver", "bowel"))
    joints = {plant.get_joint(j).child_body().name(): plant.get_joint(j) for j in plant.GetJointIndices()}
    assert joints["liver"].parent_body().index() == plant.world_body().index()
    assert joints["bowel"].parent_body().name() == names.TROCAR
    ctx = plant.CreateDefaultContext()
    p_WT, _, _, _ = port_geometry(cfg)
    np.testing.assert_allclose(plant.EvalBodyPoseInWorld(ctx, liver).translation(), [0.6, 0.1, 0.2 - 0.015])
    np.testing.assert_allclose(plant.EvalBodyPoseInWorld(ctx, bowel).translation(), p_WT + [0, 0, -0.2 - 0.01])
    assert bowel.default_mass() == pytest.approx(1050.0 * 0.05 * 0.04 * 0.02)
    (g_liver,), (g_bowel,) = (plant.GetCollisionGeometriesForBody(b) for b in (liver, bowel))
    (g_tip,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName(names.SHAFT))
    assert inspector.CollisionFiltered(g_liver, g_bowel)
    assert not inspector.CollisionFiltered(g_tip, g_liver) and not inspector.CollisionFiltered(g_tip, g_bowel)
    control = station.control_plant
    assert control.GetBodyByName("bowel").default_mass() == bowel.default_mass()
