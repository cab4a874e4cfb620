"""Tissue the instrument tip touches: compliant blocks with Drake's hydroelastic
contact and friction, a collision geometry at the tip, and the tip's true force from
Drake's contact results.

* Each block (an item of the scenario key ``tissue``, :class:`TissueConfig`) is a
  world-aligned box body with a compliant hydroelastic collision geometry (pressure
  ``p = E e``, e the box's normalised depth field: 0 on its faces, 1 at its medial
  axis, so near a face ``p = E depth / h`` with h half the box's smallest size),
  Hunt-Crossley dissipation and Coulomb friction. It is welded to the world, or,
  with ``moves_with_patient``, to the trocar body, so it follows the trocar's
  (the patient's) displacement exactly; its contact force then loads the
  trocar's servo, which holds it with the stiffness ``servo.kp`` x the carried
  mass (so the block's mass, ``density_kg_m3`` x its volume, matters).
* The tip (``tip_contact``, :class:`TipContactConfig`) is a sphere on the shaft
  whose distal pole is the wrist centre ``ins`` (centre ``radius_m`` back along
  the shaft), rigid or compliant hydroelastic. It is registered only when the
  scenario has tissue; nothing else on the shaft collides.
* :class:`TipContactForce` adds the contact force on the shaft (all of its
  contacts, hydroelastic and point, from the plant's ``contact_results``) to the
  scripted tip force: the station's ``tip_force_W``, the truth the metrics use.

For a rigid sphere of radius R pressed a depth delta into a block face, the model's
normal force is ``F = (E / h) pi [(delta - R)(2 R delta - delta^2) + 2/3 (R^3 -
(R - delta)^3)]`` (``~ pi E R delta^2 / h`` for delta << R; :func:`sphere_indentation_force`).
Measured on Drake 1.51: the discrete plant with ``discrete_contact_approximation``
``lagged`` (the default) or ``similar`` reproduces it within 1 %; ``sap`` gives 8 to
21 % less (at delta/R = 0.1 to 0.6), so the tissue scenarios use ``lagged`` (solved
by SAP too).
"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    AddCompliantHydroelasticProperties,
    AddContactMaterial,
    AddRigidHydroelasticProperties,
    Box,
    CollisionFilterDeclaration,
    GeometrySet,
    ProximityProperties,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ContactResults, CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import LeafSystem

from rcm_drake.core.checks import bad, boolean, nonneg, one_of, positive, vec, vec3
from rcm_drake.core.tick_timing import plant_callback
from rcm_drake.plant import names

__all__ = ["TissueConfig", "TipContactConfig", "validate_tissue_config", "validate_tip_contact_config",
           "validate_tissue_list", "TISSUE_FRAMES", "TIP_COMPLIANCE", "tissue_body_name", "tissue_top_centre_W", "add_tissue",
           "add_tip_geometry", "filter_tissue_pairs", "sphere_indentation_force", "contact_force_on_bodies",
           "TipContactForce"]

#: What a block's ``position_m`` is relative to: the world origin, the trocar centre
#: at t = 0, or the tip (``ins``) at t = 0; world axes in each case.
TISSUE_FRAMES = ("world", "port", "tip")
#: The tip sphere's hydroelastic representation.
TIP_COMPLIANCE = ("rigid", "compliant")


@dataclass
class TissueConfig:
    """A compliant tissue block (an item of the scenario key ``tissue``): a box
    aligned with the world axes whose top face (normal +z) is centred at
    ``position_m``, relative to ``relative_to`` (world | port | tip, world axes).

    size_m: the box's edges along x, y, z (m, each > 0).
    hydroelastic_modulus_Pa: E of the pressure field ``p = E e`` (Pa, > 0). The
        default, 100 kPa, is an assumption: stiffer than a liver's Young's modulus
        (a few kPa), of the order of the insufflated abdominal wall's (22-43 kPa,
        Song et al. 2006) times the pressure field's normalisation; with the
        default size and tip it gives about 0.3 N at 2 mm and 1.1 N at 4 mm.
    dissipation_s_m: Hunt-Crossley dissipation (s/m, >= 0).
    friction: Coulomb friction coefficient (static = dynamic, >= 0); Drake
        combines it with the tip's as ``2 mu_a mu_b / (mu_a + mu_b)``.
    density_kg_m3: the block's density (> 0; its mass is density x volume).
    moves_with_patient: false: welded to the world; true: carried by the trocar
        body (it moves with ``trocar_motion``).
    name: the body's name (empty: ``tissue_<i>``, i its place in the list).
    """

    position_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    relative_to: str = "tip"
    size_m: list[float] = field(default_factory=lambda: [0.06, 0.06, 0.03])
    hydroelastic_modulus_Pa: float = 1.0e5
    dissipation_s_m: float = 1.0
    friction: float = 0.3
    density_kg_m3: float = 1000.0
    moves_with_patient: bool = False
    name: str = ""


@dataclass
class TipContactConfig:
    """The tip's collision geometry when the scenario has tissue (scenario key
    ``tip_contact``): a sphere of ``radius_m`` whose distal pole is ``ins``.

    compliance: rigid (Drake's rigid hydroelastic mesh, ``resolution_hint_m`` its
        edge length; 0: radius / 4, within 7 % of the analytic force at 1 mm and 3 % at 4 mm, measured) | compliant (a soft sphere of
        ``hydroelastic_modulus_Pa``, e.g. a coated tip).
    dissipation_s_m: the compliant tip's Hunt-Crossley dissipation (s/m; with a
        rigid tip the pair takes the tissue's).
    friction: the tip's Coulomb coefficient (Drake combines it with the tissue's).
    """

    radius_m: float = 0.005
    compliance: str = "rigid"
    resolution_hint_m: float = 0.0
    hydroelastic_modulus_Pa: float = 1.0e7
    dissipation_s_m: float = 1.0
    friction: float = 0.3


def validate_tissue_config(config: TissueConfig, where: str) -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    vec3(f"{where}.position_m", config.position_m)
    one_of(f"{where}.relative_to", config.relative_to, TISSUE_FRAMES)
    vec(f"{where}.size_m", list(config.size_m), 3, lo=0.0, strict=True)
    positive(f"{where}.hydroelastic_modulus_Pa", config.hydroelastic_modulus_Pa)
    nonneg(f"{where}.dissipation_s_m", config.dissipation_s_m)
    nonneg(f"{where}.friction", config.friction)
    positive(f"{where}.density_kg_m3", config.density_kg_m3)
    boolean(f"{where}.moves_with_patient", config.moves_with_patient)
    if not isinstance(config.name, str):
        bad(f"{where}.name", config.name, "a body name (text), or empty for tissue_<i>")


def validate_tissue_list(tissue, where: str = "tissue") -> None:
    """Each block, and their names distinct."""
    if not isinstance(tissue, (list, tuple)):
        bad(where, tissue, "a list of tissue blocks")
    seen = set()
    for i, t in enumerate(tissue):
        validate_tissue_config(t, f"{where}[{i}]")
        name = tissue_body_name(t, i)
        if name in seen:
            bad(f"{where}[{i}].name", t.name, f"a name no other block has (two are {name!r})")
        seen.add(name)


def validate_tip_contact_config(config: TipContactConfig, where: str = "tip_contact") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    positive(f"{where}.radius_m", config.radius_m)
    one_of(f"{where}.compliance", config.compliance, TIP_COMPLIANCE)
    nonneg(f"{where}.resolution_hint_m", config.resolution_hint_m)
    positive(f"{where}.hydroelastic_modulus_Pa", config.hydroelastic_modulus_Pa)
    nonneg(f"{where}.dissipation_s_m", config.dissipation_s_m)
    nonneg(f"{where}.friction", config.friction)


def tissue_body_name(config: TissueConfig, index: int) -> str:
    return config.name or f"{names.TISSUE_PREFIX}{index}"


def tissue_top_centre_W(config: TissueConfig, p_W_trocar0, p_W_tip0) -> np.ndarray:
    """The centre of the block's top face in world at t = 0 (m)."""
    origin = {"world": np.zeros(3), "port": np.asarray(p_W_trocar0, float),
              "tip": np.asarray(p_W_tip0, float)}[config.relative_to]
    return origin + np.asarray(config.position_m, float)


