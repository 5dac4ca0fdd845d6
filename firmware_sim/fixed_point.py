"""Integer arithmetic of the fin-controller firmware: the one rounding rule and saturation.

Everything here works on Python ints (arbitrary precision), so the emulator can prove that no
intermediate exceeds the int64 accumulator the C code uses: `check_acc` raises on a value outside
int64, which the image builder's bounds make impossible.

Rounding rule (documented once, used everywhere, in Python and in the generated C): a value
`acc` in Q(a) is brought to Q(a − s) by `(acc + 2**(s-1)) >> s` with an arithmetic (flooring)
shift: round half up, i.e. to nearest with ties toward +∞.
"""

from __future__ import annotations

INT32_MAX = 2**31 - 1
INT32_MIN = -(2**31 - 1)  # symmetric range: −INT32_MIN is representable, negation is safe
INT64_MAX = 2**63 - 1
INT64_MIN = -(2**63)


def round_shift(acc: int, s: int) -> int:
    """acc / 2**s rounded half up (s ≥ 0); s = 0 returns acc."""
    if s <= 0:
        return acc << -s
    return (acc + (1 << (s - 1))) >> s


def sat32(v: int) -> tuple[int, bool]:
    """Clamp to the symmetric int32 range; the flag says whether it clamped."""
    if v > INT32_MAX:
        return INT32_MAX, True
    if v < INT32_MIN:
        return INT32_MIN, True
    return v, False


def check_acc(v: int) -> int:
    """An int64 accumulator value; a value outside int64 is a builder bug, never data."""
    if v > INT64_MAX or v < INT64_MIN:
        raise OverflowError(f"accumulator {v} outside int64: the image's bounds are wrong")
    return v


def to_q(x: float, q: int) -> int:
    """Nearest integer to x·2**q, half away from zero (used by the builder, not the step)."""
    y = x * (2.0**q)
    return int(y + 0.5) if y >= 0 else -int(-y + 0.5)
