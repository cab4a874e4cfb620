"""The abdominal wall at the port: a lateral spring-damper between trocar and
instrument shaft, applied through the plant's applied-spatial-force port.

No Drake force element expresses a spring whose attachment point slides along
a body (the shaft slides freely through the port): ``LinearSpringDamper``
throws at zero length and a bushing is fixed to both bodies. So this small
LeafSystem computes it from the plant's state.
"""
import copy
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce, MultibodyPlant
from pydrake.systems.framework import BasicVector, LeafSystem, NumericParameterIndex, ValueProducer

from rcm_drake.core.checks import bad, nonneg, vec
from rcm_drake.core.per_step import declare_scratch, scratch
from rcm_drake.core.tick_timing import plant_callback
from rcm_drake.plant import names


@dataclass
class EnvironmentChange:
    """The wall's stiffness (and damping) change at ``at_s`` (a step, e.g. the wall
    stiffening under a change of insufflation pressure or muscle tone): from then on
    K_env (and B_env, unless left empty) take these values (an item of
    ``environment.changes``)."""

    at_s: float = 0.0
    K_env: list[float] = field(default_factory=lambda: [1000.0, 1000.0, 1000.0])  # N/m
    B_env: list[float] = field(default_factory=list)  # N s/m; empty: unchanged


def validate_environment_changes(changes, where: str) -> None:
    """Range checks of a list of EnvironmentChange (``where``: e.g. "environment.changes")."""
    last = -1.0
    for i, c in enumerate(changes):
        w = f"{where}[{i}]"
        nonneg(f"{w}.at_s", c.at_s)
        if c.at_s <= last:
            bad(f"{w}.at_s", c.at_s, f"a time after the previous change ({last} s)")
        last = c.at_s
        vec(f"{w}.K_env", list(c.K_env), 3, lo=0.0, strict=True)
        if len(c.B_env):
            vec(f"{w}.B_env", list(c.B_env), 3, lo=0.0)


def wall_gains_at(t: float, K, B, changes) -> tuple[list, list]:
    """(K_env, B_env) in force at time t: the initial ones, then each change from its
    ``at_s`` on (``changes`` ordered by time)."""
    K, B = list(K), list(B)
    for c in changes:
        if t >= c.at_s:
            K = [float(k) for k in c.K_env]
            if len(c.B_env):
                B = [float(b) for b in c.B_env]
    return K, B


@dataclass
class EnvironmentConfig:
    """The abdominal wall at the port (scenario key ``environment``): lateral
    stiffness ``K_env`` (N/m) and damping ``B_env`` (N s/m), diagonal in world
    axes, and viscous friction ``seal_damping`` (N s/m) along the shaft. The
    defaults are assumed (no published value for a human abdominal wall).
    ``changes``: steps of K_env (and B_env) in time (:class:`EnvironmentChange`)."""

    K_env: list[float] = field(default_factory=lambda: [500.0, 500.0, 500.0])
    B_env: list[float] = field(default_factory=lambda: [5.0, 5.0, 5.0])
    seal_damping: float = 0.0
    changes: list[EnvironmentChange] = field(default_factory=list)


def validate_environment_config(config: EnvironmentConfig, where: str = "environment") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    vec(f"{where}.K_env", list(config.K_env), 3, lo=0.0, strict=True)
    vec(f"{where}.B_env", list(config.B_env), 3, lo=0.0)
    nonneg(f"{where}.seal_damping", config.seal_damping)
    validate_environment_changes(config.changes, f"{where}.changes")


def wall_force(p_WT, v_WT, p_WEe, n_W, v_WEe, w_WShaft, length, K, B, c_seal):
    """Force of the wall on the shaft at C, the shaft-axis point nearest the
    trocar centre T (C clamped to the shaft), world frame.

    ``f = P (K (p_T - p_C) + B P (v_T - v_C)) + c_seal ((v_T - v_C) . n) n``, with
    n the unit shaft axis (ee -> ins), P = I - n n^T and v_C the velocity of the
    shaft's material point at C. Arguments are 3-sequences of Python floats (and
    floats); returns ``(f_C_W, p_WC, s)`` with the force and C as tuples of floats
    and s the distance of C from ee along the shaft. Plain float arithmetic: this
    runs every plant step, where numpy's per-call cost on 3-vectors dominates.
    """
    nx, ny, nz = n_W
    ex, ey, ez = p_WEe
    tx, ty, tz = p_WT
    s = nx * (tx - ex) + ny * (ty - ey) + nz * (tz - ez)
    s = min(max(s, 0.0), length)
    cx, cy, cz = ex + s * nx, ey + s * ny, ez + s * nz
    wx, wy, wz = w_WShaft
    rx, ry, rz = s * nx, s * ny, s * nz  # C - ee
    # v_T - v_C, with v_C = v_ee + w x (C - ee)
    dvx = v_WT[0] - v_WEe[0] - (wy * rz - wz * ry)
    dvy = v_WT[1] - v_WEe[1] - (wz * rx - wx * rz)
    dvz = v_WT[2] - v_WEe[2] - (wx * ry - wy * rx)
    dv_axial = nx * dvx + ny * dvy + nz * dvz
    # spring-damper in world axes (K, B diagonal), on the lateral relative motion
    gx = K[0] * (tx - cx) + B[0] * (dvx - dv_axial * nx)
    gy = K[1] * (ty - cy) + B[1] * (dvy - dv_axial * ny)
    gz = K[2] * (tz - cz) + B[2] * (dvz - dv_axial * nz)
    g_axial = nx * gx + ny * gy + nz * gz
    a = c_seal * dv_axial - g_axial
    return (gx + a * nx, gy + a * ny, gz + a * nz), (cx, cy, cz), s


