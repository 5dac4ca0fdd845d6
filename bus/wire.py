"""The wire facts nodes act on, read from the CAN database (bus/finhil.dbc): enumerations from
its value tables, bit names from `FlagBits`, the OP_PARAM ranges from `ParamRanges`, counter
widths (as moduli) from its signals, frame IDs, CANopen node IDs and the bitrate.

Derived when imported, not generated into a module: every node loads the DBC anyway (bus.codec,
cached per path), reading these takes a millisecond, and no generated file can fall behind the
DBC beside it. A node run over another database (a test's copy) asks with that database:
`WireFacts(db)`. The C firmware gets the same facts as `fw_wire.h`
(tools/firmware/wire_header.py, from the same functions).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import IntEnum

from cantools.database.can import Database, Signal

from finhil.bus.codec import database

HEARTBEAT_BASE = 0x700  # CANopen: heartbeat ID = 0x700 + node ID
_RANGE = re.compile(r"\s*([A-Z_][A-Z0-9_]*)\s+(-?\d+)\.\.(-?\d+)\s*")


class WireError(ValueError):
    """A DBC that lacks a fact a node needs, or states it malformed."""


def _signal(db: Database, message: str, signal: str) -> Signal:
    try:
        return db.get_message_by_name(message).get_signal_by_name(signal)
    except KeyError as exc:
        raise WireError(f"the CAN database has no signal {message}.{signal}") from exc


def _attribute(db: Database, message: str, signal: str, name: str) -> str:
    s = _signal(db, message, signal)
    a = s.dbc.attributes.get(name) if s.dbc else None
    if a is None or not a.value:
        raise WireError(f"{message}.{signal}: no {name} attribute in the CAN database")
    return str(a.value)


@dataclass(frozen=True)
class WireFacts:
    """The facts of one database (the shipped one unless given)."""

    db: Database

    def choices(self, message: str, signal: str) -> dict[str, int]:
        """A signal's value table, name → raw value (VAL_)."""
        s = _signal(self.db, message, signal)
        if not s.choices:
            raise WireError(f"{message}.{signal}: no value table in the CAN database")
        return {str(name): int(v) for v, name in s.choices.items()}

    def enum(self, name: str, message: str, signal: str, module: str) -> type[IntEnum]:
        """The value table as an IntEnum (`module`: where it is defined, for pickling)."""
        return IntEnum(name, self.choices(message, signal), module=module)

    def flag_bits(self, message: str, signal: str) -> dict[str, int]:
        """A bit set's bit numbers by name (its `FlagBits` attribute, bit 0 first)."""
        names = _attribute(self.db, message, signal, "FlagBits").split()
        length = _signal(self.db, message, signal).length
        if len(names) > length or len(set(names)) != len(names):
            raise WireError(f"{message}.{signal}: FlagBits names {len(names)} bits, "
                            f"the signal has {length} (or a name twice)")
        return {n: i for i, n in enumerate(names)}

    def modulus(self, message: str, signal: str) -> int:
        """What a counter signal wraps at: 2 ** its length."""
        return 1 << _signal(self.db, message, signal).length

    def frame_id(self, message: str) -> int:
        return self.db.get_message_by_name(message).frame_id

    def node_id(self, heartbeat: str) -> int:
        """A node's CANopen ID, from its heartbeat frame's ID (0x700 + node ID)."""
        return self.frame_id(heartbeat) - HEARTBEAT_BASE

    def bitrate(self) -> int:
        """The bus bitrate (the database's BusBitrate)."""
        a = self.db.dbc.attributes.get("BusBitrate") if self.db.dbc else None
        if a is None:
            raise WireError("no BusBitrate attribute in the CAN database")
        return int(a.value)

    def param_ranges(self) -> dict[int, tuple[str, int, int]]:
        """OP_PARAM: Index → (its name in the value table, lowest, highest value), from
        OP_PARAM.Value's `ParamRanges` attribute ("NAME lo..hi, ..."), every Index named."""
        text = _attribute(self.db, "OP_PARAM", "Value", "ParamRanges")
        index = self.choices("OP_PARAM", "Index")
        value = _signal(self.db, "OP_PARAM", "Value")
        ranges = {}
        for item in text.split(","):
            m = _RANGE.fullmatch(item)
            if m is None:
                raise WireError(f"OP_PARAM.Value ParamRanges: {item.strip()!r} is not NAME lo..hi")
            name, lo, hi = m.group(1), int(m.group(2)), int(m.group(3))
            if name not in index:
                raise WireError(f"OP_PARAM.Value ParamRanges: {name} is no OP_PARAM.Index value")
            if not value.minimum <= lo <= hi <= value.maximum:
                raise WireError(f"OP_PARAM.Value ParamRanges: {name} {lo}..{hi} is empty or "
                                "beyond the signal's range")
            ranges[index[name]] = (name, lo, hi)
        missing = sorted(set(index) - {n for n, _lo, _hi in ranges.values()})
        if missing:
            raise WireError(f"OP_PARAM.Value ParamRanges: no range for {', '.join(missing)}")
        return dict(sorted(ranges.items()))


WIRE = WireFacts(database())  # the shipped database's
