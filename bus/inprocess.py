"""The in-process lockstep bus: a python-can `BusABC` for nodes that share one process and one
thread of control (the session's cooperative lockstep: the time master runs the firmware between
SYNC and the answer), without the per-frame thread queue and deep copy of python-can's `virtual`
bus.

Each connection to a channel (`LockstepBus(channel)`, or `open_bus("lockstep:NAME")`) has a
plain deque of received frames. `send` puts one received copy of the frame — a direct
construction, not a deep copy — on every other connection's deque (and on its own with
`receive_own_messages`), stamped as python-can's buses stamp a received frame: `timestamp`
(the sender's with `preserve_timestamps`, else `clock()`, the wall clock by default), `channel`
(the channel's name), `is_rx`. `recv(timeout)` takes the oldest frame; with nothing there it
waits up to `timeout` for another connection's `send` (a thread may feed it; the lockstep
session never waits: the answers are there when the master reads). Filters (`can_filters`,
`set_filters`), `send_periodic`, `Notifier`, `Logger` and the rest of python-can work as on any
bus: it is a `BusABC`, and a wrapper (a fault injector) can sit on it like on any other.
Filters act as a CAN controller's acceptance filters: a frame no filter of a connection takes is
never delivered to it.

Frames are never shared between connections: a receiver may keep or change what it got. The
sender's own message is not touched.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

import can
from can.bus import BusState

from finhil.bus.codec import WireMessage

_channels: dict[str, list[LockstepBus]] = {}
_channels_lock = threading.Lock()
_new = object.__new__


def _received(msg: can.Message, timestamp: float, channel: str, is_rx: bool) -> can.Message:
    """The frame as a receiver gets it: every attribute of `msg`, the data copied."""
    m = _new(WireMessage)
    m.timestamp = timestamp
    m.arbitration_id = msg.arbitration_id
    m.is_extended_id = msg.is_extended_id
    m.is_remote_frame = msg.is_remote_frame
    m.is_error_frame = msg.is_error_frame
    m.channel = channel
    m.dlc = msg.dlc
    m.data = bytearray(msg.data)
    m.is_fd = msg.is_fd
    m.is_rx = is_rx
    m.bitrate_switch = msg.bitrate_switch
    m.error_state_indicator = msg.error_state_indicator
    return m


class LockstepBus(can.BusABC):
    """One connection to an in-process channel (see the module docstring).

    `receive_own_messages`: the sender gets its frames too (python-can's option);
    `preserve_timestamps`: receivers get the sender's timestamp, not `clock()`;
    `clock`: the receive timestamp (default `time.time`; a session may hand in its simulated
    clock)."""

    def __init__(self, channel: str = "finhil", can_filters=None, *,
                 receive_own_messages: bool = False, preserve_timestamps: bool = False,
                 clock: Callable[[], float] = time.time, **kwargs) -> None:
        self.channel_id = str(channel)
        self.channel_info = f"finhil lockstep bus, channel {self.channel_id!r}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self.clock = clock
        self._rx: deque[can.Message] = deque()
        self._wake: threading.Condition | None = None  # made when someone waits
        self._open = True
        # the filters, applied where a CAN controller applies its acceptance filters: when a
        # frame is delivered (a frame no filter takes is never copied here); `_ids`: the
        # standard IDs of exact-match filters, `_accept`: any other filter set's predicate
        self._ids: frozenset[int] | None = None
        self._accept: Callable[[can.Message], bool] | None = None
        with _channels_lock:
            self._peers = _channels.setdefault(self.channel_id, [])
            self._peers.append(self)
        super().__init__(channel=self.channel_id, can_filters=can_filters, **kwargs)

    # ------------------------------------------------------------------ python-can API
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        ts = msg.timestamp if self.preserve_timestamps else self.clock()
        ch = self.channel_id
        arb, ext = msg.arbitration_id, msg.is_extended_id
        for peer in self._peers:
            if peer is self and not self.receive_own_messages:
                continue
            if peer._ids is not None:
                if ext or arb not in peer._ids:
                    continue
            elif peer._accept is not None and not peer._accept(msg):
                continue
            peer._rx.append(_received(msg, ts, ch, peer is not self))
            if peer._wake is not None:
                with peer._wake:
                    peer._wake.notify()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # the lockstep path: a frame is there (filtered when it was delivered)
        if self._rx:
            return self._rx.popleft()
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        rx = self._rx
        if rx:
            return rx.popleft(), True
        if timeout is not None and timeout <= 0:
            return None, True
        if self._wake is None:
            self._wake = threading.Condition()
        with self._wake:
            self._wake.wait_for(lambda: rx or not self._open, timeout)
        if rx:
            return rx.popleft(), True
        return None, True

    def _apply_filters(self, filters) -> None:
        """python-can's filters (`set_filters`, `can_filters`), applied at delivery; frames
        already received that no filter takes are dropped as well."""
        self._ids = self._accept = None
        if filters:
            exact = all(f.get("extended") is False and f["can_mask"] & 0x7FF == 0x7FF
                        and f["can_id"] <= 0x7FF for f in filters)
            if exact:
                self._ids = frozenset(f["can_id"] for f in filters)
            else:
                self._accept = self._matches_filters
        if self._ids is not None or self._accept is not None:
            kept = [m for m in self._rx if self._matches_filters(m)]
            self._rx.clear()
            self._rx.extend(kept)

    def shutdown(self) -> None:
        super().shutdown()
        if self._open:
            self._open = False
            with _channels_lock:
                self._peers.remove(self)
                if not self._peers:
                    _channels.pop(self.channel_id, None)
            if self._wake is not None:
                with self._wake:
                    self._wake.notify_all()

    @property
    def state(self) -> BusState:
        return BusState.ACTIVE

    @staticmethod
    def _detect_available_configs() -> list[dict]:
        with _channels_lock:
            return [{"interface": "lockstep", "channel": ch} for ch in _channels]

    def pending(self) -> int:
        """Frames received and not yet read."""
        return len(self._rx)
