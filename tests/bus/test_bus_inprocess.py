"""The in-process lockstep bus and the batched candump log (issue 21 §1): the bus is a python-can
BusABC (send/recv between connections, own messages, filters, timeouts, Notifier and
send_periodic, shutdown), delivers what python-can's virtual bus delivers without sharing a
frame between connections, and the session's candump log writes the bytes can.Logger writes."""

from __future__ import annotations

import threading
import time

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from finhil.bus.codec import Encoder
from finhil.bus.inprocess import LockstepBus
from finhil.bus.transport import CandumpLog, open_bus

_N = iter(range(10**9))


def _chan() -> str:
    return f"test-inprocess-{next(_N)}"


def test_frames_go_to_every_other_connection_in_order():
    ch = _chan()
    a, b, c = LockstepBus(ch), LockstepBus(ch), LockstepBus(ch)
    try:
        assert isinstance(a, can.BusABC)
        for i in range(5):
            a.send(can.Message(arbitration_id=0x100 + i, data=bytes([i]), is_extended_id=False))
        for rx in (b, c):
            got = [rx.recv(0.0) for _ in range(5)]
            assert [m.arbitration_id for m in got] == [0x100 + i for i in range(5)]
            assert all(m.is_rx and m.channel == ch for m in got)
            assert rx.recv(0.0) is None
        assert a.recv(0.0) is None  # not its own frames
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_a_frame_is_never_shared_and_the_senders_is_untouched():
    ch = _chan()
    a, b, c = LockstepBus(ch), LockstepBus(ch), LockstepBus(ch)
    try:
        sent = can.Message(timestamp=1.0, arbitration_id=0x181, data=b"\x01\x02",
                           is_extended_id=False, is_rx=False, channel=None)
        a.send(sent)
        mb, mc = b.recv(0.0), c.recv(0.0)
        assert mb is not sent and mc is not sent and mb is not mc
        assert mb.data is not mc.data and mb.data is not sent.data
        mb.data[0] = 0xFF
        assert mc.data == b"\x01\x02" and sent.data == b"\x01\x02"
        assert not sent.is_rx and sent.channel is None and sent.timestamp == 1.0
    finally:
        for bus in (a, b, c):
            bus.shutdown()


@settings(max_examples=50, deadline=None)
@given(arb=st.integers(0, 0x7FF), data=st.binary(max_size=8), ext=st.booleans(),
       remote=st.booleans())
def test_receivers_get_what_the_virtual_bus_gives(arb, data, ext, remote):
    """Every attribute of a received frame as python-can's virtual bus sets it (timestamps
    aside: each bus stamps the time of sending), the channel its name."""
    msg = can.Message(arbitration_id=arb, data=b"" if remote else data, is_extended_id=ext,
                      is_remote_frame=remote, dlc=len(data))
    got = {}
    for kind in ("lockstep", "virtual"):
        ch = _chan()
        tx, rx = open_bus(f"{kind}:{ch}"), open_bus(f"{kind}:{ch}")
        try:
            tx.send(msg)
            m = rx.recv(1.0)
        finally:
            tx.shutdown()
            rx.shutdown()
        got[kind] = (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame,
                     m.dlc, bytes(m.data), m.is_fd, m.is_rx, m.bitrate_switch,
                     m.error_state_indicator, m.channel == ch)
    assert got["lockstep"] == got["virtual"]


def test_own_messages_timestamps_and_clock():
    ch = _chan()
    clock = iter([5.0, 6.0]).__next__
    a = LockstepBus(ch, receive_own_messages=True, clock=clock)
    b = LockstepBus(ch, preserve_timestamps=True)
    try:
        a.send(can.Message(arbitration_id=1, timestamp=42.0))
        own = a.recv(0.0)
        assert own.timestamp == 5.0 and not own.is_rx
        assert b.recv(0.0).timestamp == 5.0
        b.send(can.Message(arbitration_id=2, timestamp=42.0))
        assert a.recv(0.0).timestamp == 42.0  # b preserves the sender's timestamp
    finally:
        a.shutdown()
        b.shutdown()


