"""The LQG/LTR design procedure (tools.lqg_ltr, tools.design) against the thesis, Chapters 3–4.

Each test checks a property the method guarantees (an equation of the thesis, a limit, a sign
convention), computed independently of the code under test where it can be: frequency responses
come from python-control (not `lqg_ltr.freqresp`), Riccati solutions from python-control and from
an ordered Schur decomposition of the Hamiltonian, zeros from hand-built systems. Most tests also
have a check that would fail on a plausible mistake (a perturbed gain, the unshaped L, the OCR's
μ exponent), to show the test can fail.

The designs are those of the default vehicle (thesis-30kt, 30 kn, +2° rudder), one `run_design`
per controller, shared by the whole module.
"""

from __future__ import annotations

import itertools
import math

import control
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy import linalg

from finhil.plant.linearize import Linearization
from finhil.plant.vehicle import Vehicle
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design import point as ds

W = ds.FREQ  # the design grid, 1e-4 … 1e2 rad/s, 100 points per decade
CONTROLLERS = tuple(lt.CONTROLLERS)  # ("psi-zdot", "r-theta")
# Numerical precision of identities that hold exactly in exact arithmetic: the FARE/CARE are
# solved to ~1e-13 relative residual and the frequency responses to ~1e-14, so 1e-9 leaves four
# orders of margin while still failing on any modelling error (those show up at ≥ 1e-4).
EXACT = 1e-9


# ------------------------------------------------------------------------------- fixtures
# thesis_vehicle, lin, designs: tests/conftest.py (built once per session)


# -------------------------------------------------------------------------------- helpers


def ctrl_fresp(A: np.ndarray, B: np.ndarray, C: np.ndarray, w: np.ndarray,
               D: np.ndarray | None = None) -> np.ndarray:
    """C(jωI − A)⁻¹B + D by python-control, shape (len(w), p, m): independent of lt.freqresp."""
    w = np.asarray(w, dtype=float)
    D = np.zeros((C.shape[0], B.shape[1])) if D is None else D
    # evaluate at the given points, in the given order (frequency_response would sort them)
    G = np.moveaxis(control.ss(A, B, C, D)(1j * w, squeeze=False), -1, 0)
    assert G.shape == (len(w), C.shape[0], B.shape[1])
    return G


def herm(M: np.ndarray) -> np.ndarray:
    """Conjugate transpose of a stack of matrices."""
    return np.conj(np.swapaxes(M, -1, -2))


def kfe_violation(A: np.ndarray, C: np.ndarray, H: np.ndarray, L: np.ndarray, mu: float,
                  w: np.ndarray) -> float:
    """max over ω of ‖(I+G_KF)(I+G_KF)ᴴ − I − G_FOL G_FOLᴴ/μ‖ / ‖I + G_FOL G_FOLᴴ/μ‖ (3-25)."""
    Gkf, Gfol = ctrl_fresp(A, H, C, w), ctrl_fresp(A, L, C, w)
    eye = np.eye(C.shape[0])[None]
    lhs = (eye + Gkf) @ herm(eye + Gkf)
    rhs = eye + Gfol @ herm(Gfol) / mu
    return float(np.max(np.linalg.norm(lhs - rhs, axis=(1, 2))
                        / np.linalg.norm(rhs, axis=(1, 2))))


