"""Frame codecs over the CAN database (bus/finhil.dbc), with end-to-end protection.

Every frame whose DBC entry names an `E2ECRCSignal` and an `E2ECounterSignal` is protected:
byte 0 holds a CRC-8 (AUTOSAR CRC8-H2F: polynomial 0x2F, initial value 0xFF, final XOR 0xFF, not
reflected; check value 0xDF for "123456789") computed over the frame ID (2 bytes, little-endian:
the E2E "data ID", so a frame on the wrong ID fails) followed by data bytes 1..DLC-1, and the
counter signal increments by one per frame modulo its width (for SYNC and FIN_CMD the counter is
the tick). A repeated counter is always rejected; a forward jump larger than the message's
`E2EMaxDeltaCounter` (DBC attribute, default 1: no frame may be lost) is rejected as skipped, and
the decoder resynchronizes on it.

`Decoder.decode` never raises into a node's loop: a frame is either returned decoded or rejected
and counted by reason — unknown ID, wrong DLC, CRC mismatch, repeated or skipped counter,
out-of-range signal, malformed. `Encoder.encode` refuses NaN and infinities (never on a wire) and
clamps finite out-of-range values to the signal's range only when asked, counting each clamp.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import can
import cantools
from cantools.database.can import Database, Message

DBC_PATH = Path(__file__).with_name("finhil.dbc")
REASONS = ("unknown_id", "wrong_dlc", "crc_mismatch", "counter_repeated", "counter_skipped",
           "out_of_range", "malformed")


class CodecError(ValueError):
    """A frame that must not be sent (a NaN, an unknown message or signal)."""


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8 = _crc8_table()


def crc8_h2f(data: bytes, crc: int = 0xFF) -> int:
    """AUTOSAR CRC8-H2F (poly 0x2F, init 0xFF, xor-out 0xFF) of `data`."""
    for b in data:
        crc = _CRC8[crc ^ b]
    return crc ^ 0xFF


def e2e_crc(frame_id: int, data: bytes) -> int:
    """The CRC byte of a protected frame: over the ID (2 bytes LE) and data[1:]."""
    return crc8_h2f(bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF)) + bytes(data[1:]))


@cache
def database(path: str = str(DBC_PATH)) -> Database:
    """The CAN database (loaded once per path)."""
    db = cantools.database.load_file(path, strict=True)
    for m in db.messages:
        crc, ctr = _e2e_signals(m)
        if crc is not None:
            s = m.get_signal_by_name(crc)
            if s.start != 0 or s.length != 8:
                raise ValueError(f"{path}: {m.name}: the E2E CRC signal must be byte 0")
            m.get_signal_by_name(ctr)
    return db


def _max_delta(m: Message, default: int) -> int:
    """The DBC's E2EMaxDeltaCounter for a message (AUTOSAR E2E MaxDeltaCounter)."""
    attrs = m.dbc.attributes if m.dbc else {}
    a = attrs.get("E2EMaxDeltaCounter")
    return int(a.value) if a is not None else default


def _e2e_signals(m: Message) -> tuple[str | None, str | None]:
    attrs = m.dbc.attributes if m.dbc else {}
    crc = attrs.get("E2ECRCSignal")
    ctr = attrs.get("E2ECounterSignal")
    crc_v = crc.value if crc is not None and crc.value else None
    ctr_v = ctr.value if ctr is not None and ctr.value else None
    return crc_v, ctr_v


@dataclass(frozen=True)
class Frame:
    """A decoded, accepted frame: physical values (SI as in the DBC) and raw integers."""

    name: str
    frame_id: int
    signals: dict[str, float]
    raw: dict[str, int]
    timestamp: float


