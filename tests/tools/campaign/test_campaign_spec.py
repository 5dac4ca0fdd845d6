"""Campaign files: the shipped one loads by name; every bad input is one line naming the file,
the key and the reason (CampaignError; `finhil campaign` exits 2 without a traceback)."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_support import run_main
from hypothesis import given, settings
from hypothesis import strategies as st

from finhil.tools.campaign.spec import CampaignError, from_dict, load
from finhil.tools.spec.requirements import shipped

GOOD = {"seed": 1, "cases": 2, "arm": [{"controller": "psi-zdot", "scenario": "step-small"}]}


def test_the_shipped_campaign_loads_by_name() -> None:
    spec = load("coefficient-tolerance")
    assert spec.name == "coefficient-tolerance"
    assert [a.controller for a in spec.arms] == ["psi-zdot", "r-theta"] * 2
    assert [a.design for a in spec.arms] == ["reference"] * 2 + ["settling"] * 2
    assert len({a.name for a in spec.arms}) == 4
    assert spec.total_cases == 4 * spec.cases
    assert {"group.Z", "group.M", "coef.Mds", "speed_kn"} <= set(spec.parameters)
    # judged by requirement ids, both arms alike: the limits are the specification's
    ids = ["2.5-settling", "2.5-steady-state", "servo-rate", "servo-deflection",
           "depth-excursion"]
    assert all(a.criteria.ids == ids for a in spec.arms)
    assert spec.arms[0].criteria.requirements.get("depth-excursion").max == shipped().get(
        "depth-excursion").max


def test_an_arm_names_its_design_choices_or_is_refused() -> None:
    """`design` picks the nominal design's choice set (default the reference); an unknown set,
    or a design on an image arm, is refused in one line naming the key."""
    spec = from_dict({**GOOD, "arm": [{"controller": "r-theta", "scenario": "step-small",
                                       "design": "settling"},
                                      {"controller": "psi-zdot", "scenario": "step-small",
                                       "name": "b"}]})
    assert [a.design for a in spec.arms] == ["settling", "reference"]
    with pytest.raises(CampaignError, match=r"arm\[0\]\.design.*must be one of reference"):
        from_dict({**GOOD, "arm": [{"controller": "psi-zdot", "scenario": "step-small",
                                    "design": "fast"}]})
    with pytest.raises(CampaignError, match=r"arm\[0\]\.design.*an image arm"):
        from_dict({**GOOD, "arm": [{"image": "fw-image.json", "scenario": "step-small",
                                    "design": "settling"}]})


def test_an_arm_switches_a_requirement_off_over_the_campaign() -> None:
    spec = from_dict({**GOOD, "criteria": {"2.5-settling": True, "depth-excursion": True},
                      "arm": [{"controller": "psi-zdot", "scenario": "step-small",
                               "criteria": {"depth-excursion": False}},
                              {"controller": "r-theta", "scenario": "step-small"}]})
    assert spec.arms[0].criteria.ids == ["2.5-settling"]
    assert spec.arms[1].criteria.ids == ["2.5-settling", "depth-excursion"]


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
    ({"coefficients": {"group": {"g": {"names": 3}}}}, "[coefficients.group.g.names]",
     "list of names"),
    ({"coefficients": {"group": {"g": {"equations": [1]}}}},
     "[coefficients.group.g.equations]", "list of names"),
    ({"initial": {"theta_rad": {"normal": [0, 1]}}}, "[initial]", "unknown key(s): theta_rad"),
    ({"sensors": {"depth": {"noise_std": {"normal": [0, 1]}}}}, "[sensors.depth.noise_std]",
     "uniform"),
    ({"servo": {"rudder": {"rate_limit": {"uniform": [-1.5, 0]}}}},
     "[servo.rudder.rate_limit]", "positive"),
    ({"criteria": {"firmware_saturation": -1}}, "[criteria]", "≥ 0"),
    ({"criteria": {"overshoot": 1}}, "[criteria]", "overshoot: neither a requirement of thesis"),
    ({"criteria": {"settling_time_s": 60.0}}, "[criteria]", "neither a requirement"),
    ({"criteria": {"failsafe_events": True}}, "[criteria]", "or false (not judged)"),
    ({"criteria": {"2.5-settling": 60.0}}, "[criteria]", "must be true (judged by thesis"),
    ({"criteria": {"2.5-crossover": True}}, "[criteria]", "judges design, not a run"),
])
def test_bad_campaigns_are_refused_naming_file_key_and_reason(change: dict, key: str,
                                                             reason: str) -> None:
    assert_refused({**GOOD, **change}, key, reason)


@pytest.mark.parametrize(("change", "key", "reason"), [
    ({"speed_kn": {"uniform": [-5.0, 5.0]}}, "[speed_kn]", "got -5 … 5 kn"),
    ({"speed_kn": {"uniform": [0.0, 5.0]}}, "[speed_kn]", "must sample positive speeds"),
    ({"speed_kn": {"normal": [3.0, 1.0]}}, "[speed_kn]", "got -1 … 7 kn"),
    ({"rate_hz": 100_000}, "[rate_hz]", "at most 200"),
    ({"arm": [{"controller": "psi-zdot", "scenario": "no-such-scenario"}]},
     "[arm[0].scenario]", "unknown scenario 'no-such-scenario'"),
    ({"arm": [{"controller": "r-theta", "scenario": "appendix-c"}]}, "[arm[0].scenario]",
     "no r-theta equivalent"),
])
def test_what_a_campaign_samples_and_flies_is_checked_at_load(change: dict, key: str,
                                                            reason: str) -> None:
    """Issue 28: a negative sampled speed, an arm's unknown or unplayable scenario were found
    only inside the Dask workers (a traceback, 13 lines naming no file); now at load."""
    assert_refused({**GOOD, **change}, key, reason)


def test_an_arms_image_is_read_at_load(tmp_path: Path) -> None:
    bad = tmp_path / "img.json"
    bad.write_text("[" * 100_000)
    assert_refused({**GOOD, "arm": [{"image": str(bad), "scenario": "step-small"}]},
                   "[arm[0].image]", "nested deeper than")


def assert_refused(data: dict, key: str, reason: str) -> None:
    """`data` is refused in one line: the file, the key in brackets, the reason."""
    with pytest.raises(CampaignError) as exc:
        from_dict(data, path="c.toml")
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


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10, 10), st.floats(allow_nan=True),
              st.text(max_size=8)),
    lambda inner: st.one_of(st.lists(inner, max_size=3),
                            st.dictionaries(st.sampled_from(["uniform", "normal", "x", "names",
                                                             "error", "equations"]), inner,
                                            max_size=3)),
    max_leaves=8)


@settings(max_examples=150, deadline=None)
@given(key=st.sampled_from(["speed_kn", "initial", "sensors", "servo", "coefficients",
                            "coefficients.group.g", "coefficients.each", "criteria", "cases",
                            "seed", "rate_hz", "arm"]), value=json_values)
def test_any_value_is_accepted_or_refused_in_one_line(key: str, value) -> None:
    """The parser never fails with anything but a one-line CampaignError naming the file."""
    data = {**GOOD}
    if key.startswith("coefficients."):
        _top, sub, *rest = key.split(".")
        data["coefficients"] = {sub: {rest[0]: value} if rest else value}
    else:
        data[key] = value
    try:
        from_dict(data, path="c.toml")
    except CampaignError as exc:
        assert str(exc).startswith("c.toml: [") and "\n" not in str(exc)


def test_a_resumed_campaign_reuses_its_nominal_images(tmp_path: Path,
                                                      tmp_path_factory) -> None:
    """An arm's image already in DIR is used as it is, not designed again."""
    from builds import shared_image

    from finhil.tools.campaign.case import image_path
    from finhil.tools.campaign.driver import build_images

    spec = from_dict(GOOD, path=str(tmp_path / "c.toml"))
    target = image_path(spec, spec.arms[0], tmp_path)
    target.parent.mkdir(parents=True)
    target.write_bytes(shared_image(tmp_path_factory).read_bytes())
    stamp = target.stat().st_mtime_ns
    said: list[str] = []
    build_images(spec, tmp_path, said.append)
    assert said == [] and target.stat().st_mtime_ns == stamp


