"""The controller Diagram: the control blocks configured from the scenario and
wired by port name. The same Diagram runs against the simulated station and,
through adapters, against a driver."""
from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Demultiplexer

from rcm_drake.control.estimator import (
    ESTIMATE_LAYOUT,
    RcmForceEstimator,
    estimate_noise_covariance,
    payload_body_indices,
    tip_force_noise_covariance,
)
from rcm_drake.control.force_filter import CaseLowPass, case2_cutoff_hz, lateral_variance
from rcm_drake.control.fused import BACK_LAYOUT, FRONT_LAYOUT, FusedBlocks
from rcm_drake.control.ik import AugmentedJacobianIK
from rcm_drake.control.laws.interface import LAW_INPUTS, LAW_OUTPUT, logged_outputs
from rcm_drake.control.laws.registry import resolve_law
from rcm_drake.control.selector import SELECTION_LAYOUT, GammaCaseSelector
from rcm_drake.control.supervisor import SUPERVISION_LAYOUT, SafetySupervisor
from rcm_drake.core.checks import ScenarioError
from rcm_drake.plant import names
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import Scenario
from rcm_drake.sensing.payload_identification import estimator_payload_params
from rcm_drake.sensing.sensor_model import ForceLowPass, noise_std_from_scatter, reading_noise_std
from rcm_drake.sensing.tare import startup_tare
from rcm_drake.sim.identification import identify, inertia_for


def make_blocks(scenario: Scenario, station: RcmStation) -> dict:
    """The four blocks of the paper (plus the baseline law), and the optional
    force filter and safety supervisor, configured from the scenario, not yet
    in a diagram. With estimator.tare_s > 0 the sensor is tared first (at rest
    at the start pose, rcm_drake.sensing.tare)."""
    s = scenario
    plant, robot = station.control_plant, station.control_handles.robot
    period = s.control_period_s
    blocks = {}
    tare = np.zeros(6)
    payload = {}
    # The reading's noise as the sensor showed it at rest before the run (the
    # identification's or the tare's readings), for the selector's test.
    scatter = None
    if s.payload.source == "identified":  # identification before the loop; its bias is the tare
        static = identify(s.payload, s.sensor, period, station)[0]
        payload = estimator_payload_params(static)
        tare = np.asarray(payload.pop("tare"))
        scatter = static.reading_std
        if s.payload.inertia.source == "identified":
            payload["payload_inertia_cm_S"] = inertia_for(s.payload, s.sensor, s.controller_inputs, period,
                                                          station, static)
    elif s.estimator.tare_s > 0:
        pc = plant.CreateDefaultContext()
        M = plant.CalcSpatialInertia(pc, plant.GetFrameByName(names.SENSOR_FRAME),
                                     payload_body_indices(plant))
        tare, scatter = startup_tare(station, s.sensor, s.estimator.tare_s, period,
                                     M.get_mass(), M.get_com())
    blocks["estimator"] = est = RcmForceEstimator(plant, robot, s.estimator, period=period, tare=tare, **payload)
    # The selector's test assumes that noise (floored at the quantisation),
    # propagated through the estimator at the start pose; with nothing measured
    # at rest (payload.source: model without a tare) the configuration's noise.
    reading_std = (reading_noise_std(s.sensor) if scatter is None
                   else noise_std_from_scatter(scatter, s.sensor))
    eta0 = s.instrument.eta0
    d_ins0_W = est.estimate_at_rest(station.q0, tare, eta0)["d_ins_W"]
    blocks["selector"] = GammaCaseSelector(
        s.selector, period=period, min_lateral_force_N=s.estimator.min_lateral_force_N,
        tip_force_covariance_W=tip_force_noise_covariance(est, station.q0, eta0, reading_std),
        eta0=eta0, d_ins0_W=d_ins0_W)
    law = make_law(s, station)
    fc = s.filter.cutoff_hz
    if fc > 0 and math.isfinite(fc):
        fc2 = fc
        # the case-2 cutoff that keeps the case-1 noise, unless the law declines it
        if s.filter.case2_noise_matched and getattr(law, "case2_noise_matched", True):
            var = [lateral_variance(estimate_noise_covariance(est, station.q0, eta0, reading_std, part), d_ins0_W)
                   for part in ("f_rcm_case1_W", "f_rcm_case2_W")]
            fc2 = case2_cutoff_hz(fc, *var)
        blocks["filter"] = (ForceLowPass(fc, period=period) if fc2 == fc
                            else CaseLowPass(fc, fc2, period=period))
    blocks["rcm_law"] = law
    if s.supervisor.enabled:
        blocks["supervisor"] = SafetySupervisor(s.supervisor, period=period)
    blocks["ik"] = AugmentedJacobianIK(plant, robot, station.q0, s.ik, s.gains,
                                       eta0=s.instrument.eta0, period=period)
    for name, block in blocks.items():
        block.set_name(name)
    return blocks


