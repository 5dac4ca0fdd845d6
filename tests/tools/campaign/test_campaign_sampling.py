"""Sampling and the perturbed plant: a case's parameters are a pure function of the campaign's
seed and the sample's index (property-tested), within their laws, and they change the vehicle
exactly as the campaign file says, in memory, leaving the nominal vehicle alone."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from finhil.plant.vehicle import KNOT
from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.campaign.perturb import coefficient_factors, perturbed
from finhil.tools.campaign.sampling import case_seed, sample, sample_faults
from finhil.tools.campaign.spec import from_dict

SPEC = from_dict({
    "seed": 5, "cases": 10, "speed_kn": {"uniform": [28.0, 32.0]},
    "arm": [{"controller": "psi-zdot", "scenario": "step-small"}],
    "coefficients": {"group": {"zm": {"equations": ["Z", "M"], "error": {"uniform": [-.2, .2]}},
                               "yaw": {"names": ["Nr", "Nv"], "independent": True,
                                       "error": {"normal": [0.0, 0.1]}}},
                     "each": {"Zds": {"normal": [0.0, 0.1]}}},
    "initial": {"theta_deg": {"normal": [0.0, 1.0]}, "z_m": {"uniform": [-5.0, 5.0]}},
    "sensors": {"depth": {"noise_std": {"uniform": [0.0, 0.1]}, "bias": {"normal": [0, 1]}}},
    "servo": {"rudder": {"rate_limit": {"uniform": [-0.5, -0.1]},
                         "natural_frequency": {"uniform": [0.1, 0.2]}}},
})


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**63), k=st.integers(0, 10**6))
def test_a_sample_depends_only_on_seed_and_index(seed: int, k: int) -> None:
    spec = SPEC.__class__(**{**SPEC.__dict__, "seed": seed})
    a = sample(spec, k)
    sample(spec, k + 1)  # drawing others in between changes nothing
    assert sample(spec, k) == a
    assert a[0] == case_seed(seed, k)
    assert 0 <= a[0] < 2**63 and 0 <= a[2] < 2**32
    p = a[1]
    assert list(p) == list(spec.parameters)  # every parameter, in the file's order
    assert 28.0 <= p["speed_kn"] <= 32.0 and -0.2 <= p["group.zm"] <= 0.2
    assert 0.0 <= p["sensor.depth.noise_std"] <= 0.1


def test_seeds_are_numpy_seedsequence_spawns_and_distinct() -> None:
    s = np.random.SeedSequence(5, spawn_key=(3,)).generate_state(2, np.uint32)
    assert case_seed(5, 3) == (int(s[0]) << 31) | (int(s[1]) >> 1)
    seeds = {case_seed(5, k) for k in range(2000)}
    assert len(seeds) == 2000
    assert case_seed(5, 0) != case_seed(6, 0)


def test_the_laws_are_the_ones_named() -> None:
    """Over 2000 samples: uniform mean and range, normal mean and deviation (seeded: exact)."""
    draws = [sample(SPEC, k)[1] for k in range(2000)]
    sp = np.array([d["speed_kn"] for d in draws])
    th = np.array([d["init.theta_deg"] for d in draws])
    assert abs(sp.mean() - 30.0) < 0.1 and sp.min() >= 28 and sp.max() <= 32
    assert abs(np.std(sp) - 4 / math.sqrt(12)) < 0.05
    assert abs(th.mean()) < 0.06 and abs(th.std() - 1.0) < 0.05


def test_the_perturbed_plant_is_what_the_file_says() -> None:
    v = load_vehicle(None)
    nominal = dict(v.coefficients)
    _seed, p, _sensor = sample(SPEC, 7)
    f = coefficient_factors(SPEC, p)
    assert f["Zw"] == 1 + p["group.zm"] and f["Mq"] == 1 + p["group.zm"]
    assert f["Zds"] == (1 + p["group.zm"]) * (1 + p["coef.Zds"])  # group and own error multiply
    assert f["Nr"] == 1 + p["coef.Nr"] and f["Nv"] == 1 + p["coef.Nv"]
    assert "Yv" not in f and "Xuu" not in f
    plant = perturbed(v, SPEC, p)
    pv = plant.vehicle
    for n, c in nominal.items():
        assert pv.coefficients[n] == c * f.get(n, 1.0)
    assert v.coefficients == nominal  # the nominal vehicle is untouched
    assert pv.fins["rudder"].rate_limit_rad_s == v.fins["rudder"].rate_limit_rad_s * (
        1 + p["servo.rudder.rate_limit"])
    assert pv.fins["rudder"].natural_frequency_rad_s == v.fins["rudder"].natural_frequency_rad_s \
        * (1 + p["servo.rudder.natural_frequency"])
    assert pv.fins["stern"] == v.fins["stern"]
    assert pv.sensors["depth"].noise_std == p["sensor.depth.noise_std"]
    assert pv.sensors["depth"].bias == p["sensor.depth.bias"]
    assert plant.sensors
    assert plant.speed_mps == p["speed_kn"] * KNOT
    assert plant.offsets == {"theta": math.radians(p["init.theta_deg"]), "z": p["init.z_m"]}


FAULTS = from_dict({
    **SPEC.raw,
    "faults": {"rearm_after_s": 2.0, "one_of": [
        {"name": "jam", "target": "fin.stern", "type": "jammed", "weight": 3.0,
         "t_s": {"uniform": [100.0, 150.0]}, "duration_s": {"uniform": [5.0, 20.0]},
         "value": {"uniform": [-6.0, 6.0]}},
        {"name": "late", "target": "frame.SENS_DEPTH", "type": "delay", "t_s": 120.0,
         "duration_s": 10.0, "value": {"uniform": [1.0, 4.0]}},
        {"name": "reset", "target": "firmware", "type": "reset",
         "t_s": {"uniform": [50.0, 60.0]}}],
        "each": [{"name": "bias", "target": "sensor.depth_rate", "type": "bias",
                  "probability": 0.25, "t_s": 200.0, "duration_s": 10.0,
                  "value": {"uniform": [-0.1, 0.1]}}]}}, "faults.toml")


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**63), k=st.integers(0, 10**6))
def test_a_sample_s_faults_depend_only_on_seed_and_index(seed: int, k: int) -> None:
    """The same faults for the same (seed, index), whatever was drawn before; within their
    laws; the choice one-hot; a delay in whole periods; NaN for what was not injected; and the
    faults take nothing from the parameters' stream (the same parameters as without them)."""
    spec = FAULTS.__class__(**{**FAULTS.__dict__, "seed": seed})
    cols, entries = sample_faults(spec, k)
    sample_faults(spec, k + 1)
    assert _nan_equal(sample_faults(spec, k), (cols, entries))
    assert list(cols) == spec.faults.columns()
    assert sum(cols[f"fault.{n}"] for n in ("jam", "late", "reset")) == 1.0  # exactly one
    assert len(entries) == 1 + cols["fault.bias"]
    for e in entries:
        assert set(e) <= {"t_s", "target", "type", "duration_s", "value"}
    if cols["fault.jam"]:
        assert 100 <= cols["fault.jam.t_s"] <= 150 and -6 <= cols["fault.jam.value"] <= 6
    else:
        assert math.isnan(cols["fault.jam.t_s"]) and math.isnan(cols["fault.jam.value"])
    if cols["fault.late"]:
        assert cols["fault.late.value"] in (1.0, 2.0, 3.0, 4.0)
        assert next(e for e in entries if e["type"] == "delay")["value"] == cols[
            "fault.late.value"]
    plain = SPEC.__class__(**{**SPEC.__dict__, "seed": seed})
    assert sample(spec, k) == sample(plain, k)


