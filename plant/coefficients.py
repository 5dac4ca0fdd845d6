"""The Gertler–Hagen hydrodynamic coefficients the plant knows: name, equation, scaling, term.

This table is the one definition of which coefficients a vehicle file must give and how each is
made dimensional: a prime (non-dimensional) coefficient ``C'`` becomes ``rho/2 * L**power * C'``,
and multiplies the velocity product named in ``term``. The equations of motion in
``plant.dynamics`` use exactly these names; ``tests/test_dynamics.py`` checks that every one of
them changes the right-hand side, so none is listed here and forgotten there.

Naming follows the NSRDC 2510 / Gertler–Hagen convention of the thesis's Appendix A.2 as used by
Healey & Lienard (1993): ``Xqq`` multiplies q², ``Zds`` multiplies u²·δs, a trailing ``n``
marks a propeller-dependent term multiplied by the propulsion model's factor ε (the thesis's
(η − 1)), ``dot`` marks an added-mass term (acceleration), ``star`` a constant u² term.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Coefficient:
    """One hydrodynamic coefficient: which equation, its power of L, and its velocity product."""

    name: str
    equation: str  # X Y Z K M N
    power: int  # dimensional value = rho/2 * L**power * prime value
    term: str  # the product it multiplies (documentation; the code in dynamics.py is the truth)


def _c(name: str, power: int, term: str) -> Coefficient:
    return Coefficient(name, name[0], power, term)


_TABLE: tuple[Coefficient, ...] = (
    # ---- surge X (force: velocity products L², velocity×rate L³, rate products L⁴)
    _c("Xudot", 3, "u̇"),
    _c("Xpp", 4, "p²"),
    _c("Xqq", 4, "q²"),
    _c("Xrr", 4, "r²"),
    _c("Xpr", 4, "p·r"),
    _c("Xwq", 3, "w·q"),
    _c("Xvp", 3, "v·p"),
    _c("Xvr", 3, "v·r"),
    _c("Xqds", 3, "u·q·δs"),
    _c("Xqdb", 3, "u·q·δb"),
    _c("Xrdr", 3, "u·r·δr"),
    _c("Xvv", 2, "v²"),
    _c("Xww", 2, "w²"),
    _c("Xvdr", 2, "u·v·δr"),
    _c("Xwds", 2, "u·w·δs"),
    _c("Xwdb", 2, "u·w·δb"),
    _c("Xdsds", 2, "u²·δs²"),
    _c("Xdbdb", 2, "u²·δb²"),
    _c("Xdrdr", 2, "u²·δr²"),
    _c("Xqdsn", 3, "ε·u·q·δs"),
    _c("Xwdsn", 2, "ε·u·w·δs"),
    _c("Xdsdsn", 2, "ε·u²·δs²"),
    # ---- sway Y
    _c("Yvdot", 3, "v̇"),
    _c("Ypdot", 4, "ṗ"),
    _c("Yrdot", 4, "ṙ"),
    _c("Ypq", 4, "p·q"),
    _c("Yqr", 4, "q·r"),
    _c("Yp", 3, "u·p"),
    _c("Yr", 3, "u·r"),
    _c("Yvq", 3, "v·q"),
    _c("Ywp", 3, "w·p"),
    _c("Ywr", 3, "w·r"),
    _c("Ystar", 2, "u²"),
    _c("Yv", 2, "u·v"),
    _c("Yvw", 2, "v·w"),
    _c("Ydr", 2, "u²·δr"),
    _c("Yrn", 3, "ε·u·r"),
    _c("Yvn", 2, "ε·u·v"),
    _c("Ydrn", 2, "ε·u²·δr"),
    # ---- heave Z
    _c("Zwdot", 3, "ẇ"),
    _c("Zqdot", 4, "q̇"),
    _c("Zpp", 4, "p²"),
    _c("Zpr", 4, "p·r"),
    _c("Zrr", 4, "r²"),
    _c("Zq", 3, "u·q"),
    _c("Zvp", 3, "v·p"),
    _c("Zvr", 3, "v·r"),
    _c("Zstar", 2, "u²"),
    _c("Zw", 2, "u·w"),
    _c("Zvv", 2, "v²"),
    _c("Zds", 2, "u²·δs"),
    _c("Zdb", 2, "u²·δb"),
    _c("Zqn", 3, "ε·u·q"),
    _c("Zwn", 2, "ε·u·w"),
    _c("Zdsn", 2, "ε·u²·δs"),
    # ---- roll K (moment: one more power of L)
    _c("Kpdot", 5, "ṗ"),
    _c("Krdot", 5, "ṙ"),
    _c("Kvdot", 4, "v̇"),
    _c("Kpq", 5, "p·q"),
    _c("Kqr", 5, "q·r"),
    _c("Kp", 4, "u·p"),
    _c("Kr", 4, "u·r"),
    _c("Kvq", 4, "v·q"),
    _c("Kwp", 4, "w·p"),
    _c("Kwr", 4, "w·r"),
    _c("Kstar", 3, "u² (propeller torque reaction and other constant roll moment)"),
    _c("Kv", 3, "u·v"),
    _c("Kvw", 3, "v·w"),
    _c("Kdr", 3, "u²·δr"),
    _c("Kpn", 4, "ε·u·p"),
    _c("Kn", 3, "ε·u² (propeller torque change with loading)"),
    # ---- pitch M
    _c("Mqdot", 5, "q̇"),
    _c("Mwdot", 4, "ẇ"),
    _c("Mpp", 5, "p²"),
    _c("Mpr", 5, "p·r"),
    _c("Mrr", 5, "r²"),
    _c("Mq", 4, "u·q"),
    _c("Mvp", 4, "v·p"),
    _c("Mvr", 4, "v·r"),
    _c("Mstar", 3, "u²"),
    _c("Mw", 3, "u·w"),
    _c("Mvv", 3, "v²"),
    _c("Mds", 3, "u²·δs"),
    _c("Mdb", 3, "u²·δb"),
    _c("Mqn", 4, "ε·u·q"),
    _c("Mwn", 3, "ε·u·w"),
    _c("Mdsn", 3, "ε·u²·δs"),
    # ---- yaw N
    _c("Nrdot", 5, "ṙ"),
    _c("Npdot", 5, "ṗ"),
    _c("Nvdot", 4, "v̇"),
    _c("Npq", 5, "p·q"),
    _c("Nqr", 5, "q·r"),
    _c("Np", 4, "u·p"),
    _c("Nr", 4, "u·r"),
    _c("Nvq", 4, "v·q"),
    _c("Nwp", 4, "w·p"),
    _c("Nwr", 4, "w·r"),
    _c("Nstar", 3, "u²"),
    _c("Nv", 3, "u·v"),
    _c("Nvw", 3, "v·w"),
    _c("Ndr", 3, "u²·δr"),
    _c("Nrn", 4, "ε·u·r"),
    _c("Nvn", 3, "ε·u·v"),
    _c("Ndrn", 3, "ε·u²·δr"),
)

COEFFICIENTS: dict[str, Coefficient] = {c.name: c for c in _TABLE}
NAMES: tuple[str, ...] = tuple(c.name for c in _TABLE)

# Added-mass coefficients: they multiply accelerations and go into the mass matrix.
ADDED_MASS: tuple[str, ...] = tuple(n for n in NAMES if n.endswith("dot"))
