"""The nonlinear plant against analytic cases, symmetries and invariants (issue 2, section 8).

- roll oscillation at zero speed against the small-oscillation period of the coupled mass matrix;
- a straight run at trim stays straight; a disturbed one returns to a straight course;
- ±δr give mirror-image turns for a laterally symmetric vehicle (and only approximately for the
  published NPS AUV II, whose products of inertia break the symmetry);
- every coefficient of the table changes the right-hand side, in its own equation, by exactly
  ρ/2·L^k·Δc times the velocity product the table documents;
- with no hydrodynamics only rigid-body and hydrostatic terms remain (analytic cases); the
  rigid-body velocity terms do no work and the cross-flow drag dissipates exactly its strip sum
  (property test, hypothesis); hydrostatics are W at G and B at B (property test); the
  kinematics are the z-y-x Euler rotation (property test, scipy as the oracle);
- propulsion is the published NPS AUV II model and is finite at u = 0, n = 0.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vehicle_support import SPEED_MPS, symmetric_inertia, variant, zero_hydrodynamics

from finhil.plant import trim as trim_mod
from finhil.plant.coefficients import ADDED_MASS, COEFFICIENTS, NAMES
from finhil.plant.dynamics import STATES, Plant, depth_rate, heading_rate
from finhil.plant.integrate import simulate
from finhil.plant.vehicle import Vehicle, mass_matrix

IDX = {name: i for i, name in enumerate(STATES)}
LATERAL = ("v", "p", "r", "phi", "y", "psi")  # flip sign under the port/starboard mirror
LONGITUDINAL = ("u", "w", "q", "theta", "x", "z")  # unchanged by the mirror
EQUATIONS = "XYZKMN"
ACCEL = "uvwpqr"

# A generic state and control: every velocity, rate, angle and fin nonzero and different, the
# propeller away from the self-propelled point so the propeller factor ε is nonzero.
GENERIC_X = [1.3, 0.11, -0.07, 0.05, -0.04, 0.06, 0.08, -0.06, 0.0, 0.0, 0.0, 0.2]
GENERIC_U = [0.07, -0.05, 0.09, 12.0]


# ----------------------------------------------------------------------------- roll period


def _roll_vehicle() -> Vehicle:
    """npsauv2 at zero speed for a pure roll test: no velocity-dependent hydrodynamics (they
    vanish at u = 0 anyway, except the damping ones, which would blur the period), no cross-flow
    drag, the published added masses kept (they are the added inertia and the sway–roll–yaw
    couplings), Ixy = Iyz = 0 so that pitch does not mix into roll. The propulsion model is the
    real one: at u = 0, n = 0 it must give zero force, not NaN."""

    def edit(d: dict) -> None:
        zero_hydrodynamics(d, keep=ADDED_MASS)
        d["propulsion"]["cd0"] = 0.00385
        symmetric_inertia(d)

    return variant(edit, "roll test")


def _zero_crossings(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Times where y changes sign, by linear interpolation between samples."""
    i = np.nonzero(np.signbit(y[:-1]) != np.signbit(y[1:]))[0]
    return t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])


