"""The firmware image builder's numerics: discretize, realize, bound, quantize (bench side,
floats allowed here; the firmware itself is integer-only).

The firmware's compensator is the model-based compensator K(s) followed by the command-channel
integrators (thesis Figs 4-1, 5-1): ẑ̇ = A_K ẑ + H e, ċmd = G ẑ, with e = Sy⁻¹(r − y). Its exact
zero-order-hold discretization at period T splits into

    z[k+1]   = Φ z[k] + Γ e[k]                        (12 compensator states)
    cmd[k+1] = cmd[k] + C z[k] + D e[k]               (2 integrators: the fin commands)

and the 12-state part is then put in a realization chosen by measurement (`compare`): the
quantized closed-loop poles of each candidate against the float ones. States are scaled so that
each one's worst-case magnitude — the l1 norm of its impulse response from the error times the
largest error the firmware accepts — is the same, and Q formats follow from those bounds.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from finhil.defaults import RATE_HZ
from finhil.firmware_sim.fixed_point import INT32_MAX, to_q
from finhil.firmware_sim.image import (
    FIN_ORDER,
    FORMAT,
    FORMS,
    OUTPUT_SIGNALS,
    VERSION,
    period_us_of,
    seal,
)
from finhil.firmware_sim.pitch_loop import REFERENCE_TAU_S, integer_gain, reference_weight
from finhil.plant.linearize import zoh
from finhil.plant.vehicle import VEHICLE_DIR

# The largest |output| the firmware accepts per channel (SI); the error input saturates at
# Sy⁻¹·(2·range) so the bounds below hold by construction. ψ̇ and r: 0.2 rad/s (11.5 °/s, beyond
# any turn this boat makes); ż: 5 m/s; θ: 0.5 rad.
OUTPUT_RANGE = {"psidot": 0.2, "r": 0.2, "zdot": 5.0, "theta": 0.5}
UPDATES = ("shift", "delta")


@dataclass
class Discrete:
    """The exact ZOH discretization of compensator + integrators, original coordinates."""

    T: float
    Phi: np.ndarray  # 12×12
    Gamma: np.ndarray  # 12×2
    C: np.ndarray  # 2×12: integrator increment from the states
    D: np.ndarray  # 2×2: integrator increment from the error


def continuous_compensator(art: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A_K = A − BG − HC, H, G from a design artifact (design.json)."""
    A, B, C, H, G = (np.array(art[k], dtype=float) for k in ("A", "B", "C", "H", "G"))
    return A - B @ G - H @ C, H, G


def discretize(art: dict, T: float) -> Discrete:
    """Exact ZOH of [[A_K, 0], [G, 0]], [H; 0] at period T (e held over the period)."""
    AK, H, G = continuous_compensator(art)
    n, m = AK.shape[0], H.shape[1]
    Ac = np.zeros((n + 2, n + 2))
    Ac[:n, :n] = AK
    Ac[n:, :n] = G
    Bc = np.vstack([H, np.zeros((2, m))])
    Phi_c, Gam_c = zoh(Ac, Bc, T)
    return Discrete(T, Phi_c[:n, :n], Gam_c[:n], Phi_c[n:, :n], Gam_c[n:])


DEFAULT_RATE_HZ = RATE_HZ  # the firmware's control rate unless a build asks for another


def default_rate_hz(art: dict) -> tuple[float, str]:
    """DEFAULT_RATE_HZ, justified against the compensator's fastest pole (and the thesis's
    30 kn boat)."""
    AK, _, _ = continuous_compensator(art)
    fastest = float(np.abs(np.linalg.eigvals(AK)).max())
    rate = float(DEFAULT_RATE_HZ)
    why = (f"fastest compensator pole |s| = {fastest:.3g} rad/s: at {rate:g} Hz that is "
           f"{fastest / (2 * math.pi * rate) * 100:.2g} % of the sample rate ({fastest / rate:.2g} "
           "rad per sample), well inside the range where ZOH keeps the design's phase; the "
           "crossover (0.07–0.09 rad/s) is 700× below the Nyquist frequency")
    return rate, why


# ------------------------------------------------------------------------ realizations


