"""LCM's UDP multicast wire on this host, read and written without loss: what the
soak's processes (:mod:`rcm_drake.hardware.soak`) talk through.

pydrake's ``DrakeLcm("udpm://...")`` keeps one message per subscription between two
``HandleSubscriptions`` calls (a burst of 10 delivers 1, measured; issue 21), so a
process that is busy computing when two messages arrive loses one. Here each process
reads the wire with a plain UDP socket (the kernel queues every datagram) and hands
the messages to its side's in-process ``DrakeLcm("memq://")`` one at a time
(:class:`Bridge`: publish, then pump; memq queues everything), and sends what its
side published on that memq bus to the wire.

The packets are LCM's short-message format (the ``lcm-spy`` / ``DrakeLcm`` peers of
the same URL read them): big-endian magic ``LC02``, a sequence number, the channel
(NUL-terminated), the data. The sequence number counts per channel and sender, so a
receiver sees a lost datagram as a gap (:attr:`UdpmSocket.gaps`). Fragmented
messages (``LC03``, over 64 kB) are not used by the soak's messages and are counted
as ``unsupported``.

Only a loopback-confined URL is accepted: ``udpm://GROUP:PORT?ttl=0`` with a
multicast GROUP (ttl 0: the datagrams never leave this host).
"""
import socket
import struct
import time
from pathlib import Path
from urllib.parse import parse_qs, urlparse

from rcm_drake.core.checks import ScenarioError
from rcm_drake.lcm.log import SYNC_WORD

__all__ = ["DEFAULT_GROUP", "loopback_url", "parse_udpm_url", "free_port", "UdpmSocket", "Bridge",
           "RotatingLogWriter"]

DEFAULT_GROUP = "239.255.76.67"
_MAGIC_SHORT = 0x4C433032  # "LC02"
_MAGIC_LONG = 0x4C433033  # "LC03" (fragments)
_HEAD = struct.Struct(">II")
_EVENT = struct.Struct(">IqqII")  # the LCM event log's event header (rcm_drake.lcm.log)


def loopback_url(port: int, group: str = DEFAULT_GROUP) -> str:
    return f"udpm://{group}:{int(port)}?ttl=0"


def parse_udpm_url(url: str):
    """``(group, port)`` of ``udpm://GROUP:PORT?ttl=0``; one ScenarioError otherwise."""
    u = urlparse(url)
    ttl = parse_qs(u.query).get("ttl", ["0"])[0]
    ok = u.scheme == "udpm" and u.hostname and u.port and ttl == "0"
    if ok:
        try:
            ok = socket.inet_aton(u.hostname)[0] & 0xF0 == 0xE0  # 224.0.0.0/4
        except OSError:
            ok = False
    if not ok:
        raise ScenarioError(f"--lcm {url!r}: allowed: udpm://GROUP:PORT?ttl=0 with a multicast GROUP "
                            "(ttl 0 keeps the datagrams on this host)")
    return u.hostname, u.port


