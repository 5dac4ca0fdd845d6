"""Argument types with the limits a user can read: a number outside them is a one-line
argparse error (exit status 2) before any work starts."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def bounded(lo: float, hi: float, unit: str, *, lo_open: bool = True) -> Callable[[str], float]:
    """A float type for argparse within (lo, hi] (or [lo, hi] with lo_open=False)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        below = value <= lo if lo_open else value < lo
        if not math.isfinite(value) or below or value > hi:
            left = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(
                f"must lie in {left}{lo:g}, {hi:g}] {unit}, got {text!r}")
        return value
    return parse


def whole(lo: int, hi: int, unit: str) -> Callable[[str], int]:
    """An int type for argparse within [lo, hi]."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must lie in {lo}…{hi} {unit}, got {text!r}")
        return value
    return parse
