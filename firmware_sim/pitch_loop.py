"""The firmware's pitch loop (issue 27, finhil's departure from the thesis's structure): the
stern command gains k·(θ − θ_ref), θ read each period from the attitude sensor
(SENS_ATTITUDE.Theta).

The design closes this loop before the thesis's procedure (`tools.design.lqg_ltr.augment`'s
`pitch_gain`): it moves the plant's slow heave–pitch mode, which every design without it leaves
in the closed loop, so the turn's pull on the stern settles within section 2.5's 60 s.

The loop holds θ to the commands' steady pitch, not to the trim's: θ_ref = θ_trim + Σ m_j·(the
command of output j − its trim) (`tools.design.lqg_ltr.steady_pitch`; m_j nonzero for the
outputs of `tools.design.point.PITCH_REFERENCE_OUTPUTS`, ż), so a held climb costs the loop —
and the stern's integrator, which would otherwise carry k·Δθ to its limit — nothing. The θ_ref
applied follows that target through a first-order lag of REFERENCE_TAU_S (a large command's new
pitch asks the stern for no kick), exactly as the design's linear analysis models it, and
starts at the target when the loop is armed.

Integer-only: θ_ref = θ_trim_raw + Σ round((cmd_j − trim_j)·mult_j / 2^shift_j) in θ's raw
counts; offset = round((θ_raw − θ_ref)·mult / 2^shift) in the integrators' Q(cmd), held within
the fin's limit; the fin command is the integrator plus the offset, held within the limit
again. Every difference is below 2^18 and every multiplier below 2^31, so each product fits
int64 (C).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from finhil.firmware_sim.fixed_point import round_shift

#: the multiplier's size: mult·2^−shift = k·lsb·2^qcmd with mult just under 2^30
MULT_BITS = 30
#: the time constant of θ_ref's lag (s): the design's (`analysis.closed_loop`) and the
#: firmware's; the applied θ_ref is kept with REFERENCE_FRAC_BITS below the count, its
#: per-period weight 1 − e^(−T/τ) in Q(REFERENCE_QA)
REFERENCE_TAU_S = 5.0
REFERENCE_FRAC_BITS = 16
REFERENCE_QA = 24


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
    #: per controlled output (the image's order): its trim (raw counts of its signal) and the
    #: reference's integer ratio, θ counts per command count (mult, shift)
    reference: tuple[tuple[int, int, int], ...] = ()
    ref_weight: int = 1 << REFERENCE_QA  # the lag's weight per period, Q(REFERENCE_QA)

    @property
    def key(self) -> str:
        return f"{self.message}.{self.signal}"


def integer_gain(gain: float, lsb: float, qcmd: int) -> tuple[int, int]:
    """(mult, shift) with mult·2^−shift = gain·lsb·2^qcmd (Q(cmd) counts per raw count): the one
    rule the builder writes and the loader checks."""
    k = abs(gain) * lsb * 2.0**qcmd
    if k < 2.0**-32:  # below a count per 2^32 counts: none (and a shift within int64's)
        return 0, 0
    shift = math.floor(math.log2(2.0**MULT_BITS / k))
    return round(math.copysign(k * 2.0**shift, gain)), shift


def reference(pl: PitchLoop, command: list[int] | tuple[int, ...]) -> int:
    """θ_ref in θ's raw counts for the commanded outputs (raw counts of their signals)."""
    ref = pl.trim_counts
    for c, (trim, mult, shift) in zip(command, pl.reference, strict=True):
        ref += round_shift((c - trim) * mult, shift)
    return ref


def reference_weight(period_s: float, tau_s: float = REFERENCE_TAU_S) -> int:
    """The lag's weight per period, round((1 − e^(−T/τ))·2^REFERENCE_QA): the exact discrete
    first-order lag (the builder's and the loader's rule)."""
    return round(-math.expm1(-period_s / tau_s) * 2**REFERENCE_QA)


def lagged(applied: int, target: int, weight: int) -> int:
    """θ_ref applied after one period (Q(REFERENCE_FRAC_BITS) θ counts): toward target (θ
    counts) by its weight. |target·2^F − applied| < 2^35 and weight ≤ 2^24: int64 holds it."""
    return applied + round_shift(((target << REFERENCE_FRAC_BITS) - applied) * weight,
                                 REFERENCE_QA)


def applied_counts(applied: int) -> int:
    """The applied θ_ref in θ counts (rounded)."""
    return round_shift(applied, REFERENCE_FRAC_BITS)


def offset(pl: PitchLoop, raw: int | None, ref: int, limit: int) -> int:
    """The loop's offset (Q(cmd)) at θ's raw value and the applied θ_ref (counts), within
    ±limit; no θ sample yet: 0."""
    if raw is None:
        return 0
    v = round_shift((raw - ref) * pl.mult, pl.shift)
    return limit if v > limit else -limit if v < -limit else v


def commands(cmd: list[int], off: int, pl: PitchLoop, limit: tuple[int, ...]) -> list[int]:
    """The fin commands (Q(cmd)) with the offset added to the loop's fin, within its limit."""
    out = list(cmd)
    v = out[pl.fin] + off
    lim = limit[pl.fin]
    out[pl.fin] = lim if v > lim else -lim if v < -lim else v
    return out
