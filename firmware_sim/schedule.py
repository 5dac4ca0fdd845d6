"""Gain scheduling in the integer firmware: several gain sets of one compensator, chosen or
blended from the measured speed and bearing rate (thesis 5.4, both of its schedulers).

The image's `schedule` block (checked by `firmware_sim.image`) holds a rectangular grid of gain
sets over two scheduling variables read from the sensor frames the firmware already has: the
speed log (SENS_SPEED.U) and the rate gyro's bearing rate (the controller's first output,
SENS_DEPTH.PsiDot or SENS_RATES.R), each as raw CAN counts. Every set is the same compensator
(12 states, 2 integrators) in one common realization — the design's own coordinates (the
estimated augmented-plant state), scaled alike — with common Q formats and row exponents, so

- switching (`mode = "switch"`, thesis 5.4 (1)): each grid node owns the box between the
  midpoints to its neighbours; the active set changes only when the measurement leaves its box
  widened by the hysteresis band (no chatter). The transfer is bumpless: the fin-command
  integrators (absolute fin angles) are kept, so the fin command is continuous, and the states
  carry over unchanged (they mean the same estimated plant state in every set); the first
  increment after the switch is limited to the servo rate like every other one;
- interpolation (`mode = "interpolate"`, thesis 5.4 (2), Lively): every coefficient is the
  bilinear blend of its four corner sets at the measured point, with integer weights.

Integer kernels, each with its proved bound (tests check them against exact rationals):

- `fraction`: the position inside a cell, f = ⌊x·R_i / 2^RECIP_SHIFT⌋ with
  R_i = ⌊2^(QW+RECIP_SHIFT)/d_i⌋ (x = v − b_i clamped to [0, d_i]): 0 ≤ F − f < 1 + x/2^RECIP_SHIFT
  ≤ 2 for the exact F = x·2^QW/d_i, since d_i < 2^RECIP_SHIFT (16-bit signals: d_i < 2^17);
  x·R_i < 2^17·2^(QW+RECIP_SHIFT) = 2^49: int64.
- `blend`: c = round_half_up(Σ w_k c_k / 2^(2·QW)), weights w = (W−fs)(W−fr), (W−fs)fr, fs(W−fr),
  fs·fr with W = 2^QW (they sum to W²): c − exact ∈ (−½, ½], and min c_k ≤ c ≤ max c_k (a
  convex combination of integers rounded stays between them), so the accumulator bound the
  image proves with the elementwise largest |coefficient| over the sets holds for every blend;
  |Σ w_k c_k| ≤ 2^(2·QW)·2^31 = 2^55: int64.
"""

from __future__ import annotations

from finhil.bus.wire import WIRE
from finhil.firmware_sim.compensator import Compensator
from finhil.firmware_sim.image import Image
from finhil.firmware_sim.schedule_axis import Axis, blend, fraction

#: what FW_SCHED.Switches wraps at: 2 ** its length in the DBC
SWITCHES_MODULUS = WIRE.modulus("FW_SCHED", "Switches")


def region(axis: Axis, v: int, current: int) -> int:
    """The region holding v along one axis; the current one is kept while v stays within its
    box widened by the hysteresis band."""
    e = axis.edges
    n = len(axis.breaks)
    h = axis.hysteresis
    lo_ok = current == 0 or v >= e[current - 1] - h
    hi_ok = current == n - 1 or v < e[current] + h
    if lo_ok and hi_ok:
        return current
    k = 0
    while k < n - 1 and v >= e[k]:
        k += 1
    return k


