"""The LCM bus a process uses: which URLs it may open (the lockdown), a receive
path that keeps EVERY message, and what a message's source is.

**Why a receive path of our own.** pydrake's ``DrakeLcm`` subscriptions
(``Subscribe``, ``SubscribeMultichannel``, ``SubscribeAllChannels``) have a
queue capacity of one on ``udpm://``: LCM's receive thread drops a message for a
subscription that still holds an undelivered one, so a burst of N messages
between two ``HandleSubscriptions`` pumps delivers 1 (measured, drake 1.51.1).
On ``memq://`` the same calls deliver all N (the provider queues them until the
pump). So :class:`Bus` publishes through ``DrakeLcm`` and receives:

* on ``memq://``: through ``DrakeLcm.SubscribeAllChannels`` (every message);
* on ``udpm://``: from a UDP socket of its own joined to the group (LCM's UDP
  multicast protocol: small messages ``"LC02"``, fragmented ones ``"LC03"``), whose
  kernel buffer (``RECEIVE_BUFFER_BYTES``) queues every datagram until the pump.
  The ``DrakeLcm`` then has no subscription (it only sends).

Every pump delivers all messages received since the last one, in arrival order,
to every handler of their channel. ``received`` counts them per channel.

**Source.** On ``udpm://`` a message's ``source`` is the sender's UDP address
``"host:port"`` (one per LCM instance, i.e. per publishing process) and
``seqno`` LCM's per-sender sequence number; on ``memq://`` (one process) both
are None and a second publisher is told apart by its message stream (utime),
see :class:`StreamGuard`.

**Lockdown.** :func:`check_bus_url`: ``memq://`` and ``udpm://GROUP:PORT`` with
``ttl=0`` (LCM's default: multicast that never leaves this host) are allowed;
anything else (``ttl`` > 0, another provider) only with ``allow_network``, and
then with a one-line warning, since LCM has no authentication: any host that
reaches the bus can publish ``IIWA_COMMAND``.
"""
import ipaddress
import select
import socket
import struct
import sys
from collections import deque
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

from pydrake.lcm import DrakeLcm

from rcm_drake.core.checks import ScenarioError

__all__ = ["Bus", "as_bus", "check_bus_url", "parse_bus_url", "BusUrl", "StreamGuard",
           "ALLOWED_URLS", "RECEIVE_BUFFER_BYTES", "NETWORK_RISK"]

ALLOWED_URLS = "memq:// or udpm://GROUP:PORT with ttl=0 (multicast that stays on this host)"
NETWORK_RISK = ("LCM has no authentication: any host that reaches this bus can publish "
                "IIWA_COMMAND and move the robot")
#: The udpm socket's kernel receive buffer (asked for; Linux grants up to net.core.rmem_max).
RECEIVE_BUFFER_BYTES = 4 << 20
#: The most messages kept between two pumps (a pump that never comes must not grow memory).
MAX_QUEUED = 100_000

_SHORT, _FRAGMENT = 0x4C433032, 0x4C433033


@dataclass
class BusUrl:
    provider: str
    group: str | None = None
    port: int | None = None
    ttl: int = 0


def parse_bus_url(url: str) -> BusUrl:
    """The provider, multicast group, port and ttl of an LCM URL (ttl 0 when absent,
    as in LCM). One ScenarioError for a malformed udpm URL."""
    parts = urlsplit(url)
    if parts.scheme != "udpm":
        return BusUrl(parts.scheme)
    try:
        query = parse_qs(parts.query)
        ttl = int(query.get("ttl", ["0"])[-1])
        group, port = parts.hostname, parts.port or 7667
        ipaddress.IPv4Address(group)
    except (ValueError, TypeError):
        raise ScenarioError(f"--lcm {url!r}: not a udpm URL; allowed: {ALLOWED_URLS}") from None
    return BusUrl("udpm", group, port, ttl)