def care_by_schur(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Stabilizing solution of AᵀX + XA + Q − XBR⁻¹BᵀX = 0 from the stable invariant subspace
    of the Hamiltonian (Laub's method) — an algorithm independent of scipy's solver."""
    n = A.shape[0]
    Ham = np.block([[A, -B @ np.linalg.solve(R, B.T)], [-Q, -A.T]])
    _, Z, sdim = linalg.schur(Ham, output="real", sort="lhp")
    assert sdim == n, "Hamiltonian has eigenvalues on the imaginary axis"
    X = Z[n:, :n] @ np.linalg.inv(Z[:n, :n])
    return (X + X.T) / 2


def rel(a: np.ndarray, b: np.ndarray) -> float:
    """Relative difference ‖a − b‖ / ‖b‖ (Frobenius)."""
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def siso_companion(zeros: list[complex], poles: list[complex],
                   gain: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Controllable canonical realization of gain·Π(s − zᵢ)/Π(s − pᵢ), deg num < deg den."""
    num = gain * np.real(np.poly(zeros)) if zeros else np.array([gain])
    den = np.real(np.poly(poles))
    n = len(poles)
    A = np.zeros((n, n))
    A[:-1, 1:] = np.eye(n - 1)
    A[-1, :] = -den[1:][::-1]
    B = np.zeros((n, 1))
    B[-1, 0] = 1.0
    C = np.zeros((1, n))
    C[0, :len(num)] = num[::-1]
    return A, B, C


def matched(found: np.ndarray, expected: np.ndarray, tol: float) -> bool:
    """True if the two multisets of complex numbers agree within tol (optimal pairing)."""
    from scipy.optimize import linear_sum_assignment

    if len(found) != len(expected):
        return False
    cost = np.abs(np.asarray(found)[:, None] - np.asarray(expected)[None, :])
    r, c = linear_sum_assignment(cost)
    return bool(np.all(cost[r, c] <= tol))


# ---------------------------------------------------------------------- augmented plant 4-2


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_augmented_plant_adds_lags_and_integrators(
        structure_designs: dict[str, ds.Design], thesis_vehicle: Vehicle,
        controller: str) -> None:
    """4.1: 'two poles at the origin and one each at −2.0 and −1.6' join the vehicle's poles
    (the thesis's structure: no pitch loop)."""
    d = structure_designs[controller]
    aug = d.aug
    assert aug.A.shape == (12, 12) and aug.B.shape == (12, 2) and aug.C.shape == (2, 12)
    tau_s = thesis_vehicle.fins["stern"].time_constant_s
    tau_r = thesis_vehicle.fins["rudder"].time_constant_s
    expected = np.concatenate([np.linalg.eigvals(d.lin.A), [-1 / tau_s, -1 / tau_r, 0.0, 0.0]])
    assert matched(np.linalg.eigvals(aug.A), expected, 1e-9)
    # the thesis's lags, from the vehicle file
    assert sorted([-1 / tau_s, -1 / tau_r]) == pytest.approx([-2.0, -1.6])
    # the inputs drive only the integrators (the command channel)
    assert np.array_equal(np.nonzero(aug.B)[0], [10, 11])


# --------------------------------------------------------------------- loop shaping 4-7, 4-8


def _tie_ratio(A: np.ndarray, L: np.ndarray, C: np.ndarray, w: np.ndarray) -> np.ndarray:
    s = lt.sigma(ctrl_fresp(A, L, C, w))
    return s[:, 0] / s[:, -1]


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("which", ["structure", "reference"])
def test_shaped_fol_singular_values_are_tied_low_and_high(
        designs: dict[str, ds.Design], structure_designs: dict[str, ds.Design], controller: str,
        which: str) -> None:
    """After shaping (4-7, 4-8) σmax/σmin of the design's G_FOL ≈ 1 and G_FOL ≈ I/s, at low and
    high frequency, with or without the pitch loop; the unshaped L = [0; I] leaves them far
    apart on the thesis's structure, so the check discriminates."""
    d = (structure_designs if which == "structure" else designs)[controller]
    p = d.plant
    low, high = W[W <= 2e-4], W[W >= 30.0]
    # The tie is asymptotic: G_FOL = I/s + O(1), so at ω = 1e-3 the O(1) term (slow vehicle
    # poles, ~1/0.013 s) still shows at the 2e-2 level (measured 1.024 for r–θ); at 2e-4 it is
    # five times smaller.
    assert _tie_ratio(p.A, d.L, p.C, low).max() < 1.01
    assert _tie_ratio(p.A, d.L, p.C, high).max() < 1.01
    for band in (low, high):
        s = lt.sigma(ctrl_fresp(p.A, d.L, p.C, band))
        assert np.all(np.abs(s * band[:, None] - 1.0) < 0.01)  # σ·ω ≈ 1: G_FOL ≈ I/s
    # the limits themselves: s·G_FOL(s) → I as s → 0 and as s → ∞ (exact residues, 4-7/4-8)
    for wk in (1e-7, 1e5):
        G = ctrl_fresp(p.A, d.L, p.C, np.array([wk, 2 * wk]))[0]
        assert np.abs(1j * wk * G - np.eye(2)).max() < 1e-4
    # discrimination: L = [0; I] does not tie them (measured ratios 1.7 … 1e4)
    if which == "reference":
        return
    Lu = lt.unshaped_matrix()
    assert _tie_ratio(p.A, Lu, p.C, low).min() > 1.5
    assert _tie_ratio(d.aug.A, Lu, d.aug.C, low).min() > 10.0
    assert _tie_ratio(d.aug.A, Lu, d.aug.C, high).min() > 10.0


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_shaping_matrix_formulas(designs: dict[str, ds.Design], controller: str) -> None:
    """L1 = Cᵀ(CCᵀ)⁻¹ and L2 = −(C A10⁻¹ Bτ)⁻¹ by their defining identities: C10 L1 = I and
    (−C A10⁻¹ Bτ) L2 = I (the DC gain of the 10-state part times L2)."""
    d = designs[controller]
    for aug in (d.aug, d.plant):
        L = lt.shaping_matrix(aug)
        C10 = aug.C[:, :10]
        assert np.allclose(C10 @ L[:10], np.eye(2), atol=1e-12)
        dc = -C10 @ np.linalg.solve(aug.A10, aug.Btau)
        assert np.allclose(dc @ L[10:], np.eye(2), atol=1e-9)
        assert np.allclose(L[:10], C10.T @ np.linalg.inv(C10 @ C10.T))  # L1 in the range of Cᵀ


# --------------------------------------------------------------------------- scaling 3.1.2


def test_auto_scaling_reduces_separation_psi_zdot(auto_designs: dict[str, ds.Design]) -> None:
    """The thesis's rule (4.3): scaling the weak output up by the separation ratio brings the
    singular values of the (re-)shaped G_FOL together. The default shaping works in the
    thesis's units (ż in ft/s, u v w in ft/s for L1): ψ̇ in rad/s against ż in ft/s is
    "nearly four orders of magnitude" apart there, and Sy⁻¹ in SI carries the ft/m factor."""
    d = auto_designs["psi-zdot"]
    assert d.request.shaping == "thesis"
    Sx, Dy = lt.thesis_units("psi-zdot")
    sep_unscaled, w_sep = lt.separation(lt.in_units(d.aug, Sx, Dy), W)
    sep_si, _ = lt.separation(d.aug, W)
    sep_scaled, _ = lt.separation(d.plant, W, L=d.L)
    # measured 321 (50 dB) at 0.058 rad/s; the thesis: "approaches 4 orders of magnitude"
    # (its Sy⁻¹ ratio: 1000). Fits that meet the same targets give 321 ... 5732 (the first zero
    # fit 5732, the vehicle before issue 17 1060): Tables 2-2, 2-4, 4-1 do not fix it
    assert 100 < sep_unscaled < 1e4
    assert 0.01 < w_sep < 0.1
    assert sep_si < sep_unscaled / 3  # the units matter: measured 31.8 in SI
    assert sep_scaled < sep_unscaled / 100.0  # measured 1.61
    # the rule itself: Sy⁻¹ = diag(ratio, 1) in the thesis's units on the output the small σ
    # belongs to (ψ̇ here), i.e. diag(ratio, 1)·Dy for the SI outputs
    inv = 1.0 / np.diag(d.Sy)
    assert inv == pytest.approx([sep_unscaled, 1.0 / lt.FT], rel=1e-12)


@pytest.mark.parametrize(("controller", "pre"), [("psi-zdot", 1.0), ("r-theta", 1.0),
                                                  ("psi-zdot", 0.2)])
def test_auto_scaling_pow10(designs: dict[str, ds.Design], controller: str, pre: float) -> None:
    """auto-pow10 rounds the factor to the nearest power of ten ('for numerical convenience',
    4.3). `pre` rescales the first output beforehand; 0.2 makes the (SI) separation 749,
    whose nearest power of ten (1e3) differs from its floor (1e2), so rounding is really
    tested."""
    a0 = designs[controller].aug
    aug = lt.Augmented(a0.A, a0.B, np.diag([pre, 1.0]) @ a0.C)
    inv = 1.0 / np.diag(lt.auto_scaling(aug, W, pow10=True))
    exps = np.log10(inv)
    assert np.allclose(exps, np.round(exps), atol=1e-12)
    sep, _ = lt.separation(aug, W)
    assert inv.max() == pytest.approx(10.0 ** round(math.log10(sep)))
    if pre != 1.0:
        assert math.log10(sep) % 1.0 > 0.5  # the case that tells round from floor


def test_parse_scaling_accepts_two_positive_numbers() -> None:
    """'S1,S2' is the diagonal of Sy⁻¹ (scaled y = Sy⁻¹ y), so Sy = diag(1/S1, 1/S2)."""
    mode, Sy = ds.parse_scaling("10,0.01")
    assert mode == "given"
    assert Sy is not None and np.allclose(Sy, np.diag([0.1, 100.0]))
    assert ds.parse_scaling("auto") == ("auto", None)
    assert ds.parse_scaling("auto-pow10") == ("auto-pow10", None)
    assert ds.parse_scaling("thesis") == ("thesis", None)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_thesis_scaling_is_the_thesis_s_sy(thesis_vehicle: Vehicle, controller: str) -> None:
    """--scaling thesis: the thesis's own Sy⁻¹ (4.3): r ×10, θ ×1; ψ̇ ×10, ż ×0.01 with ż in
    ft/s, so 0.01 ft/s counts of ż are 0.03281 per m/s."""
    d = ds.run_design(thesis_vehicle, ds.DesignRequest(controller=controller, scaling="thesis"))
    inv = 1.0 / np.diag(d.Sy)
    want = [10.0, 1.0] if controller == "r-theta" else [10.0, 0.01 / 0.3048]
    assert inv == pytest.approx(want, rel=1e-12)
    assert np.allclose(d.plant.C, np.diag(inv) @ d.aug.C, rtol=1e-14, atol=0)


@pytest.mark.parametrize("text", ["abc", "1", "-1,2", "0,1", "1,nan", "1,inf", "1,2,3", "",
                                  "auto,1"])
def test_parse_scaling_rejects(text: str) -> None:
    """Anything but auto, auto-pow10, thesis or two finite positive numbers is a clear
    DesignError."""
    with pytest.raises(lt.DesignError, match="two positive numbers"):
        ds.parse_scaling(text)


def test_given_scaling_reaches_the_design(thesis_vehicle: Vehicle, lin: Linearization) -> None:
    """A user scaling is applied as given: Sy = diag(1/S1, 1/S2), plant C = Sy⁻¹ C."""
    d = ds.run_design(thesis_vehicle, ds.DesignRequest(scaling="10,0.01"), lin=lin)
    assert np.allclose(d.Sy, np.diag([0.1, 100.0]))
    assert np.allclose(d.plant.C, np.diag([10.0, 0.01]) @ d.aug.C, rtol=1e-14, atol=0)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_scaled_plant_and_similarity(designs: dict[str, ds.Design], controller: str) -> None:
    """3-5: the scaled plant is Sy⁻¹C (A, B unchanged); re-shaping over it gives L' = L·Dy·Sy
    (L = L0 shaped in the units y' = Dy y, Dy = I in SI), so G_FOL' = (Dy Sy)⁻¹ (Dy G_FOL)
    (Dy Sy) — a similarity, which the design relies on (eigen-structure kept)."""
    d = designs[controller]
    Syinv = np.linalg.inv(d.Sy)
    assert np.array_equal(d.plant.A, d.aug.A) and np.array_equal(d.plant.B, d.aug.B)
    assert np.allclose(d.plant.C, Syinv @ d.aug.C, rtol=1e-14, atol=0)
    Sx, Dy = d.units
    L0 = d.L0
    assert np.allclose(L0, lt.shaping_matrix_in(d.aug, Sx, Dy), rtol=1e-12, atol=0)
    Tsim = Dy @ d.Sy
    assert np.allclose(d.L, L0 @ Tsim, rtol=1e-8, atol=1e-12 * np.abs(d.L).max())
    w = np.logspace(-4, 2, 25)
    G0 = ctrl_fresp(d.aug.A, L0, d.aug.C, w)
    G1 = ctrl_fresp(d.plant.A, d.L, d.plant.C, w)
    assert rel(G1, np.linalg.inv(Tsim)[None] @ (Dy[None] @ G0) @ Tsim[None]) < 1e-7
    # the artifact carries the same contract (scaled output = Sy⁻¹·y)
    art = d.artifact()
    assert np.allclose(np.array(art["C"]), Syinv @ d.aug.C, rtol=1e-14, atol=0)
    assert np.allclose(art["Sy"], np.diag(d.Sy))


# ------------------------------------------------------------------- μ for the crossover 4.3


@pytest.fixture(scope="module")
def thesis_designs(thesis_vehicle: Vehicle, lin: Linearization) -> dict[str, ds.Design]:
    """The designs with the thesis's own choices (ω0 = 0.09 rad/s, q = 10, its rounded S_y),
    whose measured recovery the tests below document (the defaults are finhil's reference
    choices, tests/tools/design/test_reference_designs.py)."""
    return {c: ds.run_design(thesis_vehicle, ds.DesignRequest(controller=c, **ds.THESIS_CHOICES),
                             lin=lin) for c in CONTROLLERS}


@pytest.fixture(scope="module")
def designs_w0(thesis_vehicle: Vehicle, lin: Linearization,
               thesis_designs: dict[str, ds.Design]) -> dict[tuple[str, float], ds.Design]:
    """Designs for ω0 = 0.09 (the thesis's) and 0.05 rad/s, the thesis's q and S_y."""
    out = {(c, 0.09): thesis_designs[c] for c in CONTROLLERS}
    for c in CONTROLLERS:
        req = ds.DesignRequest(controller=c, **{**ds.THESIS_CHOICES, "crossover_rad_s": 0.05})
        out[(c, 0.05)] = ds.run_design(thesis_vehicle, req, lin=lin)
    return out


@pytest.mark.parametrize("w0", [0.09, 0.05])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_mu_places_kalman_crossover_at_w0(designs_w0: dict[tuple[str, float], ds.Design],
                                          controller: str, w0: float) -> None:
    """μ from ω0 (4.3, 3-26): σmax(G_KF) crosses 1 at ω0. Exactly, by 3-25, σmax(I + G_KF(jω0))
    = √(1 + σmax(G_FOL)²/μ) = √2; and the OCR's exponent (μ = σ⁻²) would be far off."""
    d = designs_w0[(controller, w0)]
    p = d.plant
    s_kf = lt.sigma(ctrl_fresp(p.A, d.H, p.C, W))
    # 3-26 is an approximation (σ(G_KF) ≈ σ(G_FOL)/√μ where both ≫ 1); near crossover the
    # loop is integrator-like, for which it is exact: measured within 3.2 %.
    assert lt.crossover(W, s_kf[:, 0]) == pytest.approx(w0, rel=0.05)
    at_w0 = ctrl_fresp(p.A, d.H, p.C, np.array([w0, 2 * w0]))[0]
    assert lt.sigma(np.eye(2) + at_w0)[0] == pytest.approx(math.sqrt(2.0), rel=EXACT)
    # the printed μ = σmax⁻² puts the crossover two decades away (measured 11 … 22 rad/s)
    smax = lt.sigma(ctrl_fresp(p.A, d.L, p.C, np.array([w0, 2 * w0])))[0, 0]
    _, H_ocr = lt.kalman_gain(p, d.L, smax ** -2.0)
    wide = np.logspace(-4, 3, 701)
    c_ocr = lt.crossover(wide, lt.sigma(ctrl_fresp(p.A, H_ocr, p.C, wide))[:, 0])
    assert not 0.5 * w0 < c_ocr < 2 * w0


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_kalman_crossover_tracks_w0(designs_w0: dict[tuple[str, float], ds.Design],
                                    controller: str) -> None:
    """Halving ω0 (0.09 → 0.05) moves G_KF's crossover in proportion (within 5 %)."""
    c = {}
    for w0 in (0.09, 0.05):
        d = designs_w0[(controller, w0)]
        c[w0] = ds.loop_crossover(d.plant.A, d.H, d.plant.C, W)["max"]
    assert c[0.05] / c[0.09] == pytest.approx(0.05 / 0.09, rel=0.05)


# ----------------------------------------------------------- Kalman filter equality 3-25 …


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_kalman_filter_equality(designs: dict[str, ds.Design], controller: str) -> None:
    """3-25: (I+G_KF)(I+G_KF)ᴴ = I + G_FOL G_FOLᴴ/μ on the design grid, to numerical precision
    (measured ≤ 1e-13); perturbing H by 0.1 % breaks it by orders of magnitude more."""
    d = designs[controller]
    p = d.plant
    assert kfe_violation(p.A, p.C, d.H, d.L, d.mu, W) < EXACT
    rng = np.random.default_rng(4)
    dH = rng.standard_normal(d.H.shape)
    H_bad = d.H + 1e-3 * np.linalg.norm(d.H) / np.linalg.norm(dH) * dH
    assert kfe_violation(p.A, p.C, H_bad, d.L, d.mu, W) > 1e-5
    assert kfe_violation(p.A, p.C, d.H * 1.001, d.L, d.mu, W) > 1e-5
    # and a wrong μ in the equality is seen too (H belongs to its μ)
    assert kfe_violation(p.A, p.C, d.H, d.L, d.mu * 1.001, W) > 1e-5


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_return_difference_bounds(designs: dict[str, ds.Design], controller: str) -> None:
    """3-30 σmin(I + G_KF) ≥ 1 and 3-31 σmin(I + G_KF⁻¹) ≥ ½, on a grid wider and finer than
    the design's (1e-5 … 1e3 rad/s). Equality is approached where G_KF → 0, hence the 1e-9."""
    d = designs[controller]
    p = d.plant
    w = np.logspace(-5, 3, 2001)
    Gkf = ctrl_fresp(p.A, d.H, p.C, w)
    eye = np.eye(2)[None]
    assert lt.sigma(eye + Gkf)[:, -1].min() >= 1.0 - EXACT
    assert lt.sigma(eye + np.linalg.inv(Gkf))[:, -1].min() >= 0.5


# ------------------------------------------------------------------------------- Riccati


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_riccati_solutions_agree_and_solve(designs: dict[str, ds.Design],
                                           controller: str) -> None:
    """CARE (3-20) and FARE (3-22): scipy (the code), python-control (care, lqe) and a Schur
    solver agree; both residuals vanish; H = ΣCᵀ/μ, G = BᵀK; the solutions are symmetric PSD."""
    d = designs[controller]
    p = d.plant
    A, B, C, L, mu, q = p.A, p.B, p.C, d.L, d.mu, d.q
    Q = q * C.T @ C
    Q = (Q + Q.T) / 2  # exact symmetry for python-control's argument check (rounding only)
    # CARE
    X_ctrl, _, G_ctrl = control.care(A, B, Q, np.eye(2))
    X_schur = care_by_schur(A, B, Q, np.eye(2))
    assert rel(d.Kcare, X_ctrl) < 1e-8
    # Schur's method loses ~cond digits: measured 1e-12 (r–θ) and 2.9e-5 for ψ̇–ż, whose Q
    # weights ψ̇ scaled up 5732-fold (cond ~1e16); scipy and python-control agree to 1e-8 and
    # the residual below is checked to 1e-9
    assert rel(d.Kcare, X_schur) < (1e-8 if controller == "r-theta" else 1e-4)
    assert rel(d.G, np.asarray(G_ctrl)) < 1e-8
    assert np.allclose(d.G, B.T @ d.Kcare, rtol=1e-14, atol=0)
    res = A.T @ d.Kcare + d.Kcare @ A + Q - d.Kcare @ B @ B.T @ d.Kcare
    assert np.linalg.norm(res) < EXACT * (np.linalg.norm(Q) + 2 * np.linalg.norm(A.T @ d.Kcare))
    # FARE, as the dual CARE and as python-control's Kalman filter (G = L, QN = I, RN = μI)
    H_lqe, S_lqe, _ = control.lqe(A, L, C, np.eye(2), mu * np.eye(2))
    LLt = L @ L.T
    S_schur = care_by_schur(A.T, C.T, (LLt + LLt.T) / 2, mu * np.eye(2))
    assert rel(d.Sigma, np.asarray(S_lqe)) < 1e-8
    assert rel(d.Sigma, S_schur) < 1e-8
    assert rel(d.H, np.asarray(H_lqe)) < 1e-8
    assert np.allclose(d.H, d.Sigma @ C.T / mu, rtol=1e-14, atol=0)
    res = A @ d.Sigma + d.Sigma @ A.T + L @ L.T - d.Sigma @ C.T @ C @ d.Sigma / mu
    assert np.linalg.norm(res) < EXACT * (np.linalg.norm(L @ L.T)
                                          + 2 * np.linalg.norm(A @ d.Sigma))
    for X in (d.Kcare, d.Sigma):
        assert np.allclose(X, X.T, rtol=0, atol=1e-12 * np.abs(X).max())
        assert np.linalg.eigvalsh((X + X.T) / 2).min() > -1e-9 * np.abs(X).max()


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_gains_stabilize(designs: dict[str, ds.Design], controller: str) -> None:
    """3-17, 3-18: the stabilizing Riccati solutions give Re λ(A − BG) < 0, Re λ(A − HC) < 0."""
    d = designs[controller]
    p = d.plant
    assert np.linalg.eigvals(p.A - p.B @ d.G).real.max() < 0
    assert np.linalg.eigvals(p.A - d.H @ p.C).real.max() < 0


# ------------------------------------------------------------------- recovery 3-28, 3-29


LTR_QS = (1.0, 10.0, 100.0, 1e4, 1e8, 1e12)
W_LTR = W[W <= 0.01]  # 'low frequency': a decade below crossover


@pytest.fixture(scope="module")
def ltr(thesis_designs: dict[str, ds.Design]) -> dict[str, dict[str, np.ndarray | float]]:
    """Per controller (the thesis's choices), for each q of LTR_QS: max relative error of σ(T)
    against σ(G_KF) over ω ≤ 0.01 rad/s (one column per singular value), and T's crossovers."""
    out: dict[str, dict[str, np.ndarray | float]] = {}
    for c, d in thesis_designs.items():
        p = d.plant
        s_kf = lt.sigma(ctrl_fresp(p.A, d.H, p.C, W_LTR))
        errs, cmean, cmax = [], [], []
        for q in LTR_QS:
            _, G = lt.regulator_gain(p, q)
            T = lt.loop_transfer(p, lt.compensator(p, G, d.H))
            s_t = lt.sigma(ctrl_fresp(T.A, T.B, T.C, W_LTR))
            errs.append(np.max(np.abs(s_t - s_kf) / s_kf, axis=0))
            cr = ds.loop_crossover(T.A, T.B, T.C, W)
            cmean.append(cr["mean"])
            cmax.append(cr["max"])
        kf = ds.loop_crossover(p.A, d.H, p.C, W)
        out[c] = {"err": np.array(errs), "cmean": np.array(cmean), "cmax": np.array(cmax),
                  "kf_mean": kf["mean"], "kf_max": kf["max"]}
    return out


def test_ltr_recovers_kalman_loop_minimum_phase(ltr: dict) -> None:
    """r–θ (minimum phase): as q grows T → G_KF at low frequency (3-28, 3-29), monotonically,
    at the rate of the cheap-control theory, and the crossover of T rises to G_KF's."""
    r = ltr["r-theta"]
    err = r["err"]
    assert np.all(np.diff(err, axis=0) < 0)  # both σ, strictly better with every q
    assert err[0].max() > 0.2  # q = 1 is far from recovered (measured 0.36) …
    assert err[-1].max() < 0.02  # … q = 1e12 within 2 % (measured 1.2 %)
    # Rate: the fast regulator poles of the θ channel (relative degree 4: integrator, lag,
    # pitch dynamics, θ = ∫q) grow like q^(1/8), and the recovery error shrinks like their
    # inverse: measured slope −0.125 between q = 1e8 and 1e12.
    slope = np.log(err[-1] / err[-2]) / np.log(LTR_QS[-1] / LTR_QS[-2])
    assert np.all((slope > -0.15) & (slope < -0.10))
    assert np.all(np.diff(r["cmean"]) > 0)
    assert np.all(r["cmean"] < r["kf_mean"] * (1 + 1e-3))  # T cannot out-cross G_KF
    assert r["cmean"][-1] == pytest.approx(r["kf_mean"], rel=0.02)  # measured 0.8 %


def test_ltr_psi_zdot_limited_by_nonminimum_phase_zero(ltr: dict) -> None:
    """ψ̇–ż: σmax of T recovers σmax of G_KF (to 1 % at q = 1e12), but the non-minimum-phase
    zero (+0.72, Table 4-1) bounds the recovery of σmin (3-28 needs a minimum-phase plant): its
    error still falls with q but levels off near 20 % (r–θ, minimum phase: below 2 %)."""
    r = ltr["psi-zdot"]
    err = r["err"]
    assert np.all(np.diff(err, axis=0) < 0)
    assert err[-1, 0] < 0.01  # measured 0.4 %
    assert 0.1 < err[-1, 1] < err[0, 1]  # measured 0.199 (q = 1e12); 0.25 with the NMP zero
    # at +0.54 of the vehicle before issue 17
    assert np.all(np.diff(r["cmean"]) > 0)
    assert np.all(r["cmax"] < r["kf_max"] * (1 + 1e-3))
    gap = r["kf_max"] - r["cmax"]
    # the σmax crossover closes in on G_KF's: measured 3.0× (0.0054 → 0.0018 rad/s, 2 % of
    # G_KF's crossover, at q = 1e12) on the Table 4-1 boat; 4× was the bound before it
    assert gap[-1] < gap[0] / 2 and gap[-1] < 0.03 * r["kf_max"]


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_cheap_control_poles_go_to_mirrored_zeros(designs: dict[str, ds.Design],
                                                  controller: str) -> None:
    """As q → ∞ the finite regulator poles go to the plant's zeros, a right-half-plane zero to
    its mirror image −z̄ (the reason recovery is partial for ψ̇–ż); the rest go far out."""
    d = designs[controller]
    p = d.plant
    _, G = lt.regulator_gain(p, 1e10)
    poles = np.linalg.eigvals(p.A - p.B @ G)
    z = lt.transmission_zeros(p.A, p.B, p.C)
    mirrored = np.where(z.real > 0, -np.conj(z), z)
    for zz in mirrored:
        assert np.abs(poles - zz).min() < 1e-4  # measured 1e-9 at q = 1e10
    far = poles[np.min(np.abs(poles[:, None] - mirrored[None, :]), axis=1) > 1e-4]
    assert len(far) == 12 - len(z) and np.abs(far).min() > 3.0


# ------------------------------------------------------------------- choose q for a target


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_choose_q_reaches_target_crossover(thesis_vehicle: Vehicle, lin: Linearization,
                                           controller: str) -> None:
    """q chosen for a T crossover of 0.075 rad/s (the thesis's) gives that crossover: brentq
    stops within 1e-4 in log10 q and the crossover moves < 5 % per decade of q near the root
    (measured), so the error is < 5e-6 relative (measured 4e-12 and 1.4e-7)."""
    req = ds.DesignRequest(controller=controller, q=None, t_crossover_rad_s=0.075)
    d = ds.run_design(thesis_vehicle, req, lin=lin)
    c = ds.loop_crossover(d.T.A, d.T.B, d.T.C, W)["mean"]
    assert c == pytest.approx(0.075, rel=1e-3)  # the requirement
    assert c == pytest.approx(0.075, rel=2e-5)  # what the root finder guarantees
    assert d.q > 0 and math.isfinite(d.q)
    _, G = lt.regulator_gain(d.plant, d.q)
    assert np.allclose(G, d.G)


def test_choose_q_unreachable_target(thesis_vehicle: Vehicle, lin: Linearization) -> None:
    """A target above G_KF's crossover (≈ 0.09 rad/s) cannot be reached by any q: clear error."""
    req = ds.DesignRequest(q=None, t_crossover_rad_s=1.0)
    with pytest.raises(lt.DesignError, match=r"crossover of 1 rad/s.*T cannot exceed it"):
        ds.run_design(thesis_vehicle, req, lin=lin)


def test_choose_q_too_low_target_message(designs: dict[str, ds.Design]) -> None:
    """A target below the crossover T has at q = 1e-4 (0.043 rad/s for ψ̇–ż) must not be told
    to lower the target."""
    d = designs["psi-zdot"]
    with pytest.raises(lt.DesignError) as exc:
        ds.choose_q(d.plant, d.H, W, 0.01)
    assert "lower target" not in str(exc.value)


# -------------------------------------------------------------------- transmission zeros


def test_transmission_zeros_of_hand_built_system() -> None:
    """diag((s+1)/((s+2)(s+3)), 2(s−0.5)(s²+2s+5)/((s+1.5)(s+4)(s+6)(s+7))) has zeros
    −1, +0.5, −1 ± 2j; the block-diagonal realization must give exactly those."""
    A1, B1, C1 = siso_companion([-1.0], [-2.0, -3.0])
    A2, B2, C2 = siso_companion([0.5, -1 + 2j, -1 - 2j], [-1.5, -4.0, -6.0, -7.0], gain=2.0)
    A, B, C = linalg.block_diag(A1, A2), linalg.block_diag(B1, B2), linalg.block_diag(C1, C2)
    # the realization is the intended transfer matrix (checked against python-control's tf)
    w = np.array([0.1, 1.0, 10.0])
    g2 = control.tf([2.0, 3.0, 8.0, -5.0], np.real(np.poly([-1.5, -4.0, -6.0, -7.0])))
    assert np.allclose(ctrl_fresp(A2, B2, C2, w)[:, 0, 0], g2(1j * w))
    z = lt.transmission_zeros(A, B, C)
    assert matched(z, np.array([-1.0, 0.5, -1 + 2j, -1 - 2j]), 1e-9)
    assert np.all(np.diff(z.real) >= 0)  # sorted by real part


@settings(max_examples=40, deadline=None)
@given(zeros=st.lists(st.floats(-3.0, 3.0), min_size=0, max_size=3),
       extra=st.integers(1, 2),
       pole_seed=st.integers(0, 2**32 - 1))
def test_transmission_zeros_property_siso(zeros: list[float], extra: int,
                                          pole_seed: int) -> None:
    """Random SISO N(s)/D(s) with well-separated real zeros: the zeros are N's roots."""
    zs = sorted(zeros)
    assume(all(b - a > 0.2 for a, b in itertools.pairwise(zs)))
    rng = np.random.default_rng(pole_seed)
    poles = list(-rng.uniform(0.5, 5.0, len(zs) + extra))
    A, B, C = siso_companion(zs, poles)
    z = lt.transmission_zeros(A, B, C)
    assert matched(z, np.array(zs, dtype=complex), 1e-6)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_vehicle_transmission_zeros(designs: dict[str, ds.Design], controller: str) -> None:
    """Table 4-1's analogue: ψ̇–ż has exactly one right-half-plane zero (thesis: near +0.7;
    ours +0.721 with Table 4-1 a target, +0.54 before), real; r–θ has none. Every zero makes
    the Rosenbrock matrix rank-deficient."""
    a = designs[controller].aug
    z = lt.transmission_zeros(a.A, a.B, a.C)
    rhp = z[z.real > 0]
    if controller == "psi-zdot":
        assert len(rhp) == 1
        assert abs(rhp[0].imag) < 1e-9 and 0.2 <= rhp[0].real <= 1.5
    else:
        assert len(rhp) == 0
    n = a.A.shape[0]

    def smallest(s: complex) -> float:
        R = np.block([[a.A - s * np.eye(n), a.B], [a.C, np.zeros((2, 2))]])
        sv = np.linalg.svd(R, compute_uv=False)
        return float(sv[-1] / sv[0])

    for zz in z:
        assert smallest(zz) < 1e-12  # measured ~1e-17
        assert smallest(zz + 0.05) > 1e-7  # away from the zero: full rank (measured ≥ 6e-5)
    # output scaling does not move zeros
    p = designs[controller].plant
    assert matched(lt.transmission_zeros(p.A, p.B, p.C), z, 1e-9)


# ---------------------------------------------------------------- compensator, loop 3-15


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_compensator_and_loop_formulas(designs: dict[str, ds.Design], controller: str) -> None:
    """K(s) = G(sI − A + BG + HC)⁻¹H (3-15) and T = G_p K (3-27), evaluated independently."""
    d = designs[controller]
    p = d.plant
    w = np.array([1e-3, 0.01, 0.075, 0.5, 5.0])
    Kw = ctrl_fresp(d.K.A, d.K.B, d.K.C, w, np.asarray(d.K.D))
    Tw = ctrl_fresp(d.T.A, d.T.B, d.T.C, w, np.asarray(d.T.D))
    n = p.A.shape[0]
    for i, wk in enumerate(w):
        M = 1j * wk * np.eye(n) - p.A + p.B @ d.G + d.H @ p.C
        K = d.G @ np.linalg.solve(M, d.H)
        Gp = p.C @ np.linalg.solve(1j * wk * np.eye(n) - p.A, p.B)
        assert rel(Kw[i], K) < EXACT
        assert rel(Tw[i], Gp @ K) < EXACT


# ---------------------------------------------------------------------------- bad requests


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"controller": "yaw-pitch"}, "unknown controller 'yaw-pitch'"),
    ({"crossover_rad_s": 0.0}, "crossover must be a positive frequency"),
    ({"crossover_rad_s": -0.09}, "crossover must be a positive frequency"),
    ({"crossover_rad_s": math.nan}, "crossover must be a positive frequency"),
    ({"t_crossover_rad_s": 0.0}, "T crossover must be a positive frequency"),
    ({"q": 0.0}, "q must be positive"),
    ({"q": -10.0}, "q must be positive"),
    ({"q": math.inf}, "q must be positive"),
    ({"scaling": "abc"}, "scaling must be"),
])
def test_bad_requests(thesis_vehicle: Vehicle, lin: Linearization, kwargs: dict,
                      message: str) -> None:
    """Bad requests end in a DesignError that says what is wrong."""
    with pytest.raises(lt.DesignError, match=message):
        ds.run_design(thesis_vehicle, ds.DesignRequest(**kwargs), lin=lin)


