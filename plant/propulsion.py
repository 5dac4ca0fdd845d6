"""Propulsion minus resistance, and the propeller factor ε of the propeller-dependent terms.

Each model returns ``(X_prop, eps_u)``: the axial force of propeller thrust minus hull resistance
(N), and ε·u, the propeller factor times the surge speed (m/s). Coefficients ending in ``n``
multiply ε (the thesis's (η − 1)); returning ε·u keeps every such term finite at u → 0.

Both functions take the math backend (``sqrt``, ``absf``) so that the same code serves float
arithmetic and complex-step differentiation (where |z| must be the analytic z·sign(Re z)).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from finhil.plant.vehicle import Vehicle

PropulsionFn = Callable[[complex, complex], tuple[complex, complex]]


def make(v: Vehicle, sqrt: Callable, absf: Callable) -> PropulsionFn:
    """Build the propulsion function of a vehicle for one math backend."""
    h = 0.5 * v.rho
    L = v.length
    prm = v.propulsion.params
    if v.propulsion.model == "npsauv2":
        # Healey & Lienard (1993): X = rho/2 L² u² Cd0 (η|η| − 1), η = k·n/u with n in rad/s;
        # written as Cd0 (k² n|n| − u|u|) so the drag keeps its sign when u < 0.
        # ε = −1 + sign(n)/sign(u) (√(Ct+1) − 1)/(√(Ct1+1) − 1), Ct = c L² η|η|/2, Ct1 = c L²/2.
        cd = h * L * L * prm["cd0"]
        k = prm["eta_per_rad_s"]
        ct_scale = prm["thrust_coeff"] * L * L / 2.0
        denom = math.sqrt(ct_scale + 1.0) - 1.0

        def nps(u: complex, rps: complex) -> tuple[complex, complex]:
            n = 2.0 * math.pi * rps
            kn = k * n
            xprop = cd * (kn * absf(kn) - u * absf(u))
            # ε·u with ε as above, multiplied out so it stays continuous through u = 0:
            # ε·u = −u + sign(n) (√(c L²/2 (kn)² + u²) − |u|) / (√(c L²/2 + 1) − 1)
            sign_n = 1.0 if n.real >= 0 else -1.0
            return xprop, -u + sign_n * (sqrt(ct_scale * kn * kn + u * u) - absf(u)) / denom

        return nps

    # Gertler–Hagen / NSRDC 2510 (thesis A.2 "PROPTH − DRAG = u²(c1 η² + b1 η + a1)"):
    # η = u_c/u with u_c = rps·speed_per_rps the speed the shaft rate gives straight ahead.
    # X = rho/2 L² (a u|u| + b |u| u_c + c u_c|u_c|) and ε·u = (η − 1)·u = u_c − u.
    a, b, c = (h * L * L * prm[key] for key in ("a", "b", "c"))
    kspeed = prm["speed_per_rps"]

    def gertler_hagen(u: complex, rps: complex) -> tuple[complex, complex]:
        uc = kspeed * rps
        xprop = a * u * absf(u) + b * absf(u) * uc + c * uc * absf(uc)
        return xprop, uc - u

    return gertler_hagen
