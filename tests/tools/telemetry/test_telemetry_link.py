"""The telemetry tap's ear on the operator link (issue 9 §1): tlog records → commanded values,
the ground station's inputs, link counters and events; the ordering of link packets among bus
frames; following another process's tlog; and the firmware's MAVLink endpoint feeding the tap.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("RERUN_ANALYTICS", "0")
from mavlink_support import encoder as mavlink_encoder
from pymavlink.dialects.v20 import ardupilotmega as mav
from recording_support import period_traffic, read_recording

from finhil.bus.codec import Encoder
from finhil.tools.telemetry.link import (
    GCS_SILENT_S,
    STAMP,
    LinkModel,
    TlogFollower,
    split_records,
)
from finhil.tools.telemetry.model import LINK_WAIT_S, TelemetryModel
from finhil.tools.telemetry.tap import TelemetryTap

DEG = 180.0 / math.pi
SETPOINT_MASK = 0x007 | 0x008 | 0x010 | 0x1C0 | 0x400  # only vz and yaw_rate


def encoder(sysid: int, key: bytes | None = None) -> mav.MAVLink:
    return mavlink_encoder(sysid, 1, key, timestamp=1)


VEHICLE, GCS = encoder(1), encoder(255)


def record(enc: mav.MAVLink, msg, wall_s: float = 1000.0) -> bytes:
    """A tlog record: 8-byte big-endian µs + the packet."""
    return STAMP.pack(round(wall_s * 1e6)) + bytes(msg.pack(enc))


def sys_time(ms: int) -> bytes:
    return record(VEHICLE, mav.MAVLink_system_time_message(0, ms))


def cmd(name: str, ms: int, value: float) -> bytes:
    return record(VEHICLE, mav.MAVLink_named_value_float_message(ms, f"{name}_cmd".encode(),
                                                                  value))


def setpoint(rate: float, vz: float, mask: int = SETPOINT_MASK) -> bytes:
    return record(GCS, mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, 0, 0, vz, 0, 0, 0, 0, rate))


def heartbeat(enc: mav.MAVLink, kind: int) -> bytes:
    return record(enc, mav.MAVLink_heartbeat_message(kind, 0, 0, 0, 0, 3))


# ------------------------------------------------------------------------------ records
packets = st.one_of(
    st.builds(lambda ms, v: cmd("psidot", ms, v), st.integers(0, 2**32 - 1),
              st.floats(-10, 10, width=32)),
    st.builds(sys_time, st.integers(0, 2**32 - 1)),
    st.builds(lambda t: record(encoder(1, b"k" * 32), mav.MAVLink_statustext_message(
        4, t.encode())), st.text("abc xyz", max_size=50)),
    st.builds(lambda x: record(GCS, mav.MAVLink_manual_control_message(1, x, 0, 500, -x, 0)),
              st.integers(-1000, 1000)),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(packets, min_size=1, max_size=20), st.data())
def test_split_records_finds_every_record_however_the_bytes_arrive(recs, data) -> None:
    """A follower reads a tlog in arbitrary pieces: the records come out whole, in order,
    signed ones included (their 13-byte signature is part of the length)."""
    blob = b"".join(recs)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(blob)), max_size=6)))
    got, rest = [], b""
    for a, b in zip([0, *cuts], [*cuts, len(blob)], strict=True):
        out, rest, skipped = split_records(rest + blob[a:b])
        got += out
        assert skipped == 0
    assert got == recs and rest == b""


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_split_records_accounts_for_every_byte_of_garbage(blob: bytes) -> None:
    out, rest, skipped = split_records(blob)
    assert sum(map(len, out)) + len(rest) + skipped == len(blob)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=80))
def test_garbage_records_are_counted_never_raised(blob: bytes) -> None:
    m = LinkModel(0.1)
    m.feed(blob)
    m.feed(cmd("zdot", 0, 0.5))  # a good one after it still counts
    assert m.command_at("zdot", 0.0) == 0.5
    assert m.counts["undecodable"] <= 1


def test_a_record_with_a_broken_crc_is_undecodable() -> None:
    r = bytearray(cmd("psidot", 100, 0.01))
    r[-1] ^= 0xFF
    m = LinkModel(0.1)
    m.feed(bytes(r))
    assert m.counts["undecodable"] == 1 and m.schedule == {}


# ------------------------------------------------------------------------------ the model
def test_commands_setpoints_and_packet_counts() -> None:
    """Commands hold from the step they act on; a setpoint polled after SYSTEM_TIME(k) acts at
    k + 1; SYS_STATUS closes a row of packets each way and the vehicle's rejection count."""
    m = LinkModel(0.1)
    m.feed(heartbeat(VEHICLE, mav.MAV_TYPE_SUBMARINE))
    m.feed(sys_time(0))
    m.feed(cmd("psidot", 0, -0.01))
    m.feed(sys_time(100))
    m.feed(setpoint(0.02, 1.5))  # polled before step 2
    m.feed(sys_time(200))
    m.feed(cmd("psidot", 200, 0.02))
    m.feed(cmd("zdot", 200, 1.5))
    m.feed(record(VEHICLE, mav.MAVLink_sys_status_message(0, 0, 0, 0, 0, -1, -1, 0, 7, 0,
                                                          0, 0, 0)))
    assert m.command_at("psidot", 0.0) == pytest.approx(-0.01)
    assert m.command_at("psidot", 0.19) == pytest.approx(-0.01)
    assert m.command_at("psidot", 0.2) == pytest.approx(0.02)
    assert m.command_at("zdot", 0.1) is None and m.command_at("zdot", 5.0) == 1.5
    rows, _ = m.drain()
    sp = [r for r in rows if r.path == "link/setpoint"]
    assert [(r.sim_s, r.values) for r in sp] == [(pytest.approx(0.2),
                                                  (pytest.approx(0.02 * DEG), 1.5))]
    (pk,) = [r for r in rows if r.path == "link/packets"]
    assert pk.values == (8.0, 1.0, 7.0, 0.0)  # 8 from the vehicle incl. SYS_STATUS, 1 from GCS
    assert pk.wall_s == 1000.0


