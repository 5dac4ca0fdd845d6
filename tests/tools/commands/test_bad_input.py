"""Bad input of every kind a user can give: one line naming what is wrong, exit status 2, and
nothing written (issue 16 §2). Each case is what a new user tried and once got a traceback for."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_support import run_main
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from finhil.defaults import MAX_RATE_HZ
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


def _issue28_cases(tmp_path: Path) -> dict[str, tuple[list[str], str]]:
    """What issue 28 found getting through (silently, or as a traceback), with the words of
    its one-line refusal now."""
    out = str(tmp_path / "out")
    design = tmp_path / "design.json"
    design.write_text('{"controller": "psi-zdot", "vehicle": {}, "design_point": {}, "A": 1, '
                      '"B": 1, "C": 1, "H": 1, "G": 1, "Sy": "x", "outputs": ["psidot", "zdot"]}')
    campaign = tmp_path / "c.toml"
    campaign.write_text('speed_kn = { uniform = [-5.0, 5.0] }\n[[arm]]\n'
                        'controller = "psi-zdot"\nscenario = "step-small"\n')
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    deep_json = tmp_path / "deep.json"
    deep_json.write_text("[" * 100_000 + "]" * 100_000)
    return {
        "--out empty": (["run", "--out", ""], "argument --out: empty"),
        "--out= empty": (["design", "--out="], "argument --out: empty"),
        "--vehicle empty": (["trim", "--vehicle", ""], "argument --vehicle: empty"),
        "--scenario blank": (["run", "--scenario", " ", "--out", out], "--scenario: empty"),
        "--image with --rate-hz": (["run", "--image", "i.json", "--rate-hz", "20", "--out",
                                    out], "--rate-hz cannot go with it"),
        "--image with --design": (["plant", "--can", "virtual:x", "--image", "i.json",
                                   "--design", "d.json", "--out", out],
                                  "--design cannot go with it"),
        "--rerun connect not a URL": (["run", "--rerun", "connect", "not-a-url", "--out", out],
                                      "takes a viewer URL"),
        "--scheduler bogus": (["campaign", "coefficient-tolerance", "--scheduler", "bogus://",
                               "--out", out], "argument --scheduler"),
        "--workers 0": (["campaign", "coefficient-tolerance", "--workers", "0", "--out", out],
                        "argument --workers"),
        "--vehicle /proc/self/mem": (["trim", "--vehicle", "/proc/self/mem"],
                                     "cannot read the vehicle file"),
        "--vehicle /dev/null": (["trim", "--vehicle", "/dev/null"], "a character device"),
        "--vehicle a folder": (["trim", "--vehicle", str(tmp_path)], "a folder, not a vehicle"),
        "vehicle nested 100000 deep": (["trim", "--vehicle", str(deep)], "nested deeper"),
        "scenario nested 100000 deep": (["run", "--scenario", str(deep), "--out", out],
                                        "nested deeper"),
        "campaign nested 100000 deep": (["campaign", str(deep), "--out", out], "nested deeper"),
        "calibration spec nested 100000 deep": (["calibrate", "--check", "--spec", str(deep)],
                                                "nested deeper"),
        "requirements nested 100000 deep": (["run", "--spec", str(deep), "--out", out],
                                            "nested deeper"),
        "image nested 100000 deep": (["firmware", "inspect", str(deep_json)], "nested deeper"),
        "design nested 100000 deep": (["firmware", "build", "--design", str(deep_json), "--out",
                                       str(tmp_path / "out" / "i.json")], "nested deeper"),
        "--can kvaser:0": (["run", "--can", "kvaser:0", "--out", out], "vendor driver library"),
        "sim --can kvaser:0": (["sim", "--can", "kvaser:0", "--out", out],
                               "vendor driver library"),
        "--crossover 1e-300": (["design", "--crossover", "1e-300", "--out", out],
                               "must lie in [0.001, 10] rad/s"),
        "--q 1e300": (["design", "--q", "1e300", "--out", out], "must be a number in [1e-06"),
        "--scaling 1e300,1": (["design", "--scaling", "1e300,1", "--out", out],
                              "S1,S2 must each lie in [1e-06, 1e+06]"),
        "console --rate-hz 1e-300": (["console", "--rate-hz", "1e-300", "--scenario",
                                      "nominal-small"], f"must lie in [1, {MAX_RATE_HZ}] Hz"),
        "simulate --step 1e-300": (["simulate", "--duration", "10", "--step", "1e-300"],
                                   "steps, at most 1,000,000"),
        "--rudder-deg nan": (["design", "--rudder-deg", "nan", "--out", out], "--rudder-deg"),
        "design.json of wrong types": (["firmware", "build", "--design", str(design), "--out",
                                        str(tmp_path / "out" / "i.json")], "[vehicle] must be"),
        "campaign sampling a negative speed": (["campaign", str(campaign), "--out", out],
                                               "[speed_kn] must sample positive speeds"),
        "--max-nfev 0": (["calibrate", "--max-nfev", "0"], "argument --max-nfev"),
        "compare --sweep nonsense": (["compare", "--sweep", "x", "--out", out], "--sweep"),
        "view --port 99999": (["view", str(tmp_path), "--web", "--port", "99999"],
                              "argument --port: must lie in 1…65535, got '99999'"),
        "view --window-size 0x0": (["view", str(tmp_path), "--screenshot", "s.png",
                                    "--window-size", "0x0"], "argument --window-size"),
        "--key a folder": (["console", "--key", str(tmp_path), "--scenario", "nominal-small"],
                           "a folder, not a signing key file"),
        "--mavlink-key /proc/self/mem": (["sim", "--mavlink-key", "/proc/self/mem", "--out",
                                          out], "cannot read the signing key file"),
    }


@pytest.mark.parametrize("case", [
    "--out empty", "--out= empty", "--vehicle empty", "--scenario blank",
    "--image with --rate-hz", "--image with --design", "--rerun connect not a URL",
    "--scheduler bogus", "--workers 0", "--vehicle /proc/self/mem", "--vehicle /dev/null",
    "--vehicle a folder", "vehicle nested 100000 deep", "scenario nested 100000 deep",
    "campaign nested 100000 deep", "calibration spec nested 100000 deep",
    "requirements nested 100000 deep",
    "image nested 100000 deep", "design nested 100000 deep",
    "--can kvaser:0", "sim --can kvaser:0", "--crossover 1e-300", "--q 1e300",
    "--scaling 1e300,1", "console --rate-hz 1e-300", "simulate --step 1e-300",
    "--rudder-deg nan",
    "design.json of wrong types",
    "campaign sampling a negative speed", "--max-nfev 0", "compare --sweep nonsense",
    "--key a folder", "--mavlink-key /proc/self/mem", "view --port 99999",
    "view --window-size 0x0"])
def test_what_issue_28_found_is_one_line_and_nothing_written(tmp_path: Path, case: str) -> None:
    argv, words = _issue28_cases(tmp_path)[case]
    code, _out, err = run_main(argv)
    assert code == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("finhil")]
    assert len(lines) == 1 and words in lines[0], err
    assert "Traceback" not in err and len(err.strip().splitlines()) <= 2, err
    assert not (tmp_path / "out").exists()


def test_replay_inputs_that_are_not_a_file_are_named(tmp_path: Path, img_path: Path) -> None:
    for inputs, words in ((tmp_path, "a folder, not a replay input file"),
                          ("/dev/null", "a character device, not a replay input file"),
                          (tmp_path / "none.csv", "no such input file")):
        code, _out, err = run_main(["firmware", "replay", str(img_path), "--inputs",
                                    str(inputs), "--out", str(tmp_path / "o.csv")])
        assert code == 2 and err.count("\n") == 1 and words in err, err
        assert not (tmp_path / "o.csv").exists()


def test_rerun_connect_takes_the_urls_rerun_takes() -> None:
    from finhil.tools.telemetry.args import parse_rerun
    from finhil.tools.telemetry.viewers import DEFAULT_CONNECT_URL

    for url in (DEFAULT_CONNECT_URL, "rerun+https://viewer.example/proxy", "rerun://h:1"):
        assert parse_rerun(["connect", url]).url == url
    for url in ("not-a-url", "http://127.0.0.1:9876/proxy", "rerun+http://h:99999/proxy",
                "rerun+http://:9876", "rerun+http://h:x/proxy"):
        with pytest.raises(ValueError, match="takes a viewer URL"):
            parse_rerun(["connect", url])


def test_a_design_without_a_crossover_prints_so(monkeypatch: pytest.MonkeyPatch,
                                                tmp_path: Path) -> None:
    """T(s) that never crosses 1 in the band is null in the summary (JSON has no NaN); the
    closing line says so instead of a TypeError traceback (`design --speed-kn 0.01` met it)."""
    from finhil.tools.commands import design

    summary = {"controller": "psi-zdot", "mu": 123.5, "q": 10.0, "Sy": [0.1, 30.48],
               "crossover_rad_s": {"G_KF": 0.08992, "T": None}, "closed_loop_stable": True,
               "requirements": {}}
    monkeypatch.setattr(design, "write_design", lambda *a: summary)
    monkeypatch.setattr(design, "verdict_line", lambda _reqs: "the verdict")
    code, out, err = run_main(["design", "--out", str(tmp_path / "d")])
    assert code == 0, err
    assert "crossover G_KF 0.08992 rad/s, T none in the band, closed loop stable" in out
