"""Frame codecs over the CAN database (bus/finhil.dbc), with end-to-end protection.

Every frame whose DBC entry names an `E2ECRCSignal` and an `E2ECounterSignal` is protected:
byte 0 holds a CRC-8 (AUTOSAR CRC8-H2F: polynomial 0x2F, initial value 0xFF, final XOR 0xFF, not
reflected; check value 0xDF for "123456789") computed over the frame ID (2 bytes, little-endian:
the E2E "data ID", so a frame on the wrong ID fails) followed by data bytes 1..DLC-1, and the
counter signal increments by one per frame modulo its width (for SYNC and FIN_CMD the counter is
the tick). A repeated counter is always rejected; a forward jump larger than the message's
`E2EMaxDeltaCounter` (DBC attribute, default 1: no frame may be lost) is rejected as skipped, and
the decoder resynchronizes on it.

Packing uses layouts compiled from the DBC at load (shift and mask over a little-endian word),
and each frame's encoders (`_message_code`, bound per `Encoder`) and decoders (`compile_codec`)
are compiled once more into Python functions of their own (the signals' constants, ranges and
shifts written into the code, the CRC by table lookups over the payload word; what only tests
call on its own is tests/codec_support.py): the same bits cantools produces and the same values,
clamps, counts and errors as the generic reference (`Encoder.encode_reference`,
`Decoder.decode_reference`; property tests check both), several times faster, which the HIL loop
needs. `Decoder.decode` never raises into a node's loop: a frame is either returned
decoded or rejected and counted by reason — unknown ID, wrong DLC, CRC mismatch, repeated or
skipped counter, out-of-range signal, malformed. `Encoder.encode` refuses NaN and infinities
(never on a wire) and clamps finite out-of-range values to the signal's range only when asked,
counting each clamp.
"""

from __future__ import annotations

import math
import types
from collections import Counter
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import NamedTuple

import can
import cantools
import numpy as np
from cantools.database.can import Database, Message

DBC_PATH = Path(__file__).with_name("finhil.dbc")
REASONS = ("unknown_id", "wrong_dlc", "crc_mismatch", "counter_repeated", "counter_skipped",
           "out_of_range", "malformed")