def test_masked_setpoint_fields_are_nan() -> None:
    m = LinkModel(0.1)
    m.feed(setpoint(0.0, 2.0, SETPOINT_MASK | 0x800))  # yaw rate ignored
    (r,) = m.drain()[0]
    assert math.isnan(r.values[0]) and r.values[1] == 2.0


def test_events_text_commands_acks_and_the_operator_heartbeat() -> None:
    m = LinkModel(0.1)
    m.feed(heartbeat(VEHICLE, mav.MAV_TYPE_SUBMARINE))
    m.feed(sys_time(0))
    m.feed(heartbeat(GCS, mav.MAV_TYPE_GCS))
    m.feed(record(GCS, mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)))
    m.feed(record(VEHICLE, mav.MAVLink_command_ack_message(
        mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_DENIED)))
    m.feed(record(GCS, mav.MAVLink_param_set_message(1, 1, b"OP_TIMEOUT_S", 2.5, 9)))
    m.feed(record(VEHICLE, mav.MAVLink_statustext_message(mav.MAV_SEVERITY_CRITICAL,
                                                          b"FAILSAFE: sync lost")))
    m.feed(record(VEHICLE, mav.MAVLink_statustext_message(mav.MAV_SEVERITY_WARNING,
                                                          b"clamped")))
    for ms in range(100, round((GCS_SILENT_S + 1.0) * 1000), 100):
        m.feed(sys_time(ms))
    m.feed(heartbeat(GCS, mav.MAV_TYPE_GCS))
    ev = [(round(e.sim_s, 3), e.level, e.text) for e in m.drain()[1]]
    assert ev[:5] == [
        (0.1, "INFO", "operator link: ground station (system 255) heard"),
        (0.1, "INFO", "operator commands COMPONENT_ARM_DISARM (arm)"),
        (0.0, "WARN", "vehicle answers COMPONENT_ARM_DISARM: DENIED"),
        (0.1, "INFO", "operator sets OP_TIMEOUT_S = 2.5"),
        (0.0, "ERROR", "vehicle says: FAILSAFE: sync lost")]
    assert ev[5] == (0.0, "WARN", "vehicle says: clamped")
    silent = [e for e in ev if "no ground-station heartbeat" in e[2]]
    assert len(silent) == 1 and silent[0][0] == pytest.approx(0.1 + GCS_SILENT_S + 0.1)
    assert ev[-1][2] == "operator link: ground-station heartbeat back"