def test_filters_and_iteration_as_python_can_documents():
    ch = _chan()
    a = LockstepBus(ch)
    b = LockstepBus(ch, can_filters=[{"can_id": 0x180, "can_mask": 0x7F0,
                                      "extended": False}])
    try:
        for arb in (0x181, 0x281, 0x182):
            a.send(can.Message(arbitration_id=arb, is_extended_id=False))
        # python-can's recv: a frame the filters drop costs time, not the call (timeout > 0)
        assert [b.recv(0.5).arbitration_id, b.recv(0.5).arbitration_id] == [0x181, 0x182]
        assert b.recv(0.0) is None
        b.set_filters(None)
        a.send(can.Message(arbitration_id=0x281, is_extended_id=False))
        assert next(iter(b)).arbitration_id == 0x281
    finally:
        a.shutdown()
        b.shutdown()


_filter = st.fixed_dictionaries(
    {"can_id": st.integers(0, 0x1FFFFFFF), "can_mask": st.sampled_from(
        [0x7FF, 0x1FFFFFFF, 0x7F0, 0x700, 0x0, 0x1F]) | st.integers(0, 0x1FFFFFFF)},
    optional={"extended": st.booleans()})


@settings(max_examples=200, deadline=None)
@given(filters=st.lists(_filter, max_size=4) | st.lists(
           st.builds(lambda i: {"can_id": i, "can_mask": 0x7FF, "extended": False},
                     st.integers(0, 0x7FF)), min_size=1, max_size=9),
       frames=st.lists(st.tuples(st.integers(0, 0x7FF), st.booleans()), max_size=12),
       late=st.booleans())
def test_filters_act_at_delivery_as_python_can_matches_them(filters, frames, late):
    """Any filter set (exact IDs, masks, extended or not), set before the frames or after
    they are queued: the connection gets exactly the frames python-can's filter rule takes,
    in order, and `pending` counts only those; the filters are never consulted again in
    `recv` (the frames were filtered when they arrived)."""
    ch = _chan()
    a = LockstepBus(ch)
    b = LockstepBus(ch, can_filters=None if late else filters)
    try:
        msgs = [can.Message(arbitration_id=arb if not ext else arb | 0x10000000,
                            is_extended_id=ext) for arb, ext in frames]
        for m in msgs:
            a.send(m)
        if late:
            b.set_filters(filters)
        rule = can.BusABC._matches_filters
        want = [m.arbitration_id for m in msgs
                if rule(type("F", (), {"_filters": filters or None})(), m)]
        assert b.pending() == len(want)
        b._matches_filters = None  # recv must not need it
        got = []
        while (m := b.recv(0.0)) is not None:
            got.append(m.arbitration_id)
        assert got == want
    finally:
        a.shutdown()
        b.shutdown()


def test_recv_waits_for_another_thread_and_times_out():
    ch = _chan()
    a, b = LockstepBus(ch), LockstepBus(ch)
    try:
        t0 = time.monotonic()
        assert b.recv(0.05) is None
        assert time.monotonic() - t0 >= 0.04
        threading.Timer(0.05, lambda: a.send(can.Message(arbitration_id=7))).start()
        got = b.recv(5.0)
        assert got is not None and got.arbitration_id == 7
    finally:
        a.shutdown()
        b.shutdown()


def test_notifier_send_periodic_and_shutdown():
    ch = _chan()
    a, b = LockstepBus(ch), LockstepBus(ch)
    reader = can.BufferedReader()
    notifier = can.Notifier(b, [reader], timeout=0.01)
    try:
        task = a.send_periodic(can.Message(arbitration_id=0x55, is_extended_id=False), 0.01)
        deadline = time.monotonic() + 5.0
        got = []
        while len(got) < 3 and time.monotonic() < deadline:
            m = reader.get_message(0.1)
            if m is not None:
                got.append(m)
        task.stop()
        assert len(got) >= 3 and all(m.arbitration_id == 0x55 for m in got)
    finally:
        notifier.stop()
        a.shutdown()
        b.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send(can.Message(arbitration_id=1))
    assert a.state == can.BusState.ACTIVE


