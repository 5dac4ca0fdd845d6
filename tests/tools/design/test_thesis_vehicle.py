"""The shipped thesis-30kt vehicle reproduces the thesis's published linear model (issue 3).

Targets and tolerances come from the calibration spec (tools/design/calibration/thesis-30kt.toml,
the
thesis's numbers as printed); the model side is computed here straight from the plant API, so a
regression anywhere in the equations of motion, trim or linearization shows up as a failure.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from cli_support import run_main

from finhil.plant import trim
from finhil.plant.dynamics import Plant
from finhil.plant.linearize import linearize
from finhil.plant.vehicle import KNOT, load, mass_matrix
from finhil.tools.design.calibrate import FT, load_spec, matched_eigenvalues


@pytest.fixture(scope="module")
def spec():
    return load_spec("thesis-30kt")


@pytest.fixture(scope="module")
def model():
    vehicle = load("thesis-30kt")
    plant = Plant(vehicle)
    t = trim.turn(plant, 30 * KNOT, math.radians(2.0))
    return vehicle, plant, t, linearize(plant, t)


def test_default_vehicle_and_design_point_are_the_thesis_boat():
    v = load(None)
    assert v.name == "thesis-30kt"
    assert v.design_speed_kn == 30.0 and v.design_rudder_deg == 2.0


def test_trim_reproduces_table_b1(spec, model):
    _, _, t, _ = model
    s, c = t.state, t.controls
    ours = {"u": s[0], "v": s[1], "w": s[2], "q": s[4], "r": s[5], "phi": s[6], "stern": c[0]}
    checked = 0
    for target in spec.trim_targets:
        key = target.name.split("_")[0]
        if not target.accepted:
            continue
        assert abs(ours[key] - target.value) <= target.tolerance, (
            f"{target.name}: ours {ours[key]:.6g} vs published {target.value:.6g} (SI)")
        checked += 1
    assert checked == 5  # v, w, r, phi (5 %) and the stern planes (0.1 deg)
    # The turn is the thesis's: the boat slows from 30 kn and rolls into the turn (φ < 0 for
    # r < 0) by itself; φ is an unknown of the trim, not an input.
    assert s[0] < 30 * KNOT
    assert s[5] < 0 and s[6] < 0
    assert math.degrees(s[6]) == pytest.approx(-9.452, rel=0.05)


def test_b_matrix_reproduces_table_2_2(spec, model):
    _, _, _, lin = model
    assert len(spec.B_targets) == 8  # the entries above 1 % of their column's largest
    for i, j, target in spec.B_targets:
        assert abs(lin.B[i, j] - target.value) <= target.tolerance, target.name


def test_eigenvalues_reproduce_table_2_4(spec, model):
    _, _, _, lin = model
    ours, published = matched_eigenvalues(lin.eigenvalues, spec.eig_targets)
    for a, b in zip(ours, published, strict=True):
        assert abs(a.real - b.real) <= 0.10 * abs(b.real), (a, b)
        if b.imag:
            assert abs(a.imag - b.imag) <= 0.10 * abs(b.imag), (a, b)
    assert np.all(lin.eigenvalues.real < 0)  # open-loop stable, as the thesis's model


def test_units_converted_at_the_edge(spec):
    """The spec holds the thesis's feet and degrees; the targets are SI."""
    by_name = {t.name: t for t in spec.trim_targets}
    assert by_name["u_ft_s"].value == pytest.approx(47.380 * FT)
    assert by_name["phi_deg"].value == pytest.approx(math.radians(-9.452))
    bw = next(t for i, j, t in spec.B_targets if t.name == "B[w,stern]")
    assert bw.value == pytest.approx(-1.8604 * 0.3048)


def test_vehicle_is_physical(model):
    vehicle, _, _, _ = model
    c = vehicle.coefficients
    assert vehicle.mass > 0 and min(vehicle.Ix, vehicle.Iy, vehicle.Iz) > 0
    for name in ("Xudot", "Yvdot", "Zwdot", "Kpdot", "Mqdot", "Nrdot"):
        assert c[name] < 0, f"{name} is an added mass: negative in prime form"
    assert np.linalg.eigvalsh(0.5 * (mass_matrix(vehicle) + mass_matrix(vehicle).T)).min() > 0
    # Damping derivatives of the right sign.
    assert c["Yv"] < 0 and c["Zw"] < 0 and c["Mq"] < 0 and c["Nr"] < 0 and c["Kp"] < 0
    # The stern planes produce lift at the stern: +δs pushes the stern up, the bow down.
    assert c["Zds"] < 0 and c["Mds"] < 0
    assert vehicle.cg[2] > vehicle.cb[2]  # CG below CB: statically stable in roll


