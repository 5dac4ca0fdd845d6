"""Trim and linearization of NPS AUV II (issue 2, sections 4, 5 and 8).

- trims: residual recomputed from the plant, steady-turn kinematics, the boat slows in the turn,
  the self-propelled propeller rate, errors where no trim exists;
- complex-step Jacobians against central differences, at the trims and at random states
  (hypothesis);
- the linear model against the nonlinear plant: the discrepancy is second order (halving the
  input quarters it), which a first-order error in A or B would break;
- the vertical and horizontal stability margins from the linearization (Gv 1.33, Gh 0.80);
- the ψ̇–ż output matrix against the analytic entries of thesis Table 2-3;
- controllability and observability tests, with failure injection.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vehicle_support import SPEED_MPS, TURN_RUDDER_RAD, symmetric_inertia, variant

from finhil.plant import trim as trim_mod
from finhil.plant.dynamics import STATES, Plant, depth_rate, heading_rate
from finhil.plant.integrate import simulate
from finhil.plant.linearize import (
    Linearization,
    complex_step_jacobian,
    linearize,
    output_matrices,
)
from finhil.plant.vehicle import KNOT, Vehicle, mass_matrix

IDX = {name: i for i, name in enumerate(STATES)}

# ----------------------------------------------------------------------------- trim


def _max_derivative(plant: Plant, t: trim_mod.Trim, rows: Sequence[int]) -> float:
    """max |f_i| at the trim, recomputed from the float right-hand side (not the solver's)."""
    f = plant.f([float(a) for a in t.state], [float(a) for a in t.controls])
    return max(abs(f[i]) for i in rows)


def test_straight_trim_is_an_equilibrium(plant: Plant, straight_trim: trim_mod.Trim) -> None:
    """All 8 design-state derivatives and the depth rate vanish; level, at the given speed."""
    assert straight_trim.kind == "straight"
    assert straight_trim.residual < 1e-9
    assert _max_derivative(plant, straight_trim, [*range(8), IDX["z"]]) < 1e-9
    s = straight_trim.state
    assert s[IDX["u"]] == SPEED_MPS
    assert np.allclose(s[[IDX[n] for n in ("p", "q", "r")]], 0.0, atol=0)


@pytest.mark.parametrize("factor", [1.003, 0.997])
def test_straight_trim_of_a_heavy_or_light_boat_is_level(plant: Plant, factor: float) -> None:
    """W ≠ B: the boat must carry the difference on its hull and planes at an angle of attack,
    yet the run is level: ż = −u sinθ + w cosθ = 0, so w = u tanθ. A heavy boat flies nose up
    (θ > 0) with more propeller than the neutral one (induced drag), a light one nose down."""

    def edit(d: dict) -> None:
        d["body"]["weight_n"] = d["body"]["buoyancy_n"] * factor

    pl = Plant(variant(edit, f"W = {factor} B"))
    t = trim_mod.straight(pl, SPEED_MPS)
    assert _max_derivative(pl, t, [*range(8), IDX["z"]]) < 1e-9
    u, w, theta = (t.state[IDX[n]] for n in ("u", "w", "theta"))
    assert w == pytest.approx(u * math.tan(theta), rel=1e-9)  # ż < 1e-9 m/s against |w| ~ 1e-2
    assert math.copysign(1.0, theta) == math.copysign(1.0, factor - 1.0)
    assert abs(theta) > 1e-3 and abs(t.controls[0]) > 1e-3  # it really needed attitude and fins
    assert t.controls[3] > straight_rps(plant)


def straight_rps(plant: Plant) -> float:
    """Propeller rate of the neutral npsauv2's straight run at the test speed."""
    return float(trim_mod.straight(plant, SPEED_MPS).controls[3])


def test_straight_trim_propeller_is_at_the_self_propelled_point(
    vehicle: Vehicle, straight_trim: trim_mod.Trim
) -> None:
    """For a neutral, symmetric hull at a straight run only propulsion acts in surge, and the
    npsauv2 model's thrust balances drag at η = k·n/u = 1: n = u/(2π k) rps (Healey & Lienard)."""
    k = vehicle.propulsion.params["eta_per_rad_s"]
    expected = SPEED_MPS / (2 * math.pi * k)
    # Newton stops at a residual < 1e-9 m/s²; d(u̇)/dn ≈ 0.15 m/s² per rps, so n is right to 1e-8.
    assert straight_trim.controls[3] == pytest.approx(expected, rel=1e-9)


def test_turn_trim_is_a_steady_turn(plant: Plant, turn_trim: trim_mod.Trim) -> None:
    """Residual ≈ 0; θ = 0 and the steady-turn kinematics φ̇ = θ̇ = 0: p = 0 and q = r tanφ."""
    assert turn_trim.kind == "turn"
    assert turn_trim.residual < 1e-9
    assert _max_derivative(plant, turn_trim, range(8)) < 1e-9
    s = turn_trim.state
    p, q, r, phi, theta = (s[IDX[n]] for n in ("p", "q", "r", "phi", "theta"))
    assert theta == 0.0
    assert abs(p) < 1e-9
    # q = r tanφ to the trim tolerance: θ̇ = q cosφ − r sinφ < 1e-9 rad/s.
    assert abs(q - r * math.tan(phi)) < 1e-9
    assert abs(r) > 1e-3  # it is a turn: +2° rudder gives a yaw rate of about −0.7°/s
    assert turn_trim.controls[2] == TURN_RUDDER_RAD and turn_trim.controls[1] == 0.0


def test_boat_slows_in_the_turn(straight_trim: trim_mod.Trim, turn_trim: trim_mod.Trim) -> None:
    """Same propeller rate as the straight run (Table B-1's logic): the turn's extra drag
    (cross-flow, Xvv·v², Xrr·r², Xdrdr·δr²) makes u_turn < u_straight, by a small amount at 2°."""
    assert turn_trim.controls[3] == straight_trim.controls[3]
    assert turn_trim.speed_mps == SPEED_MPS
    u_turn = turn_trim.state[IDX["u"]]
    assert 0.95 * SPEED_MPS < u_turn < SPEED_MPS


def test_at_picks_straight_or_turn(plant: Plant) -> None:
    assert trim_mod.at(plant, SPEED_MPS, None).kind == "straight"
    assert trim_mod.at(plant, SPEED_MPS, 0.0).kind == "straight"
    assert trim_mod.at(plant, SPEED_MPS, math.radians(-3.0)).kind == "turn"


@pytest.mark.parametrize("speed", [0.0, -1.0, math.nan])
def test_trim_rejects_non_positive_speed(plant: Plant, speed: float) -> None:
    with pytest.raises(trim_mod.TrimError, match="speed must be positive"):
        trim_mod.straight(plant, speed)
    with pytest.raises(trim_mod.TrimError, match="speed must be positive"):
        trim_mod.turn(plant, speed, TURN_RUDDER_RAD)


@pytest.mark.parametrize("deg", [25.0, -20.5])
def test_trim_rejects_rudder_beyond_its_limit(plant: Plant, deg: float) -> None:
    with pytest.raises(trim_mod.TrimError, match=r"rudder .* beyond its limit of ±20 deg"):
        trim_mod.turn(plant, SPEED_MPS, math.radians(deg))


def test_trim_reports_a_speed_the_propeller_cannot_reach(plant: Plant) -> None:
    """30 kn needs n = u/(2π·0.012) ≈ 205 rps, beyond npsauv2's 25 rps: a clear error with the
    rate it would need and the residual of the (mathematical) solution."""
    with pytest.raises(trim_mod.TrimError, match=r"needs 20\d(\.\d+)? rps.*0\.\.25 rps"):
        trim_mod.straight(plant, 30 * KNOT)


def _no_straight_trim_vehicle() -> Vehicle:
    """npsauv2 with a constant roll moment K*·ρ/2 L³ u² (K* = 0.04: 7.1 kN·m at 3 kn) larger
    than the largest righting moment W·BG = 3.3 kN·m: no roll angle balances it."""

    def edit(d: dict) -> None:
        d["coefficients"]["Kstar"] = 0.04

    return variant(edit, "over-torqued")


def test_trim_reports_no_convergence_with_best_residual() -> None:
    pl = Plant(_no_straight_trim_vehicle())
    with pytest.raises(trim_mod.TrimError, match=r"no trim found \(best residual \d"):
        trim_mod.straight(pl, SPEED_MPS)


def test_no_convergence_message_is_one_line() -> None:
    pl = Plant(_no_straight_trim_vehicle())
    with pytest.raises(trim_mod.TrimError) as info:
        trim_mod.straight(pl, SPEED_MPS)
    assert "\n" not in str(info.value)


# ----------------------------------------------------------------------------- Jacobians


def _central(fun: Callable[[list[float]], Sequence[float]], x0: Sequence[float]) -> np.ndarray:
    """Central-difference Jacobian with step 1e-7·max(1, |x_j|)."""
    x0 = [float(a) for a in x0]
    cols = []
    for j in range(len(x0)):
        h = 1e-7 * max(1.0, abs(x0[j]))
        xp, xm = list(x0), list(x0)
        xp[j] += h
        xm[j] -= h
        cols.append((np.asarray(fun(xp)) - np.asarray(fun(xm))) / (2 * h))
    return np.array(cols).T


def _assert_jacobian_close(J_cs: np.ndarray, J_cd: np.ndarray) -> None:
    """Compare [A | B] (states and controls together, so each row's scale is that of the whole
    right-hand side f_i, which sets its rounding noise).

    Central differences with h = 1e-7 err by rounding ≈ ε·(largest term of f_i)/h ≲ 2e-9 ×
    row scale × |z|max (|z| ≤ 25 for the propeller rps) ≈ 5e-8 of the row, and by truncation
    h²·|f‴| ≈ 1e-14; where the cross-flow velocity vanishes at a strip (a straight run) the strip
    force ~v|v| is only once differentiable and the error is O(h) ≈ 3e-8 of the row. A tolerance
    of 1e-6 of each row's largest entry (plus 1e-6 relative) keeps ≥ 20× margin; a wrong term in
    the complex-step derivative is an O(1) relative error of its entry."""
    row = np.abs(J_cs).max(axis=1, keepdims=True)
    bound = 1e-6 * (row + np.abs(J_cs)) + 1e-12
    excess = np.abs(J_cs - J_cd) - bound
    worst = np.unravel_index(np.argmax(excess), excess.shape)
    assert excess.max() <= 0, f"entry {worst}: cs {J_cs[worst]} cd {J_cd[worst]}"


def _central_xu(plant: Plant, x0: Sequence[float], u0: Sequence[float]) -> np.ndarray:
    """Central differences of the float f over z = [state (12), controls (4)]: 12×16."""
    return _central(lambda z: plant.f(z[:12], z[12:]), [*x0, *u0])


@pytest.mark.parametrize("which", ["straight_lin", "turn_lin"])
def test_complex_step_jacobian_matches_central_differences_at_trim(
    request: pytest.FixtureRequest, plant: Plant, which: str
) -> None:
    lin: Linearization = request.getfixturevalue(which)
    x0, u0 = [float(a) for a in lin.trim.state], [float(a) for a in lin.trim.controls]
    _assert_jacobian_close(np.hstack([lin.A_full, lin.B_full]), _central_xu(plant, x0, u0))
    # The design model is the top-left block of the full one.
    np.testing.assert_array_equal(lin.A, lin.A_full[:8, :8])
    np.testing.assert_array_equal(lin.B, lin.B_full[:8, :3])


def _flush(a: float) -> float:
    """Map |a| < 1e-12 to 0: a cross-flow speed as small as the complex step itself (1e-30)
    was a failure of complex step on √(v² + w²), now guarded and covered by the test below."""
    return 0.0 if abs(a) < 1e-12 else a


def _f(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(min_value=lo, max_value=hi, allow_nan=False).map(_flush)


@settings(max_examples=40, deadline=None)
@given(
    x=st.tuples(_f(0.3, 3.0), _f(-0.5, 0.5), _f(-0.5, 0.5), _f(-0.3, 0.3), _f(-0.3, 0.3),
                _f(-0.3, 0.3), _f(-0.6, 0.6), _f(-0.6, 0.6), _f(-100, 100), _f(-100, 100),
                _f(0, 100), _f(-math.pi, math.pi)),
    c=st.tuples(_f(-0.35, 0.35), _f(-0.35, 0.35), _f(-0.35, 0.35), _f(0.0, 25.0)),
)
def test_complex_step_jacobian_matches_central_differences_at_random_states(
    plant: Plant, x: tuple[float, ...], c: tuple[float, ...]
) -> None:
    """Property: at any state of the operating envelope (forward speed, attitudes below 35°,
    fins within their limits, any propeller rate) the complex-step A and B of the full plant
    equal central differences of the float right-hand side. This also checks that the complex
    backend (analytic |z|, cmath) is the same function as the float one."""
    xs, cs = list(x), list(c)
    A = complex_step_jacobian(lambda z: plant.f_complex(z, cs), xs)
    B = complex_step_jacobian(lambda z: plant.f_complex(xs, z), cs)
    _assert_jacobian_close(np.hstack([A, B]), _central_xu(plant, xs, cs))


def test_complex_step_survives_cross_flow_as_small_as_the_step(plant: Plant) -> None:
    """Found by the property test above: w = 1e-30 m/s (exactly the step) and r ≠ 0."""
    x = [1.0, 0.0, 1e-30, 0.0, 0.0, 2.9e-267, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    c = [0.0, 0.0, 0.0, 0.0]
    A = complex_step_jacobian(lambda z: plant.f_complex(z, c), x)
    _assert_jacobian_close(A, _central(lambda z: plant.f(z, c), x))


# ----------------------------------------------------------------------------- linear vs nonlinear

# Non-dimensional weights for comparing states of different units: velocities / U, rates · L/U,
# angles in radians (thesis-style prime scaling).
def _weights(v: Vehicle) -> np.ndarray:
    L, U = v.length, SPEED_MPS
    return np.array([1 / U] * 3 + [L / U] * 3 + [1.0, 1.0])


def _linear_rk4(A: np.ndarray, Bdu: np.ndarray, n: int, dt: float) -> np.ndarray:
    """The linear model stepped by the same RK4 as the plant: the RK4 map of the linearized
    system is the linearization of the plant's RK4 map, so integration error cancels to first
    order and what remains of the difference is the plant's own nonlinearity."""
    x = np.zeros(A.shape[0])
    out = [x]
    for _ in range(n):
        k1 = A @ x + Bdu
        k2 = A @ (x + 0.5 * dt * k1) + Bdu
        k3 = A @ (x + 0.5 * dt * k2) + Bdu
        k4 = A @ (x + dt * k3) + Bdu
        x = x + dt / 6 * (k1 + 2 * (k2 + k3) + k4)
        out.append(x)
    return np.array(out)


def _discrepancy(plant: Plant, lin: Linearization, A: np.ndarray, B: np.ndarray, fin: int,
                 delta: float, duration: float = 60.0) -> tuple[float, float]:
    """(max weighted |nonlinear − trim − linear|, max weighted |linear response|) for a step of
    `delta` rad on fin `fin` from the trim of `lin`."""
    dt = 0.1
    du = np.zeros(3)
    du[fin] = delta
    c = lin.trim.controls.copy()
    c[:3] += du
    _, xs, _ = simulate(plant, lin.trim.state, c, duration, dt)
    xl = _linear_rk4(A, B @ du, round(duration / dt), dt)
    w = _weights(plant.vehicle)
    err = (np.abs(xs[:, :8] - lin.trim.state[:8] - xl) * w).max()
    size = (np.abs(xl) * w).max()
    return float(err), float(size)


@pytest.mark.parametrize("which", ["straight_lin", "turn_lin"])
@pytest.mark.parametrize("fin", [0, 2], ids=["stern", "rudder"])
def test_linear_model_matches_nonlinear_to_second_order(
    request: pytest.FixtureRequest, plant: Plant, which: str, fin: int
) -> None:
    """0.1° and 0.05° fin steps, 60 s, from the straight run and from the 2° turn.

    The difference between the nonlinear response and the linear one is the Taylor remainder,
    O(δ²): relative to the response it is O(δ/δ*), δ* the deflection at which quadratic terms
    (u²δ², v·r, cross-flow v|v|) match the linear ones, several degrees for this hull. At
    δ = 0.1° it is below 1 % (bound 2 %), and halving δ must quarter it: the ratio is 4 within
    ±0.5 (the O(δ³) part and rounding move it by < 0.4 here). A first-order error in A or B adds a
    part ∝ δ, which drives the ratio towards 2 (see the injection test below).
    """
    lin: Linearization = request.getfixturevalue(which)
    delta = math.radians(0.1)
    e1, s1 = _discrepancy(plant, lin, lin.A, lin.B, fin, delta)
    e2, s2 = _discrepancy(plant, lin, lin.A, lin.B, fin, delta / 2)
    assert s1 > 1e-4  # a real response (weighted), not a trivially small one
    assert s1 == pytest.approx(2 * s2, rel=1e-12)  # the linear model is linear
    assert e1 / s1 < 0.02
    assert 3.5 < e1 / e2 < 4.5


def test_wrong_linearization_breaks_the_second_order_check(plant: Plant,
                                                           turn_lin: Linearization) -> None:
    """Failure injection: a 1 % error in the rudder column of B is first order, so the
    discrepancy no longer quarters when δ halves — the check above would catch it."""
    B = turn_lin.B.copy()
    B[:, 2] *= 1.01
    delta = math.radians(0.1)
    e1, _ = _discrepancy(plant, turn_lin, turn_lin.A, B, 2, delta)
    e2, _ = _discrepancy(plant, turn_lin, turn_lin.A, B, 2, delta / 2)
    assert e1 / e2 < 3.0


# ----------------------------------------------------------------------------- stability margins


@pytest.mark.parametrize("speed_kn", [2.0, 3.5])  # npsauv2 tops out at 3.66 kn (25 rps)
def test_stability_margins_of_npsauv2(vehicle: Vehicle, plant: Plant, speed_kn: float) -> None:
    """Gv = 1 − M'w(Z'q + m')/(Z'w M'q) ≈ 1.33 and Gh = 1 − N'v(Y'r − m')/(Y'v N'r) ≈ 0.80.

    The prime derivatives come from the linearization, not the file: the force Jacobian
    ∂F/∂x = M·A_full[:6] (M the mass matrix) divided by ρ/2·L^k·u. At a straight run ∂Z/∂q and
    ∂Y/∂r carry the rigid-body ±m·u, so they are (Z'q + m') and (Y'r − m') directly. The margins
    are non-dimensional: the same at any straight-run speed, which checks the u-scaling too.
    """
    U = speed_kn * KNOT
    lin = linearize(plant, trim_mod.straight(plant, U))
    dF = mass_matrix(vehicle) @ lin.A_full[:6, :6]
    h, L = 0.5 * vehicle.rho, vehicle.length
    iY, iZ, iM, iN = 1, 2, 4, 5  # force rows Y Z M N
    jv, jw, jq, jr = IDX["v"], IDX["w"], IDX["q"], IDX["r"]
    Zw = dF[iZ, jw] / (h * L**2 * U)
    Zq_m = dF[iZ, jq] / (h * L**3 * U)
    Mw = dF[iM, jw] / (h * L**3 * U)
    Mq = dF[iM, jq] / (h * L**4 * U)
    Yv = dF[iY, jv] / (h * L**2 * U)
    Yr_m = dF[iY, jr] / (h * L**3 * U)
    Nv = dF[iN, jv] / (h * L**3 * U)
    Nr = dF[iN, jr] / (h * L**4 * U)
    Gv = 1 - Mw * Zq_m / (Zw * Mq)
    Gh = 1 - Nv * Yr_m / (Yv * Nr)
    # Published to two decimals: ±0.01 is that rounding plus the 3-figure inputs.
    assert Gv == pytest.approx(1.33, abs=0.01)
    assert Gh == pytest.approx(0.80, abs=0.01)


def test_npsauv2_is_open_loop_stable_at_the_straight_run(straight_lin: Linearization) -> None:
    """Gv > 0 and Gh > 0 with CG under CB: every pole of the 8-state model is in the left half
    plane; the eigenvalue list is sorted by real part (Table 2-4 order)."""
    ev = straight_lin.eigenvalues
    assert np.all(ev.real < 0)
    assert np.all(np.diff(ev.real) >= 0)
    np.testing.assert_allclose(np.sort_complex(ev), np.sort_complex(np.linalg.eigvals(
        straight_lin.A)), rtol=1e-12)


def test_scaled_eigenvectors_show_angles_in_degrees(turn_lin: Linearization) -> None:
    """Fig 2-6 scaling: rows p q r φ θ multiplied by 180/π before normalising."""
    ev, V = turn_lin.eigenvectors()
    ev_s, Vs = turn_lin.eigenvectors(scaled=True)
    np.testing.assert_array_equal(ev, ev_s)
    np.testing.assert_allclose(np.linalg.norm(Vs, axis=0), 1.0, rtol=1e-12)
    for k in range(8):
        np.testing.assert_allclose(turn_lin.A @ V[:, k], ev[k] * V[:, k], atol=1e-10)
        # Ratio of an angle row to the u row grows by exactly 180/π.
        assert Vs[6, k] / Vs[0, k] == pytest.approx(V[6, k] / V[0, k] * 180 / math.pi,
                                                    rel=1e-9)


# ----------------------------------------------------------------------------- output matrices


def test_psidot_zdot_output_matrix_matches_table_2_3() -> None:
    """Analytic entries of Table 2-3 (with the OCR-garbled C(1,7), C(1,8) re-derived) at a state
    with nonzero θ and φ; all other entries zero. Complex step is exact to rounding."""
    u, v, w, p, q, r, phi, th = 1.4, 0.12, -0.07, 0.02, 0.03, 0.08, -0.3, 0.2
    C = output_matrices([u, v, w, p, q, r, phi, th, 0.0, 0.0, 5.0, 0.4])["psidot_zdot"]
    sf, cf, st_, ct = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th)
    expected = np.zeros((2, 8))
    expected[0, 4] = sf / ct
    expected[0, 5] = cf / ct
    expected[0, 6] = (q * cf - r * sf) / ct
    expected[0, 7] = (q * sf + r * cf) * math.tan(th) / ct
    expected[1, 0] = -st_
    expected[1, 1] = ct * sf
    expected[1, 2] = ct * cf
    expected[1, 6] = v * ct * cf - w * ct * sf
    expected[1, 7] = -u * ct - v * st_ * sf - w * st_ * cf
    np.testing.assert_allclose(C, expected, rtol=1e-13, atol=1e-15)


def test_output_matrices_of_the_linearization(turn_lin: Linearization) -> None:
    """C of a linearization is taken at its trim; r–θ picks r and θ; and C·δx is the first-order
    change of ψ̇ and ż of the nonlinear definitions (eqs. 2-13, 2-14)."""
    s = turn_lin.trim.state
    np.testing.assert_array_equal(turn_lin.C["psidot_zdot"], output_matrices(s)["psidot_zdot"])
    rt = np.zeros((2, 8))
    rt[0, IDX["r"]] = rt[1, IDX["theta"]] = 1.0
    np.testing.assert_array_equal(turn_lin.C["r_theta"], rt)
    dx = np.array([1e-3, -2e-3, 1e-3, 1e-4, -2e-4, 3e-4, 1e-3, -1e-3]) * 1e-3
    x1 = np.concatenate([s[:8] + dx, s[8:]])
    y0 = np.array([heading_rate(s), depth_rate(s)])
    y1 = np.array([heading_rate(x1), depth_rate(x1)])
    # Remainder O(|dx|²) ≈ 1e-12 against a change of ~1e-6.
    np.testing.assert_allclose(y1 - y0, turn_lin.C["psidot_zdot"] @ dx, rtol=1e-5, atol=1e-13)


# ----------------------------------------------------------------------------- ctrb / obsv


def test_turn_is_controllable_and_observable(turn_lin: Linearization) -> None:
    """The thesis's design point: controllable with stern and rudder (sail locked), observable
    with either output set, by rank and by the modal test."""
    assert turn_lin.controllable() == {"rank": True, "modal": True}
    for outputs in ("psidot_zdot", "r_theta"):
        assert turn_lin.observable(outputs) == {"rank": True, "modal": True}


def test_tests_detect_unreachable_and_unseen_modes() -> None:
    """Failure injection at the straight run of the port/starboard-symmetric variant, where the
    lateral and vertical planes decouple exactly (the published Ixy, Iyz couple them weakly):
    without the rudder the lateral modes cannot be reached; with ż alone they cannot be seen."""
    pl = Plant(variant(symmetric_inertia, "symmetric"))
    lin = linearize(pl, trim_mod.straight(pl, SPEED_MPS))
    B = lin.B.copy()
    B[:, 2] = 0.0
    no_rudder = Linearization(lin.trim, lin.A, B, lin.C, lin.A_full, lin.B_full)
    assert no_rudder.controllable() == {"rank": False, "modal": False}
    C = {k: v.copy() for k, v in lin.C.items()}
    C["psidot_zdot"][0, :] = 0.0
    zdot_only = Linearization(lin.trim, lin.A, lin.B, C, lin.A_full, lin.B_full)
    assert zdot_only.observable("psidot_zdot") == {"rank": False, "modal": False}
    assert lin.controllable() == {"rank": True, "modal": True}  # unmodified: both pass
    assert lin.observable("psidot_zdot") == {"rank": True, "modal": True}


@settings(max_examples=60, deadline=None)
@given(lam=st.floats(1e-3, 10.0), b=st.floats(-5.0, 5.0), T=st.floats(1e-3, 5.0))
def test_zoh_is_the_analytic_hold_of_a_first_order_lag_and_an_integrator(
        lam: float, b: float, T: float) -> None:
    """ẋ = −λx + bu held over T: Φ = e^(−λT), Γ = b(1 − e^(−λT))/λ; ẋ = bu: Φ = 1, Γ = bT;
    and the two side by side (block diagonal) are the two alone."""
    from finhil.plant.linearize import zoh

    Phi, Gam = zoh(np.array([[-lam]]), np.array([[b]]), T)
    assert Phi[0, 0] == pytest.approx(math.exp(-lam * T), rel=1e-12)
    assert Gam[0, 0] == pytest.approx(b * -math.expm1(-lam * T) / lam, rel=1e-9, abs=1e-15)
    Phi2, Gam2 = zoh(np.diag([-lam, 0.0]), np.array([[b, 0.0], [0.0, b]]), T)
    assert np.allclose(Phi2, np.diag([Phi[0, 0], 1.0]), rtol=1e-12, atol=0)
    assert Gam2[1, 1] == pytest.approx(b * T, rel=1e-12, abs=1e-15)
    assert Gam2[0, 1] == 0.0 and Gam2[1, 0] == 0.0
