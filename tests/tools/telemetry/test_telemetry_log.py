"""The tap following the run's candump log (issue 21 §1, §2): fed the log's batches instead of
one call per frame, in the caller's process or through the worker, it records what the
per-frame listener records — the same periods, rejections, operator-link packets in their
places among the frames, and rows."""

from __future__ import annotations

import os
from pathlib import Path

import can
import pytest
from recording_support import period_traffic, read_recording

from finhil.bus.codec import Encoder
from finhil.bus.transport import CandumpLog
from finhil.tools.telemetry.frames import parse_candump
from finhil.tools.telemetry.link import STAMP
from finhil.tools.telemetry.tap import TelemetryTap

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav

PERIODS = 40


def _vehicle() -> mav.MAVLink:
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    m.WIRE_PROTOCOL_VERSION = "2.0"
    return m


def _traffic():
    """Per period: (frames in bus order, link records to hand over after the k-th frame),
    with a garbled frame now and then."""
    enc, link = Encoder(), _vehicle()
    out = []
    for tick in range(PERIODS):
        frames = period_traffic(enc, tick, answer=tick % 7 != 3, fins=(0.01 * (tick % 5),
                                                                        0.0, -0.02))
        if tick % 9 == 4:
            frames.insert(2, can.Message(arbitration_id=0x7FF, data=b"\x00" * 8,
                                         is_extended_id=False, timestamp=tick * 0.1))
        records = [(len(frames) - 2, STAMP.pack(round(tick * 1e5)) + bytes(
            mav.MAVLink_system_time_message(0, tick * 100).pack(link)))]
        if tick % 3 == 0:
            records.append((len(frames), STAMP.pack(round(tick * 1e5)) + bytes(
                mav.MAVLink_named_value_float_message(tick * 100, b"psidot_cmd",
                                                      0.001 * tick).pack(link))))
        out.append((frames, records))
    return out


def _feed_per_frame(tap: TelemetryTap) -> None:
    for frames, records in _traffic():
        for i, m in enumerate(frames):
            for k, rec in records:
                if k == i:
                    tap.on_mavlink(rec)
            tap.on_message_received(m)
        for k, rec in records:
            if k == len(frames):
                tap.on_mavlink(rec)


def _feed_following(tap: TelemetryTap, path: Path, batch: int) -> None:
    log = CandumpLog(path, followers=[tap], batch_frames=batch, max_delay_s=3600)
    for frames, records in _traffic():
        for i, m in enumerate(frames):
            for k, rec in records:
                if k == i:
                    tap.on_mavlink(rec)
            log.log_frame(m.timestamp, m, m.is_rx)
        for k, rec in records:
            if k == len(frames):
                tap.on_mavlink(rec)
    log.stop()  # the last batch, then the tap stopped


def _comparable(stats: dict) -> dict:
    return {k: v for k, v in stats.items() if k != "warnings"}


@pytest.mark.parametrize("process", [False, True], ids=["in-process", "worker"])
@pytest.mark.parametrize("batch", [1, 5, 64])
def test_following_the_log_records_what_the_listener_records(tmp_path, process, batch):
    a = TelemetryTap(tmp_path / "a.rrd", process=process, recording_name="a")
    _feed_per_frame(a)
    sa = a.stop()
    b = TelemetryTap(tmp_path / "b.rrd", process=process, recording_name="b")
    _feed_following(b, tmp_path / "b.log", batch)
    sb = b.stats
    assert sb and "error" not in sb
    assert _comparable(sa) == _comparable(sb)
    assert sa["periods"] == PERIODS and sa["rejected"]["unknown_id"] > 0
    assert sa["link"]
    ra, rb = read_recording(tmp_path / "a.rrd"), read_recording(tmp_path / "b.rrd")
    assert ra.keys() == rb.keys()
    for key in ra:
        if "wall" not in key:
            assert repr(ra[key]) == repr(rb[key]), key  # NaN (no command) equal to NaN


def test_parse_candump_reads_every_kind_of_line(tmp_path):
    """Standard data frames by the fast path, any other line by python-can's reader, in order."""
    frames = [can.Message(timestamp=1.5, arbitration_id=0x181, data=b"\x01\x02",
                          is_extended_id=False, is_rx=True),
              can.Message(timestamp=1.5, arbitration_id=0x1ABCDE, data=b"\x03",
                          is_extended_id=True, is_rx=False),
              can.Message(timestamp=1.6, arbitration_id=0x100, is_remote_frame=True,
                          is_extended_id=False, dlc=2),
              can.Message(timestamp=1.7, arbitration_id=0x80, data=b"", is_extended_id=False)]
    log = CandumpLog(tmp_path / "x.log")
    for m in frames:
        log.on_message_received(m)
    log.stop()
    got = parse_candump((tmp_path / "x.log").read_text())
    assert [(r.arbitration_id, r.is_extended_id, r.is_remote_frame, bytes(r.data), r.dlc)
            for r in got] == [(0x181, False, False, b"\x01\x02", 2), (0x1ABCDE, True, False,
                                                                      b"\x03", 1),
                              (0x100, False, True, b"", 0),  # candump -L has no remote DLC
                              (0x80, False, False, b"", 0)]
    assert [r.timestamp for r in got] == [1.5, 1.5, 1.6, 1.7]
    fast = parse_candump("(1.500000) vcan0 181#0102 R\n(1.600000) vcan0 080# T\n")
    assert [(r.arbitration_id, bytes(r.data), r.timestamp) for r in fast] == [
        (0x181, b"\x01\x02", 1.5), (0x80, b"", 1.6)]
