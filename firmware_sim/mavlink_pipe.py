"""An in-process datagram pipe for the operator link: a pymavlink connection at each end, and
each `write` one datagram for the other end's `recv` — what loopback UDP carries, without the
sockets (a lockstep `finhil run` plays its own ground station in the same thread, once per
period: no syscall, no empty read). Endpoints beyond the process stay on UDP, TCP or serial."""

from __future__ import annotations

import os
from collections import deque

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil


class PipeEnd(mavutil.mavfile):
    """One end of a `pipe`: a pymavlink connection (its `mav` packs, signs and parses as
    usual) whose datagrams go to the other end's inbox."""

    def __init__(self, inbox: deque, outbox: deque) -> None:
        mavutil.set_dialect("ardupilotmega")  # what mavlink_connection(dialect=…) does
        super().__init__(None, "pipe", input=False)
        self.inbox, self.outbox = inbox, outbox

    def speak_as(self, sysid: int, compid: int) -> PipeEnd:
        """The system and component ids this end's packets carry (its owner's)."""
        self.source_system, self.source_component = sysid, compid
        self.mav.srcSystem, self.mav.srcComponent = sysid, compid
        return self

    def recv(self, n: int | None = None) -> bytes:
        """The next datagram (b"" when none waits)."""
        return self.inbox.popleft() if self.inbox else b""

    def write(self, buf: bytes | bytearray) -> None:
        self.outbox.append(bytes(buf))

    def close(self) -> None:
        self.inbox.clear()
        self.outbox.clear()


def pipe() -> tuple[PipeEnd, PipeEnd]:
    """The two ends of one link (the vehicle's and the ground station's)."""
    a_to_b: deque[bytes] = deque()
    b_to_a: deque[bytes] = deque()
    return PipeEnd(b_to_a, a_to_b), PipeEnd(a_to_b, b_to_a)
