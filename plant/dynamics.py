"""The nonlinear six-degree-of-freedom submarine: NSRDC 2510 / Gertler–Hagen equations of motion.

State (SI, body axes x forward, y starboard, z down; earth frame z down, depth positive):
``u v w p q r phi theta`` (the thesis's 8 design states, Table 2-1) followed by ``x y z psi``.
Controls: ``stern, sail, rudder`` deflections in rad (Table 2-2 order) and the propeller rate in
revolutions per second.

The equations are those of the thesis's Appendix A.2 written in the standard Gertler–Hagen form
(Gertler & Hagen 1967, NSRDC 2510; the revision of Feldman 1979), term for term as Healey &
Lienard (1993) use them: the 6×6 rigid-body plus added-mass matrix on the left (pre-inverted once
per vehicle), and on the right the velocity- and rate-product terms, control-surface terms, the
propeller-dependent ε terms, propulsion minus resistance, hydrostatics from W, B, CG, CB, and the
cross-flow drag strip integral. Where the OCR of Appendix A is garbled, the standard form is
followed and the place is marked "OCR:" below.

The right-hand side is written once in plain scalar Python and instantiated for two math
backends: floats (fast, for simulation) and complex numbers (for complex-step derivatives in
`finhil.plant.linearize`, where |z| is the analytic z·sign(Re z)).
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from finhil.plant import kernel, propulsion
from finhil.plant.coefficients import COEFFICIENTS
from finhil.plant.sea_plant import SeaTables
from finhil.plant.vehicle import FIN_NAMES, Vehicle, mass_matrix

if TYPE_CHECKING:
    from finhil.plant.environment import Environment

STATES = ("u", "v", "w", "p", "q", "r", "phi", "theta", "x", "y", "z", "psi")
DESIGN_STATES = STATES[:8]
STATE_INDEX = {name: i for i, name in enumerate(STATES)}  # x[STATE_INDEX["z"]] is the depth
FINS = FIN_NAMES  # the vehicle file's fins, in the thesis's design-input order
CONTROLS = (*FINS, "propeller_rps")

# The order in which dimensional coefficients are unpacked inside the right-hand side.
_ORDER = tuple(
    "Xpp Xqq Xrr Xpr Xwq Xvp Xvr Xqds Xqdb Xrdr Xvv Xww Xvdr Xwds Xwdb Xdsds Xdbdb Xdrdr "
    "Xqdsn Xwdsn Xdsdsn "
    "Ypq Yqr Yp Yr Yvq Ywp Ywr Ystar Yv Yvw Ydr Yrn Yvn Ydrn "
    "Zpp Zpr Zrr Zq Zvp Zvr Zstar Zw Zvv Zds Zdb Zqn Zwn Zdsn "
    "Kpq Kqr Kp Kr Kvq Kwp Kwr Kstar Kv Kvw Kdr Kpn Kn "
    "Mpp Mpr Mrr Mq Mvp Mvr Mstar Mw Mvv Mds Mdb Mqn Mwn Mdsn "
    "Npq Nqr Np Nr Nvq Nwp Nwr Nstar Nv Nvw Ndr Nrn Nvn Ndrn"
    .split()
)


def _cabs(z: complex) -> complex:
    """|z| continued analytically for complex-step differentiation (valid off z = 0)."""
    return z if z.real >= 0 else -z


def _make_rhs(sin: Callable, cos: Callable, sqrt: Callable, absf: Callable):
    """Build the right-hand side f(x, controls) for one math backend."""

    def rhs(pl: Plant, x: Sequence, ctrl: Sequence, prop: Callable) -> list:
        u, v, w, p, q, r, phi, theta = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
        psi = x[11]
        ds, db, dr, rps = ctrl[0], ctrl[1], ctrl[2], ctrl[3]
        (Xpp, Xqq, Xrr, Xpr, Xwq, Xvp, Xvr, Xqds, Xqdb, Xrdr, Xvv, Xww, Xvdr, Xwds, Xwdb, Xdsds,
         Xdbdb, Xdrdr, Xqdsn, Xwdsn, Xdsdsn,
         Ypq, Yqr, Yp, Yr, Yvq, Ywp, Ywr, Ystar, Yv, Yvw, Ydr, Yrn, Yvn, Ydrn,
         Zpp, Zpr, Zrr, Zq, Zvp, Zvr, Zstar, Zw, Zvv, Zds, Zdb, Zqn, Zwn, Zdsn,
         Kpq, Kqr, Kp, Kr, Kvq, Kwp, Kwr, Kstar, Kv, Kvw, Kdr, Kpn, Kn,
         Mpp, Mpr, Mrr, Mq, Mvp, Mvr, Mstar, Mw, Mvv, Mds, Mdb, Mqn, Mwn, Mdsn,
         Npq, Nqr, Np, Nr, Nvq, Nwp, Nwr, Nstar, Nv, Nvw, Ndr, Nrn, Nvn, Ndrn) = pl.dim
        m, xg, yg, zg = pl.m, pl.xg, pl.yg, pl.zg
        Ix, Iy, Iz, Ixy, Iyz, Ixz = pl.inertia

        xprop, eu = prop(u, rps)  # eu = ε·u, the propeller factor times u
        uu = u * u
        pp, qq, rr = p * p, q * q, r * r

        # ---- hydrodynamic and control forces (RHS of A.2), dimensional coefficients
        X = (Xpp * pp + Xqq * qq + Xrr * rr + Xpr * p * r
             + Xwq * w * q + Xvp * v * p + Xvr * v * r
             + u * q * (Xqds * ds + Xqdb * db) + Xrdr * u * r * dr
             + Xvv * v * v + Xww * w * w + Xvdr * u * v * dr + u * w * (Xwds * ds + Xwdb * db)
             + uu * (Xdsds * ds * ds + Xdbdb * db * db + Xdrdr * dr * dr)
             + eu * (Xqdsn * q * ds + Xwdsn * w * ds + Xdsdsn * u * ds * ds)
             + xprop)
        Y = (Ypq * p * q + Yqr * q * r + Yp * u * p + Yr * u * r + Yvq * v * q + Ywp * w * p
             + Ywr * w * r + Ystar * uu + Yv * u * v + Yvw * v * w + Ydr * uu * dr
             + eu * (Yrn * r + Yvn * v + Ydrn * u * dr))
        Z = (Zpp * pp + Zpr * p * r + Zrr * rr + Zq * u * q + Zvp * v * p + Zvr * v * r
             + Zstar * uu + Zw * u * w + Zvv * v * v + uu * (Zds * ds + Zdb * db)
             + eu * (Zqn * q + Zwn * w + Zdsn * u * ds))
        K = (Kpq * p * q + Kqr * q * r + Kp * u * p + Kr * u * r + Kvq * v * q + Kwp * w * p
             + Kwr * w * r + Kstar * uu + Kv * u * v + Kvw * v * w + Kdr * uu * dr
             + eu * (Kpn * p + Kn * u))
        M = (Mpp * pp + Mpr * p * r + Mrr * rr + Mq * u * q + Mvp * v * p + Mvr * v * r
             + Mstar * uu + Mw * u * w + Mvv * v * v + uu * (Mds * ds + Mdb * db)
             + eu * (Mqn * q + Mwn * w + Mdsn * u * ds))
        N = (Npq * p * q + Nqr * q * r + Np * u * p + Nr * u * r + Nvq * v * q + Nwp * w * p
             + Nwr * w * r + Nstar * uu + Nv * u * v + Nvw * v * w + Ndr * uu * dr
             + eu * (Nrn * r + Nvn * v + Ndrn * u * dr))

        # ---- cross-flow drag, strip integral along the hull (A.2 Y_CRFL, Z_CRFL, M_CRFL,
        # N_CRFL). Local cross-flow (v + x r, w − x q); force per unit length
        # −rho/2 (Cdy h vx² + Cdz b wx²)/|U_cf| · (vx, wx). OCR: the thesis's strip terms carry
        # garbled signs and a Z_ww-based normalisation; the signs here follow from the moment
        # arm (M = −∫x dZ, N = ∫x dY) and the local heave velocity is w − x q everywhere.
        for xi, hy, bz in pl.strips:  # plain floats: ~4x faster than numpy for ~20 strips
            vx = v + xi * r
            wx = w - xi * q
            v2 = vx * vx
            w2 = wx * wx
            s2 = v2 + w2
            if abs(s2) > 1e-40:  # below, the strip force is nil (and the complex step safe)
                g = (hy * v2 + bz * w2) / sqrt(s2)
                Y -= g * vx
                Z -= g * wx
                M += xi * g * wx
                N -= xi * g * vx

        # ---- hydrostatics: weight at CG, buoyancy at CB
        sph, cph, sth, cth = sin(phi), cos(phi), sin(theta), cos(theta)
        wb = pl.w_minus_b
        mx, my, mz = pl.hs_moment  # (xG W − xB B, yG W − yB B, zG W − zB B)
        X -= wb * sth
        Y += wb * cth * sph
        Z += wb * cth * cph
        K += my * cth * cph - mz * cth * sph
        M -= mz * sth + mx * cth * cph
        N += mx * cth * sph + my * sth

        # ---- rigid-body velocity terms of the left-hand side, moved to the right.
        # OCR: A.2 surge reads "qv − rv"; the standard form is −v r + w q.
        X -= m * (-v * r + w * q - xg * (qq + rr) + yg * p * q + zg * p * r)
        Y -= m * (u * r - w * p + xg * p * q - yg * (pp + rr) + zg * q * r)
        Z -= m * (-u * q + v * p + xg * p * r + yg * q * r - zg * (pp + qq))
        K -= ((Iz - Iy) * q * r - p * q * Ixz + (rr - qq) * Iyz + p * r * Ixy
              + m * (yg * (-u * q + v * p) - zg * (u * r - w * p)))
        M -= ((Ix - Iz) * r * p - q * r * Ixy + (pp - rr) * Ixz + q * p * Iyz
              + m * (zg * (-v * r + w * q) - xg * (-u * q + v * p)))
        N -= ((Iy - Ix) * p * q - r * p * Iyz + (qq - pp) * Ixy + r * q * Ixz
              + m * (xg * (u * r - w * p) - yg * (-v * r + w * q)))

        # ---- accelerations: pre-inverted mass matrix
        F = (X, Y, Z, K, M, N)
        acc = [a0 * F[0] + a1 * F[1] + a2 * F[2] + a3 * F[3] + a4 * F[4] + a5 * F[5]
               for a0, a1, a2, a3, a4, a5 in pl.minv]

        # ---- kinematics (OCR: A.2's kinematic relations are garbled; standard Euler form)
        tth = sth / cth
        qs_rc = q * sph + r * cph
        spsi, cpsi = sin(psi), cos(psi)
        return [
            acc[0], acc[1], acc[2], acc[3], acc[4], acc[5],
            p + qs_rc * tth,
            q * cph - r * sph,
            u * cpsi * cth + v * (cpsi * sth * sph - spsi * cph)
            + w * (cpsi * sth * cph + spsi * sph),
            u * spsi * cth + v * (spsi * sth * sph + cpsi * cph)
            + w * (spsi * sth * cph - cpsi * sph),
            -u * sth + v * cth * sph + w * cth * cph,
            qs_rc / cth,
        ]

    return rhs


_UNSET = object()
_rhs_real = _make_rhs(math.sin, math.cos, math.sqrt, abs)
_rhs_complex = _make_rhs(cmath.sin, cmath.cos, cmath.sqrt, _cabs)


class Plant:
    """A vehicle compiled for fast evaluation: dimensional coefficients, inverse mass matrix."""

    def __init__(self, vehicle: Vehicle, *, kernel: bool = True,
                 environment: Environment | None = None) -> None:
        """`kernel=False`: this plant never uses the compiled kernel (the reference only).
        `environment`: a `finhil.plant.environment.Environment` (waves, current) its RK4 step
        integrates in (`finhil.plant.sea_plant`); None or inactive: calm water, as before."""
        self.vehicle = vehicle
        v = vehicle
        h = 0.5 * v.rho
        self.dim = tuple(h * v.length ** COEFFICIENTS[n].power * v.coefficients[n] for n in _ORDER)
        self.m = v.mass
        self.xg, self.yg, self.zg = v.cg
        self.inertia = (v.Ix, v.Iy, v.Iz, v.Ixy, v.Iyz, v.Ixz)
        self.mass_matrix = mass_matrix(v)
        self.minv = tuple(tuple(float(a) for a in row) for row in np.linalg.inv(self.mass_matrix))
        self.w_minus_b = v.weight - v.buoyancy
        self.hs_moment = tuple(g * v.weight - b * v.buoyancy for g, b in zip(v.cg, v.cb,
                                                                            strict=True))
        cf = v.crossflow
        xs = np.asarray(cf.x_m)
        wts = np.zeros_like(xs)  # trapezoid weights of the strip integral
        dx = np.diff(xs)
        wts[:-1] += dx / 2
        wts[1:] += dx / 2
        hy = h * cf.cdy * np.asarray(cf.height_m) * wts
        bz = h * cf.cdz * np.asarray(cf.breadth_m) * wts
        self.strips = tuple(zip(xs.tolist(), hy.tolist(), bz.tolist(), strict=True))
        self._prop_real = propulsion.make(v, math.sqrt, abs)
        self._prop_complex = propulsion.make(v, cmath.sqrt, _cabs)
        if not kernel:
            self._compiled = None
        self.sea = None  # the environment bound to this vehicle (sea_plant.SeaTables), or None
        if environment is not None and environment.active:
            self.sea = SeaTables(environment, vehicle, tuple(
                self.dim[_ORDER.index(n)] for n in ("Yv", "Zw", "Kv", "Mw", "Nv")))

    def compiled(self):
        """This plant in the compiled kernel (`finhil.plant.kernel.PlantKernel`: `rk4_step`
        and `f`, the same floats as the reference), or None where the kernel is not in use.
        Built at the first call."""
        k = self.__dict__.get("_compiled", _UNSET)
        if k is _UNSET:
            k = self._compiled = kernel.for_plant(self)
        return k

    def f(self, x: Sequence[float], controls: Sequence[float]) -> list[float]:
        """Time derivative of the 12-element state (floats)."""
        return _rhs_real(self, x, controls, self._prop_real)

    def f_complex(self, x: Sequence[complex], controls: Sequence[complex]) -> list[complex]:
        """Time derivative for complex arguments (complex-step differentiation)."""
        return _rhs_complex(self, x, controls, self._prop_complex)

    def propulsion(self, u: float, rps: float) -> tuple[float, float]:
        """Propulsion minus resistance (N) and ε·u at surge speed u and shaft rate rps."""
        return self._prop_real(u, rps)


def depth_rate(x: Sequence) -> float:
    """ż (eq. 2-14) from a state: −u sinθ + v cosθ sinφ + w cosθ cosφ."""
    u, v, w, phi, theta = x[0], x[1], x[2], x[6], x[7]
    return -u * math.sin(theta) + v * math.cos(theta) * math.sin(phi) + w * math.cos(theta) * (
        math.cos(phi))


def heading_rate(x: Sequence) -> float:
    """ψ̇ (eq. 2-13, with the standard q sinφ where the OCR reads q sinθ)."""
    q, r, phi, theta = x[4], x[5], x[6], x[7]
    return (q * math.sin(phi) + r * math.cos(phi)) / math.cos(theta)
