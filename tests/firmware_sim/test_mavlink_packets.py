"""MAVLink 2 packets by code compiled per message (firmware_sim/mavlink_packets, issue 21):
byte for byte what pymavlink sends, message for message what its parser returns.

- Packing: for every message of the dialect, random values over each field's whole range (char
  fields of any length up to theirs, arrays, extensions, a random sequence number) give the same
  packet as pymavlink's `<msg>_send`, the same sequence number and counters afterwards, and the
  packet to `on_packet`; a signing connection, or one with a send callback and no `on_packet`,
  takes pymavlink's path (the same signed bytes, the callback with its message).
- Parsing: every message packed by pymavlink parses to the same message (fields, buffer, header,
  CRC) and leaves the parser in the same state; any datagram at all (random bytes, a packet cut,
  a bad CRC, two packets, signed, MAVLink 1) gives what pymavlink's parser alone gives.
"""

from __future__ import annotations

import math
import os
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.firmware_sim.mavlink_packets import Sender, parse_one
from finhil.firmware_sim.mavlink_wire import parse_by_pymavlink, parse_datagram

INTS = {"uint8_t": (0, 0xFF), "int8_t": (-0x80, 0x7F), "uint16_t": (0, 0xFFFF),
        "int16_t": (-0x8000, 0x7FFF), "uint32_t": (0, 0xFFFFFFFF),
        "int32_t": (-0x80000000, 0x7FFFFFFF), "uint64_t": (0, 0xFFFFFFFFFFFFFFFF),
        "int64_t": (-0x8000000000000000, 0x7FFFFFFFFFFFFFFF)}
# every message pymavlink can send (each has `<name>_send`)
MESSAGES = sorted(c.msgname.lower() for c in mav.mavlink_map.values()
                  if hasattr(mav.MAVLink, f"{c.msgname.lower()}_send"))
