"""The SYNC protocol between the time master (the plant) and the nodes (PX4-style
lockstep).

Each control period the master sends that period's frames (sensors, status, diagnostics), then
SYNC(tick). A node collects frames until SYNC, runs one step, and answers with frames carrying
the same tick; its answer ends with the frame the master waits for (FIN_CMD), so the traffic
order is deterministic. In lockstep mode the master waits for that answer (bounded by a
timeout) before it integrates the next period; in real-time mode it paces SYNC by the wall clock
and takes what has arrived by the deadline. Missing and late answers are counted, never fatal.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from finhil.bus.codec import Decoder, Encoder, Frame


@dataclass
class MasterStats:
    """What the master saw of the answers."""

    periods: int = 0
    answered: int = 0
    missing: int = 0
    late: int = 0  # answers for an earlier tick, arriving after their deadline
    faulted: int = 0  # periods whose SYNC or answer a fault on purpose took (counted missing)
    latencies_s: list[float] = field(default_factory=list)  # SYNC sent → answer received


class TimeMaster:
    """The plant's side: send a period's frames and SYNC, then collect the answer."""

    def __init__(self, bus: can.BusABC, encoder: Encoder, decoder: Decoder, *,
                 period_s: float, answer: str = "FIN_CMD", realtime: bool = False,
                 timeout_s: float = 2.0, deadline_s: float | None = None,
                 keep_latencies: bool = False, after_sync=None, tap=None, port=None,
                 tap_many=None) -> None:
        self.bus, self.encoder, self.decoder = bus, encoder, decoder
        self.answer = answer
        self.realtime = realtime
        self.period_s = period_s
        self.timeout_s = timeout_s  # lockstep: how long to wait for an answer
        self.deadline_s = period_s * 0.9 if deadline_s is None else deadline_s  # real time
        self.stats = MasterStats()
        self.keep_latencies = keep_latencies
        self.after_sync = after_sync  # in one process: run the other nodes (cooperative)
        # every frame sent or received goes to tap(msg, sent: bool): the master sees all the
        # traffic of a period, so the run's log is written here, in bus order
        self.tap = tap
        self.tap_many = tap_many  # optional: tap_many(msgs, sent) for the period's sent frames
        # faults on purpose between the master and the wire (plant.port.FaultPort): what it
        # sends and takes; None: a plain port
        self.port = port
        self._t0: float | None = None
        self._sync = encoder.encoder("SYNC")
        answer_msg = decoder.db.get_message_by_name(answer)
        self._answer_id = answer_msg.frame_id
        self._tick_bits = answer_msg.get_signal_by_name("Tick").length

    def period(self, tick: int, frames: list[can.Message],
               last: Callable[[], list[can.Message]] | None = None) -> list[Frame]:
        """Send `frames` then SYNC(tick); return the frames received until the answer (in
        lockstep) or the deadline (in real time), the answer last if it came. `last`: more
        frames, made just before they are sent (in real time after the wait for the period's
        start: another node on this adapter that reads its inputs as late as it can)."""
        if self.realtime:
            if self._t0 is None:
                self._t0 = time.perf_counter() - tick * self.period_s
            wait = self._t0 + tick * self.period_s - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        if last is not None:
            frames = frames + last()
        sync = self._sync({"Tick": tick & 0xFFFFFFFF})
        port = self.port
        if port is not None and port.idle(tick):
            port = None  # no frame or bus fault this period: the plain path
        if port is None:
            for f in frames:
                self.bus.send(f)
            self.bus.send(sync)
            if self.tap_many is not None:
                self.tap_many([*frames, sync], True)
            elif self.tap is not None:
                for f in frames:
                    self.tap(f, True)
                self.tap(sync, True)
            sync_sent = True
        else:
            wire = port.send(tick, [*frames, sync])
            for f in wire:
                self.bus.send(f)
                if self.tap is not None:
                    self.tap(f, True)
            sync_sent = any(f is sync for f in wire)
        sent = time.perf_counter()
        if self.after_sync is not None:
            self.after_sync()
        limit = sent + (self.deadline_s if self.realtime else self.timeout_s)
        want = tick % (1 << self._tick_bits)
        got: list[Frame] = []
        self.stats.periods += 1
        if port is not None:
            for msg in port.released(tick):  # received frames a fault held back until now
                if self.tap is not None:
                    self.tap(msg, False)
                fr = self.decoder.decode(msg)
                if fr is not None:
                    got.append(fr)
            if not sync_sent:  # a fault took SYNC: no answer will come
                self.stats.missing += 1
                self.stats.faulted += 1
                return got
        while True:
            left = limit - time.perf_counter()
            if left <= 0:
                self.stats.missing += 1
                return got
            msg = self.bus.recv(timeout=left)
            if msg is None:
                continue
            if port is not None:
                wire_id = msg.arbitration_id
                msg = port.receive(tick, msg)
                if msg is None:
                    if wire_id == self._answer_id:  # the answer dropped or held by a fault
                        self.stats.missing += 1
                        self.stats.faulted += 1
                        return got
                    continue
            if self.tap is not None:
                self.tap(msg, False)
            fr = self.decoder.decode(msg)
            if fr is None:
                if port is not None and msg.arbitration_id == self._answer_id and (
                        port.corrupted_last):
                    self.stats.missing += 1  # the answer corrupted by a fault: rejected
                    self.stats.faulted += 1
                    return got
                continue
            if fr.name == self.answer:
                if fr.raw["Tick"] == want:
                    self.stats.answered += 1
                    if self.keep_latencies:
                        self.stats.latencies_s.append(time.perf_counter() - sent)
                    got.append(fr)
                    return got
                self.stats.late += 1
                continue
            got.append(fr)


class Follower:
    """A node's side: collect frames until SYNC arrives."""

    def __init__(self, bus: can.BusABC, decoder: Decoder) -> None:
        self.bus, self.decoder = bus, decoder

    def wait_sync(self, timeout_s: float) -> tuple[int | None, list[Frame]]:
        """(tick, frames received before it), or (None, frames) if no SYNC within timeout."""
        end = time.perf_counter() + timeout_s
        got: list[Frame] = []
        while True:
            left = end - time.perf_counter()
            if left <= 0:
                return None, got
            msg = self.bus.recv(timeout=left)
            if msg is None:
                continue
            fr = self.decoder.decode(msg)
            if fr is None:
                continue
            if fr.name == "SYNC":
                return fr.raw["Tick"], got
            got.append(fr)