class WireMessage(can.Message):
    """A can.Message whose deep copy is a direct construction: python-can's virtual bus copies
    every frame once per receiver, and the generic deepcopy costs ten times more."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict) -> WireMessage:
        return WireMessage(timestamp=self.timestamp, arbitration_id=self.arbitration_id,
                           is_extended_id=self.is_extended_id,
                           is_remote_frame=self.is_remote_frame,
                           is_error_frame=self.is_error_frame, channel=self.channel,
                           dlc=self.dlc, data=bytes(self.data), is_fd=self.is_fd,
                           is_rx=self.is_rx, bitrate_switch=self.bitrate_switch,
                           error_state_indicator=self.error_state_indicator)


_new = object.__new__


def wire_message(frame_id: int, data: bytes | bytearray, extended: bool = False,
                 timestamp: float = 0.0) -> WireMessage:
    """A WireMessage with the attributes `can.Message(timestamp=..., arbitration_id=...,
    is_extended_id=..., data=...)` gives it, set directly (a third of the keyword
    constructor's cost)."""
    m = _new(WireMessage)
    m.timestamp = timestamp
    m.arbitration_id = frame_id
    m.is_extended_id = extended
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = None
    m.is_fd = False
    m.is_rx = True
    m.bitrate_switch = False
    m.error_state_indicator = False
    m.data = bytearray(data)
    m.dlc = len(m.data)
    return m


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


class SignalLayout(NamedTuple):
    """One signal of a compiled message: where its bits are and what they mean (a named tuple:
    the hot loops unpack it positionally, everything else reads it by name)."""

    name: str
    start: int  # first bit, little-endian
    length: int  # bits
    signed: bool
    scale: float  # SI per raw count
    offset: float
    raw_min: int  # what the bits can hold
    raw_max: int
    phys_min: float | None  # the DBC's [min, max], SI
    phys_max: float | None


@dataclass(frozen=True)
class Layout:
    """One message compiled from the DBC for fast packing."""

    name: str
    frame_id: int
    dlc: int
    extended: bool
    signals: tuple[SignalLayout, ...]
    allowed: tuple[tuple[str, int, int], ...]  # raw bounds equivalent to [phys min, phys max]
    crc: str | None
    counter: str | None
    counter_bits: int
    max_delta: int


def compile_layout(m: Message) -> Layout:
    """The shift-and-mask layout of a message (all our signals are little-endian)."""
    sigs = []
    for s in m.signals:
        if s.byte_order != "little_endian" or s.is_float or s.is_multiplexer:
            raise ValueError(f"{m.name}.{s.name}: only little-endian integer signals supported")
        lo, hi = _raw_limits(s)
        sigs.append(SignalLayout(s.name, s.start, s.length, s.is_signed, float(s.scale),
                                 float(s.offset), lo, hi, s.minimum, s.maximum))
    crc, ctr = _e2e_signals(m)
    bits = m.get_signal_by_name(ctr).length if ctr else 0
    allowed = []
    for sig in sigs:
        name, scale, offset, lo, hi = sig.name, sig.scale, sig.offset, sig.raw_min, sig.raw_max
        plo, phi = sig.phys_min, sig.phys_max
        # 1e-9 relative: the DBC's decimal limits are the raw limits times the scale, rounded
        alo = lo if plo is None else max(lo, math.ceil((plo - offset) / scale * (
            1 + math.copysign(1e-9, -plo)) - 1e-9))
        ahi = hi if phi is None else min(hi, math.floor((phi - offset) / scale * (
            1 + math.copysign(1e-9, phi)) + 1e-9))
        if (alo, ahi) != (lo, hi):
            allowed.append((name, alo, ahi))
    return Layout(m.name, m.frame_id, m.length, m.is_extended_frame, tuple(sigs),
                  tuple(allowed), crc, ctr, bits, _max_delta(m, 1))


@cache
def layouts(path: str = str(DBC_PATH)) -> dict[str, Layout]:
    """Every message of the database, compiled."""
    return {m.name: compile_layout(m) for m in database(path).messages}


def signal_layout(message: str, signal: str) -> SignalLayout | None:
    """One signal of the shipped database by message and signal name (None: not in the DBC)."""
    lay = layouts().get(message)
    return next((g for g in lay.signals if g.name == signal), None) if lay else None


def pack(layout: Layout, raw: dict[str, int]) -> bytes:
    """Raw signal values → payload bytes (no range checks: callers check)."""
    word = 0
    for name, start, length, _signed, *_ in layout.signals:
        word |= (raw[name] & ((1 << length) - 1)) << start
    return word.to_bytes(layout.dlc, "little")


def unpack(layout: Layout, data: bytes) -> dict[str, int]:
    """Payload bytes → raw signal values (sign-extended)."""
    word = int.from_bytes(data, "little")
    out = {}
    for name, start, length, signed, *_ in layout.signals:
        v = (word >> start) & ((1 << length) - 1)
        if signed and v >> (length - 1):
            v -= 1 << length
        out[name] = v
    return out


# ------------------------------------------------------------------ compiled codecs
def _crc_register(data: bytes, crc: int) -> int:
    """The CRC8-H2F register after `data` from `crc` (no final XOR)."""
    for b in data:
        crc = _CRC8[crc ^ b]
    return crc


@cache
def _crc_tables(n: int) -> tuple[bytes, ...]:
    """Lookup tables of the CRC over data bytes 1..n (n = DLC − 1) as 16-bit chunks of the
    little-endian payload word: chunk j holds bytes 1 + 2j and 2 + 2j. The CRC is affine in the
    data: the register of (init, bytes) is the register of (init, zeros) XOR that of (0,
    bytes), and the latter is the XOR of each byte's own contribution at its position."""
    single = []
    for k in range(n):  # byte k of data[1:] alone, zeros elsewhere, from register 0
        single.append(bytes(_crc_register(bytes(k) + bytes((b,)) + bytes(n - 1 - k), 0)
                            for b in range(256)))
    tables = []
    for j in range(0, n, 2):
        lo = np.frombuffer(single[j], dtype=np.uint8)
        if j + 1 < n:  # entry (hi << 8) | lo: the two bytes' contributions XORed
            hi = np.frombuffer(single[j + 1], dtype=np.uint8)
            tables.append(np.bitwise_xor.outer(hi, lo).tobytes())
        else:
            tables.append(lo.tobytes())
    return tuple(tables)


def _crc_constant(frame_id: int, n: int) -> int:
    """The CRC of a frame whose data bytes 1..n are zero: the ID's share, final XOR in."""
    return _crc_register(bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF)) + bytes(n), 0xFF) ^ 0xFF


