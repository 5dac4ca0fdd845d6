"""The LQG/LTR design procedure of the thesis (Chapters 3–4) as plain functions over matrices.

1. `augment`: the 8-state design model with the sail planes locked, first-order actuator lags and
   command-channel integrators (eq. 4-2): 12 states, inputs = integrator rates, outputs ψ̇–ż or r–θ.
2. `shaping_matrix`: filter loop shaping L = [L1; L2] (eqs. 4-7, 4-8), so σ(G_FOL) ≈ 1/ω at low
   and at high frequency.
3. `auto_scaling`: output scaling S_y (eq. 3-3, 3-14) from the separation of σ(G_FOL).
4. `kalman_gain` (FARE 3-22, H 3-21 with Θ = μI) and `regulator_gain` (CARE 3-20, G 3-19 with
   R = I, Q = q CᵀC).
5. `compensator` K(s) = G(sI − A + BG + HC)⁻¹H (3-15) and the loop transfer T = G_p K (3-27).

Sign convention (thesis Fig 3-4): the compensator takes e = r − y and returns u; its state is
ẑ = −z of the figure, so K = ss(A − BG − HC, H, G, 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
from scipy import linalg

from finhil.plant.linearize import Linearization
from finhil.tools.design.controllers import CONTROLLERS

AUG_STATES = ("u", "v", "w", "p", "q", "r", "phi", "theta", "stern_act", "rudder_act",
              "stern_cmd", "rudder_cmd")
THETA = AUG_STATES.index("theta")


class DesignError(ValueError):
    """A design request that cannot be met; the message says which step failed and why."""


@dataclass(frozen=True)
class Augmented:
    """The 12-state augmented design plant (eq. 4-2), unscaled outputs."""

    A: np.ndarray  # 12×12
    B: np.ndarray  # 12×2
    C: np.ndarray  # 2×12

    @property
    def A10(self) -> np.ndarray:
        return self.A[:10, :10]

    @property
    def Btau(self) -> np.ndarray:
        """The coupling of the integrator states into the actuator lags (10×2)."""
        return self.A[:10, 10:]

    def scaled(self, Sy: np.ndarray) -> Augmented:
        """The same plant with outputs y' = Sy⁻¹ y (eq. 3-3, 3-5)."""
        return Augmented(self.A, self.B, np.diag(1.0 / np.diag(Sy)) @ self.C)


def augment(lin: Linearization, controller: str, tau_stern: float, tau_rudder: float,
            pitch_gain: float = 0.0) -> Augmented:
    """Thesis eq. 4-2: plant, lags 1/(τs + 1) on stern and rudder, integrators on the commands;
    with `pitch_gain` k the firmware's pitch loop (finhil's departure, `point.PITCH_GAIN`): the
    stern lag's input is the integrator plus k·(θ − θ_ref), k in rad of stern per rad of pitch
    (θ_ref, the commands' steady pitch, `steady_pitch`, enters from the reference, not here)."""
    if controller not in CONTROLLERS:
        raise DesignError(f"unknown controller {controller!r} (known: {', '.join(CONTROLLERS)})")
    A = np.zeros((12, 12))
    A[:8, :8] = lin.A
    A[:8, 8:10] = lin.design_B()  # stern, rudder columns: sail planes locked (2.3.3 b)
    A[8, 8], A[8, 10] = -1.0 / tau_stern, 1.0 / tau_stern
    A[8, THETA] = pitch_gain / tau_stern
    A[9, 9], A[9, 11] = -1.0 / tau_rudder, 1.0 / tau_rudder
    B = np.zeros((12, 2))
    B[10, 0] = B[11, 1] = 1.0
    C = np.zeros((2, 12))
    C[:, :8] = lin.C[CONTROLLERS[controller]]
    return Augmented(A, B, C)