class _WallScratch:
    """What one context of the wall reuses from call to call: a plant context (posed
    at the input each call) and the three applied forces (their bodies and points
    fixed; each call sets what varies; the output value is a copy), with the
    scripted tip force last written into them."""

    def __init__(self, plant, templates):
        self.plant_context = plant.CreateDefaultContext()
        self.forces = [copy.copy(F) for F in templates]
        self.tip = [0.0, 0.0, 0.0]


class AbdominalWall(LeafSystem):
    """Wall spring-damper plus scripted forces on the shaft: a part of
    :class:`~rcm_drake.plant.station.RcmStation`, which checks its config (the
    station's ``environment``) with the rest of the station's.

    Input ``plant_state``: the plant's full state. Input ``external_force_W``
    (6): scripted force on the shaft at its tip ``ins`` (first 3) and at the
    port point C (last 3), world frame.

    Output ``spatial_forces``: to the plant's applied-spatial-force port: the
    wall force plus the scripted port force on the shaft at C (given as the
    equivalent wrench at the shaft's origin ee), the scripted tip force at
    ``ins``, and minus the wall force on the trocar (the scripted
    forces come from outside and react on nothing we model). Output
    ``port_force_W`` (3): the true total force on the shaft at C (wall plus
    scripted): the paper's f_rcm. ``tip_force_W`` (3), ``trocar_position_W``
    (3), ``port_point_W`` (3: C), ``K_env_W`` (3: the wall stiffness in force, the
    ground truth of a stiffness estimate).

    With ``config.changes`` the gains are a function of time (:func:`wall_gains_at`)
    and the forces depend on the context's time too.

    Numeric parameter ``inserted_parameter`` (1: 1.0, the default): 0 means the
    instrument is not in the port (before insertion: the wall exerts no force on
    the shaft or the trocar), e.g. for an identification before the run.

    Each context of the block holds a plant context and the three applied forces
    of its own (a scratch cache entry), set from the inputs by each computation.
    """

    def __init__(self, plant: MultibodyPlant, config: EnvironmentConfig):
        LeafSystem.__init__(self)
        self._plant = plant
        self._shaft = plant.GetBodyByName(names.SHAFT)
        self._trocar = plant.GetBodyByName(names.TROCAR)
        self._length = float(plant.GetFrameByName(names.INS).GetFixedPoseInBodyFrame()
                             .translation()[2])
        self._K = [float(k) for k in config.K_env]
        self._B = [float(b) for b in config.B_env]
        # The trocar is a pure translation along the world-aligned port frame:
        # its position and velocity are read from the state, no kinematics.
        trocar = self._trocar.model_instance()
        X_WP = plant.CalcRelativeTransform(
            plant.CreateDefaultContext(), plant.world_frame(),
            plant.GetFrameByName(names.PORT_BASE, trocar))
        self._p_WP = X_WP.translation().tolist()
        nq = plant.num_positions()
        self._trocar_q = [plant.GetJointByName(n, trocar).position_start()
                          for n in names.TROCAR_JOINTS]
        self._trocar_v = [nq + plant.GetJointByName(n, trocar).velocity_start()
                          for n in names.TROCAR_JOINTS]
        self._c_seal = float(config.seal_damping)
        self._changes = sorted(config.changes, key=lambda c: c.at_s)
        self._zero3 = np.zeros(3)
        # The three applied forces' bodies and points (constants, copied into each
        # context's scratch): on the shaft at its origin (the wrench of the force at
        # C), on the shaft at ins, on the trocar.
        self._templates = []
        for body, p_BoBq_B in ((self._shaft, [0.0, 0.0, 0.0]),
                               (self._shaft, [0.0, 0.0, self._length]),
                               (self._trocar, [0.0, 0.0, 0.0])):
            F = ExternallyAppliedSpatialForce()
            F.body_index = body.index()
            F.p_BoBq_B = p_BoBq_B
            F.F_Bq_W = SpatialForce(np.zeros(6))
            self._templates.append(F)
        nx = plant.num_multibody_states()
        self.plant_state_input = self.DeclareVectorInputPort("plant_state", nx)
        self.external_force_input = self.DeclareVectorInputPort("external_force_W", 6)
        #: 1.0: the instrument is in the port; 0.0: not inserted (no wall force).
        self.inserted_parameter = int(self.DeclareNumericParameter(BasicVector([1.0])))
        templates = self._templates
        self._scratch = declare_scratch(self, "plant_context_and_forces", lambda: _WallScratch(plant, templates))
        inputs = {self.all_input_ports_ticket(), self.numeric_parameter_ticket(NumericParameterIndex(self.inserted_parameter))}
        if self._changes:  # the gains change with time
            inputs.add(self.time_ticket())
        # The plant's step needs only the applied forces: one callback per step
        # computes them from the inputs. The four vector outputs (logged, not
        # needed by the physics) share one cache entry with the same
        # computation, evaluated only when one of them is.
        forces_model = AbstractValue.Make([ExternallyAppliedSpatialForce()])
        self.spatial_forces_output = self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: forces_model.Clone(), plant_callback(self._calc_forces),
            prerequisites_of_calc=inputs)
        self._cache = self.DeclareCacheEntry(
            "wall", ValueProducer(allocate=AbstractValue.Make(np.zeros(12)).Clone,
                                  calc=plant_callback(self._calc_cache)),
            prerequisites_of_calc=inputs)
        for k, name in enumerate(("port_force_W", "tip_force_W", "trocar_position_W",
                                  "port_point_W")):
            port = self.DeclareVectorOutputPort(
                name, 3, plant_callback(lambda c, out, sl=slice(3 * k, 3 * k + 3): out.SetFromVector(
                    self._cache.Eval(c)[sl])),
                prerequisites_of_calc={self._cache.ticket()})
            setattr(self, name.replace("_W", "") + "_output", port)
        self.K_env_output = self.DeclareVectorOutputPort(
            "K_env_W", 3, plant_callback(lambda c, out: out.SetFromVector(self._gains(c)[0])),
            prerequisites_of_calc={self.time_ticket()})

    def _gains(self, context):
        """(K, B) in force at the context's time (lists of floats)."""
        if not self._changes:
            return self._K, self._B
        return wall_gains_at(context.get_time(), self._K, self._B, self._changes)

    def _wall(self, context, pc):
        """(f_wall, p_WC, s, n, p_WT, ext list): the wall force on the shaft at C, C,
        its distance s from ee along the shaft axis n (tuples of floats), the trocar
        position and the scripted forces, from the inputs; ``pc`` the context's
        scratch plant context (posed here)."""
        plant = self._plant
        x = self.plant_state_input.Eval(context)
        plant.SetPositionsAndVelocities(pc, x)
        (r00, r01, r02, ex), (r10, r11, r12, ey), (r20, r21, r22, ez) = (
            plant.EvalBodyPoseInWorld(pc, self._shaft).GetAsMatrix34().tolist())
        V = plant.EvalBodySpatialVelocityInWorld(pc, self._shaft).get_coeffs().tolist()
        xl = x.tolist()
        p_WP, (iq0, iq1, iq2), (iv0, iv1, iv2) = self._p_WP, self._trocar_q, self._trocar_v
        p_WT = (p_WP[0] + xl[iq0], p_WP[1] + xl[iq1], p_WP[2] + xl[iq2])
        n = (r02, r12, r22)
        K, B = self._gains(context)
        f, p_WC, s = wall_force(
            p_WT, (xl[iv0], xl[iv1], xl[iv2]), (ex, ey, ez), n, V[3:], V[:3],
            self._length, K, B, self._c_seal)
        if context.get_numeric_parameter(self.inserted_parameter).GetAtIndex(0) < 0.5:  # not inserted
            f = (0.0, 0.0, 0.0)
        return f, p_WC, s, n, p_WT, self.external_force_input.Eval(context).tolist()

    def _calc_forces(self, context, output):
        work = scratch(self._scratch, context)
        (f0, f1, f2), _, s, (n0, n1, n2), _, ext = self._wall(context, work.plant_context)
        on_C, on_tip, on_trocar = work.forces
        # The force at C as the equivalent wrench at the shaft's origin Bo (= ee):
        # moment p_BoC x f with p_BoC = s n, the shift Drake does for a point Bq.
        g0, g1, g2 = f0 + ext[3], f1 + ext[4], f2 + ext[5]
        r0, r1, r2 = n0 * s, n1 * s, n2 * s
        on_C.F_Bq_W = SpatialForce(np.array((r1 * g2 - r2 * g1, r2 * g0 - r0 * g2, r0 * g1 - r1 * g0)),
                                   np.array((g0, g1, g2)))
        tip = ext[:3]
        if tip != work.tip:
            on_tip.F_Bq_W = SpatialForce(self._zero3, np.array(tip))
            work.tip = tip
        on_trocar.F_Bq_W = SpatialForce(self._zero3, np.array((-f0, -f1, -f2)))
        output.set_value(work.forces)

    def _calc_cache(self, context, value):
        (f0, f1, f2), p_WC, _, _, p_WT, ext = self._wall(context, scratch(self._scratch, context).plant_context)
        value.set_value(np.array((f0 + ext[3], f1 + ext[4], f2 + ext[5], ext[0], ext[1], ext[2])
                                 + p_WT + p_WC))