def _crc_expr(lay: Layout, word: str) -> tuple[str, dict]:
    """A Python expression of the E2E CRC byte from the payload word (bits 8.. = data[1:])."""
    n = lay.dlc - 1
    env = {}
    terms = [str(_crc_constant(lay.frame_id, n))]
    for j, table in enumerate(_crc_tables(n)):
        env[f"_T{j}"] = table
        shift = 8 + 16 * j
        mask = 0xFFFF if 2 * j + 1 < n else 0xFF
        last = 2 * j + 2 >= n
        chunk = f"({word} >> {shift})" if last else f"(({word} >> {shift}) & {mask})"
        terms.append(f"_T{j}[{chunk}]")
    return " ^ ".join(terms), env


class Codec(NamedTuple):
    """One frame's decoder compiled: the whole of a received frame's checks and decoding,
    `decode(msg, last, rejected, accepted) → Frame | None` (with the physical values, or
    `decode_raw`: raw counts only), as `Decoder.decode` after it has found the frame's ID.
    (The encoders are compiled per `Encoder`, see `_message_code`.)"""

    layout: Layout
    decode: object
    decode_raw: object


def _signal_code(lay: Layout, sig: SignalLayout, raw: bool, indent: str) -> list[str]:
    """The statements that turn `v` (a signal's given value) into `iv` (its raw count), with
    the reference's checks, clamps, counts and messages."""
    name, sname = lay.name, sig.name
    lo, hi = sig.raw_min, sig.raw_max
    key = f"{name}.{sname}"
    i = indent
    if raw:
        return [
            f"{i}iv = int(v)",
            f"{i}if not {lo} <= iv <= {hi}:",
            f"{i}    if not clamp:",
            f"{i}        raise CodecError(f{f'{name}.{sname} raw {{v}} outside {lo}..{hi}'!r})",
            f"{i}    iv = {lo} if iv < {lo} else {hi}",
            f"{i}    clamped[{key!r}] += 1",
        ]
    plo, phi, scale, offset = sig.phys_min, sig.phys_max, sig.scale, sig.offset
    nonfinite = [f"{i}    if v != v or v in (_inf, _ninf):",
                 f"{i}        raise CodecError(f{f'{name}.{sname} is {{v}}: non-finite values '!r}"
                 f" {'never go on the wire'!r})"]
    out = []
    if plo is not None:
        cond = (f"{plo!r} <= v <= {phi!r}" if phi is not None else f"{plo!r} <= v")
        out += [f"{i}if not ({cond}):", *nonfinite,
                f"{i}    if v < {plo!r} or v > {phi!r}:" if phi is not None else
                f"{i}    if v < {plo!r}:",
                f"{i}        if not clamp:",
                f"{i}            raise CodecError(f{f'{name}.{sname} = {{v}} outside '!r}"
                f" {f'[{plo}, {phi}]'!r})",
                f"{i}        v = {plo!r} if v < {plo!r} else {phi!r}",
                f"{i}        clamped[{key!r}] += 1"]
    else:
        out += [f"{i}if v - v != 0:", *nonfinite]
    div = f"(v - {offset!r})" if offset != 0.0 else "v"
    if scale != 1.0:
        div = f"{div} / {scale!r}"
    out.append(f"{i}iv = round({div})")
    # the reference clamps the rounded count to the bits; where the range proves it cannot
    # leave them (the rounding is monotonic), that test is left out
    safe = (plo is not None and phi is not None and scale > 0
            and lo <= round((plo - offset) / scale) and round((phi - offset) / scale) <= hi)
    if not safe:
        out += [f"{i}if iv < {lo}:", f"{i}    iv = {lo}",
                f"{i}elif iv > {hi}:", f"{i}    iv = {hi}"]
    return out


