"""The small scheduled grid the scheduling tests share: 3 speeds × 3 bearing rates of the
thesis's boat (20, 25, 30 kn; −3, −1, +1 °/s), designed once per test session, and its
scheduled images in both modes (switch over every node, interpolate over every node)."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import pytest

SPEEDS_KN = (20.0, 25.0, 30.0)
RATES_DEG_S = (-3.0, -1.0, 1.0)
DEFAULT = 7  # 30 kn, −1 °/s: next to the thesis's design point


def small_nodes():
    """The designed nodes of the small grid (cached per process: the design is ~2 s)."""
    global _NODES
    if _NODES is None:
        from finhil.plant.vehicle import load as load_vehicle
        from finhil.tools.design.envelope import Grid, design_grid

        _NODES = (Grid(SPEEDS_KN, RATES_DEG_S), design_grid(load_vehicle(None),
                                                             Grid(SPEEDS_KN, RATES_DEG_S),
                                                             "psi-zdot"))
    return _NODES


_NODES = None


def scheduled_images(factory: pytest.TempPathFactory) -> dict[str, Path]:
    """mode → image path, built once per test session."""
    from finhil.firmware_sim.image import FIN_ORDER
    from finhil.plant.vehicle import KNOT
    from finhil.tools.firmware.schedule_build import build_scheduled

    root = factory.getbasetemp() / "scheduled-images"
    paths = {m: root / f"{m}.json" for m in ("switch", "interpolate")}
    if all(p.exists() for p in paths.values()):
        return paths
    root.mkdir(exist_ok=True)
    _grid, nodes = small_nodes()
    arts = [n.design.artifact() for n in nodes]
    shas = [hashlib.sha256(json.dumps(a).encode()).hexdigest() for a in arts]
    v = nodes[0].design.vehicle
    fins = {f: {"max_deflection_rad": v.fins[f].max_deflection_rad,
                "rate_limit_rad_s": v.fins[f].rate_limit_rad_s} for f in FIN_ORDER}
    for mode, p in paths.items():
        img, _rep = build_scheduled(arts, shas, [s * KNOT for s in SPEEDS_KN],
                                    [math.radians(r) for r in RATES_DEG_S], DEFAULT, mode, 10,
                                    fins, [{"speed_kn": n.speed_kn, "rate_deg_s": n.rate_deg_s}
                                           for n in nodes])
        p.write_text(json.dumps(img))
    return paths