def make_law(scenario: Scenario, station: RcmStation):
    """The RCM law ``scenario.controller`` names (a registry entry or ``MODULE:FACTORY``),
    made by its factory ``(scenario, station) -> System``; one ScenarioError naming
    ``controller`` when the system is not a law (no ``v_rcm_cmd_W`` output, an input
    of the law interface's with another size, an output that clashes with the
    controller's own)."""
    law = resolve_law(scenario.controller)(scenario, station)
    name = scenario.controller
    if not (hasattr(law, "HasOutputPort") and law.HasOutputPort(LAW_OUTPUT)):
        raise ScenarioError(f"controller = {name!r}: the factory's system has no output "
                            f"{LAW_OUTPUT!r}; allowed: a System with the law interface "
                            "(rcm_drake.control.laws: LAW_INPUTS, LAW_OUTPUT)")
    for i in range(law.num_input_ports()):  # inputs of other names stay unconnected (optional)
        port = law.get_input_port(i)
        if port.get_name() in LAW_INPUTS and port.size() != LAW_INPUTS[port.get_name()][0]:
            raise ScenarioError(
                f"controller = {name!r}: input {port.get_name()!r} has size {port.size()}; "
                f"allowed: {LAW_INPUTS[port.get_name()][0]} (the law interface's LAW_INPUTS)")
    clash = set(logged_outputs(law)) & set(CONTROLLER_OUTPUTS)
    if clash:
        raise ScenarioError(f"controller = {name!r}: output(s) {sorted(clash)} clash with the "
                            "controller's own signals; allowed: other names")
    return law


#: Outputs of the blocks the controller diagram exports: (block, port); the law's own
#: signals (its ``logged_outputs``) are exported under their own names too.
CONTROLLER_OUTPUTS = {
    "robot_desired_state": ("ik", "robot_desired_state"),
    "eta": ("ik", "eta"),
    "x_rcm_W": ("ik", "x_rcm_W"),
    "f_rcm_selected_W": ("selector", "f_rcm_hat_W"),
    "case": ("selector", "case"),
    "gamma_case": ("selector", "gamma_case"),
    "tip_force_present": ("selector", "tip_force_present"),
    "onset_cusum": ("selector", "onset_cusum"),
    "release_cusum": ("selector", "release_cusum"),
    "f_rcm_case1_W": ("estimator", "f_rcm_case1_W"),
    "f_rcm_case2_W": ("estimator", "f_rcm_case2_W"),
    "f_ins_case2_W": ("estimator", "f_ins_case2_W"),
    "gamma_hat": ("estimator", "gamma_hat"),
    "lateral_force": ("estimator", "lateral_force"),
    "estimate_held": ("estimator", "estimate_held"),
    "v_rcm_cmd_W": ("rcm_law", "v_rcm_cmd_W"),
    "supervisor_status": ("supervisor", "status"),
}