def _friction(mu: float) -> CoulombFriction:
    return CoulombFriction(float(mu), float(mu))


def add_tissue(plant: MultibodyPlant, tissue, p_W_trocar0, p_W_tip0, trocar_body) -> list:
    """Add the blocks to ``plant`` (not finalized): a body each, welded to the world
    or (moves_with_patient) to ``trocar_body``, whose frame is at ``p_W_trocar0``
    with world axes at t = 0; collision and visual geometry when the plant has a
    scene graph. Returns the bodies."""
    bodies = []
    instance = plant.AddModelInstance(names.TISSUE) if len(tissue) else None
    for i, t in enumerate(tissue):
        sx, sy, sz = (float(s) for s in t.size_m)
        mass = float(t.density_kg_m3) * sx * sy * sz
        body = plant.AddRigidBody(tissue_body_name(t, i), instance,
                                  SpatialInertia.SolidBoxWithMass(mass, sx, sy, sz))
        p_W_centre = tissue_top_centre_W(t, p_W_trocar0, p_W_tip0) - np.array([0.0, 0.0, sz / 2])
        if t.moves_with_patient:
            plant.WeldFrames(trocar_body.body_frame(), body.body_frame(),
                             RigidTransform(p_W_centre - np.asarray(p_W_trocar0, float)))
        else:
            plant.WeldFrames(plant.world_frame(), body.body_frame(), RigidTransform(p_W_centre))
        if plant.geometry_source_is_registered():
            props = ProximityProperties()
            # The resolution hint is not used for a box (Drake's box mesh follows its
            # medial axis, exact for the depth field).
            AddCompliantHydroelasticProperties(min(sx, sy, sz), float(t.hydroelastic_modulus_Pa), props)
            AddContactMaterial(dissipation=float(t.dissipation_s_m), friction=_friction(t.friction),
                               properties=props)
            box = Box(sx, sy, sz)
            plant.RegisterCollisionGeometry(body, RigidTransform(), box, f"{body.name()}_collision", props)
            plant.RegisterVisualGeometry(body, RigidTransform(), box, f"{body.name()}_visual",
                                         np.array([0.85, 0.45, 0.45, 0.55]))
        bodies.append(body)
    return bodies


