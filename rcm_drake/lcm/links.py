"""Message-level faults of an LCM link: latency, drops, jitter, and injected
bad messages (stale repeats, non-finite fields, a wrong ``num_joints``,
out-of-order time stamps).

A sender with faults publishes into a private ``DrakeLcm("memq://")`` (its
outbox); :class:`FaultyLink` relays every message from the outbox to the bus,
one tick per status period, applying its channel's :class:`LinkFaults`. A sender
without faults publishes on the bus directly.

Timing, per message on a channel: with probability ``drop_rate`` it is lost;
else it is delivered ``latency_periods + U(0, jitter_periods)`` ticks after the
tick it was sent in (rounded up to whole ticks; with jitter >= 1 consecutive
messages can swap). The injected faults apply to the messages SENT inside a
window ``[start_s, start_s + duration_s)`` of the sender's clock:

* ``stale``: the last message sent before the window is sent again instead
  (same bytes, so the same utime / timestamp);
* ``nonfinite``: the message's first data field is NaN (a status's first
  measured position, a command's first position, an F/T message's fx);
* ``wrong_num_joints``: a status or command with 6 joints instead of 7;
* ``out_of_order``: after each message the one sent two before it is sent
  again (its time stamp goes back past the last one delivered).
"""
import math
from dataclasses import dataclass, field

import numpy as np
from drake import lcmt_force_torque, lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcm

from rcm_drake.core.checks import bad, in_range, integer, nonneg

__all__ = ["faulty_publisher", "FaultWindow", "LinkFaults", "validate_link_faults", "FaultyLink", "MESSAGE_FAULTS"]

MESSAGE_FAULTS = ("stale", "nonfinite", "wrong_num_joints", "out_of_order")


@dataclass
class FaultWindow:
    start_s: float = 0.0
    duration_s: float = 0.0


@dataclass
class LinkFaults:
    """Faults of one channel (see the module docstring). ``seed`` seeds the
    drop and jitter draws."""

    latency_periods: int = 0
    drop_rate: float = 0.0
    jitter_periods: float = 0.0
    seed: int = 0
    stale: list[FaultWindow] = field(default_factory=list)
    nonfinite: list[FaultWindow] = field(default_factory=list)
    wrong_num_joints: list[FaultWindow] = field(default_factory=list)
    out_of_order: list[FaultWindow] = field(default_factory=list)

    def any(self) -> bool:
        return bool(self.latency_periods or self.drop_rate or self.jitter_periods
                    or any(getattr(self, k) for k in MESSAGE_FAULTS))


def validate_link_faults(f: LinkFaults, where: str) -> None:
    integer(f"{where}.latency_periods", f.latency_periods, 0, 200)
    in_range(f"{where}.drop_rate", f.drop_rate, 0.0, 1.0)
    if f.drop_rate >= 1.0:
        bad(f"{where}.drop_rate", f.drop_rate, "a number in [0, 1)")
    in_range(f"{where}.jitter_periods", f.jitter_periods, 0.0, 200.0)
    integer(f"{where}.seed", f.seed)
    for kind in MESSAGE_FAULTS:
        for i, w in enumerate(getattr(f, kind)):
            nonneg(f"{where}.{kind}[{i}].start_s", w.start_s)
            if not (isinstance(w.duration_s, (int, float)) and math.isfinite(w.duration_s) and w.duration_s > 0):
                bad(f"{where}.{kind}[{i}].duration_s", w.duration_s, "a finite number > 0 s")


def _in(windows, t) -> bool:
    return any(w.start_s <= t < w.start_s + w.duration_s for w in windows)


def _corrupt_nonfinite(msg):
    if isinstance(msg, lcmt_iiwa_status):
        msg.joint_position_measured = [math.nan] + list(msg.joint_position_measured[1:])
    elif isinstance(msg, lcmt_iiwa_command):
        msg.joint_position = [math.nan] + list(msg.joint_position[1:])
    else:
        msg.fx = math.nan
    return msg


def _corrupt_num_joints(msg):
    n = msg.num_joints - 1
    if isinstance(msg, lcmt_iiwa_status):
        msg.num_joints = n
        for name in ("joint_position_measured", "joint_position_commanded", "joint_position_ipo",
                     "joint_velocity_estimated", "joint_torque_measured", "joint_torque_commanded",
                     "joint_torque_external"):
            setattr(msg, name, list(getattr(msg, name))[:n])
    else:
        msg.num_joints = n
        msg.joint_position = list(msg.joint_position)[:n]
    return msg


