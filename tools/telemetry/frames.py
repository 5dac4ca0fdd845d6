"""The wire format between the tap's front end and its back end: each bus frame packed into a
fixed-size record (`pack`, `_REC`), or a batch of the run's candump log as its text
(`parse_candump`), each operator-link packet framed by an `_MREC` header among them, and `_Rx`,
the light frame the decoder reads back (`unpack_all`, `parse_candump`). It is a module of its own
because both ends use it: the front end (`finhil.tools.telemetry.tap`) packs in the bus loop,
about 1 µs a frame, or passes on the log's text, and the back end
(`finhil.tools.telemetry.worker`, in the worker process or in the caller's) reads them back.
"""

from __future__ import annotations

import io
import re
import struct
from collections.abc import Iterable

import can

# one frame as the tap's front end packs it: bus timestamp, wall time, id, flags, dlc, data
# length, 8 data bytes
_REC = struct.Struct("<ddIBBB8s")
_F_EXT, _F_RTR, _F_ERR, _F_RX, _F_FD, _F_LONG = 1, 2, 4, 8, 16, 32
# one operator-link packet as the front end buffers it: how many frames of the frame buffer came
# before it (the order of the two), its length; then the tlog record
_MREC = struct.Struct("<IIB")  # ... and whether it came in order with the frames


class _Rx:
    """The attributes of a can.Message that the Decoder reads (cheaper than a can.Message)."""

    __slots__ = ("arbitration_id", "data", "dlc", "is_error_frame", "is_extended_id", "is_fd",
                 "is_remote_frame", "timestamp")

    def __init__(self, ts: float, arb: int, flags: int, dlc: int, data: bytes) -> None:
        self.timestamp = ts
        self.arbitration_id = arb
        self.is_extended_id = bool(flags & _F_EXT)
        self.is_remote_frame = bool(flags & _F_RTR)
        self.is_error_frame = bool(flags & (_F_ERR | _F_LONG))  # longer than 8: malformed
        self.is_fd = bool(flags & _F_FD)
        self.dlc = dlc
        self.data = data


_new = object.__new__


def _data_frame(ts: float, arb: int, data: bytes) -> _Rx:
    """An `_Rx` of a standard data frame (what most candump lines are), set directly."""
    r = _new(_Rx)
    r.timestamp = ts
    r.arbitration_id = arb
    r.is_extended_id = r.is_remote_frame = r.is_error_frame = r.is_fd = False
    r.dlc = len(data)
    r.data = data
    return r


def pack(msg: can.Message, wall_s: float) -> bytes:
    """A frame as the front end buffers it (`unpack_all` reverses it)."""
    data = bytes(msg.data)
    flags = ((_F_EXT if msg.is_extended_id else 0) | (_F_RTR if msg.is_remote_frame else 0)
             | (_F_ERR if msg.is_error_frame else 0) | (_F_RX if msg.is_rx else 0)
             | (_F_FD if msg.is_fd else 0) | (_F_LONG if len(data) > 8 else 0))
    return _REC.pack(float(msg.timestamp or 0.0), wall_s, msg.arbitration_id & 0xFFFFFFFF,
                     flags, msg.dlc & 0xFF, min(len(data), 8), data[:8])


def unpack_all(buf: bytes) -> Iterable[tuple[_Rx, float]]:
    """(frame, wall time) for every packed frame in `buf`."""
    for ts, wall, arb, flags, dlc, n, data in _REC.iter_unpack(buf):
        yield _Rx(ts, arb, flags, dlc, data[:n]), wall


# a classical data frame with an 11-bit ID as candump -L writes it (CanutilsLogWriter)
_LINE = re.compile(r"\(([0-9.]+)\) \S+ ([0-9A-F]{3})#([0-9A-F]*) ([RT])\n")


def parse_candump(text: str) -> list[_Rx]:
    """The frames of candump -L lines (as `finhil.bus.transport.CandumpLog` writes them), in
    order: standard data frames by one regular expression over the batch, any other kind of
    line (extended, remote, error, FD frames) by python-can's reader."""
    found = _LINE.findall(text)
    if len(found) == text.count("\n"):
        return [_data_frame(float(ts), int(ident, 16), bytes.fromhex(data))
                for ts, ident, data, _d in found]
    out = []
    for line in text.splitlines(keepends=True):
        m = _LINE.fullmatch(line)
        if m is not None:
            ts, ident, data, d = m.groups()
            out.append(_Rx(float(ts), int(ident, 16), _F_RX if d == "R" else 0,
                           len(data) // 2, bytes.fromhex(data)))
            continue
        for msg in can.CanutilsLogReader(io.StringIO(line)):
            data = bytes(msg.data)
            flags = ((_F_EXT if msg.is_extended_id else 0) | (_F_RTR if msg.is_remote_frame
                                                              else 0)
                     | (_F_ERR if msg.is_error_frame else 0) | (_F_RX if msg.is_rx else 0)
                     | (_F_FD if msg.is_fd else 0) | (_F_LONG if len(data) > 8 else 0))
            out.append(_Rx(float(msg.timestamp), msg.arbitration_id, flags, msg.dlc,
                           data[:8]))
    return out
