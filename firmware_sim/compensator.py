"""The firmware's compensator step: integer-only, fixed-point, one call per control period.

Per step, with error counts e (Q(qe)), compensator states z (int32, Q(qx)) and fin-command
integrators cmd (int32, Q(qcmd), absolute fin angle):

1. error saturation: |e_k| ≤ emax_k (counted) — the overflow bounds assume it;
2. integrator increments Δ_i = C_i z + D_i e (int64 accumulator, Q(qC_i + qx); a value outside
   int64 raises — the builder's bounds make it impossible), rounded to Q(qcmd);
3. anti-windup and slew: |Δ_i| ≤ slew_i (the servo's rate limit over one period; counted);
   no integration toward a limit the command is already at (counted); the command is then held
   within ±limit_i (counted);
4. state update z_i ← [z_i +] round((A_i z + (B_i e) << sB_i) / 2^qA_i), saturated to int32
   (counted): the delta form adds z_i, the shift form does not;
5. the output: cmd rounded to Q(qout) (guard bits dropped).

The rounding rule is `fixed_point.round_shift` (round half up). No float is touched: the test
suite runs this on Python ints and checks it against an independent big-integer reference and
against the generated C, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from finhil.firmware_sim.fixed_point import INT32_MAX, INT32_MIN, INT64_MAX, INT64_MIN, round_shift
from finhil.firmware_sim.image import N_FINS, Image


@dataclass
class Counters:
    """Saturation and limiting events since boot (what FW_STATUS reports)."""

    error_clamped: list[int] = field(default_factory=lambda: [0, 0])
    state_saturated: int = 0
    rate_limited: list[int] = field(default_factory=lambda: [0, 0])
    position_limited: list[int] = field(default_factory=lambda: [0, 0])
    windup_held: list[int] = field(default_factory=lambda: [0, 0])


class Compensator:
    """The integer compensator of one image; `step` is the whole per-period computation."""

    def __init__(self, image: Image, anti_windup: bool = True) -> None:
        self.image = image
        self.anti_windup = anti_windup
        nz = lambda row: tuple((j, a) for j, a in enumerate(row) if a)  # noqa: E731
        # per row: nonzero (index, coefficient) pairs, error shift, rounding shift and half
        self._rows = tuple(
            (nz(image.A[i]), nz(image.B[i]), image.sB[i], image.qA[i], 1 << (image.qA[i] - 1),
             image.update == "delta", i)
            for i in range(len(image.A)))
        self._fins = tuple(
            (nz(image.C[i]), nz(image.D[i]), image.sD[i], image.shift_C[i],
             1 << (image.shift_C[i] - 1), image.slew[i], image.cmd_limit[i], i)
            for i in range(N_FINS))
        self.counters = Counters()
        self.z = [0] * len(image.A)
        self.cmd = list(image.trim_cmd)
        self.reset()

    def reset(self, cmd: list[int] | None = None) -> None:
        """Bumpless (re)start: compensator states zero, commands at `cmd` (default: trim)."""
        self.z = [0] * len(self.image.A)
        self.cmd = list(self.image.trim_cmd if cmd is None else cmd)
        lim = self.image.cmd_limit
        self.cmd = [max(-lim[i], min(lim[i], c)) for i, c in enumerate(self.cmd)]

    def output(self) -> tuple[int, int]:
        """The fin commands in Q(qout): the integrators with their guard bits rounded off."""
        s = self.image.qcmd - self.image.qout
        return round_shift(self.cmd[0], s), round_shift(self.cmd[1], s)

    def step(self, e0: int, e1: int) -> tuple[int, int]:
        """One control period: error counts in, fin-command counts (Q(qout)) out."""
        img = self.image
        e = self._clamped(int(e0), int(e1))  # numpy integers in, Python ints (checked) inside
        self._integrate(e)
        self.z = self._next_states(e)
        cmd = self.cmd
        s = img.qcmd - img.qout
        if self.anti_windup:
            return round_shift(cmd[0], s), round_shift(cmd[1], s)
        # without anti-windup the servo clamps what the free integrator asks for
        lim = img.cmd_limit
        return (round_shift(max(-lim[0], min(lim[0], cmd[0])), s),
                round_shift(max(-lim[1], min(lim[1], cmd[1])), s))

    def _clamped(self, e0: int, e1: int) -> tuple[int, int]:
        """Step 1: the errors saturated at ±emax (counted)."""
        em = self.image.emax
        cnt = self.counters
        if e0 > em[0] or e0 < -em[0]:
            e0 = em[0] if e0 > 0 else -em[0]
            cnt.error_clamped[0] += 1
        if e1 > em[1] or e1 < -em[1]:
            e1 = em[1] if e1 > 0 else -em[1]
            cnt.error_clamped[1] += 1
        return e0, e1

    def _integrate(self, e: tuple[int, int]) -> None:
        """Steps 2-3: the fin-command integrators advanced by their increments from the
        current state and error (int64 accumulators), limited."""
        z, cmd, limited = self.z, self.cmd, self._limited
        for crow, drow, sd, sh, half, slew, lim, i in self._fins:
            acc = 0
            for j, c in crow:
                acc += c * z[j]
            de = 0
            for k, d in drow:
                de += d * e[k]
            acc += de << sd
            if acc > INT64_MAX or acc < INT64_MIN:
                raise OverflowError("integrator accumulator outside int64: image bounds wrong")
            delta = (acc + half) >> sh  # the rounding rule: round half up
            if self.anti_windup:
                cmd[i] = limited(i, cmd[i], delta, slew, lim)
            else:  # plain integrator, saturated only at the int32 range
                v = cmd[i] + delta
                cmd[i] = INT32_MAX if v > INT32_MAX else INT32_MIN if v < INT32_MIN else v

    def _limited(self, i: int, c: int, delta: int, slew: int, lim: int) -> int:
        """Step 3: fin `i`'s command `c` moved by `delta`, slewed to ±slew, not integrating
        toward a limit it is at, held within ±lim (each counted)."""
        cnt = self.counters
        if delta > slew:
            delta = slew
            cnt.rate_limited[i] += 1
        elif delta < -slew:
            delta = -slew
            cnt.rate_limited[i] += 1
        if (delta > 0 and c >= lim) or (delta < 0 and c <= -lim):
            delta = 0
            cnt.windup_held[i] += 1
        v = c + delta
        if v > lim:
            v = lim
            cnt.position_limited[i] += 1
        elif v < -lim:
            v = -lim
            cnt.position_limited[i] += 1
        return v

    def _next_states(self, e: tuple[int, int]) -> list[int]:
        """Step 4: the compensator states' update, each saturated to int32 (counted)."""
        z = self.z
        cnt = self.counters
        new = [0] * len(z)
        for arow, brow, sb, qa, half, delta_form, i in self._rows:
            acc = 0
            for j, a in arow:
                acc += a * z[j]
            be = 0
            for k, b in brow:
                be += b * e[k]
            acc += be << sb
            if acc > INT64_MAX or acc < INT64_MIN:
                raise OverflowError("state accumulator outside int64: image bounds wrong")
            v = (acc + half) >> qa
            if delta_form:
                v += z[i]
            if v > INT32_MAX:
                v = INT32_MAX
                cnt.state_saturated += 1
            elif v < INT32_MIN:
                v = INT32_MIN
                cnt.state_saturated += 1
            new[i] = v
        return new