def test_rudder_and_stern_rates_are_the_thesis(model):
    vehicle, _, _, _ = model
    assert math.degrees(vehicle.fins["rudder"].rate_limit_rad_s) == pytest.approx(7.0)
    assert math.degrees(vehicle.fins["stern"].rate_limit_rad_s) == pytest.approx(6.0)
    # design-model lags: poles at -1.6 (rudder) and -2.0 (stern planes), thesis 4.1
    assert 1 / vehicle.fins["rudder"].time_constant_s == pytest.approx(1.6)
    assert 1 / vehicle.fins["stern"].time_constant_s == pytest.approx(2.0)


def test_calibrate_check_reports_every_target():
    code, out, _err = run_main(["calibrate", "--check"])
    assert code == 0
    assert "all accepted targets within tolerance" in out
    for name in ("trim v", "trim phi", "trim stern", "B[v,rudder]", "eigenvalue 8"):
        assert name in out


# Table 4-1 as printed (1/s), written out here rather than read from the spec, so an edit of
# the spec cannot move the goal posts.
TABLE_4_1 = {
    "r_theta": [-0.0379625, -0.1578456, -0.2907426, complex(-0.1882000, 0.3060423),
                complex(-0.1882000, -0.3060423)],
    "psidot_zdot": [-0.0379648, -0.2387799, -0.3115217, complex(-0.1813410, 0.3088241),
                    complex(-0.1813410, -0.3088241), 0.7209455],
}


@pytest.mark.parametrize("outputs", ["r_theta", "psidot_zdot"])
def test_zeros_reproduce_table_4_1(model, outputs):
    """Every finite transmission zero of the design model within 2 % of Table 4-1 (issue 17),
    the ψ̇–ż non-minimum-phase zero included; as many zeros as published, no extra ones."""
    from finhil.tools.design.lqg_ltr import transmission_zeros

    _, _, _, lin = model
    ours = transmission_zeros(lin.A, lin.B[:, [0, 2]], lin.C[outputs])
    pub = np.array(TABLE_4_1[outputs], dtype=complex)
    assert len(ours) == len(pub)
    a, b = matched_eigenvalues(ours, pub)
    err = np.abs(a - b) / np.abs(b)
    assert err.max() <= 0.02, dict(zip(np.round(b, 4), np.round(err, 4), strict=True))
    nmp = ours[ours.real > 0]
    assert len(nmp) == (1 if outputs == "psidot_zdot" else 0)
    if len(nmp):
        assert nmp[0].real == pytest.approx(0.7209455, rel=0.02) and abs(nmp[0].imag) < 1e-9


@pytest.mark.parametrize("controller", ["r-theta", "psi-zdot"])
def test_lags_and_integrators_add_no_finite_zeros(model, controller):
    """Invariant behind the calibration target: the augmented 12-state plant (4-2) has exactly
    the finite zeros of the 8-state model with the same C (what `calibrate` fits)."""
    from finhil.tools.design import lqg_ltr as lt
    from finhil.tools.design.calibrate import design_zeros

    vehicle, _, _, lin = model
    aug = lt.augment(lin, controller, vehicle.fins["stern"].time_constant_s,
                     vehicle.fins["rudder"].time_constant_s)
    z12 = lt.transmission_zeros(aug.A, aug.B, aug.C)
    z8 = design_zeros(lin)[lt.CONTROLLERS[controller]]
    assert len(z12) == len(z8)
    a, b = matched_eigenvalues(z12, z8)
    assert np.abs(a - b).max() < 1e-6


def test_calibrate_check_lists_the_zeros():
    """`finhil calibrate --check` prints every zero of both systems with its error."""
    code, out, _err = run_main(["calibrate", "--check"])
    assert code == 0
    rows = [line for line in out.splitlines() if line.startswith("zero ")]
    assert len(rows) == 11
    assert sum("r–θ" in r for r in rows) == 5 and sum("ψ̇–ż" in r for r in rows) == 6
    for r in rows:
        assert r.rstrip().split()[-1] in ("yes", "phase")  # "yes — non-minimum phase"
        pct = float(r.split("1/s")[1].split("%")[0])
        assert 0.0 <= pct <= 2.0
