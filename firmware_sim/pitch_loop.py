"""The firmware's pitch loop (issue 27, finhil's departure from the thesis's structure): the
stern command gains k·(θ − θ_trim), read each period from the attitude sensor (SENS_ATTITUDE.Theta).

The design closes this loop before the thesis's procedure (`tools.design.lqg_ltr.augment`'s
`pitch_gain`): it moves the plant's slow heave–pitch mode, which every design without it leaves
in the closed loop, so the turn's pull on the stern settles within section 2.5's 60 s.

Integer-only: offset = round((θ_raw − θ_trim_raw)·mult / 2^shift) in the integrators' Q(cmd),
held within the fin's limit; the fin command is the integrator plus the offset, held within the
limit again. |θ_raw − trim| < 2^17 and mult < 2^31, so the product fits int64 (C).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from finhil.firmware_sim.fixed_point import round_shift

#: the multiplier's size: mult·2^−shift = k·lsb·2^qcmd with mult just under 2^30
MULT_BITS = 30


@dataclass(frozen=True)
class PitchLoop:
    """The image's pitch loop: the fin it moves (index in FIN_ORDER), the DBC signal it reads,
    its gain (rad of fin per rad), the signal's trim (raw counts) and the integer gain."""

    fin: int
    message: str
    signal: str
    gain_rad_per_rad: float
    trim_counts: int
    mult: int
    shift: int

    @property
    def key(self) -> str:
        return f"{self.message}.{self.signal}"


def integer_gain(gain: float, lsb: float, qcmd: int) -> tuple[int, int]:
    """(mult, shift) with mult·2^−shift = gain·lsb·2^qcmd (Q(cmd) counts per raw count): the one
    rule the builder writes and the loader checks."""
    k = abs(gain) * lsb * 2.0**qcmd
    if k == 0.0:
        return 0, 0
    shift = math.floor(math.log2(2.0**MULT_BITS / k))
    return round(math.copysign(k * 2.0**shift, gain)), shift


def offset(pl: PitchLoop, raw: int | None, limit: int) -> int:
    """The loop's offset (Q(cmd)) at the signal's raw value, within ±limit; no sample yet: 0."""
    if raw is None:
        return 0
    v = round_shift((raw - pl.trim_counts) * pl.mult, pl.shift) if pl.shift > 0 else (
        (raw - pl.trim_counts) * pl.mult)
    return limit if v > limit else -limit if v < -limit else v


def commands(cmd: list[int], off: int, pl: PitchLoop, limit: tuple[int, ...]) -> list[int]:
    """The fin commands (Q(cmd)) with the offset added to the loop's fin, within its limit."""
    out = list(cmd)
    v = out[pl.fin] + off
    lim = limit[pl.fin]
    out[pl.fin] = lim if v > lim else -lim if v < -lim else v
    return out
