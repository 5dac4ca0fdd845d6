"""The robustness of the turn feedforward's measured-rate path (issue 31): eq. 3-2 with it.

The `mixed` (and `measured`) feedforward reads the stern offset at the measured bearing rate, so
it closes a loop: in small signal the table is a gain k = dδs/dψ̇ (its local slope), the slew
limiter inactive, and the fin command becomes integrator + k·ψ̇ — the path enters between the
design model's command integrator and the servo lag (thesis eq. 4-2). The compensator sees a
plant G̃ₖ instead of G̃, and the design's robustness test (3-2, as `regions.robust_matrix` does
it) applies to that plant: σmax[(G̃ₖ − G)G⁻¹] ≤ σmin[I + T⁻¹] on the design's frequency grid,
with G, T the design.json's. `margin` is min over ω of σmin[I + T⁻¹]/σmax[E]: 3-2 holds iff
it is ≥ 1, and it is the largest factor E_pre may grow by before 3-2 fails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from finhil.plant.dynamics import Plant
from finhil.plant.linearize import linearize
from finhil.plant.trim import Trim
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design.feedforward import HeldTrim, trim_grid
from finhil.tools.design.point import FREQ, artifact_pitch_gain


@dataclass(frozen=True)
class CompiledDesign:
    """What 3-2 needs of a design.json: its scaled plant G, Sy, and T = G K on the grid."""

    controller: str
    plant: lt.Augmented
    Sy: np.ndarray
    G: np.ndarray  # regulator gain
    H: np.ndarray  # filter gain
    w: np.ndarray
    Tw: np.ndarray

    @property
    def K_A(self) -> np.ndarray:
        """The compensator's state matrix A − BG − HC (3-15)."""
        p = self.plant
        return p.A - p.B @ self.G - self.H @ p.C


def from_artifact(art: dict, w: np.ndarray = FREQ) -> CompiledDesign:
    """The design of a design.json (its A, B, C are the scaled design plant)."""
    p = lt.Augmented(np.array(art["A"]), np.array(art["B"]), np.array(art["C"]))
    G, H = np.array(art["G"]), np.array(art["H"])
    T = lt.loop_transfer(p, lt.compensator(p, G, H))
    return CompiledDesign(art["controller"], p, np.diag(art["Sy"]), G, H, w,
                          lt.freqresp(T.A, T.B, T.C, w))


def with_rate_path(plant: lt.Augmented, k: float, Sy: np.ndarray, tau_stern: float
                   ) -> lt.Augmented:
    """The augmented plant (scaled outputs) with the stern command += k·y₀ (y₀ the first output,
    physical units: ψ̇ or r in rad/s; k in rad of stern per rad/s): the servo lag's row of A
    gains (k/τ)·C₀ physical."""
    A = plant.A.copy()
    A[8, :] += (k / tau_stern) * Sy[0, 0] * plant.C[0, :]
    return lt.Augmented(A, plant.B, plant.C)


def margin_32(d: CompiledDesign, Gt: np.ndarray) -> float:
    """min over ω of σmin[I + T⁻¹]/σmax[(G̃ − G)G⁻¹]: 3-2 holds iff ≥ 1 (inf: G̃ = G)."""
    G = lt.freqresp(d.plant.A, d.plant.B, d.plant.C, d.w)
    emax = lt.sigma((Gt - G) @ np.linalg.inv(G))[:, 0]
    bound = lt.sigma(np.eye(2)[None] + np.linalg.inv(d.Tw))[:, -1]
    with np.errstate(divide="ignore"):
        return float(np.min(np.where(emax > 0, bound / np.maximum(emax, 1e-300), math.inf)))


def closed_loop_poles(d: CompiledDesign, node: lt.Augmented) -> np.ndarray:
    """Poles of the design's compensator on a node's plant (scaled outputs), regulation:
    ẋ = Ã x + B G ẑ, ẑ̇ = K_A ẑ − H C̃ x (`analysis.closed_loop` with the node's plant)."""
    Acl = np.block([[node.A, node.B @ d.G], [-d.H @ node.C, d.K_A]])
    return np.linalg.eigvals(Acl)


SCALES = np.logspace(0, 3, 301)  # the factors on k tried for the path's gain margin


