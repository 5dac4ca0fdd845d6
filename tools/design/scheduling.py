"""`finhil schedule`'s library side: designs over the envelope, their regions, the chosen cover,
the plots and the scheduled images, written to one folder.

DIR/designs/NN.json (one design.json per node), DIR/regions.json (per node: where it is, how it
was trimmed, robust / performs / region as lists of node numbers, the short simulations'
metrics; the chosen rows and columns and what they leave uncovered), DIR/regions.png (Fig 5-12:
the speed × bearing-rate envelope, each chosen point's regions outlined, the cover shaded),
DIR/fw-scheduled-switch.json (the chosen points, switched with hysteresis) and
DIR/fw-scheduled-interpolate.json (every node, blended), each with its build report. For r–θ
the images' rate axis is the yaw rate r its firmware reads (`rate_breaks`).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from pathlib import Path

from finhil.firmware_sim.image import FIN_ORDER
from finhil.plant.vehicle import KNOT
from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.design.envelope import Grid, design_grid, nearest
from finhil.tools.design.regions import (
    PerformanceSpec,
    choose_cover,
    performance_matrix,
    robust_matrix,
)
from finhil.tools.design.regions_plot import plot_envelopes
from finhil.tools.firmware.build import DEFAULT_RATE_HZ
from finhil.tools.firmware.schedule_build import build_scheduled
from finhil.tools.output import ensure_dir, write_atomic

IMAGES = {"switch": "fw-scheduled-switch.json", "interpolate": "fw-scheduled-interpolate.json"}


def _point(n) -> dict:
    return {"speed_kn": n.speed_kn, "rate_deg_s": n.rate_deg_s, "reachable": n.reachable,
            "propeller_speed_kn": n.propeller_speed_kn, "rudder_deg": n.rudder_deg,
            "trim": n.achieved}


def run_schedule(controller: str, out: Path, grid: Grid | None = None,
                 vehicle_name: str | None = None, spec: PerformanceSpec | None = None,
                 rate_hz: int = DEFAULT_RATE_HZ,
                 progress: Callable[[str], None] | None = None) -> dict:
    """The whole of `finhil schedule` for one controller; returns the summary it prints."""
    grid = grid or Grid()
    spec = spec or PerformanceSpec()
    say = progress or (lambda _t: None)
    ensure_dir(out)
    vehicle = load_vehicle(vehicle_name)
    nodes = design_grid(vehicle, grid, controller, progress=say)
    say("robustness: eq. 3-2 with E_pre from every node's linearization")
    robust = robust_matrix(nodes)
    performs, detail = performance_matrix(nodes, grid, spec, progress=say)
    region = robust & performs
    rows, cols, cov = choose_cover(region, grid)
    ensure_dir(out / "designs")
    arts, shas = [], []
    for k, n in enumerate(nodes):
        art = n.design.artifact()
        text = json.dumps(art, indent=1, allow_nan=False) + "\n"
        write_atomic(out / "designs" / f"{k:02d}.json", text)
        arts.append(art)
        shas.append(hashlib.sha256(text.encode()).hexdigest())
    regions = {
        "controller": controller, "vehicle": vehicle.name,
        "grid": {"speeds_kn": list(grid.speeds_kn), "rates_deg_s": list(grid.rates_deg_s),
                 "max_rudder_deg": grid.max_rudder_deg,
                 "note": "speed = u through the water (the speed log); nodes speed-major"},
        "spec": spec.__dict__,
        "nodes": [{**_point(n), "index": k,
                   "robust": [int(g) for g in robust[k].nonzero()[0]],
                   "performs": [int(g) for g in performs[k].nonzero()[0]],
                   "region": [int(g) for g in region[k].nonzero()[0]],
                   "simulations": {str(g): r for (kk, g), r in detail.items() if kk == k}}
                  for k, n in enumerate(nodes)],
        "chosen": {"speed_rows": rows, "rate_columns": cols,
                   "points": [grid.index(a, b) for a in rows for b in cols],
                   "covered": [int(g) for g in cov.nonzero()[0]],
                   "uncovered": [int(g) for g in (~cov).nonzero()[0]]},
    }
    write_atomic(out / "regions.json", json.dumps(regions, indent=1, allow_nan=False) + "\n")
    plot_envelopes([regions], out / "regions.png",
                   note=f"performs: settling ≤ {spec.settling_s:g} s, |ż| ≤ "
                        f"{spec.zdot_error_m_s:g} m/s, depth ≤ {spec.depth_excursion_m:g} m "
                        f"after a {spec.step_deg_s:g} °/s step")
    fins = {f: {"max_deflection_rad": vehicle.fins[f].max_deflection_rad,
                "rate_limit_rad_s": vehicle.fins[f].rate_limit_rad_s} for f in FIN_ORDER}
    home = nearest(grid, vehicle.design_speed_kn, _design_rate(nodes, grid, vehicle))
    written = ["regions.json", "regions.png", "designs/"]
    images = {}
    for mode, name in IMAGES.items():
        say(f"building the {mode} image")
        r_s, c_s = (rows, cols) if mode == "switch" else (range(grid.shape[0]),
                                                          range(grid.shape[1]))
        idx = [grid.index(a, b) for a in r_s for b in c_s]
        sp = [grid.speeds_kn[a] for a in r_s]
        rt = rate_breaks(controller, [[nodes[grid.index(a, b)] for a in r_s] for b in c_s])
        default = min(range(len(idx)), key=lambda i: (idx[i] != home, _dist(grid, idx[i],
                                                                            home)))
        image, report = build_scheduled(
            [arts[i] for i in idx], [shas[i] for i in idx], [s * KNOT for s in sp],
            rt, default, mode, rate_hz, fins,
            [{**_point(nodes[i]), "node": i} for i in idx])
        write_atomic(out / name, json.dumps(image, indent=1) + "\n")
        write_atomic(out / name.replace(".json", ".report.json"),
                     json.dumps(report, indent=1, default=str) + "\n")
        written += [name, name.replace(".json", ".report.json")]
        images[mode] = {"path": str(out / name), "sets": len(idx),
                        "crc32": image["crc32"], "default_node": idx[default],
                        "all_sets_stable": all(s["stable"] for s in report["sets_quantized"])}
    return {"controller": controller, "nodes": len(nodes),
            "reachable": sum(n.reachable for n in nodes),
            "chosen_points": regions["chosen"]["points"],
            "uncovered": regions["chosen"]["uncovered"], "images": images,
            "out": str(out), "written": written}


def rate_breaks(controller: str, columns: list[list]) -> list[float]:
    """The rate axis's breakpoints (rad/s), one per grid column, in what the firmware reads as
    its bearing rate: ψ̇ for ψ̇–ż (the nodes' own rates); for r–θ the yaw rate r of the
    column's trims (r = ψ̇ cos φ cos θ in a steady turn: the mean over the column's reachable
    nodes, all of them if none is)."""
    if controller == "psi-zdot":
        return [math.radians(col[0].rate_deg_s) for col in columns]
    out = []
    for col in columns:
        use = [n for n in col if n.reachable] or col
        out.append(float(sum(n.lin.trim.state[5] for n in use) / len(use)))
    return out


def _dist(grid: Grid, a: int, b: int) -> int:
    nr = len(grid.rates_deg_s)
    return abs(a // nr - b // nr) + abs(a % nr - b % nr)


def _design_rate(nodes, grid: Grid, vehicle) -> float:
    """The bearing rate of the vehicle file's design point (its turn at the design rudder)."""
    from finhil.plant.dynamics import heading_rate
    from finhil.tools.design.point import design_point

    lin = design_point(vehicle, None, None)
    return math.degrees(heading_rate(lin.trim.state))
