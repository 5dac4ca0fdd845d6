"""Benchmark of the nonlinear plant (issue 2, section 9). A script, not a test.

    python bench/bench_plant.py [--repeat N] [--vehicle NAME ...]

Measures, per vehicle:
  (a) wall time for 600 s of simulated time with fixed fins (the straight trim with the rudder
      stepped to the vehicle's design angle, as `finhil simulate` runs it) at the integration
      step of plant/integrate.py (0.1 s, RK4: 6000 steps, 24 000 right-hand-side calls);
      median and min over N repeats; target ≤ 1.0 s; with the compiled kernel (plant/kernel.py)
      and with the Python reference;
  (b) one right-hand-side evaluation: the kernel's (`Plant.compiled().f`, lists in and out) and
      the reference Plant.f, with the state as a list of floats and, for comparison, as a numpy
      array; one complex evaluation f_complex (used by the linearization and trim);
  (c) one RK4 step (four right-hand sides): the kernel's and the reference's, and per RHS call
      (issue 21: ≤ 5 µs per RHS call);
  (d) for context: one complex-step linearization and one turn trim at the design point.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
import timeit

import numpy as np

from finhil.plant import kernel as kernel_mod
from finhil.plant import trim as trim_mod
from finhil.plant.dynamics import Plant
from finhil.plant.integrate import choose_step, rk4_step_reference, simulate
from finhil.plant.linearize import linearize
from finhil.plant.vehicle import KNOT, VEHICLE_DIR, VehicleError, load

SIM_SECONDS = 600.0
DT = 0.1
TARGET_S = 1.0
RHS_TARGET_US = 5.0  # issue 21: the RHS and the RK4 step at ≤ 5 µs per RHS call


def _median_min(fn, repeat: int) -> tuple[float, float]:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)


def _per_call(fn, number: int, repeat: int) -> float:
    """Median seconds per call over `repeat` timeit batches of `number` calls."""
    return statistics.median(timeit.repeat(fn, number=number, repeat=repeat)) / number


def bench_vehicle(name: str, repeat: int) -> dict[str, object]:
    """All figures for one vehicle."""
    vehicle = load(name)
    plant = Plant(vehicle)
    speed = vehicle.design_speed_mps
    rudder = math.radians(vehicle.design_rudder_deg)
    base = trim_mod.straight(plant, speed)
    controls = [float(c) for c in base.controls]
    controls[2] = rudder
    x0 = [float(a) for a in base.state]

    ref = Plant(vehicle, kernel=False)
    sim_med, sim_min = _median_min(lambda: simulate(plant, x0, controls, SIM_SECONDS, DT),
                                   repeat)
    ref_med, _ = _median_min(lambda: simulate(ref, x0, controls, SIM_SECONDS, DT),
                             max(1, repeat // 2))
    _, xs, _ = simulate(plant, x0, controls, SIM_SECONDS, DT)
    _, xs_ref, _ = simulate(ref, x0, controls, SIM_SECONDS, DT)
    finite = bool(np.all(np.isfinite(xs)))
    identical = bool(np.array_equal(xs, xs_ref))

    x_mid = [float(a) for a in xs[len(xs) // 2]]  # a state in the turn: every term active
    f_list = _per_call(lambda: plant.f(x_mid, controls), 2000, 15)
    xa = np.array(x_mid)
    f_array = _per_call(lambda: plant.f(xa, controls), 500, 9)
    xc, cc = [complex(a) for a in x_mid], [complex(c) for c in controls]
    f_cplx = _per_call(lambda: plant.f_complex(xc, cc), 500, 9)
    k = plant.compiled()
    f_kernel = _per_call(lambda: k.f(x_mid, controls), 5000, 15) if k else float("nan")
    rk4_kernel = (_per_call(lambda: k.rk4_step(x_mid, controls, DT), 5000, 15) if k
                  else float("nan"))
    rk4_ref = _per_call(lambda: rk4_step_reference(plant, x_mid, controls, DT), 500, 9)

    turn_med, _ = _median_min(lambda: trim_mod.turn(plant, speed, rudder), max(3, repeat))
    t = trim_mod.at(plant, speed, rudder)
    lin_med, _ = _median_min(lambda: linearize(plant, t), max(3, repeat))
    fastest = float(np.abs(linearize(plant, t).eigenvalues).max())

    return {
        "vehicle": vehicle.name,
        "speed_kn": speed / KNOT,
        "rudder_deg": vehicle.design_rudder_deg,
        "sim_median_s": sim_med,
        "sim_min_s": sim_min,
        "sim_reference_s": ref_med,
        "identical": identical,
        "finite": finite,
        "f_kernel_us": f_kernel * 1e6,
        "rk4_kernel_us": rk4_kernel * 1e6,
        "rk4_reference_us": rk4_ref * 1e6,
        "f_list_us": f_list * 1e6,
        "f_array_us": f_array * 1e6,
        "f_complex_us": f_cplx * 1e6,
        "turn_trim_ms": turn_med * 1e3,
        "linearize_ms": lin_med * 1e3,
        "fastest_rad_s": fastest,
        "step_s": choose_step(fastest, DT),
    }


def _cpu_name() -> str:
    """The CPU model from /proc/cpuinfo (Linux), else what platform knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="repeats of the 600 s run")
    parser.add_argument("--vehicle", action="append", default=None,
                        help="vehicle name or path (default: npsauv2 and thesis-30kt if present)")
    args = parser.parse_args(argv)
    names = args.vehicle or ["npsauv2"] + (
        ["thesis-30kt"] if (VEHICLE_DIR / "thesis-30kt.toml").is_file() else [])

    print(f"finhil plant benchmark — Python {platform.python_version()}, numpy {np.__version__}, "
          f"{platform.machine()}, {os.cpu_count()} CPUs, {_cpu_name()}")
    print(f"600 s simulated at dt = {DT} s (RK4, {round(SIM_SECONDS / DT)} steps, "
          f"{4 * round(SIM_SECONDS / DT)} RHS calls), {args.repeat} repeats; target "
          f"≤ {TARGET_S:.1f} s")
    why = kernel_mod.why_not()
    print("compiled kernel: " + ("in use (numba)" if why is None else f"NOT in use ({why})")
          + f"; load average {os.getloadavg()[0]:.2f}\n")
    rows = []
    for name in names:
        try:
            rows.append(bench_vehicle(name, args.repeat))
        except (VehicleError, trim_mod.TrimError) as exc:
            print(f"{name}: skipped ({exc})")
    if not rows:
        return 1
    header = (f"{'vehicle':<12} {'design point':>14} {'600 s sim':>18} {'RHS f':>9} "
              f"{'f(ndarray)':>10} {'f_complex':>9} {'turn trim':>9} {'linearize':>9} "
              f"{'|λ|max':>7} {'step':>6} {'target':>6}")
    print(header)
    print(f"{'':<12} {'':>14} {'median / min s':>18} {'µs':>9} {'µs':>10} {'µs':>9} "
          f"{'ms':>9} {'ms':>9} {'rad/s':>7} {'s':>6}")
    print("-" * len(header))
    for r in rows:
        ok = "met" if r["sim_median_s"] <= TARGET_S and r["finite"] else "MISSED"
        point = f"{r['speed_kn']:.3g} kn {r['rudder_deg']:+.3g}°"
        print(f"{r['vehicle']:<12} {point:>14} "
              f"{r['sim_median_s']:>8.3f} / {r['sim_min_s']:<7.3f} {r['f_list_us']:>9.1f} "
              f"{r['f_array_us']:>10.1f} {r['f_complex_us']:>9.1f} {r['turn_trim_ms']:>9.1f} "
              f"{r['linearize_ms']:>9.2f} {r['fastest_rad_s']:>7.3f} {r['step_s']:>6.3g} "
              f"{ok:>6}")
    print("\nRHS f: one Plant.f call with the state as a list of floats (what rk4_step passes);\n"
          "f(ndarray): the same with a numpy array state (element access costs ~3x);\n"
          "step: plant.integrate.choose_step for the fastest pole at the design point.")
    print(f"\n{'vehicle':<12} {'600 s sim, s':>24} {'same floats':>11} "
          f"{'RHS µs':>15} {'RK4 step µs':>17} {'per RHS µs':>11} {'target':>6}")
    print(f"{'':<12} {'kernel / reference':>24} {'':>11} {'kernel / ref':>15} "
          f"{'kernel / ref':>17} {'kernel':>11}")
    for r in rows:
        per_rhs = r["rk4_kernel_us"] / 4
        ok = "met" if per_rhs <= RHS_TARGET_US and r["identical"] else "MISSED"
        print(f"{r['vehicle']:<12} {r['sim_median_s']:>11.3f} / {r['sim_reference_s']:<10.3f} "
              f"{'yes' if r['identical'] else 'NO':>11} "
              f"{r['f_kernel_us']:>6.2f} / {r['f_list_us']:<6.1f} "
              f"{r['rk4_kernel_us']:>7.2f} / {r['rk4_reference_us']:<7.1f} {per_rhs:>11.2f} "
              f"{ok:>6}")
    print("same floats: the kernel's 600 s trajectory equals the reference's bit for bit;\n"
          "RHS: one call from Python, lists in and out (the kernel's includes the conversion);\n"
          "per RHS: the kernel's RK4 step over its four right-hand sides.")
    return 0 if all(r["sim_median_s"] <= TARGET_S for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