SETTINGS = settings(max_examples=25, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


class Wire:
    """A connection's file: the datagrams written."""

    def __init__(self) -> None:
        self.out: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.out.append(bytes(buf))


def _cls(name: str):
    return next(c for c in mav.mavlink_map.values() if c.msgname.lower() == name)


def _field(ftype: str, n: int) -> st.SearchStrategy:
    if ftype == "char":
        return st.binary(max_size=n)
    if ftype == "float":
        one = st.floats(width=32, allow_nan=False)
    elif ftype == "double":
        one = st.floats(allow_nan=False)
    else:
        lo, hi = INTS[ftype.replace("_mavlink_version", "")]
        one = st.integers(lo, hi)
    return st.lists(one, min_size=n, max_size=n) if n else one


def values(name: str) -> st.SearchStrategy:
    """Arguments of `<name>_send` over each field's range (constructor order)."""
    cls = _cls(name)
    n_by = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    return st.tuples(*(_field(types[f], n_by[f]) for f in cls.fieldnames))


def _pair(seq: int) -> tuple[mav.MAVLink, mav.MAVLink]:
    a, b = mav.MAVLink(Wire(), 7, 42), mav.MAVLink(Wire(), 7, 42)
    a.seq = b.seq = seq
    return a, b


def _state(mv: mav.MAVLink) -> dict:
    """What a parser keeps between datagrams (not its file, clock or struct objects)."""
    return {k: v for k, v in vars(mv).items()
            if k not in ("file", "startup_time", "signing") and not isinstance(v, struct.Struct)}


def _same_value(x, y) -> bool:
    if isinstance(x, float) and isinstance(y, float):
        return struct.pack("<d", x) == struct.pack("<d", y) or (math.isnan(x) and math.isnan(y))
    if isinstance(x, list) and isinstance(y, list):
        return len(x) == len(y) and all(_same_value(a, b) for a, b in zip(x, y, strict=True))
    return type(x) is type(y) and x == y


def assert_same_message(m1, m2) -> None:
    assert type(m1) is type(m2)
    for f in m1.get_fieldnames():
        assert _same_value(getattr(m1, f), getattr(m2, f)), f
    assert m1._msgbuf == m2._msgbuf and type(m1._msgbuf) is type(m2._msgbuf)
    assert m1._payload == m2._payload and m1._crc == m2._crc and m1._signed == m2._signed
    assert vars(m1._header) == vars(m2._header)
    for k in ("_name_raw", "_text_raw", "_param_id_raw"):
        assert getattr(m1, k, None) == getattr(m2, k, None)


@pytest.mark.parametrize("name", MESSAGES)
def test_every_message_packs_as_pymavlink_does(name: str) -> None:
    @SETTINGS
    @given(args=values(name), seq=st.integers(0, 255))
    def check(args: tuple, seq: int) -> None:
        a, b = _pair(seq)
        got: list[bytes] = []
        getattr(a, f"{name}_send")(*args)
        getattr(a, f"{name}_send")(*args)
        tx = Sender(b, on_packet=got.append)
        getattr(tx, f"{name}_send")(*args)
        getattr(tx, f"{name}_send")(*args)
        assert b.file.out == a.file.out and got == a.file.out
        assert (b.seq, b.total_packets_sent, b.total_bytes_sent) == (
            a.seq, a.total_packets_sent, a.total_bytes_sent)
    check()


@pytest.mark.parametrize("name", MESSAGES)
def test_every_message_parses_as_pymavlink_does(name: str) -> None:
    @SETTINGS
    @given(args=values(name), seq=st.integers(0, 255))
    def check(args: tuple, seq: int) -> None:
        tx, _ = _pair(seq)
        getattr(tx, f"{name}_send")(*args)
        packet = tx.file.out[0]
        ref, fast = mav.MAVLink(Wire(), 1, 1), mav.MAVLink(Wire(), 1, 1)
        ref.robust_parsing = fast.robust_parsing = True  # as pymavlink's connections have it
        want = ref.parse_buffer(bytearray(packet))
        got = parse_one(fast, packet)
        assert got is not None and want is not None and len(want) == 1
        assert_same_message(want[0], got)
        assert _state(fast) == _state(ref)
    check()


def _setpoint(seq: int = 3) -> bytes:
    tx, _ = _pair(seq)
    tx.set_position_target_local_ned_send(5, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x5C7, 0, 0, 0, 0,
                                          0, 0.25, 0, 0, 0, 0, -0.02)
    return tx.file.out[0]


def _mangled() -> st.SearchStrategy:
    good = _setpoint()
    bad_crc = good[:-1] + bytes([good[-1] ^ 0x40])
    return st.one_of(
        st.binary(max_size=80),
        st.integers(1, len(good) - 1).map(lambda n: good[:n]),  # cut
        st.just(bad_crc), st.just(good + good), st.just(good + b"\0"),
        st.tuples(st.integers(0, len(good) - 1), st.integers(1, 255)).map(
            lambda iv: good[:iv[0]] + bytes([good[iv[0]] ^ iv[1]]) + good[iv[0] + 1:]),
        st.just(bytes([0xFE]) + good[1:]))  # a MAVLink 1 magic


@SETTINGS
@given(data=_mangled(), twice=st.booleans())
def test_any_datagram_parses_as_pymavlink_alone_parses_it(data: bytes, twice: bool) -> None:
    ref, fast = mav.MAVLink(Wire(), 1, 1), mav.MAVLink(Wire(), 1, 1)
    ref.robust_parsing = fast.robust_parsing = True
    for d in ([data, _setpoint(9)] if twice else [data]):
        want, got = parse_by_pymavlink(ref, d), parse_datagram(fast, d)
        assert (got.malformed, got.truncated, len(got.msgs)) == (
            want.malformed, want.truncated, len(want.msgs))
        for m1, m2 in zip(want.msgs, got.msgs, strict=True):
            assert m1.get_type() == m2.get_type()
            if m1.get_type() != "BAD_DATA":
                assert_same_message(m1, m2)
        assert _state(fast) == _state(ref)


def test_the_compiled_path_takes_what_it_can_and_leaves_the_rest_to_pymavlink() -> None:
    """One good packet: compiled; a bad CRC, two packets, a cut one: not (None)."""
    rx = mav.MAVLink(Wire(), 1, 1)
    good = _setpoint()
    assert parse_one(rx, good) is not None
    assert parse_one(rx, good[:-1] + bytes([good[-1] ^ 1])) is None
    assert parse_one(rx, good + good) is None
    assert parse_one(rx, good[:-3]) is None


def test_signed_packets_take_pymavlink_path_with_its_callback() -> None:
    key = bytes(range(32))
    a, b = _pair(17)
    for mv in (a, b):
        mv.signing.secret_key, mv.signing.sign_outgoing = key, True
        mv.signing.timestamp, mv.signing.link_id = 123456789, 3
    seen: list = []
    b.set_send_callback(lambda m: seen.append(m.get_msgbuf()))
    a.named_value_float_send(10, b"psidot_cmd", 0.5)
    Sender(b, on_packet=lambda buf: pytest.fail("signed: pymavlink sends it")
           ).named_value_float_send(10, b"psidot_cmd", 0.5)
    assert b.file.out == a.file.out and a.file.out[0][2] & mav.MAVLINK_IFLAG_SIGNED
    assert [bytes(x) for x in seen] == a.file.out
    # a signed packet is parsed by pymavlink (its signature checked), not by compiled code
    rx = mav.MAVLink(Wire(), 1, 1)
    assert parse_one(rx, a.file.out[0]) is None


def test_a_send_callback_without_on_packet_gets_pymavlinks_message() -> None:
    a, b = _pair(0)
    seen: list = []
    b.set_send_callback(lambda m: seen.append(m))
    a.heartbeat_send(12, 3, 1, 19, 3)
    Sender(b).heartbeat_send(12, 3, 1, 19, 3)
    assert b.file.out == a.file.out
    assert [m.get_type() for m in seen] == ["HEARTBEAT"] and seen[0].get_msgbuf() == a.file.out[0]


def test_a_bad_value_raises_as_pymavlink_and_sends_nothing() -> None:
    a, b = _pair(5)
    with pytest.raises(struct.error):
        a.heartbeat_send(256, 3, 1, 19, 3)
    with pytest.raises(struct.error):
        Sender(b).heartbeat_send(256, 3, 1, 19, 3)
    assert b.file.out == a.file.out == [] and b.seq == a.seq == 5
