"""The held trims of the turn feedforward (tools.design.feedforward): steady, holding the
controller's outputs (ψ̇ at the rate and ż = 0, or r at the rate and θ = 0), the straight run at
zero rate, and the table block's offsets nil where the trim is the image's design point."""

from __future__ import annotations

import math

import numpy as np
import pytest

from finhil.plant.dynamics import Plant, heading_rate
from finhil.plant.trim import straight
from finhil.plant.vehicle import load
from finhil.tools.design.feedforward import held_trim, trim_grid

U = 15.4


@pytest.fixture(scope="module")
def plant() -> Plant:
    return Plant(load(None))


@pytest.mark.parametrize("controller", ["psi-zdot", "r-theta"])
def test_a_held_trim_is_steady_and_holds_the_outputs(plant: Plant, controller: str) -> None:
    rate = math.radians(-1.5)
    t = trim_grid(plant, controller, [U], [rate])[0][0]
    x = [*t.state, 0.0, 0.0, 0.0, 0.0]
    f = plant.f(x, [t.stern_rad, 0.0, t.rudder_rad, t.rps])
    assert max(abs(v) for v in f[:8]) < 1e-8
    if controller == "psi-zdot":
        assert heading_rate(x) == pytest.approx(rate, abs=1e-10)
        assert abs(f[10]) < 1e-8  # ż
    else:
        assert t.state[5] == rate and t.state[7] == 0.0
    assert t.state[0] == U and t.rudder_rad > 0  # a port turn: rudder to port, at the speed


def test_zero_rate_is_the_straight_run(plant: Plant) -> None:
    t, _z = held_trim(plant, "psi-zdot", U, 0.0)
    s = straight(plant, U)
    assert t.stern_rad == pytest.approx(s.controls[0], abs=1e-9)
    assert t.rps == pytest.approx(s.controls[3], rel=1e-9)
    assert np.allclose(t.state, s.state[:8], atol=1e-9)