class RcmController(Diagram):
    """The paper's controller as one subsystem: estimator (with the start-up
    tare) ->
    selector -> [low-pass ->] admittance law (or the fixed-RCM baseline) ->
    [safety supervisor ->] augmented-Jacobian IK. Bracketed blocks are
    optional (scenario sections filter, supervisor). With
    ``controller_assembly.fused`` (the default) the blocks other than the law run
    in one system (rcm_drake.control.fused.FusedBlocks, ``self.core``); else each
    is a system of this diagram. The same ports and numbers either way.

    Inputs: ``ft_wrench_S``, ``robot_state``, ``robot_acceleration`` (from the
    station), ``sensor_status`` (3, optional, from the sensor model),
    ``x_ins_desired_W``, ``v_ins_desired_W`` (the tip's path).
    Outputs: ``robot_desired_state`` (to the station's servo) and the blocks'
    signals: ``f_rcm_hat_W`` (the estimate the RCM law uses: selected, then
    filtered), ``f_rcm_selected_W``, ``case``, ``gamma_hat``, ``eta``,
    ``supervisor_status``, ... The blocks themselves are in ``blocks``.
    """

    def __init__(self, scenario: Scenario, station: RcmStation):
        Diagram.__init__(self)
        builder = DiagramBuilder()
        self.blocks = b = make_blocks(scenario, station)
        law = b["rcm_law"]
        c = builder.Connect
        if scenario.controller_assembly.fused:
            self.core = core = builder.AddNamedSystem(
                "controller_blocks", FusedBlocks({k: v for k, v in b.items() if k != "rcm_law"}))
            builder.AddSystem(law)
            out = FusedPortSource(builder, core, b)
            inputs = core
            f_rcm_hat = out("filter", "f_out_W")
        else:
            self.core = None
            for block in b.values():
                builder.AddSystem(block)
            out = PortSource(builder, b)
            est, sel = b["estimator"], b["selector"]
            inputs = est
            c(out("ik", "eta"), est.GetInputPort("eta"))
            for name in ("gamma_hat", "lateral_force", "f_rcm_case1_W", "f_rcm_case2_W", "f_ins_case2_W"):
                c(out("estimator", name), sel.GetInputPort(name))
            c(out("ik", "eta"), sel.GetInputPort("eta"))
            f_rcm_hat = out("selector", "f_rcm_hat_W")
            if "filter" in b:
                c(f_rcm_hat, b["filter"].GetInputPort("f_in_W"))
                if b["filter"].HasInputPort("case"):  # a cutoff per case
                    c(out("selector", "case"), b["filter"].GetInputPort("case"))
                f_rcm_hat = b["filter"].GetOutputPort("f_out_W")
        for name in ("ft_wrench_S", "robot_state", "robot_acceleration"):
            builder.ExportInput(inputs.GetInputPort(name), name)
        builder.ExportOutput(f_rcm_hat, "f_rcm_hat_W")
        # The law interface (rcm_drake.control.laws.interface): every input by name.
        law_sources = {
            "f_rcm_hat_W": f_rcm_hat,
            "d_ins_W": out("estimator", "d_ins_W"),
            "x_rcm_W": out("ik", "x_rcm_W"),
            "eta": out("ik", "eta"),
            "case": out("selector", "case"),
            "gamma_hat": out("estimator", "gamma_hat"),
            "x_ee_W": out("estimator", "x_ee_W"),
            "estimate_held": out("estimator", "estimate_held"),
            "lateral_force": out("estimator", "lateral_force"),
        }
        for name in LAW_INPUTS:
            if not law.HasInputPort(name):
                continue  # a law may declare only the inputs it reads
            if name in law_sources:
                c(law_sources[name], law.GetInputPort(name))
            else:  # measured from outside the controller (e.g. a trocar tracker)
                builder.ExportInput(law.GetInputPort(name), name)
        if self.fused:
            c(law.GetOutputPort("v_rcm_cmd_W"), core.GetInputPort("v_rcm_cmd_W"))
            if core.sensor_status_input is not None:
                builder.ExportInput(core.sensor_status_input, "sensor_status")
            tip_path = core
        else:
            ik = b["ik"]
            c(out("estimator", "d_ins_W"), ik.GetInputPort("d_ins_law_W"))  # the law's shaft
            if "supervisor" in b:
                sup = b["supervisor"]
                c(law.GetOutputPort("v_rcm_cmd_W"), sup.GetInputPort("v_rcm_cmd_W"))
                c(f_rcm_hat, sup.GetInputPort("f_rcm_hat_W"))
                c(out("estimator", "f_ins_case2_W"), sup.GetInputPort("f_ins_hat_W"))
                c(out("estimator", "estimate_held"), sup.GetInputPort("estimate_held"))
                c(out("estimator", "d_ins_W"), sup.GetInputPort("d_ins_W"))  # the law's shaft
                builder.ExportInput(sup.GetInputPort("sensor_status"), "sensor_status")
                c(out("supervisor", "v_rcm_cmd_safe_W"), ik.GetInputPort("v_rcm_cmd_W"))
                c(out("supervisor", "hold"), ik.GetInputPort("hold"))
            else:
                c(law.GetOutputPort("v_rcm_cmd_W"), ik.GetInputPort("v_rcm_cmd_W"))
            tip_path = ik
        builder.ExportInput(tip_path.GetInputPort("x_ins_desired_W"), "x_ins_desired_W")
        builder.ExportInput(tip_path.GetInputPort("v_ins_desired_W"), "v_ins_desired_W")
        for name, (key, port) in CONTROLLER_OUTPUTS.items():
            if key in b and b[key].HasOutputPort(port):
                builder.ExportOutput(out(key, port), name)
        #: the law's own signals, exported under their names (the law interface)
        self.law_outputs = logged_outputs(law)
        for name in self.law_outputs:
            builder.ExportOutput(law.GetOutputPort(name), name)
        builder.BuildInto(self)
        self.set_name("rcm_controller")

    @property
    def fused(self) -> bool:
        """True when the blocks run as one FusedBlocks system (``self.core``)."""
        return self.core is not None

    def ik_state(self, root_context):
        """``(context, groups)``: the mutable context of the system that holds the IK's
        state in ``root_context`` (the diagram's root context) and its state group
        indices ``groups.command_state``, ``eta_state``, ``etadot_state``,
        ``sigma_min_state``, ``held_state``: the IK's own, or the fused system's."""
        if self.core is not None:
            return self.core.GetMyMutableContextFromRoot(root_context), self.core.ik_groups
        ik = self.blocks["ik"]
        return ik.GetMyMutableContextFromRoot(root_context), ik


