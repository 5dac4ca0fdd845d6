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
from finhil.tools.campaign.sampling import case_seed, sample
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
