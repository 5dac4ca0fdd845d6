"""`finhil trim | linearize | simulate`: the JSON contract of issue 2 section 7, the CSV of a run,
and bad arguments (exit status 2, one line on stderr, no traceback).

Commands run in-process through `tools.cli.main` (fast); one good and one bad call go through the
installed `finhil` console script in a subprocess. Every call names `--vehicle npsauv2`: the
default vehicle will change.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_support import run
from vehicle_support import NPSAUV2_PATH

from finhil.plant import trim as trim_mod
from finhil.plant.dynamics import CONTROLS, DESIGN_STATES, STATES, Plant
from finhil.plant.integrate import simulate
from finhil.plant.linearize import linearize
from finhil.plant.vehicle import KNOT, load

BASE = ["--vehicle", "npsauv2", "--speed-kn", "3", "--rudder-deg", "2"]
TRIM_KEYS = {"vehicle", "speed_mps", "state", "controls", "residual"}
STATE_KEYS = ["u", "v", "w", "p", "q", "r", "phi", "theta"]
CONTROL_KEYS = ["stern_rad", "sail_rad", "rudder_rad", "propeller_rps"]




@pytest.fixture(scope="module")
def npsauv2_turn() -> tuple[Plant, trim_mod.Trim]:
    """The library's own answer for the BASE design point, to compare the CLI with."""
    plant = Plant(load("npsauv2"))
    return plant, trim_mod.at(plant, 3 * KNOT, math.radians(2))


# ----------------------------------------------------------------------------- trim


def test_trim_json_has_exactly_the_contract_keys(capsys: pytest.CaptureFixture[str],
                                                 npsauv2_turn: tuple) -> None:
    code, out, err = run(["trim", *BASE, "--json"], capsys)
    assert code == 0 and err == ""
    d = json.loads(out)
    assert set(d) == TRIM_KEYS
    assert list(d["state"]) == STATE_KEYS
    assert list(d["controls"]) == CONTROL_KEYS
    assert d["vehicle"] == "npsauv2"
    assert d["speed_mps"] == pytest.approx(3 * 1852 / 3600, rel=1e-15)  # SI, from knots
    assert d["controls"]["rudder_rad"] == pytest.approx(math.radians(2), rel=1e-15)  # radians
    assert d["controls"]["sail_rad"] == 0.0
    assert 0 <= d["residual"] < 1e-9
    # The numbers are the library's trim (JSON round-trips floats exactly).
    _, t = npsauv2_turn
    assert d == t.as_dict("npsauv2")


def test_trim_straight_run_json(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["trim", "--vehicle", "npsauv2", "--speed-kn", "3", "--rudder-deg", "0",
                        "--json"], capsys)
    d = json.loads(out)
    assert code == 0
    assert d["state"]["u"] == d["speed_mps"]  # straight: u is the speed itself
    assert d["state"]["r"] == 0.0
    # The solver leaves ~1e-32 rad of rudder on a symmetric hull; 1e-12 rad is "neutral".
    assert abs(d["controls"]["rudder_rad"]) < 1e-12 and abs(d["state"]["v"]) < 1e-12


def test_trim_table_for_a_person(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["trim", *BASE], capsys)
    assert code == 0
    assert "npsauv2" in out and "steady turn" in out and "residual" in out
    for name in (*STATE_KEYS, "stern", "sail", "rudder", "prop"):
        assert any(line.split()[:1] == [name] for line in out.splitlines()), name


# ----------------------------------------------------------------------------- linearize


def test_linearize_json_contract(capsys: pytest.CaptureFixture[str], npsauv2_turn: tuple) -> None:
    code, out, err = run(["linearize", *BASE, "--json"], capsys)
    assert code == 0 and err == ""
    d = json.loads(out)
    required = TRIM_KEYS | {"states", "inputs", "A", "B", "C", "eigenvalues", "controllable",
                            "observable"}
    assert required <= set(d)
    assert d["states"] == list(DESIGN_STATES) == STATE_KEYS
    assert d["inputs"] == ["stern", "sail", "rudder"]
    A, B = np.array(d["A"]), np.array(d["B"])
    assert A.shape == (8, 8) and B.shape == (8, 3)
    assert set(d["C"]) == {"psidot_zdot", "r_theta"}
    assert all(np.array(c).shape == (2, 8) for c in d["C"].values())
    assert isinstance(d["controllable"], bool)
    assert set(d["observable"]) == {"psidot_zdot", "r_theta"}
    assert all(isinstance(v, bool) for v in d["observable"].values())
    # Eigenvalues [[re, im], ...] are those of the printed A (as a set; 1e-9 covers the
    # conditioning of eig on the round-tripped matrix, which is exact here).
    ev = np.array([complex(re, im) for re, im in d["eigenvalues"]])
    assert len(ev) == 8
    np.testing.assert_allclose(np.sort_complex(ev), np.sort_complex(np.linalg.eigvals(A)),
                               rtol=1e-9, atol=1e-12)
    # And they are the library's linearization at the library's trim.
    plant, t = npsauv2_turn
    lin = linearize(plant, t)
    np.testing.assert_array_equal(A, lin.A)
    np.testing.assert_array_equal(B, lin.B)
    np.testing.assert_array_equal(np.array(d["C"]["psidot_zdot"]), lin.C["psidot_zdot"])
    assert {k: d[k] for k in TRIM_KEYS} == t.as_dict("npsauv2")
    # The thesis's design point is controllable and observable with both output sets.
    assert d["controllable"] is True
    assert d["observable"] == {"psidot_zdot": True, "r_theta": True}


