"""Benchmark of the HIL loop (issue 7 §10, issue 21 §4), each figure in one run.

(a) `finhil run`'s main job: appendix-c (600 s) in the default mode — plant and firmware on the
    in-process lockstep bus, cooperative lockstep, the scenario played by the ground station over
    the MAVLink operator link, the telemetry tap recording (worker process, telemetry.rrd), can.log
    written — against the same without the tap, without the link (the schedule handed to the
    firmware), without both, and (b) a bare loop of the same plant, servos and integer
    compensator with no bus and no codec; interleaved, medians of --repeat runs: real-time
    factors, the ratio main job / bare loop, the link's and the tap's shares of the main job;
(c) memory: the resident size of the main job as `finhil run` makes it (the per-period record
    kept) and of its telemetry worker, after a quarter of an 8× longer run and at its end, and
    the record's bytes a period — flat but for the record (the summary is made from it);
(d) where the main job's time goes (what is left of it): the main thread's CPU time by part of
    the loop, and with --profile cProfile's top entries;
(e) with --realtime-minutes M: real-time mode at 10 Hz for M minutes (firmware node in its own
    thread): SYNC → FIN_CMD latency and SYNC period jitter, p50 / p99 / max.

    python bench/bench_hil.py [--repeat 3] [--profile] [--realtime-minutes 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from finhil.defaults import PSI_ZDOT

SIM_S = 600.0
VARIANTS = {  # name: (operator link, telemetry tap)
    "main job (link, tap, can.log)": (True, True),
    "without the tap": (True, False),
    "without the link": (False, True),
    "without link and tap": (False, False),
}
GOAL_RTF, GOAL_RATIO, GOAL_BARE_RTF, GOAL_SHARE = 1000.0, 2.0, 3000.0, 0.10


def prepared_image(tmp: Path) -> Path:
    from finhil.tools.session.run import prepare

    return prepare(tmp, PSI_ZDOT, None, None, None)


def session_run(img: Path, tmp: Path, link: bool, tap: bool, periods: int | None = None,
                record: bool = True, on_step=None) -> float:
    """One appendix-c run as `finhil run` makes it (the tap as `--rerun save` opens it);
    the loop's wall time (the summary's wall_s)."""
    from finhil.tools.session.config import load_config
    from finhil.tools.session.scenario import load
    from finhil.tools.session.session import Options, Session
    from finhil.tools.telemetry.tap import open_tap

    cfg = load_config(img)
    scen = load("appendix-c")
    out = Path(tempfile.mkdtemp(dir=tmp))
    t = (open_tap(SimpleNamespace(mode="save", url=None), out, scenario=scen,
                  period_s=cfg.period_s, length_m=cfg.vehicle.length) if tap else None)
    opts = Options(operator="mavlink" if link else "direct", record=record)
    s = Session(cfg, out, opts, scenario=scen, telemetry=t)
    if on_step is not None:
        on_step(s)
    return s.run(periods or cfg.periods(scen.duration_s)).wall_s


def lockstep(img: Path, tmp: Path, k: int) -> float:
    """The default mode without the tap (issue 7's figure)."""
    return session_run(img, tmp, link=True, tap=False)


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
    from finhil.firmware_sim.command_computer import CommandComputer
    from finhil.firmware_sim.image import load as load_image
    from finhil.firmware_sim.node import FirmwareNode
    from finhil.plant import trim as trim_mod
    from finhil.plant.dynamics import Plant
    from finhil.plant.node import NodeConfig, PlantNode
    from finhil.plant.vehicle import load as load_vehicle
    from finhil.tools.session.config import load_config
    from finhil.tools.session.scenario import command_plan, load

    v = load_vehicle(None)
    im = load_image(img)
    dp = im.design_point
    t = trim_mod.at(Plant(v), dp.speed_mps, dp.trim_fins_rad["rudder"])
    sys.setswitchinterval(1e-4)  # as `finhil run --realtime` and `finhil sim` do
    spec = "virtual:bench-rt"
    app = FirmwareApp(im, step_timer=time.perf_counter_ns)
    plan = command_plan(load_config(img), load("nominal-small"))
    node = FirmwareNode(app, open_bus(spec), im.rate_hz)
    cc = CommandComputer(im, rate_hz=im.rate_hz, source=plan.player())
    stop = threading.Event()
    th = threading.Thread(target=node.run, args=(stop.is_set,), daemon=True)
    th.start()
    plant = PlantNode(v, open_bus(spec), t, NodeConfig(period_s=im.period_s, realtime=True,
                                                       keep_latencies=True, record=False),
                      commander=cc.period)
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


def _rss_mb(pid: int | str = "self") -> float:
    """Resident MB of a process (this one by default)."""
    with open(f"/proc/{pid}/statm", encoding="ascii") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def memory(img: Path, tmp: Path, factor: int = 4) -> dict:
    """Resident MB of the main job as `finhil run` makes it (the per-period record kept) and of
    its telemetry worker, at a quarter of a run `factor`× appendix-c's length and at its end,
    the periods between, and the record's bytes a period (what grows by design: the summary is
    made from it)."""
    import finhil.plant.node as plant_node

    n = factor * round(SIM_S / 0.1)
    marks: dict[int, tuple[float, float]] = {}
    orig = plant_node.PlantNode.step

    def step(self):
        orig(self)
        if self.tick in (n // 4, n):
            taps = self.log.followers if self.log is not None else []
            worker = next((t._proc.pid for t in taps if getattr(t, "_proc", None)), None)
            marks[self.tick] = (_rss_mb(), _rss_mb(worker) if worker else float("nan"))
            if self.tick == n:  # (a record without nbytes: an older checkout's, lists)
                size = getattr(self.rec, "nbytes", lambda: float("nan"))()
                marks[0] = (size / len(self.rec.t), 0.0)
    plant_node.PlantNode.step = step
    try:
        session_run(img, tmp, link=True, tap=True, periods=n, record=True)
    finally:
        plant_node.PlantNode.step = orig
    return {"quarter": marks[n // 4], "end": marks[n], "between": n - n // 4,
            "record_bytes_per_period": marks[0][0]}


def print_memory(img: Path, tmp: Path) -> None:
    """Figure (c), one line."""
    m = memory(img, tmp, factor=8)
    (q_main, q_worker), (e_main, e_worker) = m["quarter"], m["end"]
    per = 1000 / m["between"]
    print(f"memory over {8 * SIM_S:g} s (the record kept, as `finhil run`): the main job "
          f"{q_main:.1f} → {e_main:.1f} MB ({(e_main - q_main) * per:+.3f} MB per 1000 "
          f"periods; its record {m['record_bytes_per_period']:.0f} B a period), the "
          f"telemetry worker {q_worker:.1f} → {e_worker:.1f} MB "
          f"({(e_worker - q_worker) * per:+.3f} MB per 1000 periods)")


def profile(img: Path, tmp: Path, top: int = 25, cprofile: bool = False) -> None:
    """Where the main job's time goes (what is left of it): thread CPU time by part, and with
    `cprofile` cProfile's top entries."""
    import cProfile
    import pstats
    from collections import defaultdict

    import finhil.bus.codec as codec
    import finhil.bus.inprocess as inprocess
    import finhil.firmware_sim.app as app_mod
    import finhil.firmware_sim.command_computer as cc_mod
    import finhil.firmware_sim.compensator as comp_mod
    import finhil.firmware_sim.mavlink_link as link_mod
    import finhil.firmware_sim.node as fw_node
    import finhil.plant.node as plant_node
    import finhil.plant.servo as servo_mod
    import finhil.tools.session.player as player_mod

    parts = {  # (class, method): part; each method's time, its callees included
        (plant_node.PlantNode, "step"): "the whole period (PlantNode.step)",
        (plant_node.PlantNode, "frames"): "plant: sensors and frames encoded",
        (servo_mod.FinServo, "advance"): "plant: servos",
        (inprocess.LockstepBus, "send"): "bus: frames delivered (every node's)",
        (codec.Decoder, "decode"): "codec: frames decoded (every node's)",
        (plant_node.PlantNode, "_log_frames"): "can.log and tap: frames sent and received",
        (fw_node.FirmwareNode, "service"): "firmware node (everything it calls)",
        (app_mod.FirmwareApp, "on_frame"): "firmware app: frames in",
        (app_mod.FirmwareApp, "on_sync"): "firmware app: the step",
        (comp_mod.Compensator, "step"): "firmware app: compensator step (in the step)",
        (cc_mod.CommandComputer, "period"): "command computer (everything it calls)",
        (player_mod.ScenarioPlayer, "pump"): "link: ground station",
        (link_mod.MavlinkVehicle, "poll"): "link: vehicle, packets in",
        (link_mod.MavlinkVehicle, "telemetry"): "link: vehicle, telemetry out",
    }
    spent: dict[str, float] = defaultdict(float)
    saved = []
    for (cls, name), label in parts.items():
        orig = getattr(cls, name)
        saved.append((cls, name, orig))

        def timed(*a, _orig=orig, _label=label, **k):
            t0 = time.thread_time()
            try:
                return _orig(*a, **k)
            finally:
                spent[_label] += time.thread_time() - t0
        setattr(cls, name, timed)
    try:
        wall = session_run(img, tmp, link=True, tap=True)
    finally:
        for cls, name, orig in saved:
            setattr(cls, name, orig)
    total = spent["the whole period (PlantNode.step)"]
    print(f"\nthe main job's main thread, CPU time by part (wall {wall:.2f} s; each part with "
          "what it calls, so the link's parts are inside the firmware node's):")
    for label in parts.values():
        print(f"  {label:<48} {spent[label]:6.3f} s {spent[label] / 6000 * 1e6:7.1f} µs/period"
              f" {100 * spent[label] / total:5.1f} %")
    if not cprofile:
        return
    pr = cProfile.Profile()
    orig = plant_node.PlantNode.step

    def step(self):
        pr.enable()
        try:
            orig(self)
        finally:
            pr.disable()
    plant_node.PlantNode.step = step
    try:
        session_run(img, tmp, link=True, tap=True)
    finally:
        plant_node.PlantNode.step = orig
    print(f"\ncProfile of the main job's periods (top {top} by own time; cProfile's overhead "
          "inflates small calls):")
    pstats.Stats(pr, stream=sys.stdout).sort_stats("tottime").print_stats(top)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--profile", action="store_true",
                    help="cProfile's top entries too (the time by part is always printed)")
    ap.add_argument("--realtime-minutes", type=float, default=0.0)
    ap.add_argument("--memory-only", action="store_true", help="only figure (c)")
    args = ap.parse_args()
    from finhil.plant import kernel

    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        img = prepared_image(tmp)
        if args.memory_only:
            print_memory(img, tmp)
            return
        walls: dict[str, list[float]] = {k: [] for k in (*VARIANTS, "bare loop")}
        session_run(img, tmp, link=True, tap=True, periods=50)  # imports, kernel, worker
        for _ in range(args.repeat):
            for name, (link, tap) in VARIANTS.items():
                walls[name].append(session_run(img, tmp, link=link, tap=tap))
            walls["bare loop"].append(bare(img))
        med = {k: statistics.median(v) for k, v in walls.items()}
        why = kernel.why_not()
        print(f"load average at start: {load[0]:.2f} ({os.cpu_count()} cores); plant kernel: "
              + ("compiled (numba)" if why is None else f"the Python reference ({why})"))
        print(f"appendix-c, {SIM_S:g} s simulated, {args.repeat} runs each, interleaved "
              "(median wall of the loop, real-time factor, best run):")
        for name, w in med.items():
            print(f"  {name:<32} {w:6.3f} s  {SIM_S / w:7.0f}x  (best {min(walls[name]):.3f} s)")
        main_w, bare_w = med["main job (link, tap, can.log)"], med["bare loop"]
        link_share = (main_w - med["without the link"]) / main_w
        tap_share = (main_w - med["without the tap"]) / main_w
        rows = [
            ("main job real-time factor", f"{SIM_S / main_w:.0f}x", f">= {GOAL_RTF:.0f}x",
             SIM_S / main_w >= GOAL_RTF),
            ("main job / bare loop", f"{main_w / bare_w:.2f}", f"<= {GOAL_RATIO:g}",
             main_w / bare_w <= GOAL_RATIO),
            ("bare loop real-time factor", f"{SIM_S / bare_w:.0f}x", f">= {GOAL_BARE_RTF:.0f}x",
             SIM_S / bare_w >= GOAL_BARE_RTF),
            ("link's share of the main job", f"{100 * link_share:.1f} %",
             f"<= {100 * GOAL_SHARE:.0f} %", link_share <= GOAL_SHARE),
            ("tap's share of the main job", f"{100 * tap_share:.1f} %",
             f"<= {100 * GOAL_SHARE:.0f} %", tap_share <= GOAL_SHARE),
            ("without link and tap / bare loop",
             f"{med['without link and tap'] / bare_w:.2f}", "", None),
        ]
        print("figures (issue 21's goals):")
        for label, val, goal, ok in rows:
            verdict = "" if ok is None else ("met" if ok else "NOT met")
            print(f"  {label:<34} {val:>9}  {goal:>9}  {verdict}")
        print_memory(img, tmp)
        profile(img, tmp, cprofile=args.profile)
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