def test_a_third_systems_packets_are_counted_not_plotted() -> None:
    """Only the ground station (system 255) commands the vehicle: a setpoint from system 7 is
    no operator row; it is counted and named once in the log."""
    m = LinkModel(0.1)
    stranger = encoder(7)
    msg = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, SETPOINT_MASK, 0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0.1)
    for _ in range(3):
        m.feed(record(stranger, msg))
    m.feed(setpoint(0.02, 0.5))
    rows, events = m.drain()
    assert [r.values for r in rows] == [(pytest.approx(0.02 * DEG), 0.5)]
    assert m.counts["other_source"] == 3 and m.counts["from_gcs"] == 1
    assert [e.text for e in events] == [
        "operator link: packets from system 7, neither the vehicle nor the ground station"]


def test_the_vehicle_is_learned_once() -> None:
    """A third system announcing itself as a submarine does not become "the vehicle": the real
    one's reports stay the commanded values."""
    m = LinkModel(0.1)
    m.feed(heartbeat(VEHICLE, mav.MAV_TYPE_SUBMARINE))
    m.feed(cmd("psidot", 0, 0.02))
    impostor = encoder(7)
    m.feed(record(impostor, mav.MAVLink_heartbeat_message(mav.MAV_TYPE_SUBMARINE, 3, 0, 0, 4,
                                                          3)))
    m.feed(record(impostor, mav.MAVLink_named_value_float_message(100, b"psidot_cmd", 99.0)))
    assert m.vehicle == 1 and m.command_at("psidot", 5.0) == pytest.approx(0.02)
    assert m.counts["other_source"] == 2


def test_setpoints_the_vehicle_refuses_make_no_rows() -> None:
    """Another target, a mask asking for position control, an infinite value: counted, no row
    (the vehicle refuses them too); an unknown message id is undecodable, not a stranger."""
    m = LinkModel(0.1)
    other = mav.MAVLink_set_position_target_local_ned_message(
        0, 9, 1, mav.MAV_FRAME_LOCAL_NED, SETPOINT_MASK, 0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0.1)
    m.feed(record(GCS, other))
    m.feed(setpoint(0.01, 1.0, mask=SETPOINT_MASK & ~0x007))  # position bits used
    m.feed(setpoint(0.01, math.inf))
    m.feed(setpoint(math.nan, 1.0))
    m.feed(record(GCS, mav.MAVLink_manual_control_message(9, 0, 0, 500, 0, 0)))
    assert m.drain() == ([], [])
    assert m.counts["setpoint_refused"] == 4 and m.counts["manual_refused"] == 1
    unknown = bytearray(sys_time(0))
    unknown[STAMP.size + 7] = 0x39  # message id 12345: not in the dialect (CRC left as is)
    unknown[STAMP.size + 8] = 0x30
    m.feed(bytes(unknown))
    assert m.counts["undecodable"] == 1 and not m.counts["other_source"]