def test_python_can_opens_it_by_its_interface_name():
    ch = _chan()
    a = can.Bus(interface="lockstep", channel=ch)
    b = open_bus(f"lockstep:{ch}")
    try:
        assert isinstance(a, LockstepBus) and isinstance(b, LockstepBus)
        a.send(can.Message(arbitration_id=3))
        assert b.recv(0.0).arbitration_id == 3
        assert {"interface": "lockstep", "channel": ch} in LockstepBus._detect_available_configs()
    finally:
        a.shutdown()
        b.shutdown()


# ---------------------------------------------------------------------------- the candump log
@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(
    st.floats(0, 2e9, allow_nan=False), st.integers(0, 0x1FFFFFFF), st.booleans(),
    st.binary(max_size=8), st.booleans(), st.sampled_from([None, "vcan0", "can1", 3, "7"]),
    st.sampled_from(["data", "data", "data", "remote", "error", "fd"])), max_size=40),
    st.integers(1, 7))
def test_candump_log_writes_what_can_logger_writes(tmp_path_factory, frames, batch):
    """Any frames, any order of timestamps (the first one is the floor, as python-can's writer
    has it), any channel: the batched log's file is can.Logger's, byte for byte, through either
    entry (one frame, several at one timestamp, a Listener's message)."""
    d = tmp_path_factory.mktemp("candump")
    ref = can.Logger(str(d / "ref.log"))
    ours = CandumpLog(d / "ours.log", batch_frames=batch, max_delay_s=3600)
    msgs = []
    for ts, arb, ext, data, rx, ch, kind in frames:
        arb = arb if ext else arb & 0x7FF
        m = can.Message(timestamp=ts, arbitration_id=arb, is_extended_id=ext,
                        data=b"" if kind == "remote" else data,
                        is_remote_frame=kind == "remote", is_error_frame=kind == "error",
                        is_fd=kind == "fd", bitrate_switch=kind == "fd" and rx, is_rx=rx,
                        channel=ch)
        msgs.append(m)
        ref.on_message_received(m)
    i = 0
    while i < len(msgs):
        m = msgs[i]
        way = (i * 7 + batch) % 3
        if way == 0:
            ours.log_frame(m.timestamp, m, m.is_rx, m.channel)
            i += 1
        elif way == 1:  # the following frames at the same time, channel and direction
            k = 1
            while (k < 3 and i + k < len(msgs) and msgs[i + k].timestamp == m.timestamp
                   and msgs[i + k].channel == m.channel and msgs[i + k].is_rx == m.is_rx):
                k += 1
            ours.log_frames(m.timestamp, msgs[i:i + k], m.is_rx, m.channel)
            i += k
        else:
            ours.on_message_received(m)
            i += 1
    ref.stop()
    ours.stop()
    assert (d / "ours.log").read_bytes() == (d / "ref.log").read_bytes()


def test_candump_log_batches_at_sync_and_feeds_its_followers(tmp_path):
    class Follower:
        def __init__(self):
            self.batches, self.stopped, self.log = [], False, None

        def follow_log(self, log):
            self.log = log

        def on_candump(self, text, n):
            assert text.count("\n") == n
            self.batches.append(text)

        def stop(self):
            self.stopped = True

    f = Follower()
    log = CandumpLog(tmp_path / "x.log", batch_frames=5, followers=[f], max_delay_s=3600)
    assert f.log is log
    enc = Encoder()
    for tick in range(4):
        frames = [enc.encode("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.0}),
                  enc.encode("SYNC", {"Tick": tick})]
        log.log_frames(100.0 + tick, frames, False)
        assert log.frames == 2 * (tick + 1)
    assert len(f.batches) == 1  # the SYNC after the fifth line
    log.stop()
    assert f.stopped and len(f.batches) == 2
    assert "".join(f.batches) == (tmp_path / "x.log").read_text()
    assert [m.arbitration_id for m in can.LogReader(str(tmp_path / "x.log"))] == [0x181, 0x80] * 4