def test_augment_rejects_unknown_controller(lin: Linearization) -> None:
    """augment refuses an output set it does not know, naming the known ones."""
    with pytest.raises(lt.DesignError, match="known: psi-zdot, r-theta"):
        lt.augment(lin, "psi", 0.5, 0.625)


@pytest.mark.parametrize(("edit", "message"), [
    ("C", "not detectable: the mode at 0"),
    ("B", "not stabilizable: the mode at 0"),
    ("square", "not square"),
])
def test_check_refuses_unsuitable_plants(designs: dict[str, ds.Design], edit: str,
                                         message: str) -> None:
    """The augmented plant must be square, stabilizable and detectable (a zero C cannot see the
    integrators; a zero B cannot reach them)."""
    a = designs["psi-zdot"].aug
    bad = {"C": lt.Augmented(a.A, a.B, np.zeros_like(a.C)),
           "B": lt.Augmented(a.A, np.zeros_like(a.B), a.C),
           "square": lt.Augmented(a.A, np.hstack([a.B, a.B[:, :1]]), a.C)}[edit]
    with pytest.raises(lt.DesignError, match=message):
        ds._check_square_and_minimal(bad)
    ds._check_square_and_minimal(a)  # the real plant passes


def test_shaping_refuses_dependent_outputs(designs: dict[str, ds.Design]) -> None:
    """Two identical outputs make CCᵀ singular: loop shaping cannot tie them."""
    a = designs["psi-zdot"].aug
    bad = lt.Augmented(a.A, a.B, np.vstack([a.C[0], a.C[0]]))
    with pytest.raises(lt.DesignError, match="loop shaping needs"):
        lt.shaping_matrix(bad)


