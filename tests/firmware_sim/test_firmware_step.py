"""The integer firmware step (issue 5 §3) and its fidelity against float64 (§5).

The step is checked against an independent reference written here from the documented
behaviour (the docstrings of `firmware_sim.compensator` and `firmware_sim.fixed_point`), not from
the code: each fixed-point quantity is computed as an exact rational (`fractions.Fraction`) from
what its Q format *means* (count · 2^-q), and rounded half up by `floor(x + 1/2)`. The two must
agree bit for bit. Then: no float anywhere in the step (types, and a line tracer that looks at
every local of every executed line), anti-windup against the same case without it, slew,
bumpless start, counters, and the int64 accumulator bound.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from image_support import resealed
from step_support import tie_cases

from finhil.firmware_sim import compensator as comp_mod
from finhil.firmware_sim import fixed_point
from finhil.firmware_sim.compensator import Compensator
from finhil.firmware_sim.fixed_point import round_shift, sat32
from finhil.firmware_sim.image import Image, from_dict

Z_MAX = 2**31 - 1  # the documented symmetric int32 range of every saturated store
I64_MAX, I64_MIN = 2**63 - 1, -(2**63)
HALF = Fraction(1, 2)


# ------------------------------------------------------------- the independent reference


def rhu(x: Fraction) -> int:
    """Round half up (to nearest, ties toward +∞), on an exact rational."""
    return math.floor(x + HALF)


def clamp(v: int, lim: int) -> tuple[int, bool]:
    """v held within ±lim, and whether it had to be."""
    if v > lim:
        return lim, True
    if v < -lim:
        return -lim, True
    return v, False


@dataclass
class RefCounters:
    """The same events as `Counters`, counted by the reference."""

    error_clamped: list[int] = field(default_factory=lambda: [0, 0])
    state_saturated: int = 0
    rate_limited: list[int] = field(default_factory=lambda: [0, 0])
    position_limited: list[int] = field(default_factory=lambda: [0, 0])
    windup_held: list[int] = field(default_factory=lambda: [0, 0])


class Reference:
    """The documented step, in exact rationals.

    z_i counts 2^-qx, e_k counts 2^-qe, cmd_i counts 2^-qcmd, the outputs count 2^-qout, and a
    coefficient of row i of A (B, C, D) counts 2^-qA_i (2^-qB_i, 2^-qC_i, 2^-qD_i). For the delta
    update the A coefficients stand for Φ − I. Per period: clamp e to ±emax; the integrator
    increment Δ_i = C_i z + D_i e in rad, to the nearest 2^-qcmd (half up); with anti-windup
    |Δ_i| ≤ slew_i, Δ_i = 0 when it points toward a limit cmd_i is already at, cmd_i + Δ_i held in
    ±limit_i; without it cmd_i + Δ_i held only in the int32 range and the *output* held at the
    limit; z_i ← [z_i +] (A_i z + B_i e) to the nearest 2^-qx, held in the symmetric int32
    range; the outputs are cmd to the nearest 2^-qout.
    """

    def __init__(self, img: Image, anti_windup: bool = True) -> None:
        self.img = img
        self.anti_windup = anti_windup
        self.z = [0] * len(img.A)
        self.cmd = list(img.trim_cmd)
        self.counters = RefCounters()
        self.max_acc_bits = 0.0  # the largest accumulator seen, log2 (the int64 proof's subject)

    def _acc(self, counts: Fraction, q_extra: int) -> None:
        """Record the accumulator holding `counts` (a value in the row's output counts) with
        q_extra more fraction bits: it must be an exact integer inside int64."""
        acc = counts * 2**q_extra
        assert acc.denominator == 1, "the accumulator is not exact in its Q format"
        assert I64_MIN <= acc <= I64_MAX, f"accumulator {acc} outside int64"
        if acc:
            self.max_acc_bits = max(self.max_acc_bits, math.log2(abs(int(acc))))

    def _row(self, a_row: Sequence[int], qa: int, b_row: Sequence[int], qb: int,
             e: list[int], q_to: int) -> Fraction:
        """(a_row/2^qa)·(z/2^qx) + (b_row/2^qb)·(e/2^qe) in counts of 2^-q_to, exactly. Each
        row's coefficients share one exponent, so it comes out of the sums."""
        img = self.img
        za = sum(a * z for a, z in zip(a_row, self.z, strict=True))
        eb = sum(b * v for b, v in zip(b_row, e, strict=True))
        return (Fraction(za * 2**q_to, 2 ** (qa + img.qx))
                + Fraction(eb * 2**q_to, 2 ** (qb + img.qe)))

    def step(self, e0: int, e1: int) -> tuple[int, int]:
        """One documented period: error counts in, fin-command counts (Q(qout)) out."""
        img, cnt = self.img, self.counters
        e = []
        for k, v in enumerate((e0, e1)):
            v, hit = clamp(v, img.emax[k])
            cnt.error_clamped[k] += hit
            e.append(v)
        for i in range(2):
            d = self._row(img.C[i], img.qC[i], img.D[i], img.qD[i], e, img.qcmd)
            self._acc(d, img.qC[i] + img.qx - img.qcmd)
            delta = rhu(d)
            if self.anti_windup:
                delta, hit = clamp(delta, img.slew[i])
                cnt.rate_limited[i] += hit
                lim = img.cmd_limit[i]
                if (delta > 0 and self.cmd[i] >= lim) or (delta < 0 and self.cmd[i] <= -lim):
                    delta = 0
                    cnt.windup_held[i] += 1
                self.cmd[i], hit = clamp(self.cmd[i] + delta, lim)
                cnt.position_limited[i] += hit
            else:
                self.cmd[i], _ = clamp(self.cmd[i] + delta, Z_MAX)
        new = []
        for i in range(len(self.z)):
            x = self._row(img.A[i], img.qA[i], img.B[i], img.qB[i], e, img.qx)
            self._acc(x, img.qA[i])
            v = rhu(x) + (self.z[i] if img.update == "delta" else 0)
            v, hit = clamp(v, Z_MAX)
            cnt.state_saturated += hit
            new.append(v)
        self.z = new
        scale = 2 ** (img.qcmd - img.qout)
        out = []
        for i in range(2):
            c = self.cmd[i] if self.anti_windup else clamp(self.cmd[i], img.cmd_limit[i])[0]
            out.append(rhu(Fraction(c, scale)))
        return out[0], out[1]


def snapshot(c: Compensator | Reference) -> tuple:
    """Everything observable of a compensator (the firmware one or the reference)."""
    k = c.counters
    return (tuple(c.z), tuple(c.cmd), tuple(k.error_clamped), k.state_saturated,
            tuple(k.rate_limited), tuple(k.position_limited), tuple(k.windup_held))


def mixed_inputs(img: Image, n: int, seed: int) -> list[tuple[int, int]]:
    """Random error counts: a third uniform over ±1.5·emax, a third small (±1 % of emax), a
    sixth exact extremes (0, ±1, ±emax, ±(emax+1), ±(2^31−1), −2^31), a sixth held steps."""
    rng = np.random.default_rng(seed)
    em = np.array(img.emax)
    out = []
    while len(out) < n:
        kind = rng.integers(6)
        if kind < 2:
            e = rng.uniform(-1.5, 1.5, 2) * em
        elif kind < 4:
            e = rng.uniform(-0.01, 0.01, 2) * em
        elif kind == 4:
            e = [rng.choice([0, 1, -1, m, -m, m + 1, -m - 1, Z_MAX, -Z_MAX, -(2**31)])
                 for m in em]
        else:
            level = rng.uniform(-1.2, 1.2, 2) * em
            out += [(int(level[0]), int(level[1]))] * int(rng.integers(5, 60))
            continue
        out.append((int(e[0]), int(e[1])))
    return out[:n]


# --------------------------------------------------------------------- the numeric kernels


@settings(max_examples=400, deadline=None)
@given(acc=st.integers(I64_MIN, I64_MAX), s=st.integers(0, 62))
def test_round_shift_is_round_half_up(acc: int, s: int) -> None:
    """round_shift(acc, s) is acc / 2^s to the nearest integer, ties toward +∞, exactly."""
    got = round_shift(acc, s)
    assert type(got) is int
    assert got == rhu(Fraction(acc, 2**s))


@given(acc=st.integers(-(2**40), 2**40), s=st.integers(1, 30))
def test_round_shift_ties_go_up(acc: int, s: int) -> None:
    """An exact half (acc + ½)·2^s lands on acc + 1 (never on acc), for either sign."""
    assert round_shift(acc * 2**s + 2 ** (s - 1), s) == acc + 1


@given(v=st.integers(-(2**70), 2**70))
def test_sat32_is_the_symmetric_int32_clamp(v: int) -> None:
    """sat32 clamps to ±(2^31 − 1) and reports exactly when it did."""
    got, hit = sat32(v)
    assert got == max(-Z_MAX, min(Z_MAX, v))
    assert hit == (abs(v) > Z_MAX)


@given(x=st.floats(-1e3, 1e3, allow_nan=False), q=st.integers(0, 40))
def test_to_q_is_nearest(x: float, q: int) -> None:
    """The builder's quantizer: the nearest integer to x·2^q (|error| ≤ ½ count)."""
    got = fixed_point.to_q(x, q)
    assert abs(Fraction(got) - Fraction(x) * 2**q) <= HALF


def test_check_acc_bounds() -> None:
    """The accumulator check accepts exactly the int64 range."""
    assert fixed_point.check_acc(I64_MAX) == I64_MAX and fixed_point.check_acc(I64_MIN) == I64_MIN
    for bad in (I64_MAX + 1, I64_MIN - 1):
        with pytest.raises(OverflowError):
            fixed_point.check_acc(bad)


# ---------------------------------------------------------------- no float in the step


def test_step_on_python_ints_keeps_everything_int(img: Image) -> None:
    """Every state, integrator, output and counter is a Python `int` (not float, not numpy)
    after steps that hit every branch (clamps, limits, slews, saturated states)."""
    c = Compensator(img)
    c.z = [Z_MAX if j % 2 else -Z_MAX for j in range(12)]
    for e in mixed_inputs(img, 1500, seed=3):
        out = c.step(*e)
        assert all(type(v) is int for v in (*out, *c.z, *c.cmd))
    k = c.counters
    counts = [*k.error_clamped, k.state_saturated, *k.rate_limited, *k.position_limited,
              *k.windup_held]
    assert all(type(v) is int for v in counts)
    assert k.state_saturated and all(k.error_clamped) and all(k.rate_limited)


def test_numpy_int64_inputs_give_identical_results(img: Image) -> None:
    """The same inputs as numpy int64 scalars give the same outputs and states, step by step."""
    a, b = Compensator(img), Compensator(img)
    for e in mixed_inputs(img, 1500, seed=4):
        ne = np.array(e, dtype=np.int64)
        assert a.step(*e) == b.step(ne[0], ne[1])
        assert a.z == b.z and a.cmd == b.cmd
    assert snapshot(a) == snapshot(b)


def test_no_float_value_exists_while_the_step_runs(img: Image) -> None:
    """A line tracer over the step (and the helpers it calls in firmware_sim): at every executed
    line, no local variable — nor any element of a local list or tuple — is a float, a complex
    or a numpy number. This is what "no float anywhere in the step" means, checked directly."""
    watched = {Path(comp_mod.__file__).resolve(), Path(fixed_point.__file__).resolve()}
    seen: list[str] = []
    lines = [0]

    def bad(v: object) -> bool:
        return isinstance(v, float | complex | np.generic)

    def local_tracer(frame: FrameType, event: str, arg: Any) -> Any:
        if event in ("line", "return"):
            lines[0] += 1
            for name, v in frame.f_locals.items():
                items = v if isinstance(v, list | tuple) else (v,)
                if any(bad(x) for x in items):
                    seen.append(f"{frame.f_code.co_name}:{frame.f_lineno} {name}={v!r}")
        return local_tracer

    def global_tracer(frame: FrameType, event: str, arg: Any) -> Any:
        if Path(frame.f_code.co_filename).resolve() in watched:
            return local_tracer
        return None

    c = Compensator(img)
    inputs = mixed_inputs(img, 40, seed=5)
    old = sys.gettrace()
    sys.settrace(global_tracer)
    try:
        for e in inputs:
            c.step(*e)
        c.output()
    finally:
        sys.settrace(old)
    assert lines[0] > 40 * 20, "the tracer did not see the step"
    assert seen == []


# --------------------------------------------------------- against the big-integer reference


def test_step_matches_the_independent_reference_bit_for_bit(img: Image) -> None:
    """≥ 10 000 steps of random and extreme error counts, with the states set to ±(2^31 − 1)
    patterns every 1000 steps: outputs, states, integrators and counters agree exactly at
    every step, and every accumulator the reference sees is an exact int64."""
    fw, ref = Compensator(img), Reference(img)
    rng = np.random.default_rng(11)
    inputs = mixed_inputs(img, 10_500, seed=10)
    for k, e in enumerate(inputs):
        if k % 1000 == 999:
            z = [int(v) for v in rng.choice([Z_MAX, -Z_MAX, 2**29, 0], 12)]
            fw.z, ref.z = list(z), list(z)
        assert fw.step(*e) == ref.step(*e), f"step {k}"
        assert snapshot(fw) == snapshot(ref), f"step {k}"
    k = fw.counters
    # every limiting path ran (else this comparison would not cover it)
    assert all(k.error_clamped) and k.state_saturated and all(k.rate_limited)
    assert all(k.position_limited) and all(k.windup_held)
    assert ref.max_acc_bits > 55  # the extremes really loaded the accumulators


def test_step_without_anti_windup_matches_the_reference(img: Image) -> None:
    """The same with anti_windup=False: a plain integrator held only at int32, the output held
    at the fin limit; no rate, position or windup counts."""
    fw, ref = Compensator(img, anti_windup=False), Reference(img, anti_windup=False)
    for k, e in enumerate(mixed_inputs(img, 2500, seed=12)):
        assert fw.step(*e) == ref.step(*e), f"step {k}"
        assert snapshot(fw) == snapshot(ref), f"step {k}"
    assert fw.counters.rate_limited == [0, 0] and fw.counters.windup_held == [0, 0]


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_one_step_from_any_state_matches_the_reference(img: Image, data: st.DataObject) -> None:
    """Property: from any int32 state and any integrator within its limits, for any error
    counts (far beyond int32 included), with or without anti-windup, one step agrees with the
    reference exactly."""
    z = data.draw(st.lists(st.integers(-Z_MAX, Z_MAX), min_size=12, max_size=12))
    cmd = [data.draw(st.integers(-lim, lim)) for lim in img.cmd_limit]
    e = data.draw(st.tuples(st.integers(-(2**40), 2**40), st.integers(-(2**40), 2**40)))
    aw = data.draw(st.booleans())
    fw, ref = Compensator(img, anti_windup=aw), Reference(img, anti_windup=aw)
    fw.z, ref.z, fw.cmd, ref.cmd = list(z), list(z), list(cmd), list(cmd)
    assert fw.step(*e) == ref.step(*e)
    assert snapshot(fw) == snapshot(ref)


# ------------------------------------------------------------------------------- ties


def test_ties_round_toward_plus_infinity_in_every_rounding(img: Image) -> None:
    """The rule is round half *up*: an exact tie goes toward +∞ (+½ → 1, −½ → 0; 1.5 → 2,
    −1.5 → −1), not away from zero nor to even nor down. Random inputs almost never produce an
    exact tie (the shifts are 15–38 bits), so each rounding is driven onto one here."""
    cases = tie_cases(img)
    kinds = {c["what"].split()[0] for c in cases}
    assert kinds == {"integrator", "state", "output"}, kinds
    for case in cases:
        fw, ref = Compensator(img), Reference(img)
        for c in (fw, ref):
            c.cmd, c.z = list(case["cmd"]), list(case["z"])
        before = list(fw.z)
        out = fw.step(*case["e"])
        assert out == ref.step(*case["e"]) and snapshot(fw) == snapshot(ref), case["what"]
        if "fin" in case:  # Δ = ±k/2 exactly (k odd; ±½ → +1 or 0) → (±k + 1)/2
            k = case["half"]
            assert fw.cmd[case["fin"]] == (case["sign"] * k + 1) // 2, case["what"]
        elif "row" in case:
            i = case["row"]
            x = Fraction(sum(a * z for a, z in zip(img.A[i], before, strict=True)),
                         2 ** img.qA[i])
            assert x.denominator == 2  # it is a tie
            base = before[i] if img.update == "delta" else 0
            assert fw.z[i] == base + math.floor(x) + 1, case["what"]
        else:
            assert out == (2, -1)  # 1.5 → 2, −1.5 → −1
    assert sum("integrator" in c["what"] for c in cases) == 4


# ------------------------------------------------------------------- anti-windup and slew


def _out_limit(img: Image) -> list[int]:
    """The fin limits in output counts."""
    return [round_shift(lim, img.qcmd - img.qout) for lim in img.cmd_limit]


def _steps_to_leave_limit(img: Image, anti_windup: bool) -> tuple[list[int], list[float]]:
    """A command the fins cannot follow: error channel 0 at +emax/2 for 300 steps (30 s) drives
    both fins to their limits; then the error reverses. Per fin: steps until the output leaves
    the limit, and how far the integrator had wound (in limits)."""
    c = Compensator(img, anti_windup=anti_windup)
    e = img.emax[0] // 2
    lim = _out_limit(img)
    for _ in range(300):
        out = c.step(e, 0)
    assert [abs(o) for o in out] == lim, "the case does not saturate both fins"
    wound = [abs(v) / L for v, L in zip(c.cmd, img.cmd_limit, strict=True)]
    left: list[int | None] = [None, None]
    for k in range(1, 5001):
        out = c.step(-e, 0)
        for i in range(2):
            if left[i] is None and abs(out[i]) < lim[i]:
                left[i] = k
        if None not in left:
            break
    assert None not in left, "a fin never left its limit"
    return left, wound  # type: ignore[return-value]


@pytest.fixture(scope="module")
def structure_img(tmp_path_factory: pytest.TempPathFactory) -> Image:
    """The image of the reference procedure on the thesis's structure (no pitch loop)."""
    from builds import shared_build

    from finhil.firmware_sim.image import load as load_image

    return load_image(shared_build(tmp_path_factory, which="no-pitch-loop") / "img.json")


def test_anti_windup_leaves_the_limit_at_once_without_it_the_fins_stay_pinned(
        structure_img: Image) -> None:
    """The effect of anti-windup in a saturating case. With it, the integrators never pass the
    limits and the fins leave them within 3 steps of the error reversing; without it the
    integrators wind up past the limits (> 1.5×) and the fins stay pinned for ≥ 50 steps
    (5 s at 10 Hz) — the measured ratio must exceed 20. On the thesis's structure: with the
    pitch loop the stern's compensator unwinds within 2 steps in this case (its increments
    carry the loop's inverse), so it shows no pinning to prevent."""
    img = structure_img
    with_aw, wound_aw = _steps_to_leave_limit(img, True)
    without, wound = _steps_to_leave_limit(img, False)
    assert max(wound_aw) <= 1.0
    assert min(wound) > 1.5
    assert max(with_aw) <= 3
    assert min(without) >= 50
    assert min(without) / max(with_aw) > 20


def test_slew_per_step_never_exceeds_the_servo_rate_with_anti_windup(img: Image) -> None:
    """|Δ integrator| ≤ slew counts every step, so |Δ output| ≤ ⌈slew / 2^(qcmd−qout)⌉ output
    LSB (rounding two values at most slew apart cannot differ by more). Saturating inputs hit
    the rate limit often; the same inputs without anti-windup break the bound (the check can
    fail)."""
    s = img.qcmd - img.qout
    out_slew = [-(-sl // 2**s) for sl in img.slew]
    inputs = mixed_inputs(img, 4000, seed=21)
    c = Compensator(img)
    prev_out, prev_cmd = c.output(), list(c.cmd)
    for e in inputs:
        out = c.step(*e)
        for i in range(2):
            assert abs(c.cmd[i] - prev_cmd[i]) <= img.slew[i]
            assert abs(out[i] - prev_out[i]) <= out_slew[i]
        prev_out, prev_cmd = out, list(c.cmd)
    assert all(c.counters.rate_limited)
    free = Compensator(img, anti_windup=False)
    prev, worst = free.output(), [0, 0]
    for e in inputs:
        out = free.step(*e)
        worst = [max(w, abs(o - p)) for w, o, p in zip(worst, out, prev, strict=True)]
        prev = out
    assert any(w > sl for w, sl in zip(worst, out_slew, strict=True))


# --------------------------------------------------------------------- bumpless start


def test_first_command_is_the_trim(img: Image) -> None:
    """At start the integrators hold the trim fins: with zero error the first output is the trim
    in Q(qout) (rounded half up from the Q(qcmd) trim counts), within half an output LSB plus
    half an integrator LSB of the design's trim angle in radians."""
    c = Compensator(img)
    out = c.step(0, 0)
    s = img.qcmd - img.qout
    assert list(out) == [rhu(Fraction(t, 2**s)) for t in img.trim_cmd]
    trim_rad = img.raw["design_point"]["trim_fins_rad"]
    for i, fin in enumerate(("stern", "rudder")):
        assert abs(out[i] * 2.0**-img.qout - trim_rad[f"{fin}_rad"]) <= (
            2.0 ** -(img.qout + 1) + 2.0 ** -(img.qcmd + 1))
    assert c.z == [0] * 12 and c.cmd == list(img.trim_cmd)


def test_reset_to_the_current_command_is_bumpless(img: Image) -> None:
    """After running, reset(cmd=current integrators) followed by a zero-error step outputs the
    current command exactly; a reset beyond the limits is held at them."""
    c = Compensator(img)
    for e in mixed_inputs(img, 300, seed=31):
        c.step(*e)
    before = c.output()
    current = list(c.cmd)
    c.reset(cmd=current)
    assert c.z == [0] * 12
    assert c.step(0, 0) == before
    c.reset(cmd=[10 * lim for lim in img.cmd_limit])
    assert c.cmd == list(img.cmd_limit)
    c.reset()
    assert c.cmd == list(img.trim_cmd)


# ------------------------------------------------------------------------------ counters


def _positive_delta_error(img: Image, i: int) -> tuple[int, int]:
    """An error that makes fin i's increment from zero state positive (its D row's sign), small
    enough not to be rate limited."""
    d = img.D[i]
    k = 0 if abs(d[0]) >= abs(d[1]) else 1
    e = [0, 0]
    e[k] = (1 if d[k] > 0 else -1) * (img.emax[k] // 1000)
    return e[0], e[1]


def test_counters_count_exactly_the_clamping_events(img: Image) -> None:
    """Each counter moves by one exactly when its clamp acts, and not otherwise."""
    em = img.emax
    c = Compensator(img)
    # error clamp: ±emax is inside, one count beyond is clamped
    c.step(em[0], -em[1])
    assert c.counters.error_clamped == [0, 0]
    c.step(em[0] + 1, 0)
    assert c.counters.error_clamped == [1, 0]
    c.step(0, -em[1] - 1)
    assert c.counters.error_clamped == [1, 1]
    c.step(-(2**31), 2**31 - 1)
    assert c.counters.error_clamped == [2, 2]
    for i in range(2):
        e = _positive_delta_error(img, i)
        lim, sl = img.cmd_limit[i], img.slew[i]
        # position limit: one step below the limit, a positive increment reaches past it
        c = Compensator(img)
        c.reset(cmd=[lim - 1 if j == i else 0 for j in range(2)])
        c.step(*e)
        assert c.cmd[i] == lim
        assert c.counters.position_limited[i] == 1 and c.counters.windup_held[i] == 0
        # windup hold: at the limit, a positive increment is dropped and counted
        c.step(*e)
        assert c.cmd[i] == lim
        assert c.counters.windup_held[i] == 1 and c.counters.position_limited[i] == 1
        # rate limit: the largest error, signed as fin i's D row, held until the state's
        # increment passes the slew (at once when D alone is large enough) → exactly slew
        c = Compensator(img)
        c.reset(cmd=[0, 0])
        d = img.D[i]
        big = tuple(em[k] if d[k] > 0 else -em[k] if d[k] < 0 else 0 for k in range(2))
        for _ in range(200):
            before, limited = c.cmd[i], c.counters.rate_limited[i]
            c.step(*big)
            if c.counters.rate_limited[i] != limited:
                break
        assert c.counters.rate_limited[i] == 1
        assert c.cmd[i] - before == sl and c.counters.position_limited[i] == 0
        # no event: a small increment from zero state moves freely
        c = Compensator(img)
        c.reset(cmd=[0, 0])
        c.step(*e)
        assert 0 < c.cmd[i] < sl
        assert c.counters.rate_limited[i] == c.counters.position_limited[i] == 0
        assert c.counters.windup_held[i] == 0


def test_state_saturation_is_counted(img: Image) -> None:
    """From states at +(2^31 − 1) (beyond their l1 bound, so only reachable by a fault), a step
    whose update pushes a state further out saturates and counts it once per state."""
    c, ref = Compensator(img), Reference(img)
    c.z = [Z_MAX] * 12
    ref.z = [Z_MAX] * 12
    e = (img.emax[0], img.emax[1])
    c.step(*e)
    ref.step(*e)
    assert c.counters.state_saturated == ref.counters.state_saturated > 0
    assert all(abs(v) <= Z_MAX for v in c.z)


# ------------------------------------------------------------------------------ overflow


def test_accumulator_bound_holds_for_every_row(img: Image, built: Path) -> None:
    """The builder's proof, recomputed: for each state and integrator row,
    2^31·Σ|coef| + 2^s·Σ|B|·emax < 2^63 (s the row's error shift), and the reported bound agrees."""
    import json

    worst = 0
    rows = [(img.A[i], img.B[i], img.sB[i]) for i in range(12)]
    rows += [(img.C[i], img.D[i], img.sD[i]) for i in range(2)]
    for a_row, b_row, s in rows:
        bound = 2**31 * sum(abs(a) for a in a_row) + 2**s * sum(
            abs(b) * e for b, e in zip(b_row, img.emax, strict=True))
        assert bound < 2**63
        worst = max(worst, bound)
    report = json.loads((built / "img.report.json").read_text())["build"]
    assert abs(report["accumulator_bound_bits"] - math.log2(worst)) < 1e-9


def test_extreme_states_and_errors_stay_inside_int64(img: Image) -> None:
    """States at ±(2^31 − 1) in the sign pattern that maximizes each row's accumulator, errors
    at ±emax (and beyond: they are clamped): no OverflowError, and the reference confirms every
    accumulator is an int64."""
    patterns = []
    for a_row, b_row in [*zip(img.A, img.B, strict=True), *zip(img.C, img.D, strict=True)]:
        for sign in (1, -1):
            z = [sign * (Z_MAX if a >= 0 else -Z_MAX) for a in a_row]
            e = tuple(sign * (m if b >= 0 else -m) * 2 for b, m in zip(b_row, img.emax,
                                                                      strict=True))
            patterns.append((z, e))
    for aw in (True, False):
        for z, e in patterns:
            fw, ref = Compensator(img, anti_windup=aw), Reference(img, anti_windup=aw)
            fw.z, ref.z = list(z), list(z)
            assert fw.step(*e) == ref.step(*e)
            assert snapshot(fw) == snapshot(ref)
            assert ref.max_acc_bits < 63


@pytest.mark.parametrize("matrix", ["A", "C"])
def test_broken_image_raises_overflow_instead_of_wrapping(img: Image, matrix: str) -> None:
    """An image whose row 0 of A (or C) is 2^31 − 1 everywhere breaks the bound
    (12·(2^31 − 1)² > 2^63): from saturated states the step raises OverflowError rather than
    wrapping. The Image is made with dataclasses.replace, past the loader, so this checks the
    step's own guard whatever the loader refuses."""
    import dataclasses

    rows = [list(r) for r in getattr(img, matrix)]
    rows[0] = [Z_MAX] * 12
    bad = dataclasses.replace(img, **{matrix: tuple(tuple(r) for r in rows)})
    c = Compensator(bad)
    c.z = [Z_MAX] * 12
    with pytest.raises(OverflowError, match="outside int64"):
        c.step(0, 0)


# ------------------------------------------------------------------------------ fidelity


@pytest.fixture(scope="module")
def report(built: Path) -> dict:
    """The build report written next to the image ({"build": …, "fidelity": …})."""
    import json

    return json.loads((built / "img.report.json").read_text())


@pytest.fixture(scope="module")
def art(built: Path) -> dict:
    """The design artifact."""
    import json

    return json.loads((built / "design.json").read_text())


def _degraded(img: Image, drop_bits: int) -> Image:
    """The image with the low `drop_bits` of every A coefficient cleared (as if stored in
    32 − drop_bits bits), re-sealed; its float reference is the unchanged design."""
    def edit(r: dict) -> None:
        mask = ~((1 << drop_bits) - 1)
        r["compensator"]["A"] = [[(v & mask) if v >= 0 else -((-v) & mask) for v in row]
                                 for row in r["compensator"]["A"]]
    return from_dict(resealed(img.raw, edit))


def test_open_loop_fidelity_within_2_lsb(img: Image, report: dict) -> None:
    """Fixed point against the float64 reference on the same quantized inputs: ≤ 2 output LSB
    max (issue target) in the build's own measurement and in a fresh one with another seed;
    the same measurement on an image with 12-bit A coefficients (the low 20 of 32 bits dropped;
    16 dropped still gave 1.07 LSB on the thesis-scaled design) exceeds it (it can fail)."""
    from finhil.tools.firmware.fidelity import open_loop

    for fam, v in report["fidelity"]["open_loop"].items():
        assert v["max_lsb"] <= 2.0, fam
    fresh = open_loop(img, steps=3000, seed=7)
    assert set(fresh) == {"random", "scenario"}
    for fam, v in fresh.items():
        assert v["max_lsb"] <= 2.0, fam
        assert 0 < v["rms_lsb"] <= v["max_lsb"]
    worse = open_loop(_degraded(img, 20), steps=3000, seed=7)
    assert max(v["max_lsb"] for v in worse.values()) > 2.0


def test_closed_loop_fidelity_within_half_a_percent(img: Image, art: dict, report: dict) -> None:
    """In the linear closed loop the outputs of the fixed-point and float loops differ by no
    more than 0.5 % of the command (issue target), in the build's report and recomputed."""
    from finhil.tools.firmware.fidelity import closed_loop

    for res in (report["fidelity"]["closed_loop"], closed_loop(img, art)):
        for name in art["outputs"]:
            assert res[name]["max_diff_percent_of_command"] <= 0.5, name


def _quantized_from_image(img: Image) -> tuple[np.ndarray, ...]:
    """Φ, Γ, C, D as the integer image stands for them: count · 2^-q, row by row (Φ = I + A
    for the delta update). Written from the image format, not the builder's helper."""
    def real(M: tuple[tuple[int, ...], ...], q: tuple[int, ...]) -> np.ndarray:
        return np.array(M, float) * (2.0 ** -np.array(q, float))[:, None]
    Phi = real(img.A, img.qA) + (np.eye(12) if img.update == "delta" else 0)
    return Phi, real(img.B, img.qB), real(img.C, img.qC), real(img.D, img.qD)


def test_quantized_closed_loop_poles_match_float(img: Image, art: dict, report: dict) -> None:
    """The closed loop with the image's integer coefficients has its poles within 1e-4 of the
    float ones, relative to their distance to z = 1 (what sets a slow pole's time constant;
    |1 − z| ≈ 5e-3 for the slowest, so this is stricter than |Δz|/|z|)."""
    from scipy.optimize import linear_sum_assignment

    from finhil.tools.firmware.build import closed_loop_matrix, plant_discrete

    ref = img.raw["float_reference"]
    plant = plant_discrete(art, 1.0 / img.rate_hz)
    pf = np.linalg.eigvals(closed_loop_matrix(plant, *(np.array(ref[k]) for k in
                                                       ("Phi", "Gamma", "C", "D"))))
    pq = np.linalg.eigvals(closed_loop_matrix(plant, *_quantized_from_image(img)))
    r, c = linear_sum_assignment(np.abs(pf[:, None] - pq[None, :]))
    rel = np.abs(pf[r] - pq[c]) / np.abs(1 - pf[r])
    assert len(pf) == 24 and rel.max() <= 1e-4
    assert np.abs(pq).max() < 1
    assert all(p["relative_error"] <= 1e-4 for p in report["build"]["closed_loop_poles"])


def test_chosen_realization_is_stable_at_every_word_length(img: Image, report: dict) -> None:
    """The image uses the realization the build chose, and that one's quantized closed loop was
    stable at every word length the comparison measured (32, 20, 16 bits)."""
    chosen = report["build"]["chosen"]
    assert (img.raw["compensator"]["form"], img.update) == (chosen["form"], chosen["update"])
    rows = [r for r in report["build"]["comparison"]
            if (r["form"], r["update"]) == (chosen["form"], chosen["update"])]
    assert sorted(r["bits"] for r in rows) == [16, 20, 32]
    assert all(r["closed_loop_stable"] is True for r in rows)


def test_polynomial_direct_form_is_far_worse_than_the_chosen_one(img: Image,
                                                                report: dict) -> None:
    """The measurement discriminates: the characteristic-polynomial direct form moves the
    compensator's poles by more than their distance to z = 1 at every word length (its slow
    poles are lost), ≥ 1000× the chosen form's error; recomputed here at 32 bits from the
    image's float Φ with np.roots."""
    from scipy.optimize import linear_sum_assignment

    chosen = report["build"]["chosen"]
    rows = report["build"]["comparison"]
    for bits in (32, 20, 16):
        poly = next(r for r in rows if r["form"] == "polynomial" and r["bits"] == bits)
        mine = next(r for r in rows if (r["form"], r["update"]) == (chosen["form"],
                                                                    chosen["update"])
                    and r["bits"] == bits)
        assert poly["compensator_pole_error"] > 1.0
        assert poly["compensator_pole_error"] > 1000 * mine["compensator_pole_error"]
    Phi = np.array(img.raw["float_reference"]["Phi"])
    ev = np.linalg.eigvals(Phi)
    coef = np.poly(Phi).real
    q = math.floor(math.log2((2**31 - 1) / np.abs(coef).max()))
    roots = np.roots(np.round(coef * 2.0**q) * 2.0**-q)
    r, c = linear_sum_assignment(np.abs(ev[:, None] - roots[None, :]))
    assert np.max(np.abs(ev[r] - roots[c]) / np.abs(1 - ev[r])) > 1.0
