"""Vehicle files: the shipped NPS AUV II against its source, the mass matrix, and validation errors.

Each validation test writes a copy of the shipped npsauv2.toml with one fault into tmp_path and
checks that loading it raises `VehicleError` whose message names the file and the offending key.
A control test first checks that the unmodified copy loads, so each fault — not the copying —
is what triggers its error.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vehicle_support import NPSAUV2_PATH, variant, zero_hydrodynamics

from finhil.plant.coefficients import ADDED_MASS, COEFFICIENTS, NAMES
from finhil.plant.vehicle import Vehicle, VehicleError, load, mass_matrix

# --------------------------------------------------------------------- the shipped vehicle


def test_npsauv2_matches_published_mass_properties(vehicle: Vehicle) -> None:
    """Healey & Lienard (1993): L 5.3 m, W = B = 53 400 N, m' = m/(rho/2 L^3) = 0.0733."""
    assert vehicle.length == 5.3
    assert vehicle.weight == vehicle.buoyancy == 53400.0
    m_prime = vehicle.mass / (0.5 * vehicle.rho * vehicle.length**3)
    # The published m' has three significant figures: +-0.00005 is its rounding.
    assert abs(m_prime - 0.0733) <= 5e-5
    assert vehicle.cg[2] - vehicle.cb[2] == pytest.approx(0.061)  # CG 6.1 cm below CB


def test_every_coefficient_of_the_table_is_loaded(vehicle: Vehicle) -> None:
    """The loader keeps exactly the coefficients the table names, no more, no fewer."""
    assert set(vehicle.coefficients) == set(NAMES)
    assert len(NAMES) == len(set(NAMES)) == len(COEFFICIENTS)
    # Each name's equation letter is its first letter and added masses are the *dot names.
    assert all(COEFFICIENTS[n].equation == n[0] for n in NAMES)
    assert set(ADDED_MASS) == {n for n in NAMES if n.endswith("dot")}


def test_mass_matrix_of_npsauv2_is_symmetric_positive_definite(vehicle: Vehicle) -> None:
    """The published added masses come in reciprocal pairs (Ypdot = Kvdot, Yrdot·L^4 = Nvdot·L^4,
    Zqdot = Mwdot, Krdot = Npdot) and Ixy = Iyz = Ixz, so M is symmetric; it is PD."""
    M = mass_matrix(vehicle)
    np.testing.assert_array_equal(M, M.T)  # exact: the same products of the same numbers
    assert np.linalg.eigvalsh(M).min() > 0
    h, L, c, m = 0.5 * vehicle.rho, vehicle.length, vehicle.coefficients, vehicle.mass
    # Diagonal: rigid body minus the added mass (added masses are negative in prime form).
    # Tolerance: a few ulps of the ~1e4 entries.
    expected_diag = [m - h * L**3 * c["Xudot"], m - h * L**3 * c["Yvdot"],
                     m - h * L**3 * c["Zwdot"], vehicle.Ix - h * L**5 * c["Kpdot"],
                     vehicle.Iy - h * L**5 * c["Mqdot"], vehicle.Iz - h * L**5 * c["Nrdot"]]
    np.testing.assert_allclose(np.diag(M), expected_diag, rtol=1e-14)


