"""The ``lcm`` section of a scenario: channel names, the simulated driver's
behaviour and the message-level faults of each channel (see docs/lcm.md)."""
import math
from dataclasses import dataclass, field

from rcm_drake.core.checks import bad, in_range, integer, nonneg, positive, whole_multiple
from rcm_drake.lcm.links import LinkFaults, validate_link_faults

__all__ = ["ChannelsConfig", "DriverConfig", "FaultsConfig", "LcmConfig", "StreamConfig", "validate_lcm_config",
           "IIWA_STATUS_PERIOD_S"]

#: pydrake.manipulation.kIiwaLcmStatusPeriod, the FRI send period in position mode.
IIWA_STATUS_PERIOD_S = 0.005


@dataclass
class ChannelsConfig:
    """LCM channels. ``status``/``command``: Drake's iiwa driver (lcmt_iiwa_status
    / lcmt_iiwa_command); ``ft``: drake.lcmt_force_torque; ``truth``: the
    simulated driver's ground truth (lcmt_drake_signal; absent on hardware);
    ``telemetry``: the controller's own signals (lcmt_drake_signal)."""

    status: str = "IIWA_STATUS"
    command: str = "IIWA_COMMAND"
    ft: str = "FT_SENSOR"
    truth: str = "RCM_SIM_TRUTH"
    telemetry: str = "RCM_CONTROL"


@dataclass
class DriverConfig:
    """The simulated driver's behaviour (drake-iiwa-driver's, see docs/lcm.md).

    ``status_period_s``: status period (5 ms, FRI position mode).
    ``invalid_utime_samples``: the first statuses carry utime = -1 (200 in the
    real driver, its clock synchronisation); the simulated driver sends them
    before t = 0 with the plant at rest.
    ``command_guard_s``: a command received within this time of the first
    status aborts the driver (0.25 s).
    ``joint_limit_margin_deg``: commands are clamped to the joint limits minus
    this (1 degree)."""

    status_period_s: float = IIWA_STATUS_PERIOD_S
    invalid_utime_samples: int = 200
    command_guard_s: float = 0.25
    joint_limit_margin_deg: float = 1.0


@dataclass
class FaultsConfig:
    """Message-level faults per channel (sender side): status and F/T from the
    driver, command from the controller."""

    status: LinkFaults = field(default_factory=LinkFaults)
    command: LinkFaults = field(default_factory=LinkFaults)
    ft: LinkFaults = field(default_factory=LinkFaults)


@dataclass
class StreamConfig:
    """Which publisher a receiver listens to (rcm_drake.lcm.bus.StreamGuard): the
    first stream on a channel is kept; on udpm another source (sender address) is
    ignored, and on any bus a message whose utime is more than ``max_jump_s``
    ahead of the last one kept, or the last utime with other content. The driver
    takes a new command stream after ``relock_s`` without a command of the kept
    one (a restarted controller; it holds the last command meanwhile)."""

    max_jump_s: float = 1.0
    relock_s: float = 0.5


@dataclass
class LcmConfig:
    """``start_tolerance_rad``: the controller refuses to start when the first
    measured position is further than this from the scenario's start pose (its IK
    starts there). ``max_free_run_periods``: when no status arrives in a period,
    the controller steps anyway with its last data (the estimate repeats, the
    command stream does not stall), at most this many periods in a row; then it
    holds (0: always hold). ``predicted_settle_samples``: after a sample whose
    commanded position in force was predicted (its status lost), the estimator's
    inputs stay held this many more samples, in case the servo model ran on a
    wrong command (one lost with the status); 1 by default: with 5 % drops on
    every channel and one period of latency, 10 fault seeds, the steady peak was
    lower than with 3 in 8 of them (mean 0.66 against 0.80 mm, worst 0.79
    against 1.17 mm; docs/lcm.md, "What compounds"). ``command_copies``: each
    command is published this many times per period (the driver applies the first
    copy that arrives and counts the rest as repeats): against losses that are
    independent per datagram (a lossy wire, a switch) 2 copies make a lost command,
    which costs a period of motion in position mode, rare (5 % -> 0.25 %); they do not
    help against a receiver whose socket buffer is full (both copies go). 1 (one
    command per period, as drake-iiwa-driver expects) by default."""

    channels: ChannelsConfig = field(default_factory=ChannelsConfig)
    driver: DriverConfig = field(default_factory=DriverConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)
    stream: StreamConfig = field(default_factory=StreamConfig)
    start_tolerance_rad: float = 0.01
    max_free_run_periods: int = 2
    predicted_settle_samples: int = 1
    command_copies: int = 1


def validate_lcm_config(c: LcmConfig, where: str = "lcm") -> None:
    for name in ("status", "command", "ft", "truth", "telemetry"):
        v = getattr(c.channels, name)
        if not (isinstance(v, str) and v and v.isprintable() and " " not in v):
            bad(f"{where}.channels.{name}", v, "a non-empty channel name without spaces")
    names = [getattr(c.channels, n) for n in ("status", "command", "ft", "truth", "telemetry")]
    if len(set(names)) != len(names):
        bad(f"{where}.channels", names, "five different channel names")
    d = c.driver
    T = d.status_period_s
    in_range(f"{where}.driver.status_period_s", T, 0.001, 0.1, "s")
    whole_multiple(f"{where}.driver.status_period_s", T, 0.001, "a millisecond")
    n = d.invalid_utime_samples
    integer(f"{where}.driver.invalid_utime_samples", n)
    nonneg(f"{where}.driver.command_guard_s", d.command_guard_s)
    if n * T < d.command_guard_s - 1e-12:
        bad(f"{where}.driver.invalid_utime_samples", n,
            f"at least command_guard_s / status_period_s = {math.ceil(d.command_guard_s / T - 1e-9)} "
            "(a controller that waits for a valid utime then never trips the guard)")
    m = d.joint_limit_margin_deg
    if not (isinstance(m, (int, float)) and not isinstance(m, bool) and math.isfinite(m) and 0 <= m <= 10):
        bad(f"{where}.driver.joint_limit_margin_deg", m, "a number in [0, 10] degrees")
    for name in ("status", "command", "ft"):
        validate_link_faults(getattr(c.faults, name), f"{where}.faults.{name}")
    in_range(f"{where}.stream.max_jump_s", c.stream.max_jump_s, 0.01, 3600.0, "s")
    in_range(f"{where}.stream.relock_s", c.stream.relock_s, 0.01, 3600.0, "s")
    positive(f"{where}.start_tolerance_rad", c.start_tolerance_rad)
    integer(f"{where}.max_free_run_periods", c.max_free_run_periods, 0, 10)
    integer(f"{where}.predicted_settle_samples", c.predicted_settle_samples, 0, 10)
    integer(f"{where}.command_copies", c.command_copies, 1, 4)