def _modal_transform(Phi: np.ndarray) -> np.ndarray:
    """Real modal form: T with T⁻¹ Φ T block-diagonal (1×1 real, 2×2 [[σ, ω], [−ω, σ]])."""
    ev, V = np.linalg.eig(Phi)
    order = np.lexsort((ev.imag, -np.abs(ev)))
    cols, done = [], set()
    for i in order:
        if i in done:
            continue
        if abs(ev[i].imag) < 1e-12:
            cols.append(np.real(V[:, i]))
            done.add(i)
        else:
            j = next(k for k in order if k not in done and k != i
                     and abs(ev[k] - np.conj(ev[i])) < 1e-9 * max(1.0, abs(ev[i])))
            v = V[:, i] if ev[i].imag > 0 else V[:, j]
            cols += [np.real(v), np.imag(v)]
            done |= {i, j}
    return np.array(cols).T


def _balanced_transform(Phi: np.ndarray, Gamma: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Square-root balancing: controllability and observability Gramians equal and diagonal."""
    Wc = linalg.solve_discrete_lyapunov(Phi, Gamma @ Gamma.T)
    Wo = linalg.solve_discrete_lyapunov(Phi.T, C.T @ C)
    Lc = linalg.cholesky(Wc + 1e-300 * np.eye(len(Phi)), lower=True)
    Lo = linalg.cholesky(Wo + 1e-300 * np.eye(len(Phi)), lower=True)
    _U, s, Vt = linalg.svd(Lo.T @ Lc)
    return Lc @ Vt.T @ np.diag(s**-0.5)


def transform(disc: Discrete, form: str) -> np.ndarray:
    """State transform T (z = T z̃) of a realization."""
    if form == "direct":
        return np.eye(len(disc.Phi))
    if form == "modal":
        return _modal_transform(disc.Phi)
    if form == "balanced":
        return _balanced_transform(disc.Phi, disc.Gamma, disc.C)
    raise ValueError(f"unknown realization {form!r}")


def l1_bounds(Phi: np.ndarray, Gamma: np.ndarray, C: np.ndarray, D: np.ndarray,
              emax: np.ndarray, tol: float = 1e-13) -> tuple[np.ndarray, np.ndarray]:
    """Worst-case |z_i| and |Δcmd_i| for any error sequence with |e_k| ≤ emax_k.

    The l1 norm of each impulse response (Σ_n |(Φⁿ Γ)_ik|, and of C Φⁿ Γ plus |D|) times emax
    is the exact worst case of a stable linear system over bounded inputs.
    """
    n = len(Phi)
    h = Gamma.copy()
    zb = np.zeros(n)
    db = np.abs(D) @ emax
    for _ in range(200_000):
        zb += np.abs(h) @ emax
        db += np.abs(C @ h) @ emax
        h = Phi @ h
        if np.abs(h).max() < tol * max(1.0, zb.max()):
            break
    else:
        raise ValueError("the compensator's impulse response does not decay: not stable")
    return zb, db


ACC_LIMIT = 2**62  # every int64 accumulator is proved to stay below this (one bit of margin)
STATE_MAX = 2**31  # the states saturate at int32; bounds use the saturation limit, not the l1 bound


@dataclass
class Realization:
    """A scaled realization in floats, with its fixed-point formats and integer coefficients.

    Fixed-point layout: states z̃ in Q(qx), errors e in Q(qe), fin commands in Q(qcmd). Row i of
    the state update has its own block exponent qA[i] (coefficients of Φ, or of Φ − I for the
    delta form, in Q(qA[i])), its accumulator is in Q(qA[i] + qx), and the error terms (Γ in
    Q(qB[i])) enter it shifted left by sB[i] = qA[i] + qx − qB[i] − qe ≥ 0. The same for the
    integrator rows with qC, qD, sD. Each row's accumulator bound
    2^31·Σ|coef| + 2^s·Σ|Bq|·Emax is below ACC_LIMIT.
    """

    form: str
    update: str  # "shift": z⁺ = Φz + Γe; "delta": z⁺ = z + (Φ − I)z + Γe
    Phi: np.ndarray
    Gamma: np.ndarray
    C: np.ndarray
    D: np.ndarray
    qx: int
    qe: int
    qcmd: int
    qA: list[int]
    qB: list[int]
    qC: list[int]
    qD: list[int]
    Aq: list[list[int]]
    Bq: list[list[int]]
    Cq: list[list[int]]
    Dq: list[list[int]]
    emax_counts: list[int]
    state_bound: np.ndarray  # worst-case |z̃_i| in real units (1.0 after scaling)
    cmd_step_bound: np.ndarray  # worst-case |Δcmd| per period from the error, rad
    acc_bound_bits: float  # log2 of the largest accumulator bound over all rows

    @property
    def sB(self) -> list[int]:
        return [a + self.qx - b - self.qe for a, b in zip(self.qA, self.qB, strict=True)]

    @property
    def sD(self) -> list[int]:
        return [c + self.qx - d - self.qe for c, d in zip(self.qC, self.qD, strict=True)]

    def quantized(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The real matrices the integer coefficients stand for (Φ, Γ, C, D)."""
        rowscale = lambda M, q: np.array(M, dtype=float) * (2.0 ** -np.array(q, float))[:, None]  # noqa: E731
        A = rowscale(self.Aq, self.qA)
        if self.update == "delta":
            A = A + np.eye(len(A))
        return (A, rowscale(self.Bq, self.qB), rowscale(self.Cq, self.qC),
                rowscale(self.Dq, self.qD))


def _row_exponent(row: np.ndarray, bits: int) -> int:
    """Largest q with max|row|·2^q ≤ 2^(bits−1) − 1 (a row's block exponent)."""
    top = float(np.abs(row).max())
    if top == 0.0:
        return 0
    return math.floor(math.log2((2 ** (bits - 1) - 1) / top))


def _fit_rows(A: np.ndarray, B: np.ndarray, qx: int, qe: int, emax_counts: np.ndarray,
              bits: int) -> tuple[list[int], list[int], list[list[int]], list[list[int]], float]:
    """Per-row exponents and integer coefficients with a proved accumulator bound."""
    qA, qB, Aq, Bq, worst = [], [], [], [], 0.0
    for i in range(A.shape[0]):
        qa = min(_row_exponent(A[i], bits), 62)
        while True:
            qb = min(_row_exponent(B[i], bits), qa + qx - qe)
            arow = [to_q(float(v), qa) for v in A[i]]
            brow = [to_q(float(v), qb) for v in B[i]]
            shift = qa + qx - qb - qe
            bound = STATE_MAX * sum(abs(a) for a in arow) + (2**shift) * sum(
                abs(b) * int(e) for b, e in zip(brow, emax_counts, strict=True))
            if bound < ACC_LIMIT:
                break
            qa -= 1
        qA.append(qa)
        qB.append(qb)
        Aq.append(arow)
        Bq.append(brow)
        worst = max(worst, math.log2(max(bound, 1)))
    return qA, qB, Aq, Bq, worst


def realize(disc: Discrete, form: str, update: str, emax: np.ndarray, cmd_limit: np.ndarray,
            bits: int = 32) -> Realization:
    """Scale a realization, choose Q formats from proved bounds, and quantize to `bits`."""
    Tm = transform(disc, form)
    Ti = np.linalg.inv(Tm)
    Phi, Gam, C = Ti @ disc.Phi @ Tm, Ti @ disc.Gamma, disc.C @ Tm
    zb, _ = l1_bounds(Phi, Gam, C, disc.D, emax)
    S = np.diag(zb)  # scale each state by its bound: |z̃_i| ≤ 1
    Si = np.diag(1.0 / zb)
    Phi, Gam, C = Si @ Phi @ S, Si @ Gam, C @ S
    zb2, db = l1_bounds(Phi, Gam, C, disc.D, emax)
    qx = 29  # |z̃| ≤ 1 → 2^29 of the 2^31 range: 4× headroom
    qe = 29 - math.ceil(math.log2(float(emax.max())))
    qcmd = 30 - math.ceil(math.log2(float(cmd_limit.max())))
    emax_counts = np.array([to_q(float(e), qe) for e in emax])
    A = Phi - np.eye(len(Phi)) if update == "delta" else Phi
    qA, qB, Aq, Bq, wa = _fit_rows(A, Gam, qx, qe, emax_counts, bits)
    qC, qD, Cq, Dq, wc = _fit_rows(C, disc.D, qx, qe, emax_counts, bits)
    return Realization(form, update, Phi, Gam, C, disc.D.copy(), qx, qe, qcmd, qA, qB, qC, qD,
                       Aq, Bq, Cq, Dq, [int(e) for e in emax_counts], zb2, db, max(wa, wc))


# ---------------------------------------------------------------- closed-loop comparison


def plant_discrete(art: dict, T: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The design plant without its integrators (8 states + 2 lags) driven by the fin commands,
    ZOH at T, with the scaled outputs: (Φp, Γp, Cp)."""
    A, C = np.array(art["A"]), np.array(art["C"])
    A10, Btau, C10 = A[:10, :10], A[:10, 10:12], C[:, :10]
    Phi, Gam = zoh(A10, Btau, T)
    return Phi, Gam, C10


def closed_loop_matrix(plant: tuple, Phi, Gam, C, D) -> np.ndarray:
    """Discrete linear closed loop (no limits) in [x_p, z, cmd], the firmware's convention: at
    step k it reads e[k] = −Cp x_p[k], outputs cmd[k+1] at once, the plant holds it for [k, k+1)."""
    Pp, Gp, Cp = plant
    n_p, n_z = len(Pp), len(Phi)
    # cmd⁺ = cmd + C z − D Cp x_p ; z⁺ = Φ z − Γ Cp x_p ; x_p⁺ = Pp x_p + Gp cmd⁺
    M = np.zeros((n_p + n_z + 2, n_p + n_z + 2))
    cmd_row = np.hstack([-D @ Cp, C, np.eye(2)])
    M[n_p + n_z:, :] = cmd_row
    M[n_p:n_p + n_z, :n_p] = -Gam @ Cp
    M[n_p:n_p + n_z, n_p:n_p + n_z] = Phi
    M[:n_p, :] = Gp @ cmd_row
    M[:n_p, :n_p] += Pp
    return M


def pole_error(ref: np.ndarray, got: np.ndarray) -> float:
    """Largest relative pole displacement |Δz|/|1 − z| after optimal pairing (near z = 1 the
    distance to 1 is what sets the time constant)."""
    # deferred: scipy.optimize, only when outputs are matched to signals
    from scipy.optimize import linear_sum_assignment

    cost = np.abs(ref[:, None] - got[None, :])
    r, c = linear_sum_assignment(cost)
    return float(np.max(np.abs(ref[r] - got[c]) / np.maximum(np.abs(1 - ref[r]), 1e-300)))


def compare(art: dict, T: float, emax: np.ndarray, cmd_limit: np.ndarray,
            bits_list: tuple[int, ...] = (32, 20, 16)) -> list[dict]:
    """Every (realization, update) at each coefficient word length: quantized compensator and
    closed-loop pole error against the float design, and whether the quantized loop is stable.
    Also the direct-form polynomial (characteristic polynomial coefficients) for reference."""
    disc = discretize(art, T)
    plant = plant_discrete(art, T)
    ref_cl = np.linalg.eigvals(closed_loop_matrix(plant, disc.Phi, disc.Gamma, disc.C, disc.D))
    ref_k = np.linalg.eigvals(disc.Phi)
    rows = []
    for bits in bits_list:
        for form in FORMS:
            for update in UPDATES:
                r = realize(disc, form, update, emax, cmd_limit, bits)
                P, G, C, D = r.quantized()
                cl = np.linalg.eigvals(closed_loop_matrix(plant, P, G, C, D))
                rows.append({"form": form, "update": update, "bits": bits,
                             "compensator_pole_error": pole_error(ref_k, np.linalg.eigvals(P)),
                             "closed_loop_pole_error": pole_error(ref_cl, cl),
                             "closed_loop_stable": bool(np.abs(cl).max() < 1.0),
                             "nonzeros": int(np.count_nonzero(r.Aq) + np.count_nonzero(r.Bq)
                                             + np.count_nonzero(r.Cq) + np.count_nonzero(r.Dq))})
        coeffs = np.poly(disc.Phi)
        qp = _row_exponent(coeffs, bits)
        cq = np.array([to_q(float(c), qp) for c in coeffs], dtype=float) * 2.0**-qp
        rows.append({"form": "polynomial", "update": "shift", "bits": bits,
                     "compensator_pole_error": pole_error(ref_k, np.roots(cq)),
                     "closed_loop_pole_error": math.nan, "closed_loop_stable": None,
                     "nonzeros": len(coeffs)})
    return rows


def sensitivity(rows: list[dict], form: str, update: str) -> float:
    """Geometric mean of the closed-loop pole error at the reduced word lengths (< 32 bits):
    how fast a realization degrades as coefficients lose bits. At 32 bits every state-space
    form sits at the eigenvalue solver's noise (~1e-6 relative), so it cannot rank them."""
    errs = [r["closed_loop_pole_error"] for r in rows
            if r["form"] == form and r["update"] == update and r["bits"] < 32]
    return float(np.exp(np.mean(np.log(np.maximum(errs, 1e-300))))) if errs else math.nan


def choose(rows: list[dict]) -> tuple[str, str]:
    """The cheapest realization (fewest nonzero coefficients: step time) whose sensitivity is
    within 2× of the best, among those stable at every word length and accurate at 32 bits."""
    cands = {(r["form"], r["update"]) for r in rows if r["form"] != "polynomial"}
    bad = {(r["form"], r["update"]) for r in rows if r["form"] != "polynomial" and (
        not r["closed_loop_stable"] or (r["bits"] == 32 and r["closed_loop_pole_error"] > 1e-4))}
    cands -= bad
    sens = {c: sensitivity(rows, *c) for c in cands}
    best = min(sens.values())
    cost = {(r["form"], r["update"]): r["nonzeros"] for r in rows if r["bits"] == 32}
    near = [c for c in cands if sens[c] <= 2 * best]
    return min(near, key=lambda c: (cost[c], sens[c]))


def coefficient_limit_ok(r: Realization) -> bool:
    """Every coefficient fits the symmetric int32 range."""
    return all(abs(v) <= INT32_MAX for M in (r.Aq, r.Bq, r.Cq, r.Dq) for row in M for v in row)


# ------------------------------------------------------------------------------- the image

# Where the firmware reads each controlled output: firmware_sim.image.OUTPUT_SIGNALS.
FIN_STATUS_SIGNALS = {"stern": "SternAngle", "rudder": "RudderAngle", "sail": "SailAngle"}
FIN_CMD_SIGNALS = {"stern": "Stern", "rudder": "Rudder", "sail": "Sail"}


def io_block(outputs: list[str], Sy: np.ndarray, qe: int, qcmd: int) -> dict:
    """The integer I/O of the firmware, from the DBC: per controlled output the signal it reads
    and the fixed-point multiplier taking (command − measured) in that signal's raw counts to the
    scaled error e = Sy⁻¹(r − y) in Q(qe): e = round((cmd − y)·mult / 2^shift). And the shift
    taking FIN_STATUS's angle counts to the integrators' Q(qcmd), for bumpless re-arm."""
    # deferred: bus.codec parses the DBC with cantools
    from finhil.bus.codec import database

    db = database()
    outs = []
    for k, name in enumerate(outputs):
        msg, sig = OUTPUT_SIGNALS[name]
        scale = db.get_message_by_name(msg).get_signal_by_name(sig).scale
        K = scale / Sy[k] * 2.0**qe  # error counts per raw count
        shift = math.floor(math.log2(2.0**30 / K))
        outs.append({"name": name, "message": msg, "signal": sig, "mult": round(K * 2**shift),
                     "shift": shift, "lsb": scale})
    st = db.get_message_by_name("FIN_STATUS").get_signal_by_name("SternAngle").scale
    q_status = round(-math.log2(st))
    return {"outputs": outs, "fin_status": {"message": "FIN_STATUS",
                                            "signals": FIN_STATUS_SIGNALS,
                                            "shift_to_cmd": qcmd - q_status},
            "fin_cmd": {"message": "FIN_CMD", "signals": FIN_CMD_SIGNALS}}


def pitch_loop_block(pl: dict, outputs: list[str], trim_outputs: dict, qcmd: int,
                     period_s: float) -> dict:
    """The image's `pitch_loop` (`firmware_sim.pitch_loop`) from design.json's: the stern on
    the attitude sensor's θ, the trim and the gain in that signal's raw counts (the DBC's), and
    the reference θ_ref per command count of each output about its trim."""
    # deferred: bus.codec parses the DBC with cantools
    from finhil.bus.codec import signal_layout

    msg, sig = OUTPUT_SIGNALS[pl["state"]]
    lsb = signal_layout(msg, sig).scale
    mult, shift = integer_gain(pl["gain_rad_per_rad"], lsb, qcmd)
    ref = []
    for o, m in zip(outputs, pl["reference_rad_per_output"], strict=True):
        o_lsb = signal_layout(*OUTPUT_SIGNALS[o]).scale
        rm, rs = integer_gain(m, o_lsb / lsb, 0)
        ref.append({"output": o, "rad_per_unit": m, "trim_counts": round(trim_outputs[o] / o_lsb),
                    "mult": rm, "shift": rs})
    return {"fin": pl["fin"], "message": msg, "signal": sig,
            "gain_rad_per_rad": pl["gain_rad_per_rad"], "trim_counts": round(pl["trim_rad"] / lsb),
            "mult": mult, "shift": shift, "reference": ref,
            "reference_tau_s": REFERENCE_TAU_S, "reference_weight": reference_weight(period_s)}


def output_q_from_dbc() -> int:
    """The fin commands leave the firmware as the raw values of FIN_CMD's signals: their Q
    format is the DBC's scale (a power of two), so the DBC stays the one definition."""
    # deferred: bus.codec parses the DBC with cantools
    from finhil.bus.codec import database

    m = database().get_message_by_name("FIN_CMD")
    scales = {m.get_signal_by_name(s).scale for s in ("Stern", "Rudder", "Sail")}
    if len(scales) != 1:
        raise ValueError("FIN_CMD's fin signals must share one scale")
    scale = scales.pop()
    q = -math.log2(scale)
    if abs(q - round(q)) > 1e-12 or m.get_signal_by_name("Stern").offset != 0:
        raise ValueError(f"FIN_CMD scale {scale} is not a power of two with zero offset")
    return round(q)


def vehicle_record(name: str, sha256: str, path: str | None = None) -> dict:
    """The vehicle as a design or an image records it: its name and the sha256 of its bytes,
    and its path only when it is not the shipped vehicle of that name (a shipped one is found
    by name), so the record — and the image's CRC — is the same in every checkout."""
    shipped = VEHICLE_DIR / f"{name}.toml"
    if path is None or ("/" not in name and shipped.is_file()
                        and hashlib.sha256(shipped.read_bytes()).hexdigest() == sha256):
        return {"name": name, "sha256": sha256}
    return {"name": name, "sha256": sha256, "path": path}


def build_image(art: dict, design_sha256: str, rate_hz: int, fins: dict) -> tuple[dict, dict]:
    """The sealed image (dict) and the build report (dict) for a design artifact.

    `fins`: per fin ("stern", "rudder") the vehicle's max_deflection_rad and rate_limit_rad_s.
    """
    T = 1.0 / rate_hz
    Sy = np.array(art["Sy"], dtype=float)
    outs = art["outputs"]
    emax = 2.0 * np.array([OUTPUT_RANGE[o] for o in outs]) / Sy  # |r − y| ≤ 2·range
    limit = np.array([fins[f]["max_deflection_rad"] for f in FIN_ORDER])
    rows = compare(art, T, emax, limit)
    form, update = choose(rows)
    disc = discretize(art, T)
    r = realize(disc, form, update, emax, limit)
    if not coefficient_limit_ok(r):
        raise ValueError("a coefficient does not fit int32 (builder bug)")
    trim = art["design_point"]["trim_fins"]
    qout = output_q_from_dbc()
    if qout > r.qcmd - 8:
        raise ValueError(f"the integrators (Q{r.qcmd}) need at least 8 guard bits over the "
                         f"output (Q{qout})")
    fin_block = {}
    for i, f in enumerate(FIN_ORDER):
        fin_block[f] = {
            "limit_counts": math.floor(limit[i] * 2**r.qcmd),
            "slew_counts": math.floor(fins[f]["rate_limit_rad_s"] * T * 2**r.qcmd),
            "trim_counts": to_q(trim[f"{f}_rad"], r.qcmd),
            "max_deflection_rad": float(limit[i]),
            "rate_limit_rad_s": float(fins[f]["rate_limit_rad_s"]),
        }
    image = {
        "format": FORMAT,
        "version": VERSION,
        "controller": art["controller"],
        "rate_hz": int(rate_hz),
        "period_us": period_us_of(rate_hz),
        "design": {"sha256": design_sha256, "vehicle": vehicle_record(**art["vehicle"]),
                   "finhil_version": art.get("finhil_version", "")},
        "design_point": {"trim_fins_rad": trim,
                         "trim_outputs": art["design_point"]["trim_outputs"],
                         "speed_mps": art["design_point"]["speed_mps"]},
        "scaling": {"outputs": outs, "output_units": art.get("output_units", []),
                    "Sy": Sy.tolist(), "note": "error e = Sy⁻¹ (command − measured)"},
        "q": {"x": r.qx, "e": r.qe, "cmd": r.qcmd, "out": qout, "A": r.qA, "B": r.qB,
              "C": r.qC, "D": r.qD},
        "error_limit_counts": r.emax_counts,
        "io": io_block(outs, Sy, r.qe, r.qcmd),
        "fins": fin_block,
        "compensator": {"form": form, "update": update, "A": r.Aq, "B": r.Bq, "C": r.Cq,
                        "D": r.Dq, "states": len(r.Aq), "integrators": 2},
        "float_reference": {"Phi": r.Phi.tolist(), "Gamma": r.Gamma.tolist(),
                            "C": r.C.tolist(), "D": r.D.tolist()},
        **({"pitch_loop": pitch_loop_block(art["pitch_loop"], outs,
                                           art["design_point"]["trim_outputs"], r.qcmd,
                                           period_us_of(rate_hz) / 1e6)}
           if "pitch_loop" in art else {}),
    }
    image = seal(image)
    # the report: what was measured to choose, and what the chosen one gives
    plant = plant_discrete(art, T)
    P, G, C, D = r.quantized()
    cl_q = np.linalg.eigvals(closed_loop_matrix(plant, P, G, C, D))
    cl_f = np.linalg.eigvals(closed_loop_matrix(plant, r.Phi, r.Gamma, r.C, r.D))
    order_f = np.argsort(-np.abs(cl_f))
    pairs = []
    for zf in cl_f[order_f]:
        k = int(np.argmin(np.abs(cl_q - zf)))
        pairs.append((complex(zf), complex(cl_q[k])))
    _rate, why = default_rate_hz(art)
    report = {
        "rate_hz": rate_hz, "rate_justification": why,
        "discretization": "exact zero-order hold of K(s) and the integrators (e held over T)",
        "comparison": rows, "chosen": {"form": form, "update": update,
                                       "sensitivity": sensitivity(rows, form, update)},
        "closed_loop_poles": [{"float": [z.real, z.imag], "quantized": [w.real, w.imag],
                               "relative_error": abs(w - z) / max(abs(1 - z), 1e-300)}
                              for z, w in pairs],
        "state_bound": r.state_bound.tolist(),
        "state_range": 2.0 ** (31 - r.qx),
        "cmd_step_bound_rad": r.cmd_step_bound.tolist(),
        "accumulator_bound_bits": r.acc_bound_bits,
        "error_limit": emax.tolist(),
        "lsb_deg": {"fin_command_output": math.degrees(2.0**-qout),
                    "integrator": math.degrees(2.0**-r.qcmd)},
    }
    return image, report
