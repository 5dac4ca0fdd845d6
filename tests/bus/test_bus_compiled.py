"""The compiled frame codecs (issue 21 §1): bit for bit what cantools packs and unpacks, and the
same bytes, values, clamps, counts, errors and rejections as the generic reference encoder and
decoder, for every frame of bus/finhil.dbc (property tests, hypothesis)."""

from __future__ import annotations

import math

import can
import pytest
from codec_support import compiled_crc, compiled_physical, compiled_unpack
from hypothesis import given, settings
from hypothesis import strategies as st

from finhil.bus.codec import (
    CodecError,
    Decoder,
    Encoder,
    _raw_limits,
    compile_codec,
    database,
    e2e_crc,
    layouts,
    wire_message,
)

DB = database()
MESSAGES = [m.name for m in DB.messages]


def _raw_values(name: str, data) -> dict[str, int]:
    """Raw counts over each signal's whole bit range (the CRC byte included)."""
    m = DB.get_message_by_name(name)
    return {s.name: data.draw(st.integers(*_raw_limits(s))) for s in m.signals}


@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_compiled_unpack_and_physical_are_cantools(name, data):
    """Any payload: the compiled unpacker gives cantools' raw values, the physical values are
    cantools' scaled ones, and a protected frame's CRC is the E2E CRC of its bytes."""
    m = DB.get_message_by_name(name)
    lay = layouts()[name]
    payload = bytes(data.draw(st.binary(min_size=m.length, max_size=m.length)))
    word = int.from_bytes(payload, "little")
    raw = compiled_unpack(lay)(word)
    assert raw == {k: int(v) for k, v in
                   m.decode(payload, scaling=False, decode_choices=False).items()}
    phys = compiled_physical(lay)(raw)
    want = m.decode(payload, scaling=True, decode_choices=False)
    assert phys.keys() == want.keys()
    for k, v in want.items():
        assert phys[k] == v, k
    crc = compiled_crc(lay)
    assert (crc is None) == (lay.crc is None)
    if crc is not None:
        assert crc(word) == e2e_crc(m.frame_id, payload)


@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_compiled_raw_encoder_packs_as_cantools(name, data):
    """Raw counts in: the compiled encoder's bytes are cantools' for the same counts, with the
    E2E CRC in byte 0 of a protected frame."""
    m = DB.get_message_by_name(name)
    lay = layouts()[name]
    raw = _raw_values(name, data)
    values = {k: v for k, v in raw.items() if k != lay.crc}
    got = bytes(Encoder().encode(name, values, raw=True).data)
    if lay.crc is not None:
        raw[lay.crc] = 0
        body = bytes(m.encode(raw, scaling=False, strict=False))
        raw[lay.crc] = e2e_crc(m.frame_id, body)
    assert got == bytes(m.encode(raw, scaling=False, strict=False))


def _physical_values(name: str, data) -> dict[str, float]:
    """Physical values around and beyond each signal's range, with the edges, zeros, NaN and
    infinities among them; the counter left out (the encoder counts) or given."""
    m = DB.get_message_by_name(name)
    lay = layouts()[name]
    out: dict[str, float] = {}
    for s in m.signals:
        if s.name == lay.crc:
            continue
        if s.name == lay.counter and data.draw(st.booleans()):
            continue
        lo = s.minimum if s.minimum is not None else _raw_limits(s)[0] * s.scale
        hi = s.maximum if s.maximum is not None else _raw_limits(s)[1] * s.scale
        span = hi - lo
        out[s.name] = data.draw(st.one_of(
            st.floats(lo - 0.1 * span, hi + 0.1 * span, allow_nan=False),
            st.sampled_from([lo, hi, 0.0, -0.0, lo - s.scale / 2, hi + s.scale / 2]),
            st.sampled_from([math.nan, math.inf, -math.inf]),
            st.integers(math.floor(lo), math.ceil(hi))))
    return out


def _outcome(encode, name, values, raw, clamp):
    try:
        m = encode(name, values, raw=raw, clamp=clamp)
    except CodecError as exc:
        return ("error", str(exc))
    return ("frame", m.arbitration_id, m.is_extended_id, bytes(m.data), m.dlc)


