"""Benchmark of the telemetry tap (issue 9 §4): a lockstep run of appendix-c (600 s simulated,
6000 control periods) with and without the tap, interleaved in one process, medians.

Without: `tools.run.simulate` as it is (can.log written by the time master, the scenario played
over MAVLink). With: the same with a `TelemetryTap` (sink `save`, DIR/telemetry.rrd) listening to
every CAN frame and every MAVLink packet — what `finhil run --rerun save` does. Two figures per
run: the stepping loop (`summary["wall_s"]`) and the whole `simulate()` call, which includes
`tap.stop()`: the worker finishing the last columns and closing the file, so nothing is left out
of the cost.
`--in-process` also measures the tap with `process=False` (decoding in the run's own process).

    python bench/bench_telemetry.py [--repeat 3] [--in-process]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from finhil.defaults import PSI_ZDOT

os.environ.setdefault("RERUN_ANALYTICS", "0")


def run_once(img: Path, out: Path, k: int, tap_mode: str | None) -> tuple[float, float, dict]:
    """(loop wall s, simulate() wall s, tap stats) of one appendix-c lockstep run."""
    from finhil.tools.session.config import load_config
    from finhil.tools.session.run import run_scenario
    from finhil.tools.session.scenario import load
    from finhil.tools.telemetry.tap import TelemetryTap

    out.mkdir(parents=True)
    scen = load("appendix-c")
    cfg = load_config(img)
    tap = None
    t0 = time.perf_counter()
    if tap_mode is not None:
        tap = TelemetryTap(out / "telemetry.rrd", scenario=scen, length_m=cfg.vehicle.length,
                           process=tap_mode == "process")
    summary = run_scenario(cfg, scen, out, telemetry=tap).summary
    total = time.perf_counter() - t0
    return summary["wall_s"], total, (tap.stats if tap is not None else {})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--in-process", action="store_true",
                    help="also measure the tap decoding in the run's own process")
    args = ap.parse_args()
    from finhil.tools.session.run import prepare

    modes: list[str | None] = [None, "process"] + (["in-process"] if args.in_process else [])
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        t0 = time.perf_counter()
        img = prepare(tmp, PSI_ZDOT, None, None, None)
        print(f"image prepared in {time.perf_counter() - t0:.1f} s")
        try:
            load = os.getloadavg()[0]
        except OSError:
            load = float("nan")
        res: dict[str | None, list[tuple[float, float]]] = {m: [] for m in modes}
        stats = {}
        k = 0
        for _ in range(args.repeat):
            for m in modes:
                loop, total, st = run_once(img, tmp / f"run{k}", k, m)
                k += 1
                res[m].append((loop, total))
                if st:
                    stats = st
        print(f"load average at start: {load:.2f} ({os.cpu_count()} cores)")
        print(f"appendix-c, 600 s simulated (6000 periods), lockstep, {args.repeat} runs each, "
              "interleaved; medians:")
        base_loop = statistics.median(r[0] for r in res[None])
        base_total = statistics.median(r[1] for r in res[None])
        names = {None: "without tap", "process": "with tap (worker process, default)",
                 "in-process": "with tap (process=False)"}
        for m in modes:
            loop = statistics.median(r[0] for r in res[m])
            total = statistics.median(r[1] for r in res[m])
            line = (f"  {names[m]:<36} loop {loop:6.2f} s, simulate() {total:6.2f} s")
            if m is not None:
                line += (f"   ratio loop {loop / base_loop:.3f}, simulate() "
                         f"{total / base_total:.3f}  [target <= 1.15]")
            print(line)
            print("      all runs (loop / simulate): " + ", ".join(
                f"{a:.2f}/{b:.2f}" for a, b in res[m]))
        if stats:
            rows = stats.get("rows", {})
            print(f"  tap: {stats.get('periods')} periods recorded, {len(rows)} entities, rows "
                  f"per entity min {min(rows.values()) if rows else 0} max "
                  f"{max(rows.values()) if rows else 0}, rejected "
                  f"{sum(stats.get('rejected', {}).values())}, warnings "
                  f"{len(stats.get('warnings', []))}")
            link = stats.get("link", {})
            print(f"  link: {link.get('from_vehicle', 0)} packets from the vehicle, "
                  f"{link.get('from_gcs', 0)} from the ground station, undecodable "
                  f"{link.get('undecodable', 0)}, commanded from the link: "
                  f"{', '.join(link.get('commanded', [])) or 'none'}")
            size = (tmp / f"run{k - 1}" / "telemetry.rrd")
            if size.exists():
                print(f"  telemetry.rrd: {size.stat().st_size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
