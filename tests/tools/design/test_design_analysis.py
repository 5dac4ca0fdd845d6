"""The analysis of an LQG/LTR design (tools.design_analysis): closed loop, robustness, steps.

The closed loop is checked against the separation principle (3-16 … 3-18) in a coordinate change
that makes it block-triangular — the strongest check of the sign conventions of Fig 3-4; the
compensator against the textbook observer-based controller; the step responses against an
independent simulation (python-control) and analytic responses; the multiplicative-error test
(3-1, 3-2) against an independent evaluation. One design and one analysis per controller of the
default vehicle (thesis-30kt, 30 kn, +2° rudder) are shared by the module.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import control
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from finhil.firmware_sim.pitch_loop import REFERENCE_TAU_S
from finhil.plant.vehicle import Vehicle
from finhil.tools.design import analysis as da
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design import point as ds

W = ds.FREQ
CONTROLLERS = tuple(lt.CONTROLLERS)
# Identities exact in exact arithmetic: Riccati residuals ~1e-13, frequency responses ~1e-14,
# so 1e-9 relative is numerical precision with margin; modelling errors show at ≥ 1e-4.
EXACT = 1e-9


# ------------------------------------------------------------------------------- fixtures
# thesis_vehicle, lin, designs: tests/conftest.py (built once per session)


@pytest.fixture(scope="module")
def analyses(designs: dict[str, ds.Design]) -> dict[str, da.Analysis]:
    """The full analysis of each design (off-nominal point: 8° rudder, the thesis's)."""
    return {c: da.analyse(d) for c, d in designs.items()}


# -------------------------------------------------------------------------------- helpers


def fresp(sys_or_A: control.StateSpace | np.ndarray, B: np.ndarray | None = None,
          C: np.ndarray | None = None, w: np.ndarray | None = None) -> np.ndarray:
    """Frequency response by python-control (independent of lt.freqresp), (len(w), p, m)."""
    assert w is not None
    sys = sys_or_A if B is None else control.ss(sys_or_A, B, C, np.zeros((C.shape[0],
                                                                          B.shape[1])))
    return np.moveaxis(sys(1j * np.asarray(w), squeeze=False), -1, 0)


def rel(a: np.ndarray, b: np.ndarray) -> float:
    """Relative difference ‖a − b‖ / ‖b‖."""
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def same_multiset(a: np.ndarray, b: np.ndarray, rtol: float) -> bool:
    """Two multisets of eigenvalues agree, each pair within rtol·max(1, |λ|)."""
    if len(a) != len(b):
        return False
    cost = np.abs(a[:, None] - b[None, :])
    r, c = linear_sum_assignment(cost)
    return bool(np.all(cost[r, c] <= rtol * np.maximum(1.0, np.abs(b[c]))))


def separated(Acl: np.ndarray) -> np.ndarray:
    """Acl in the coordinates (x, ε = x + ẑ): block upper-triangular iff the separation holds
    with the code's sign convention ẑ = −x̂ (then ε is the estimation error)."""
    n = Acl.shape[0] // 2
    I, Z = np.eye(n), np.zeros((n, n))
    Tm = np.block([[I, Z], [I, I]])
    return Tm @ Acl @ np.linalg.inv(Tm)


# ------------------------------------------------------------ closed loop 3-16 … 3-18


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_closed_loop_is_stable_and_separates(designs: dict[str, ds.Design],
                                             analyses: dict[str, da.Analysis],
                                             controller: str) -> None:
    """eig(A − BG) and eig(A − HC) lie in the open left half plane, and the closed loop of
    `closed_loop` has exactly their union (3-16): in (x, x + ẑ) it is [[A−BG, BG], [0, A−HC]]."""
    d, a = designs[controller], analyses[controller]
    p = d.plant
    reg = np.linalg.eigvals(p.A - p.B @ d.G)
    fil = np.linalg.eigvals(p.A - d.H @ p.C)
    # measured max real parts −0.016 and −0.014 (the slowest: near the zero at −0.048 and the
    # vehicle's slow pole): the loop is stable with margin, not by rounding
    assert reg.real.max() < -1e-3 and fil.real.max() < -1e-3
    Acl, Bcl = da.closed_loop(d)
    # the pitch loop's reference is a 25th state, fed by r alone and feeding the stern lag
    assert d.request.pitch_gain > 0 and Acl.shape == (25, 25) and Bcl.shape == (25, 2)
    assert not Acl[24, :24].any() and Acl[24, 24] == -1.0 / REFERENCE_TAU_S
    assert same_multiset(np.linalg.eigvals(Acl), np.concatenate(
        [reg, fil, [-1.0 / REFERENCE_TAU_S]]), 1e-6)
    Acl = Acl[:24, :24]
    M = separated(Acl)
    scale = np.abs(Acl).max()
    assert np.abs(M[12:, :12]).max() < 1e-12 * scale  # the error does not see the state
    assert np.allclose(M[:12, :12], p.A - p.B @ d.G, atol=1e-12 * scale)
    assert np.allclose(M[12:, 12:], p.A - d.H @ p.C, atol=1e-12 * scale)
    # the analysis reports the same poles, all stable
    assert same_multiset(a.regulator_poles, reg, 1e-9)
    assert same_multiset(a.filter_poles, fil, 1e-9)
    assert a.closed_loop_poles.real.max() < 0
    assert same_multiset(a.compensator_poles, np.linalg.eigvals(d.K.A), 1e-9)


def test_separation_check_catches_a_sign_error(designs: dict[str, ds.Design]) -> None:
    """Failure injection: a compensator built with A − BG + HC (a flipped innovation sign) does
    not separate — the block-triangular check above would fail."""
    d = designs["psi-zdot"]
    p = d.plant
    Acl = da.closed_loop(d)[0][:24, :24]  # the feedback loop (the reference state aside)
    wrong = Acl.copy()
    wrong[12:, 12:] = p.A - p.B @ d.G + d.H @ p.C
    # the error block is then −2HC: compare with HC itself (the lower-left block of Acl), not
    # with max |Acl|, which the regulator's BG dominates when an output is scaled up 1000-fold
    assert np.abs(separated(wrong)[12:, :12]).max() > 1e-3 * np.abs(Acl[12:, :12]).max()


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_compensator_is_the_observer_based_controller(designs: dict[str, ds.Design],
                                                      controller: str) -> None:
    """K(s) from e = r − y to u equals the observer-based controller x̂' = Ax̂ + Bu + H(y − Cx̂),
    u = −Gx̂ with y = −e, written by the push-through form [I + GΦB]⁻¹GΦH, Φ = (sI − A + HC)⁻¹
    — a different formula from 3-15's G(sI − A + BG + HC)⁻¹H."""
    d = designs[controller]
    p = d.plant
    w = np.array([1e-3, 0.02, 0.075, 0.3, 3.0])
    Kw = fresp(d.K, w=w)
    n = p.A.shape[0]
    for i, wk in enumerate(w):
        Phi = np.linalg.inv(1j * wk * np.eye(n) - p.A + d.H @ p.C)
        K_obs = np.linalg.solve(np.eye(2) + d.G @ Phi @ p.B, d.G @ Phi @ d.H)
        assert rel(Kw[i], K_obs) < EXACT


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_closed_loop_tracks_physical_reference(designs: dict[str, ds.Design],
                                               controller: str) -> None:
    """The loop is driven by the physical reference (Bcl = [0; H Sy⁻¹], and the pitch loop's
    reference) and its physical outputs have unit DC gain (integral action): a misplaced Sy would
    give Sy² ≠ I (Sy ≠ I here). At DC θ is the reference's steady pitch m·r, so the loop's
    term k·(θ − θ_ref) vanishes: a held command costs the stern's integrator nothing."""
    d = designs[controller]
    Acl, Bcl = da.closed_loop(d)
    Cphys = np.hstack([d.aug.C, np.zeros((2, Acl.shape[0] - 12))])
    x_dc = -np.linalg.solve(Acl, Bcl)
    assert np.allclose(Cphys @ x_dc, np.eye(2), atol=1e-8)
    m = d.pitch_reference
    assert np.allclose(x_dc[24], m, atol=1e-12)  # θ_ref settles on m·r
    reached = [j for j, o in enumerate(d.outputs) if o in ds.PITCH_REFERENCE_OUTPUTS]
    assert np.allclose(x_dc[lt.THETA, reached], m[reached], rtol=1e-6, atol=1e-12)
    assert not np.allclose(d.Sy, np.eye(2))  # so the check can tell Sy from Sy⁻¹


# ------------------------------------------------------------------- analysis' own numbers


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_analysis_robustness_numbers(designs: dict[str, ds.Design],
                                     analyses: dict[str, da.Analysis], controller: str) -> None:
    """kfe_max_error (3-25) is at numerical precision; the reported minima of σ(I + G_KF) and
    σ(I + G_KF⁻¹) are those of an independent evaluation and meet 3-30 and 3-31."""
    d, a = designs[controller], analyses[controller]
    p = d.plant
    assert a.kfe_max_error < EXACT
    Gkf = fresp(p.A, d.H, p.C, W)
    eye = np.eye(2)[None]
    m1 = lt.sigma(eye + Gkf)[:, -1].min()
    m2 = lt.sigma(eye + np.linalg.inv(Gkf))[:, -1].min()
    assert a.min_sigma_I_plus_GKF == pytest.approx(m1, rel=EXACT)
    assert a.min_sigma_I_plus_GKF_inv == pytest.approx(m2, rel=EXACT)
    assert a.min_sigma_I_plus_GKF >= 1.0 - EXACT
    assert a.min_sigma_I_plus_GKF_inv >= 0.5
    # the plotted curves are the same singular values, largest first
    assert np.allclose(a.sv["I_plus_GKF"], lt.sigma(eye + Gkf), rtol=1e-9, atol=0)
    assert np.allclose(a.sv["I_plus_GKF_inv"], lt.sigma(eye + np.linalg.inv(Gkf)), rtol=1e-9,
                       atol=0)
    assert np.allclose(a.sv["G_KF"], lt.sigma(Gkf), rtol=1e-9, atol=0)
    Tw = fresp(d.T, w=W)
    assert np.allclose(a.sv["T"], lt.sigma(Tw), rtol=1e-9, atol=0)
    assert np.allclose(a.sv["fol_scaled"], lt.sigma(fresp(p.A, d.L, p.C, W)), rtol=1e-9, atol=0)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_reported_crossovers_are_where_sigma_is_one(designs: dict[str, ds.Design],
                                                    analyses: dict[str, da.Analysis],
                                                    controller: str) -> None:
    """The crossovers of G_KF and T are where their σmax and σmin equal 1 (evaluated exactly at
    the reported frequency; log-log interpolation on a 100-per-decade grid is good to ~1e-4)."""
    d, a = designs[controller], analyses[controller]
    p = d.plant
    loops = {"G_KF": (p.A, d.H, p.C), "T": (d.T.A, d.T.B, d.T.C)}
    for name, (A, B, C) in loops.items():
        cr = a.crossover[name]
        s_hi = lt.sigma(fresp(A, B, C, np.array([cr["max"]])))[0]
        s_lo = lt.sigma(fresp(A, B, C, np.array([cr["min"]])))[0]
        assert s_hi[0] == pytest.approx(1.0, abs=1e-3)
        assert s_lo[-1] == pytest.approx(1.0, abs=1e-3)
        assert cr["mean"] == pytest.approx(math.sqrt(cr["max"] * cr["min"]))
        assert cr["min"] <= cr["max"]
    assert a.crossover["T"]["max"] <= a.crossover["G_KF"]["max"] * (1 + 1e-3)  # recovery ≤


def test_analysis_zeros(designs: dict[str, ds.Design], analyses: dict[str, da.Analysis]) -> None:
    """Zeros are reported for both output sets, equal to those of each augmented plant."""
    a = analyses["psi-zdot"]
    assert set(a.zeros) == set(CONTROLLERS)
    for c in CONTROLLERS:
        aug = designs[c].aug
        assert same_multiset(a.zeros[c], lt.transmission_zeros(aug.A, aug.B, aug.C), 1e-9)
    assert np.sum(a.zeros["psi-zdot"].real > 0) == 1
    assert np.sum(a.zeros["r-theta"].real > 0) == 0


# -------------------------------------------------------------------------- step responses


@pytest.mark.parametrize("tau", [0.7, 7.3, 23.0])
def test_settling_time_of_first_order_response(tau: float) -> None:
    """y = 1 − exp(−t/τ) leaves the 2 % band for good at τ·ln 50: found within one sample."""
    dt = da.STEP_DT_S
    t = np.arange(0.0, 10 * tau + 10.0, dt)
    ts = da.settling_time(t, 1.0 - np.exp(-t / tau), 1.0)
    exact = tau * math.log(50.0)
    assert exact <= ts <= exact + dt + 1e-12
    # the band is relative to |target|: a negative step settles at the same time
    ts_neg = da.settling_time(t, -3.0 * (1.0 - np.exp(-t / tau)), -3.0)
    assert ts_neg == ts


def test_settling_time_edge_cases() -> None:
    """Already settled: 0; outside the band at the end: inf; a late excursion counts."""
    t = np.arange(0.0, 10.0, 0.1)
    assert da.settling_time(t, np.ones_like(t), 1.0) == 0.0
    assert math.isinf(da.settling_time(t, t / 20.0, 1.0))
    y = np.ones_like(t)
    y[50] = 1.1  # one sample out of the band at t = 5.0 s
    assert da.settling_time(t, y, 1.0) == pytest.approx(5.1)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_steps_settle_and_track(designs: dict[str, ds.Design], analyses: dict[str, da.Analysis],
                                controller: str) -> None:
    """Every step settles (finite), reaches its command (final value within 2 % of the step
    after 300 s), and moves the other output only a little (peak < 15 % of that output's own
    step size; measured ≤ 10.3 %, the ż excursion of the ψ̇ step of the thesis-shaped ψ̇–ż
    design: the design decouples the channels)."""
    d, a = designs[controller], analyses[controller]
    names = d.outputs
    size = da.STEPS[controller]
    assert set(a.steps) == {*names, "both"}
    for case, res in a.steps.items():
        tr = a.step_traces[case]
        ref, y, t = tr["ref"], tr["y"], tr["t"]
        assert t[-1] == pytest.approx(da.STEP_DURATION_S)
        for i, n in enumerate(names):
            if ref[i] != 0:
                assert abs(y[-1, i] - ref[i]) <= 0.02 * abs(ref[i])
                ts = res["settling_time_s"][n]
                assert math.isfinite(ts) and ts < da.STEP_DURATION_S
                assert ts == da.settling_time(t, y[:, i], ref[i])
                ov = max(0.0, (np.max(y[:, i] / ref[i]) - 1.0) * 100.0)
                assert res["overshoot_percent"][n] == pytest.approx(ov)
            else:
                assert abs(y[-1, i]) <= 0.02 * size[n]
                assert np.abs(y[:, i]).max() < 0.15 * size[n]
        assert res["settles_within_spec"] == all(
            v <= da.SPEC_SETTLING_S for v in res["settling_time_s"].values())


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_step_traces_match_independent_simulation(designs: dict[str, ds.Design],
                                                  analyses: dict[str, da.Analysis],
                                                  controller: str) -> None:
    """The traces (outputs, fin angles, fin rates) agree with python-control's simulation of the
    closed loop; the fin rate (cmd − act)/τ is the true derivative of the fin angle (the lag
    rows of Acl), so a swapped τ (0.5 s stern against 0.625 s rudder) would show (25 %)."""
    d, a = designs[controller], analyses[controller]
    Acl, Bcl = da.closed_loop(d)
    n = Acl.shape[0]
    E = np.zeros((2, n))
    E[0, 8] = E[1, 9] = 1.0
    Cout = np.vstack([np.hstack([d.aug.C, np.zeros((2, n - 12))]), E, Acl[8:10]])
    for case, tr in a.step_traces.items():
        sys = control.ss(Acl, Bcl @ tr["ref"][:, None], Cout, np.zeros((6, 1)))
        out = control.forced_response(sys, T=tr["t"], U=np.ones_like(tr["t"])).outputs
        for rows, key in ((slice(0, 2), "y"), (slice(2, 4), "fins"), (slice(4, 6), "rates")):
            ref_trace = out[rows].T
            peak = np.abs(ref_trace).max(axis=0)
            # both are exact discretizations of a constant input; differences are rounding
            assert np.all(np.abs(tr[key] - ref_trace).max(axis=0) <= 1e-6 * peak), (case, key)
        res = a.steps[case]
        peak_rate = np.degrees(np.abs(tr["rates"]).max(axis=0))
        assert [res["peak_fin_rate_deg_s"]["stern"], res["peak_fin_rate_deg_s"]["rudder"]] == \
            pytest.approx(list(peak_rate))
        peak_fin = np.degrees(np.abs(tr["fins"]).max(axis=0))
        assert [res["peak_fin_deg"]["stern"], res["peak_fin_deg"]["rudder"]] == \
            pytest.approx(list(peak_fin))
        limits = np.degrees([d.vehicle.fins["stern"].rate_limit_rad_s,
                             d.vehicle.fins["rudder"].rate_limit_rad_s])
        assert res["within_rate_limits"] == bool(np.all(peak_rate <= limits))


# ---------------------------------------------------------- multiplicative error 3-1, 3-2


def test_multiplicative_error_vanishes_at_the_nominal_point(designs: dict[str, ds.Design]) -> None:
    """With the 'off-nominal' rudder equal to the nominal 2°, G̃ = G: E_pre ≡ 0 and 3-2 holds on
    the whole grid (robust_up_to = inf)."""
    for d in designs.values():
        nominal = dataclasses.replace(d, request=dataclasses.replace(
            d.request, off_nominal_rudder_deg=d.vehicle.design_rudder_deg))
        Tw = lt.freqresp(d.T.A, d.T.B, d.T.C, d.w)
        emax, bound, up_to = da.multiplicative_error(nominal, Tw)
        assert np.abs(emax).max() < 1e-12
        assert np.all(bound > 0)
        assert up_to == math.inf


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_multiplicative_error_off_nominal(designs: dict[str, ds.Design],
                                         analyses: dict[str, da.Analysis],
                                         thesis_vehicle: Vehicle, controller: str) -> None:
    """At 8° rudder (the thesis's) E_pre = (G̃ − G)G⁻¹ is nonzero; both curves agree with an
    independent evaluation, and robust_up_to is where σmax(E_pre) first exceeds σmin(I + T⁻¹)."""
    d, a = designs[controller], analyses[controller]
    assert a.off_nominal_rudder_deg == 8.0
    assert a.epre_sigma_max.max() > 0.1  # measured ≥ 1.17 at low frequency
    lin8 = ds.design_point(thesis_vehicle, None, 8.0)
    tau_s = thesis_vehicle.fins["stern"].time_constant_s
    bare = lt.augment(lin8, controller, tau_s, thesis_vehicle.fins["rudder"].time_constant_s)
    A8 = bare.A.copy()
    A8[8, 7] += d.request.pitch_gain / tau_s  # the firmware's pitch loop, closed by hand
    assert d.request.pitch_gain > 0  # the default design has it: the check covers it
    aug8 = lt.Augmented(A8, bare.B, bare.C).scaled(d.Sy)
    idx = np.array([0, 150, 250, 300, 350, 450, 600])
    w = W[idx]
    G = fresp(d.plant.A, d.plant.B, d.plant.C, w)
    Gt = fresp(aug8.A, aug8.B, aug8.C, w)
    E = (Gt - G) @ np.linalg.inv(G)
    assert a.epre_sigma_max[idx] == pytest.approx(lt.sigma(E)[:, 0], rel=1e-8)
    Tw = fresp(d.T, w=w)
    bound = lt.sigma(np.eye(2)[None] + np.linalg.inv(Tw))[:, -1]
    assert a.inv_return_diff_min[idx] == pytest.approx(bound, rel=1e-8)
    # robust_up_to is consistent with the two curves
    holds = a.epre_sigma_max <= a.inv_return_diff_min
    up_to = a.robust_up_to_rad_s
    if math.isinf(up_to):
        assert holds.all()
    elif up_to == 0.0:
        assert not holds[0]
    else:
        k = int(np.searchsorted(W, up_to))
        assert W[k] == up_to and holds[:k + 1].all() and not holds[k + 1]


@pytest.mark.parametrize(("k_fail", "expected"), [(0, 0.0), (301, "w[300]"), (None, math.inf)])
def test_robust_up_to_is_the_last_frequency_before_the_first_failure(
        designs: dict[str, ds.Design], k_fail: int | None, expected: float | str) -> None:
    """robust_up_to semantics on a loop made up for the purpose: T = c(ω)·I gives the bound
    σmin(I + T⁻¹) = |1 + 1/c|, chosen 10 (3-2 holds: σmax(E_pre) ≤ 3.7 here) below index
    k_fail, 0.01 (3-2 fails) for 50 points from there, and 10 again above."""
    d = designs["r-theta"]
    bound = np.full(len(W), 10.0)
    if k_fail is not None:
        bound[k_fail:] = 0.01
        bound[k_fail + 50:] = 10.0  # holds again higher up: must not move the answer
    c = 1.0 / (bound - 1.0)
    Tw = c[:, None, None] * np.eye(2)[None]
    emax, got_bound, up_to = da.multiplicative_error(d, Tw)
    assert np.allclose(got_bound, bound)
    assert emax.max() < 10.0 and emax.min() > 0.01  # so the bound alone decides
    want = W[300] if expected == "w[300]" else expected
    assert up_to == want


def test_robust_bands_on_made_up_curves() -> None:
    """Curves that cross twice: fails, holds, fails, with each edge where the curves cross
    (log-log), the bands contiguous and covering the grid."""
    w = np.logspace(-3, 2, 501)
    bound = np.ones_like(w)
    emax = 10 ** (np.abs(np.log10(w) + 0.5) - 1.0)  # below 1 for 10^-1.5 < w < 10^0.5
    bands = da.robust_bands(w, emax, bound)
    assert [b["holds"] for b in bands] == [False, True, False]
    assert bands[0]["from_rad_s"] == w[0] and bands[-1]["to_rad_s"] == w[-1]
    for a, b in itertools.pairwise(bands):
        assert a["to_rad_s"] == b["from_rad_s"]
    assert bands[1]["from_rad_s"] == pytest.approx(10**-1.5, rel=1e-3)
    assert bands[1]["to_rad_s"] == pytest.approx(10**0.5, rel=1e-3)
    assert da.bands_text(bands).startswith("fails 0.001–0.0316; holds 0.0316–3.16; fails")
    assert da.robust_bands(w, bound * 0.5, bound) == [
        {"from_rad_s": w[0], "to_rad_s": w[-1], "holds": True}]


@pytest.mark.parametrize("ctl", CONTROLLERS)
def test_the_robustness_line_says_what_the_plot_shows(ctl: str,
                                                      analyses: dict[str, da.Analysis],
                                                      designs: dict[str, ds.Design]) -> None:
    """Every grid point strictly inside a band agrees with the band's verdict on the plotted
    curves (σmax E_pre against σmin(I + T⁻¹)); the report line is those bands."""
    from finhil.tools.design import report

    a, d = analyses[ctl], designs[ctl]
    for b in a.robust_bands:
        inside = (d.w > b["from_rad_s"]) & (d.w < b["to_rad_s"])
        assert np.all((a.epre_sigma_max[inside] <= a.inv_return_diff_min[inside]) == b["holds"])
    text = report.markdown(d, a, [])
    line = next(ln for ln in text.splitlines() if "(3-2)" in ln)
    if len(a.robust_bands) > 1:
        assert da.bands_text(a.robust_bands) in line and "holds up to" not in line
    assert report.summary(d, a)["robustness_3_2_bands"] == a.robust_bands
