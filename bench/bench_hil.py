"""Benchmark of the HIL loop (issue 7 §10).

(a) lockstep real-time factor of appendix-c (600 s) in the default mode (plant and firmware on
    the in-process virtual bus, cooperative lockstep, can.log written), against (b) a bare loop of
    the same plant, servos and integer compensator with no bus and no codec, in the same run;
(c) with --realtime-minutes M: real-time mode at 10 Hz for M minutes (firmware node in its own
    thread): SYNC → FIN_CMD latency and SYNC period jitter, p50 / p99 / max.

    python bench/bench_hil.py [--repeat 3] [--realtime-minutes 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def prepared_image(tmp: Path) -> Path:
    from finhil.tools.session.run import prepare

    return prepare(tmp, "psi-zdot", None, None, None)


def lockstep(img: Path, tmp: Path, k: int) -> float:
    from finhil.tools.session.config import load_config
    from finhil.tools.session.run import run_scenario
    from finhil.tools.session.scenario import load

    out = tmp / f"run{k}"
    out.mkdir()
    return run_scenario(load_config(img), load("appendix-c"), out).summary["wall_s"]


def bare(img: Path) -> float:
    """Plant + servos + compensator, errors from the truth, no bus, no codec, 6000 periods."""
    from finhil.firmware_sim.compensator import Compensator
    from finhil.firmware_sim.image import load as load_image
    from finhil.plant import trim as trim_mod
    from finhil.plant.dynamics import Plant
    from finhil.plant.integrate import rk4_step
    from finhil.plant.sensors import truth
    from finhil.plant.servo import FinServo
    from finhil.plant.vehicle import load as load_vehicle
    from finhil.tools.session.scenario import load

    v = load_vehicle(None)
    im = load_image(img)
    pl = Plant(v)
    dp = im.design_point
    t = trim_mod.at(pl, dp.speed_mps, dp.trim_fins_rad["rudder"])
    x, ctrl = [float(a) for a in t.state], [float(a) for a in t.controls]
    servos = [FinServo(v.fins[f], ctrl[i], ctrl[i]) for i, f in enumerate(("stern", "sail",
                                                                            "rudder"))]
    comp = Compensator(im)
    scen = load("appendix-c")
    sy = im.raw["scaling"]["Sy"]
    q = 2.0**im.qe
    lsb = 2.0**-im.qout
    t0 = time.perf_counter()
    for k in range(6000):
        y = truth(x)
        c = scen.commands(k * 0.1)
        e0 = round((c[0] - y["psidot"]) / sy[0] * q)
        e1 = round((c[1] - y["depth_rate"]) / sy[1] * q)
        out = comp.step(e0, e1)
        servos[0].command_received(out[0] * lsb)
        servos[2].command_received(out[1] * lsb)
        mean = [s.advance(0.1) for s in servos]
        x = rk4_step(pl, x, [mean[0], mean[1], mean[2], ctrl[3]], 0.1)
    return time.perf_counter() - t0


def realtime(img: Path, minutes: float) -> dict:
    from finhil.bus.transport import open_bus
    from finhil.firmware_sim.app import FirmwareApp
    from finhil.firmware_sim.image import load as load_image
    from finhil.firmware_sim.node import FirmwareNode
    from finhil.plant import trim as trim_mod
    from finhil.plant.dynamics import Plant
    from finhil.plant.node import PlantNode
    from finhil.plant.vehicle import load as load_vehicle
    from finhil.tools.session.config import load_config
    from finhil.tools.session.scenario import command_schedule, load

    v = load_vehicle(None)
    im = load_image(img)
    dp = im.design_point
    t = trim_mod.at(Plant(v), dp.speed_mps, dp.trim_fins_rad["rudder"])
    sys.setswitchinterval(1e-4)  # as `finhil run --realtime` and `finhil sim` do
    spec = "virtual:bench-rt"
    app = FirmwareApp(im, step_timer=time.perf_counter_ns)
    schedule = command_schedule(load_config(img), load("nominal-small"))
    node = FirmwareNode(app, open_bus(spec), im.rate_hz, schedule.source(app))
    stop = threading.Event()
    th = threading.Thread(target=node.run, args=(stop.is_set,), daemon=True)
    th.start()
    plant = PlantNode(v, open_bus(spec), t, period_s=im.period_s, realtime=True,
                      keep_latencies=True, record=False)
    syncs = []
    orig = plant.bus.send

    def spy(msg, timeout=None):
        if msg.arbitration_id == 0x080:
            syncs.append(time.perf_counter())
        return orig(msg, timeout)

    plant.bus.send = spy
    n = int(minutes * 600)
    for _ in range(n):
        plant.step()
    stop.set()
    th.join()
    lat = np.array(plant.master.stats.latencies_s) * 1e3
    jit = (np.diff(syncs) - 0.1) * 1e3
    pct = lambda a: {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),  # noqa: E731
                     "max": float(np.max(np.abs(a)))}
    return {"periods": n, "missing": plant.master.stats.missing,
            "late": plant.master.stats.late, "latency_ms": pct(lat),
            "period_jitter_ms": pct(np.abs(jit))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--realtime-minutes", type=float, default=0.0)
    args = ap.parse_args()
    try:
        import os
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        img = prepared_image(tmp)
        ls, bl = [], []
        for k in range(args.repeat):
            ls.append(lockstep(img, tmp, k))
            bl.append(bare(img))
        print(f"load average at start: {load[0]:.2f} (2 cores)")
        print(f"appendix-c, 600 s simulated, {args.repeat} runs each, interleaved:")
        print(f"  lockstep, default mode: median {statistics.median(ls):.2f} s wall, "
              f"realtime factor {600 / statistics.median(ls):.0f}x (min wall {min(ls):.2f} s)"
              f"  [target >= 100x]")
        print(f"  bare loop, no bus:      median {statistics.median(bl):.2f} s wall, "
              f"{600 / statistics.median(bl):.0f}x")
        print(f"  ratio lockstep / bare:  {statistics.median(ls) / statistics.median(bl):.2f}"
              f"  [target <= 2]")
        if args.realtime_minutes > 0:
            r = realtime(img, args.realtime_minutes)
            print(f"real time, 10 Hz, {args.realtime_minutes:g} min ({r['periods']} periods): "
                  f"missing {r['missing']}, late {r['late']}")
            print("  SYNC → FIN_CMD latency ms: " + ", ".join(
                f"{k} {v:.3f}" for k, v in r["latency_ms"].items()) + "  [target p99 < 2 ms]")
            print("  SYNC period jitter |Δ − 100 ms| ms: " + ", ".join(
                f"{k} {v:.3f}" for k, v in r["period_jitter_ms"].items()))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
