"""The slow filter pole of the reference designs and the departures of L along the slow
heave–pitch mode (docs/reference-designs.md, issue 27 item 3): the filter re-solved afresh
with scipy from design.json's A, C, L and μ, T's crossovers with python-control."""

from __future__ import annotations

import json

import control
import numpy as np
import pytest
from scipy import linalg

from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design import point as ds
from finhil.tools.design import references as refs

BAND = (0.07, 0.1)  # thesis 2.5: crossover 0.07-0.1 rad/s
W = np.logspace(-3, 0, 3001)


def filter_poles(A: np.ndarray, C: np.ndarray, L: np.ndarray, mu: float) -> np.ndarray:
    """Poles of A − HC for the FARE AΣ + ΣAᵀ + LLᵀ − ΣCᵀCΣ/μ = 0, H = ΣCᵀ/μ."""
    S = linalg.solve_continuous_are(A.T, C.T, L @ L.T, mu * np.eye(C.shape[0]))
    return np.linalg.eigvals(A - S @ C.T @ C / mu)


def slow_eigenvector(A: np.ndarray) -> np.ndarray:
    """The real right eigenvector of A's eigenvalue nearest −0.0133 rad/s (Table 2-4)."""
    lam, V = np.linalg.eig(A)
    return np.real(V[:, np.argmin(np.abs(lam + 0.0133))])