@pytest.mark.parametrize("which", ["FARE", "CARE"])
def test_riccati_refuses_when_no_stabilizing_solution(designs: dict[str, ds.Design],
                                                      which: str) -> None:
    """With C = 0 the integrator modes are invisible: neither the FARE (3-22) nor the CARE (3-20,
    Q = 0) has a stabilizing solution, and the solvers must say so."""
    d = designs["psi-zdot"]
    blind = lt.Augmented(d.plant.A, d.plant.B, np.zeros_like(d.plant.C))
    with pytest.raises(lt.DesignError, match="no stabilizing solution"):
        if which == "FARE":
            lt.kalman_gain(blind, d.L, d.mu)
        else:
            lt.regulator_gain(blind, 10.0)


# ------------------------------------------------------------ frequency response, crossover


@st.composite
def stable_systems(draw: st.DrawFn) -> tuple[np.ndarray, ...]:
    """Random stable (A, B, C, D) with 1–6 states, 1–3 inputs and outputs."""
    n, m, p = draw(st.integers(1, 6)), draw(st.integers(1, 3)), draw(st.integers(1, 3))
    el = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
    M = draw(hnp.arrays(float, (n, n), elements=el))
    A = M - (np.linalg.eigvals(M).real.max() + draw(st.floats(0.05, 2.0))) * np.eye(n)
    B = draw(hnp.arrays(float, (n, m), elements=el))
    C = draw(hnp.arrays(float, (p, n), elements=el))
    D = draw(hnp.arrays(float, (p, m), elements=el))
    return A, B, C, D


