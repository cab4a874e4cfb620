"""The interface every RCM law implements (see docs/conventions.md, "RCM laws").

A law is a LeafSystem (or a Diagram wrapping one, e.g. with its observer) that
declares the named inputs of :data:`LAW_INPUTS` (all of them, with these sizes,
through :func:`declare_law_inputs`) and one output ``v_rcm_cmd_W`` (3, m/s, world):
the velocity it asks of the RCM point x_rcm. The controller connects every input by
name; a law evaluates only the ones it needs. The safety supervisor's caps and the IK
act on its output. Non-finite inputs must give a finite (e.g. zero) output.

A law is made by a factory ``(scenario, station) -> System`` named by the scenario's
``controller`` (a registry name, or ``MODULE:FACTORY`` for a law of one's own,
:mod:`.registry`). What else a law says about itself, it says on its system:

- ``logged_outputs`` (optional): its output ports besides ``v_rcm_cmd_W`` that the
  controller exports and the closed loop logs under their own names (default: all
  of them), e.g. an observer's estimates;
- ``tracker_config`` (optional, a TrackerConfig or None): the law reads a trocar
  tracker with these settings (inputs ``x_trocar_measured_W``,
  ``v_trocar_measured_W``); the closed loop then adds one; ``tracker_setting``:
  ``(field, allowed)`` naming the setting that asks for it, for error messages;
- ``case2_noise_matched`` (optional, default True): whether the force low-pass before
  the law lowers its cutoff in case 2 (``filter.case2_noise_matched``,
  rcm_drake.control.force_filter); a law whose own estimator weighs the force's noise
  says False, and keeps one cutoff in both cases.

Its settings come from the scenario key ``law_settings`` (a mapping), loaded into the
law's own dataclass with :func:`load_law_settings`; a factory decorated with
:func:`declare_settings` has them checked when the scenario is loaded.
"""

from __future__ import annotations

from dataclasses import dataclass

from rcm_drake.core.typed import load_typed

__all__ = ["LAW_INPUTS", "LAW_OUTPUT", "LAW_SETTINGS", "declare_law_inputs", "declare_settings",
           "load_law_settings", "logged_outputs", "NoSettings", "ZERO3"]

#: name -> (size, meaning). World frame, SI units.
LAW_INPUTS = {
    "f_rcm_hat_W": (3, "RCM force estimate the law acts on: selected case, then filtered (N); "
                       "force BY the body ON the shaft"),
    "d_ins_W": (3, "shaft vector x_ins - x_ee (m); n = d/|d|"),
    "x_rcm_W": (3, "the controller's RCM point x_ee + eta d (m), from the IK's command"),
    "eta": (1, "the IK's eta (RCM interpolation value, 0..1)"),
    "case": (1, "selected estimator case, 1 or 2"),
    "gamma_hat": (1, "gamma_hat, the estimated RCM position along the shaft (0..1)"),
    "x_ee_W": (3, "shaft's proximal end x_ee from the MEASURED robot state (m); with eta and "
                  "d_ins_W the measured RCM point (an observer's kinematics)"),
    "estimate_held": (1, "1 when the force estimator holds its last finite estimate (bad input)"),
    "lateral_force": (1, "the raw lateral force |d x f_b| / |d| (N) behind gamma_hat: gamma_hat "
                         "is informative only above estimator.min_lateral_force_N"),
    "x_trocar_measured_W": (3, "trocar position from an external tracker (m); connected only "
                               "when the scenario has one, never read otherwise"),
    "v_trocar_measured_W": (3, "trocar velocity from an external tracker (m/s); as above"),
}
LAW_OUTPUT = "v_rcm_cmd_W"
ZERO3 = [0.0, 0.0, 0.0]


def declare_law_inputs(system) -> dict:
    """Declare the :data:`LAW_INPUTS` on ``system``; returns name -> InputPort."""
    return {name: system.DeclareVectorInputPort(name, size)
            for name, (size, _) in LAW_INPUTS.items()}


#: The scenario key of a law's own settings.
LAW_SETTINGS = "law_settings"


@dataclass
class NoSettings:
    """The settings of a law that has none of its own (its gains are ``gains:``)."""


def declare_settings(schema, validate=None):
    """Decorator of a law factory: its settings are a ``schema`` dataclass loaded from
    the scenario's ``law_settings`` (:func:`load_law_settings`), checked when the
    scenario is loaded, with ``validate(settings, where, scenario)`` if given (one
    ScenarioError naming ``where.field``)."""
    def mark(factory):
        factory.settings_schema = schema
        factory.validate_settings = validate
        return factory
    return mark


def load_law_settings(schema, scenario, where: str = LAW_SETTINGS):
    """The scenario's ``law_settings`` (a mapping; missing keys keep the defaults)
    as a new ``schema`` object; an unknown key or a wrong type raises one
    ScenarioError naming ``law_settings.<field>``."""
    return load_typed(schema, getattr(scenario, LAW_SETTINGS, None) or {}, where)


def logged_outputs(law) -> tuple:
    """The law's output ports the controller exports for logging: its
    ``logged_outputs`` if it declares them, else every output but ``v_rcm_cmd_W``."""
    declared = getattr(law, "logged_outputs", None)
    if declared is not None:
        return tuple(declared)
    return tuple(law.get_output_port(i).get_name() for i in range(law.num_output_ports())
                 if law.get_output_port(i).get_name() != LAW_OUTPUT)
