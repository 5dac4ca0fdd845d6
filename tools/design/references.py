"""The reference designs against section 2.5, before (the thesis's choices) and after (finhil's
reference choices, the defaults): the numbers of docs/reference-designs.md.

Why the thesis's choices miss 2.5 on this plant, in numbers: the slowest closed-loop pole is a
Kalman-filter pole that sits on a transmission zero of G_FOL = C(sI − A)⁻¹L next to the plant's
slow heave–pitch mode; the form of L (4-7, 4-8) fixes that zero whatever S_y, μ (ω0) or q, and
the filter's poles go to the zeros of G_FOL as μ falls. T's σmin crossover is low because the
thesis's S_y is rounded (4.3: "for numerical convenience") and q = 10 recovers G_KF only in part.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from finhil.defaults import PSI_ZDOT, R_THETA
from finhil.plant.vehicle import load
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design.analysis import analyse
from finhil.tools.design.point import (
    REFERENCE_CHOICES,
    THESIS_CHOICES,
    Design,
    DesignRequest,
    loop_crossover,
    run_design,
)
from finhil.tools.design.report import write_design
from finhil.tools.design.verify import run_check

CHOICES = {"thesis": THESIS_CHOICES, "reference": REFERENCE_CHOICES}
SCENARIOS = {PSI_ZDOT: ("nominal-small", "step-small"),
             R_THETA: ("nominal-small", "step-small-r-theta")}


def slowest(poles: np.ndarray) -> complex:
    """The pole closest to the imaginary axis."""
    return complex(poles[np.argmax(poles.real)])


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
        "linear_peak_fin_rate_deg_s": {
            f: max(st["peak_fin_rate_deg_s"][f] for st in a.steps.values())
            for f in ("stern", "rudder")},
    }


def designs(which: str) -> dict[str, Design]:
    """Both controllers designed with the named choices ("thesis" or "reference")."""
    v = load(None)
    return {c: run_design(v, DesignRequest(controller=c, **CHOICES[which]))
            for c in lt.CONTROLLERS}


def nonlinear_rows(which: str, work: Path) -> dict[str, list[dict]]:
    """Per controller: its scenarios run on the nonlinear bench (`verify.run_check`)."""
    out = {}
    for c in lt.CONTROLLERS:
        folder = work / which / c
        write_design(folder, DesignRequest(controller=c, **CHOICES[which]), None)
        out[c] = [run_check(folder / "design.json", sc, c, folder / sc) for sc in SCENARIOS[c]]
    return out