any_float = st.floats(width=32, allow_nan=True, allow_infinity=True)
int16 = st.integers(-32768, 32767)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.one_of(
    st.builds(lambda ms, name, v: mav.MAVLink_named_value_float_message(ms, name, v),
              st.integers(0, 2**32 - 1), st.binary(max_size=10), any_float),
    st.builds(lambda mask, tgt, vz, yr: mav.MAVLink_set_position_target_local_ned_message(
        0, tgt, 1, 1, mask, 0, 0, 0, 0, 0, vz, 0, 0, 0, 0, yr),
        st.integers(0, 0xFFFF), st.integers(0, 255), any_float, any_float),
    st.builds(lambda t, x, y, z, r: mav.MAVLink_manual_control_message(t, x, y, z, r, 0),
              st.integers(0, 255), int16, int16, int16, int16),
    st.builds(lambda c, p1, p2: mav.MAVLink_command_long_message(1, 1, c, 0, p1, p2, 0, 0, 0,
                                                                 0, 0),
              st.integers(0, 0xFFFF), any_float, any_float),
    st.builds(lambda sev, txt: mav.MAVLink_statustext_message(sev, txt), st.integers(0, 255),
              st.binary(max_size=50)),
    st.builds(lambda c, r: mav.MAVLink_command_ack_message(c, r), st.integers(0, 0xFFFF),
              st.integers(0, 255)),
    st.builds(lambda name, v: mav.MAVLink_param_set_message(1, 1, name, v, 9),
              st.binary(max_size=16), any_float),
    st.builds(lambda e: mav.MAVLink_sys_status_message(0, 0, 0, 0, 0, -1, -1, 0, e, 0, 0, 0, 0),
              st.integers(0, 0xFFFF)),
    st.builds(lambda ms: mav.MAVLink_system_time_message(0, ms), st.integers(0, 2**32 - 1)),
), max_size=12), st.lists(st.sampled_from([1, 255, 7]), min_size=12, max_size=12))
def test_well_formed_packets_with_any_fields_never_raise_and_rows_stay_finite(msgs, srcs) -> None:
    """Packets that pass the parser (right CRC) with any field values — NaN and ±inf floats,
    odd names, unknown commands and severities — from the vehicle, the ground station or a third
    system: the model never raises, and its rows and command schedule hold finite values only
    (a masked-out setpoint field is NaN by design)."""
    m = LinkModel(0.1)
    m.feed(heartbeat(VEHICLE, mav.MAV_TYPE_SUBMARINE))
    for msg, src in zip(msgs, srcs, strict=False):
        m.feed(record(encoder(src), msg))
    for sched in m.schedule.values():
        assert all(math.isfinite(v) for _t, v in sched)
    rows, events = m.drain()
    for r in rows:
        vals = [v for v in r.values if not math.isnan(v)] if r.path == "link/setpoint" else r.values
        assert all(math.isfinite(v) for v in vals), r
        assert math.isfinite(r.sim_s)
    assert all(isinstance(e.text, str) for e in events)


def test_a_magic_byte_in_a_stamp_does_not_swallow_records() -> None:
    """After one byte of garbage a stamp whose low byte is 0xFD looks like a packet start; the
    checksum tells: both records come back, the garbage byte counted."""
    r1 = STAMP.pack(0x0006_1234_5678_9AFD) + bytes(
        mav.MAVLink_system_time_message(0, 1).pack(VEHICLE))
    r2 = sys_time(2)
    out, rest, skipped = split_records(b"\x00" + r1 + r2)
    assert out == [r1, r2] and rest == b"" and skipped == 1


def test_a_signed_link_is_read_without_its_key() -> None:
    """The tap listens; it does not authenticate (the vehicle does, and counts)."""
    m = LinkModel(0.1)
    m.feed(record(encoder(1, b"s" * 32), mav.MAVLink_named_value_float_message(
        0, b"theta_cmd", 0.05)))
    assert m.command_at("theta", 1.0) == pytest.approx(0.05) and not m.counts["undecodable"]


# ------------------------------------------------------------------------------ with the bus
def _feed_periods(model: TelemetryModel, enc: Encoder, ticks, wall=lambda k: 0.0) -> None:
    for k in ticks:
        for msg in period_traffic(enc, k):
            model.feed(msg, wall(k))


def test_periods_wait_for_the_links_report_of_their_command() -> None:
    """A followed tlog (not in order with the frames): a period's commands are taken once the
    link has reported a later period (SYSTEM_TIME(k) precedes period k's own reports), so a
    report that comes after the bus frames still lands in its period; without reports a period
    waits LINK_WAIT_S of wall time."""
    enc = Encoder()
    m = TelemetryModel()
    m.set_commands(0.0, {"psidot": 0.5, "zdot": 0.0})  # a scenario-like fallback
    m.feed_mavlink(sys_time(0), in_order=False)
    m.feed_mavlink(cmd("psidot", 0, 0.01), in_order=False)
    _feed_periods(m, enc, range(4), wall=float)  # periods 0..2 closed (3 open), 1 s apart
    assert m.finished == 0  # SYSTEM_TIME(0) alone does not cover period 0
    m.feed_mavlink(sys_time(100), in_order=False)
    assert m.finished == 1
    m.feed_mavlink(sys_time(200), in_order=False)
    m.feed_mavlink(cmd("psidot", 200, 0.03), in_order=False)  # after the bus closed period 2
    assert m.finished == 2  # period 2 waits for the next SYSTEM_TIME
    m.feed_mavlink(sys_time(300), in_order=False)
    assert m.finished == 3
    periods, _ = m.drain()
    assert [p.commands["psidot"] for p in periods] == pytest.approx([0.01, 0.01, 0.03])
    assert periods[0].commands["zdot"] == 0.0  # not on the link: the fallback
    assert LINK_WAIT_S == 3.0
    _feed_periods(m, enc, range(4, 11), wall=float)  # the link falls silent; 9 the newest
    assert m.finished == 3  # periods 3, 4, 5: more than 3 s of wall time before period 9
    m.finish()
    assert m.finished == len(m._periods)  # at the end every period goes


