"""A case's plant: the nominal vehicle with its sampled errors applied in memory — coefficients
scaled, servo parameters changed, sensor noise and bias set — and where the run starts (speed,
offsets of the trim state). The firmware image stays the nominal one."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from finhil.plant.vehicle import KNOT, Vehicle
from finhil.tools.campaign.spec import INITIAL, CampaignSpec

_FIN_FIELD = {"rate_limit": "rate_limit_rad_s", "natural_frequency": "natural_frequency_rad_s",
              "damping_ratio": "damping_ratio"}


@dataclass(frozen=True)
class Plant:
    """The perturbed vehicle, the speed the run starts at (None: the image's), the offsets of
    the start state (state name → SI) and whether the sensors' error models are on."""

    vehicle: Vehicle
    speed_mps: float | None
    offsets: dict[str, float]
    sensors: bool


def coefficient_factors(spec: CampaignSpec, params: dict[str, float]) -> dict[str, float]:
    """Each perturbed coefficient's factor (1 + error; errors of a group and of the coefficient
    itself multiply)."""
    f: dict[str, float] = {}
    for g in spec.groups:
        for n in g.names:
            e = params[f"coef.{n}"] if g.independent else params[f"group.{g.name}"]
            f[n] = f.get(n, 1.0) * (1.0 + e)
    for key, e in params.items():
        if key.startswith("coef.") and not any(g.independent and key[5:] in g.names
                                                for g in spec.groups):
            f[key[5:]] = f.get(key[5:], 1.0) * (1.0 + e)
    return f


def perturbed(vehicle: Vehicle, spec: CampaignSpec, params: dict[str, float]) -> Plant:
    """The case's plant from the nominal vehicle and the sampled parameters."""
    coeffs = dict(vehicle.coefficients)
    for n, factor in coefficient_factors(spec, params).items():
        coeffs[n] = coeffs[n] * factor
    fins = dict(vehicle.fins)
    sensors = dict(vehicle.sensors)
    offsets: dict[str, float] = {}
    speed = None
    for key, v in params.items():
        kind, _, rest = key.partition(".")
        if kind == "servo":
            fin, name = rest.split(".")
            field = _FIN_FIELD[name]
            fins[fin] = dataclasses.replace(fins[fin], **{
                field: getattr(fins[fin], field) * (1.0 + v)})
        elif kind == "sensor":
            ch, name = rest.split(".")
            sensors[ch] = dataclasses.replace(sensors[ch], **{name: v})
        elif kind == "init":
            state, unit = INITIAL[rest]
            offsets[state] = offsets.get(state, 0.0) + v * unit
        elif key == "speed_kn":
            speed = v * KNOT
    noisy = any(s.noise_std or s.bias or s.resolution for s in sensors.values())
    v = dataclasses.replace(vehicle, coefficients=coeffs, fins=fins, sensors=sensors)
    if speed is not None and not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be positive, got {speed} m/s")
    return Plant(v, speed, offsets, noisy)