def add_tip_geometry(plant: MultibodyPlant, shaft_body, length_m: float, config: TipContactConfig):
    """The tip sphere's collision geometry on the shaft (distal pole at ``ins``, z =
    length_m in the shaft frame); returns its GeometryId (None without a scene graph)."""
    if not plant.geometry_source_is_registered():
        return None
    R = float(config.radius_m)
    props = ProximityProperties()
    if config.compliance == "rigid":
        AddRigidHydroelasticProperties(config.resolution_hint_m or R / 4, props)
        AddContactMaterial(friction=_friction(config.friction), properties=props)
    else:
        AddCompliantHydroelasticProperties(config.resolution_hint_m or R / 4,
                                           float(config.hydroelastic_modulus_Pa), props)
        AddContactMaterial(dissipation=float(config.dissipation_s_m), friction=_friction(config.friction),
                           properties=props)
    return plant.RegisterCollisionGeometry(shaft_body, RigidTransform([0.0, 0.0, length_m - R]), Sphere(R),
                                           names.TIP_GEOMETRY, props)


def filter_tissue_pairs(plant: MultibodyPlant, scene_graph, bodies) -> None:
    """Blocks do not collide with each other (two blocks may touch or overlap: one
    organ made of several)."""
    geometries = [g for b in bodies for g in plant.GetCollisionGeometriesForBody(b)]
    if len(geometries) > 1:
        scene_graph.collision_filter_manager().Apply(
            CollisionFilterDeclaration().ExcludeWithin(GeometrySet(geometries)))


def sphere_indentation_force(E: float, h: float, R: float, delta: float) -> float:
    """Normal force (N) of Drake's hydroelastic model for a rigid sphere of radius R
    pressed a depth ``delta`` (0 <= delta <= R) into a compliant face whose pressure
    grows as ``E depth / h``: ``(E / h) pi [(delta - R)(2 R delta - delta^2) + 2/3
    (R^3 - (R - delta)^3)]``, the pressure integrated over the spherical cap."""
    if delta <= 0.0:
        return 0.0
    delta = min(delta, R)
    return (E / h) * math.pi * ((delta - R) * (2 * R * delta - delta * delta)
                                + 2.0 / 3.0 * (R ** 3 - (R - delta) ** 3))


def contact_force_on_bodies(results: ContactResults, body_indices, geometry_ids) -> np.ndarray:
    """Total contact force ON the bodies (a set of BodyIndex ints) whose geometries
    are ``geometry_ids`` (a set of GeometryId), world frame (N): hydroelastic contacts
    (``F_Ac_W`` is the force on the body of geometry M) and point contacts
    (``contact_force`` is the force on body B)."""
    f = np.zeros(3)
    for i in range(results.num_hydroelastic_contacts()):
        info = results.hydroelastic_contact_info(i)
        surface = info.contact_surface()
        F = info.F_Ac_W().translational()
        if surface.id_M() in geometry_ids:
            f += F
        if surface.id_N() in geometry_ids:
            f -= F
    for i in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(i)
        if int(info.bodyB_index()) in body_indices:
            f += info.contact_force()
        if int(info.bodyA_index()) in body_indices:
            f -= info.contact_force()
    return f


class TipContactForce(LeafSystem):
    """The true force on the instrument tip: the scripted tip force plus every
    contact force on the shaft (its only collision geometry is the tip sphere),
    world frame, N, BY the environment ON the shaft.

    Construction: ``TipContactForce(plant)``, the station's finalized plant (with its
    scene graph, so the shaft's collision geometries are known).
    Inputs: ``contact_results`` (the plant's ContactResults), ``scripted_tip_force_W`` (3).
    Output: ``tip_force_W`` (3).
    """

    def __init__(self, plant: MultibodyPlant):
        LeafSystem.__init__(self)
        shaft = plant.GetBodyByName(names.SHAFT)
        self._bodies = {int(shaft.index())}
        self._geometries = set(plant.GetCollisionGeometriesForBody(shaft))
        self.contact_results_input = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults()))
        self.scripted_tip_force_input = self.DeclareVectorInputPort("scripted_tip_force_W", 3)
        self.tip_force_output = self.DeclareVectorOutputPort("tip_force_W", 3, plant_callback(self._calc))

    def _calc(self, context, output):
        f = self.scripted_tip_force_input.Eval(context).copy()
        if self._geometries:
            f += contact_force_on_bodies(self.contact_results_input.Eval(context), self._bodies,
                                         self._geometries)
        output.SetFromVector(f)