def test_a_settling_arm_builds_the_settling_design(tmp_path: Path) -> None:
    """An arm's `design = "settling"` is the design its nominal image is built from: the
    design.json in DIR/images/<arm>/ carries the settling choices' integrator noise (the
    reference's carries none)."""
    import json

    from finhil.tools.campaign.case import image_path
    from finhil.tools.campaign.driver import build_images
    from finhil.tools.design.point import SETTLING_CHOICES

    spec = from_dict({**GOOD, "arm": [{"controller": "r-theta", "scenario": "step-small",
                                       "design": "settling"}]}, path=str(tmp_path / "c.toml"))
    said: list[str] = []
    build_images(spec, tmp_path, said.append)
    assert len(said) == 1 and "settling choices" in said[0]
    art = json.loads((image_path(spec, spec.arms[0], tmp_path).parent / "design" /
                      "design.json").read_text())
    assert art["integrator_noise"] == list(SETTLING_CHOICES["r-theta"]["integrator_noise"])
    assert art["q"] == SETTLING_CHOICES["r-theta"]["q"]


def test_the_documented_example_is_a_valid_campaign() -> None:
    """The campaign file in finhil.tools.campaign.spec's docstring parses as written."""
    import tomllib

    from finhil.tools.campaign import spec as spec_mod

    doc = spec_mod.__doc__
    body = doc[doc.index('    name = "coefficient-tolerance"'):doc.index("A distribution is")]
    data = tomllib.loads("\n".join(line[4:] for line in body.splitlines()))
    got = from_dict(data, path="example.toml")
    assert {"speed_kn", "group.heave", "coef.Zds", "init.theta_deg", "sensor.depth.noise_std",
            "sensor.depth.bias", "servo.rudder.rate_limit",
            "servo.rudder.natural_frequency"} == set(got.parameters)