def test_roll_period_at_zero_speed_matches_coupled_small_oscillation() -> None:
    """A neutrally buoyant vehicle with CG below CB, at rest, rolled 1° and released.

    Linearized at rest, M ν̇ = −K η, η̇ = ν, with K = W·BG on φ and θ; ω² is an eigenvalue of
    M⁻¹K, and the roll mode, with K on φ alone, has ω² = W·BG·(M⁻¹)_pp. The inverse carries the
    sway coupling −m·z_G − ρ/2 L⁴ Y'ṗ (and the roll–yaw ones): the period is not the textbook
    2π √((Ix − ρ/2 L⁵ K'ṗ)/(W·BG)), which ignores it (0.19 % longer here).
    """
    v = _roll_vehicle()
    pl = Plant(v)
    assert pl.propulsion(0.0, 0.0) == (0.0, 0.0)

    M = mass_matrix(v)
    W, BG = v.weight, v.cg[2] - v.cb[2]
    assert v.weight == v.buoyancy and BG > 0
    K = np.zeros((6, 6))
    K[3, 3] = K[4, 4] = W * BG  # roll and pitch restoring moments, −W·BG·φ and −W·BG·θ
    ev, vec = np.linalg.eig(np.linalg.solve(M, K))
    roll = int(np.argmax(np.abs(vec[3])))
    assert abs(ev[roll].imag) < 1e-12 and np.allclose(vec[4, roll], 0)  # pure lateral mode
    T_exact = 2 * math.pi / math.sqrt(ev[roll].real)
    # The same number from the closed form of the lateral block.
    assert T_exact == pytest.approx(2 * math.pi / math.sqrt(W * BG * np.linalg.inv(M)[3, 3]),
                                    rel=1e-12)
    h, L = 0.5 * v.rho, v.length
    T_naive = 2 * math.pi * math.sqrt((v.Ix - h * L**5 * v.coefficients["Kpdot"]) / (W * BG))

    phi0 = math.radians(1.0)
    x0 = [0.0] * 12
    x0[IDX["phi"]] = phi0
    dt = 0.05
    t, xs, _ = simulate(pl, x0, [0.0, 0.0, 0.0, 0.0], 6 * T_exact // dt * dt, dt)
    assert np.all(np.isfinite(xs))
    phi = xs[:, IDX["phi"]]
    zc = _zero_crossings(t, phi)
    assert len(zc) >= 10
    T_meas = 2 * (zc[-1] - zc[0]) / (len(zc) - 1)
    # No damping: the last period still swings ±φ0 (RK4's amplitude error per step is
    # ~(ω dt)⁶/144 ≈ 5e-11; the sampling misses the peak by at most (ω dt/2)²/2 ≈ 2.5e-4).
    last = t > t[-1] - T_exact
    assert np.abs(phi[last]).max() == pytest.approx(phi0, rel=1e-3)
    # Error budget of T_meas: the pendulum's amplitude correction φ0²/16 = 1.9e-5; RK4's
    # phase error (ω dt)⁴/120 = 3.3e-8; the linear interpolation of a crossing (the curvature of
    # a sine vanishes there) ~(ω dt)³/12 · dt over ≥ 5 periods < 1e-6. 1e-4 holds all of that
    # with 5× margin and is 19× smaller than the sway-coupling effect (T_naive − T_exact).
    assert T_meas == pytest.approx(T_exact, rel=1e-4)
    assert abs(T_meas - T_exact) < abs(T_meas - T_naive) / 10
    # The m·z_G coupling is real: from rest, v/p = v̇/ṗ = (M⁻¹)_vp/(M⁻¹)_pp at all times
    # (to first order; the O(φ0²) remainder and the p ≈ 0 samples, masked, set the 1e-3).
    Minv = np.linalg.inv(M)
    vp = xs[:, IDX["v"]] / np.where(np.abs(xs[:, IDX["p"]]) > 1e-4, xs[:, IDX["p"]], np.nan)
    assert np.nanmedian(vp) == pytest.approx(Minv[1, 3] / Minv[3, 3], rel=1e-3)


def test_plant_at_rest_with_propeller_stopped_is_finite(plant: Plant) -> None:
    """u = 0 and n = 0 (η = n/u undefined): no NaN, and a vehicle at rest stays at rest."""
    assert plant.propulsion(0.0, 0.0) == (0.0, 0.0)
    xdot = plant.f([0.0] * 12, [0.0, 0.0, 0.0, 0.0])
    assert all(math.isfinite(a) for a in xdot)
    assert max(abs(a) for a in xdot) == 0.0  # neutral, CG under CB, no constant terms
    # At rest with the propeller turning: thrust only, finite, forward.
    xdot = plant.f([0.0] * 12, [0.0, 0.0, 0.0, 10.0])
    assert all(math.isfinite(a) for a in xdot) and xdot[0] > 0
    assert all(cmath.isfinite(a) for a in plant.f_complex([0j] * 12, [0j, 0j, 0j, 10 + 0j]))


def test_propeller_factor_is_continuous_at_zero_speed(plant: Plant) -> None:
    """ε·u = −u + sign(n)(√(Ct1 k²n² + u²) − |u|)/(√(Ct1+1) − 1) is continuous in u: the values
    just below and just above the 1e-9 branch must agree (to the size of the step, 1e-8)."""
    for rps in (5.0, 20.0, -5.0):
        inside = plant.propulsion(1e-10, rps)[1]
        outside = plant.propulsion(1e-8, rps)[1]
        assert outside == pytest.approx(inside, abs=1e-6)


# ----------------------------------------------------------------------------- straight run


def test_straight_run_with_neutral_fins_stays_straight(plant: Plant,
                                                       straight_trim: trim_mod.Trim) -> None:
    """600 s at the 3 kn trim (fins neutral, as the trim found them for this symmetric hull):
    no sway, roll, yaw, heading or depth change; the track is u·t long."""
    c = straight_trim.controls
    assert np.allclose(c[:3], 0.0, atol=1e-12)  # neutral fins are the trim of this vehicle
    _, xs, _ = simulate(plant, straight_trim.state, c, 600.0, 0.1)
    for name in ("v", "p", "r", "phi", "psi", "y", "w", "q", "theta"):
        # Tolerance 1e-9: any constant force (a nonzero *star term, an asymmetric hydrostatic
        # moment, a propeller torque) acting for 600 s would move these by far more.
        assert np.abs(xs[:, IDX[name]]).max() < 1e-9, name
    assert np.abs(xs[:, IDX["z"]] - xs[0, IDX["z"]]).max() < 1e-9
    assert xs[-1, IDX["u"]] == pytest.approx(SPEED_MPS, rel=1e-12)
    assert xs[-1, IDX["x"]] == pytest.approx(SPEED_MPS * 600.0, rel=1e-12)


def test_disturbed_straight_run_returns_to_a_straight_course(plant: Plant,
                                                             straight_trim: trim_mod.Trim) -> None:
    """Directionally stable (Gh > 0) and roll-stable: a yaw-rate and roll-rate disturbance
    decays; the boat ends on a new, constant heading (no restoring force acts on ψ)."""
    x0 = straight_trim.state.copy()
    x0[IDX["r"]], x0[IDX["p"]] = 0.01, 0.02
    _, xs, _ = simulate(plant, x0, straight_trim.controls, 600.0, 0.1)
    end = xs[-1]
    # All lateral poles have real parts ≤ −0.15 1/s: after 600 s e^(−90) of the disturbance
    # is left; 1e-9 is only the floor of rounding, far below a slow or unstable mode.
    for name in ("v", "p", "r", "phi"):
        assert abs(end[IDX[name]]) < 1e-9, name
    assert abs(end[IDX["psi"]]) > 0.01  # it did turn: ∫r dt ≈ 1.6°
    assert abs(xs[-1, IDX["psi"]] - xs[-100, IDX["psi"]]) < 1e-9  # and now holds its course


# ----------------------------------------------------------------------------- mirror turns


def _mirror_error(v: Vehicle, rudder_deg: float, duration: float) -> tuple[float, float]:
    """Max deviation from mirror symmetry between +δr and −δr runs from the straight trim, and
    the size of the response, both over the scaled states (each state by its own max)."""
    pl = Plant(v)
    base = trim_mod.straight(pl, SPEED_MPS)
    runs = []
    for sign in (+1.0, -1.0):
        c = base.controls.copy()
        c[2] = sign * math.radians(rudder_deg)
        runs.append(simulate(pl, base.state, c, duration, 0.1)[1])
    plus, minus = runs
    err, size = 0.0, 0.0
    for name in LATERAL + LONGITUDINAL:
        i = IDX[name]
        scale = max(np.abs(plus[:, i]).max(), 1e-12)
        mirrored = -minus[:, i] if name in LATERAL else minus[:, i]
        err = max(err, np.abs(plus[:, i] - mirrored).max() / scale)
        if name in LATERAL:
            size = max(size, scale)
    return err, size


def test_rudder_steps_give_mirror_image_turns_for_a_symmetric_vehicle() -> None:
    """A port/starboard-symmetric NPS AUV II (Ixy = Iyz = 0; Ixz couples roll and yaw, both
    lateral, and may stay): v p r φ ψ y flip sign, u w q θ x z are equal. The equations are odd
    in the lateral variables term by term, so the mirror holds to rounding: the only deviation
    is the ~1e-16 off-block entries of the numerically inverted mass matrix. Tolerance 1e-10 of
    each state's own range."""
    err, size = _mirror_error(variant(symmetric_inertia, "symmetric"), 5.0, 120.0)
    assert size > 0.1  # the turn happened (ψ and y are large after 120 s)
    assert err < 1e-10


def test_published_npsauv2_is_only_approximately_mirror_symmetric() -> None:
    """With Ixy = Iyz = −13.58 kg·m² the published vehicle breaks the mirror: far beyond
    rounding (so the test above could fail), yet small, as the products of inertia are ~0.1 %
    of Iy, Iz (at most 1 % relative here)."""
    from finhil.plant.vehicle import load

    err, _ = _mirror_error(load("npsauv2"), 5.0, 120.0)
    assert 1e-6 < err < 1e-2


def test_turn_trims_are_mirror_images_for_a_symmetric_vehicle() -> None:
    """Trim (b) at ±2°: the same u, w, q, stern; opposite v, p, r, φ."""
    pl = Plant(variant(symmetric_inertia, "symmetric"))
    a = trim_mod.turn(pl, SPEED_MPS, math.radians(2.0))
    b = trim_mod.turn(pl, SPEED_MPS, math.radians(-2.0))
    flip = np.array([1, -1, 1, -1, 1, -1, -1, 1, 1, 1, 1, 1], dtype=float)
    # Newton converges to 1e-9 in the residual; states agree to ~1e-12 (well-conditioned trim).
    np.testing.assert_allclose(a.state, flip * b.state, rtol=0, atol=1e-10)
    assert a.controls[0] == pytest.approx(b.controls[0], abs=1e-10)


# ----------------------------------------------------------------------------- coefficients


def _term(name: str, x: list[float], ctrl: list[float], eps_u: float) -> float:
    """Evaluate the velocity product documented in plant.coefficients for `name`."""
    symbols = {"u": x[0], "v": x[1], "w": x[2], "p": x[3], "q": x[4], "r": x[5],
               "δs": ctrl[0], "δb": ctrl[1], "δr": ctrl[2], "ε": eps_u / x[0]}
    text = COEFFICIENTS[name].term.split(" (")[0]
    value = 1.0
    for factor in text.split("·"):
        squared = factor.endswith("²")
        base = factor.rstrip("²")
        value *= symbols[base] ** (2 if squared else 1)
    return value


def _with(name: str, delta: float) -> Vehicle:
    def edit(d: dict) -> None:
        d["coefficients"][name] += delta

    return variant(edit, f"{name}+{delta}")


@pytest.mark.parametrize("name", [n for n in NAMES if n not in ADDED_MASS])
def test_each_force_coefficient_acts_in_its_equation_on_its_term(
    vehicle: Vehicle, plant: Plant, name: str
) -> None:
    """Changing c' by Δ changes the force of its equation (M·ẋ[:6]) by ρ/2 L^k Δ · term and no
    other force: the coefficient is used, with the documented power of L and velocity product.
    """
    delta = 0.01
    pl2 = Plant(_with(name, delta))
    f1 = np.array(plant.f(GENERIC_X, GENERIC_U))
    f2 = np.array(pl2.f(GENERIC_X, GENERIC_U))
    dF = plant.mass_matrix @ (f2 - f1)[:6]
    c = COEFFICIENTS[name]
    expected = (0.5 * vehicle.rho * vehicle.length**c.power * delta
                * _term(name, GENERIC_X, GENERIC_U, plant.propulsion(GENERIC_X[0],
                                                                     GENERIC_U[3])[1]))
    row = EQUATIONS.index(c.equation)
    assert abs(expected) > 1e-3  # the generic point makes every term matter
    # Tolerance: f2 − f1 loses |f|/|Δf| to cancellation; here |f| ≈ 0.1 and |Δf| ≥ 7e-5, so
    # ~1e-12 relative (measured 1e-13). 1e-7 leaves a wide margin, while a wrong power of L
    # (a factor 5.3), a wrong product or a wrong equation is an O(1) error. Other rows: the same
    # rounding relative to the changed force.
    assert dF[row] == pytest.approx(expected, rel=1e-7)
    others = np.delete(dF, row)
    assert np.abs(others).max() <= 1e-7 * abs(expected)
    # The kinematics do not depend on the coefficients.
    np.testing.assert_array_equal(f1[6:], f2[6:])


@pytest.mark.parametrize("name", ADDED_MASS)
def test_each_added_mass_enters_the_mass_matrix_once(vehicle: Vehicle, plant: Plant,
                                                     name: str) -> None:
    """An added-mass coefficient changes exactly one entry of M, (its equation, its
    acceleration), by −ρ/2 L^k Δ, and so changes the accelerations."""
    delta = 0.001  # small against m' = 0.0733 so M stays positive definite
    v2 = _with(name, delta)
    dM = mass_matrix(v2) - mass_matrix(vehicle)
    c = COEFFICIENTS[name]
    i, j = EQUATIONS.index(c.equation), ACCEL.index(name[1])
    expected = -0.5 * vehicle.rho * vehicle.length**c.power * delta
    assert dM[i, j] == pytest.approx(expected, rel=1e-9)  # rounding of ~1e4 entries
    dM[i, j] = 0.0
    assert np.abs(dM).max() <= 1e-9 * abs(expected)
    f1 = np.array(plant.f(GENERIC_X, GENERIC_U))
    f2 = np.array(Plant(v2).f(GENERIC_X, GENERIC_U))
    assert np.abs(f2 - f1)[:6].max() > 1e-9


# ----------------------------------------------------------------------------- no hydrodynamics


def _bare_edit(d: dict, weight_factor: float = 1.0, keep: tuple[str, ...] = ()) -> None:
    """No hydrodynamic coefficient but `keep`, no cross-flow or propulsion drag, CG = CB = 0
    (no m·z_G coupling, no hydrostatic moment), no products of inertia, W = factor·B."""
    zero_hydrodynamics(d, keep=keep)
    d["body"]["cg_m"] = [0.0, 0.0, 0.0]
    d["body"]["weight_n"] = d["body"]["buoyancy_n"] * weight_factor
    d["body"]["inertia_kg_m2"].update(Ixy=0.0, Iyz=0.0, Ixz=0.0)


def _bare(weight_factor: float = 1.0, keep: tuple[str, ...] = ()) -> Vehicle:
    """A vehicle edited by `_bare_edit`."""
    return variant(lambda d: _bare_edit(d, weight_factor, keep), "bare")


def test_heavy_vehicle_at_rest_sinks_with_added_mass_acceleration() -> None:
    """W ≠ B at rest, level: ẇ = (W − B)/(m − ρ/2 L³ Z'ẇ), nothing else accelerates."""
    v = _bare(1.02, keep=("Zwdot",))
    pl = Plant(v)
    xdot = pl.f([0.0] * 12, [0.0, 0.0, 0.0, 0.0])
    expected = (v.weight - v.buoyancy) / (v.mass - 0.5 * v.rho * v.length**3
                                          * v.coefficients["Zwdot"])
    assert expected > 0
    assert xdot[2] == pytest.approx(expected, rel=1e-13)  # a few ulps: one division, one product
    assert all(a == 0.0 for i, a in enumerate(xdot) if i != 2)


def test_heavy_vehicle_tilted_accelerates_along_gravity() -> None:
    """Tilted by φ, θ the net weight W − B acts along gravity in body axes:
    (−sinθ, cosθ sinφ, cosθ cosφ), each divided by its (diagonal) mass plus added mass."""
    keep = ("Xudot", "Yvdot", "Zwdot")
    v = _bare(0.97, keep=keep)
    pl = Plant(v)
    phi, theta = 0.3, -0.2
    x = [0.0] * 12
    x[IDX["phi"]], x[IDX["theta"]] = phi, theta
    xdot = pl.f(x, [0.0, 0.0, 0.0, 0.0])
    wb = v.weight - v.buoyancy
    h3 = 0.5 * v.rho * v.length**3
    gdir = (-math.sin(theta), math.cos(theta) * math.sin(phi), math.cos(theta) * math.cos(phi))
    for k, name in enumerate(keep):
        assert xdot[k] == pytest.approx(wb * gdir[k] / (v.mass - h3 * v.coefficients[name]),
                                        rel=1e-12)
    assert xdot[3:6] == pytest.approx([0.0, 0.0, 0.0], abs=1e-15)  # no moment: CG = CB


def test_rigid_body_turn_has_centripetal_acceleration() -> None:
    """No hydrodynamics, CG at the origin: v̇ = −u r and ẇ = u q (Coriolis of a moving frame)."""
    pl = Plant(_bare())
    u, q, r = 1.5, 0.02, 0.1
    x = [u, 0.0, 0.0, 0.0, q, r, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    xdot = pl.f(x, [0.0, 0.0, 0.0, 0.0])
    assert xdot[1] == pytest.approx(-u * r, rel=1e-14)
    assert xdot[2] == pytest.approx(u * q, rel=1e-14)
    assert xdot[0] == pytest.approx(0.0, abs=1e-15)


_ANGLE = st.floats(min_value=-math.pi, max_value=math.pi)


def _random_inertia(mass: float, cg: tuple[float, float, float],
                    radii: tuple[float, float, float],
                    angles: tuple[float, float, float]) -> dict[str, float]:
    """A positive-definite inertia about the CG (principal radii of gyration, rotated), moved to
    the body origin by the parallel-axis theorem, in the file's convention I_O[0,1] = −Ixy."""
    a, b, c_ = angles
    Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    Ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    Rx = np.array([[1, 0, 0], [0, math.cos(c_), -math.sin(c_)], [0, math.sin(c_), math.cos(c_)]])
    R = Rz @ Ry @ Rx
    r = np.asarray(cg)
    I_O = R @ np.diag(np.square(radii) * mass) @ R.T + mass * (r @ r * np.eye(3) - np.outer(r, r))
    return {"Ix": float(I_O[0, 0]), "Iy": float(I_O[1, 1]), "Iz": float(I_O[2, 2]),
            "Ixy": float(-I_O[0, 1]), "Iyz": float(-I_O[1, 2]), "Ixz": float(-I_O[0, 2])}


def _strip_weights(x: np.ndarray) -> np.ndarray:
    """Trapezoid-rule weights of the stations (the rule the vehicle file documents)."""
    w = np.zeros_like(x)
    w[:-1] += np.diff(x) / 2
    w[1:] += np.diff(x) / 2
    return w


@settings(max_examples=50, deadline=None)
@given(
    mass=st.floats(min_value=100.0, max_value=20000.0),
    cg=st.tuples(*[st.floats(min_value=-0.3, max_value=0.3)] * 3),
    radii=st.tuples(*[st.floats(min_value=0.1, max_value=2.0)] * 3),
    angles=st.tuples(_ANGLE, _ANGLE, _ANGLE),
    nu=st.tuples(*[st.floats(min_value=-2.0, max_value=2.0)] * 6),
    attitude=st.tuples(st.floats(min_value=-1.0, max_value=1.0),
                       st.floats(min_value=-1.0, max_value=1.0)),
    cd=st.tuples(st.floats(min_value=0.0, max_value=1.0), st.floats(min_value=0.0, max_value=1.0)),
)
def test_power_balance_rigid_body_is_power_free_cross_flow_dissipates(
    mass: float,
    cg: tuple[float, float, float],
    radii: tuple[float, float, float],
    angles: tuple[float, float, float],
    nu: tuple[float, ...],
    attitude: tuple[float, float],
    cd: tuple[float, float],
) -> None:
    """Property: with no hydrodynamic coefficients, W = B and CG = CB, the forces are the
    rigid-body Coriolis/centripetal group and the cross-flow drag. The first is power-free and
    the second dissipates exactly its strip sum, so for any mass, CG, inertia (products
    included), velocity and drag coefficients

        νᵀ M ν̇ = d/dt(½ νᵀ M ν) = −ρ/2 Σ_k w_k (Cdy h_k v_k² + Cdz b_k w_k²)·|U_k|,

    with (v_k, w_k) = (v + x_k r, w − x_k q) the local cross-flow. A sign slip in any rigid-body
    term — e.g. the (Iz − Ix)·p·r trap the reference warns about — or in a strip's moment arm
    breaks the balance at O(1)."""

    def edit(d: dict) -> None:
        zero_hydrodynamics(d)
        for n in ADDED_MASS:
            d["coefficients"][n] = 0.0
        d["crossflow"]["cdy"], d["crossflow"]["cdz"] = cd
        d["body"]["mass_kg"] = mass
        d["body"]["cg_m"] = list(cg)
        d["body"]["cb_m"] = list(cg)  # W = B (shipped) and CG = CB: no hydrostatic force
        d["body"]["inertia_kg_m2"] = _random_inertia(mass, cg, radii, angles)

    v = variant(edit, "rigid body")
    pl = Plant(v)
    x = [*nu, attitude[0], attitude[1], 0.0, 0.0, 0.0, 0.3]
    acc = np.array(pl.f(x, [0.1, -0.1, 0.2, 10.0])[:6])  # fins and propeller do nothing here
    n = np.asarray(nu)
    power = n @ pl.mass_matrix @ acc
    cf = v.crossflow
    xs = np.asarray(cf.x_m)
    vk, wk = nu[1] + xs * nu[5], nu[2] - xs * nu[4]
    strips = (0.5 * v.rho * _strip_weights(xs)
              * (cf.cdy * np.asarray(cf.height_m) * vk**2 + cf.cdz * np.asarray(cf.breadth_m)
                 * wk**2) * np.hypot(vk, wk))
    expected = -strips.sum()
    # Scale of the individual terms: |M|·|ν|³ (rigid body) and the strip powers; rounding of
    # ~100 terms is ~1e-14 of it, 1e-11 leaves a 1000× margin.
    scale = np.abs(pl.mass_matrix).max() * (np.abs(n).sum() ** 3) + strips.sum() + 1e-300
    assert abs(power - expected) <= 1e-11 * scale


def test_cross_flow_damps_pure_pitch_and_yaw_rates() -> None:
    """Rotation at zero speed: the local cross-flow is x·q (heave) or x·r (sway) and the strip
    drag gives M = −ρ/2 Cdz q|q| Σ w_k b_k |x_k|³ and N = −ρ/2 Cdy r|r| Σ w_k h_k |x_k|³, no net
    force on a fore–aft symmetric hull."""
    def with_drag(d: dict) -> None:
        _bare_edit(d)
        d["crossflow"]["cdy"], d["crossflow"]["cdz"] = 0.5, 0.6

    v = variant(with_drag, "drag only")
    pl = Plant(v)
    cf = v.crossflow
    xs = np.asarray(cf.x_m)
    wts = _strip_weights(xs)
    for rate, row in ((0.2, 4), (-0.3, 5)):
        x = [0.0] * 12
        x[row] = rate  # q or r
        F = pl.mass_matrix @ np.array(pl.f(x, [0.0, 0.0, 0.0, 0.0])[:6])
        section = np.asarray(cf.breadth_m if row == 4 else cf.height_m)
        cdk = cf.cdz if row == 4 else cf.cdy
        expected = -0.5 * v.rho * cdk * rate * abs(rate) * (wts * section * np.abs(xs) ** 3).sum()
        assert F[row] == pytest.approx(expected, rel=1e-12)  # a sum of 11 terms, no cancellation
        assert expected * rate < 0  # it opposes the rotation
        others = np.delete(F, row)
        assert np.abs(others).max() <= 1e-12 * abs(expected)


@settings(max_examples=50, deadline=None)
@given(
    cg=st.tuples(*[st.floats(min_value=-0.3, max_value=0.3)] * 3),
    cb=st.tuples(*[st.floats(min_value=-0.3, max_value=0.3)] * 3),
    wb=st.floats(min_value=0.9, max_value=1.1),
    phi=st.floats(min_value=-math.pi, max_value=math.pi),
    theta=st.floats(min_value=-1.4, max_value=1.4),
)
def test_hydrostatics_are_weight_at_cg_and_buoyancy_at_cb(
    cg: tuple[float, float, float], cb: tuple[float, float, float], wb: float,
    phi: float, theta: float
) -> None:
    """Property: at rest the body-axis force is (W − B)·g_b and the moment about the origin
    r_G × W g_b − r_B × B g_b, with g_b = (−sinθ, cosθ sinφ, cosθ cosφ) the direction of gravity
    in body axes — a cross-product oracle independent of the hand-expanded terms of the plant."""

    def edit(d: dict) -> None:
        _bare_edit(d)
        d["body"]["cg_m"], d["body"]["cb_m"] = list(cg), list(cb)
        d["body"]["weight_n"] = d["body"]["buoyancy_n"] * wb
        d["body"]["inertia_kg_m2"].update(Ix=5000.0, Iy=15000.0, Iz=15000.0)  # PD with any CG

    v = variant(edit, "hydrostatics")
    pl = Plant(v)
    x = [0.0] * 12
    x[IDX["phi"]], x[IDX["theta"]] = phi, theta
    F = pl.mass_matrix @ np.array(pl.f(x, [0.0, 0.0, 0.0, 0.0])[:6])
    g_b = np.array([-math.sin(theta), math.cos(theta) * math.sin(phi),
                    math.cos(theta) * math.cos(phi)])
    W, B = v.weight, v.buoyancy
    expected = np.concatenate([(W - B) * g_b,
                               np.cross(cg, W * g_b) - np.cross(cb, B * g_b)])
    # Rounding: M·(M⁻¹F) loses ~cond(M)·ε ≈ 1e-13 of W; 1e-9·W is a wide margin against any
    # wrong term (O(W·|r|) ≈ 1e3 N·m).
    np.testing.assert_allclose(F, expected, rtol=0, atol=1e-9 * W)


@settings(max_examples=50, deadline=None)
@given(
    uvw=st.tuples(*[st.floats(min_value=-3.0, max_value=3.0)] * 3),
    pqr=st.tuples(*[st.floats(min_value=-0.5, max_value=0.5)] * 3),
    phi=st.floats(min_value=-math.pi, max_value=math.pi),
    theta=st.floats(min_value=-1.4, max_value=1.4),
    psi=st.floats(min_value=-math.pi, max_value=math.pi),
)
def test_kinematics_are_the_zyx_euler_rotation(
    plant: Plant, uvw: tuple[float, float, float], pqr: tuple[float, float, float],
    phi: float, theta: float, psi: float
) -> None:
    """Property: (ẋ, ẏ, ż) = R_z(ψ) R_y(θ) R_x(φ)·(u, v, w) (scipy's rotation as the oracle), and
    the Euler-angle rates reproduce the body rates through the inverse relation
    p = φ̇ − ψ̇ sinθ, q = θ̇ cosφ + ψ̇ cosθ sinφ, r = −θ̇ sinφ + ψ̇ cosθ cosφ; ż and ψ̇ are the
    depth_rate and heading_rate of eqs. 2-13, 2-14."""
    from scipy.spatial.transform import Rotation

    x = [*uvw, *pqr, phi, theta, 1.0, 2.0, 3.0, psi]
    xdot = plant.f(x, [0.0, 0.0, 0.0, 10.0])
    R = Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()
    # Tolerance: a few ulps of |ν| ≤ 5 m/s (and of the rates, divided by cosθ ≥ 0.17).
    np.testing.assert_allclose(xdot[8:11], R @ np.asarray(uvw), rtol=0, atol=1e-13)
    dphi, dtheta, dpsi = xdot[6], xdot[7], xdot[11]
    body = [dphi - dpsi * math.sin(theta),
            dtheta * math.cos(phi) + dpsi * math.cos(theta) * math.sin(phi),
            -dtheta * math.sin(phi) + dpsi * math.cos(theta) * math.cos(phi)]
    np.testing.assert_allclose(body, pqr, rtol=0, atol=1e-13)
    assert xdot[10] == pytest.approx(depth_rate(x), abs=1e-14)
    assert xdot[11] == pytest.approx(heading_rate(x), abs=1e-13)


@pytest.mark.parametrize(("u", "rps"), [(1.5, 20.0), (1.5, 10.0), (0.8, 25.0), (1.2, 0.0),
                                        (-0.5, 10.0), (1.0, -5.0)])
def test_npsauv2_propulsion_is_the_published_model(vehicle: Vehicle, plant: Plant, u: float,
                                                  rps: float) -> None:
    """Healey & Lienard (1993), in the reference's words: X = ρ/2 L² u² Cd0 (η|η| − 1) with
    η = 0.012 n/u (n in rad/s) and ε = −1 + sign(n)/sign(u)·(√(Ct+1) − 1)/(√(Ct1+1) − 1),
    Ct = 0.008 L² η|η|/2, Ct1 = 0.008 L²/2. For u > 0 the plant's X is exactly this; for u < 0
    it keeps the drag opposing u (its documented choice u|u|, here checked as such)."""
    L, h = vehicle.length, 0.5 * vehicle.rho
    n = 2 * math.pi * rps
    eta = 0.012 * n / u
    ct, ct1 = 0.008 * L**2 * eta * abs(eta) / 2, 0.008 * L**2 / 2
    sgn = (1.0 if n >= 0 else -1.0) / (1.0 if u >= 0 else -1.0)
    # |Ct| under the root: for n/u < 0 the published Ct is negative, the magnitude is meant.
    eps = -1 + sgn * (math.sqrt(abs(ct) + 1) - 1) / (math.sqrt(ct1 + 1) - 1)
    x_pub = h * L**2 * 0.00385 * ((0.012 * n) * abs(0.012 * n) - u * abs(u))
    if u > 0:
        assert x_pub == pytest.approx(h * L**2 * u**2 * 0.00385 * (eta * abs(eta) - 1),
                                      rel=1e-12)
    x_force, eps_u = plant.propulsion(u, rps)
    assert x_force == pytest.approx(x_pub, rel=1e-12, abs=1e-12)  # same arithmetic, few ulps
    assert eps_u == pytest.approx(eps * u, rel=1e-12, abs=1e-15)


def test_propeller_factor_vanishes_at_the_self_propelled_point(plant: Plant) -> None:
    """η = 1 ⇔ thrust = drag ⇔ ε = 0 (so the n-terms drop out of a straight-run
    linearization)."""
    u = 1.7
    rps = u / (2 * math.pi * 0.012)
    x_force, eps_u = plant.propulsion(u, rps)
    assert abs(x_force) < 1e-10 and abs(eps_u) < 1e-12  # rounding of η = 1 (a few ulps)