def steady_pitch(lin: Linearization, controller: str) -> np.ndarray:
    """∂θ/∂y of the design model's steady states (fins free, sail planes locked): the pitch the
    boat holds per unit of each controlled output — the pitch loop's reference per command, so
    that a held command costs the loop nothing (for r–θ it is (0, 1): θ is the output)."""
    n = lin.A.shape[0]
    M = np.block([[lin.A, lin.design_B()], [lin.C[CONTROLLERS[controller]], np.zeros((2, 2))]])
    rhs = np.vstack([np.zeros((n, 2)), np.eye(2)])
    return np.linalg.solve(M, rhs)[THETA]


def shaping_matrix(aug: Augmented) -> np.ndarray:
    """L = [L1; L2]: L2 = −(C A10⁻¹ Bτ)⁻¹ (4-7), L1 = Cᵀ(CCᵀ)⁻¹ (4-8), over the given C."""
    C10 = aug.C[:, :10]
    try:
        dc = C10 @ np.linalg.solve(aug.A10, aug.Btau)
        L2 = -np.linalg.inv(dc)
        L1 = C10.T @ np.linalg.inv(C10 @ C10.T)
    except np.linalg.LinAlgError:
        raise DesignError("loop shaping needs A10 invertible and C A10⁻¹ Bτ, C Cᵀ nonsingular "
                          "(a plant with a pure integrator or dependent outputs)") from None
    return np.vstack([L1, L2])


def unshaped_matrix() -> np.ndarray:
    """The reference L = [0; I] (noise on the integrator states only) of the 'unshaped' plots."""
    L = np.zeros((12, 2))
    L[10, 0] = L[11, 1] = 1.0
    return L


# ------------------------------------------------------------------------ frequency response


def freqresp(A: np.ndarray, B: np.ndarray, C: np.ndarray, w: np.ndarray,
             D: np.ndarray | None = None) -> np.ndarray:
    """C (jωI − A)⁻¹ B + D for every ω, shape (len(w), p, m); batched, no loops."""
    n = A.shape[0]
    s = 1j * np.asarray(w)[:, None, None]
    M = s * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B, (len(w), *B.shape)))
    G = C[None] @ X
    return G if D is None else G + D[None]


def sigma(G: np.ndarray) -> np.ndarray:
    """Singular values per frequency, largest first, shape (len(w), min(p, m))."""
    return np.linalg.svd(G, compute_uv=False)


def crossover(w: np.ndarray, s: np.ndarray) -> float:
    """The highest frequency at which the singular value curve s(ω) falls through 1 (log-log
    interpolated); NaN if it never crosses."""
    above = s >= 1.0
    idx = np.nonzero(above[:-1] & ~above[1:])[0]
    if len(idx) == 0:
        return float("nan")
    i = idx[-1]
    lw, ls = np.log(w[i:i + 2]), np.log(s[i:i + 2])
    return float(np.exp(lw[0] + (0.0 - ls[0]) * (lw[1] - lw[0]) / (ls[1] - ls[0])))


FT = 0.3048  # m per ft: the thesis's velocities are in ft/s


def thesis_units(controller: str) -> tuple[np.ndarray, np.ndarray]:
    """(Sx, Dy) of the thesis's units: x_SI = Sx·x_thesis (u, v, w in ft/s) over the 12 augmented
    states, and y_thesis = Dy·y_SI (ż in ft/s; r, ψ̇, θ in rad/s and rad either way)."""
    if controller not in CONTROLLERS:
        raise DesignError(f"unknown controller {controller!r} (known: {', '.join(CONTROLLERS)})")
    sx = np.ones(12)
    sx[:3] = FT
    dy = np.ones(2)
    if CONTROLLERS[controller] == "psidot_zdot":
        dy[1] = 1.0 / FT
    return np.diag(sx), np.diag(dy)


def in_units(aug: Augmented, Sx: np.ndarray, Dy: np.ndarray) -> Augmented:
    """The same plant with states x' = Sx⁻¹x and outputs y' = Dy·y (a change of units)."""
    Sxi = np.diag(1.0 / np.diag(Sx))
    return Augmented(Sxi @ aug.A @ Sx, Sxi @ aug.B, Dy @ aug.C @ Sx)