class Encoder:
    """Builds frames by message name, maintaining each protected frame's alive counter."""

    def __init__(self, db: Database | None = None) -> None:
        self.db = db or database()
        self._counters: dict[int, int] = {}
        self.clamped: Counter[str] = Counter()

    def encode(self, name: str, values: dict[str, float], *, raw: bool = False,
               clamp: bool = False, timestamp: float = 0.0) -> can.Message:
        """A can.Message for `name`; the CRC and (unless given) the counter are filled in.

        `raw`: values are raw integers (the firmware's path: no float involved). `clamp`:
        finite physical values beyond a signal's range are clamped and counted in `clamped`.
        """
        try:
            m = self.db.get_message_by_name(name)
        except KeyError:
            raise CodecError(f"no message {name!r} in the CAN database") from None
        crc_sig, ctr_sig = _e2e_signals(m)
        data = {}
        for s in m.signals:
            if s.name == crc_sig:
                data[s.name] = 0
                continue
            if s.name not in values:
                if s.name == ctr_sig:
                    nxt = (self._counters.get(m.frame_id, -1) + 1) % (1 << s.length)
                    self._counters[m.frame_id] = nxt
                    data[s.name] = nxt
                    continue
                raise CodecError(f"{name}: no value for signal {s.name}")
            v = values[s.name]
            if isinstance(v, float) and not math.isfinite(v):
                raise CodecError(f"{name}.{s.name} is {v}: non-finite values never go on the wire")
            if raw:
                lo, hi = _raw_limits(s)
                if not lo <= int(v) <= hi:
                    if not clamp:
                        raise CodecError(f"{name}.{s.name} raw {v} outside {lo}..{hi}")
                    v = min(max(int(v), lo), hi)
                    self.clamped[f"{name}.{s.name}"] += 1
                data[s.name] = int(v)
            else:
                lo, hi = s.minimum, s.maximum
                if lo is not None and hi is not None and not lo <= v <= hi:
                    if not clamp:
                        raise CodecError(f"{name}.{s.name} = {v} outside [{lo}, {hi}] {s.unit}")
                    v = min(max(v, lo), hi)
                    self.clamped[f"{name}.{s.name}"] += 1
                data[s.name] = v
            if s.name == ctr_sig:
                self._counters[m.frame_id] = int(data[s.name]) if raw else round(v)
        if raw:
            payload = bytearray(m.encode(data, scaling=False, strict=False))
        else:
            payload = bytearray(m.encode(data, scaling=True, strict=False))
        if crc_sig is not None:
            payload[0] = e2e_crc(m.frame_id, payload)
        return can.Message(arbitration_id=m.frame_id, data=bytes(payload),
                           is_extended_id=m.is_extended_frame, timestamp=timestamp)


def _raw_limits(s) -> tuple[int, int]:
    if s.is_signed:
        return -(1 << (s.length - 1)), (1 << (s.length - 1)) - 1
    return 0, (1 << s.length) - 1


class Decoder:
    """Checks and decodes received frames; counts every rejection by reason."""

    def __init__(self, db: Database | None = None, accept: set[str] | None = None) -> None:
        self.db = db or database()
        self.accept = accept  # None: every known frame; else the names this node reads
        self.rejected: Counter[str] = Counter({r: 0 for r in REASONS})
        self.accepted: Counter[str] = Counter()
        self.ignored = 0
        self._last: dict[int, int] = {}
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self._delta = {m.frame_id: _max_delta(m, 1) for m in self.db.messages}

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def decode(self, msg: can.Message) -> Frame | None:
        """The decoded frame, or None (rejected and counted, or not for this node). Never raises."""
        try:
            return self._decode(msg)
        except Exception:
            self.rejected["malformed"] += 1
            return None

    def _decode(self, msg: can.Message) -> Frame | None:
        if msg.is_error_frame or msg.is_remote_frame:
            self.rejected["malformed"] += 1
            return None
        m = self._by_id.get(msg.arbitration_id)
        if m is None or m.is_extended_frame != msg.is_extended_id:
            self.rejected["unknown_id"] += 1
            return None
        if self.accept is not None and m.name not in self.accept:
            self.ignored += 1
            return None
        data = bytes(msg.data)
        if len(data) != m.length or msg.dlc != m.length:
            self.rejected["wrong_dlc"] += 1
            return None
        crc_sig, ctr_sig = _e2e_signals(m)
        if crc_sig is not None and data[0] != e2e_crc(m.frame_id, data):
            self.rejected["crc_mismatch"] += 1
            return None
        raw = m.decode(data, decode_choices=False, scaling=False)
        if ctr_sig is not None:
            width = 1 << m.get_signal_by_name(ctr_sig).length
            c = int(raw[ctr_sig])
            last = self._last.get(m.frame_id)
            self._last[m.frame_id] = c  # resynchronize on whatever arrived
            if last is not None:
                delta = (c - last) % width
                if delta == 0:
                    self.rejected["counter_repeated"] += 1
                    return None
                if delta > self._delta[m.frame_id]:
                    self.rejected["counter_skipped"] += 1
                    return None
        phys = m.decode(data, decode_choices=False, scaling=True)
        for s in m.signals:
            v = phys[s.name]
            if (s.minimum is not None and v < s.minimum - 1e-12 * max(1.0, abs(s.minimum))) or (
                    s.maximum is not None and v > s.maximum + 1e-12 * max(1.0, abs(s.maximum))):
                self.rejected["out_of_range"] += 1
                return None
        self.accepted[m.name] += 1
        return Frame(m.name, m.frame_id, {k: float(v) for k, v in phys.items()},
                     {k: int(v) for k, v in raw.items()}, float(msg.timestamp))
