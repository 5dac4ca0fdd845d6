"""The operating envelope and its regions (issue 20, thesis 5.4, Fig 5-12): nodes trimmed at
their measured speed and bearing rate, the 3-2 region (trivial with E_pre = 0, tightening
monotonically with a margin, holding at the node itself), the nonlinear performance test at the
node itself, and the cover's choice."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from schedule_support import small_nodes

from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design.envelope import RATE_TOL_DEG_S, SPEED_TOL_KN, Grid, trim_node
from finhil.tools.design.regions import (
    PerformanceSpec,
    choose_cover,
    plant_response,
    robust_from_responses,
    robust_matrix,
    simulate,
)


@pytest.fixture(scope="module")
def grid_nodes():
    return small_nodes()


def test_nodes_have_the_speed_and_rate_asked_for(grid_nodes) -> None:
    _grid, nodes = grid_nodes
    for n in nodes:
        assert n.reachable
        assert abs(n.achieved["speed_kn"] - n.speed_kn) < SPEED_TOL_KN
        assert abs(n.achieved["rate_deg_s"] - n.rate_deg_s) < RATE_TOL_DEG_S
        # the boat slows in a turn: more propeller than the speed through the water
        assert n.propeller_speed_kn > n.speed_kn


def test_a_turn_beyond_the_rudder_is_flagged_unreachable() -> None:
    _lin, _prop, rudder, ok = trim_node(load_vehicle(None), 10.0, 3.0, 25.0)
    assert not ok and rudder == -25.0  # starboard turn: rudder to port (negative)


def test_a_region_with_no_error_holds_everywhere(grid_nodes) -> None:
    """E_pre = 0 (G̃ = G) satisfies 3-2 trivially, and a zero margin makes every node robust."""
    _grid, nodes = grid_nodes
    d = nodes[4].design
    G = plant_response(nodes[4], d.w, d.Sy)
    Tw = lt.freqresp(d.T.A, d.T.B, d.T.C, d.w)
    assert robust_from_responses(G, G, Tw)
    assert robust_matrix(nodes, margin=0.0).all()


def test_the_nominal_point_lies_in_its_own_region(grid_nodes) -> None:
    _grid, nodes = grid_nodes
    rob = robust_matrix(nodes)
    assert np.diag(rob).all()
    for k in (1, 4, 7):  # −1 °/s at 20, 25, 30 kn: settles, holds ż, stays near depth
        r = simulate(nodes[k], nodes[k], PerformanceSpec())
        assert r["performs"], r
        assert r["settling_s"] <= 60.0


def test_regions_tighten_monotonically(grid_nodes) -> None:
    _grid, nodes = grid_nodes
    mats = [robust_matrix(nodes, margin=m) for m in (0.5, 1.0, 2.0, 8.0)]
    for looser, tighter in itertools.pairwise(mats):
        assert np.all(tighter <= looser)
    assert mats[0].sum() > mats[-1].sum()


def test_far_from_its_point_a_design_does_not_perform(grid_nodes) -> None:
    """The thesis's 5.2 finding on this grid: the design for a −1 °/s turn at 30 kn, flown in
    the −3 °/s turn at 20 kn, misses the spec."""
    _grid, nodes = grid_nodes
    r = simulate(nodes[7], nodes[0], PerformanceSpec())
    assert not r["performs"]


def test_cover_choice() -> None:
    grid = Grid((10.0, 20.0, 30.0), (-1.0, 0.0, 1.0))
    n = 9
    every, alone = np.ones((n, n), bool), np.eye(n, dtype=bool)
    rows, cols, cov = choose_cover(every, grid)
    assert len(rows) == 1 and len(cols) == 1 and cov.all()
    rows, cols, cov = choose_cover(alone, grid)
    assert rows == [0, 1, 2] and cols == [0, 1, 2] and cov.all()
    # the middle speed row covered by its neighbours above and below: it can go
    reg = alone.copy()
    for b in range(3):
        reg[grid.index(0, b), grid.index(1, b)] = True
    rows, cols, cov = choose_cover(reg, grid)
    assert rows == [0, 2] and cols == [0, 1, 2] and cov.all()
    # nothing covers a node: its row and column stay
    reg = alone.copy()
    reg[4, 4] = False
    rows, cols, cov = choose_cover(reg, grid)
    assert 1 in rows and 1 in cols and not cov[4]


def test_grid_refuses_bad_axes() -> None:
    with pytest.raises(ValueError, match="ascending"):
        Grid((30.0, 20.0), (0.0,))
    with pytest.raises(ValueError, match="positive"):
        Grid((0.0, 20.0), (0.0,))
    assert math.isfinite(Grid().max_rudder_deg)
