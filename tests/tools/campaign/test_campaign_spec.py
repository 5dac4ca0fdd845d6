"""Campaign files: the shipped one loads by name; every bad input is one line naming the file,
the key and the reason (CampaignError; `finhil campaign` exits 2 without a traceback)."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_support import run_main

from finhil.tools.campaign.spec import CampaignError, from_dict, load

GOOD = {"seed": 1, "cases": 2, "arm": [{"controller": "psi-zdot", "scenario": "step-small"}]}


def test_the_shipped_campaign_loads_by_name() -> None:
    spec = load("coefficient-tolerance")
    assert spec.name == "coefficient-tolerance"
    assert [a.controller for a in spec.arms] == ["psi-zdot", "r-theta"]
    assert spec.total_cases == 2 * spec.cases
    assert {"group.Z", "group.M", "coef.Mds", "speed_kn"} <= set(spec.parameters)
    # the arm's own criteria over the campaign's
    assert spec.arms[1].criteria.given["depth_excursion_m"] == 20.0
    assert spec.arms[0].criteria.given["depth_excursion_m"] == 10.0
    assert spec.arms[0].criteria.given["settling_time_s"] == 66.0


def test_cases_interleave_the_arms_so_more_cases_keep_every_number() -> None:
    spec = from_dict({**GOOD, "arm": GOOD["arm"] * 1 + [{"controller": "r-theta",
                                                         "scenario": "table-5-1"}]})
    assert [spec.case(i)[1] for i in range(4)] == [0, 0, 1, 1]
    assert [spec.case(i)[0].controller for i in range(4)] == ["psi-zdot", "r-theta"] * 2
    bigger = spec.with_cases(5)
    assert all(bigger.case(i) == spec.case(i) for i in range(4))
    with pytest.raises(CampaignError, match="case 4 does not exist"):
        spec.case(4)


@pytest.mark.parametrize(("change", "key", "reason"), [
    ({"arm": []}, "[arm]", "at least one"),
    ({"arm": [{"scenario": "step-small"}]}, "[arm[0]]", "exactly one of controller and image"),
    ({"arm": [{"controller": "pid", "scenario": "x"}]}, "[arm[0].controller]", "must be one of"),
    ({"cases": 0}, "[cases]", "integer ≥ 1"),
    ({"seed": "x"}, "[seed]", "integer ≥ 0"),
    ({"surprise": 1}, "[top level]", "unknown key(s): surprise"),
    ({"speed_kn": {"uniform": [3, 1]}}, "[speed_kn]", "low ≤ high"),
    ({"speed_kn": {"normal": [30, -1]}}, "[speed_kn]", "sigma ≥ 0"),
    ({"speed_kn": {"gauss": [30, 1]}}, "[speed_kn]", "must be { uniform"),
    ({"speed_kn": {"uniform": [1, float("nan")]}}, "[speed_kn]", "two finite numbers"),
    ({"coefficients": {"each": {"Zzz": {"normal": [0, 1]}}}}, "[coefficients.each.Zzz]",
     "unknown coefficient"),
    ({"coefficients": {"group": {"g": {"equations": ["Q"], "error": {"normal": [0, 1]}}}}},
     "[coefficients.group.g.equations]", "X Y Z K M N"),
    ({"coefficients": {"group": {"g": {"names": ["Zw"]}}}}, "[coefficients.group.g]",
     "missing key 'error'"),
    ({"initial": {"theta_rad": {"normal": [0, 1]}}}, "[initial]", "unknown key(s): theta_rad"),
    ({"sensors": {"depth": {"noise_std": {"normal": [0, 1]}}}}, "[sensors.depth.noise_std]",
     "uniform"),
    ({"servo": {"rudder": {"rate_limit": {"uniform": [-1.5, 0]}}}},
     "[servo.rudder.rate_limit]", "positive"),
    ({"criteria": {"settling_time_s": -1}}, "[criteria]", "≥ 0"),
    ({"criteria": {"overshoot": 1}}, "[criteria]", "unknown key(s): overshoot"),
    ({"faults": {}}, "[faults]", "not supported by campaigns yet"),
])
def test_bad_campaigns_are_refused_naming_file_key_and_reason(change: dict, key: str,
                                                             reason: str) -> None:
    with pytest.raises(CampaignError) as exc:
        from_dict({**GOOD, **change}, path="c.toml")
    msg = str(exc.value)
    assert msg.startswith(f"c.toml: {key} ") and reason in msg and "\n" not in msg


def test_the_command_refuses_a_bad_file_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('seed = 1\n[[arm]]\ncontroller = "psi-zdot"\n')
    code, out, err = run_main(["campaign", str(bad), "--out", str(tmp_path / "o")])
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and f"{bad}: [arm[0].scenario]" in err
    assert not (tmp_path / "o").exists()  # nothing left behind
    code, _out, err = run_main(["campaign", "no-such-campaign", "--out", str(tmp_path / "o")])
    assert code == 2 and "unknown campaign 'no-such-campaign' (shipped: coefficient-tolerance" \
        in err
    bad.write_text("seed = [")
    code, _out, err = run_main(["campaign", str(bad), "--out", str(tmp_path / "o")])
    assert code == 2 and err.startswith(f"finhil campaign: error: {bad}: not valid TOML")