def _encoder_source(lay: Layout, raw: bool) -> str:
    """The encoder's source: `encode(values, clamp=False, timestamp=0.0) → WireMessage` whose
    counters and clamp counts are its globals (`Encoder` makes one per instance, see
    `_message_code`)."""
    lines = ["def encode(values, clamp=False, timestamp=0.0):", "    get = values.get",
             "    word = 0"]
    for sig in lay.signals:
        if sig.name == lay.crc:
            continue
        lines.append(f"    v = get({sig.name!r})")
        if sig.name == lay.counter:
            wrap = 1 << lay.counter_bits
            lines += ["    if v is None:",
                      f"        iv = (counters.get({lay.frame_id}, -1) + 1) % {wrap}",
                      "    else:", *_signal_code(lay, sig, raw, " " * 8),
                      f"    counters[{lay.frame_id}] = iv"]
        else:
            missing = f"{lay.name}: no value for signal {sig.name}"
            lines += ["    if v is None:", f"        raise CodecError({missing!r})",
                      *_signal_code(lay, sig, raw, "    ")]
        mask = (1 << sig.length) - 1
        val = f"(iv & {mask})" if sig.signed else "iv"  # an unsigned count is within its bits
        lines.append(f"    word |= {val} << {sig.start}" if sig.start else f"    word |= {val}")
    if lay.crc is not None:
        expr, _ = _crc_expr(lay, "word")
        lines.append(f"    word |= {expr}")
    lines += ["    m = _new(WireMessage)", "    m.timestamp = timestamp",
              f"    m.arbitration_id = {lay.frame_id}", f"    m.is_extended_id = {lay.extended}",
              "    m.is_remote_frame = m.is_error_frame = m.is_fd = False", "    m.is_rx = True",
              "    m.channel = None", "    m.bitrate_switch = m.error_state_indicator = False",
              f"    m.data = bytearray(word.to_bytes({lay.dlc}, 'little'))",
              f"    m.dlc = {lay.dlc}", "    return m"]
    return "\n".join(lines) + "\n"


def _unpack_expr(lay: Layout) -> str:
    """A Python expression of the raw values, `{name: count}`, from the payload `word`."""
    items = []
    for sig in lay.signals:
        mask = (1 << sig.length) - 1
        field = f"(word >> {sig.start})" if sig.start else "word"
        if sig.start + sig.length < 8 * lay.dlc:  # the top signal needs no mask
            field = f"({field} & {mask})"
        if sig.signed:
            half = 1 << (sig.length - 1)
            field = f"(({field} ^ {half}) - {half})"
        items.append(f"{sig.name!r}: {field}")
    return "{" + ", ".join(items) + "}"


def _physical_expr(lay: Layout) -> str:
    """A Python expression of the physical values, `{name: SI value}`, from `raw`."""
    return "{" + ", ".join(f"{s.name!r}: raw[{s.name!r}] * {s.scale!r} + {s.offset!r}"
                           for s in lay.signals) + "}"


