"""Codecs over the CAN database: round trips, E2E protection, rejections by reason."""

from __future__ import annotations

import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from finhil.bus.codec import (
    REASONS,
    CodecError,
    Decoder,
    Encoder,
    _e2e_signals,
    _raw_limits,
    crc8_h2f,
    database,
    e2e_crc,
)

DB = database()
MESSAGES = [m.name for m in DB.messages]
PROTECTED = [m.name for m in DB.messages if _e2e_signals(m)[0] is not None]


def _raw_strategy(name: str):
    """Raw values over each signal's full range (within [min, max] where the DBC narrows it)."""
    m = DB.get_message_by_name(name)
    crc, _ = _e2e_signals(m)
    fields = {}
    for s in m.signals:
        if s.name == crc:
            continue
        lo, hi = _raw_limits(s)
        if s.minimum is not None:
            lo = max(lo, math.ceil((s.minimum - s.offset) / s.scale - 1e-9))
        if s.maximum is not None:
            hi = min(hi, math.floor((s.maximum - s.offset) / s.scale + 1e-9))
        fields[s.name] = st.integers(lo, hi)
    return st.fixed_dictionaries(fields)


def test_crc8_h2f_check_value():
    """AUTOSAR CRC8-H2F: the catalogue check value for "123456789" is 0xDF; empty input 0x00."""
    assert crc8_h2f(b"123456789") == 0xDF
    assert crc8_h2f(b"") == 0x00


def test_database_defines_the_required_frames():
    names = set(MESSAGES)
    assert {"SYNC", "SENS_RATES", "SENS_ATTITUDE", "SENS_DEPTH", "SENS_SPEED", "FIN_CMD",
            "FIN_STATUS", "FW_STATUS", "HB_PLANT", "HB_FIRMWARE"} <= names
    assert DB.get_message_by_name("SYNC").frame_id == 0x080  # CANopen SYNC
    for name, node in (("HB_PLANT", 1), ("HB_FIRMWARE", 2), ("HB_SERVO", 3)):
        assert DB.get_message_by_name(name).frame_id == 0x700 + node  # CANopen heartbeat
    assert any(n.startswith("DIAG_") for n in names)
    for m in DB.messages:
        event = m.dbc.attributes.get("GenMsgSendType")
        if event is not None and event.value == 1:  # "Event": sent when something happens
            assert not m.cycle_time, f"{m.name} is event-driven and has a cycle time"
        else:
            assert m.cycle_time, f"{m.name} has no GenMsgCycleTime"
        assert m.senders, f"{m.name} has no sender"
        for s in m.signals:
            assert s.comment, f"{m.name}.{s.name} has no reasoning comment"
    for name in ("SYNC", "SENS_RATES", "SENS_ATTITUDE", "SENS_DEPTH", "SENS_SPEED", "FIN_CMD",
                 "FIN_STATUS", "FW_STATUS"):
        assert name in PROTECTED  # every safety-relevant frame carries a CRC and a counter


@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_raw_round_trip_every_frame(name, data):
    """encode → decode returns the raw values, for every frame over its full ranges."""
    values = data.draw(_raw_strategy(name))
    msg = Encoder().encode(name, values, raw=True)
    got = Decoder().decode(msg)
    assert got is not None and got.name == name
    for k, v in values.items():
        assert got.raw[k] == v


@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_physical_round_trip_within_half_lsb(name, data):
    """Physical values within the signal ranges come back to within half an LSB."""
    m = DB.get_message_by_name(name)
    crc, ctr = _e2e_signals(m)
    values = {}
    for s in m.signals:
        if s.name in (crc, ctr):
            continue
        lo = s.minimum if s.minimum is not None else _raw_limits(s)[0] * s.scale
        hi = s.maximum if s.maximum is not None else _raw_limits(s)[1] * s.scale
        values[s.name] = data.draw(st.floats(lo, hi, allow_nan=False))
    if ctr is not None:
        values[ctr] = 0
    got = Decoder().decode(Encoder().encode(name, values))
    assert got is not None
    for s in m.signals:
        if s.name in values and s.name not in (crc, ctr):
            assert abs(got.signals[s.name] - values[s.name]) <= s.scale / 2 + 1e-12


@pytest.mark.parametrize("name", PROTECTED)
@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_any_single_corrupted_byte_is_caught(name, data):
    """CRC-8 detects every burst of ≤ 8 bits: any one corrupted byte is rejected."""
    values = data.draw(_raw_strategy(name))
    msg = Encoder().encode(name, values, raw=True)
    i = data.draw(st.integers(0, len(msg.data) - 1))
    x = data.draw(st.integers(1, 255))
    bad = bytearray(msg.data)
    bad[i] ^= x
    dec = Decoder()
    frame = can.Message(arbitration_id=msg.arbitration_id, data=bytes(bad),
                        is_extended_id=False)
    assert dec.decode(frame) is None
    assert dec.rejected["crc_mismatch"] == 1


def test_frame_on_the_wrong_id_fails_its_crc():
    """The ID is the E2E data ID: the same payload under another protected ID is rejected."""
    enc, dec = Encoder(), Decoder()
    msg = enc.encode("SENS_RATES", {"P": 0.01, "Q": 0.0, "R": 0.0})
    moved = can.Message(arbitration_id=DB.get_message_by_name("SENS_SPEED").frame_id,
                        data=msg.data, is_extended_id=False)
    assert dec.decode(moved) is None and dec.rejected["crc_mismatch"] == 1
    assert e2e_crc(DB.get_message_by_name("SENS_RATES").frame_id, msg.data) == msg.data[0]