def shaping_matrix_in(aug: Augmented, Sx: np.ndarray, Dy: np.ndarray) -> np.ndarray:
    """L of eqs. 4-7/4-8 computed in other units (x' = Sx⁻¹x, y' = Dy y), returned for the SI
    states: L_SI = Sx L'. L1 = C'ᵀ(C'C'ᵀ)⁻¹ depends on the units of the states, L2 does not."""
    return Sx @ shaping_matrix(in_units(aug, Sx, Dy))


def auto_scaling(aug: Augmented, w: np.ndarray, pow10: bool = False,
                 L: np.ndarray | None = None) -> np.ndarray:
    """S_y from the separation of σ(G_FOL): the thesis's rule (4.3).

    At the frequency of greatest separation of the shaped, unscaled G_FOL, the output that the
    smaller singular value belongs to (largest entry of its left singular vector) is scaled up by
    the separation ratio σmax/σmin, so its σ meets the other's (eq. 3-14); y' = Sy⁻¹ y. With
    `pow10`, the factor is rounded to a power of ten ("for numerical convenience", as the thesis).
    `L` defaults to the shaping of `aug` itself.
    """
    L = shaping_matrix(aug) if L is None else L
    G = freqresp(aug.A, L, aug.C, w)
    U, S, _ = np.linalg.svd(G)
    ratio = S[:, 0] / S[:, -1]
    k = int(np.argmax(ratio))
    weak = int(np.argmax(np.abs(U[k, :, -1])))
    factor = ratio[k]
    if pow10:
        factor = 10.0 ** round(np.log10(factor))
    inv = np.ones(2)
    inv[weak] = factor
    return np.diag(1.0 / inv)


def separation(aug: Augmented, w: np.ndarray,
               L: np.ndarray | None = None) -> tuple[float, float]:
    """(greatest σmax/σmin of G_FOL = C(sI − A)⁻¹L, the frequency where it occurs); L defaults
    to the shaping of `aug` (eqs. 4-7, 4-8)."""
    G = freqresp(aug.A, shaping_matrix(aug) if L is None else L, aug.C, w)
    S = sigma(G)
    ratio = S[:, 0] / S[:, -1]
    k = int(np.argmax(ratio))
    return float(ratio[k]), float(w[k])


# ------------------------------------------------------------------------------ Riccati


def mu_for_crossover(aug: Augmented, L: np.ndarray, w0: float) -> float:
    """μ = σmax[G_FOL(jω0)]², so that σmax(G_KF) ≈ σmax(G_FOL)/√μ = 1 at ω0 (eq. 3-26).

    The copy of the thesis prints the exponent as −2 (4.3); with Θ = μI in the Kalman filter
    equality (3-25) the crossover condition σ(G_FOL(jω0))/√μ = 1 gives +2, which is what makes
    G_KF cross over at ω0 (tested).
    """
    smax = sigma(freqresp(aug.A, L, aug.C, np.array([w0])))[0, 0]
    return float(smax**2)


def _stable(M: np.ndarray) -> bool:
    """Every eigenvalue clearly in the left half plane: an integrator left at 0 comes back from
    eigvals as ±1e-16, which must not pass for stable (scale: the largest entry of M)."""
    return bool(np.linalg.eigvals(M).real.max() < -1e-12 * max(1.0, float(np.abs(M).max())))


#: the fin-command integrator states of the augmented plant (AUG_STATES' stern_cmd, rudder_cmd)
INTEGRATOR_STATES = (AUG_STATES.index("stern_cmd"), AUG_STATES.index("rudder_cmd"))