@settings(max_examples=60, deadline=None)
@given(
    mass=st.floats(min_value=50.0, max_value=20000.0),
    cg=st.tuples(*[st.floats(min_value=-0.5, max_value=0.5)] * 3),
    principal=st.tuples(*[st.floats(min_value=0.05, max_value=2.0)] * 3),
    angles=st.tuples(*[st.floats(min_value=-math.pi, max_value=math.pi)] * 3),
    nu=st.tuples(*[st.floats(min_value=-2.0, max_value=2.0)] * 6),
)
def test_rigid_body_mass_matrix_gives_koenig_kinetic_energy(
    mass: float,
    cg: tuple[float, float, float],
    principal: tuple[float, float, float],
    angles: tuple[float, float, float],
    nu: tuple[float, ...],
) -> None:
    """Property: with no added mass, νᵀ M ν = m |v + ω × r_G|² + ωᵀ I_G ω (König's theorem) for
    random mass, CG and a random positive-definite inertia about the CG, moved to the body origin
    with the parallel-axis theorem. A sign slip in any m·x_G-type entry or in a product of
    inertia breaks this identity at O(1)."""
    # Random PD inertia about G: R diag(k² m) Rᵀ, k the radii of gyration.
    a, b, c_ = angles
    Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    Ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    Rx = np.array([[1, 0, 0], [0, math.cos(c_), -math.sin(c_)], [0, math.sin(c_), math.cos(c_)]])
    R = Rz @ Ry @ Rx
    I_G = R @ np.diag(np.square(principal) * mass) @ R.T
    r = np.asarray(cg)
    I_O = I_G + mass * (r @ r * np.eye(3) - np.outer(r, r))  # parallel-axis theorem

    def edit(d: dict) -> None:
        zero_hydrodynamics(d)
        for n in ADDED_MASS:
            d["coefficients"][n] = 0.0
        d["body"]["mass_kg"] = mass
        d["body"]["cg_m"] = list(cg)
        # The file's products of inertia carry the sign convention I_O[0,1] = -Ixy.
        d["body"]["inertia_kg_m2"] = {
            "Ix": float(I_O[0, 0]), "Iy": float(I_O[1, 1]), "Iz": float(I_O[2, 2]),
            "Ixy": float(-I_O[0, 1]), "Iyz": float(-I_O[1, 2]), "Ixz": float(-I_O[0, 2]),
        }

    M = mass_matrix(variant(edit))
    v, w = np.asarray(nu[:3]), np.asarray(nu[3:])
    vg = v + np.cross(w, r)
    koenig = mass * vg @ vg + w @ I_G @ w
    n = np.asarray(nu)
    # Tolerance: both sides are sums of ~40 products of size up to m·|ν|²; 1e-10 relative to
    # that scale is 1e5 ulps of margin, far below any wrong-sign term (O(1) relative).
    scale = mass * (1.0 + r @ r + np.square(principal).sum()) * (n @ n) + 1e-300
    assert abs(n @ M @ n - koenig) <= 1e-10 * scale
    np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-12 * np.abs(M).max())


# --------------------------------------------------------------------- validation errors


def _write(tmp_path: Path, old: str, new: str, name: str = "bad.toml") -> Path:
    """Copy npsauv2.toml into tmp_path with the one substitution old → new (which must apply)."""
    text = NPSAUV2_PATH.read_text(encoding="utf-8")
    assert text.count(old) == 1, f"mutation anchor {old!r} not unique in npsauv2.toml"
    path = tmp_path / name
    path.write_text(text.replace(old, new), encoding="utf-8")
    return path


def _load_error(path: Path | str) -> str:
    with pytest.raises(VehicleError) as info:
        load(str(path))
    msg = str(info.value)
    assert "\n" not in msg, "a vehicle error is one line"
    return msg


def test_unmodified_copy_loads(tmp_path: Path) -> None:
    """Control for the tests below: a verbatim copy in tmp_path is a valid vehicle."""
    path = _write(tmp_path, "mass_kg = 5454.54", "mass_kg = 5454.54", "copy.toml")
    v = load(str(path))
    assert v.name == "npsauv2" and v.path == str(path) and len(v.sha256) == 64


def test_unknown_top_level_key(tmp_path: Path) -> None:
    path = _write(tmp_path, "[environment]", "[thrusters]\ncount = 2\n\n[environment]")
    msg = _load_error(path)
    assert str(path) in msg and "thrusters" in msg and "unknown" in msg


def test_unknown_coefficient(tmp_path: Path) -> None:
    path = _write(tmp_path, "Xpp = 0.007\n", "Xpp = 0.007\nXfoo = 0.1\n")
    msg = _load_error(path)
    assert str(path) in msg and "coefficients" in msg and "Xfoo" in msg and "unknown" in msg


def test_missing_coefficient(tmp_path: Path) -> None:
    path = _write(tmp_path, "Xqq = -0.015\n", "")
    msg = _load_error(path)
    assert str(path) in msg and "coefficients" in msg and "Xqq" in msg and "missing" in msg


def test_wrong_type_string_for_number(tmp_path: Path) -> None:
    path = _write(tmp_path, "Yv = -0.1\n", 'Yv = "-0.1"\n')
    msg = _load_error(path)
    assert str(path) in msg and "coefficients.Yv" in msg and "number" in msg and "str" in msg