def destabilizing_scale(d: CompiledDesign, g0: lt.Augmented, k: float, tau_stern: float,
                        scales: np.ndarray = SCALES) -> float:
    """The smallest factor on k (over `scales`, either sign: negative means −k) that makes the
    design's loop on plant g0 unstable — the path's gain margin (inf: none within `scales`,
    or k = 0; nan: the loop is unstable without the path)."""
    if np.max(closed_loop_poles(d, g0).real) >= 0:
        return math.nan
    if k == 0.0:
        return math.inf
    for s in scales:
        for sign in (1.0, -1.0):
            g = with_rate_path(g0, sign * s * k, d.Sy, tau_stern)
            if np.max(closed_loop_poles(d, g).real) >= 0:
                return float(sign * s)
    return math.inf


@dataclass(frozen=True)
class NodeCheck:
    """One node: where, the table's slope k there, and the loop without / with the path."""

    speed_mps: float
    rate_deg_s: float
    k: float  # rad of stern per rad/s of measured rate (= deg per deg/s)
    stern_deg: float  # the held trim's stern (the table's value before the fin limit)
    stable: tuple[bool, bool]  # without, with
    margin: tuple[float, float]  # eq. 3-2 margin without, with
    slowest: tuple[float, float]  # max real part of the closed-loop poles (rad/s)
    gain_margin: float  # factor on k that destabilizes (destabilizing_scale)

    @property
    def passes(self) -> tuple[bool, bool]:
        return (self.margin[0] >= 1.0, self.margin[1] >= 1.0)


def node_plant(plant: Plant, controller: str, t: HeldTrim, Sy: np.ndarray, tau: tuple[float, float],
               pitch_gain: float = 0.0) -> lt.Augmented:
    """The augmented plant (design's output scaling, its pitch loop) linearized at a held
    trim."""
    state = np.array([*t.state, 0.0, 0.0, 0.0, 0.0])
    ctl = np.array([t.stern_rad, 0.0, t.rudder_rad, t.rps])
    lin = linearize(plant, Trim(t.speed_mps, state, ctl, 0.0, "turn"))
    return lt.augment(lin, controller, *tau, pitch_gain).scaled(Sy)


def stern_slopes(grid: list[list[HeldTrim]], rates_rad_s: list[float], limit_rad: float
                 ) -> np.ndarray:
    """k per node (speed-major rows): d(stern)/d(rate) of the table (the held trim's stern held
    within the fin limit, as `feedforward.block` tabulates it), central differences inside,
    one-sided at the ends (numpy.gradient on the rate axis)."""
    if len(rates_rad_s) < 2:
        raise ValueError("the table's slope needs at least two bearing rates")
    st = np.clip([[t.stern_rad for t in row] for row in grid], -limit_rad, limit_rad)
    return np.gradient(st, np.asarray(rates_rad_s), axis=1)


def check(art: dict, vehicle, speeds_mps: list[float], rates_deg_s: list[float],
          k_scale: float = 1.0) -> tuple[NodeCheck, list[NodeCheck]]:
    """The design point (design.json's own plant, k of the table there) and every node of the
    speed × rate grid: stability, 3-2 margin and slowest pole without and with the path.
    k_scale multiplies every k (a failure injection: a steeper table)."""
    d = from_artifact(art)
    plant = Plant(vehicle)
    tau = (vehicle.fins["stern"].time_constant_s, vehicle.fins["rudder"].time_constant_s)
    lim = vehicle.fins["stern"].max_deflection_rad
    rates = [math.radians(r) for r in rates_deg_s]
    grid = trim_grid(plant, d.controller, list(speeds_mps), rates)
    ks = stern_slopes(grid, rates, lim) * k_scale
    nodes = []
    for i, row in enumerate(grid):
        for j, t in enumerate(row):
            g0 = node_plant(plant, d.controller, t, d.Sy, tau, artifact_pitch_gain(art))
            nodes.append(_assess(d, g0, float(ks[i, j]), t.speed_mps, rates_deg_s[j],
                                 math.degrees(t.stern_rad), tau[0]))
    dp = art["design_point"]
    r0 = next(iter(dp["trim_outputs"].values()))
    h = math.radians(0.1)
    near = trim_grid(plant, d.controller, [dp["speed_mps"]], [r0 - h, r0, r0 + h])[0]
    k0 = float(np.gradient(np.clip([t.stern_rad for t in near], -lim, lim), h)[1]) * k_scale
    at = _assess(d, d.plant, k0, dp["speed_mps"], math.degrees(r0),
                 math.degrees(dp["trim_fins"]["stern_rad"]), tau[0])
    return at, nodes


