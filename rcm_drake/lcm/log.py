"""Standard LCM log files (the format of ``lcm-logger``): written through
Drake's own LCM with the log-file provider (``DrakeLcm("file://PATH?mode=w")``;
pydrake 1.51 has no DrakeLcmLog binding), read back by :func:`read_log`.

File format (LCM's event log, big-endian): per event the sync word 0xEDA1DA01,
the event number (int64), the timestamp in microseconds (int64: the logger's
wall clock when it received the message), the channel's length (int32), the
data's length (int32), the channel, the data (the encoded message)."""
import struct
from dataclasses import dataclass
from pathlib import Path

from pydrake.lcm import DrakeLcm

from rcm_drake.lcm.bus import as_bus

__all__ = ["LcmLogWriter", "LogEvent", "read_log", "SYNC_WORD"]

SYNC_WORD = 0xEDA1DA01
_HEADER = struct.Struct(">IqqII")


@dataclass
class LogEvent:
    number: int
    timestamp_us: int
    channel: str
    data: bytes


class LcmLogWriter:
    """Writes every message on ``bus`` (a :class:`rcm_drake.lcm.bus.Bus`, or a
    DrakeLcm it wraps; all channels, every message: the Bus keeps them all) to the
    log file ``path`` as ``bus`` delivers it (when it is pumped). ``count``:
    messages written, ``per_channel``: per channel. :meth:`close` pumps the bus
    once more, then flushes and closes the file (also done when the writer is
    garbage-collected)."""

    def __init__(self, bus, path):
        self.bus = as_bus(bus)
        self.path = Path(path).resolve()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            self.path.unlink()
        self._log = DrakeLcm(f"file://{self.path}?mode=w")
        self.count = 0
        self.per_channel = {}
        self.bus.subscribe_all(self._on_message)

    def _on_message(self, channel, data, source=None, seqno=None):
        if self._log is not None:
            self._log.Publish(channel, bytes(data))
            self.count += 1
            self.per_channel[channel] = self.per_channel.get(channel, 0) + 1

    def close(self):
        if self._log is not None:
            self.bus.pump()
        self._log = None  # DrakeLcm's destructor closes the file


def read_log(path):
    """The events of an LCM log file, in order (a generator of LogEvent).
    Raises ValueError on a corrupt file (naming the byte offset); a truncated
    last event (a logger killed mid-write) ends the iteration."""
    path = Path(path)
    with path.open("rb") as f:
        offset = 0
        while True:
            head = f.read(_HEADER.size)
            if len(head) < _HEADER.size:
                return
            sync, number, stamp, n_channel, n_data = _HEADER.unpack(head)
            if sync != SYNC_WORD:
                raise ValueError(f"{path}: not an LCM log (no sync word at byte {offset})")
            channel = f.read(n_channel)
            data = f.read(n_data)
            if len(channel) < n_channel or len(data) < n_data:
                return
            offset += _HEADER.size + n_channel + n_data
            yield LogEvent(number, stamp, channel.decode("utf-8", errors="replace"), data)
