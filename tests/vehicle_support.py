"""NPS AUV II for the plant tests: its file, its design point and variants of it (edited copies
validated by the vehicle loader). Every plant test names npsauv2 explicitly: the published figures
they check (Healey & Lienard 1993) belong to it."""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Callable
from pathlib import Path

from finhil.plant.coefficients import NAMES
from finhil.plant.vehicle import KNOT, VEHICLE_DIR, Vehicle, from_dict

NPSAUV2_PATH: Path = VEHICLE_DIR / "npsauv2.toml"
SPEED_MPS: float = 3.0 * KNOT  # npsauv2's design point (3 kn), inside its 1-2.5 m/s range
TURN_RUDDER_RAD: float = math.radians(2.0)  # the thesis's +2 degree turn


def npsauv2_data() -> dict:
    """A fresh, mutable parse of the shipped npsauv2.toml."""
    return tomllib.loads(NPSAUV2_PATH.read_text(encoding="utf-8"))


def variant(edit: Callable[[dict], None] | None = None, name: str = "variant") -> Vehicle:
    """npsauv2 with `edit` applied to a deep copy of its parsed file, validated by from_dict."""
    data = copy.deepcopy(npsauv2_data())
    if edit is not None:
        edit(data)
    return from_dict(data, path=f"<{name}>")


def zero_hydrodynamics(data: dict, keep: tuple[str, ...] = ()) -> None:
    """Set every Gertler–Hagen coefficient to zero except those in `keep`; no cross-flow drag,
    no propulsion resistance (cd0 = 0)."""
    for n in NAMES:
        if n not in keep:
            data["coefficients"][n] = 0.0
    data["crossflow"]["cdy"] = 0.0
    data["crossflow"]["cdz"] = 0.0
    data["propulsion"]["cd0"] = 0.0


def symmetric_inertia(data: dict) -> None:
    """Zero the products of inertia that break port/starboard symmetry (Ixy, Iyz); keep Ixz."""
    data["body"]["inertia_kg_m2"]["Ixy"] = 0.0
    data["body"]["inertia_kg_m2"]["Iyz"] = 0.0
