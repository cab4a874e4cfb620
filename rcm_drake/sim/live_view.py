"""The run live in Meshcat (``rcm-drake run ... --meshcat``): Drake's
MeshcatVisualizer on the station's scene graph plus the same
:class:`~rcm_drake.sim.rcm_scene.RcmScene` as the replay (trocar ring, force
arrows, x_rcm, RCM error), updated from the diagram's ports as it runs, with
the camera framed the same way.

The visualisation systems only read ports and publish; they add no state and
change nothing the controller or the plant sees.
"""
from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario.trajectories import TrocarMotionConfig
from rcm_drake.sim.rcm_scene import RcmScene, SceneFrame, frame_camera

#: Vector inputs of :class:`RcmSceneLive`: name -> (system key, output port).
LIVE_INPUTS = {
    "x_trocar_W": ("station", "trocar_position_W"),
    "port_point_W": ("station", "port_point_W"),
    "f_port_W": ("station", "port_force_W"),
    "f_tip_W": ("station", "tip_force_W"),
    "f_rcm_hat_W": ("controller", "f_rcm_hat_W"),
    "x_rcm_W": ("controller", "x_rcm_W"),
}


class RcmSceneLive(LeafSystem):
    """Publishes an :class:`RcmScene` frame every ``period`` seconds.

    Inputs: the 3-vectors of :data:`LIVE_INPUTS` (world frame) and
    ``body_poses`` (the station plant's body poses, X_WB per body index), from
    which the shaft's ends x_ee (body origin) and x_ins (frame ``ins``) are
    taken."""

    def __init__(self, scene: RcmScene, plant, period: float):
        LeafSystem.__init__(self)
        self.scene = scene
        self._shaft_index = plant.GetBodyByName("shaft").index()
        self._p_BIns = plant.GetFrameByName("ins").GetFixedPoseInBodyFrame().translation()
        self.vector_inputs = {name: self.DeclareVectorInputPort(name, 3)
                              for name in LIVE_INPUTS}
        self.body_poses_input = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    def frame(self, context) -> SceneFrame:
        v = {name: port.Eval(context) for name, port in self.vector_inputs.items()}
        X_WShaft = self.body_poses_input.Eval(context)[int(self._shaft_index)]
        return SceneFrame(x_ee_W=X_WShaft.translation(),
                          x_ins_W=X_WShaft.multiply(self._p_BIns), **v)

    def _publish(self, context):
        self.scene.update(self.frame(context))
        return EventStatus.Succeeded()


def add_live_view(builder: DiagramBuilder, systems: dict, meshcat: Meshcat,
                  trocar_motion: TrocarMotionConfig, period: float = 1.0 / 32,
                  metres_per_newton: float = 0.05):
    """Add the live view to a closed loop under construction. ``systems``
    maps "station" and "controller" to the loop's systems; the camera is framed
    on the station's port and ``trocar_motion`` (the scenario's). Returns
    (visualizer, RcmSceneLive)."""
    station: RcmStation = systems["station"]
    meshcat.Delete()
    meshcat.DeleteRecording()
    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, station.GetOutputPort("query_object"), meshcat,
        MeshcatVisualizerParams(role=Role.kIllustration, prefix="scene",
                                publish_period=period))
    scene = RcmScene(meshcat, metres_per_newton)
    scene.add_objects()
    live = builder.AddNamedSystem("rcm_scene_live", RcmSceneLive(scene, station.plant, period))
    for name, (key, port) in LIVE_INPUTS.items():
        builder.Connect(systems[key].GetOutputPort(port), live.vector_inputs[name])
    builder.Connect(station.GetOutputPort("body_poses"), live.body_poses_input)
    frame_camera(meshcat, station.config, trocar_motion)
    return visualizer, live