def free_port() -> int:
    """A UDP port no socket on this host is bound to now (the kernel's pick)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return s.getsockname()[1]


class UdpmSocket:
    """Send and receive LCM short messages on a multicast group (ttl 0). ``channels``:
    the channels to keep (None: all). Counters: ``received`` {channel: n}, ``sent``
    {channel: n}, ``gaps`` {channel: datagrams missing from a sender's sequence},
    ``unsupported`` (fragments, foreign packets)."""

    def __init__(self, url: str, channels=None, rcvbuf: int = 4 << 20):
        group, port = parse_udpm_url(url)
        self.url, self.group, self.port = url, group, port
        self.channels = None if channels is None else set(channels)
        rx = self._rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        rx.bind(("", port))
        rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                      socket.inet_aton(group) + socket.inet_aton("0.0.0.0"))
        tx = self._tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        tx.bind(("", 0))
        self._own = tx.getsockname()[1]
        self._seq_out = {}
        self._seq_in = {}  # (sender, channel) -> last sequence number
        self.sent, self.received, self.gaps = {}, {}, {}
        self.unsupported = 0

    def fileno(self) -> int:
        return self._rx.fileno()

    def send(self, channel: str, data: bytes) -> None:
        seq = self._seq_out.get(channel, 0)
        self._seq_out[channel] = (seq + 1) & 0xFFFFFFFF
        self._tx.sendto(_HEAD.pack(_MAGIC_SHORT, seq) + channel.encode() + b"\0" + bytes(data),
                        (self.group, self.port))
        self.sent[channel] = self.sent.get(channel, 0) + 1

    def recv(self, timeout_s: float = 0.0) -> list:
        """The messages waiting (after up to ``timeout_s`` for the first): a list of
        ``(channel, data, wall_time_s)``, own messages and unwanted channels left out."""
        out = []
        self._rx.settimeout(timeout_s if timeout_s > 0 else 0.0)
        while True:
            try:
                packet, addr = self._rx.recvfrom(65536)
            except (BlockingIOError, socket.timeout):
                return out
            self._rx.settimeout(0.0)
            if addr[1] == self._own:
                continue
            if len(packet) < _HEAD.size:
                self.unsupported += 1
                continue
            magic, seq = _HEAD.unpack_from(packet)
            end = packet.find(b"\0", _HEAD.size)
            if magic != _MAGIC_SHORT or end < 0:
                self.unsupported += 1
                continue
            channel = packet[_HEAD.size:end].decode("utf-8", errors="replace")
            if self.channels is not None and channel not in self.channels:
                continue
            key = (addr, channel)
            last = self._seq_in.get(key)
            if last is not None and seq > last + 1:
                self.gaps[channel] = self.gaps.get(channel, 0) + seq - last - 1
            self._seq_in[key] = seq
            self.received[channel] = self.received.get(channel, 0) + 1
            out.append((channel, packet[end + 1:], time.time()))

    def close(self) -> None:
        self._rx.close()
        self._tx.close()


class Bridge:
    """One process's in-process LCM bus (``lcm``, a ``DrakeLcm("memq://")``) joined
    to the wire: :meth:`flush` sends what its side published on ``outgoing``
    channels; :meth:`deliver` hands wire messages on ``incoming`` channels to the bus
    one at a time (publish, then pump: no subscription sees two at once)."""

    def __init__(self, lcm, wire: UdpmSocket, outgoing, incoming):
        self.lcm, self.wire = lcm, wire
        self.incoming = set(incoming)
        self._out = []
        self.last = {}  # channel -> the last message sent
        for channel in outgoing:
            lcm.Subscribe(channel, lambda data, ch=channel: self._out.append((ch, bytes(data))))

    def pump(self) -> None:
        while self.lcm.HandleSubscriptions(0) > 0:
            pass

    def flush(self) -> int:
        self.pump()
        out, self._out = self._out, []
        for channel, data in out:
            self.wire.send(channel, data)
            self.last[channel] = data
        return len(out)

    def deliver(self, messages) -> list:
        """Publish the incoming messages on the bus (pumping after each); returns
        the others (e.g. the soak's own sync channels)."""
        rest = []
        for item in messages:
            if item[0] in self.incoming:
                self.lcm.Publish(item[0], item[1])
                self.pump()
            else:
                rest.append(item)
        return rest


class RotatingLogWriter:
    """An LCM event log (the format of ``lcm-logger``, read by
    :func:`rcm_drake.lcm.log.read_log`) written in pieces ``PREFIX.000.lcmlog``,
    ``PREFIX.001.lcmlog``, ...: a new piece when one reaches ``piece_bytes``; at most
    ``keep_pieces`` on disk (the first, which holds the session's start, and the
    newest; the ones between are deleted and counted in ``pieces_deleted``). Flushed
    every ``flush_every`` events, so a process killed mid-run leaves a readable log
    (a truncated last event ends the reading)."""

    def __init__(self, folder, prefix: str = "session", piece_bytes: int = 64 << 20,
                 keep_pieces: int = 16, flush_every: int = 256):
        if keep_pieces < 2:
            raise ValueError("keep_pieces must be >= 2 (the first piece and the current one)")
        self.folder, self.prefix = Path(folder), prefix
        self.piece_bytes, self.keep_pieces, self.flush_every = int(piece_bytes), int(keep_pieces), flush_every
        self.folder.mkdir(parents=True, exist_ok=True)
        for old in self.folder.glob(f"{prefix}.*.lcmlog"):
            old.unlink()
        self.pieces = []  # paths on disk, in order
        self.pieces_deleted = 0
        self.events = 0
        self.bytes_written = 0  # all pieces ever written
        self._file = None
        self._size = 0
        self._open(0)

    def _open(self, index: int) -> None:
        if self._file is not None:
            self._file.close()
        path = self.folder / f"{self.prefix}.{index:03d}.lcmlog"
        self._file = path.open("wb")
        self._index, self._size = index, 0
        self.pieces.append(path)
        while len(self.pieces) > self.keep_pieces:
            victim = self.pieces.pop(1)
            victim.unlink(missing_ok=True)
            self.pieces_deleted += 1

    def write(self, channel: str, data: bytes, timestamp_us: int) -> None:
        ch = channel.encode()
        record = _EVENT.pack(SYNC_WORD, self.events, int(timestamp_us), len(ch), len(data)) + ch + bytes(data)
        if self._size and self._size + len(record) > self.piece_bytes:
            self._open(self._index + 1)
        self._file.write(record)
        self._size += len(record)
        self.bytes_written += len(record)
        self.events += 1
        if self.events % self.flush_every == 0:
            self._file.flush()

    def bytes_on_disk(self) -> int:
        return sum(p.stat().st_size for p in self.pieces if p.exists())

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