def _assess(d: CompiledDesign, g0: lt.Augmented, k: float, u: float, rate_deg_s: float,
            stern_deg: float, tau_stern: float) -> NodeCheck:
    gk = with_rate_path(g0, k, d.Sy, tau_stern)
    res = []
    for g in (g0, gk):
        poles = closed_loop_poles(d, g)
        slow = float(np.max(poles.real))
        res.append((slow < 0, margin_32(d, lt.freqresp(g.A, g.B, g.C, d.w)), slow))
    return NodeCheck(u, rate_deg_s, k, stern_deg, (res[0][0], res[1][0]),
                     (res[0][1], res[1][1]), (res[0][2], res[1][2]),
                     destabilizing_scale(d, g0, k, tau_stern))


def table_lines(at: NodeCheck, nodes: list[NodeCheck]) -> list[str]:
    """The markdown table: per node k, stable, 3-2 and margin, slowest pole, without → with."""
    def f(m: float) -> str:
        return "∞" if math.isinf(m) else "—" if math.isnan(m) else f"{m:.4g}"

    def yn(b: bool) -> str:
        return "yes" if b else "**no**"

    def cell(n: NodeCheck, where: str) -> str:
        return (f"| {where} | {n.rate_deg_s:+.2f} | {n.k:+.3f} | {yn(n.stable[0])} → "
                f"{yn(n.stable[1])} | {yn(n.passes[0])} → {yn(n.passes[1])} | "
                f"{f(n.margin[0])} → {f(n.margin[1])} | {n.slowest[0]:+.4f} → "
                f"{n.slowest[1]:+.4f} | {f(n.gain_margin)} |")
    out = ["| speed (m/s) | ψ̇ (°/s) | k (° stern per °/s) | stable | 3-2 holds | "
           "3-2 margin | slowest pole (rad/s) | path gain margin (× k) |",
           "|---|---|---|---|---|---|---|---|",
           cell(at, f"design point {at.speed_mps:.2f}")]
    out += [cell(n, f"{n.speed_mps:g}") for n in nodes]
    return out


def summary(nodes: list[NodeCheck]) -> dict:
    """Counts: nodes, stable and 3-2 without / with, and where the path breaks either."""
    return {"nodes": len(nodes),
            "stable": [sum(n.stable[i] for n in nodes) for i in (0, 1)],
            "passes": [sum(n.passes[i] for n in nodes) for i in (0, 1)],
            "broken": [(n.speed_mps, n.rate_deg_s) for n in nodes
                       if (n.passes[0] and not n.passes[1]) or (n.stable[0] and not n.stable[1])],
            "mended": [(n.speed_mps, n.rate_deg_s) for n in nodes
                       if not n.passes[0] and n.passes[1]]}


def failing_band(art: dict, k: float, tau_stern: float) -> tuple[float, float]:
    """The frequency band (rad/s) where 3-2 fails for the path alone at the design point."""
    d = from_artifact(art)
    g = with_rate_path(d.plant, k, d.Sy, tau_stern)
    G = lt.freqresp(d.plant.A, d.plant.B, d.plant.C, d.w)
    Gt = lt.freqresp(g.A, g.B, g.C, d.w)
    emax = lt.sigma((Gt - G) @ np.linalg.inv(G))[:, 0]
    bound = lt.sigma(np.eye(2)[None] + np.linalg.inv(d.Tw))[:, -1]
    bad = d.w[emax > bound]
    return (float(bad.min()), float(bad.max())) if len(bad) else (math.nan, math.nan)


def low_frequency_error(art: dict, k: float, tau_stern: float) -> np.ndarray:
    """|E_pre| entrywise (scaled outputs) of the path alone at the design point, at the
    design grid's lowest frequency: which output the error couples into which."""
    d = from_artifact(art)
    g = with_rate_path(d.plant, k, d.Sy, tau_stern)
    w = d.w[:1]
    G = lt.freqresp(d.plant.A, d.plant.B, d.plant.C, w)
    return np.abs(((lt.freqresp(g.A, g.B, g.C, w) - G) @ np.linalg.inv(G))[0])


def gain_margins(nodes: list[NodeCheck]) -> tuple[float, float]:
    """The smallest |factor| on k that destabilizes some node (stable without the path,
    k ≠ 0), and its sign: the grid's worst path gain margin."""
    gm = [n.gain_margin for n in nodes if math.isfinite(n.gain_margin)]
    return (min(abs(g) for g in gm), math.copysign(1.0, min(gm, key=abs))) if gm else (
        math.inf, 1.0)
