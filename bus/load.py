"""Bus-load accounting: frame lengths with worst-case bit stuffing, and load per period.

A classical CAN data frame with an 11-bit ID has 34 + 8n bits between start of frame and the end
of the CRC field that are subject to bit stuffing (SOF, ID, RTR, IDE, r0, DLC, data, CRC), at
worst one stuff bit per 4 after the first: ⌊(34 + 8n − 1)/4⌋; then the CRC delimiter, ACK slot
and delimiter and 7 EOF bits (10), and 3 bits of interframe space. A 29-bit ID adds 20 bits
(SRR, IDE and the 18-bit extension) to the stuffed part.
"""

from __future__ import annotations

from collections.abc import Iterable

from cantools.database.can import Database

from finhil.bus.wire import WIRE, WireFacts

DEFAULT_BITRATE = WIRE.bitrate()  # the shipped database's BusBitrate


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case bits on the wire for one data frame, interframe space included."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classical CAN DLC is 0..8, got {dlc}")
    stuffed = (54 if extended else 34) + 8 * dlc
    return stuffed + (stuffed - 1) // 4 + 10 + 3


def budget(db: Database, bitrate: int | None = None) -> dict:
    """Load from the DBC's cycle times: per message bits/s, and the total in percent (at the
    database's own BusBitrate unless `bitrate` is given)."""
    if bitrate is None:
        bitrate = WireFacts(db).bitrate()
    rows = {}
    total = 0.0
    for m in db.messages:
        if not m.cycle_time:
            continue
        bits = frame_bits(m.length, m.is_extended_frame)
        bps = bits * 1000.0 / m.cycle_time
        rows[m.name] = {"bits": bits, "cycle_ms": m.cycle_time, "bits_per_s": bps}
        total += bps
    return {"bitrate": bitrate, "messages": rows, "bits_per_s": total,
            "load_percent": 100.0 * total / bitrate}


def measured(frames: Iterable[tuple[int, bool]], duration_s: float,
             bitrate: int = DEFAULT_BITRATE) -> dict:
    """Load of observed traffic: (dlc, extended) per frame over `duration_s` of bus time."""
    bits = 0
    n = 0
    for dlc, ext in frames:
        bits += frame_bits(dlc, ext)
        n += 1
    if duration_s <= 0:
        raise ValueError("duration must be positive")
    return {"frames": n, "bits": bits, "bits_per_s": bits / duration_s,
            "load_percent": 100.0 * bits / duration_s / bitrate}
