"""Bad input of every kind a user can give: one line naming what is wrong, exit status 2, and
nothing written (issue 16 §2). Each case is what a new user tried and once got a traceback for."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_support import run_main
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from finhil.plant.vehicle import VEHICLE_DIR
from finhil.tools.session.scenario import ScenarioError, load

SCEN = ('name = "x"\ncontroller = "psi-zdot"\ncolumns = ["t_s", "psidot_deg_s", "zdot_m_s"]\n'
        "points = [[0, 0, 0], [{end}, 0, 0]]\n")


def _vehicle(tmp_path: Path, old: str, new: str) -> Path:
    text = (VEHICLE_DIR / "thesis-30kt.toml").read_text()
    assert old in text
    p = tmp_path / "v.toml"
    p.write_text(text.replace(old, new, 1))
    return p


def _cases(tmp_path: Path) -> dict[str, tuple[list[str], str]]:
    short = tmp_path / "short.toml"
    short.write_text(SCEN.format(end=0.01))
    long = tmp_path / "long.toml"
    long.write_text(SCEN.format(end=1e9))
    latin = tmp_path / "latin1.toml"
    latin.write_bytes(SCEN.format(end=10).encode() + b"# caf\xe9\n")
    huge = _vehicle(tmp_path, "length_m = 90.0", "length_m = 1e100")
    digits = tmp_path / "digits.toml"
    digits.write_text(huge.read_text().replace("length_m = 1e100", "length_m = 1" + "0" * 5000))
    out = str(tmp_path / "out")
    return {
        "vehicle value too large": (["simulate", "--vehicle", str(huge), "--duration", "10"],
                                    "body.length_m"),
        "vehicle 5000-digit integer": (["simulate", "--vehicle", str(digits), "--duration",
                                        "10"], "too long to read"),
        "scenario shorter than a period": (["run", "--scenario", str(short), "--out", out,
                                            "--rerun", "off"], "at least 1 s"),
        "scenario of 1e9 s": (["run", "--scenario", str(long), "--out", out, "--rerun", "off"],
                              "at most 21600 s"),
        "scenario not UTF-8": (["run", "--scenario", str(latin), "--out", out, "--rerun",
                                "off"], "not UTF-8"),
        "CAN interface without its driver": (["run", "--can", "kvaser:0", "--out", out,
                                              "--rerun", "off"], "cannot open kvaser:0"),
        "MAVLink endpoint nonsense": (["sim", "--mavlink", "bogus:xyz", "--out", out],
                                      "not a MAVLink endpoint"),
        "MAVLink port out of range": (["sim", "--mavlink", "udpin:127.0.0.1:99999", "--out",
                                       out], "port 1…65535"),
        "crossover beyond any design": (["design", "--crossover", "1e6", "--out", out],
                                        "--crossover"),
        "simulate for 1e12 s": (["simulate", "--duration", "1e12"], "--duration"),
        "control rate 0": (["run", "--rate-hz", "0", "--out", out], "--rate-hz"),
        "control rate beyond a build": (["run", "--rate-hz", "99999", "--out", out],
                                        "--rate-hz"),
        "console with no vehicle": (["console", "--scenario", "nominal-small", "--wait", "0.5",
                                     "--mavlink", "udpin:127.0.0.1:9"], "no vehicle heard"),
        "interactive console without a terminal": (["console"], "needs a terminal"),
        "console endpoint nonsense": (["console", "--scenario", "nominal-small", "--mavlink",
                                       "bogus:xyz"], "not a MAVLink endpoint"),
    }


NAMES = [
    "vehicle value too large", "vehicle 5000-digit integer", "scenario shorter than a period",
    "scenario of 1e9 s", "scenario not UTF-8", "CAN interface without its driver",
    "MAVLink endpoint nonsense", "MAVLink port out of range", "crossover beyond any design",
    "simulate for 1e12 s", "control rate 0", "control rate beyond a build",
    "console with no vehicle", "interactive console without a terminal",
    "console endpoint nonsense"]


@pytest.mark.parametrize("case", NAMES)
def test_a_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path: Path, case: str) -> None:
    argv, words = _cases(tmp_path)[case]
    code, _out, err = run_main(argv)
    assert code == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("finhil")]
    assert len(lines) == 1 and words in lines[0], err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()


@settings(max_examples=200, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=300) | st.text(max_size=300).map(str.encode))
def test_any_scenario_file_loads_or_is_refused_in_one_line(tmp_path: Path, data: bytes) -> None:
    p = tmp_path / "s.toml"
    p.write_bytes(SCEN.format(end=10).encode()[:len(data) % 200] + data)
    try:
        load(str(p))
    except ScenarioError as exc:
        assert "\n" not in str(exc).strip() and str(p) in str(exc)


def test_a_scenario_beyond_the_envelope_is_warned_about_up_front(tmp_path: Path) -> None:
    """It runs, clamped as the firmware takes it, with one warning per channel before the run."""
    p = tmp_path / "big.toml"
    p.write_text(SCEN.format(end=20).replace("[20, 0, 0]", "[5, -5, 0], [20, -5, 0]"))
    code, _out, err = run_main(["run", "--scenario", str(p), "--out", str(tmp_path / "o"),
                                "--rerun", "off", "--operator", "direct"])
    assert code == 0, err
    warn = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(warn) == 1 and "psidot up to 5 deg/s" in warn[0] and "±3 deg/s" in warn[0]


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=30) | st.floats(allow_nan=True).map(repr) | st.integers().map(str))
def test_a_bounded_argument_is_a_number_in_range_or_one_argparse_error(text: str) -> None:
    import argparse
    import math

    from finhil.tools.commands._args import bounded

    parse = bounded(0.0, 10.0, "rad/s")
    try:
        v = parse(text)
    except argparse.ArgumentTypeError as exc:
        assert "\n" not in str(exc) and ("rad/s" in str(exc) or "number" in str(exc))
        return
    assert math.isfinite(v) and 0.0 < v <= 10.0
