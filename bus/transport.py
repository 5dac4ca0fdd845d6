"""CAN transports: python-can buses opened from a spec string, and the traffic logs.

`virtual:<name>` (python-can's in-process virtual bus; the zero-setup default),
`lockstep:<name>` (`finhil.bus.inprocess.LockstepBus`: one process, cooperative lockstep, no
thread queue or deep copy per frame), `socketcan:<channel>` (Linux SocketCAN, e.g. `vcan0`), or
any other python-can interface as `<interface>:<channel>`. Our transports are python-can buses,
not a wrapper hierarchy: a node gets a `can.BusABC` and uses it as python-can documents.

The traffic log: `CandumpLog` (a listener the time master hands every frame: python-can's candump
writer's bytes, written in batches).
"""

from __future__ import annotations

import locale
import time
from collections.abc import Iterable
from pathlib import Path

import can
from can.io.canutils import CAN_ERR_BUSERROR, CAN_ERR_FLAG, CANFD_BRS, CANFD_ESI

from finhil.defaults import BUS as DEFAULT_SPEC

LOCKSTEP = "lockstep"  # finhil.bus.inprocess.LockstepBus (also python-can's interface "lockstep")
# python-can's udp_multicast sends to multicast group addresses, which these machines must not
# reach; it is refused here rather than left to fail later.
REFUSED = {"udp_multicast": "sends to multicast addresses; use virtual or socketcan"}


class BusError(ValueError):
    """A bus spec that cannot be opened; the message says why."""


def parse_spec(spec: str) -> tuple[str, str]:
    """'interface:channel' → (interface, channel), with clear errors."""
    if not isinstance(spec, str) or ":" not in spec:
        raise BusError(f"bus spec {spec!r} must be INTERFACE:CHANNEL, e.g. virtual:finhil or "
                       "socketcan:vcan0")
    interface, channel = spec.split(":", 1)
    if not interface or not channel:
        raise BusError(f"bus spec {spec!r} needs both an interface and a channel")
    if interface == LOCKSTEP:
        return interface, channel
    if interface in REFUSED:
        raise BusError(f"interface {interface!r} is not allowed here: {REFUSED[interface]}")
    if interface not in can.VALID_INTERFACES:
        raise BusError(f"unknown CAN interface {interface!r} (python-can knows: "
                       f"{', '.join(sorted(can.VALID_INTERFACES))})")
    return interface, channel


def open_bus(spec: str = DEFAULT_SPEC, **kwargs) -> can.BusABC:
    """Open a python-can bus from a spec string."""
    interface, channel = parse_spec(spec)
    if interface == LOCKSTEP:
        # deferred: the in-process bus imports python-can's bus machinery, only for a lockstep spec
        from finhil.bus.inprocess import LockstepBus

        return LockstepBus(channel, **kwargs)
    if interface == "virtual":
        kwargs.setdefault("receive_own_messages", False)
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (ImportError, NameError, AttributeError) as exc:  # a backend without its library
        # (python-can's kvaser backend, its canlib missing, fails with a NameError)
        raise BusError(f"cannot open {spec}: python-can's {interface!r} interface needs its "
                       f"vendor driver library, which is not installed here "
                       f"({type(exc).__name__})") from None
    except Exception as exc:  # a backend may raise anything for a missing driver or device
        hint = ""
        if interface == "socketcan":
            hint = (" (is the interface up? `finhil vcan up` creates vcan0 where the kernel "
                    "has vcan)")
        raise BusError(f"cannot open {spec}: {exc}{hint}") from None


def accept_only(bus: can.BusABC, frame_ids: Iterable[int]) -> bool:
    """Acceptance filters for the standard IDs a node reads, where the bus applies them before
    `recv` (the lockstep bus at delivery, SocketCAN in the kernel); True when set. Elsewhere
    python-can filters inside `recv`, where a read with no wait returns None at the first frame
    it drops, so the bus is left unfiltered (the node's decoder ignores what it does not read)."""
    # deferred: python-can's bus machinery, only for a lockstep spec
    from finhil.bus.inprocess import LockstepBus

    if not isinstance(bus, LockstepBus) and type(bus).__name__ != "SocketcanBus":
        return False
    bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in frame_ids])
    return True


