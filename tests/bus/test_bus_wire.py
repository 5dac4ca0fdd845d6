"""Bus load accounting, transports, the candump traffic log, and lockstep SYNC (virtual bus)."""

from __future__ import annotations

import itertools
import subprocess
import sys
import threading

import can
import pytest

from finhil.bus.codec import DBC_PATH, Decoder, Encoder, database
from finhil.bus.load import budget, frame_bits, measured
from finhil.bus.lockstep import Follower, TimeMaster
from finhil.bus.transport import BusError, TrafficLog, open_bus, parse_spec


def test_frame_bits_worst_case_stuffing():
    """Hand count for 8 data bytes, 11-bit ID: 34 + 64 = 98 stuffable bits, ⌊97/4⌋ = 24 stuff
    bits, 10 bits of delimiters/ACK/EOF and 3 of interframe space: 135. With no data: 34 + 8
    + 10 + 3 = 55. A 29-bit ID: 118 + 29 + 13 = 160."""
    assert frame_bits(8) == 135
    assert frame_bits(0) == 55
    assert frame_bits(8, extended=True) == 160
    with pytest.raises(ValueError):
        frame_bits(9)


def test_bus_load_at_default_rates_is_under_30_percent():
    b = budget(database(), 500_000)
    # by hand: per 100 ms four sensor frames, FIN_CMD, FIN_STATUS, FW_STATUS, FW_PERF (sent by
    # a device under test that counts its cycles), FW_SCHED (by a firmware running a scheduled
    # image), the command computer's OP_CMD and five diagnostic frames (15 × 8 bytes) and the
    # 5-byte SYNC; three 1-byte heartbeats per second (OP_PARAM is sent on an event, not cyclic)
    hand = (15 * 135 + frame_bits(5)) * 10 + 3 * frame_bits(1)
    assert b["bits_per_s"] == pytest.approx(hand)
    assert b["load_percent"] == pytest.approx(100 * hand / 500_000)
    assert b["load_percent"] <= 30.0


def test_measured_load():
    m = measured([(8, False)] * 100, duration_s=1.0, bitrate=500_000)
    assert m["bits"] == 13_500 and m["load_percent"] == pytest.approx(2.7)


@pytest.mark.parametrize(("spec", "message"), [
    ("virtual", "INTERFACE:CHANNEL"),
    ("udp_multicast:239.0.0.1", "not allowed"),
    ("nonsense:x", "unknown CAN interface"),
    (":x", "needs both"),
])
def test_bad_bus_specs(spec, message):
    with pytest.raises(BusError, match=message):
        parse_spec(spec)


def test_virtual_bus_carries_frames_between_connections():
    a, b = open_bus("virtual:wire-test"), open_bus("virtual:wire-test")
    try:
        msg = Encoder().encode("SENS_DEPTH", {"Depth": 100.0, "DepthRate": 0.1, "PsiDot": 0.0})
        a.send(msg)
        got = b.recv(timeout=1.0)
        assert got is not None and bytes(got.data) == bytes(msg.data)
        assert a.recv(timeout=0.05) is None  # no own messages echoed back
    finally:
        a.shutdown()
        b.shutdown()


def test_traffic_log_is_candump_format_readable_by_cantools(tmp_path):
    log = tmp_path / "can.log"
    tx = open_bus("virtual:log-test")
    enc = Encoder()
    with TrafficLog("virtual:log-test", log):
        sent = [enc.encode("SYNC", {"Tick": k}) for k in range(5)]
        sent.append(enc.encode("FIN_CMD", {"Tick": 4, "Stern": -0.01, "Rudder": 0.0349,
                                           "Sail": 0.0}))
        for m in sent:
            tx.send(m)
        import time
        time.sleep(0.3)
    tx.shutdown()
    lines = log.read_text().strip().splitlines()
    assert len(lines) == len(sent)
    # candump -L: "(timestamp) channel ID#DATA" (python-can adds a direction flag, R or T)
    for line, m in zip(lines, sent, strict=True):
        ts, _chan, frame = line.split()[:3]
        assert ts.startswith("(") and ts.endswith(")")
        arb, data = frame.split("#")
        assert int(arb, 16) == m.arbitration_id and bytes.fromhex(data) == bytes(m.data)
    # and `cantools decode` with our DBC reads it back
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", str(DBC_PATH)],
                         input=log.read_text(), capture_output=True, text=True, check=True)
    assert "FIN_CMD(" in out.stdout and "Rudder: 0.0349" in out.stdout
    assert out.stdout.count("SYNC(") == 5