def test_packets_in_order_with_the_frames_take_the_open_periods_time() -> None:
    """In one process the vehicle hands its packets over between the bus frames: a setpoint
    polled after SYNC(k) acts at step k, a SYS_STATUS row belongs to period k — no SYSTEM_TIME
    needed (lockstep runs send it once a second)."""
    enc = Encoder()
    m = TelemetryModel()
    _feed_periods(m, enc, range(3))  # period 2 open
    m.feed_mavlink(setpoint(0.01, 0.2))
    m.feed_mavlink(record(VEHICLE, mav.MAVLink_sys_status_message(0, 0, 0, 0, 0, -1, -1, 0, 0,
                                                                  0, 0, 0, 0)))
    _feed_periods(m, enc, range(3, 5))
    rows = m.drain_link()
    assert [(r.path, round(r.sim_s, 6)) for r in rows] == [("link/setpoint", 0.2),
                                                            ("link/packets", 0.2)]
    assert m.finished == 4  # every closed period is covered: nothing waits


def test_the_tap_orders_link_packets_among_frames_through_its_worker(tmp_path: Path) -> None:
    """Front end → worker process → recording: the link packets keep their places among the
    frames (a setpoint handed over after SYNC(k) is period k's row), and the commanded series
    follows the command reports."""
    tap = TelemetryTap(tmp_path / "t.rrd", commanded=("psidot", "zdot"), chunk_steps=8)
    enc = Encoder()
    for k in range(30):
        tap.on_mavlink(sys_time(100 * (k - 1)) if k else sys_time(0))
        if k in (0, 10, 20):
            tap.on_mavlink(cmd("psidot", 100 * k, 0.001 * (k + 1)))
            tap.on_mavlink(cmd("zdot", 100 * k, -0.1 * k))
        for msg in period_traffic(enc, k):
            tap.on_message_received(msg)
        if k in (5, 17):
            tap.on_mavlink(setpoint(0.001 * k, 0.1 * k))
    tap.on_mavlink(sys_time(2900))
    stats = tap.stop()
    assert stats["periods"] == 30 and stats["link"]["commanded"] == ["psidot", "zdot"]
    rec = read_recording(tmp_path / "t.rrd")
    rows = dict(zip(rec["/heading/psidot_deg_s#Scalars:scalars"]["tick"],
                    rec["/heading/psidot_deg_s#Scalars:scalars"]["values"], strict=True))
    want = {k: 0.001 * (1 if k < 10 else 11 if k < 20 else 21) * DEG for k in range(30)}
    assert {k: v[0] for k, v in rows.items()} == pytest.approx(want, rel=1e-6)
    zrows = dict(zip(rec["/depth/zdot_m_s#Scalars:scalars"]["tick"],
                     rec["/depth/zdot_m_s#Scalars:scalars"]["values"], strict=True))
    assert zrows[15][0] == pytest.approx(-1.0, rel=1e-6)
    sp = rec["/link/setpoint#Scalars:scalars"]
    assert sp["tick"] == [5, 17]
    assert sp["values"] == [pytest.approx([0.005 * DEG, 0.5]), pytest.approx([0.017 * DEG, 1.7])]


