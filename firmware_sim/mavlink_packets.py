"""MAVLink 2 packets packed and parsed by code compiled per message: byte for byte what
pymavlink's `MAVLink.<msg>_send` writes and what its parser returns, at a fraction of the cost
(a lockstep run sends and reads a packet or more per period).

Each message's code is generated once from pymavlink's own description of it (the payload's
`struct` layout in wire order, the constructor's field order, arrays, char fields, crc_extra):
the payload packed, its trailing zeros cut (MAVLink 2), the header with the connection's
sequence number and ids, the CRC-16/MCRF4XX over header, payload and crc_extra (pymavlink's
fastcrc function). What this code does not do goes to pymavlink unchanged: signed packets (out
and in), MAVLink 1, and any datagram that is not exactly one well-formed, unsigned MAVLink 2
packet of a known message (bad CRC, cut, garbled: pymavlink's parser says what is wrong).
"""

from __future__ import annotations

import functools
import inspect
import sys
import types
from collections.abc import Callable
from typing import Any

HEADER_LEN = 10  # MAVLink 2: magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes)
MAGIC_V2 = 0xFD


def _dialect(mv: Any):
    """The pymavlink dialect module a MAVLink object belongs to (its classes, CRC, header)."""
    return sys.modules[type(mv).__module__]


@functools.cache
def _crc_function(mod) -> Callable[[bytes, int], int]:
    """CRC-16/MCRF4XX of a buffer from 0xFFFF as pymavlink computes it (its fastcrc function
    when it has one): `crc(buf, 0xFFFF)`."""
    fast = getattr(mod, "mcrf4xx", None)
    if fast is not None:
        return fast
    return lambda buf, _start: mod.x25crc(buf).crc


def _wire_args(cls) -> list[str]:
    """The payload's values in wire order, as expressions of the constructor's arguments
    (pymavlink's generated `pack`: arrays element by element, char fields raw)."""
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    out = []
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        if n and types[name] != "char":
            out.extend(f"{name}[{i}]" for i in range(n))
        else:
            out.append(name)
    return out


def compile_sender(mv: Any, name: str, on_packet: Callable[[bytes], object] | None):
    """`mv.<name>_send` as compiled code: the same parameters (extensions default as in
    pymavlink), the same packet, sequence number, counters; the packet to `on_packet`.
    Signing, MAVLink 1 or a send callback without `on_packet`: pymavlink's own `send`."""
    mod = _dialect(mv)
    slow = getattr(mv, f"{name}_send")
    if float(mod.WIRE_PROTOCOL_VERSION) != 2.0:
        return slow
    code, static, defaults = _sender_code(type(mv), name)
    env = {**static, "MV": mv, "SLOW": slow, "ON": on_packet}
    return types.FunctionType(code, env, f"{name}_send", defaults)


@functools.cache
def _sender_code(mvtype: type, name: str) -> tuple[types.CodeType, dict, tuple]:
    """A message's sender compiled once per dialect: its code (the connection, pymavlink's
    own send and the packet's receiver are globals a `compile_sender` binds), the constants
    it reads, its parameters' defaults."""
    mod = sys.modules[mvtype.__module__]
    encode = getattr(mvtype, f"{name}_encode")
    params = [p for p in inspect.signature(encode).parameters.values() if p.name != "self"]
    cls = _class_of(mod, name)
    sig = ", ".join(p.name if p.default is inspect.Parameter.empty else f"{p.name}={p.default!r}"
                    for p in params)
    call = ", ".join(p.name for p in params)
    msgid = cls.id
    tail = bytes((msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16))
    src = f"""
def {name}_send({sig}):
    _mv = MV
    if _mv.signing.sign_outgoing or (ON is None and _mv.send_callback is not None):
        return SLOW({call})
    _p = PACK({", ".join(_wire_args(cls))})
    _p = _p.rstrip(b"\\0") or _p[:1]
    _seq = _mv.seq
    _b = BYTES((0xFD, LEN(_p), 0, 0, _seq, _mv.srcSystem, _mv.srcComponent)) + TAIL + _p
    _buf = _b + CRC(_b[1:] + EXTRA, 0xFFFF).to_bytes(2, "little")
    _mv.file.write(_buf)
    _mv.seq = (_seq + 1) % 256
    _mv.total_packets_sent += 1
    _mv.total_bytes_sent += LEN(_buf)
    if ON is not None:
        ON(_buf)
"""
    static = {"PACK": cls.unpacker.pack, "TAIL": tail, "CRC": _crc_function(mod),
              "EXTRA": bytes((cls.crc_extra,)),
              "BYTES": bytes, "LEN": len}  # field names may shadow builtins (len, id, type)
    module = compile(src, f"<mavlink_packets {name}_send>", "exec")
    code = next(c for c in module.co_consts if isinstance(c, types.CodeType))
    defaults = tuple(p.default for p in params if p.default is not inspect.Parameter.empty)
    return code, static, defaults or None


