"""Benchmark of the plant in a sea (issue 32). A script, not a test.

    python bench/bench_sea.py [--repeat N] [--components N ...]

For the thesis vehicle at its design speed and 20 m, the wall time of 600 s simulated
(6000 RK4 steps of 0.1 s, 24 000 right-hand sides, each with the wave loads over the hull's
stations × the sea's components) with the compiled kernel, per step and per (station ×
component) term, for a long-crested JONSWAP sea of N components; and the calm plant's 600 s
for comparison. Median and min over the repeats.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from finhil.plant import trim as trim_mod
from finhil.plant.dynamics import Plant
from finhil.plant.environment import parse_environment
from finhil.plant.integrate import rk4_step
from finhil.plant.vehicle import load

STEPS, DT = 6000, 0.1


def _run(plant: Plant, x0: list[float], u: list[float]) -> float:
    t0 = time.perf_counter()
    x = x0
    for i in range(STEPS):
        x = rk4_step(plant, x, u, DT, i * DT)
    return time.perf_counter() - t0


def measure(repeat: int = 5, components: tuple[int, ...] = (10, 30, 100)) -> dict:
    """The calm plant's and each sea's 600 s (wall seconds, every repeat), with the setting and
    the machine's 1-min load average at the start and at the end."""
    load_start = os.getloadavg()[0]
    v = load("thesis-30kt")
    tr = trim_mod.at(Plant(v), v.design_speed_mps, 0.0)
    x0 = list(tr.state)
    x0[10] = 20.0
    u = list(tr.controls)
    calm = Plant(v)
    rk4_step(calm, x0, u, DT)
    out = {"steps": STEPS, "dt_s": DT, "speed_mps": v.design_speed_mps,
           "stations": len(v.crossflow.x_m), "repeat": repeat, "cpus": os.cpu_count(),
           "calm_s": [_run(calm, x0, u) for _ in range(repeat)], "sea_s": {}}
    for n in components:
        env = parse_environment({"spectrum": "jonswap", "hs_m": 1.88, "tp_s": 8.8,
                                 "components": n, "seed": 1}, "bench")
        plant = Plant(v, environment=env)
        rk4_step(plant, x0, u, DT, 0.0)  # compile / load
        out["sea_s"][n] = [_run(plant, x0, u) for _ in range(repeat)]
    out["load"] = (load_start, os.getloadavg()[0])
    return out


def per_term_ns(data: dict, n: int) -> float:
    """The median 600 s of `n` components per (RK4 stage × station × component) term, in ns."""
    return statistics.median(data["sea_s"][n]) / (STEPS * 4 * data["stations"] * n) * 1e9


def report(data: dict) -> list[str]:
    """The CLI's lines: the setting, then median / min, per step and per term for each sea."""
    calm = data["calm_s"]
    lines = [f"thesis-30kt at {data['speed_mps']:.2f} m/s, 20 m; 600 s = {STEPS} RK4 steps; "
             f"{data['stations']} stations; {data['repeat']} repeats; load average "
             f"{data['load'][0]:.2f}",
             "sea                  600 s median / min, s   per step µs   per term ns",
             f"calm                 {statistics.median(calm):8.3f} / {min(calm):.3f}"
             f"      {statistics.median(calm) / STEPS * 1e6:8.1f}"]
    for n, times in data["sea_s"].items():
        med = statistics.median(times)
        lines.append(f"JONSWAP, {n:4d} comps  {med:8.3f} / {min(times):.3f}      "
                     f"{med / STEPS * 1e6:8.1f}      {per_term_ns(data, n):6.1f}")
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--components", type=int, nargs="+", default=[10, 30, 100])
    a = p.parse_args()
    print("\n".join(report(measure(a.repeat, tuple(a.components)))))


if __name__ == "__main__":
    main()