def fault(**kw) -> dict:
    """A valid fault candidate with `kw` changed (None: the key left out)."""
    e = {"target": "fin.rudder", "type": "stuck", "t_s": {"uniform": [100.0, 150.0]},
         "duration_s": {"uniform": [5.0, 20.0]}, **kw}
    return {k: v for k, v in e.items() if v is not None}


def with_faults(*one_of, each=(), **top) -> dict:
    return {**GOOD, "faults": {"one_of": list(one_of), "each": list(each), **top}}


def test_fault_plans_load_with_their_columns() -> None:
    spec = from_dict(with_faults(fault(), fault(name="jam", target="fin.stern", type="jammed",
                                               value={"uniform": [-5.0, 5.0]}, weight=2),
                                 each=[fault(name="bias", target="sensor.depth_rate",
                                             type="bias", t_s=120.0, duration_s=10.0,
                                             value={"uniform": [-0.1, 0.1]},
                                             probability=0.3)],
                                 rearm_after_s=2.0, rearm_s=[250]), path="c.toml")
    plan = spec.faults
    assert [c.name for c in plan.one_of] == ["fin.rudder.stuck", "jam"]
    assert plan.one_of[1].weight == 2.0 and plan.each[0].probability == 0.3
    assert plan.rearm_after_s == 2.0 and plan.rearm_s == (250.0,)
    assert plan.columns() == [
        "fault.fin.rudder.stuck", "fault.fin.rudder.stuck.t_s",
        "fault.fin.rudder.stuck.duration_s", "fault.jam", "fault.jam.t_s",
        "fault.jam.duration_s", "fault.jam.value", "fault.bias", "fault.bias.value"]
    assert spec.sampled_columns == list(spec.parameters) + plan.columns()


def test_the_shipped_fault_campaign_loads_by_name() -> None:
    spec = load("fault-tolerance")
    assert [a.controller for a in spec.arms] == ["psi-zdot", "r-theta"]
    kinds = {c.target.split(".")[0] for c in spec.faults.one_of}
    assert kinds == {"fin", "sensor", "frame", "bus", "firmware"}
    c = spec.arms[0].criteria.given
    assert c["fault_reactions_missing"] == 0 and c["faults_unrecovered"] == 0
    assert c["failsafe_events"] is None and c["unexplained_failsafes"] == 0


@pytest.mark.parametrize(("entry", "key", "reason"), [
    (fault(target="fin.keel"), "[faults.one_of[0]]", "unknown fin 'keel'"),
    (fault(type="melted"), "[faults.one_of[0]]", "a fin fault is one of"),
    (fault(target="sensor.depth", type="noise", value={"uniform": [0.0, 0.1]}),
     "[faults.one_of[0]]", "noise on depth needs value in m, 0 < value"),
    (fault(type="slow", value={"uniform": [0.5, 1.5]}), "[faults.one_of[0]]",
     "rate-limit factor in (0, 1] (at t_s = 100, duration_s = 5, value = 1.5"),
    (fault(type="jammed"), "[faults.one_of[0]]", "needs value = its angle"),
    (fault(target="frame.NOPE", type="drop"), "[faults.one_of[0]]", "unknown frame 'NOPE'"),
    (fault(target="frame.SENS_DEPTH", type="delay", value={"uniform": [0.0, 3.0]}),
     "[faults.one_of[0]]", "a delay needs value = whole periods"),
    (fault(t_s={"uniform": [250.0, 299.0]}), "[faults.one_of[0]]",
     "duration_s must be > 0 and end within the scenario"),
    (fault(t_s={"uniform": [-1.0, 5.0]}), "[faults.one_of[0]]", "t_s must lie within"),
    (fault(t_s={"normal": [100.0, 5.0]}), "[faults.one_of[0].t_s]",
     "a number or { uniform = [low, high] }"),
    (fault(t_s=None), "[faults.one_of[0].t_s]", "is missing"),
    (fault(t_s="soon"), "[faults.one_of[0].t_s]", "must be a number"),
    (fault(type="clear"), "[faults.one_of[0].type]", "'clear' has no place"),
    (fault(target=3), "[faults.one_of[0].target]", "must be a string"),
    (fault(weight=0), "[faults.one_of[0].weight]", "must be a number > 0"),
    (fault(probability=0.5), "[faults.one_of[0]]", "unknown key(s): probability"),
    (fault(colour="red"), "[faults.one_of[0]]", "unknown key(s): colour"),
    (fault(name="a b"), "[faults.one_of[0].name]", "non-empty word"),
])
def test_bad_fault_candidates_are_refused_in_one_line(entry: dict, key: str, reason: str) -> None:
    assert_refused(with_faults(entry), key, reason)