def _class_of(mod, name: str):
    for cls in mod.mavlink_map.values():
        if cls.msgname.lower() == name:
            return cls
    raise KeyError(f"{name}: not a message of {mod.__name__}")


class Sender:
    """pymavlink's `<msg>_send` methods of one MAVLink object, each compiled on first use
    (`Sender(conn.mav).heartbeat_send(...)` writes what `conn.mav.heartbeat_send(...)` would).
    `on_packet` gets every packet the compiled code sends (the owner's send callback gets
    those pymavlink sends: signed ones)."""

    def __init__(self, mv: Any, on_packet: Callable[[bytes], object] | None = None) -> None:
        self._mv = mv
        self._on_packet = on_packet

    def __getattr__(self, attr: str):
        if not attr.endswith("_send") or attr.startswith("_"):
            raise AttributeError(attr)
        fn = compile_sender(self._mv, attr[:-5], self._on_packet)
        setattr(self, attr, fn)
        return fn


# ---------------------------------------------------------------------- parsing
_DECODERS: dict[tuple[type, int], tuple] = {}  # (MAVLink class, msgid) → what decodes it


def _compile_decoder(cls) -> Callable[[bytes], tuple]:
    """The constructor's arguments from a full-length payload, as pymavlink's `decode` makes
    them (arrays as lists, char fields with their trailing NULs stripped)."""
    zero = cls.unpacker.unpack(bytes(cls.unpacker.size))
    lengths, exprs = cls.lengths, []
    for order in cls.orders:
        n, tip = lengths[order], sum(lengths[:order])
        if isinstance(zero[tip], bytes):
            exprs.append(f"_t[{tip}].rstrip(b'\\0')")
        elif n == 1:
            exprs.append(f"_t[{tip}]")
        else:
            exprs.append(f"LIST(_t[{tip}:{tip + n}])")
    src = f"def args(_p):\n    _t = UNPACK(_p)\n    return ({', '.join(exprs)},)\n"
    env = {"UNPACK": cls.unpacker.unpack, "LIST": list}
    exec(compile(src, f"<mavlink_packets {cls.msgname}>", "exec"), env)
    return env["args"]


def _decoding(mvtype: type, msgid: int):
    """What decoding `msgid` for a MAVLink class needs, compiled once (None: not a message
    of its dialect)."""
    key = (mvtype, msgid)
    got = _DECODERS.get(key)
    if got is None:
        mod = sys.modules[mvtype.__module__]
        cls = mod.mavlink_map.get(msgid)
        if cls is None:
            return None  # not remembered: a message may be registered later
        got = _DECODERS[key] = (mod, cls, _compile_decoder(cls), _crc_function(mod),
                                bytes((cls.crc_extra,)), cls.unpacker.size)
    return got


def parse_one(mv: Any, data: bytes | bytearray):
    """The message of a datagram that is one unsigned MAVLink 2 packet of a known message with
    a good CRC, decoded as pymavlink's parser does it (the same object, the same parser state
    afterwards); None for anything else (for pymavlink's parser to handle and judge)."""
    n = len(data)
    if (n < HEADER_LEN + 3 or data[0] != MAGIC_V2 or data[2] != 0 or n != data[1] + 12
            or mv.buf_index != len(mv.buf) or mv.callback is not None
            or mv.signing.secret_key is not None):
        return None
    msgid = data[7] | data[8] << 8 | data[9] << 16
    got = _decoding(type(mv), msgid)
    if got is None:
        return None
    mod, cls, dec, crc_of, extra, size = got
    if mod.MAVLINK_IGNORE_CRC:
        return None
    buf = data if type(data) is bytes else bytes(data)
    crc = data[n - 2] | data[n - 1] << 8
    if crc_of(buf[1:n - 2] + extra, 0xFFFF) != crc:
        return None
    mlen = n - 12
    payload = buf[HEADER_LEN:n - 2]
    if mlen < size:
        payload += bytes(size - mlen)
    elif mlen > size:
        payload = payload[:size]
    try:
        m = cls(*dec(payload))
    except Exception:  # pymavlink reports it (MAVError)
        return None
    m._signed = False
    m._msgbuf = msgbuf = bytearray(buf)
    m._payload = msgbuf[6:n - 2]  # pymavlink's decode keeps bytes 6… (sic)
    m._crc = crc
    m._header = mod.MAVLink_header(msgid, 0, data[3], mlen, data[4], data[5], data[6])
    # the parser's state after pymavlink's parse_buffer of the same datagram
    mv.total_bytes_received += n
    mv.total_packets_received += 1
    mv.have_prefix_error = False
    mv.expected_length = mod.HEADER_LEN_V2 + 2
    mv.buf, mv.buf_index = bytearray(), 0
    return m