@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=120, deadline=None)
@given(data=st.data())
def test_compiled_encoders_are_the_reference(name, data):
    """Physical and raw values, in range or not, clamped or refused: the compiled encoder and
    the reference give the same frames or the same errors, and count the same clamps and the
    same alive counters, frame after frame."""
    fast, ref = Encoder(), Encoder()
    for _ in range(3):
        values = _physical_values(name, data)
        raw = data.draw(st.booleans())
        if raw:
            values = {k: (int(v) if math.isfinite(v) else 0) for k, v in values.items()}
        clamp = data.draw(st.booleans())
        assert (_outcome(fast.encode, name, values, raw, clamp)
                == _outcome(ref.encode_reference, name, values, raw, clamp))
        assert fast.clamped == ref.clamped
        assert fast._counters == ref._counters


@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_compiled_decoder_is_the_reference(name, data):
    """Good frames, corrupted ones, wrong lengths, repeated and skipped counters, extended and
    remote frames, with and without physical values: the compiled decoder and the reference
    return equal frames and count the same rejections (by reason) and acceptances."""
    lay = layouts()[name]
    fast = Decoder(accept=set(data.draw(st.sets(st.sampled_from(MESSAGES))) | {name})
                   if data.draw(st.booleans()) else None, physical=data.draw(st.booleans()))
    ref = Decoder(accept=fast.accept, physical=fast.physical)
    enc = Encoder()
    for _ in range(6):
        kind = data.draw(st.sampled_from(["good", "good", "corrupt", "length", "repeat",
                                          "extended", "remote"]))
        values = {s.name: 0 for s in lay.signals if s.name not in (lay.crc, lay.counter)}
        msg = enc.encode(name, values, raw=True)
        payload = bytearray(msg.data)
        if kind == "corrupt":
            i = data.draw(st.integers(0, len(payload) - 1))
            payload[i] ^= data.draw(st.integers(1, 255))
        elif kind == "length":
            payload = payload + b"\0" if data.draw(st.booleans()) else payload[:-1]
        frame = can.Message(arbitration_id=lay.frame_id, data=bytes(payload),
                            is_extended_id=kind == "extended",
                            is_remote_frame=kind == "remote")
        copies = [frame, frame] if kind == "repeat" else [frame]
        for f in copies:
            assert fast.decode(f) == ref.decode_reference(f)
    assert fast.rejected == ref.rejected
    assert fast.accepted == ref.accepted
    assert fast.ignored == ref.ignored


@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=20, deadline=None)
@given(data=st.data())
def test_a_frames_own_encoder_is_encode(name, data):
    """`Encoder.encoder(name)` and `Encoder.encode(name, ...)` called in any interleaving: one
    alive counter, one clamp count, the reference's frames."""
    lay = layouts()[name]
    enc, ref = Encoder(), Encoder()
    raw = data.draw(st.booleans())
    own = enc.encoder(name, raw=raw)
    for i in range(4):
        values = {s.name: 0 for s in lay.signals if s.name not in (lay.crc, lay.counter)}
        if data.draw(st.booleans()):
            m = own(values, True, float(i))
        else:
            m = enc.encode(name, values, raw=raw, clamp=True, timestamp=float(i))
        want = ref.encode_reference(name, values, raw=raw, clamp=True, timestamp=float(i))
        assert m.equals(want) and m.timestamp == float(i)
    assert enc._counters == ref._counters and enc.clamped == ref.clamped
    with pytest.raises(CodecError, match="no message"):
        enc.encoder("NO_SUCH_FRAME")


def test_wire_message_is_what_the_keyword_constructor_makes():
    a = wire_message(0x181, b"\x01\x02", False, 12.5)
    b = can.Message(timestamp=12.5, arbitration_id=0x181, data=b"\x01\x02",
                    is_extended_id=False)
    for slot in ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame",
                 "is_error_frame", "channel", "dlc", "data", "is_fd", "is_rx",
                 "bitrate_switch", "error_state_indicator"):
        assert getattr(a, slot) == getattr(b, slot), slot
    assert isinstance(a.data, bytearray) and a.equals(b)


def test_generated_source_is_kept_for_reading():
    c = compile_codec(layouts()["SENS_RATES"])
    assert "def decode(msg, last, rejected, accepted)" in c.decode.__source__
    assert "_T0[" in c.decode.__source__ and "_T0[" in c.decode_raw.__source__
    assert " * " in c.decode.__source__ and " * " not in c.decode_raw.__source__