def _follower(spec: str, stop: threading.Event, skip: set[int]) -> None:
    bus = open_bus(spec)
    enc, f = Encoder(), Follower(bus, Decoder(accept={"SYNC", "SENS_RATES"}))
    try:
        while not stop.is_set():
            tick, frames = f.wait_sync(0.2)
            if tick is None or tick in skip:
                continue
            assert [fr.name for fr in frames] == ["SENS_RATES"]  # sensors arrive before SYNC
            bus.send(enc.encode("FW_STATUS", {"State": 2, "Faults": 0, "SatState": 0,
                                              "SatRate": 0, "SatPos": 0, "StepTimeUs": 10}))
            bus.send(enc.encode("FIN_CMD", {"Tick": tick % 256, "Stern": 0.0, "Rudder": 0.0,
                                            "Sail": 0.0}))
    finally:
        bus.shutdown()


def test_lockstep_waits_for_the_answer_and_counts_missing_ones():
    spec = "virtual:lockstep-test"
    master_bus = open_bus(spec)
    stop = threading.Event()
    skip = {7, 8, 30}
    th = threading.Thread(target=_follower, args=(spec, stop, skip), daemon=True)
    th.start()
    enc = Encoder()
    m = TimeMaster(master_bus, enc, Decoder(accept={"FIN_CMD", "FW_STATUS"}), period_s=0.1,
                   timeout_s=0.1)
    import time
    time.sleep(0.1)
    try:
        for k in range(50):
            got = m.period(k, [enc.encode("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.0})])
            if k not in skip:
                # the answer is the last frame, with the same tick, after the node's status
                assert [f.name for f in got] == ["FW_STATUS", "FIN_CMD"]
                assert got[-1].raw["Tick"] == k % 256
    finally:
        stop.set()
        th.join()
        master_bus.shutdown()
    assert m.stats.periods == 50
    assert m.stats.missing == len(skip) and m.stats.answered == 50 - len(skip)


def test_realtime_mode_paces_sync_by_the_wall_clock():
    import time
    spec = "virtual:rt-test"
    master_bus = open_bus(spec)
    stop = threading.Event()
    th = threading.Thread(target=_follower, args=(spec, stop, set()), daemon=True)
    th.start()
    enc = Encoder()
    m = TimeMaster(master_bus, enc, Decoder(accept={"FIN_CMD", "FW_STATUS"}), realtime=True,
                   period_s=0.05)
    sent: list[float] = []
    orig = master_bus.send

    def spy(msg, timeout=None):
        if msg.arbitration_id == 0x080:
            sent.append(time.perf_counter())
        return orig(msg, timeout)

    master_bus.send = spy  # type: ignore[method-assign]
    try:
        for k in range(20):
            m.period(k, [enc.encode("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.0})])
    finally:
        stop.set()
        th.join()
        master_bus.shutdown()
    # paced: SYNC k is not sent before t0 + k·period (the master sleeps until then). Only this
    # lower bound is asserted: how late a loaded machine wakes up is not the code's property.
    assert sent[-1] - sent[0] >= 19 * 0.05 - 1e-3
    assert all(b - a > 0 for a, b in itertools.pairwise(sent))
    assert m.stats.answered + m.stats.missing == 20


def test_can_message_default_extended_flag_is_respected():
    """python-can Messages default to 29-bit IDs; ours are all 11-bit."""
    msg = Encoder().encode("SYNC", {"Tick": 1})
    assert isinstance(msg, can.Message) and msg.is_extended_id is False