def filter_input(L: np.ndarray, noise: tuple[float, float]) -> np.ndarray:
    """The filter's noise input Γ (Ξ = ΓΓᵀ in the FARE): L of 4-7/4-8 and, per fin with a
    nonzero σ, a column of σ·max‖L column‖ on that fin's command integrator: fictitious noise
    that models a slowly varying offset of the fin (the turn's pull into heave and pitch), so
    the filter follows the slow heave–pitch mode the shaped L leaves alone
    (docs/reference-designs.md, "Settling first")."""
    scale = float(np.linalg.norm(L, axis=0).max())
    cols = [L]
    for state, sigma in zip(INTEGRATOR_STATES, noise, strict=True):
        if sigma:
            e = np.zeros((L.shape[0], 1))
            e[state, 0] = sigma * scale
            cols.append(e)
    return np.hstack(cols)


def kalman_gain(aug: Augmented, L: np.ndarray, mu: float,
                alpha: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """FARE (3-22) with Θ = μI: AΣ + ΣAᵀ + LLᵀ − ΣCᵀCΣ/μ = 0; H = ΣCᵀ/μ (3-21). With α > 0 the
    FARE of A + αI (a prescribed degree of stability: every pole of A − HC left of −α)."""
    A = aug.A + alpha * np.eye(aug.A.shape[0])
    try:
        Sigma = linalg.solve_continuous_are(A.T, aug.C.T, L @ L.T, mu * np.eye(2))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"the filter Riccati equation (FARE) has no stabilizing solution: "
                          f"{exc} — is (A, C) detectable and (A, L) stabilizable?") from None
    H = Sigma @ aug.C.T / mu
    # scipy may return a non-stabilizing "solution" instead of raising (e.g. for C = 0)
    if not np.all(np.isfinite(Sigma)) or not _stable(aug.A - H @ aug.C):
        raise DesignError("the filter Riccati equation (FARE) has no stabilizing solution: "
                          "A − HC is not stable — is (A, C) detectable and (A, L) stabilizable?")
    return Sigma, H


def regulator_gain(aug: Augmented, q: float) -> tuple[np.ndarray, np.ndarray]:
    """CARE (3-20) with R = I, Q = q CᵀC: AᵀK + KA + Q − KBBᵀK = 0; G = BᵀK (3-19)."""
    try:
        K = linalg.solve_continuous_are(aug.A, aug.B, q * aug.C.T @ aug.C, np.eye(2))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"the control Riccati equation (CARE) has no stabilizing solution: "
                          f"{exc} — is (A, B) stabilizable and (A, C) detectable?") from None
    G = aug.B.T @ K
    if not np.all(np.isfinite(K)) or not _stable(aug.A - aug.B @ G):
        raise DesignError("the control Riccati equation (CARE) has no stabilizing solution: "
                          "A − BG is not stable — is (A, B) stabilizable and (A, C) detectable?")
    return K, G


def compensator(aug: Augmented, G: np.ndarray, H: np.ndarray) -> control.StateSpace:
    """K(s) = G(sI − A + BG + HC)⁻¹H (3-15): input e = r − y (scaled), output u."""
    return control.ss(aug.A - aug.B @ G - H @ aug.C, H, G, np.zeros((2, 2)))


def loop_transfer(aug: Augmented, K: control.StateSpace) -> control.StateSpace:
    """T(s) = G_p(s) K(s) (3-27), loop broken at the plant output."""
    return control.series(K, control.ss(aug.A, aug.B, aug.C, np.zeros((2, 2))))


def transmission_zeros(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Finite transmission zeros of a square system: generalized eigenvalues of the Rosenbrock
    pencil [[A, B], [C, 0]] − s[[I, 0], [0, 0]]."""
    n, m = B.shape
    M = np.block([[A, B], [C, np.zeros((C.shape[0], m))]])
    N = np.zeros_like(M)
    N[:n, :n] = np.eye(n)
    z = linalg.eigvals(M, N)
    z = z[np.isfinite(z)]
    return z[np.abs(z) < 1e8][np.lexsort((z[np.abs(z) < 1e8].imag,
                                          z[np.abs(z) < 1e8].real))]