def _decoder_source(lay: Layout, physical: bool) -> str:
    """A received frame of this ID, checked and decoded in the order and with the counts of
    `Decoder.decode_reference`: length, CRC, counter, ranges, then the frame."""
    dlc, fid = lay.dlc, lay.frame_id
    lines = ["def decode(msg, last, rejected, accepted):", "    data = msg.data",
             f"    if len(data) != {dlc} or msg.dlc != {dlc}:",
             "        rejected['wrong_dlc'] += 1", "        return None",
             "    word = int.from_bytes(data, 'little')"]
    if lay.crc is not None:
        expr, _ = _crc_expr(lay, "word")
        lines += [f"    if word & 0xFF != {expr}:", "        rejected['crc_mismatch'] += 1",
                  "        return None"]
    lines.append(f"    raw = {_unpack_expr(lay)}")
    if lay.counter is not None:
        lines += [f"    c = raw[{lay.counter!r}]", f"    prev = last.get({fid})",
                  f"    last[{fid}] = c  # resynchronize on whatever arrived",
                  "    if prev is not None:",
                  f"        delta = (c - prev) & {(1 << lay.counter_bits) - 1}",
                  "        if delta == 0:", "            rejected['counter_repeated'] += 1",
                  "            return None", f"        if delta > {lay.max_delta}:",
                  "            rejected['counter_skipped'] += 1", "            return None"]
    if lay.allowed:
        cond = " and ".join(f"{lo} <= raw[{n!r}] <= {hi}" for n, lo, hi in lay.allowed)
        lines += [f"    if not ({cond}):", "        rejected['out_of_range'] += 1",
                  "        return None"]
    phys = _physical_expr(lay) if physical else "{}"
    lines += [f"    accepted[{lay.name!r}] += 1", "    fr = _new(Frame)",
              f"    fr.name = {lay.name!r}", f"    fr.frame_id = {fid}",
              f"    fr.signals = {phys}", "    fr.raw = raw", "    fr.timestamp = msg.timestamp",
              "    return fr"]
    return "\n".join(lines) + "\n"


def _generated_globals() -> dict:
    """What every generated encoder and decoder refers to."""
    return {"CodecError": CodecError, "_inf": math.inf, "_ninf": -math.inf, "_new": _new}


def _message_code(lay: Layout) -> tuple[dict, object, object]:
    """A frame's message encoders compiled once: (their globals, without the counters and
    clamp counts an `Encoder` adds, the raw encoder's code, the physical encoder's code)."""
    env = {**_generated_globals(), "WireMessage": WireMessage}
    if lay.crc is not None:
        env.update(_crc_expr(lay, "word")[1])
    codes = []
    for raw in (True, False):
        module = compile(_encoder_source(lay, raw),
                         f"<finhil codec {lay.name}.message_{'raw' if raw else 'physical'}>",
                         "exec")
        codes.append(next(c for c in module.co_consts if isinstance(c, types.CodeType)))
    return env, codes[0], codes[1]


@cache
def _message_codes(path: str) -> dict[str, tuple[dict, object, object]]:
    return {name: _message_code(lay) for name, lay in layouts(path).items()}


@cache
def _compiled_codecs(path: str) -> dict[str, Codec]:
    return {name: compile_codec(lay) for name, lay in layouts(path).items()}


def compile_codec(lay: Layout) -> Codec:
    """A frame's decoders as Python functions of their own (see the module docstring); the
    generated source is in each function's `__source__`."""
    env = {**_generated_globals(), "Frame": Frame}
    if lay.crc is not None:
        env.update(_crc_expr(lay, "word")[1])
    fns = {}
    for key, physical in (("decode", True), ("decode_raw", False)):
        src = _decoder_source(lay, physical)
        ns = dict(env)
        exec(compile(src, f"<finhil codec {lay.name}.{key}>", "exec"), ns)
        ns["decode"].__source__ = src
        fns[key] = ns["decode"]
    return Codec(lay, fns["decode"], fns["decode_raw"])