def _nan_equal(a, b) -> bool:
    """Equal, NaN equal to NaN (JSON writes both as NaN)."""
    import json

    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_the_fault_choice_follows_its_weights_and_probabilities() -> None:
    """Over 3000 samples (seeded: exact): the one_of choice in proportion 3 : 1 : 1, the `each`
    fault with its probability 0.25, the drawn times uniform over their ranges."""
    draws = [sample_faults(FAULTS, k)[0] for k in range(3000)]
    jam = np.array([d["fault.jam"] for d in draws])
    late = np.array([d["fault.late"] for d in draws])
    bias = np.array([d["fault.bias"] for d in draws])
    assert abs(jam.mean() - 0.6) < 0.03 and abs(late.mean() - 0.2) < 0.03
    assert abs(bias.mean() - 0.25) < 0.03
    t = np.array([d["fault.jam.t_s"] for d in draws if d["fault.jam"]])
    assert abs(t.mean() - 125.0) < 1.0 and t.min() >= 100 and t.max() <= 150
    delays = {d["fault.late.value"] for d in draws if d["fault.late"]}
    assert delays == {1.0, 2.0, 3.0, 4.0}


def test_a_case_s_scenario_gets_its_faults_and_the_operator_s_rearming() -> None:
    """The drawn faults join the scenario's (none in step-small) as checked Faults, and the
    operator re-arms `rearm_after_s` after each drawn fault's end (a reset: after its start)."""
    from finhil.tools.campaign.case import with_faults
    from finhil.tools.session.scenario import load as load_scenario

    scen = load_scenario("step-small")
    for k in range(6):
        _cols, entries = sample_faults(FAULTS, k)
        got = with_faults(scen, FAULTS, k)
        assert list(got.fault_entries) == entries
        faults = got.faults(0.1)
        assert [(f.target, f.type) for f in faults] == [(e["target"], e["type"])
                                                        for e in entries]
        want = sorted(e["t_s"] + e.get("duration_s", 0.0) + 2.0 for e in entries)
        assert list(got.rearm_s) == want
    assert with_faults(scen, SPEC, 0) is scen