@settings(max_examples=60, deadline=None)
@given(sys=stable_systems(), logw=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=8))
def test_freqresp_matches_python_control(sys: tuple[np.ndarray, ...],
                                         logw: list[float]) -> None:
    """lt.freqresp (batched solve) equals python-control's frequency response; with D too."""
    A, B, C, D = sys
    w = 10.0 ** np.array(logw)
    ref = ctrl_fresp(A, B, C, w, D)
    scale = max(1.0, float(np.abs(ref).max()))
    # (jωI − A) is at least 0.05 from singular with entries ≤ ~10: error ≪ 1e-9 of the scale
    assert np.abs(lt.freqresp(A, B, C, w, D) - ref).max() < 1e-9 * scale
    assert np.abs(lt.freqresp(A, B, C, w) - ref + D[None]).max() < 1e-9 * scale


@settings(max_examples=60, deadline=None)
@given(wc=st.floats(2e-4, 50.0), k=st.floats(0.5, 4.0))
def test_crossover_exact_on_power_laws(wc: float, k: float) -> None:
    """On s(ω) = (ωc/ω)^k the log-log interpolation is exact: crossover() returns ωc."""
    assert lt.crossover(W, (wc / W) ** k) == pytest.approx(wc, rel=1e-9)


def test_crossover_picks_highest_falling_crossing() -> None:
    """A curve that falls through 1, rises again and falls again crosses over at the last fall;
    a curve that never falls through 1 has no crossover (NaN)."""
    s = np.where(W < 1e-2, (1e-3 / W), 3.0 * (0.5 / W) ** 2)  # falls at 1e-3, rises, falls
    s = np.where((W >= 1e-2) & (W < 1e-1), 0.5 * (W / 1e-2), s)
    c = lt.crossover(W, s)
    assert c == pytest.approx(0.5 * math.sqrt(3.0), rel=1e-6)
    assert math.isnan(lt.crossover(W, np.full_like(W, 2.0)))
    assert math.isnan(lt.crossover(W, np.full_like(W, 0.5)))
    assert math.isnan(lt.crossover(W, W))  # rising through 1 is not a crossover