@dataclass(slots=True)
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
        self._layouts = layouts() if db is None else {m.name: compile_layout(m)
                                                      for m in self.db.messages}
        self._counters: dict[int, int] = {}
        self.clamped: Counter[str] = Counter()
        codes = (_message_codes(str(DBC_PATH)) if db is None
                 else {n: _message_code(lay) for n, lay in self._layouts.items()})
        # name → (raw encoder, physical encoder): each frame's compiled encoder as a function
        # of this encoder's counters and clamp counts
        self._fast = {}
        for name, (env, raw_code, phys_code) in codes.items():
            g = {**env, "counters": self._counters, "clamped": self.clamped}
            self._fast[name] = (types.FunctionType(raw_code, g, "encode", (False, 0.0)),
                                types.FunctionType(phys_code, g, "encode", (False, 0.0)))

    def encode(self, name: str, values: dict[str, float], *, raw: bool = False,
               clamp: bool = False, timestamp: float = 0.0) -> can.Message:
        """A can.Message for `name`; the CRC and (unless given) the counter are filled in.

        `raw`: values are raw integers (the firmware's path: no float involved). `clamp`:
        finite values beyond a signal's range are clamped and counted in `clamped`.
        """
        fast = self._fast.get(name)
        if fast is None:
            raise CodecError(f"no message {name!r} in the CAN database")
        return (fast[0] if raw else fast[1])(values, clamp, timestamp)

    def encoder(self, name: str, *, raw: bool = False):
        """`encode` for one frame as a function of its own, `f(values, clamp=False,
        timestamp=0.0) → can.Message` (the same counters and clamp counts): what a node calls
        every period."""
        fast = self._fast.get(name)
        if fast is None:
            raise CodecError(f"no message {name!r} in the CAN database")
        return fast[0] if raw else fast[1]

    def encode_reference(self, name: str, values: dict[str, float], *, raw: bool = False,
                         clamp: bool = False, timestamp: float = 0.0) -> can.Message:
        """`encode` by the generic loop over the layout: the reference the compiled encoders
        are checked against (the same bytes, clamps, counts and errors)."""
        lay = self._layouts.get(name)
        if lay is None:
            raise CodecError(f"no message {name!r} in the CAN database")
        word = 0
        for sig in lay.signals:
            if sig.name == lay.crc:
                continue
            v = values.get(sig.name)
            if v is None:
                if sig.name != lay.counter:
                    raise CodecError(f"{name}: no value for signal {sig.name}")
                iv = (self._counters.get(lay.frame_id, -1) + 1) % (1 << lay.counter_bits)
            else:
                iv = self._reference_count(name, sig, v, raw, clamp)
            if sig.name == lay.counter:
                self._counters[lay.frame_id] = iv
            word |= (iv & ((1 << sig.length) - 1)) << sig.start
        payload = bytearray(word.to_bytes(lay.dlc, "little"))
        if lay.crc is not None:
            payload[0] = e2e_crc(lay.frame_id, payload)
        return WireMessage(arbitration_id=lay.frame_id, data=bytes(payload),
                           is_extended_id=lay.extended, timestamp=timestamp)


    def _reference_count(self, name: str, sig: SignalLayout, v: float, raw: bool,
                         clamp: bool) -> int:
        """A signal's given value as its raw count, checked (and clamped and counted, when
        asked) as the compiled encoders do."""
        rlo, rhi, plo, phi = sig.raw_min, sig.raw_max, sig.phys_min, sig.phys_max
        key = f"{name}.{sig.name}"
        if raw:
            iv = int(v)
            if iv < rlo or iv > rhi:
                if not clamp:
                    raise CodecError(f"{key} raw {v} outside {rlo}..{rhi}")
                iv = rlo if iv < rlo else rhi
                self.clamped[key] += 1
            return iv
        if v != v or v in (math.inf, -math.inf):
            raise CodecError(f"{key} is {v}: non-finite values never go on the wire")
        if plo is not None and (v < plo or v > phi):
            if not clamp:
                raise CodecError(f"{key} = {v} outside [{plo}, {phi}]")
            v = plo if v < plo else phi
            self.clamped[key] += 1
        iv = round((v - sig.offset) / sig.scale)
        return rlo if iv < rlo else rhi if iv > rhi else iv  # rounding at the range's edge


