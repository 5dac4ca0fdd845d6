"""The analysis of a design (thesis 3.3, 4.1–4.3, 5.3): zeros, robustness, recovery, steps.

Every figure of the report and the `finhil design --json` summary is computed here, as plain
numbers; `finhil.tools.design.report` only draws and writes them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from finhil.defaults import PSI_ZDOT, R_THETA
from finhil.firmware_sim.pitch_loop import REFERENCE_TAU_S
from finhil.plant.linearize import zoh
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design.point import Design, design_point, loop_crossover

STEP_DURATION_S = 300.0
STEP_DT_S = 0.1
SETTLING_BAND = 0.02  # settling: within 2 % of the step for good
SPEC_SETTLING_S = 60.0  # thesis 2.5: settling within 50–60 s
# Step sizes (deviations from the design point), in the outputs' SI units.
STEPS = {
    PSI_ZDOT: {"psidot": math.radians(0.5), "zdot": 0.3},  # 0.5 °/s; 0.3 m/s ≈ 1 ft/s
    R_THETA: {"r": math.radians(0.5), "theta": math.radians(2.0)},  # 0.5 °/s; 2°
}


@dataclass
class Analysis:
    """All numbers of the report."""

    zeros: dict[str, np.ndarray]  # per output set, of the augmented plant
    sv: dict[str, np.ndarray]  # singular-value curves on design.w
    crossover: dict[str, dict]
    min_sigma_I_plus_GKF: float
    min_sigma_I_plus_GKF_inv: float
    kfe_max_error: float  # max relative violation of the Kalman filter equality (3-25)
    regulator_poles: np.ndarray
    filter_poles: np.ndarray
    compensator_poles: np.ndarray
    epre_sigma_max: np.ndarray
    inv_return_diff_min: np.ndarray
    robust_up_to_rad_s: float
    robust_bands: list[dict]  # 3-2 holds / fails, as contiguous bands of the grid
    separation: dict[str, dict]  # σmax/σmin of the shaped G_FOL: ratio and frequency
    off_nominal_rudder_deg: float
    steps: dict[str, dict]
    step_traces: dict[str, dict]

    @property
    def closed_loop_poles(self) -> np.ndarray:
        return np.concatenate([self.regulator_poles, self.filter_poles])


def analyse(d: Design) -> Analysis:
    """Compute every figure of the design's report."""
    w = d.w
    p = d.plant
    L0 = lt.shaping_matrix(d.aug) if d.L0 is None else d.L0
    Dy = np.eye(2) if d.units is None else d.units[1]
    sv = {
        "open_loop": lt.sigma(lt.freqresp(d.lin.A, d.lin.design_B(),
                                          d.lin.C[lt.CONTROLLERS[d.request.controller]], w)),
        "augmented": lt.sigma(lt.freqresp(d.aug.A, d.aug.B, d.aug.C, w)),
        # unscaled G_FOL in the units the procedure shaped it in (Dy: ż in ft/s for "thesis")
        "fol_unshaped": lt.sigma(lt.freqresp(d.aug.A, lt.unshaped_matrix(), Dy @ d.aug.C, w)),
        "fol_shaped": lt.sigma(lt.freqresp(d.aug.A, L0, Dy @ d.aug.C, w)),
        "scaled_plant": lt.sigma(lt.freqresp(p.A, p.B, p.C, w)),
        "fol_scaled": lt.sigma(lt.freqresp(p.A, d.L, p.C, w)),
    }
    Gkf = lt.freqresp(p.A, d.H, p.C, w)
    Tw = lt.freqresp(d.T.A, d.T.B, d.T.C, w)
    eye = np.eye(2)[None]
    sv["G_KF"] = lt.sigma(Gkf)
    sv["T"] = lt.sigma(Tw)
    sv["I_plus_GKF"] = lt.sigma(eye + Gkf)
    sv["I_plus_GKF_inv"] = lt.sigma(eye + np.linalg.inv(Gkf))
    sv["I_plus_T_inv"] = lt.sigma(eye + np.linalg.inv(Tw))

    # Kalman filter frequency-domain equality (3-25): (I+G_KF)(I+G_KF)ᴴ = I + G_FOL G_FOLᴴ/μ
    Gfol = lt.freqresp(p.A, d.filter_noise, p.C, w)  # Ξ = ΓΓᵀ: L and any integrator noise
    lhs = (eye + Gkf) @ np.conj(np.transpose(eye + Gkf, (0, 2, 1)))
    rhs = eye + Gfol @ np.conj(np.transpose(Gfol, (0, 2, 1))) / d.mu
    kfe = float(np.max(np.linalg.norm(lhs - rhs, axis=(1, 2)) / np.linalg.norm(rhs, axis=(1, 2))))

    cross = {"G_KF": loop_crossover(p.A, d.H, p.C, w),
             "T": loop_crossover(d.T.A, d.T.B, d.T.C, w),
             "G_FOL_over_sqrt_mu": loop_crossover(p.A, d.L / math.sqrt(d.mu), p.C, w)}

    zeros = {}
    for ctl in lt.CONTROLLERS:
        a = lt.augment(d.lin, ctl, d.vehicle.fins["stern"].time_constant_s,
                       d.vehicle.fins["rudder"].time_constant_s, d.request.pitch_gain)
        zeros[ctl] = lt.transmission_zeros(a.A, a.B, a.C)

    epre, inv_rd, up_to = multiplicative_error(d, Tw)
    bands = robust_bands(d.w, epre, inv_rd)
    steps, traces = step_responses(d)
    return Analysis(
        zeros=zeros, sv=sv, crossover=cross,
        min_sigma_I_plus_GKF=float(sv["I_plus_GKF"][:, -1].min()),
        min_sigma_I_plus_GKF_inv=float(sv["I_plus_GKF_inv"][:, -1].min()),
        kfe_max_error=kfe,
        regulator_poles=_sorted(np.linalg.eigvals(p.A - p.B @ d.G)),
        filter_poles=_sorted(np.linalg.eigvals(p.A - d.H @ p.C)),
        compensator_poles=_sorted(np.linalg.eigvals(d.K.A)),
        epre_sigma_max=epre, inv_return_diff_min=inv_rd, robust_up_to_rad_s=up_to,
        robust_bands=bands, separation=separations(d),
        off_nominal_rudder_deg=d.request.off_nominal_rudder_deg,
        steps=steps, step_traces=traces,
    )