# ------------------------------------------------------------------------------ a tlog follower
def test_the_follower_delivers_what_another_process_appends(tmp_path: Path) -> None:
    path = tmp_path / "mavlink.tlog"
    old = cmd("psidot", 0, 9.0)
    path.write_bytes(old)  # an older run's traffic: not this one's
    got: list[bytes] = []
    f = TlogFollower(path, got.append, poll_s=0.01)
    recs = [cmd("psidot", 100 * k, 0.01 * k) for k in range(50)]
    blob = b"".join(recs)
    with path.open("ab") as out:
        for i in range(0, len(blob), 37):  # pieces that cut records anywhere
            out.write(blob[i:i + 37])
            out.flush()
            if i % 370 == 0:
                time.sleep(0.02)
    f.stop()
    assert got == recs


def test_the_follower_waits_for_a_file_that_is_not_there_yet(tmp_path: Path) -> None:
    path = tmp_path / "later.tlog"
    got: list[bytes] = []
    f = TlogFollower(path, got.append, poll_s=0.01)
    path.write_bytes(sys_time(0) + sys_time(100)[:5])
    f.stop()
    assert got == [sys_time(0)]


# ------------------------------------------------------------------------------ the vehicle
@pytest.fixture(scope="module")
def img(tmp_path_factory: pytest.TempPathFactory):
    from mavlink_support import shared_image

    from finhil.firmware_sim.image import load

    return load(shared_image(tmp_path_factory))


def test_the_vehicle_hands_every_packet_to_its_monitor(img, tmp_path: Path) -> None:
    """MavlinkVehicle(monitor=...) gets exactly the tlog's records; through a LinkModel the
    commanded values are the ones the firmware took: clamped to the envelope at the step that
    took the setpoint, zero after the operator is lost; rejected packets reach SYS_STATUS."""
    from mavlink_support import Rig

    from finhil.firmware_sim.mavlink_link import LINK_REJECTIONS

    seen: list[bytes] = []
    rig = Rig(img, tlog=tmp_path / "v.tlog", monitor=seen.append)
    model = LinkModel(0.1)
    try:
        rig.step(2)
        g = rig.gcs.mav
        rig.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, 8, 0, 0, 4, 3))
        g.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        rig.poll_until(lambda: rig.count("rx_COMMAND_LONG") >= 1)
        rig.step(1)
        big = math.radians(rig.link.p.lim_rate_deg_s) * 2  # twice the envelope
        rig.send(mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, SETPOINT_MASK, 0, 0, 0, 0, 0, 0.5, 0, 0, 0, 0,
            big))
        took = rig.tick + 1
        rig.step(1)
        # a stranger's packet (system 7): rejected as wrong_source
        rig.write(bytes(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(encoder(7))),
                  "wrong_source")
        rig.step(round(rig.link.p.op_timeout_s * 10) + 12)  # the operator goes silent
    finally:
        rig.close()
    assert b"".join(seen) == (tmp_path / "v.tlog").read_bytes()
    for r in seen:
        model.feed(r)
    assert not model.counts["undecodable"]
    assert model.counts["other_source"] == 1  # the stranger, which the vehicle refused too
    lim = math.radians(rig.link.p.lim_rate_deg_s)
    assert model.command_at("psidot", (took - 1) * 0.1) != pytest.approx(lim)
    assert model.command_at("psidot", took * 0.1) == pytest.approx(lim, rel=1e-6)
    assert model.command_at("zdot", took * 0.1) == pytest.approx(0.5, rel=1e-6)
    assert model.command_at("psidot", rig.tick * 0.1) == 0.0  # the failsafe holds course
    rows = [r for r in model.drain()[0] if r.path == "link/packets"]
    assert rows[-1].values[2] == sum(rig.link.counts[k] for k in LINK_REJECTIONS) >= 1


def test_sys_status_errors_comm_saturates(img) -> None:
    from mavlink_support import Rig

    seen: list[bytes] = []
    rig = Rig(img, monitor=seen.append)
    try:
        rig.link.counts["malformed"] = 70_000
        rig.step(10)
    finally:
        rig.close()
    model = LinkModel(0.1)
    for r in seen:
        model.feed(r)
    (row,) = [r for r in model.drain()[0] if r.path == "link/packets"]
    assert row.values[2] == 0xFFFF