@pytest.mark.parametrize(("data", "key", "reason"), [
    ({"faults": {}}, "[faults]", "lists no fault"),
    ({"faults": {"one_of": {}}}, "[faults.one_of]", "must be a list of tables"),
    ({"faults": {"one_of": [fault()], "what": 1}}, "[faults]", "unknown key(s): what"),
    (with_faults(fault(), fault()), "[faults.one_of[1].name]", "names another candidate"),
    (with_faults(each=[fault(probability=1.5)]), "[faults.each[0].probability]",
     "probability in [0, 1]"),
    (with_faults(fault(), rearm_after_s=-1), "[faults.rearm_after_s]", "time ≥ 0 s"),
    (with_faults(fault(), rearm_s=[400.0]), "[faults.rearm_s]", "within every arm's scenario"),
    ({**with_faults(fault()), "arm": [{"controller": "psi-zdot", "scenario": "no-such"}]},
     "[arm[0].scenario]", "unknown scenario 'no-such'"),
])
def test_bad_fault_plans_are_refused_in_one_line(data: dict, key: str, reason: str) -> None:
    assert_refused({**GOOD, **data}, key, reason)


def test_the_command_refuses_a_bad_fault_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('seed = 1\n[[arm]]\ncontroller = "psi-zdot"\nscenario = "step-small"\n'
                   '[[faults.one_of]]\ntarget = "fin.stern"\ntype = "jammed"\nt_s = 100.0\n'
                   'value = { uniform = [0.0, 120.0] }\n')
    code, out, err = run_main(["campaign", str(bad), "--out", str(tmp_path / "o")])
    assert code == 2 and out == "" and err.count("\n") == 1
    assert f"{bad}: [faults.one_of[0]] " in err and "|value| ≤ 90" in err
    assert not (tmp_path / "o").exists()


fault_values = st.one_of(st.none(), st.booleans(), st.floats(allow_nan=True),
                         st.integers(-10**4, 10**4), st.text(max_size=12),
                         st.sampled_from(["fin.stern", "sensor.psidot", "frame.FIN_CMD", "bus",
                                          "firmware", "jammed", "off", "garbage", "delay",
                                          "reset", "clear"]),
                         st.dictionaries(st.sampled_from(["uniform", "normal"]),
                                         st.lists(st.floats(-1e3, 1e3), max_size=3),
                                         max_size=2))


@settings(max_examples=200, deadline=None)
@given(entry=st.dictionaries(st.sampled_from(["target", "type", "t_s", "duration_s", "value",
                                              "weight", "name", "x"]), fault_values,
                             max_size=7),
       group=st.sampled_from(["one_of", "each"]))
def test_any_fault_entry_is_accepted_or_refused_in_one_line(entry: dict, group: str) -> None:
    """Whatever a fault candidate holds: a valid plan, or one line naming the file and key
    (never a traceback from the fault parser)."""
    try:
        spec = from_dict({**GOOD, "faults": {group: [entry]}}, path="c.toml")
    except CampaignError as exc:
        assert str(exc).startswith("c.toml: [faults") and "\n" not in str(exc)
    else:
        assert spec.faults is not None and len(spec.faults.candidates) == 1


def test_the_documented_fault_example_is_valid() -> None:
    """The `[faults]` example in finhil.tools.campaign.spec's docstring parses as written."""
    import tomllib

    from finhil.tools.campaign import spec as spec_mod

    doc = spec_mod.__doc__
    body = doc[doc.index("    [faults]"):doc.index("Every candidate is checked")]
    data = tomllib.loads("\n".join(line[4:] for line in body.splitlines()))
    got = from_dict({**GOOD, **data}, path="example.toml")
    assert [c.name for c in got.faults.candidates] == ["stern-jammed", "sensor.depth_rate.bias"]
