"""A small r–θ schedule the regions and compare tests share: `finhil schedule`'s library run on
20, 25 kn × −2, −1 °/s of the thesis's boat (a part of the envelope its designs cover), made once
per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

SPEEDS_KN = (20.0, 25.0)
RATES_DEG_S = (-2.0, -1.0)


def rtheta_schedule(factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """(folder, run_schedule's summary) of the small r–θ schedule."""
    global _MADE
    if _MADE is None:
        from finhil.tools.design.envelope import Grid
        from finhil.tools.design.scheduling import run_schedule

        out = factory.getbasetemp() / "rtheta-schedule"
        _MADE = out, run_schedule("r-theta", out, Grid(SPEEDS_KN, RATES_DEG_S))
    return _MADE


_MADE = None
