"""Rounding-tie inputs for the integer step: where round half up and other rules differ."""

from __future__ import annotations

import math
from fractions import Fraction

from finhil.firmware_sim.image import Image


def _ext_gcd(a: int, b: int) -> tuple[int, int, int]:
    """(g, x, y) with a·x + b·y = g = gcd(a, b) ≥ 0."""
    x0, y0, x1, y1 = 1, 0, 0, 1
    while b:
        q, a, b = a // b, b, a % b
        x0, x1, y0, y1 = x1, x0 - q * x1, y1, y0 - q * y1
    return (a, x0, y0) if a >= 0 else (-a, -x0, -y0)


def _inside(e0: int, k0: int, m0: int, e1: int, k1: int, m1: int) -> int:
    """An integer n with |e0 + n k0| ≤ m0 and |e1 + n k1| ≤ m1 if there is one (the middle of
    the allowed range), else the n that brings e0 nearest 0 (the caller then drops the case)."""
    lo, hi = Fraction(-10**30), Fraction(10**30)
    for e, k, m in ((e0, k0, m0), (e1, k1, m1)):
        if k:
            a, b = Fraction(-m - e, k), Fraction(m - e, k)
            lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
    if math.ceil(lo) <= math.floor(hi):
        return (math.ceil(lo) + math.floor(hi)) // 2
    return -round(Fraction(e0, k0)) if k0 else 0


def tie_cases(img: Image) -> list[dict]:
    """Set-ups whose rounding is an exact tie (the fraction dropped is exactly ½), for each of
    the three roundings of the step: the integrator increment, a state update and the output.

    Integrator i: from z = 0, errors e with (D_i0 e0 + D_i1 e1)·2^sD_i = ±k·2^(shift_C_i − 1),
    i.e. Δ_i = ±k/2 exactly, k the smallest odd multiple of the odd part of gcd(D_i0, D_i1) for
    which a solution of the linear Diophantine equation, moved along its kernel, is inside ±emax
    (an image whose D row shares an odd factor, e.g. 5, has no ±½ tie, but ±5/2 is one as well;
    one whose kernel steps are wider than ±emax may need k = 3, 5, ...).
    State row i: one state z_j = 2^p with A_ij·z_j an odd multiple of
    2^(qA_i − 1), e = 0. Output: cmd = ±(2m + 1)·2^(qcmd − qout − 1)."""
    cases = []
    for i in range(2):
        d0, d1 = img.D[i]
        g, a, b = _ext_gcd(d0, d1)
        odd = abs(g)
        while odd % 2 == 0:
            odd //= 2
        for sign in (1, -1):
            for k in range(odd, 64 * odd, 2 * odd):  # odd multiples: the first that fits ±emax
                t, r = divmod(sign * k * 2 ** (img.shift_C[i] - 1), 2 ** img.sD[i])
                if r or t % g:
                    continue
                e0, e1 = a * (t // g), b * (t // g)
                k0, k1 = d1 // g, -d0 // g
                n = _inside(e0, k0, img.emax[0], e1, k1, img.emax[1])
                e0, e1 = e0 + n * k0, e1 + n * k1
                if abs(e0) <= img.emax[0] and abs(e1) <= img.emax[1]:
                    cases.append({"what": f"integrator {i} {sign * k:+d}/2", "z": [0] * 12,
                                  "cmd": [0, 0], "e": (e0, e1), "fin": i, "sign": sign,
                                  "half": k})
                    break
    for i, (row, qa) in enumerate(zip(img.A, img.qA, strict=True)):
        for j, c in enumerate(row):
            p = qa - 1 - ((c & -c).bit_length() - 1) if c else -1
            if 0 <= p <= 30:
                for sign in (1, -1):
                    z = [0] * 12
                    z[j] = sign * 2**p
                    cases.append({"what": f"state {i} via z{j} {sign:+d}", "z": z,
                                  "cmd": [0, 0], "e": (0, 0), "row": i})
                break
    s = img.qcmd - img.qout
    cases.append({"what": "output", "z": [0] * 12, "e": (0, 0),
                  "cmd": [3 * 2 ** (s - 1), -3 * 2 ** (s - 1)]})
    return cases