def test_linearize_table_for_a_person(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["linearize", *BASE], capsys)
    assert code == 0
    block = out.split("eigenvalues of A:\n")[1].split("\n\n")[0]
    assert len(block.strip().splitlines()) == 8
    assert "controllable" in out and "observable with psidot_zdot outputs" in out


# ----------------------------------------------------------------------------- simulate


def test_simulate_writes_a_csv_of_every_step(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    out_path = tmp_path / "f.csv"
    code, out, err = run(["simulate", *BASE, "--duration", "20", "--out", str(out_path)], capsys)
    assert code == 0 and err == ""
    assert f"wrote 201 rows to {out_path}" in out
    with out_path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    assert header == ["t_s", *STATES, "stern_rad", "sail_rad", "rudder_rad", "propeller_rps"]
    assert len(CONTROLS) == 4
    assert len(body) == 201  # t = 0, 0.1, ..., 20 s
    data = np.array(body, dtype=float)
    np.testing.assert_allclose(data[:, 0], np.arange(201) * 0.1, atol=1e-9)
    # Same run through the library: the straight 3 kn trim with the rudder stepped to 2°.
    plant = Plant(load("npsauv2"))
    base = trim_mod.straight(plant, 3 * KNOT)
    c = base.controls.copy()
    c[2] = math.radians(2)
    _, xs, us = simulate(plant, base.state, c, 20.0, 0.1)
    # The CSV prints 9 significant digits: relative 1e-8 (plus tiny absolute for ~0 entries).
    np.testing.assert_allclose(data[:, 1:13], xs, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(data[:, 13:], us, rtol=1e-8, atol=1e-12)
    assert abs(data[-1, 1 + STATES.index("psi")]) > math.radians(5)  # the boat turned


# ----------------------------------------------------------------------------- bad arguments

BAD = {
    "negative speed": ["trim", "--vehicle", "npsauv2", "--speed-kn", "-3"],
    "zero speed": ["linearize", "--vehicle", "npsauv2", "--speed-kn", "0"],
    "nan speed": ["trim", "--vehicle", "npsauv2", "--speed-kn", "nan"],
    "rudder beyond limit": ["linearize", "--vehicle", "npsauv2", "--rudder-deg", "25"],
    "unknown vehicle": ["trim", "--vehicle", "no-such-boat"],
    "unknown option": ["trim", "--vehicle", "npsauv2", "--bogus"],
    "not a number": ["trim", "--vehicle", "npsauv2", "--speed-kn", "fast"],
    "no command": [],
    "missing duration": ["simulate", "--vehicle", "npsauv2"],
    "negative duration": ["simulate", "--vehicle", "npsauv2", "--duration", "-5"],
    "step too large": ["simulate", "--vehicle", "npsauv2", "--duration", "5", "--step", "2"],
    "no trim (propeller too small)": ["trim", "--vehicle", "npsauv2", "--speed-kn", "30"],
    "unwritable output": ["simulate", "--vehicle", "npsauv2", "--duration", "1", "--out",
                          "/nonexistent-dir/f.csv"],
}
EXPECT = {  # a word the message must contain: it says what is wrong
    "negative speed": "--speed-kn", "zero speed": "--speed-kn", "nan speed": "--speed-kn",
    "rudder beyond limit": "limit", "unknown vehicle": "no-such-boat",
    "unknown option": "--bogus", "not a number": "fast", "no command": "COMMAND",
    "missing duration": "--duration", "negative duration": "--duration", "step too large":
    "--step", "no trim (propeller too small)": "rps", "unwritable output": "/nonexistent-dir",
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_arguments_exit_2_with_one_line(case: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(BAD[case], capsys)
    assert code == 2
    assert out == ""
    assert err.endswith("\n") and err.count("\n") == 1, err  # one line
    assert err.startswith("finhil") and "error" in err
    assert "Traceback" not in err
    assert EXPECT[case] in err


def test_bad_vehicle_file_names_file_and_key(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "heavy.toml"
    bad.write_text(NPSAUV2_PATH.read_text().replace("mass_kg = 5454.54", "mass_kg = -1"))
    code, _, err = run(["trim", "--vehicle", str(bad)], capsys)
    assert code == 2 and err.count("\n") == 1
    assert str(bad) in err and "body.mass_kg" in err


def test_no_trim_error_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A vehicle whose constant roll moment (K* = 0.04) exceeds its righting moment has no
    straight run: exit 2 and one line naming the cause."""
    bad = tmp_path / "over-torqued.toml"
    bad.write_text(NPSAUV2_PATH.read_text().replace("Kstar = 0\n", "Kstar = 0.04\n"))
    code, _, err = run(["trim", "--vehicle", str(bad), "--speed-kn", "3", "--rudder-deg", "0"],
                       capsys)
    assert code == 2 and "no trim found" in err and "Traceback" not in err
    assert err.count("\n") == 1, err


# ----------------------------------------------------------------------------- console script


def _console_script() -> str:
    found = shutil.which("finhil") or str(Path(sys.executable).with_name("finhil"))
    assert Path(found).is_file(), "the finhil console script is not installed"
    return found


def test_installed_console_script(tmp_path: Path) -> None:
    """The real entry point: JSON on stdout and exit 0; a bad argument gives exit 2, one line."""
    exe = _console_script()
    ok = subprocess.run([exe, "trim", *BASE, "--json"], capture_output=True, text=True,
                        timeout=60, cwd=tmp_path, check=False)
    assert ok.returncode == 0, ok.stderr
    assert set(json.loads(ok.stdout)) == TRIM_KEYS
    bad = subprocess.run([exe, "trim", "--vehicle", "npsauv2", "--speed-kn", "-1"],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path, check=False)
    assert bad.returncode == 2
    assert bad.stdout == "" and bad.stderr.count("\n") == 1 and "Traceback" not in bad.stderr