def _raw_limits(s) -> tuple[int, int]:
    if s.is_signed:
        return -(1 << (s.length - 1)), (1 << (s.length - 1)) - 1
    return 0, (1 << s.length) - 1


class Decoder:
    """Checks and decodes received frames; counts every rejection by reason."""

    def __init__(self, db: Database | None = None, accept: set[str] | None = None,
                 physical: bool = True) -> None:
        self.db = db or database()
        self.accept = accept  # None: every known frame; else the names this node reads
        self.physical = physical  # False: raw counts only (the firmware: no float at all)
        self.rejected: Counter[str] = Counter({r: 0 for r in REASONS})
        self.accepted: Counter[str] = Counter()
        self.ignored = 0
        self._last: dict[int, int] = {}
        lays = layouts() if db is None else {m.name: compile_layout(m) for m in self.db.messages}
        self._by_id = {lay.frame_id: lay for lay in lays.values()}
        codecs = (_compiled_codecs(str(DBC_PATH)) if db is None
                  else {n: compile_codec(lay) for n, lay in lays.items()})
        # frame id → (extended, the frame's compiled decoder, or None: not read by this node)
        self._fast = {
            c.layout.frame_id: (c.layout.extended,
                                (c.decode if physical else c.decode_raw)
                                if accept is None or c.layout.name in accept else None)
            for c in codecs.values()}

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def decode(self, msg: can.Message) -> Frame | None:
        """The decoded frame, or None (rejected and counted, or not for this node). Never raises."""
        try:
            if msg.is_error_frame or msg.is_remote_frame:
                self.rejected["malformed"] += 1
                return None
            ent = self._fast.get(msg.arbitration_id)
            if ent is None or ent[0] != msg.is_extended_id:
                self.rejected["unknown_id"] += 1
                return None
            fn = ent[1]
            if fn is None:
                self.ignored += 1
                return None
            return fn(msg, self._last, self.rejected, self.accepted)
        except Exception:
            self.rejected["malformed"] += 1
            return None

    def decode_reference(self, msg: can.Message) -> Frame | None:
        """`decode` by the generic loop over the layout: the reference the compiled decoders
        are checked against (the same frames, the same rejections)."""
        try:
            return self._decode_reference(msg)
        except Exception:
            self.rejected["malformed"] += 1
            return None

    def _decode_reference(self, msg: can.Message) -> Frame | None:
        if msg.is_error_frame or msg.is_remote_frame:
            self.rejected["malformed"] += 1
            return None
        lay = self._by_id.get(msg.arbitration_id)
        if lay is None or lay.extended != msg.is_extended_id:
            self.rejected["unknown_id"] += 1
            return None
        if self.accept is not None and lay.name not in self.accept:
            self.ignored += 1
            return None
        data = bytes(msg.data)
        if len(data) != lay.dlc or msg.dlc != lay.dlc:
            self.rejected["wrong_dlc"] += 1
            return None
        if lay.crc is not None and data[0] != e2e_crc(lay.frame_id, data):
            self.rejected["crc_mismatch"] += 1
            return None
        raw = unpack(lay, data)
        if lay.counter is not None:
            c = raw[lay.counter]
            last = self._last.get(lay.frame_id)
            self._last[lay.frame_id] = c  # resynchronize on whatever arrived
            if last is not None:
                delta = (c - last) % (1 << lay.counter_bits)
                if delta == 0:
                    self.rejected["counter_repeated"] += 1
                    return None
                if delta > lay.max_delta:
                    self.rejected["counter_skipped"] += 1
                    return None
        for name, lo, hi in lay.allowed:  # [min, max] of the DBC as raw bounds
            if not lo <= raw[name] <= hi:
                self.rejected["out_of_range"] += 1
                return None
        self.accepted[lay.name] += 1
        phys = ({name: raw[name] * scale + offset
                 for name, _st, _ln, _sg, scale, offset, *_ in lay.signals}
                if self.physical else {})
        return Frame(lay.name, lay.frame_id, phys, raw, msg.timestamp)
