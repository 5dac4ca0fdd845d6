"""`finhil run`: the HIL loop — plant and firmware nodes on a CAN bus, a scenario's operator
commands, and the run folder (summary.json, can.log).

Default: both nodes on the in-process virtual bus in one process, lockstep, as fast as possible
(the time master runs the firmware node between SYNC and the answer: cooperative and
deterministic). `--realtime` paces SYNC by the wall clock with the firmware in its own thread;
`--processes` starts the firmware as a separate OS process (needs a bus between processes, e.g.
`--can socketcan:vcan0`).
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from finhil.bus.transport import open_bus
from finhil.firmware_sim.app import FirmwareApp, Params
from finhil.firmware_sim.image import load as load_image
from finhil.firmware_sim.node import FirmwareNode
from finhil.plant import trim as trim_mod
from finhil.plant.node import PlantNode
from finhil.tools.errors import UsageError
from finhil.tools.session.summary import summarize
from finhil.tools.telemetry.tap import FanOut, TelemetryTap, open_tap

_RUNS = itertools.count()
# Runs start at 600 m: deep enough for appendix-c's 556 m of net ascent to stay below the
# surface (the plant has no free surface; the Depth signal's range is 0..1048 m).
START_DEPTH_M = 600.0
# In lockstep nobody watches the operator link at 100× real time: its ATTITUDE/VFR_HUD/servo/
# named-value telemetry and SYSTEM_TIME go at 1 Hz of simulated time (the player, pumped once
# per period, counts the periods between; commanded values still at every change); in real
# time at the link's default 5 Hz, SYSTEM_TIME every period. Each packet costs the ground
# station ~50 µs to parse.
LOCKSTEP_TELEMETRY_EVERY = 10


def prepare(out: Path, controller: str, vehicle_name: str | None, design: str | None,
            image: str | None) -> Path:
    """The image to run: given, built from a given design, or designed and built here."""
    if image:
        img = load_image(image)
        if img.raw["controller"] != controller:
            raise UsageError(f"{image} is a {img.raw['controller']} image, not {controller}")
        return Path(image)
    from finhil.tools.firmware.toolchain import build

    if design is None:
        from finhil.tools.design.point import DesignRequest
        from finhil.tools.design.report import write_design

        write_design(out / "design", DesignRequest(controller=controller), vehicle_name)
        design = str(out / "design" / "design.json")
    image_dict, report, fidelity = build(design, 10)
    path = out / "fw-image.json"
    path.write_text(json.dumps(image_dict, indent=1) + "\n")
    (out / "fw-image.report.json").write_text(json.dumps({"build": report,
                                                          "fidelity": fidelity}, indent=1,
                                                         default=str) + "\n")
    return path


def command_counts(img, scen):
    """The scenario as the firmware's command source: SI → raw counts of the output signals
    (the edge where floats become the firmware's integers), and arming at the first SYNC."""
    lsb = [o["lsb"] for o in img.raw["io"]["outputs"]]
    period = img.period_us / 1e6
    n = round(scen.duration_s / period) + 1
    t = np.arange(n) * period
    a = np.rint(np.interp(t, scen.t, scen.values[:, 0]) / lsb[0]).astype(int).tolist()
    b = np.rint(np.interp(t, scen.t, scen.values[:, 1]) / lsb[1]).astype(int).tolist()

    def source(tick: int):
        k = min(tick, n - 1)
        return a[k], b[k]
    return source


def start_trim(vehicle, dp: dict):
    """The design point's trim, at the starting depth."""
    import dataclasses

    from finhil.plant.dynamics import Plant

    t = trim_mod.at(Plant(vehicle), dp["speed_mps"], dp["trim_fins_rad"]["rudder_rad"])
    state = t.state.copy()
    state[10] = START_DEPTH_M
    return dataclasses.replace(t, state=state)


def free_udp_port() -> int:
    """A free loopback UDP port for a run's operator link."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def simulate(*, vehicle, img_path: Path, scen, out: Path, spec: str, realtime: bool = False,
             processes: bool = False, engine: str = "fixed", sensors: bool = False,
             seed: int | None = None, log_name: str = "can.log",
             mavlink: bool = True, telemetry=None) -> tuple[dict, PlantNode]:
    """One run; returns (summary, plant node). With `mavlink` (the default) the scenario is
    played by the console's ScenarioPlayer over loopback UDP to the firmware's MAVLink endpoint
    (and the traffic goes to mavlink.tlog); without, the commands go straight to the
    application (for tests that isolate the CAN side). `telemetry`: a parsed `--rerun` (mode,
    url), or a `TelemetryTap`: the tap listens beside the candump log to every frame and to
    every packet of the operator link, and records DIR/telemetry.rrd."""
    img = load_image(img_path)
    dp = img.raw["design_point"]
    plant_trim = start_trim(vehicle, dp)
    n = round(scen.duration_s * img.rate_hz)
    switch = sys.getswitchinterval()
    if realtime:
        # threads hand the GIL over every 0.1 ms instead of 5 ms: SYNC → FIN_CMD latency
        sys.setswitchinterval(1e-4)
    import can

    log = can.Logger(str(out / log_name))  # candump format, written by the time master
    tap = None
    if telemetry is not None:  # the telemetry tap beside it: every frame to both
        tap = telemetry if isinstance(telemetry, TelemetryTap) else open_tap(
            telemetry, out, scenario=scen, period_s=1.0 / img.rate_hz, length_m=vehicle.length,
            keep_serving=telemetry.mode == "serve" and sys.stdin.isatty())
    if tap is not None:
        log = FanOut(log, tap)
    proc = None
    fw_node = None
    gcs = player = link = None
    port = free_udp_port()
    tlog = out / log_name.replace("can", "mavlink").replace(".log", ".tlog")
    if mavlink and tlog.exists():
        tlog.unlink()
    try:
        fw_bus = None
        if mavlink:
            from finhil.tools.console.station import GroundStation, ScenarioPlayer

            gcs = GroundStation(f"udpin:127.0.0.1:{port}")
        if processes:
            plant_bus = open_bus(spec)
            argv = [sys.executable, "-m", "finhil.firmware_sim.node", "--image", str(img_path),
                    "--can", spec]
            argv += (["--mavlink", f"udpout:127.0.0.1:{port}", "--tlog", str(tlog)] if mavlink
                     else ["--scenario", scen.path, "--controller", scen.controller, "--arm"])
            proc = subprocess.Popen(argv)
            if tap is not None and mavlink:
                tap.follow_tlog(tlog)  # the link lives in the firmware's process
            _wait_boot_up(plant_bus, proc)
            app = None
        else:
            fw_bus = open_bus(spec)
            # lockstep has no wall-clock deadline: a descheduled step must not set DEADLINE_MISS
            app = FirmwareApp(img, Params() if realtime else Params(step_budget_us=10**9))
            if engine == "float":
                from finhil.tools.firmware.float_reference import FloatEngine
                app.comp = FloatEngine(img)
            if mavlink:
                from finhil.firmware_sim.mavlink_link import MavlinkVehicle

                link = MavlinkVehicle(app, f"udpout:127.0.0.1:{port}", tlog=tlog,
                                      rate_hz=img.rate_hz, controller=scen.controller,
                                      telemetry_every=2 if realtime else
                                      LOCKSTEP_TELEMETRY_EVERY,
                                      system_time_every=1 if realtime else
                                      LOCKSTEP_TELEMETRY_EVERY,
                                      monitor=tap.monitor(in_order=not realtime)
                                      if tap is not None else None)
                fw_node = FirmwareNode(app, fw_bus, img.rate_hz, link=link)
            else:
                app.arm(0)
                fw_node = FirmwareNode(app, fw_bus, img.rate_hz, command_counts(img, scen))
        if mavlink:
            player = ScenarioPlayer(gcs, scen, 1.0 / img.rate_hz, dp["speed_mps"])
            if fw_node is not None and not realtime:
                fw_node.pre_step = player.pump  # lockstep: the operator acts before each step
        if not processes:
            plant_bus = open_bus(spec)
        pump = fw_node.service if (fw_node is not None and not realtime) else None
        plant = PlantNode(vehicle, plant_bus, plant_trim, realtime=realtime, pump=pump,
                          timeout_s=5.0 if processes else 1.0, sensors_enabled=sensors,
                          sensor_seed=seed, log=log,
                          log_channel=spec.split(":", 1)[1] if not spec.startswith("virtual")
                          else "vcan0")
        stop = threading.Event()
        th = None
        if fw_node is not None and realtime:
            th = threading.Thread(target=fw_node.run, args=(stop.is_set,), daemon=True)
            th.start()
        gth = None
        if player is not None and (realtime or processes):
            gth = threading.Thread(target=_play, args=(player, stop), daemon=True)
            gth.start()
        t0 = time.perf_counter()
        for _ in range(n):
            plant.step()
        wall = time.perf_counter() - t0
        stop.set()
        if th is not None:
            th.join()
        if gth is not None:
            gth.join()
    finally:
        sys.setswitchinterval(switch)
        if link is not None:
            link.close()
        if gcs is not None:
            gcs.close()
        if proc is not None:
            proc.terminate()
            proc.wait(10)
        log.stop()
    rejected = dict(plant.dec.rejected)
    if fw_node is not None:
        for k, v in fw_node.dec.rejected.items():
            rejected[k] = rejected.get(k, 0) + v
    app_for_summary = app if app is not None else _app_from_bus(plant, img)
    summary = summarize(scen=scen, plant_node=plant, app=app_for_summary,
                        outputs=plant.outputs(), log=out / log_name, wall_s=wall,
                        rejected=rejected)
    plant_bus.shutdown()
    if fw_bus is not None:
        fw_bus.shutdown()
    return summary, plant


def _play(player, stop) -> None:
    """The ground station's own loop (real time or separate processes): a step of the player
    whenever the vehicle's simulated time advances."""
    last = None
    while not stop.is_set():
        player.gcs.drain()
        if player.gcs.vehicle_time_ms != last or last is None:
            last = player.gcs.vehicle_time_ms
            player.pump()
        time.sleep(0.002)


def _app_from_bus(plant: PlantNode, img):
    """The firmware seen from the bus (a separate process): steps = answered periods, the
    saturation counters (mod 256) and state changes from FW_STATUS."""
    from types import SimpleNamespace

    from finhil.firmware_sim.app import Event, State
    from finhil.firmware_sim.compensator import Counters

    st = plant.fw_status or {}
    c = Counters(state_saturated=st.get("SatState", 0), rate_limited=[st.get("SatRate", 0), 0],
                 position_limited=[st.get("SatPos", 0), 0])
    names = {int(v): v.name.lower() for v in State}
    events = [Event(t, names.get(new, str(new)), f"{names.get(old, old)} → {names.get(new, new)}"
                    " (FW_STATUS)") for t, old, new in plant.fw_transitions]
    return SimpleNamespace(comp=SimpleNamespace(counters=c), steps=plant.master.stats.answered,
                           deadline_misses=0, events=events,
                           state=State(plant.fw_state) if plant.fw_state in names else State.BOOT)


def _wait_boot_up(bus, proc, timeout_s: float = 180.0) -> None:
    """Wait for the firmware process's CANopen boot-up heartbeat (it may import for a while)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise UsageError(f"the firmware process exited with status {proc.returncode} "
                             "before it came up")
        msg = bus.recv(timeout=0.5)
        if msg is not None and msg.arbitration_id == 0x702 and not msg.is_extended_id:
            return
    raise UsageError(f"no boot-up heartbeat from the firmware process within {timeout_s:g} s")


def float_comparison(fixed: PlantNode, flt: PlantNode, scen) -> dict:
    """Max and RMS difference of each fin command and output, fixed-point against float, and
    relative to the largest command of each output."""
    a, b = fixed.outputs(), flt.outputs()
    ca, cb = np.array(fixed.rec.fin_cmd), np.array(flt.rec.fin_cmd)
    out = {}
    for ch, name in enumerate(scen.outputs):
        d = a[name] - b[name]
        size = max(float(np.abs(scen.values[:, ch]).max()), 1e-9)
        out[name] = {"max_diff": float(np.abs(d).max()), "rms_diff": float(np.sqrt(np.mean(d**2))),
                     "max_diff_percent_of_command": float(np.abs(d).max() / size * 100)}
    for i, fin in enumerate(("stern", "sail", "rudder")):
        d = ca[:, i] - cb[:, i]
        out[f"{fin}_command"] = {"max_diff_deg": float(np.degrees(np.abs(d).max())),
                                 "rms_diff_deg": float(np.degrees(np.sqrt(np.mean(d**2))))}
    return out