def _sorted(z: np.ndarray) -> np.ndarray:
    return z[np.lexsort((z.imag, z.real))]


def multiplicative_error(d: Design, Tw: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """σmax(E_pre) (3-1) for the plant linearized off-nominal, against σmin(I + T⁻¹) (3-2).

    G̃ is the augmented plant (same lags, same scaling) linearized at the off-nominal rudder
    angle; returns both curves and the highest frequency up to which 3-2 holds from below
    (0 if it fails at the lowest frequency, inf if it holds everywhere on the grid).
    """
    req = d.request
    lin2 = design_point(d.vehicle, req.speed_kn, req.off_nominal_rudder_deg, guess=d.lin)
    aug2 = lt.augment(lin2, req.controller, d.vehicle.fins["stern"].time_constant_s,
                      d.vehicle.fins["rudder"].time_constant_s, req.pitch_gain).scaled(d.Sy)
    G = lt.freqresp(d.plant.A, d.plant.B, d.plant.C, d.w)
    Gt = lt.freqresp(aug2.A, aug2.B, aug2.C, d.w)
    E = (Gt - G) @ np.linalg.inv(G)
    emax = lt.sigma(E)[:, 0]
    bound = lt.sigma(np.eye(2)[None] + np.linalg.inv(Tw))[:, -1]
    fails = np.nonzero(emax > bound)[0]
    if len(fails) == 0:
        up_to = math.inf
    elif fails[0] == 0:
        up_to = 0.0
    else:
        up_to = float(d.w[fails[0] - 1])
    return emax, bound, up_to


def robust_bands(w: np.ndarray, emax: np.ndarray, bound: np.ndarray) -> list[dict]:
    """The grid split into contiguous bands where 3-2 holds (σmax E_pre ≤ σmin(I + T⁻¹)) and
    where it fails, each edge where the two curves cross (log-log interpolated between grid
    points): [{"from_rad_s", "to_rad_s", "holds"}, …] in increasing frequency."""
    holds = emax <= bound
    gap = np.log(np.maximum(emax, 1e-300)) - np.log(np.maximum(bound, 1e-300))
    bands, start = [], float(w[0])
    for k in np.nonzero(holds[1:] != holds[:-1])[0]:
        t = gap[k] / (gap[k] - gap[k + 1]) if gap[k] != gap[k + 1] else 0.5
        edge = float(np.exp(np.log(w[k]) + t * (np.log(w[k + 1]) - np.log(w[k]))))
        bands.append({"from_rad_s": start, "to_rad_s": edge, "holds": bool(holds[k])})
        start = edge
    bands.append({"from_rad_s": start, "to_rad_s": float(w[-1]), "holds": bool(holds[-1])})
    return bands


def bands_text(bands: list[dict]) -> str:
    """The bands as a person reads them off the plot: 'fails 0.0001–0.05; holds 0.05–100'."""
    return "; ".join(f"{'holds' if b['holds'] else 'fails'} {b['from_rad_s']:.3g}–"
                     f"{b['to_rad_s']:.3g}" for b in bands) + " rad/s"
def separations(d: Design) -> dict[str, dict]:
    """σmax/σmin of the shaped, unscaled G_FOL at its greatest separation, in the thesis's units
    (L of 4-7/4-8 over u, v, w and ż in ft/s) and in SI, and of the design's scaled G_FOL."""
    Sx, Dy = lt.thesis_units(d.request.controller)
    th = lt.in_units(d.aug, Sx, Dy)
    out = {}
    for key, (aug, L) in {"thesis_units": (th, lt.shaping_matrix(th)),
                          "si": (d.aug, lt.shaping_matrix(d.aug)),
                          "scaled_design": (d.plant, d.L)}.items():
        ratio, wk = lt.separation(aug, d.w, L=L)
        out[key] = {"ratio": ratio, "db": 20 * math.log10(ratio), "at_rad_s": wk}
    return out


def closed_loop(d: Design) -> tuple[np.ndarray, np.ndarray]:
    """The linear closed loop [plant x; compensator ẑ] driven by the physical reference r.

    ẋ = A x + B G ẑ − (k/τ) θ_ref e_stern,  ẑ̇ = (A − BG − HC′) ẑ + H Sy⁻¹ (r − C x),
    C′ = Sy⁻¹ C; with the pitch loop a last state, its reference θ_ref lagging m r by
    `pitch_loop.REFERENCE_TAU_S` (the firmware's), none without it.
    """
    p = d.plant
    n = p.A.shape[0]
    Syinv = np.diag(1.0 / np.diag(d.Sy))
    Acl = np.block([[p.A, p.B @ d.G], [-d.H @ p.C, d.K.A]])
    Bcl = np.vstack([np.zeros((n, 2)), d.H @ Syinv])
    k_tau = p.A[8, lt.THETA]  # the pitch loop's k/τ (A has the k·θ)
    if k_tau == 0.0:
        return Acl, Bcl
    # its reference, a last state: θ_ref' = (m r − θ_ref)/τ_ref, the stern lag's input −k·θ_ref
    N = Acl.shape[0]
    A2, B2 = np.zeros((N + 1, N + 1)), np.zeros((N + 1, 2))
    A2[:N, :N], B2[:N] = Acl, Bcl
    A2[8, N] = -k_tau
    A2[N, N] = -1.0 / REFERENCE_TAU_S
    B2[N] = d.pitch_reference / REFERENCE_TAU_S
    return A2, B2


def step_responses(d: Design) -> tuple[dict, dict]:
    """Linear closed-loop steps (each output alone, then both) against the thesis's spec."""
    Acl, Bcl = closed_loop(d)
    n_cl = Acl.shape[0]
    dt = STEP_DT_S
    # exact zero-order-hold discretization of the constant reference
    Ad, Bd = zoh(Acl, Bcl, dt)
    N = round(STEP_DURATION_S / dt)
    names = d.outputs
    size = STEPS[d.request.controller]
    cases = {names[0]: np.array([size[names[0]], 0.0]), names[1]: np.array([0.0, size[names[1]]])}
    cases["both"] = cases[names[0]] + cases[names[1]]
    limits = np.array([d.vehicle.fins["stern"].rate_limit_rad_s,
                       d.vehicle.fins["rudder"].rate_limit_rad_s])
    C = d.aug.C  # physical outputs
    summary, traces = {}, {}
    for case, ref in cases.items():
        x = np.zeros(n_cl)
        X = np.empty((N + 1, n_cl))
        X[0] = x
        for k in range(N):
            x = Ad @ x + Bd @ ref
            X[k + 1] = x
        t = np.arange(N + 1) * dt
        y = X[:, :12] @ C.T
        fins = X[:, 8:10]  # actuator (lag) states: the fin angles of the design model
        # the lags' rates: their rows of the closed loop (the pitch loop's terms included)
        rates = X @ Acl[8:10].T + Bcl[8:10] @ ref
        res = {"step": {n: float(ref[i]) for i, n in enumerate(names)}}
        res["settling_time_s"] = {}
        res["overshoot_percent"] = {}
        for i, n in enumerate(names):
            if ref[i] != 0:
                res["settling_time_s"][n] = settling_time(t, y[:, i], ref[i])
                res["overshoot_percent"][n] = float(max(0.0, (np.max(y[:, i] / ref[i]) - 1.0))
                                                    * 100.0)
        res["peak_fin_deg"] = {"stern": float(np.degrees(np.abs(fins[:, 0]).max())),
                               "rudder": float(np.degrees(np.abs(fins[:, 1]).max()))}
        peak_rate = np.abs(rates).max(axis=0)
        res["peak_fin_rate_deg_s"] = {"stern": float(np.degrees(peak_rate[0])),
                                      "rudder": float(np.degrees(peak_rate[1]))}
        res["fin_rate_limit_deg_s"] = {"stern": float(np.degrees(limits[0])),
                                       "rudder": float(np.degrees(limits[1]))}
        res["within_rate_limits"] = bool(np.all(peak_rate <= limits))
        res["settles_within_spec"] = bool(all(v <= SPEC_SETTLING_S for v in
                                              res["settling_time_s"].values()))
        summary[case] = res
        traces[case] = {"t": t, "y": y, "fins": fins, "rates": rates, "ref": ref}
    return summary, traces


def first_settled(err: np.ndarray, band: float) -> float:
    """The index of the first sample from which |err| stays within band: 0 if it always is, inf
    if the last sample is outside (the one settling rule of the linear studies)."""
    outside = np.nonzero(np.abs(err) > band)[0]
    if len(outside) == 0:
        return 0
    return math.inf if outside[-1] == len(err) - 1 else int(outside[-1] + 1)


def settling_time(t: np.ndarray, y: np.ndarray, target: float) -> float:
    """Time after which y stays within SETTLING_BAND·|target| of target (inf if never)."""
    i = first_settled(y - target, SETTLING_BAND * abs(target))
    return math.inf if math.isinf(i) else float(t[i])