#: Blocks whose per-step computation is one packed output: block key -> (packed
#: output port name, its layout: part name -> size). Each part is also a named
#: output of the block with the same value (a slice computed in Python when
#: evaluated); the controller takes the parts from a C++ Demultiplexer instead, so
#: a block costs one Python output callback per step, not one per part.
PACKED_OUTPUTS = {
    "estimator": ("estimate", ESTIMATE_LAYOUT),
    "selector": ("selection", SELECTION_LAYOUT),
    "supervisor": ("supervision", SUPERVISION_LAYOUT),
}


class PortSource:
    """``out(block_key, port_name)``: the output port to connect for that block's
    named output. For a block of :data:`PACKED_OUTPUTS` it is the part's output of
    a Demultiplexer on the packed port (added to ``builder`` on first use); else the
    block's own port."""

    def __init__(self, builder: DiagramBuilder, blocks: dict):
        self._builder, self._blocks, self._split = builder, blocks, {}

    def __call__(self, key: str, name: str):
        block = self._blocks[key]
        if key not in PACKED_OUTPUTS:
            return block.GetOutputPort(name)
        packed, layout = PACKED_OUTPUTS[key]
        if name not in layout:
            return block.GetOutputPort(name)
        if key not in self._split:
            demux = self._builder.AddNamedSystem(f"{key}_split", Demultiplexer(list(layout.values())))
            self._builder.Connect(block.GetOutputPort(packed), demux.get_input_port())
            self._split[key] = demux
        return self._split[key].get_output_port(list(layout).index(name))


class FusedPortSource:
    """``out(block_key, port_name)`` of :class:`PortSource` for a :class:`FusedBlocks`:
    the port carrying that block's named output, a part of the fused system's ``front``
    or ``back`` output (through a Demultiplexer each, added to ``builder`` on first
    use) or one of its state outputs."""

    #: block key -> its output name -> (fused output, part name); None: a state output.
    PARTS = {
        "estimator": {name: ("front", name) for name in ESTIMATE_LAYOUT},
        "selector": {name: ("front", f"selection.{name}") for name in SELECTION_LAYOUT},
        "filter": {"f_out_W": ("front", "f_rcm_hat_W")},  # the selection's without one
        "supervisor": {name: ("back", name) for name in SUPERVISION_LAYOUT},
        "ik": {"x_rcm_W": ("front", "x_rcm_W"), "x_ins_W": ("front", "x_ins_W"),
               "robot_desired_state": None, "eta": None, "sigma_min": None, "held": None},
    }

    def __init__(self, builder: DiagramBuilder, core: FusedBlocks, blocks: dict):
        self._builder, self._core, self._blocks, self._split = builder, core, blocks, {}

    def __call__(self, key: str, name: str):
        if key not in self.PARTS:  # the law: a system of its own
            return self._blocks[key].GetOutputPort(name)
        part = self.PARTS[key][name]
        if part is None:
            return self._core.GetOutputPort(name)
        packed, part_name = part
        layout = FRONT_LAYOUT if packed == "front" else BACK_LAYOUT
        if packed not in self._split:
            demux = self._builder.AddNamedSystem(f"controller_{packed}_split", Demultiplexer(list(layout.values())))
            self._builder.Connect(self._core.GetOutputPort(packed), demux.get_input_port())
            self._split[packed] = demux
        return self._split[packed].get_output_port(list(layout).index(part_name))
