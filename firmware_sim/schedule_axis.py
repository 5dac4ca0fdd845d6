"""The gain schedule's axes as the image stores them: the scheduling modes, the weight format
(QW, RECIP_SHIFT), one axis (its DBC signal, breakpoints, reciprocals, hysteresis) and the
reciprocal of an interval. Shared by the image, which checks a schedule block, and by the
scheduled step (`firmware_sim.schedule`), which runs one; neither imports the other for it."""

from __future__ import annotations

from dataclasses import dataclass

QW = 12  # weight bits: fractions of a cell in units of 2^-12
RECIP_SHIFT = 20  # the reciprocal's extra bits (> 17: any 16-bit signal's interval)
MODES = ("switch", "interpolate")


@dataclass(frozen=True)
class Axis:
    """One scheduling variable: its DBC signal, the grid's breakpoints in raw counts
    (ascending), the reciprocal multipliers of the intervals and the switching band."""

    message: str
    signal: str
    breaks: tuple[int, ...]
    recip: tuple[int, ...]
    hysteresis: int  # counts the measurement must pass a region edge by before a switch

    @property
    def key(self) -> str:
        return f"{self.message}.{self.signal}"

    @property
    def edges(self) -> tuple[int, ...]:
        """The region edges: midpoints between neighbouring breakpoints (floor)."""
        b = self.breaks
        return tuple((b[i] + b[i + 1]) >> 1 for i in range(len(b) - 1))


def reciprocal(d: int) -> int:
    """The multiplier of an interval of d counts: ⌊2^(QW+RECIP_SHIFT) / d⌋ (d ≥ 1)."""
    return (1 << (QW + RECIP_SHIFT)) // d
