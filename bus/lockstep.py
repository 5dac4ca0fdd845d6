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
from typing import Protocol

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


class Port(Protocol):
    """The master's port to the wire: what it puts on the wire of what it sends, and what it
    takes of what comes in (`PlainPort`; `plant.port.FaultPort` with faults on purpose)."""

    corrupted_last: bool  # the last frame `receive` took was corrupted by the port

    def idle(self, tick: int) -> bool: ...

    def send(self, tick: int, frames: list[can.Message]) -> list[can.Message]: ...

    def receive(self, tick: int, msg: can.Message) -> can.Message | None: ...

    def released(self, tick: int) -> list[can.Message]: ...


class PlainPort:
    """A port with no faults: what the master sends goes on the wire, what comes in is taken
    as it is. The master uses it in every period its own port is idle (none, or no fault
    active), so that a run without active faults costs what a run without a fault port costs."""

    corrupted_last = False

    def idle(self, tick: int) -> bool:
        """Whether the port does nothing this period: always."""
        return True

    def send(self, tick: int, frames: list[can.Message]) -> list[can.Message]:
        """What goes on the wire this period: `frames`, as they are."""
        return frames

    def receive(self, tick: int, msg: can.Message) -> can.Message | None:
        """A frame from the wire: as it is."""
        return msg

    def released(self, tick: int) -> list[can.Message]:
        """Received frames held back until now: none."""
        return []


PLAIN = PlainPort()
Tap = Callable[[list[can.Message], bool], None]


class TimeMaster:
    """The plant's side: send a period's frames and SYNC, then collect the answer."""

    def __init__(self, bus: can.BusABC, encoder: Encoder, decoder: Decoder, *,
                 period_s: float, answer: str = "FIN_CMD", realtime: bool = False,
                 timeout_s: float = 2.0, deadline_s: float | None = None,
                 keep_latencies: bool = False, after_sync: Callable[[], None] | None = None,
                 tap: Tap | None = None, port: Port | None = None) -> None:
        self.bus, self.encoder, self.decoder = bus, encoder, decoder
        self.answer = answer
        self.realtime = realtime
        self.period_s = period_s
        self.timeout_s = timeout_s  # lockstep: how long to wait for an answer
        self.deadline_s = period_s * 0.9 if deadline_s is None else deadline_s  # real time
        self.stats = MasterStats()
        self.keep_latencies = keep_latencies
        self.after_sync = after_sync  # in one process: run the other nodes (cooperative)
        # every frame put on or taken from the wire goes to tap(frames, sent: bool) (the
        # period's sent frames in one call, each received one as it comes): the master sees
        # all the traffic of a period, so the run's log is written here, in bus order
        self.tap = tap
        # faults on purpose between the master and the wire (plant.port.FaultPort); in a
        # period it is idle, and without one, the plain port
        self.port = port if port is not None else PLAIN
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
            self._pace(tick)
        if last is not None:
            frames = frames + last()
        sync = self._sync({"Tick": tick & 0xFFFFFFFF})
        port = PLAIN if self.port.idle(tick) else self.port
        wire = port.send(tick, [*frames, sync])
        send = self.bus.send
        for f in wire:
            send(f)
        if wire and self.tap is not None:
            self.tap(wire, True)
        sent = time.perf_counter()
        if self.after_sync is not None:
            self.after_sync()
        self.stats.periods += 1
        got = self._taken(port.released(tick))  # received frames a fault held back until now
        # SYNC on the wire as made is the last frame sent (a port sends what it held first)
        if not wire or wire[-1] is not sync:  # a fault took SYNC: no answer will come
            self._faulted()
            return got
        self._collect(tick, port, sent, got)
        return got

    def _pace(self, tick: int) -> None:
        """Real time: wait for period `tick`'s start on the wall clock (the first sets it)."""
        if self._t0 is None:
            self._t0 = time.perf_counter() - tick * self.period_s
        wait = self._t0 + tick * self.period_s - time.perf_counter()
        if wait > 0:
            time.sleep(wait)

    def _taken(self, msgs: list[can.Message]) -> list[Frame]:
        """Frames received in one go: to the tap, then decoded (the ones the decoder takes)."""
        if msgs and self.tap is not None:
            self.tap(msgs, False)
        decode = self.decoder.decode
        return [fr for fr in map(decode, msgs) if fr is not None]

    def _faulted(self) -> None:
        """A fault on purpose took this period's SYNC or answer: missing, and counted so."""
        self.stats.missing += 1
        self.stats.faulted += 1

    def _collect(self, tick: int, port: Port, sent: float, got: list[Frame]) -> None:
        """Append the frames received to `got` until the answer (last) or the limit, as the
        port takes them; count how the period ended."""
        limit = sent + (self.deadline_s if self.realtime else self.timeout_s)
        want = tick % (1 << self._tick_bits)
        recv, decode, tap, answer_id = self.bus.recv, self.decoder.decode, self.tap, self._answer_id
        while (left := limit - time.perf_counter()) > 0:
            msg = recv(timeout=left)
            if msg is None:
                continue
            wire_id = msg.arbitration_id
            msg = port.receive(tick, msg)
            if msg is not None and tap is not None:
                tap([msg], False)
            fr = decode(msg) if msg is not None else None
            if fr is None:
                # the answer dropped, held back or corrupted (then rejected) by a fault
                if wire_id == answer_id and (msg is None or port.corrupted_last):
                    self._faulted()
                    return
                continue
            if fr.name != self.answer:
                got.append(fr)
            elif fr.raw["Tick"] != want:
                self.stats.late += 1
            else:
                self.stats.answered += 1
                if self.keep_latencies:
                    self.stats.latencies_s.append(time.perf_counter() - sent)
                got.append(fr)
                return
        self.stats.missing += 1
