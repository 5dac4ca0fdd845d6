"""CAN transports: python-can buses opened from a spec string, and the traffic log.

`virtual:<name>` (python-can's in-process virtual bus; the zero-setup default),
`socketcan:<channel>` (Linux SocketCAN, e.g. `vcan0`), or any other python-can interface as
`<interface>:<channel>`. Our transports are python-can buses, not a wrapper hierarchy: a node
gets a `can.BusABC` and uses it as python-can documents.
"""

from __future__ import annotations

from pathlib import Path

import can

DEFAULT_SPEC = "virtual:finhil"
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
    if interface in REFUSED:
        raise BusError(f"interface {interface!r} is not allowed here: {REFUSED[interface]}")
    if interface not in can.VALID_INTERFACES:
        raise BusError(f"unknown CAN interface {interface!r} (python-can knows: "
                       f"{', '.join(sorted(can.VALID_INTERFACES))})")
    return interface, channel


def open_bus(spec: str = DEFAULT_SPEC, **kwargs) -> can.BusABC:
    """Open a python-can bus from a spec string."""
    interface, channel = parse_spec(spec)
    if interface == "virtual":
        kwargs.setdefault("receive_own_messages", False)
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except Exception as exc:  # a backend may raise anything for a missing driver or device
        hint = ""
        if interface == "socketcan":
            hint = (" (is the interface up? `finhil vcan up` creates vcan0 where the kernel "
                    "has vcan)")
        raise BusError(f"cannot open {spec}: {exc}{hint}") from None


class TrafficLog:
    """Every frame on a bus, written to a candump-format file (python-can's CanutilsLogWriter,
    readable by can-utils and `cantools decode`), from a listening connection of its own."""

    def __init__(self, spec: str, path: str | Path) -> None:
        self.bus = open_bus(spec)
        self.writer = can.Logger(str(path))  # ".log" → candump -L format
        self.notifier = can.Notifier(self.bus, [self.writer], timeout=0.05)

    def close(self) -> None:
        self.notifier.stop()
        self.writer.stop()
        self.bus.shutdown()

    def __enter__(self) -> TrafficLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
