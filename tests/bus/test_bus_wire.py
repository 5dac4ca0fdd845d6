"""Bus load accounting, transports, the candump traffic log, and lockstep SYNC (virtual bus).

No test here waits on the wall clock for something to happen: python-can's virtual bus puts a
frame in every other connection's queue inside `send`, so what was sent is there to read at once
(timeout 0); a thread is waited for on an event or a condition. The only timeouts left end the
wait of a test whose mechanism broke, and are no claim on how fast it works."""

from __future__ import annotations

import itertools
import subprocess
import sys
import threading
import time

import can
import pytest
from wire_support import Follower, TrafficLog

from finhil.bus.codec import DBC_PATH, Decoder, Encoder, database
from finhil.bus.load import budget, frame_bits, measured
from finhil.bus.lockstep import TimeMaster
from finhil.bus.transport import BusError, open_bus, parse_spec
from finhil.bus.wire import WIRE

TICKS = WIRE.modulus("FIN_CMD", "Tick")  # FIN_CMD.Tick wraps here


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
        got = b.recv(timeout=0)  # delivered inside send: no wait
        assert got is not None and bytes(got.data) == bytes(msg.data)
        assert a.recv(timeout=0) is None  # no own messages echoed back
    finally:
        a.shutdown()
        b.shutdown()


def test_traffic_log_is_candump_format_readable_by_cantools(tmp_path):
    log = tmp_path / "can.log"
    tx = open_bus("virtual:log-test")
    enc = Encoder()
    with TrafficLog("virtual:log-test", log) as traffic:
        sent = [enc.encode("SYNC", {"Tick": k}) for k in range(5)]
        sent.append(enc.encode("FIN_CMD", {"Tick": 4, "Stern": -0.01, "Rudder": 0.0349,
                                           "Sail": 0.0}))
        for m in sent:
            tx.send(m)
        assert traffic.wait_frames(len(sent)), f"the log got {traffic.frames} of {len(sent)}"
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


class _FollowerThread:
    """A node in its own thread on its own connection: it answers each SYNC with FW_STATUS then
    FIN_CMD(tick), except the ticks in `skip`, and notes the frames that came before each SYNC."""

    def __init__(self, spec: str, skip: set[int] = frozenset()) -> None:
        self.spec, self.skip = spec, skip
        self.before_sync: list[tuple[int, list[str]]] = []
        self.ready, self._stop = threading.Event(), threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> _FollowerThread:
        self.thread.start()
        assert self.ready.wait(60), "the follower did not open its bus"
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self.thread.join(60)
        assert not self.thread.is_alive()

    def _run(self) -> None:
        bus = open_bus(self.spec)  # before `ready`: the master's first SYNC cannot be missed
        enc, f = Encoder(), Follower(bus, Decoder(accept={"SYNC", "SENS_RATES"}))
        self.ready.set()
        try:
            while not self._stop.is_set():
                tick, frames = f.wait_sync(0.2)  # 0.2 s: how often it looks at `_stop`
                if tick is None:
                    continue
                self.before_sync.append((tick, [fr.name for fr in frames]))
                if tick in self.skip:
                    continue
                bus.send(enc.encode("FW_STATUS", {"State": 2, "Faults": 0, "SatState": 0,
                                                  "SatRate": 0, "SatPos": 0, "StepTimeUs": 10}))
                bus.send(enc.encode("FIN_CMD", {"Tick": tick % TICKS, "Stern": 0.0,
                                                "Rudder": 0.0, "Sail": 0.0}))
        finally:
            bus.shutdown()


def test_lockstep_waits_for_the_answer_and_counts_missing_ones():
    """The master returns at the answer of its tick, the answer last; a tick the node does not
    answer is counted missing. Bounds from the mechanism: an answered period waits as long as it
    takes (the timeout only ends a broken test); a skipped one needs no wait at all, since no
    answer will come (timeout 0: missing at once, and nothing is left to arrive late)."""
    spec = "virtual:lockstep-test"
    skip = {7, 8, 30}
    master_bus = open_bus(spec)
    enc = Encoder()
    m = TimeMaster(master_bus, enc, Decoder(accept={"FIN_CMD", "FW_STATUS"}), period_s=0.1)
    try:
        with _FollowerThread(spec, skip) as node:
            for k in range(50):
                m.timeout_s = 0.0 if k in skip else 60.0
                got = m.period(k, [enc.encode("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.0})])
                if k in skip:
                    assert got == []
                else:
                    # the answer is the last frame, with the same tick, after the node's status
                    assert [f.name for f in got] == ["FW_STATUS", "FIN_CMD"]
                    assert got[-1].raw["Tick"] == k % TICKS
    finally:
        master_bus.shutdown()
    # the node saw every SYNC, in order, each after that period's SENS_RATES
    assert node.before_sync == [(k, ["SENS_RATES"]) for k in range(50)]
    assert m.stats.periods == 50 and m.stats.late == 0
    assert m.stats.missing == len(skip) and m.stats.answered == 50 - len(skip)


def test_realtime_mode_paces_sync_by_the_wall_clock():
    spec = "virtual:rt-test"
    master_bus = open_bus(spec)
    enc = Encoder()
    m = TimeMaster(master_bus, enc, Decoder(accept={"FIN_CMD", "FW_STATUS"}), realtime=True,
                   period_s=0.05)
    sent: list[float] = []
    orig = master_bus.send
    sync_id = enc.db.get_message_by_name("SYNC").frame_id

    def spy(msg, timeout=None):
        if msg.arbitration_id == sync_id:
            sent.append(time.perf_counter())
        return orig(msg, timeout)

    master_bus.send = spy  # type: ignore[method-assign]
    try:
        with _FollowerThread(spec):
            for k in range(20):
                m.period(k, [enc.encode("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.0})])
    finally:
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