@pytest.mark.parametrize("value", ["0.0", "-5454.54"])
def test_non_positive_mass(tmp_path: Path, value: str) -> None:
    path = _write(tmp_path, "mass_kg = 5454.54", f"mass_kg = {value}")
    msg = _load_error(path)
    assert str(path) in msg and "body.mass_kg" in msg and "positive" in msg


@pytest.mark.parametrize("value", ["0", "-5.3"])
def test_non_positive_length(tmp_path: Path, value: str) -> None:
    path = _write(tmp_path, "length_m = 5.3", f"length_m = {value}")
    msg = _load_error(path)
    assert str(path) in msg and "body.length_m" in msg and "positive" in msg


def test_non_positive_definite_mass_matrix(tmp_path: Path) -> None:
    """Xudot = +1.0 (prime) is an added mass of −1.0·rho/2 L³, far beyond m' = 0.0733: the surge
    entry of M becomes negative. Every single key is in range; only the matrix is wrong."""
    path = _write(tmp_path, "Xudot = -0.0076", "Xudot = 1.0")
    msg = _load_error(path)
    assert str(path) in msg and "coefficients" in msg and "positive definite" in msg


def test_bad_toml_syntax(tmp_path: Path) -> None:
    path = _write(tmp_path, "mass_kg = 5454.54", "mass_kg = = 5454.54")
    msg = _load_error(path)
    assert str(path) in msg and "TOML" in msg
    # tomllib reports the position: the line of the mutated key.
    line = NPSAUV2_PATH.read_text().splitlines().index("mass_kg = 5454.54") + 1
    assert f"line {line}" in msg


def test_unknown_propulsion_model(tmp_path: Path) -> None:
    path = _write(tmp_path, 'model = "npsauv2"', 'model = "waterjet"')
    msg = _load_error(path)
    assert str(path) in msg and "propulsion.model" in msg and "waterjet" in msg


def test_crossflow_stations_not_increasing(tmp_path: Path) -> None:
    path = _write(tmp_path, "-2.120, -1.590", "-1.590, -2.120")
    msg = _load_error(path)
    assert str(path) in msg and "crossflow.x_m" in msg and "increasing" in msg


def test_unknown_vehicle_name() -> None:
    msg = _load_error("no-such-boat")
    assert "no-such-boat" in msg and "unknown vehicle" in msg and "npsauv2" in msg


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    msg = _load_error(path)
    assert str(path) in msg and "does not exist" in msg


def test_missing_body_key(tmp_path: Path) -> None:
    path = _write(tmp_path, "cg_m = [0.0, 0.0, 0.061]\n", "")
    msg = _load_error(path)
    assert str(path) in msg and "body" in msg and "cg_m" in msg and "missing" in msg


def test_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(NPSAUV2_PATH.read_bytes().replace(b"NPS AUV II,", b"NPS AUV \xe9,", 1))
    msg = _load_error(path)
    assert str(path) in msg and "UTF-8" in msg


def test_wrong_type_description(tmp_path: Path) -> None:
    path = _write(tmp_path, 'description = "NPS AUV II, 5.3 m', 'description = 53 #"NPS AUV II')
    msg = _load_error(path)
    assert str(path) in msg and "vehicle.description" in msg and "string" in msg


def test_find_a_recorded_vehicle_by_path_then_name_hash_first(tmp_path: Path) -> None:
    """`find`: the recorded path while it has the recorded hash; the shipped vehicle of that
    name when the file moved; a file whose hash differs is returned for the caller to refuse;
    nothing loadable is a VehicleError naming both places."""
    from finhil.plant.vehicle import find

    shipped = load("npsauv2")
    copy_ = tmp_path / "mine.toml"
    copy_.write_bytes(NPSAUV2_PATH.read_bytes())
    assert find("npsauv2", shipped.sha256, str(copy_)).path == str(copy_)
    assert find("npsauv2", shipped.sha256, str(tmp_path / "gone.toml")).path == shipped.path
    copy_.write_text(NPSAUV2_PATH.read_text() + "\n# changed\n")
    got = find("npsauv2", shipped.sha256, str(copy_))
    assert got.sha256 == shipped.sha256  # the shipped file still has the hash: it wins
    other = find("nope", "0" * 64, str(copy_))
    assert other.path == str(copy_) and other.sha256 != "0" * 64
    with pytest.raises(VehicleError, match=r"neither at .*gone\.toml nor shipped"):
        find("nope", "0" * 64, str(tmp_path / "gone.toml"))
