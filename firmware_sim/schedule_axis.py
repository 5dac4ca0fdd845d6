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


def fraction(axis: Axis, v: int) -> tuple[int, int]:
    """The cell index and the position in it, 0…2^QW, of a measured value (clamped to the
    grid: outside it, the edge cell's end)."""
    b = axis.breaks
    n = len(b)
    if n == 1:
        return 0, 0
    i = 0
    while i < n - 2 and v >= b[i + 1]:
        i += 1
    d = b[i + 1] - b[i]
    x = v - b[i]
    x = 0 if x < 0 else d if x > d else x
    return i, (x * axis.recip[i]) >> RECIP_SHIFT


def blend(c00: int, c01: int, c10: int, c11: int, fs: int, fr: int) -> int:
    """The bilinear blend of four corner coefficients at fractions fs, fr (Q(QW)), rounded
    half up: c00 at (0, 0), c01 at (0, W), c10 at (W, 0), c11 at (W, W)."""
    w = 1 << QW
    gs, gr = w - fs, w - fr
    acc = c00 * gs * gr + c01 * gs * fr + c10 * fs * gr + c11 * fs * fr
    return (acc + (1 << (2 * QW - 1))) >> (2 * QW)
