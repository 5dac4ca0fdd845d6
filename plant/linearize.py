"""Linearization at a trim (thesis 2.3–2.4): A, B, output matrices, modes, controllability.

Derivatives are by complex step, f'(x) ≈ Im f(x + ih)/h with h = 1e-30: exact to machine precision
with no subtractive cancellation (tests compare them with central differences).
"""

from __future__ import annotations

import cmath
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from finhil.plant.dynamics import DESIGN_STATES, FINS, Plant
from finhil.plant.trim import Trim

INPUTS = FINS  # the design inputs: every fin (Table 2-2 order)
OUTPUTS = {"psidot_zdot": ("psidot", "zdot"), "r_theta": ("r", "theta")}
_H = 1e-30
_ANGLE_ROWS = (3, 4, 5, 6, 7)  # p q r phi theta: radians → degrees for the scaled eigenvectors


def complex_step_jacobian(fun: Callable[[list], Sequence], x0: Sequence[float]) -> np.ndarray:
    """∂fun/∂x at x0 by complex step; fun must accept complex arguments."""
    cols = []
    for i in range(len(x0)):
        xc = [complex(a) for a in x0]
        xc[i] += 1j * _H
        cols.append(np.imag(np.asarray(fun(xc), dtype=complex)) / _H)
    return np.array(cols).T


def full_jacobians(plant: Plant, trim: Trim) -> tuple[np.ndarray, np.ndarray]:
    """12×12 A and 12×4 B of the full state (with x y z ψ) and controls (with propeller rps)."""
    x0, u0 = list(trim.state), list(trim.controls)
    A = complex_step_jacobian(lambda x: plant.f_complex(x, u0), x0)
    B = complex_step_jacobian(lambda u: plant.f_complex(x0, u), u0)
    return A, B


def _psidot(x):
    return (x[4] * cmath.sin(x[6]) + x[5] * cmath.cos(x[6])) / cmath.cos(x[7])


def _zdot(x):
    return (-x[0] * cmath.sin(x[7]) + x[1] * cmath.cos(x[7]) * cmath.sin(x[6])
            + x[2] * cmath.cos(x[7]) * cmath.cos(x[6]))


def output_matrices(state: Sequence[float]) -> dict[str, np.ndarray]:
    """C of the ψ̇–ż outputs (eqs. 2-13, 2-14 linearized, Table 2-3) and of r–θ, over 8 states."""
    x8 = list(state[:8])
    c_pz = complex_step_jacobian(lambda x: [_psidot(x), _zdot(x)], x8)
    c_rt = np.zeros((2, 8))
    c_rt[0, 5] = 1.0
    c_rt[1, 7] = 1.0
    return {"psidot_zdot": c_pz, "r_theta": c_rt}


@dataclass(frozen=True)
class Linearization:
    """The design model at a trim: 8 states, inputs stern/sail/rudder, and its analysis."""

    trim: Trim
    A: np.ndarray  # 8×8
    B: np.ndarray  # 8×3 (stern, sail, rudder)
    C: dict[str, np.ndarray]  # 2×8 each
    A_full: np.ndarray  # 12×12
    B_full: np.ndarray  # 12×4

    @property
    def eigenvalues(self) -> np.ndarray:
        """Open-loop poles, sorted by real part then imaginary part (Table 2-4)."""
        ev = np.linalg.eigvals(self.A)
        return ev[np.lexsort((ev.imag, ev.real))]

    def eigenvectors(self, scaled: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Eigenvalues and unit-norm eigenvectors (columns); scaled: angles in degrees (Fig 2-6)."""
        ev, vec = np.linalg.eig(self.A)
        if scaled:
            vec = vec.copy()
            vec[list(_ANGLE_ROWS), :] *= 180.0 / np.pi
        vec = vec / np.linalg.norm(vec, axis=0)
        return ev, vec

    def design_B(self) -> np.ndarray:
        """B with the sail planes locked (thesis 2.3.3 b): columns stern, rudder."""
        return self.B[:, [0, 2]]

    def controllable(self) -> dict[str, bool]:
        """Rank test (2-15) and the thesis's modal test, with the sail planes locked."""
        return {"rank": _rank_ok(_ctrb(self.A, self.design_B())),
                "modal": _modal_ok(self.A, self.design_B(), None)}

    def observable(self, outputs: str) -> dict[str, bool]:
        """Rank test (2-16) and modal test for one output set."""
        C = self.C[outputs]
        return {"rank": _rank_ok(_ctrb(self.A.T, C.T)), "modal": _modal_ok(self.A, None, C)}


def linearize(plant: Plant, trim: Trim) -> Linearization:
    """Linearize the plant at a trim."""
    A_full, B_full = full_jacobians(plant, trim)
    return Linearization(trim, A_full[:8, :8].copy(), B_full[:8, :3].copy(),
                         output_matrices(trim.state), A_full, B_full)


def _ctrb(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """[B, AB, …, Aⁿ⁻¹B] of a state-balanced copy (diagonal scaling keeps the rank)."""
    # Scale states so the rank decision is not swamped by units (m/s against rad).
    s = np.maximum(np.abs(A).max(axis=1), 1e-300)
    D = np.diag(1.0 / s)
    As, Bs = D @ A @ np.linalg.inv(D), D @ B
    n = A.shape[0]
    blocks = [Bs]
    for _ in range(n - 1):
        blocks.append(As @ blocks[-1])
    return np.hstack(blocks)


def _rank_ok(M: np.ndarray) -> bool:
    sv = np.linalg.svd(M, compute_uv=False)
    return bool(sv[-1] > sv[0] * 1e-12 * max(M.shape))


def _modal_ok(A: np.ndarray, B: np.ndarray | None, C: np.ndarray | None) -> bool:
    """Every mode reached by B (rows of T⁻¹B) or seen by C (columns of CT) — thesis 2.4."""
    ev, T = np.linalg.eig(A)
    if len(set(np.round(ev, 12))) < len(ev):
        return False  # the modal test needs distinct eigenvalues
    M = np.abs(np.linalg.solve(T, B)).max(axis=1) if B is not None else np.abs(C @ T).max(axis=0)
    return bool(M.min() > 1e-10 * M.max())


def states() -> tuple[str, ...]:
    """Names of the design states, in order."""
    return DESIGN_STATES


def zoh(A: np.ndarray, B: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """(Φ, Γ) of ẋ = Ax + Bu with u held over each period T (the exact zero-order hold): the
    one discretization the design analysis, its studies and the firmware builder share."""
    n, m = B.shape
    M = linalg.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * T)
    return M[:n, :n], M[:n, n:]
