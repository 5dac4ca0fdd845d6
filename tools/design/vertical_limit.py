"""What any compensator of a simple form can do on the vertical channel alone (issue 27).

The stern → ż (ψ̇–ż) or stern → θ (r–θ) loop of a design's plant (lags, command integrator,
scaled output; the rudder's integrator, which the stern does not reach, left out), closed by
K(s) = k (s + z1)(s + z2) / ((s + p1)(s + p2)) with k set so that the loop crosses 1 at a chosen
frequency ω_c. Over a grid of zeros and poles: the settling (5 %) of the stepped vertical output
and of a stern-plane offset (5 % of its peak, the turn's pull into heave and pitch), the best the
grid gives for each ω_c. Not LQG/LTR and not a proof — a measure of how much of 2.5's 60 s the
plant's slow heave–pitch mode leaves to any loop that crosses over inside 0.07–0.1 rad/s
(docs/reference-designs.md, "The vertical channel alone").
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from finhil.plant.linearize import zoh
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design.analysis import first_settled
from finhil.tools.design.point import Design

ZEROS_RAD_S = tuple(float(z) for z in np.logspace(math.log10(0.004), math.log10(0.2), 12))
POLES_RAD_S = tuple(float(p) for p in np.logspace(math.log10(0.08), math.log10(3.0), 7))
#: the crossovers compared: 2.5's band (its bottom, middle and top) and twice its top
CROSSOVERS_RAD_S = (0.07, 0.085, 0.1, 0.2)
BAND = 0.05  # settled: within 5 % of the step (of the offset's peak) and stays
DT_S, WINDOW_S = 1.0, 400.0
W = np.logspace(-3, 0.5, 400)


@dataclass(frozen=True)
class Channel:
    """The vertical channel: ẋ = A x + B u + E d, y = C x (scaled output); u the stern
    integrator's rate, d a stern offset of 1 rad at the lag's input."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    E: np.ndarray


def channel(d: Design) -> Channel:
    """The design plant's stern → second-output channel, without the rudder's integrator."""
    p = d.plant
    rudder_cmd = lt.INTEGRATOR_STATES[1]
    keep = [i for i in range(p.A.shape[0]) if i != rudder_cmd]
    stern_act = lt.AUG_STATES.index("stern_act")
    E = np.zeros((p.A.shape[0], 1))
    E[stern_act, 0] = p.A[stern_act, lt.INTEGRATOR_STATES[0]]
    return Channel(p.A[np.ix_(keep, keep)], p.B[keep, :1], p.C[1:2, keep], E[keep])


def compensator(ch: Channel, zeros: tuple[float, float], poles: tuple[float, float],
                wc: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A_K, B_K, C_K, D_K) of k (s + z1)(s + z2)/((s + p1)(s + p2)), k signed so the loop is
    a negative feedback at low frequency and sized so |P K(jω_c)| = 1."""
    P = lt.freqresp(ch.A, ch.B, ch.C, np.array([1e-4, wc]))[:, 0, 0]
    sign = 1.0 if np.real(P[0] * 1j) > 0 else -1.0  # P ≈ a/s at low frequency: the sign of a
    shape = np.prod([1j * wc + z for z in zeros]) / np.prod([1j * wc + q for q in poles])
    k = sign / abs(P[1] * shape)
    return signal.tf2ss(k * np.poly([-z for z in zeros]), np.poly([-q for q in poles]))


def responses(ch: Channel, K: tuple[np.ndarray, ...]) -> dict | None:
    """The closed loop's crossover, slowest pole and settling times (s) of the unit step and of
    the stern offset; None if it is unstable."""
    Ak, Bk, Ck, Dk = K
    A, B, C = ch.A, ch.B, ch.C
    nk = Ak.shape[0]
    Acl = np.block([[A - B @ Dk @ C, B @ Ck], [-Bk @ C, Ak]])
    slowest = float(np.linalg.eigvals(Acl).real.max())
    if slowest >= -1e-6:
        return None
    Kw = lt.freqresp(Ak, Bk, Ck, W, Dk)[:, 0, 0]
    xc = lt.crossover(W, np.abs(lt.freqresp(A, B, C, W)[:, 0, 0] * Kw))
    n = Acl.shape[0]
    inputs = np.hstack([np.vstack([B @ Dk, Bk]), np.vstack([ch.E, np.zeros((nk, 1))])])
    Ad, Bd = zoh(Acl, inputs, DT_S)
    Ccl = np.hstack([C, np.zeros((1, nk))])[0]
    X = np.zeros((n, 2))
    Y = np.empty((round(WINDOW_S / DT_S), 2))
    for i in range(len(Y)):
        X = Ad @ X + Bd
        Y[i] = Ccl @ X
    return {"crossover_rad_s": xc, "slowest_pole_rad_s": slowest,
            "step_s": float(first_settled(Y[:, 0] - 1.0, BAND) * DT_S),
            "offset_s": float(first_settled(Y[:, 1], BAND * np.abs(Y[:, 1]).max()) * DT_S)}


def best(d: Design, wc: float, zeros: tuple[float, ...] = ZEROS_RAD_S,
         poles: tuple[float, ...] = POLES_RAD_S) -> dict:
    """Over the grid at crossover ω_c (the loop's last crossing within 2 % of it): the design
    with the least worst of the step and the offset settling ("both"), the one with the fastest
    offset settling ("offset"), and how many stable loops the grid held."""
    ch = channel(d)
    rows = []
    for z in itertools.combinations_with_replacement(zeros, 2):
        for q in itertools.combinations_with_replacement(poles, 2):
            r = responses(ch, compensator(ch, z, q, wc))
            if r is not None and abs(r["crossover_rad_s"] - wc) <= 0.02 * wc:
                rows.append({**r, "zeros": z, "poles": q})
    if not rows:
        return {"crossover_rad_s": wc, "stable": 0, "both": None, "offset": None}
    return {"crossover_rad_s": wc, "stable": len(rows),
            "both": min(rows, key=lambda r: (max(r["step_s"], r["offset_s"]), r["offset_s"])),
            "offset": min(rows, key=lambda r: (r["offset_s"], r["step_s"]))}
