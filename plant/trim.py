"""Trim: equilibria of the nonlinear plant (thesis 2.3.2).

Two kinds, as the thesis defines its nominal point:

(a) straight and level at a speed: u given, p = q = r = 0, ż = 0; solved for v, w, φ, θ, the stern
    and rudder angles and the propeller rate (v, φ and rudder are zero for a laterally symmetric
    vehicle; a propeller torque makes them not);
(b) a steady turn at a given rudder angle, with the propeller held at the rate of (a) — so the
    boat slows in the turn, as in Table B-1 — the sail planes locked at zero and the stern planes
    chosen so that pitch θ = 0. Solved for u, v, w, p, q, r, φ and the stern angle; the steady-turn
    kinematics (φ̇ = θ̇ = 0) are part of the residual.

Both are solved by Newton iteration (MINPACK hybrid, scipy.optimize.root) with a complex-step
Jacobian, the turn by continuation in rudder angle from the straight run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import root

from finhil.plant.dynamics import Plant
from finhil.plant.vehicle import KNOT

TOLERANCE = 1e-9  # max |derivative| (m/s², rad/s², rad/s, m/s) accepted as a trim


class TrimError(ValueError):
    """No trim: the message says why and the best residual found."""


@dataclass(frozen=True)
class Trim:
    """An equilibrium: full 12-state (x = y = z = ψ = 0), controls, and its residual."""

    speed_mps: float  # the straight-ahead speed that sets the propeller rate
    state: np.ndarray  # u v w p q r phi theta x y z psi
    controls: np.ndarray  # stern sail rudder (rad), propeller (rps)
    residual: float  # max |f| over the 8 design-state derivatives (and ż for a straight run)
    kind: str  # "straight" or "turn"

    def as_dict(self, vehicle_name: str) -> dict:
        """The JSON form of `finhil trim --json` (SI, radians)."""
        s = self.state
        return {
            "vehicle": vehicle_name,
            "speed_mps": self.speed_mps,
            "state": {k: float(s[i]) for i, k in enumerate(
                ("u", "v", "w", "p", "q", "r", "phi", "theta"))},
            "controls": {
                "stern_rad": float(self.controls[0]),
                "sail_rad": float(self.controls[1]),
                "rudder_rad": float(self.controls[2]),
                "propeller_rps": float(self.controls[3]),
            },
            "residual": self.residual,
        }


def _solve(fun, z0: np.ndarray, what: str) -> tuple[np.ndarray, float]:
    """Newton-type root with complex-step Jacobian; returns the root and its max residual."""

    def fj(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f0 = np.real(fun(z.astype(complex)))
        jac = np.empty((len(f0), len(z)))
        for i in range(len(z)):
            zc = z.astype(complex)
            zc[i] += 1e-30j
            jac[:, i] = np.imag(fun(zc)) / 1e-30
        return f0, jac

    with np.errstate(all="ignore"):
        sol = root(fj, z0, jac=True, method="hybr", options={"xtol": 1e-13, "maxfev": 400})
        res = float(np.max(np.abs(fj(sol.x)[0]))) if np.all(np.isfinite(sol.x)) else math.inf
    if not np.isfinite(res) or res > TOLERANCE:
        why = " ".join(str(sol.message).split())  # scipy's message has line breaks
        raise TrimError(f"{what}: no trim found (best residual {res:.3g}; {why})")
    return sol.x, res


def straight(plant: Plant, speed_mps: float) -> Trim:
    """Trim (a): straight and level at `speed_mps`."""
    if not math.isfinite(speed_mps) or speed_mps <= 0:
        raise TrimError(f"speed must be positive, got {speed_mps} m/s")
    v = plant.vehicle
    U = speed_mps

    def fun(z):  # z = v, w, phi, theta, stern, rudder, rps
        x = [U, z[0], z[1], 0.0, 0.0, 0.0, z[2], z[3], 0.0, 0.0, 0.0, 0.0]
        d = plant.f_complex(x, [z[4], 0.0, z[5], z[6]])
        return np.array([*d[:6], d[10]])

    rps0 = _self_propelled_rps(plant, U)
    z, res = _solve(fun, np.array([0, 0, 0, 0, 0, 0, rps0], dtype=float),
                    f"straight run at {U / KNOT:.3g} kn")
    if z[6] <= 0 or z[6] > v.propulsion.max_rps:
        raise TrimError(f"straight run at {U / KNOT:.3g} kn needs {z[6]:.4g} rps, outside the "
                        f"propeller's 0..{v.propulsion.max_rps:g} rps (residual {res:.3g})")
    _check_fins(plant, {"stern": z[4], "rudder": z[5]}, f"straight run at {U / KNOT:.3g} kn")
    state = np.array([U, z[0], z[1], 0, 0, 0, z[2], z[3], 0, 0, 0, 0], dtype=float)
    return Trim(U, state, np.array([z[4], 0.0, z[5], z[6]]), res, "straight")


def turn(plant: Plant, speed_mps: float, rudder_rad: float,
         guess: np.ndarray | None = None) -> Trim:
    """Trim (b): steady turn at `rudder_rad`, propeller of the straight run at `speed_mps`.

    `guess` (u v w p q r phi stern) starts Newton there instead of continuing from the straight
    run; if it fails the continuation is tried.
    """
    base = straight(plant, speed_mps)
    if rudder_rad == 0.0:
        return base
    if not math.isfinite(rudder_rad):
        raise TrimError(f"rudder angle must be finite, got {rudder_rad}")
    lim = plant.vehicle.fins["rudder"].max_deflection_rad
    if abs(rudder_rad) > lim:
        raise TrimError(f"rudder {math.degrees(rudder_rad):.3g} deg is beyond its limit of "
                        f"±{math.degrees(lim):.3g} deg")
    rps = float(base.controls[3])

    def make(dr):
        def fun(z):  # z = u v w p q r phi stern; theta = 0
            x = [z[0], z[1], z[2], z[3], z[4], z[5], z[6], 0.0, 0.0, 0.0, 0.0, 0.0]
            d = plant.f_complex(x, [z[7], 0.0, dr, rps])
            return np.array(d[:8])
        return fun

    what = (f"turn at {math.degrees(rudder_rad):.3g} deg rudder from "
            f"{speed_mps / KNOT:.3g} kn")
    solved = False
    if guess is not None:
        try:
            z, res = _solve(make(rudder_rad), np.asarray(guess, dtype=float), what)
            solved = True
        except TrimError:
            pass
    if not solved:
        s = base.state
        z = np.array([s[0], s[1], s[2], 0, 0, 0, s[6], base.controls[0]], dtype=float)
        steps = max(1, math.ceil(abs(math.degrees(rudder_rad)) / 0.5))
        for k in range(1, steps + 1):
            z, res = _solve(make(rudder_rad * k / steps), z, what)
    if z[0] <= 0:
        raise TrimError(f"{what}: the solution has u = {z[0]:.3g} m/s (residual {res:.3g})")
    _check_fins(plant, {"stern": z[7]}, what)
    state = np.array([*z[:7], 0.0, 0, 0, 0, 0], dtype=float)
    return Trim(speed_mps, state, np.array([z[7], 0.0, rudder_rad, rps]), res, "turn")


def at(plant: Plant, speed_mps: float, rudder_rad: float | None) -> Trim:
    """The design point: a straight run when the rudder is None or 0, else a turn."""
    if not rudder_rad:
        return straight(plant, speed_mps)
    return turn(plant, speed_mps, rudder_rad)


def _self_propelled_rps(plant: Plant, U: float) -> float:
    """Shaft rate where propulsion balances resistance at speed U, found by bisection."""
    lo, hi = 0.0, plant.vehicle.propulsion.max_rps * 4
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if plant.propulsion(U, mid)[0] > 0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def _check_fins(plant: Plant, fins: dict[str, float], what: str) -> None:
    for name, angle in fins.items():
        lim = plant.vehicle.fins[name].max_deflection_rad
        if abs(angle) > lim:
            raise TrimError(f"{what}: needs {name} at {math.degrees(angle):.3g} deg, beyond its "
                            f"limit of ±{math.degrees(lim):.3g} deg")