class ScheduledCompensator(Compensator):
    """The compensator of a scheduled image: `schedule(speed, rate)` before each `step` picks
    (switch) or blends (interpolate) the gain set from the raw measurements."""

    def __init__(self, image: Image, anti_windup: bool = True) -> None:
        sch = image.schedule
        if sch is None:
            raise ValueError("not a scheduled image")
        self.sch = sch
        self.active = sch.default_set
        self.switches = 0
        self.cell = (-1, -1, -1, -1)
        self._cache: dict[tuple, tuple] = {}
        super().__init__(image, anti_windup)
        self._load(*sch.sets[self.active])

    def _load(self, A, B, C, D) -> None:
        img = self.image
        nz = lambda row: tuple((j, a) for j, a in enumerate(row) if a)  # noqa: E731
        self._rows = tuple((nz(A[i]), nz(B[i]), sb, qa, 1 << (qa - 1), img.update == "delta", i)
                           for i, (sb, qa) in enumerate(zip(img.sB, img.qA, strict=True)))
        self._fins = tuple((nz(C[i]), nz(D[i]), img.sD[i], img.shift_C[i],
                            1 << (img.shift_C[i] - 1), img.slew[i], img.cmd_limit[i], i)
                           for i in range(len(C)))

    def set_index(self, i_s: int, i_r: int) -> int:
        """The set at grid node (speed index, rate index)."""
        return i_s * len(self.sch.rate.breaks) + i_r

    def force(self, index: int) -> None:
        """Switch to a set now (bumpless: states and integrators kept), e.g. in a test."""
        if index != self.active:
            self.active = index
            self.switches += 1
            self._load(*self.sch.sets[index])

    def report(self) -> dict[str, int]:
        """FW_SCHED's raw signals: the set in use and the switches (switch), or the cell's
        lowest corner set and the fractions that weight the blend (interpolate; the default
        set and zeros before the first blend)."""
        if self.sch.mode == "switch":
            return {"Mode": 0, "Set": self.active, "SpeedFrac": 0, "RateFrac": 0,
                    "Switches": self.switches % SWITCHES_MODULUS}
        i_s, i_r, fs, fr = self.cell
        if i_s < 0:
            return {"Mode": 1, "Set": self.active, "SpeedFrac": 0, "RateFrac": 0, "Switches": 0}
        return {"Mode": 1, "Set": self.set_index(i_s, i_r), "SpeedFrac": fs, "RateFrac": fr,
                "Switches": 0}

    def schedule(self, speed: int, rate: int) -> None:
        """Choose or blend the gain set for this period from the raw scheduling counts."""
        sch = self.sch
        if sch.mode == "switch":
            nr = len(sch.rate.breaks)
            cur_s, cur_r = divmod(self.active, nr)
            self.force(self.set_index(region(sch.speed, speed, cur_s),
                                      region(sch.rate, rate, cur_r)))
            return
        i_s, fs = fraction(sch.speed, speed)
        i_r, fr = fraction(sch.rate, rate)
        key = (i_s, i_r, fs, fr)
        if key == self.cell:
            return
        self.cell = key
        rows = self._cache.get(key)
        if rows is None:
            rows = blended_set(self.sch, i_s, i_r, fs, fr)
            if len(self._cache) > 4096:
                self._cache.clear()
            self._cache[key] = rows
        self._load(*rows)


def blended_set(sch, i_s: int, i_r: int, fs: int, fr: int) -> tuple:
    """(A, B, C, D) blended from the cell's four corner sets (the same set when an axis has
    one breakpoint)."""
    nr = len(sch.rate.breaks)
    j_s = min(i_s + 1, len(sch.speed.breaks) - 1)
    j_r = min(i_r + 1, nr - 1)
    s00, s01 = sch.sets[i_s * nr + i_r], sch.sets[i_s * nr + j_r]
    s10, s11 = sch.sets[j_s * nr + i_r], sch.sets[j_s * nr + j_r]
    out = []
    for m in range(4):
        out.append(tuple(
            tuple(blend(a, b, c, d, fs, fr) for a, b, c, d in zip(r0, r1, r2, r3, strict=True))
            for r0, r1, r2, r3 in zip(s00[m], s01[m], s10[m], s11[m], strict=True)))
    return tuple(out)