def test_rejections_are_counted_by_reason():
    enc, dec = Encoder(), Decoder()
    good = enc.encode("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.0})
    assert dec.decode(good) is not None
    # repeated counter: the same frame again
    assert dec.decode(good) is None
    # skipped counter: one frame lost (max delta 1 for the 4-bit alive counters)
    enc.encode("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.0})
    assert dec.decode(enc.encode("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.0})) is None
    # ... and the decoder resynchronizes: the next one is accepted
    assert dec.decode(enc.encode("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.0})) is not None
    # unknown ID
    assert dec.decode(can.Message(arbitration_id=0x123, data=b"\0" * 8,
                                  is_extended_id=False)) is None
    # an extended frame with a known number is another ID
    assert dec.decode(can.Message(arbitration_id=good.arbitration_id, data=good.data,
                                  is_extended_id=True)) is None
    # wrong DLC
    assert dec.decode(can.Message(arbitration_id=good.arbitration_id, data=good.data[:6],
                                  is_extended_id=False)) is None
    # out-of-range signal: FW_STATUS.State 7 is outside [0, 3] (valid CRC and counter)
    bad = Encoder().encode("FW_STATUS", {"State": 7, "Faults": 0, "SatState": 0, "SatRate": 0,
                                         "SatPos": 0, "StepTimeUs": 1}, raw=True)
    assert dec.decode(bad) is None
    # malformed: a remote frame
    assert dec.decode(can.Message(arbitration_id=good.arbitration_id, is_remote_frame=True,
                                  is_extended_id=False)) is None
    assert dict(dec.rejected) == {"unknown_id": 2, "wrong_dlc": 1, "crc_mismatch": 0,
                                  "counter_repeated": 1, "counter_skipped": 1,
                                  "out_of_range": 1, "malformed": 1}
    assert set(dec.rejected) == set(REASONS)


def test_tick_counters_may_jump_forward_but_not_repeat():
    """FIN_CMD answers carry the tick: a lost SYNC makes the tick jump (accepted, up to the
    DBC's E2EMaxDeltaCounter of 127); a repeat is a stale duplicate (rejected)."""
    enc, dec = Encoder(), Decoder()
    cmd = {"Stern": 0.0, "Rudder": 0.0, "Sail": 0.0}
    assert dec.decode(enc.encode("FIN_CMD", {"Tick": 10, **cmd})) is not None
    assert dec.decode(enc.encode("FIN_CMD", {"Tick": 13, **cmd})) is not None
    assert dec.decode(enc.encode("FIN_CMD", {"Tick": 13, **cmd})) is None
    assert dec.rejected["counter_repeated"] == 1
    assert dec.decode(enc.encode("FIN_CMD", {"Tick": 13 + 128, **cmd})) is None  # a jump > 127
    assert dec.rejected["counter_skipped"] == 1


def test_decoder_never_raises_on_garbage():
    dec = Decoder()
    for data in (b"", b"\xff" * 8, bytes(range(8))):
        for arb in sorted({m.frame_id for m in DB.messages} | {0x6E0, 0x7FF}):  # + unknown
            dec.decode(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
    assert dec.rejected_total > 0


def test_node_ignores_frames_it_does_not_read():
    """The firmware reads no diagnostic truth: those are ignored, not rejections."""
    dec = Decoder(accept={"SYNC", "SENS_RATES"})
    diag = Encoder().encode("DIAG_POS_XY", {"X": 1.0, "Y": 2.0})
    assert dec.decode(diag) is None
    assert dec.ignored == 1 and dec.rejected_total == 0


def test_encoder_refuses_nan_and_counts_clamps():
    enc = Encoder()
    with pytest.raises(CodecError, match="non-finite"):
        enc.encode("SENS_RATES", {"P": float("nan"), "Q": 0.0, "R": 0.0})
    with pytest.raises(CodecError, match="outside"):
        enc.encode("SENS_RATES", {"P": 1.0, "Q": 0.0, "R": 0.0})
    msg = enc.encode("SENS_RATES", {"P": 1.0, "Q": -9.0, "R": 0.0}, clamp=True)
    assert enc.clamped["SENS_RATES.P"] == 1 and enc.clamped["SENS_RATES.Q"] == 1
    got = Decoder().decode(msg)
    assert got.signals["P"] == pytest.approx(0.25, abs=1e-4)  # clamped to the range, visibly
    with pytest.raises(CodecError, match="no message"):
        enc.encode("NOPE", {})


@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_compiled_layout_packs_exactly_as_cantools(name, data):
    """Our fast shift-and-mask packers are the DBC's bits: cantools encodes and decodes the
    same raw values to and from the same bytes."""
    from finhil.bus.codec import layouts, pack, unpack

    m = DB.get_message_by_name(name)
    lay = layouts()[name]
    raw = data.draw(_raw_strategy(name))
    crc, _ = _e2e_signals(m)
    if crc:
        raw[crc] = data.draw(st.integers(0, 255))
    ours = pack(lay, raw)
    assert ours == bytes(m.encode(raw, scaling=False, strict=False))
    assert unpack(lay, ours) == {k: int(v) for k, v in
                                 m.decode(ours, scaling=False, decode_choices=False).items()}