class FaultyLink:
    """Relays messages from ``source`` (the sender's outbox) to ``dest`` (the
    bus) with per-channel faults. ``channels``: channel -> (LinkFaults, LCM
    type); channels not listed pass unchanged with no delay. Call
    :meth:`tick` once per status period after the sender published: it takes
    the outbox's new messages and publishes the ones due. ``stats`` counts per
    channel: sent, delivered, dropped, and each injected fault."""

    def __init__(self, source, dest, channels: dict):
        self.source, self.dest = source, dest
        self.channels = channels
        self._rng = {ch: np.random.default_rng([f.seed, i]) for i, (ch, (f, _)) in enumerate(channels.items())}
        self._queue = []  # (release tick, sequence, channel, bytes)
        self._seq = 0
        self._tick = 0
        self._now = 0.0
        self._last = {}  # channel -> bytes of the last message sent outside a stale window
        self._older = {}  # channel -> the one before it
        self.stats = {ch: dict(sent=0, delivered=0, dropped=0, **{k: 0 for k in MESSAGE_FAULTS})
                      for ch in channels}
        source.SubscribeAllChannels(self._on_message)

    def _put(self, channel, data, delay_ticks):
        self._queue.append((self._tick + delay_ticks, self._seq, channel, bytes(data)))
        self._seq += 1

    def _on_message(self, channel, data):
        data = bytes(data)
        if channel not in self.channels:
            self._put(channel, data, 0)
            return
        faults, lcm_type = self.channels[channel]
        stats = self.stats[channel]
        stats["sent"] += 1
        t = self._now
        previous = self._last.get(channel)
        out = [data]
        if _in(faults.stale, t) and previous is not None:
            out = [previous]
            stats["stale"] += 1
        else:
            older = self._older.get(channel)
            self._older[channel] = previous
            self._last[channel] = data
            if _in(faults.nonfinite, t):
                out = [_corrupt_nonfinite(lcm_type.decode(data)).encode()]
                stats["nonfinite"] += 1
            elif _in(faults.wrong_num_joints, t) and lcm_type is not lcmt_force_torque:
                out = [_corrupt_num_joints(lcm_type.decode(data)).encode()]
                stats["wrong_num_joints"] += 1
            if _in(faults.out_of_order, t) and older is not None:
                out.append(older)
                stats["out_of_order"] += 1
        rng = self._rng[channel]
        for item in out:
            if faults.drop_rate and rng.random() < faults.drop_rate:
                stats["dropped"] += 1
                continue
            delay = faults.latency_periods + (rng.uniform(0.0, faults.jitter_periods) if faults.jitter_periods else 0.0)
            self._put(channel, item, int(math.ceil(delay - 1e-12)))

    def pending(self) -> int:
        """Messages taken from the outbox and not yet published (delayed)."""
        return len(self._queue)

    def tick(self, now: float, pump=None) -> int:
        """Take the outbox's messages (sent at the sender's time ``now``), publish
        the ones due at this tick on ``dest`` in order, then ``pump()`` (e.g. the
        bus's HandleSubscriptions) if given. Returns the number published."""
        self._now = now
        self.source.HandleSubscriptions(0)
        due = sorted(item for item in self._queue if item[0] <= self._tick)
        self._queue = [item for item in self._queue if item[0] > self._tick]
        for _, _, channel, data in due:
            self.dest.Publish(channel, data)
            if channel in self.stats:
                self.stats[channel]["delivered"] += 1
        self._tick += 1
        if due and pump is not None:
            pump()
        return len(due)


def faulty_publisher(bus, channels: dict):
    """Where a sender publishes so that ``channels``' faults (channel -> (LinkFaults,
    LCM type)) apply on the way to ``bus``: ``(publish_to, link)``, a memq:// outbox and
    the :class:`FaultyLink` that relays it when any channel has a fault (call
    ``link.tick`` once per period), else ``(bus, None)``."""
    if not any(f.any() for f, _ in channels.values()):
        return bus, None
    outbox = DrakeLcm("memq://")
    return outbox, FaultyLink(outbox, bus, channels)
