"""`finhil calibrate`: reproducible fit, faithful file writing, and a check that can fail."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from cli_support import run_main

from finhil.plant.vehicle import VEHICLE_DIR, load
from finhil.tools.design.calibrate import (
    SPEC_DIR,
    Calibration,
    _get_path,
    load_spec,
    write_vehicle,
)
from finhil.tools.errors import UsageError


def _copy_spec_and_vehicle(tmp_path: Path, edit=None) -> Path:
    """A spec whose vehicle is a copy (optionally edited) of thesis-30kt, in tmp_path."""
    text = (VEHICLE_DIR / "thesis-30kt.toml").read_text()
    if edit:
        text = edit(text)
    vehicle = tmp_path / "boat.toml"
    vehicle.write_text(text)
    spec = (SPEC_DIR / "thesis-30kt.toml").read_text().replace(
        'vehicle = "thesis-30kt"', f'vehicle = "{vehicle}"')
    path = tmp_path / "spec.toml"
    path.write_text(spec)
    return path


def test_fit_from_priors_reproduces_the_shipped_vehicle():
    """The shipped numbers come from the spec alone: refitting from the priors gives them back.

    Tolerance: 2 % of each parameter's bound range. The fit is deterministic, but the optimum is
    flat in directions the 54 target residuals barely see, so bitwise equality across BLAS
    builds is not promised; 2 % of the range is far below any difference between physically
    distinct fits. (About 10 s: with regularization 1.0 the fit stays near the priors.)
    """
    cal = Calibration(load_spec("thesis-30kt"))
    fitted = cal.fit(max_nfev=150)
    shipped = cal.current()
    span = cal.upper - cal.lower
    worst = np.max(np.abs(fitted - shipped) / span)
    assert worst < 0.02, f"refit differs from the shipped file by {worst:.3%} of a bound range"
    out = cal.outputs(fitted)
    assert np.max(np.abs(cal.target_residuals(out))) < 1.0  # every target inside its band


def test_write_vehicle_round_trip(tmp_path):
    """Writing values into the TOML text changes exactly those values (arrays and ties too)."""
    cal = Calibration(load_spec("thesis-30kt"))
    values = cal.lower + 0.37 * (cal.upper - cal.lower)  # an arbitrary point inside the bounds
    text = write_vehicle(cal, values)
    data = tomllib.loads(text)
    for p, v in zip(cal.spec.parameters, values, strict=True):
        for path in p["path"] if isinstance(p["path"], list) else [p["path"]]:
            assert _get_path(data, path) == pytest.approx(v, rel=1e-5), path
    # the tied propulsion constant: self-propelled, a + b + c = 0
    prop = data["propulsion"]
    assert prop["a"] + prop["b"] + prop["c"] == pytest.approx(0.0, abs=1e-8)
    # nothing else changed: same keys, and an untouched value is byte-identical
    assert data.keys() == tomllib.loads(cal.text).keys()
    assert "length_m = 90.0" in text and "max_deflection_deg = 30.0" in text
    p = tmp_path / "v.toml"
    p.write_text(text)
    assert load(str(p)).name == "thesis-30kt"  # still a valid vehicle file


def test_check_fails_when_the_vehicle_is_wrong(tmp_path):
    """Failure injection: a rudder 50 % too strong moves B and the turn out of tolerance."""
    def stronger_rudder(text: str) -> str:
        line = next(s for s in text.splitlines() if s.startswith("Ydr = "))
        value = float(line.split("=")[1].split("#")[0])
        return text.replace(line, f"Ydr = {1.5 * value}")

    spec = _copy_spec_and_vehicle(tmp_path, stronger_rudder)
    code, out, _err = run_main(["calibrate", "--check", "--spec", str(spec)])
    assert code == 1
    assert "outside tolerance:" in out and "B[v,rudder]" in out.split("outside tolerance:")[1]


def test_check_passes_on_an_unchanged_copy(tmp_path):
    spec = _copy_spec_and_vehicle(tmp_path)
    code, out, _err = run_main(["calibrate", "--check", "--spec", str(spec)])
    assert code == 0
    assert "all accepted targets within tolerance" in out


def test_spec_errors_are_clear(tmp_path):
    with pytest.raises(UsageError, match="does not exist"):
        load_spec(str(tmp_path / "missing.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text("vehicle = 'thesis-30kt'\n[targets.trim]\nu_ft_s = 47.38\n")
    with pytest.raises(UsageError, match="malformed calibration spec"):
        load_spec(str(bad))
    code, _out, err = run_main(["calibrate", "--check", "--spec", str(bad)])
    assert code == 2
    assert "malformed calibration spec" in err and "Traceback" not in err


def test_check_fails_when_a_zero_is_wrong(tmp_path):
    """Failure injection for the zero targets (issue 17): moving the boat's centre of gravity
    to a third of its fitted height shifts the zeros (and more) outside their 2 % bands."""
    def lower_bg(text: str) -> str:
        line = next(s for s in text.splitlines() if s.startswith("cg_m = "))
        z = float(line.split("[")[1].split("]")[0].split(",")[2])
        return text.replace(line, f"cg_m = [0, 0, {z / 3}]")

    spec = _copy_spec_and_vehicle(tmp_path, lower_bg)
    code, out, _err = run_main(["calibrate", "--check", "--spec", str(spec)])
    assert code == 1
    failed = out.split("outside tolerance:")[1]
    assert "zero r–θ" in failed or "zero ψ̇–ż" in failed


def test_zero_targets_are_parsed_and_counted():
    """The spec's Table 4-1: 5 + 6 zeros, 2 + 2 of them complex, tolerance 2 %; every zero and
    eigenvalue contributes a real and an imaginary residual (a real one's must stay 0)."""
    spec = load_spec("thesis-30kt")
    assert {k: len(v) for k, v in spec.zero_targets.items()} == {"r_theta": 5, "psidot_zdot": 6}
    assert spec.zero_relative == 0.02
    assert spec.zero_targets["psidot_zdot"].real.max() == pytest.approx(0.7209455)
    cal = Calibration(spec)
    n = len(cal.target_residuals(cal.outputs(cal.current())))
    assert n == cal._n_targets() == 8 + 8 + 2 * 8 + 2 * (5 + 6)  # trim, B, eig A, zeros


def test_real_modes_merged_into_a_pair_are_out_of_tolerance():
    """Two published real eigenvalues (−0.0433, −0.0592) met by a complex pair at their mean
    ±0.005j: the real parts alone are within 10 % (the flat spot the first zero fit rested on),
    the imaginary residual is not, so the fit is pushed off it and the check says NO."""
    cal = Calibration(load_spec("thesis-30kt"))
    out = cal.outputs(cal.current())
    eig = out.eig.copy()
    i = int(np.argmin(np.abs(eig + 0.0433)))
    j = int(np.argmin(np.abs(eig + 0.0592)))
    mean = (eig[i].real + eig[j].real) / 2
    eig[i], eig[j] = complex(mean, 0.005), complex(mean, -0.005)
    out.eig = eig
    res = cal.target_residuals(out)
    assert np.abs(res).max() > 1.0
    from finhil.tools.design.calibrate import comparison_rows
    bad = {r["name"] for r in comparison_rows(cal, out) if r["accepted"] and not r["ok"]}
    assert bad == {"eigenvalue 6", "eigenvalue 7"}


def test_unknown_zero_output_set_is_a_clear_error(tmp_path):
    text = (SPEC_DIR / "thesis-30kt.toml").read_text().replace(
        "r_theta = [[", "q_phi = [[")
    bad = tmp_path / "spec.toml"
    bad.write_text(text)
    with pytest.raises(UsageError, match="unknown output set 'q_phi'"):
        load_spec(str(bad))


def test_fit_reports_progress_one_line_per_step():
    """`progress` gets one line per optimizer step, naming the stage (two parameters, cheap)."""
    spec = load_spec("thesis-30kt")
    spec.parameters = spec.parameters[:2]  # two free parameters: a step is three evaluations
    cal = Calibration(spec)
    lines: list[str] = []
    cal.fit(max_nfev=2, start=cal.current(), progress=lines.append)
    assert lines and all("stage" in s and "worst target" in s for s in lines)
    assert any(s.startswith("stage 1") for s in lines) and any(
        s.startswith("stage 2") for s in lines)


def test_shipped_coefficients_are_off_their_bounds():
    """Issue 17: the zeros are met with physically sensible coefficients, not edge values:
    every free parameter of the shipped vehicle lies at least 5 % of its bound range inside its
    bounds (measured: 7 %, K'p), and the cross-flow Cd is one value for both planes."""
    cal = Calibration(load_spec("thesis-30kt"))
    f = (cal.current() - cal.lower) / (cal.upper - cal.lower)
    inside = np.minimum(f, 1.0 - f)
    names = [p["path"] for p in cal.spec.parameters]
    assert inside.min() > 0.05, names[int(np.argmin(inside))]
    data = tomllib.loads(cal.text)
    assert data["crossflow"]["cdy"] == data["crossflow"]["cdz"]
