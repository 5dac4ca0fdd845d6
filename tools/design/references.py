"""The reference designs against section 2.5, before (the thesis's choices) and after (finhil's
reference choices, the defaults): the numbers of docs/reference-designs.md.

Why the thesis's choices miss 2.5 on this plant, in numbers: the slowest closed-loop pole is a
Kalman-filter pole that sits on a transmission zero of G_FOL = C(sI − A)⁻¹L next to the plant's
slow heave–pitch mode; the form of L (4-7, 4-8) fixes that zero whatever S_y, μ (ω0) or q, and
the filter's poles go to the zeros of G_FOL as μ falls. T's σmin crossover is low because the
thesis's S_y is rounded (4.3: "for numerical convenience") and q = 10 recovers G_KF only in part.

`DEPARTURES` and `departure_row`: the filter's L departed along the slow mode (noise on it, or L
shifted along it), the numbers of the doc's "slow filter pole" section: neither frees the pole
without costing 2.5's crossover band or the stepped outputs' settling.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from finhil.defaults import PSI_ZDOT, R_THETA
from finhil.plant.linearize import zoh
from finhil.plant.vehicle import load
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design.analysis import analyse, closed_loop, first_settled
from finhil.tools.design.choice_sets import CHOICE_SETS, NO_PITCH_LOOP
from finhil.tools.design.point import (
    Design,
    DesignRequest,
    choices_for,
    loop_crossover,
    run_design,
)
from finhil.tools.design.report import write_design
from finhil.tools.design.verify import run_check

#: the choice sets compared, in the doc's order (before first): the thesis's, the reference
#: procedure without the pitch loop (the thesis's structure), the reference (the defaults, with
#: it) and settling-first (no pitch loop, noise on the fin-command integrators, per controller)
WHICH = ("thesis", NO_PITCH_LOOP, *(w for w in CHOICE_SETS if w not in ("thesis", NO_PITCH_LOOP)))
#: the designs the slow-mode studies depart from: the reference procedure on the thesis's
#: structure (no pitch loop), where the slow heave–pitch mode stays in the closed loop
STRUCTURE = NO_PITCH_LOOP
SCENARIOS = {PSI_ZDOT: ("nominal-small", "step-small"),
             R_THETA: ("nominal-small", "step-small-r-theta")}


def slowest(poles: np.ndarray) -> complex:
    """The pole closest to the imaginary axis."""
    return complex(poles[np.argmax(poles.real)])


#: the fin offset of `fin_offset_settling`: a steady stern-plane offset of 0.5°, the size of the
#: turn's pull into heave and pitch on the nonlinear bench (step-small's ż error peaks at
#: 0.056 m/s, 7× what the linear model's own coupling gives)
FIN_OFFSET_RAD = math.radians(0.5)
OFFSET_BAND = 0.05  # settled: within 5 % of the output's peak deviation, and stays
OFFSET_WINDOW_S, OFFSET_DT_S = 600.0, 0.5


def fin_offset_settling(d: Design) -> dict[str, float]:
    """Per output, the linear closed loop's settling after a step offset of the stern plane (a
    disturbance at the plant input, where the turn's coupling acts): the time after which the
    output stays within OFFSET_BAND of its peak deviation (inf: not within the window)."""
    Acl, _ = closed_loop(d)
    n = Acl.shape[0]
    E = np.zeros((n, 1))
    E[8, 0] = d.plant.A[8, 10] * FIN_OFFSET_RAD  # the stern lag's input, as the command's
    Ad, Bd = zoh(Acl, E, OFFSET_DT_S)
    bd = Bd[:, 0]
    x, Y = np.zeros(n), []
    for _ in range(round(OFFSET_WINDOW_S / OFFSET_DT_S)):
        x = Ad @ x + bd
        Y.append(d.aug.C @ x[:12])
    Y = np.abs(np.array(Y))
    out = {}
    for i, o in enumerate(d.outputs):  # Y[k] is at (k + 1)·dt; 0 where the offset does not reach
        out[o] = float(first_settled(Y[:, i], OFFSET_BAND * Y[:, i].max()) * OFFSET_DT_S)
    return out


def linear_row(d: Design) -> dict:
    """One design's section-2.5 numbers from the linear model (SI)."""
    a = analyse(d)
    p = d.plant
    T = loop_crossover(d.T.A, d.T.B, d.T.C, d.w)
    filt = np.linalg.eigvals(p.A - d.H @ p.C)
    reg = np.linalg.eigvals(p.A - p.B @ d.G)
    cl = np.concatenate([filt, reg])
    zfol = lt.transmission_zeros(p.A, d.L, p.C)
    s = slowest(cl)
    single = {o: a.steps[o] for o in d.outputs}
    return {
        "controller": d.request.controller, "mu": d.mu, "q": d.q,
        "Sy": [float(x) for x in np.diag(d.Sy)],
        "T_crossover_max_rad_s": T["max"], "T_crossover_min_rad_s": T["min"],
        "slowest_pole_rad_s": s.real,
        "slowest_is_filter_pole": bool(np.min(np.abs(filt - s)) < 1e-9),
        "slowest_time_constant_s": -1.0 / s.real,
        "nearest_fol_zero_rad_s": complex(zfol[np.argmin(np.abs(zfol - s))]).real,
        "robust_3_2_everywhere": math.isinf(a.robust_up_to_rad_s),
        "linear_settling_s": {o: st["settling_time_s"][o] for o, st in single.items()},
        "linear_settling_both_s": dict(a.steps["both"]["settling_time_s"]),
        "fin_offset_settling_s": fin_offset_settling(d),
        "linear_peak_fin_rate_deg_s": {
            f: max(st["peak_fin_rate_deg_s"][f] for st in a.steps.values())
            for f in ("stern", "rudder")},
    }


