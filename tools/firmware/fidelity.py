"""Fidelity of the fixed-point firmware against its float64 discrete reference (issue 5 §5).

Open loop: the same error sequences (random within the error limits, and scenario-shaped
steps and ramps) into both; closed loop: both driving the discretized linear design plant
through a command scenario. Differences are reported in output LSB and in degrees (fin
commands), and relative to the command (outputs).
"""

from __future__ import annotations

import math

import numpy as np

from finhil.firmware_sim.compensator import Compensator
from finhil.firmware_sim.image import FIN_ORDER, Image
from finhil.tools.firmware.build import plant_discrete
from finhil.tools.firmware.float_reference import FloatCompensator


def _counts(e: np.ndarray, img: Image) -> tuple[int, int]:
    return round(float(e[0]) * 2**img.qe), round(float(e[1]) * 2**img.qe)


def open_loop(img: Image, steps: int = 6000, seed: int = 1) -> dict:
    """Max and RMS fin-command difference, fixed against float, for two input families."""
    rng = np.random.default_rng(seed)
    emax = np.array(img.emax) * 2.0**-img.qe
    t = np.arange(steps) * (1.0 / img.rate_hz)
    families = {
        # small random errors: the loop near its operating point (1 % of the error range)
        "random": rng.uniform(-0.01, 0.01, (steps, 2)) * emax,
        # scenario-shaped: ramps to plateaus and back, as an operator would command
        "scenario": np.stack([0.05 * emax[0] * np.clip(np.sin(2 * np.pi * t / 200), -0.5, 0.5),
                              0.05 * emax[1] * np.sign(np.sin(2 * np.pi * t / 150 + 1))], 1),
    }
    lsb = 2.0**-img.qout
    out = {}
    for name, E in families.items():
        fx, fl = Compensator(img), FloatCompensator(img)
        diff = np.empty((steps, 2))
        for k in range(steps):
            ec = _counts(E[k], img)
            a = np.array(fx.step(*ec)) * lsb
            b = fl.step(np.array(ec) * 2.0**-img.qe)  # the same quantized input into both
            diff[k] = a - b
        out[name] = {"max_lsb": float(np.abs(diff).max() / lsb),
                     "rms_lsb": float(np.sqrt(np.mean(diff**2)) / lsb),
                     "max_deg": float(np.degrees(np.abs(diff).max())),
                     "steps": steps}
    return out


def closed_loop(img: Image, art: dict, duration_s: float = 400.0) -> dict:
    """Both compensators in the linear closed loop on a command scenario: the largest
    difference of each output relative to its largest command, and of each fin command."""
    T = 1.0 / img.rate_hz
    Pp, Gp, Cp = plant_discrete(art, T)
    Sy = np.array(art["Sy"])
    trim = np.array([art["design_point"]["trim_fins"][f"{f}_rad"] for f in FIN_ORDER])
    n = round(duration_s / T)
    names = art["outputs"]
    size = {"psidot": math.radians(0.5), "zdot": 0.3, "r": math.radians(0.5),
            "theta": math.radians(2.0)}
    r = np.zeros((n, 2))  # physical command deviations: channel 1 at 10 s, channel 2 at 150 s
    r[int(10 / T):, 0] = size[names[0]]
    r[int(150 / T):, 1] = size[names[1]]
    r[int(280 / T):, 0] = 0.0
    results = {}
    traces = {}
    for kind in ("fixed", "float"):
        comp = Compensator(img) if kind == "fixed" else FloatCompensator(img)
        x = np.zeros(len(Pp))
        Y, U = np.empty((n, 2)), np.empty((n, 2))
        for k in range(n):
            y = Cp @ x  # scaled outputs (deviations)
            e = r[k] / Sy - y
            if kind == "fixed":
                cmd = np.array(comp.step(*_counts(e, img))) * 2.0**-img.qout
            else:
                cmd = comp.step(np.array(_counts(e, img)) * 2.0**-img.qe)
            x = Pp @ x + Gp @ (cmd - trim)
            Y[k] = y * Sy
            U[k] = cmd
        traces[kind] = (Y, U)
    (Yf, Uf), (Yr, Ur) = traces["fixed"], traces["float"]
    for i, name in enumerate(names):
        results[name] = {"max_diff": float(np.abs(Yf[:, i] - Yr[:, i]).max()),
                         "command": size[name],
                         "max_diff_percent_of_command": float(
                             np.abs(Yf[:, i] - Yr[:, i]).max() / size[name] * 100)}
    lsb = 2.0**-img.qout
    for i, fin in enumerate(FIN_ORDER):
        d = Uf[:, i] - Ur[:, i]
        results[f"{fin}_command"] = {"max_lsb": float(np.abs(d).max() / lsb),
                                     "rms_lsb": float(np.sqrt(np.mean(d**2)) / lsb),
                                     "max_deg": float(np.degrees(np.abs(d).max()))}
    return results
