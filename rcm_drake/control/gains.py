"""The controller's gains (scenario key ``gains``), shared by the IK and the RCM laws.

``K_ins`` and ``null_space_gain`` are the IK's (eq. new_command and the null-space
descent, :class:`rcm_drake.control.ik.AugmentedJacobianIK`); ``K_adm`` the admittance
law's (eq. RCM_velocity2, ``controller: adaptive``); ``K_rcm`` the fixed-RCM
baseline's (``controller: fixed_rcm``). The paper's values are the defaults.
"""

from dataclasses import dataclass, field

from rcm_drake.core.checks import nonneg, positive, vec

__all__ = ["GainsConfig", "validate_gains_config", "validate_ik_gains"]


@dataclass
class GainsConfig:
    """K_ins (3, 1/s, >= 0): the tip's position gains, world axes. K_adm (m/(N s),
    > 0): the admittance. null_space_gain (1/s, >= 0): pulls eta to eta0. K_rcm (1/s,
    > 0): the fixed-RCM baseline's gain."""

    K_ins: list[float] = field(default_factory=lambda: [20.0, 20.0, 20.0])
    K_adm: float = 0.1
    null_space_gain: float = 5.0
    K_rcm: float = 20.0


def validate_ik_gains(config: GainsConfig, where: str = "gains") -> None:
    """The IK's gains (K_ins, null_space_gain): what the IK checks when it is built."""
    vec(f"{where}.K_ins", config.K_ins, 3, lo=0.0)
    nonneg(f"{where}.null_space_gain", config.null_space_gain)


def validate_gains_config(config: GainsConfig, where: str = "gains") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    validate_ik_gains(config, where)
    positive(f"{where}.K_adm", config.K_adm)
    positive(f"{where}.K_rcm", config.K_rcm)
