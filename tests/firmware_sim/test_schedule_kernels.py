"""The scheduling kernels of the integer firmware (issue 20): the cell fraction and the
bilinear blend against exact rationals with their proved error bounds, and the switching
regions' hysteresis."""

from __future__ import annotations

import itertools
from fractions import Fraction

from hypothesis import given, settings
from hypothesis import strategies as st

from finhil.firmware_sim.schedule import region
from finhil.firmware_sim.schedule_axis import QW, RECIP_SHIFT, Axis, blend, fraction, reciprocal

W = 1 << QW
I32 = st.integers(-(2**31 - 1), 2**31 - 1)


def axis(breaks: list[int], hysteresis: int = 0) -> Axis:
    return Axis("SENS_SPEED", "U", tuple(breaks), tuple(
        reciprocal(c - b) for b, c in itertools.pairwise(breaks)), hysteresis)


breaks_st = st.lists(st.integers(-32768, 65535), min_size=2, max_size=8, unique=True).map(sorted)


@settings(max_examples=400, deadline=None)
@given(breaks_st, st.integers(-40000, 70000))
def test_fraction_within_its_proved_bound(breaks: list[int], v: int) -> None:
    """0 ≤ F − f < 1 + x/2^RECIP_SHIFT (< 2) for the exact F = x·2^QW/d, f in [0, 2^QW], and
    the cell is the one holding v (the edge cells outside the grid)."""
    ax = axis(breaks)
    i, f = fraction(ax, v)
    assert 0 <= i <= len(breaks) - 2
    if breaks[0] <= v < breaks[-1]:
        assert breaks[i] <= v < breaks[i + 1] or (i == len(breaks) - 2 and v >= breaks[i])
    d = breaks[i + 1] - breaks[i]
    x = min(max(v - breaks[i], 0), d)
    exact = Fraction(x * W, d)
    assert 0 <= f <= W
    assert 0 <= exact - f < 1 + Fraction(x, 2**RECIP_SHIFT)
    assert exact - f < 2


@settings(max_examples=600, deadline=None)
@given(I32, I32, I32, I32, st.integers(0, W), st.integers(0, W))
def test_blend_rounds_the_exact_blend_half_up(c00, c01, c10, c11, fs, fr) -> None:
    """c − exact ∈ (−½, ½], the blend lies between its corners (so the accumulator bound over
    the sets' largest coefficients holds for it), and every intermediate fits int64."""
    c = blend(c00, c01, c10, c11, fs, fr)
    exact = (Fraction(c00 * (W - fs) * (W - fr) + c01 * (W - fs) * fr + c10 * fs * (W - fr)
                      + c11 * fs * fr, W * W))
    assert -Fraction(1, 2) < c - exact <= Fraction(1, 2)
    assert min(c00, c01, c10, c11) <= c <= max(c00, c01, c10, c11)
    assert abs(c00) * W * W + abs(c01) * W * W < 2**63


@given(I32, I32, I32, I32)
def test_blend_at_the_corners_is_the_corner(c00, c01, c10, c11) -> None:
    assert blend(c00, c01, c10, c11, 0, 0) == c00
    assert blend(c00, c01, c10, c11, 0, W) == c01
    assert blend(c00, c01, c10, c11, W, 0) == c10
    assert blend(c00, c01, c10, c11, W, W) == c11


def test_one_breakpoint_is_one_cell() -> None:
    assert fraction(Axis("SENS_SPEED", "U", (100,), (), 0), 12345) == (0, 0)


@settings(max_examples=300, deadline=None)
@given(breaks_st, st.integers(0, 500), st.integers(-40000, 70000))
def test_region_is_the_box_and_hysteresis_keeps_the_current_one(breaks, h, v) -> None:
    """Without a switch the region is the box between the midpoints; from any current region
    the result is kept within the widened box and is the box's otherwise."""
    ax = axis(breaks, h)
    e = ax.edges
    n = len(breaks)
    box = sum(1 for x in e if v >= x)
    for cur in range(n):
        got = region(ax, v, cur)
        lo = -(10**9) if cur == 0 else e[cur - 1] - h
        hi = 10**9 if cur == n - 1 else e[cur] + h
        assert got == (cur if lo <= v < hi else box)


def test_no_chatter_around_an_edge() -> None:
    """A measurement wandering ±(h − 1) about an edge switches once, not at every crossing;
    one that leaves the band by more switches back."""
    ax = axis([0, 1000, 2000], 50)
    cur, switches = 0, 0
    for k in range(200):
        v = 560 if k == 0 else 500 + (49 if k % 2 else -49)
        new = region(ax, v, cur)
        switches += new != cur
        cur = new
    assert switches == 1 and cur == 1
    assert region(ax, 500 - 51, cur) == 0