def t_sigma_crossovers(art: dict) -> tuple[float, float]:
    """Where σmax and σmin of T = G_p K (K = ss(A − BG − HC, H, G, 0)) last fall through 1."""
    A, B, C, H, G = (np.array(art[k]) for k in ("A", "B", "C", "H", "G"))
    K = control.ss(A - B @ G - H @ C, H, G, np.zeros((2, 2)))
    T = control.series(K, control.ss(A, B, C, np.zeros((2, 2))))
    Tw = np.moveaxis(np.asarray(control.frequency_response(T, W).frdata), -1, 0)
    s = np.linalg.svd(Tw, compute_uv=False)
    out = []
    for k in (0, 1):
        i = np.nonzero((s[:-1, k] >= 1) & (s[1:, k] < 1))[0][-1]
        out.append(float(np.exp(np.interp(0.0, np.log(s[[i + 1, i], k]),
                                          np.log(W[[i + 1, i]])))))
    return out[0], out[1]


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_noise_on_the_slow_mode_slows_the_filter(structure_designs: dict[str, ds.Design],
                                                 controller: str) -> None:
    """Θ = LLᵀ + ε‖L‖²vvᵀ moves the filter's slowest pole towards 0, not away (the refuted
    hypothesis); at ε = 0 the re-solved filter is design.json's own."""
    art = json.loads(json.dumps(structure_designs[controller].artifact()))
    A, C, L = (np.array(art[k]) for k in ("A", "C", "L"))
    H = np.array(art["H"])
    v = slow_eigenvector(A)
    slow = []
    for eps in (0.0, 0.1, 1.0):
        Lx = np.hstack([L, np.sqrt(eps) * np.linalg.norm(L) * v[:, None]])
        slow.append(filter_poles(A, C, Lx, art["mu"]).real.max())
    assert slow[0] == pytest.approx(np.linalg.eigvals(A - H @ C).real.max(), rel=1e-6)
    assert slow[0] < slow[1] < slow[2] < 0
    # and references' own rows agree with the independent filter
    for eps, s in zip((0.1, 1.0), slow[1:], strict=True):
        row = refs.departure_row(structure_designs[controller], ("noise", eps))
        assert row["slowest_filter_pole"].real == pytest.approx(s, rel=1e-6)


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_departures_of_nothing_are_the_design(structure_designs: dict[str, ds.Design],
                                              controller: str) -> None:
    """A shift by (0, 0) and noise of ε = 0 give back the design's own L and H."""
    d = structure_designs[controller]
    assert np.allclose(refs.departed_L(d, ("shift", 0.0, 0.0)), d.L)
    e = refs.departed(d, ("noise", 0.0))
    assert np.allclose(e.H, d.H, rtol=1e-8, atol=1e-12)
    assert e.mu == pytest.approx(d.mu)


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_shifting_L_along_the_slow_mode_stops_short_and_costs_the_band(
        structure_designs: dict[str, ds.Design], controller: str) -> None:
    """The farthest-reaching shift of DEPARTURES moves the slowest filter pole left (more than
    twice as fast) but not past −0.05 rad/s, keeps σ(G_FOL) tied within 2×, and pushes T's σmin
    crossover out of 0.07–0.1 rad/s (checked from its design.json) where the design's own is in
    it; its stepped outputs then settle (2 %) past 60 s in the linear loop."""
    d = structure_designs[controller]
    kind = refs.DEPARTURES[controller][-1]
    art = json.loads(json.dumps(refs.departed(d, kind).artifact()))
    A, C, L = (np.array(art[k]) for k in ("A", "C", "L"))
    v = slow_eigenvector(A)
    base = np.linalg.eigvals(d.plant.A - d.H @ d.plant.C).real.max()
    moved = np.linalg.eigvals(A - np.array(art["H"]) @ C).real.max()
    assert 2 * base > moved > -0.05
    # the H in design.json is the FARE's for L plus the shift along v (L is the shifted L)
    assert filter_poles(A, C, L, art["mu"]).real.max() == pytest.approx(moved, rel=1e-6)
    assert np.linalg.matrix_rank(np.column_stack([L - d.L, v])) == 1
    row = refs.departure_row(d, kind)
    assert row["fol_separation"] < 2.0
    lo_base = t_sigma_crossovers(json.loads(json.dumps(d.artifact())))[1]
    lo = t_sigma_crossovers(art)[1]
    assert BAND[0] <= lo_base <= BAND[1]
    assert lo < BAND[0]
    assert max(row["linear_settling_s"].values()) > 60.0


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_shifting_L_along_all_slow_modes_still_stops_short(structure_designs: dict[str, ds.Design],
                                                          controller: str) -> None:
    """ALL_SLOW_MODES: the filter's slowest pole goes further left than the one-mode shift's
    yet stays right of −0.05 rad/s, with T's σmin crossover out of the band (from design.json)."""
    d = structure_designs[controller]
    one = refs.departure_row(d, refs.DEPARTURES[controller][-1])["slowest_filter_pole"].real
    e = refs.departed(d, refs.ALL_SLOW_MODES[controller])
    art = json.loads(json.dumps(e.artifact()))
    A, C, L = (np.array(art[k]) for k in ("A", "C", "L"))
    slow = filter_poles(A, C, L, art["mu"]).real.max()
    assert slow == pytest.approx(np.linalg.eigvals(e.plant.A - e.H @ e.plant.C).real.max())
    assert slow > -0.05
    if controller == "psi-zdot":  # r–θ's best of the search is no better than its one-mode shift
        assert slow < one
    assert t_sigma_crossovers(art)[1] < BAND[0]


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_the_regulators_slowest_pole_sits_on_a_plant_zero_for_every_q(
        structure_designs: dict[str, ds.Design], controller: str) -> None:
    """The regulator's slowest pole (CARE with Q = qCᵀC, R = I, solved here with scipy) is
    within 1 % of a transmission zero of the design plant C(sI − A)⁻¹B for q from 30 to 1000:
    no q makes the whole closed loop faster than that zero."""
    p = structure_designs[controller].plant
    z = lt.transmission_zeros(p.A, p.B, p.C)
    for q in (30.0, 1000.0):
        X = linalg.solve_continuous_are(p.A, p.B, q * p.C.T @ p.C, np.eye(2))
        slow = np.linalg.eigvals(p.A - p.B @ p.B.T @ X).real.max()
        assert np.min(np.abs(z - slow)) < 0.01 * abs(slow)
        assert slow < -0.03


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_a_prescribed_degree_of_stability_moves_every_filter_pole_but_costs_the_band(
        structure_designs: dict[str, ds.Design], controller: str) -> None:
    """The FARE of A + αI (solved again here with scipy from design.json) puts every pole of
    A − HC left of −α, and α = 0 is the design's own filter. With T's crossovers back inside
    0.07–0.1 rad/s (α = 0.03, μ × 3; from design.json) the stepped vertical output settles
    past 60 s; where both stepped outputs settle within 60 s (α = 0.05), σmax(T) is above 0.1."""
    d = structure_designs[controller]
    assert np.allclose(refs.departed(d, ("stability", 0.0, 1.0)).H, d.H, rtol=1e-8, atol=1e-12)
    for alpha in (0.02, 0.05):
        art = json.loads(json.dumps(refs.departed(d, ("stability", alpha, 1.0)).artifact()))
        A, C, L, H = (np.array(art[k]) for k in ("A", "C", "L", "H"))
        S = linalg.solve_continuous_are((A + alpha * np.eye(len(A))).T, C.T, L @ L.T,
                                        art["mu"] * np.eye(2))
        assert np.allclose(S @ C.T / art["mu"], H, rtol=1e-6, atol=1e-12)
        assert np.linalg.eigvals(A - H @ C).real.max() < -alpha
        assert np.linalg.eigvals(d.plant.A - d.H @ d.plant.C).real.max() > -alpha
    inband = ("stability", 0.03, 3.0)
    hi, lo = t_sigma_crossovers(json.loads(json.dumps(refs.departed(d, inband).artifact())))
    assert BAND[0] <= lo <= hi <= BAND[1]
    assert refs.departure_row(d, inband)["linear_settling_s"][d.outputs[1]] > 60.0
    fast = refs.departure_row(d, ("stability", 0.05, 1.0))
    assert max(fast["linear_settling_s"].values()) <= 60.0
    assert fast["T_crossover_max_rad_s"] > BAND[1]