# ------------------------------------------------------------- the shaping modes (issue 17)


def test_thesis_units_matter_only_through_u_v_w_and_zdot(designs: dict[str, ds.Design]) -> None:
    """L1 = Cᵀ(CCᵀ)⁻¹ depends on the units of the states C touches: r–θ touches none of u, v, w
    (same L in ft and SI), ψ̇–ż does (different L, and ż's unit changes the separation)."""
    for c, same in (("r-theta", True), ("psi-zdot", False)):
        aug = designs[c].aug
        Sx, Dy = lt.thesis_units(c)
        L_th = lt.shaping_matrix_in(aug, Sx, np.eye(2))
        assert np.allclose(L_th, lt.shaping_matrix(aug), rtol=1e-9, atol=0) == same
        # whatever the units, the shaping identities hold in them: C'L1' = I, s·G_FOL → I
        th = lt.in_units(aug, Sx, Dy)
        Lp = lt.shaping_matrix(th)
        assert np.allclose(th.C[:, :10] @ Lp[:10], np.eye(2), atol=1e-12)
    with pytest.raises(lt.DesignError, match="unknown controller"):
        lt.thesis_units("x-y")


def test_keep_l_unties_the_low_frequency_singular_values(
        thesis_vehicle: Vehicle, lin: Linearization,
        structure_designs: dict[str, ds.Design]) -> None:
    """Why the default re-shapes after scaling: keeping the unscaled L (3-14 read literally)
    gives G_FOL' = Sy⁻¹ G_FOL, so at low frequency σmax/σmin = the scaling ratio (5732 for
    ψ̇–ż) instead of 1, and σmin of G_KF no longer crosses 1 near ω0 — unlike the thesis's
    designs (G_KF crossovers 0.07–0.09 rad/s for both)."""
    d = ds.run_design(thesis_vehicle, ds.DesignRequest(controller="psi-zdot", shaping="keep-L",
                                                       pitch_gain=0.0), lin=lin)
    ratio = 1.0 / np.diag(d.Sy) / np.diag(d.units[1])  # Sy⁻¹ in the thesis's units
    low = W[W <= 2e-4]
    tie = _tie_ratio(d.plant.A, d.L, d.plant.C, low)
    assert tie.min() == pytest.approx(ratio.max() / ratio.min(), rel=0.02)
    assert not ds.loop_crossover(d.plant.A, d.H, d.plant.C, W)["min"] > 0.05  # nan or far off
    ref = structure_designs["psi-zdot"]
    kf = ds.loop_crossover(ref.plant.A, ref.H, ref.plant.C, W)
    assert 0.07 < kf["min"] <= kf["max"] < 0.1  # the default design crosses as the thesis's
    with pytest.raises(lt.DesignError, match="unknown shaping"):
        ds.run_design(thesis_vehicle, ds.DesignRequest(shaping="bogus"), lin=lin)