class CandumpLog(can.Listener):
    """A candump -L log (`candump -L`, `cantools decode`, python-can's readers), byte for byte
    what python-can's `CanutilsLogWriter` (`can.Logger("x.log")`) writes for the same frames,
    formatted with less work per frame and written in batches.

    Frames come as a python-can `Listener` gets them (`on_message_received`) or from the time
    master, which logs every frame it sends and receives with the time it chooses
    (`log_frame(timestamp, msg, is_rx, channel)`: no message object built for the log). A batch
    is written when a SYNC frame is logged and either `batch_frames` lines are waiting or
    `max_delay_s` has passed since the last one (0: at every SYNC), and at `stop`. Each batch goes
    to the `followers` too, as text (`follower.on_candump(text, frames)`: the telemetry tap takes
    the frames the log already has); `stop` stops them after the last batch. `frames` is the
    number of frames logged so far, the waiting ones included.
    """

    def __init__(self, path: str | Path, channel: str = "vcan0", *, batch_frames: int = 4096,
                 max_delay_s: float = 0.25, followers: Iterable = (),
                 sync_id: int | None = None) -> None:
        encoding = locale.getpreferredencoding(False)  # as python-can's text writers open
        self.file = Path(path).open("w", encoding=encoding)  # noqa: SIM115 — closed in stop()
        self.channel = channel
        self.batch_frames = max(1, int(batch_frames))
        self.max_delay_s = max_delay_s
        self.followers = list(followers)
        if sync_id is None:
            # deferred: bus.codec parses the DBC with cantools (most of a bare import's time)
            from finhil.bus.codec import database

            sync_id = database().get_message_by_name("SYNC").frame_id
        self._sync_id = sync_id
        self._lines: list[str] = []
        self._written = 0  # frames in batches already written
        self._first: float | None = None  # CanutilsLogWriter's reference timestamp
        self._key: tuple | None = None  # (timestamp, channel) of the prefix below
        self._prefix = ""
        self._ids: dict[int, str] = {}
        self._last_batch = time.monotonic()
        self._stopped = False
        for f in self.followers:
            if hasattr(f, "follow_log"):
                f.follow_log(self)

    @property
    def frames(self) -> int:
        return self._written + len(self._lines)

    # ------------------------------------------------------------------ frames in
    def log_frame(self, timestamp: float | None, msg: can.Message, is_rx: bool,
                  channel: str | None = None) -> None:
        """One frame at `timestamp` on `channel` (default: the log's), received or sent."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
            m = can.Message(timestamp=timestamp, arbitration_id=msg.arbitration_id,
                            is_extended_id=msg.is_extended_id,
                            is_remote_frame=msg.is_remote_frame,
                            is_error_frame=msg.is_error_frame, channel=channel, dlc=msg.dlc,
                            data=msg.data, is_fd=msg.is_fd, is_rx=is_rx,
                            bitrate_switch=msg.bitrate_switch,
                            error_state_indicator=msg.error_state_indicator)
            self.on_message_received(m)
            return
        first = self._first
        if first is None:
            first = self._first = timestamp or 0.0
        if timestamp is None or timestamp < first:
            timestamp = first
        key = (timestamp, channel)
        if key != self._key:
            self._key = key
            self._prefix = f"({timestamp:f}) {self._channel_name(channel)} "
        arb = msg.arbitration_id
        ident = self._ids.get(arb if not msg.is_extended_id else ~arb)
        if ident is None:
            ident = self._ident(arb, msg.is_extended_id)
        self._lines.append(self._prefix + ident + msg.data.hex().upper()
                           + (" R\n" if is_rx else " T\n"))
        if arb == self._sync_id:
            self._maybe_write()

    def log_frames(self, timestamp: float, msgs: Iterable[can.Message], is_rx: bool,
                   channel: str | None = None) -> None:
        """`log_frame` for several frames with one timestamp (what a lockstep master sends in
        one period)."""
        first = self._first
        if first is None:
            first = self._first = timestamp or 0.0
        if timestamp < first:
            timestamp = first
        key = (timestamp, channel)
        if key != self._key:
            self._key = key
            self._prefix = f"({timestamp:f}) {self._channel_name(channel)} "
        prefix, ids, append = self._prefix, self._ids, self._lines.append
        suffix = " R\n" if is_rx else " T\n"
        sync = False
        for m in msgs:
            if m.is_extended_id or m.is_remote_frame or m.is_error_frame or m.is_fd:
                self.log_frame(timestamp, m, is_rx, channel)
                continue
            arb = m.arbitration_id
            ident = ids.get(arb)
            if ident is None:
                ident = self._ident(arb, False)
            append(prefix + ident + m.data.hex().upper() + suffix)
            if arb == self._sync_id:
                sync = True
        if sync:
            self._maybe_write()

    def on_message_received(self, msg: can.Message) -> None:
        """python-can's Listener API: CanutilsLogWriter's rules for the timestamp (never below
        the first frame's) and the channel (the message's, else the log's)."""
        first = self._first
        if first is None:
            first = self._first = msg.timestamp or 0.0
        ts = first if msg.timestamp is None or msg.timestamp < first else msg.timestamp
        line = f"({ts:f}) {self._channel_name(msg.channel)}"
        if msg.is_error_frame:
            line += f" {CAN_ERR_FLAG | CAN_ERR_BUSERROR:08X}#"
        elif msg.is_extended_id:
            line += f" {msg.arbitration_id:08X}#"
        else:
            line += f" {msg.arbitration_id:03X}#"
        eol = "\n" if msg.is_error_frame else (" R\n" if msg.is_rx else " T\n")
        if msg.is_remote_frame:
            line += f"R{eol}"
        else:
            if msg.is_fd:
                flags = (CANFD_BRS if msg.bitrate_switch else 0) | (
                    CANFD_ESI if msg.error_state_indicator else 0)
                line += f"#{flags:X}"
            line += f"{msg.data.hex().upper()}{eol}"
        self._lines.append(line)
        if msg.arbitration_id == self._sync_id and not msg.is_extended_id:
            self._maybe_write()

    def _channel_name(self, channel) -> str:
        channel = channel if channel is not None else self.channel
        if isinstance(channel, int) or (isinstance(channel, str) and channel.isdigit()):
            channel = f"can{channel}"
        return str(channel)

    def _ident(self, arb: int, extended: bool) -> str:
        ident = f"{arb:08X}#" if extended else f"{arb:03X}#"
        self._ids[arb if not extended else ~arb] = ident
        return ident

    # ------------------------------------------------------------------ batches out
    def _maybe_write(self) -> None:
        if len(self._lines) >= self.batch_frames or (
                time.monotonic() - self._last_batch >= self.max_delay_s):
            self.write_batch()

    def write_batch(self) -> None:
        """Write the waiting lines now (and hand them to the followers)."""
        self._last_batch = time.monotonic()
        if not self._lines or self._stopped:
            return
        text = "".join(self._lines)
        n = len(self._lines)
        self.file.write(text)
        self.file.flush()  # on disk (the OS's) with every batch: a kill loses at most one
        self._lines = []
        self._written += n
        for f in self.followers:
            f.on_candump(text, n)

    def stop(self) -> None:
        """The last batch written, the file closed, the followers stopped. Idempotent."""
        if self._stopped:
            return
        try:
            self.write_batch()
        finally:
            self._stopped = True
            self.file.close()
            for f in self.followers:
                f.stop()

    def hold(self) -> None:
        for f in self.followers:
            if hasattr(f, "hold"):
                f.hold()