def check_bus_url(url: str, allow_network: bool = False, warn=None) -> BusUrl:
    """Refuse (ScenarioError, one line; the CLI exits 2) an LCM URL that can reach
    another host: not memq://, or udpm:// with ttl != 0 or a non-multicast group.
    With ``allow_network`` such a URL is accepted and ``warn(line)`` (default:
    stderr) is told the risk once."""
    u = parse_bus_url(url)
    if u.provider == "memq":
        return u
    if u.provider == "udpm":
        if not ipaddress.IPv4Address(u.group).is_multicast:
            problem = f"group {u.group} is not a multicast address"
        elif u.ttl != 0:
            problem = f"ttl={u.ttl} lets the messages leave this host"
        else:
            return u
    else:
        problem = f"provider {u.provider or '(none)'}:// is not a bus confined to this host"
    if not allow_network:
        raise ScenarioError(f"--lcm {url!r}: {problem} ({NETWORK_RISK}); allowed: {ALLOWED_URLS}, "
                            "or --allow-network on a network you trust")
    (warn or (lambda text: print(text, file=sys.stderr)))(
        f"rcm-drake: warning: --allow-network: {url}: {problem}; {NETWORK_RISK}")
    return u


def _udpm_socket(group: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    if hasattr(socket, "SO_REUSEPORT"):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
    sock.bind(("", port))
    membership = struct.pack("4s4s", socket.inet_aton(group), socket.inet_aton("0.0.0.0"))
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
    sock.setblocking(False)
    return sock


class Bus:
    """One LCM bus (see the module docstring). ``lcm``: the ``DrakeLcm`` to publish
    through (and to hand Drake's LcmPublisherSystem). ``subscribe(channel,
    handler)`` / ``subscribe_all(handler)``: ``handler(channel, data, source,
    seqno)`` for every message; :meth:`pump` delivers them. ``received``:
    messages per channel; ``overflow``: messages lost because nobody pumped for
    ``MAX_QUEUED`` messages (0 in any sound loop)."""

    def __init__(self, url_or_lcm="memq://", allow_network: bool = False, warn=None):
        if isinstance(url_or_lcm, str):
            self.url = url_or_lcm
            self.config = check_bus_url(self.url, allow_network, warn)
            self.lcm = DrakeLcm(self.url)
        else:
            self.lcm = url_or_lcm
            self.url = url_or_lcm.get_lcm_url()
            self.config = parse_bus_url(self.url)
        self._handlers = {}  # channel -> [handler]
        self._all = []
        self._queue = deque()
        self._fragments = {}  # (source, seqno) -> [channel, size, {offset: bytes}, n]
        self.received = {}
        self.overflow = 0
        if self.config.provider == "udpm":
            self._socket = _udpm_socket(self.config.group, self.config.port)
        else:
            self._socket = None
            self.lcm.SubscribeAllChannels(self._on_drake)

    def publish(self, channel: str, data: bytes) -> None:
        self.lcm.Publish(channel, bytes(data))

    def subscribe(self, channel: str, handler) -> None:
        self._handlers.setdefault(channel, []).append(handler)

    @property
    def subscribed_channels(self) -> set:
        """The channels with a handler (:meth:`subscribe`)."""
        return set(self._handlers)

    def subscribe_all(self, handler) -> None:
        self._all.append(handler)

    def _enqueue(self, channel, data, source, seqno):
        if len(self._queue) >= MAX_QUEUED:
            self.overflow += 1
            return
        self._queue.append((channel, data, source, seqno))

    def _on_drake(self, channel, data):
        self._enqueue(channel, bytes(data), None, None)

    def _read_socket(self):
        while True:
            try:
                packet, (host, port) = self._socket.recvfrom(65536)
            except BlockingIOError:
                return
            self._parse(packet, f"{host}:{port}")

    def _parse(self, packet: bytes, source: str):
        if len(packet) < 8:
            return
        magic, seqno = struct.unpack_from(">II", packet)
        if magic == _SHORT:
            end = packet.find(b"\0", 8)
            if end > 0:
                self._enqueue(packet[8:end].decode("utf-8", "replace"), packet[end + 1:], source, seqno)
        elif magic == _FRAGMENT and len(packet) >= 20:
            size, offset, number, count = struct.unpack_from(">IIHH", packet, 8)
            body = packet[20:]
            key = (source, seqno)
            if number == 0:
                end = body.find(b"\0")
                if end < 0:
                    return
                self._fragments[key] = [body[:end].decode("utf-8", "replace"), size, {}, count]
                body = body[end + 1:]
            entry = self._fragments.get(key)
            if entry is None:
                return
            entry[2][offset] = body
            if len(entry[2]) == entry[3]:
                del self._fragments[key]
                data = b"".join(entry[2][k] for k in sorted(entry[2]))
                if len(data) == entry[1]:
                    self._enqueue(entry[0], data, source, seqno)
            if len(self._fragments) > 64:  # incomplete messages of lost fragments
                self._fragments.pop(next(iter(self._fragments)))

    def pump(self, timeout_ms: int = 0) -> int:
        """Deliver every message received since the last pump (waiting up to
        ``timeout_ms`` for the first one); returns how many."""
        if self._socket is None:
            while self.lcm.HandleSubscriptions(0) > 0:
                pass
            if not self._queue and timeout_ms > 0:
                self.lcm.HandleSubscriptions(int(timeout_ms))
                while self.lcm.HandleSubscriptions(0) > 0:
                    pass
        else:
            self._read_socket()
            if not self._queue and timeout_ms > 0:
                if select.select([self._socket], [], [], timeout_ms * 1e-3)[0]:
                    self._read_socket()
        n = 0
        while self._queue:
            channel, data, source, seqno = self._queue.popleft()
            self.received[channel] = self.received.get(channel, 0) + 1
            for handler in self._handlers.get(channel, ()):
                handler(channel, data, source, seqno)
            for handler in self._all:
                handler(channel, data, source, seqno)
            n += 1
        return n

    def close(self):
        if self._socket is not None:
            self._socket.close()
            self._socket = None


_WRAPPED = {}  # id(DrakeLcm) -> (DrakeLcm, Bus): one Bus per DrakeLcm handed in


def as_bus(bus) -> Bus:
    """``bus`` if it is a :class:`Bus`, else the one Bus wrapping that ``DrakeLcm``
    (made on first use; the same one for every later call, so a driver and a
    controller handed one DrakeLcm share it)."""
    if isinstance(bus, Bus):
        return bus
    entry = _WRAPPED.get(id(bus))
    if entry is None or entry[0] is not bus:
        entry = _WRAPPED[id(bus)] = (bus, Bus(bus))
    return entry[1]


class StreamGuard:
    """Keeps one publisher's stream on a channel and rejects the others.

    A message is accepted when it is newer than the last accepted (``utime`` up)
    and from the same stream: on udpm the same ``source`` (the sender's UDP
    address); on every transport a ``utime`` within ``max_jump_us`` of the last
    accepted, and not the last accepted utime with other content (a second
    stream interleaved with the first). The first message locks the stream; it
    is unlocked when no message of it was accepted for ``relock_after`` calls of
    :meth:`tick` (e.g. a controller that restarted: its utime starts again).

    :meth:`check` returns None (accepted) or the reason: ``repeat`` (the last
    accepted message again: harmless), ``older`` (utime not newer: late, out of
    order or another stream), ``foreign`` (another source, a utime jump, or the
    same utime with other content). ``counts`` counts them."""

    def __init__(self, max_jump_us: int, relock_after: int):
        self.max_jump_us = int(max_jump_us)
        self.relock_after = int(relock_after)
        self.source = None
        self.utime = None
        self._data = None
        self._idle = 0
        self.counts = dict(accepted=0, repeat=0, older=0, foreign=0, relocks=0)

    @property
    def locked(self) -> bool:
        return self.utime is not None

    def check(self, utime: int, data: bytes, source=None):
        if self.utime is not None:
            if source != self.source:
                reason = "foreign"
            elif utime == self.utime:
                reason = "repeat" if data == self._data else "foreign"
            elif utime < self.utime:
                reason = "older"
            elif utime - self.utime > self.max_jump_us:
                reason = "foreign"
            else:
                reason = None
            if reason is not None:
                self.counts[reason] += 1
                return reason
        self.source, self.utime, self._data, self._idle = source, utime, data, 0
        self.counts["accepted"] += 1
        return None

    def tick(self) -> None:
        """One period passed: after ``relock_after`` without an accepted message the
        next message starts a new stream."""
        if self.utime is None:
            return
        self._idle += 1
        if self._idle >= self.relock_after:
            self.source = self.utime = self._data = None
            self.counts["relocks"] += 1
