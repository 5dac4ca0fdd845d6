"""The other ends of a wire for tests: a node that waits for SYNC (`Follower`, the counterpart
of `finhil.bus.lockstep.TimeMaster`) and a log of a bus from a listening connection of its own
(`TrafficLog`). Only tests use them: the bench's nodes and logs are the firmware node and
`finhil.bus.transport.CandumpLog`."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import can

from finhil.bus.codec import Decoder, Frame
from finhil.bus.transport import open_bus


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


class TrafficLog:
    """Every frame on a bus, written to a candump-format file (python-can's CanutilsLogWriter,
    readable by can-utils and `cantools decode`), from a listening connection of its own (read
    by a python-can `Notifier` thread); `wait_frames(n)` returns once the writer has n."""

    def __init__(self, spec: str, path: str | Path) -> None:
        self.bus = open_bus(spec)
        self.writer = can.Logger(str(path))  # ".log" → candump -L format
        self.frames = 0  # handed to the writer so far
        self._seen = threading.Condition()
        # the notifier calls its listeners in order: a frame is counted once the writer has it
        self.notifier = can.Notifier(self.bus, [self.writer, self._count], timeout=0.05)

    def _count(self, _msg: can.Message) -> None:
        with self._seen:
            self.frames += 1
            self._seen.notify_all()

    def wait_frames(self, n: int, timeout_s: float = 60.0) -> bool:
        """Whether the writer has `n` frames (waits for them; `timeout_s` only ends a wait on a
        broken log, it is no claim on how fast one is)."""
        with self._seen:
            return self._seen.wait_for(lambda: self.frames >= n, timeout_s)

    def close(self) -> None:
        self.notifier.stop()
        self.writer.stop()
        self.bus.shutdown()

    def __enter__(self) -> TrafficLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