def designs(which: str) -> dict[str, Design]:
    """Both controllers designed with the named choices (one of `WHICH`)."""
    v = load(None)
    return {c: run_design(v, DesignRequest(controller=c, **choices_for(which, c)))
            for c in lt.CONTROLLERS}


def nonlinear_rows(which: str, work: Path) -> dict[str, list[dict]]:
    """Per controller: its scenarios run on the nonlinear bench (`verify.run_check`)."""
    out = {}
    for c in lt.CONTROLLERS:
        folder = work / which / c
        write_design(folder, DesignRequest(controller=c, **choices_for(which, c)), None)
        out[c] = [run_check(folder / "design.json", sc, c, folder / sc) for sc in SCENARIOS[c]]
    return out


# ------------------------------------------------------- the slow mode: departures tried (27.3)

#: the departures from L of 4-7/4-8 tried on the slow heave–pitch mode (v its right eigenvector,
#: w its left one, so wᵀL is how much of the filter's fictitious noise reaches the mode):
#: ("noise", ε): Θ = LLᵀ + ε‖L‖²vvᵀ (an extra column of L along v); ("shift", a1, a2):
#: L + v(a1·wᵀL + a2·n)ᵀ, n ⟂ wᵀL of the same length (the mode's share of L scaled and turned);
#: (2, 3)/(2, −4) are the best of a grid (a1 −2…12, a2 −12…12) with σ(G_FOL) tied within 2×.
DEPARTURES = {PSI_ZDOT: (("noise", 0.1), ("noise", 1.0), ("shift", 1.0, 0.0),
                         ("shift", 3.0, 0.0), ("shift", 3.0, 2.0)),
              R_THETA: (("noise", 0.1), ("noise", 1.0), ("shift", 1.0, 0.0),
                        ("shift", 3.0, 0.0), ("shift", 2.0, -4.0))}
#: the same shift along each of the three slow modes at once (a1, a2 per mode, SLOW_MODES_RAD_S's
#: order): the best a Nelder–Mead search found for the slowest filter pole with σ(G_FOL) tied
#: within 2× (6 starts, rounded to 0.01)
ALL_SLOW_MODES = {PSI_ZDOT: ("shift", (2.98, -0.87, -0.42), (6.46, 0.02, 0.61)),
                  R_THETA: ("shift", (-4.08, -1.24, 0.36), (-7.42, -0.41, -0.67))}
#: the filter's FARE solved with a prescribed degree of stability α (A + αI for A, so every
#: filter pole lies left of −α) and μ scaled by the third number (a larger μ lowers the
#: crossover the shift raises): ("stability", α, μ factor); (0.03, 3) is the largest α of a grid
#: (α 0.03–0.05 by 0.005, μ × 1, 3, 10, 30, 100) with both of T's crossovers inside 0.07–0.1
#: for both controllers, (0.05, 1) the fastest settling of the stepped outputs
STABILITY_DEPARTURES = (("stability", 0.02, 1.0), ("stability", 0.03, 1.0),
                        ("stability", 0.03, 3.0), ("stability", 0.05, 1.0),
                        ("stability", 0.05, 30.0))
#: A10's three slow eigenvalues (heave–pitch −0.0133: Table 2-4's −0.01331; then surge–heave)
SLOW_MODES_RAD_S = (-0.0133, -0.0442, -0.0592)


def slow_mode(A: np.ndarray, near: float = SLOW_MODES_RAD_S[0]
              ) -> tuple[complex, np.ndarray, np.ndarray]:
    """The eigenvalue of A nearest `near`, its right and left eigenvectors (wᵀv = 1)."""
    lam, V = np.linalg.eig(A)
    k = int(np.argmin(np.abs(lam - near)))
    return complex(lam[k]), np.real(V[:, k]), np.real(np.linalg.inv(V)[k])


