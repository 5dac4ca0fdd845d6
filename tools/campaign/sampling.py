"""Sampling: every case's parameters from the campaign's seed and the case's plant sample alone
(numpy `SeedSequence`), so a case is the same on any worker, in any order, at any cluster size."""

from __future__ import annotations

import numpy as np

from finhil.tools.campaign.spec import CampaignSpec, Distribution


def case_seed(campaign_seed: int, sample: int) -> int:
    """The 63-bit seed of plant sample `sample`: from SeedSequence(campaign seed, spawn key
    (sample,)), the way numpy spawns independent streams."""
    s = np.random.SeedSequence(campaign_seed, spawn_key=(sample,)).generate_state(2, np.uint32)
    return (int(s[0]) << 31) | (int(s[1]) >> 1)


def draw(rng: np.random.Generator, d: Distribution) -> float:
    """One value of a distribution."""
    if d.kind == "uniform":
        return float(rng.uniform(d.a, d.b))
    return float(rng.normal(d.a, d.b))


def sample(spec: CampaignSpec, sample_index: int) -> tuple[int, dict[str, float], int]:
    """(the case's seed, its parameters in the spec's order, the sensor-noise seed) of plant
    sample `sample_index`: a pure function of the spec's seed and distributions and the index."""
    seed = case_seed(spec.seed, sample_index)
    params_ss, sensor_ss = np.random.SeedSequence(seed).spawn(2)
    rng = np.random.default_rng(params_ss)
    params = {name: draw(rng, d) for name, d in spec.parameters.items()}
    return seed, params, int(sensor_ss.generate_state(1, np.uint32)[0])
