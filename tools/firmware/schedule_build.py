"""The scheduled image: several designs of one controller as gain sets of one integer
compensator (`firmware_sim.schedule`), bench side (floats allowed here).

Every set is realized in the designs' own coordinates (the estimated 12-state augmented plant,
the same physical meaning for every design: that is what lets the states carry over at a switch
and the coefficients blend) with the delta update, each state scaled by the largest of its l1
worst-case bounds over the sets, so |z̃| ≤ 1 for every set alone. Q formats and row exponents are
common: each row's exponent comes from the elementwise largest coefficient over the sets, so its
int64 accumulator bound holds for every set and every blend of them (a blend lies between its
corners). The image's own compensator block is the default set (the design point's), so every
tool that reads a single design reads that one.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from finhil.firmware_sim.fixed_point import INT32_MAX, to_q
from finhil.firmware_sim.image import FIN_ORDER, SCHEDULED_FORM, seal
from finhil.firmware_sim.schedule_axis import MODES, reciprocal
from finhil.tools.firmware.build import (
    OUTPUT_RANGE,
    OUTPUT_SIGNALS,
    _fit_rows,
    build_image,
    closed_loop_matrix,
    discretize,
    l1_bounds,
    plant_discrete,
    pole_error,
)

SPEED_SIGNAL = ("SENS_SPEED", "U")  # the speed log: u through the water
HYSTERESIS_FRACTION = 0.15  # of the narrowest interval of an axis: the switching band


def _axis(message: str, signal: str, values: list[float], hysteresis_fraction: float) -> dict:
    # deferred: bus.codec parses the DBC with cantools
    from finhil.bus.codec import signal_layout

    sig = signal_layout(message, signal)
    breaks = [round(v / sig.scale) for v in values]
    if any(b >= c for b, c in itertools.pairwise(breaks)):
        raise ValueError(f"the {message}.{signal} breakpoints are not ascending in counts")
    gaps = [c - b for b, c in itertools.pairwise(breaks)]
    hyst = math.floor(hysteresis_fraction * min(gaps)) if gaps else 0
    return {"message": message, "signal": signal, "breaks": breaks,
            "recip": [reciprocal(d) for d in gaps], "hysteresis": hyst,
            "values_si": list(values)}


def common_realization(arts: list[dict], T: float, emax: np.ndarray,
                       cmd_limit: np.ndarray) -> dict:
    """Every set scaled alike, with common Q formats and row exponents, quantized."""
    discs = [discretize(a, T) for a in arts]
    bounds = np.array([l1_bounds(d.Phi, d.Gamma, d.C, d.D, emax)[0] for d in discs])
    zb = bounds.max(axis=0)
    S, Si = np.diag(zb), np.diag(1.0 / zb)
    scaled = [(Si @ d.Phi @ S, Si @ d.Gamma, d.C @ S, d.D) for d in discs]
    n = len(zb)
    qx = 29
    qe = 29 - math.ceil(math.log2(float(emax.max())))
    qcmd = 30 - math.ceil(math.log2(float(cmd_limit.max())))
    emax_counts = np.array([to_q(float(e), qe) for e in emax])
    Amax = np.max([np.abs(P - np.eye(n)) for P, _G, _C, _D in scaled], axis=0)
    Bmax = np.max([np.abs(G) for _P, G, _C, _D in scaled], axis=0)
    Cmax = np.max([np.abs(C) for _P, _G, C, _D in scaled], axis=0)
    Dmax = np.max([np.abs(D) for _P, _G, _C, D in scaled], axis=0)
    qA, qB, _a, _b, wa = _fit_rows(Amax, Bmax, qx, qe, emax_counts, 32)
    qC, qD, _c, _d, wc = _fit_rows(Cmax, Dmax, qx, qe, emax_counts, 32)

    def quant(M: np.ndarray, q: list[int]) -> list[list[int]]:
        return [[to_q(float(v), q[i]) for v in row] for i, row in enumerate(M)]

    sets = [{"A": quant(P - np.eye(n), qA), "B": quant(G, qB), "C": quant(C, qC),
             "D": quant(D, qD)} for P, G, C, D in scaled]
    for s in sets:
        if any(abs(v) > INT32_MAX for M in s.values() for row in M for v in row):
            raise ValueError("a coefficient does not fit int32 (builder bug)")
    return {"sets": sets, "scaled": scaled, "qx": qx, "qe": qe, "qcmd": qcmd, "qA": qA,
            "qB": qB, "qC": qC, "qD": qD, "emax_counts": [int(e) for e in emax_counts],
            "acc_bound_bits": max(wa, wc), "state_scale": zb.tolist()}


def quantized_stability(arts: list[dict], real: dict, T: float) -> list[dict]:
    """Per set: the quantized closed loop with its own design plant, stable or not, and its
    largest pole displacement against the float loop."""
    out = []
    for art, s, (P, G, C, D) in zip(arts, real["sets"], real["scaled"], strict=True):
        plant = plant_discrete(art, T)
        sc = lambda M, q: np.array(M, float) * (2.0 ** -np.array(q, float))[:, None]  # noqa: E731
        Pq = sc(s["A"], real["qA"]) + np.eye(len(P))
        cl_q = np.linalg.eigvals(closed_loop_matrix(plant, Pq, sc(s["B"], real["qB"]),
                                                    sc(s["C"], real["qC"]),
                                                    sc(s["D"], real["qD"])))
        cl_f = np.linalg.eigvals(closed_loop_matrix(plant, P, G, C, D))
        out.append({"stable": bool(np.abs(cl_q).max() < 1.0),
                    "pole_error": pole_error(cl_f, cl_q)})
    return out


def build_scheduled(arts: list[dict], shas: list[str], speeds_mps: list[float],
                    rates_rad_s: list[float], default: int, mode: str, rate_hz: int,
                    fins: dict, points: list[dict],
                    hysteresis_fraction: float = HYSTERESIS_FRACTION) -> tuple[dict, dict]:
    """The sealed scheduled image and its build report. `arts` in grid order (speed-major)
    over `speeds_mps` × `rates_rad_s`; `default` the set the image starts with."""
    if mode not in MODES:
        raise ValueError(f"unknown schedule mode {mode!r}")
    if len(arts) != len(speeds_mps) * len(rates_rad_s):
        raise ValueError("one design per grid node")
    ctl = {a["controller"] for a in arts}
    if len(ctl) != 1 or any(not np.allclose(a["Sy"], arts[0]["Sy"]) for a in arts):
        raise ValueError("a scheduled image holds designs of one controller and one scaling")
    if len({a.get("pitch_loop", {}).get("gain_rad_per_rad") for a in arts}) != 1:
        raise ValueError("a scheduled image holds designs of one pitch loop (the firmware adds "
                         "one; each set's A must close that one)")
    T = 1.0 / rate_hz
    Sy = np.array(arts[0]["Sy"], dtype=float)
    outs = arts[0]["outputs"]
    emax = 2.0 * np.array([OUTPUT_RANGE[o] for o in outs]) / Sy
    limit = np.array([fins[f]["max_deflection_rad"] for f in FIN_ORDER])
    image, report = build_image(arts[default], shas[default], rate_hz, fins)
    real = common_realization(arts, T, emax, limit)
    if (real["qe"], real["qcmd"]) != (image["q"]["e"], image["q"]["cmd"]):
        raise ValueError("the scheduled realization's Q formats differ from the single "
                         "design's (builder bug)")
    P, G, C, D = real["scaled"][default]
    image = {k: v for k, v in image.items() if k != "crc32"}
    image["q"] = {**image["q"], "x": real["qx"], "A": real["qA"], "B": real["qB"],
                  "C": real["qC"], "D": real["qD"]}
    image["error_limit_counts"] = real["emax_counts"]
    d = real["sets"][default]
    image["compensator"] = {"form": SCHEDULED_FORM, "update": "delta", **d,
                            "states": len(d["A"]), "integrators": 2}
    image["float_reference"] = {"Phi": P.tolist(), "Gamma": G.tolist(), "C": C.tolist(),
                                "D": D.tolist()}
    rate_sig = OUTPUT_SIGNALS[outs[0]]
    image["schedule"] = {
        "mode": mode,
        "speed": _axis(*SPEED_SIGNAL, list(speeds_mps), hysteresis_fraction),
        "rate": _axis(*rate_sig, list(rates_rad_s), hysteresis_fraction),
        "sets": real["sets"], "default_set": default, "points": points,
        "design_sha256": shas,
        "note": ("gain sets in the designs' coordinates, delta update, common Q formats; "
                 "scheduled on the speed log and the bearing rate (raw counts)"),
    }
    image = seal(image)
    stab = quantized_stability(arts, real, T)
    report = {"mode": mode, "sets": len(arts), "state_scale": real["state_scale"],
              "accumulator_bound_bits": real["acc_bound_bits"], "sets_quantized": stab,
              "single_design_build": {k: report[k] for k in ("chosen", "accumulator_bound_bits")}}
    return image, report