def departed_L(d: Design, kind: tuple) -> np.ndarray:
    """The filter's input matrix of one DEPARTURES or ALL_SLOW_MODES entry (3 columns for
    "noise"; a "shift" whose a1, a2 are tuples shifts along that many of SLOW_MODES_RAD_S)."""
    if kind[0] == "noise":
        _, v, _ = slow_mode(d.plant.A)
        return np.hstack([d.L, math.sqrt(kind[1]) * np.linalg.norm(d.L) * v[:, None]])
    a1s, a2s = (np.atleast_1d(kind[1]), np.atleast_1d(kind[2]))
    L = d.L.copy()
    for near, a1, a2 in zip(SLOW_MODES_RAD_S, a1s, a2s, strict=False):
        _, v, w = slow_mode(d.plant.A, near)
        wl = w @ d.L
        L += np.outer(v, a1 * wl + a2 * np.array([-wl[1], wl[0]]))
    return L


def departed(d: Design, kind: tuple) -> Design:
    """`d` with its filter re-solved for a departed L (μ again for ω0 from the shaped columns;
    G, q unchanged: the regulator does not move the filter's poles), or for a prescribed degree
    of stability (STABILITY_DEPARTURES: the design's own noise, μ scaled). Its `L` keeps the two
    shaped columns (design.json's), its H is the departed filter's."""
    p = d.plant
    if kind[0] == "stability":
        L, mu = d.filter_noise, d.mu * kind[2]
        Sigma, H = lt.kalman_gain(p, L, mu, alpha=kind[1])
    else:
        L = departed_L(d, kind)
        mu = lt.mu_for_crossover(p, L[:, :2], d.request.crossover_rad_s)
        Sigma, H = lt.kalman_gain(p, L, mu)
    K = lt.compensator(p, d.G, H)
    return dataclasses.replace(d, L=L[:, :2], mu=mu, Sigma=Sigma, H=H, K=K,
                               T=lt.loop_transfer(p, K))


def departure_row(d: Design, kind: tuple | None) -> dict:
    """`linear_row` of `d` (departed by `kind`, if given), with the slowest filter pole and the
    greatest σmax/σmin of G_FOL over 0.005–0.3 rad/s."""
    e = d if kind is None else departed(d, kind)
    p = e.plant
    s = lt.sigma(lt.freqresp(p.A, e.L, p.C, e.w))
    band = (e.w > 0.005) & (e.w < 0.3)
    return {**linear_row(e), "departure": kind,
            "fol_separation": float((s[:, 0] / s[:, -1])[band].max()),
            "slowest_filter_pole": slowest(np.linalg.eigvals(p.A - e.H @ p.C))}


def departure_nonlinear_rows(work: Path) -> dict[tuple, dict]:
    """Per (controller, departure): its step scenario (SCENARIOS' last) run on the nonlinear
    bench (`verify.run_check`) with design.json's H from DEPARTURES' last (farthest-reaching)
    entry and from ALL_SLOW_MODES."""
    out = {}
    for c, d in designs(STRUCTURE).items():
        for i, kind in enumerate((DEPARTURES[c][-1], ALL_SLOW_MODES[c])):
            folder = work / "departed" / c / str(i)
            folder.mkdir(parents=True, exist_ok=True)
            art = departed(d, kind).artifact()
            (folder / "design.json").write_text(json.dumps(art, indent=1, allow_nan=False)
                                                + "\n")
            sc = SCENARIOS[c][-1]
            out[(c, kind)] = run_check(folder / "design.json", sc, c, folder / sc)
    return out


# ------------------------------------------------------------ the pitch loop: the gain (27.3)

#: the pitch-loop gains compared (rad of stern per rad of θ): 0 is the thesis's structure
#: (`no-pitch-loop`), PITCH_GAIN the reference designs'
PITCH_GAINS = (0.0, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)


def pitch_loop_designs(controller: str) -> dict[float, Design]:
    """The reference procedure at each of PITCH_GAINS for one controller."""
    v = load(None)
    base = choices_for("reference", controller)
    return {k: run_design(v, DesignRequest(controller=controller, **{**base, "pitch_gain": k}))
            for k in PITCH_GAINS}


def plant_slowest_mode(d: Design) -> float:
    """The slowest pole of the design plant with its lags and the pitch loop, without the
    integrators (max real part of A10's eigenvalues)."""
    return float(np.linalg.eigvals(d.aug.A[:10, :10]).real.max())


def pitch_loop_nonlinear_rows(work: Path) -> dict[tuple[str, float], dict]:
    """Per (controller, gain): its step scenario (SCENARIOS' last) on the nonlinear bench."""
    out = {}
    for c in lt.CONTROLLERS:
        for k, d in pitch_loop_designs(c).items():
            folder = work / "pitch" / c / f"{k:g}"
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "design.json").write_text(json.dumps(d.artifact(), indent=1,
                                                           allow_nan=False) + "\n")
            sc = SCENARIOS[c][-1]
            out[(c, k)] = run_check(folder / "design.json", sc, c, folder / sc)
    return out
