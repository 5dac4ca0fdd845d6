"""Sensors: the truth state as the boat's instruments report it, with optional noise, bias and
quantization (off by default; seeded when on), in the units the CAN database carries.

Channels: body rates p q r, attitude φ θ ψ (ψ wrapped to [0, 2π)), heading rate ψ̇ as a rate
gyro gives it (the earth-frame yaw rate, eq. 2-13), depth z and depth rate ż (eq. 2-14), and
speed through water u v w.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from finhil.plant.dynamics import STATE_INDEX, depth_rate, heading_rate
from finhil.plant.vehicle import Sensor

TAU = 2.0 * math.pi


def wrap_2pi(a: float) -> float:
    """a in [0, 2π): `a % 2π` alone returns 2π for tiny negative a (rounding)."""
    w = a % TAU
    return 0.0 if w >= TAU else w


CHANNELS = ("p", "q", "r", "phi", "theta", "psi", "psidot", "depth", "depth_rate", "u", "v", "w")


_P, _Q, _R, _PHI, _THETA, _U, _V, _W, _PSI, _Z = (STATE_INDEX[n] for n in (
    "p", "q", "r", "phi", "theta", "u", "v", "w", "psi", "z"))


def truth(x: Sequence[float]) -> dict[str, float]:
    """The exact value of every channel for a 12-element state."""
    return {"p": x[_P], "q": x[_Q], "r": x[_R], "phi": x[_PHI], "theta": x[_THETA],
            "u": x[_U], "v": x[_V], "w": x[_W], "psi": wrap_2pi(x[_PSI]),
            "psidot": heading_rate(x), "depth": x[_Z], "depth_rate": depth_rate(x)}


class SensorSuite:
    """Measured values with each channel's error model."""

    def __init__(self, models: dict[str, Sensor], seed: int | None = None,
                 enabled: bool = False) -> None:
        self.models = models
        self.enabled = enabled
        self.rng = np.random.default_rng(seed)

    def measure(self, x: Sequence[float]) -> dict[str, float]:
        vals = truth(x)
        if not self.enabled:
            return vals
        out = {}
        for k, v in vals.items():
            m = self.models.get(k)
            if m is None:
                out[k] = v
                continue
            v = v + m.bias + (self.rng.normal(0.0, m.noise_std) if m.noise_std else 0.0)
            if m.resolution:
                v = round(v / m.resolution) * m.resolution
            out[k] = v
        if "psi" in out:
            out["psi"] = wrap_2pi(out["psi"])
        return out
