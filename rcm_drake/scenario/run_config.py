"""A run's settings that belong to no block: Drake's ``SimulatorConfig`` (scenario key
``simulator``, applied by :func:`rcm_drake.outputs.run_folder.simulate` with Drake's
``ApplySimulatorConfig``) and what the run folder records (``output``).

Kept apart from run_folder.py so that the scenario schema can nest them without
importing the simulation machinery.
"""

from dataclasses import dataclass

from pydrake.systems.analysis import GetIntegrationSchemes, SimulatorConfig

from rcm_drake.core.checks import bad, boolean, in_range, nonneg, one_of, positive

__all__ = ["OutputConfig", "validate_output_config", "validate_simulator_config"]


@dataclass
class OutputConfig:
    """What the run folder records (scenario key ``output``): signals.npz sampled
    every log_period_s (s, in (0, 0.01]: at least 100 Hz); replay.html (replay) at
    replay_fps frames per second (> 0)."""

    log_period_s: float = 0.005
    replay: bool = True
    replay_fps: float = 25.0


def validate_output_config(config: OutputConfig, where: str = "output") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    in_range(f"{where}.log_period_s", config.log_period_s, 0.0, 0.01, "s (at least 100 Hz)",
             open_lo=True)
    boolean(f"{where}.replay", config.replay)
    positive(f"{where}.replay_fps", config.replay_fps)


def validate_simulator_config(config: SimulatorConfig, where: str = "simulator") -> None:
    """The fields of Drake's SimulatorConfig, checked when the scenario is loaded
    (Drake would throw only when the simulator is built). Its defaults are what
    ``Simulator(diagram)`` uses (target_realtime_rate 0: as fast as possible); the
    diagram has no continuous state, so the integrator settings do not change a run."""
    one_of(f"{where}.integration_scheme", config.integration_scheme,
           tuple(GetIntegrationSchemes()))
    positive(f"{where}.max_step_size", config.max_step_size)
    positive(f"{where}.accuracy", config.accuracy)
    boolean(f"{where}.use_error_control", config.use_error_control)
    if config.start_time != 0.0:
        bad(f"{where}.start_time", config.start_time,
            "0 (the scenario's time functions start at t = 0)")
    nonneg(f"{where}.target_realtime_rate", config.target_realtime_rate)
    boolean(f"{where}.publish_every_time_step", config.publish_every_time_step)
