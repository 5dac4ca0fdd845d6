"""`finhil sim`: the vehicle in real time — plant, firmware and its MAVLink link — waiting for
a ground station (QGroundControl, MAVProxy, `finhil console`) until SIGINT or SIGTERM, when it
shuts down cleanly and closes its recordings (can.log, mavlink.tlog, telemetry.rrd,
summary.json)."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import can

from finhil.bus.transport import open_bus, parse_spec
from finhil.firmware_sim.app import FirmwareApp, Params
from finhil.firmware_sim.image import load as load_image
from finhil.firmware_sim.mavlink_link import MavlinkVehicle
from finhil.firmware_sim.node import FirmwareNode
from finhil.plant.node import PlantNode
from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.console.station import signing_key
from finhil.tools.errors import UsageError
from finhil.tools.output import files_written, output_folder
from finhil.tools.session.run import _wait_boot_up, prepare, start_trim
from finhil.tools.session.scenario import CONTROLLER_OUTPUTS
from finhil.tools.telemetry.tap import (
    DEFAULT_FILE,
    FanOut,
    add_rerun_argument,
    check_recording,
    open_tap,
)

#: What a sim folder may hold, in the order the closing line names them.
SIM_FILES = ("summary.json", "can.log", "mavlink.tlog", DEFAULT_FILE, "fw-image.json",
             "fw-image.report.json", "design/design.json", "design/report.md")


def cmd_sim(args: argparse.Namespace) -> int:
    key = signing_key(args.mavlink_key)
    spec = args.can or f"virtual:finhil-sim-{os.getpid()}"
    if args.processes and parse_spec(spec)[0] == "virtual":
        raise UsageError("--processes needs a bus between processes: add --can socketcan:vcan0")
    vehicle = load_vehicle(args.vehicle)
    with output_folder(args.out) as out:
        if args.rerun.mode != "off":
            check_recording(out / DEFAULT_FILE)  # before the design: fail before the work
        img_path = prepare(out, args.controller, args.vehicle, None, args.image)
        return _sim(args, out, key, spec, vehicle, img_path)


def _sim(args: argparse.Namespace, out: Path, key, spec: str, vehicle, img_path: Path) -> int:
    """The real-time loop until SIGINT/SIGTERM, then the recordings closed and the summary."""
    img = load_image(img_path)
    dp = img.raw["design_point"]
    t = start_trim(vehicle, dp)
    sys.setswitchinterval(1e-4)  # real time: threads hand over the GIL every 0.1 ms, not 5 ms
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    log = can.Logger(str(out / "can.log"))
    tap = open_tap(args.rerun, out, period_s=1.0 / img.rate_hz, length_m=vehicle.length,
                   commanded=CONTROLLER_OUTPUTS[img.raw["controller"]])  # as the link reports them
    if tap is not None:
        log = FanOut(log, tap)
    proc = None
    link = None
    fw_bus = open_bus(spec) if not args.processes else None
    plant_bus = open_bus(spec)
    try:
        if args.processes:
            import subprocess

            argv = [sys.executable, "-m", "finhil.firmware_sim.node", "--image", str(img_path),
                    "--can", spec, "--mavlink", args.mavlink, "--tlog", str(out / "mavlink.tlog")]
            if args.mavlink_key:
                argv += ["--mavlink-key", args.mavlink_key]
            proc = subprocess.Popen(argv)
            if tap is not None:
                tap.follow_tlog(out / "mavlink.tlog")  # the link lives in the firmware's process
            _wait_boot_up(plant_bus, proc)
            th = None
        else:
            app = FirmwareApp(img, Params())
            link = MavlinkVehicle(app, args.mavlink, key=key, tlog=out / "mavlink.tlog",
                                  rate_hz=img.rate_hz, controller=img.raw["controller"],
                                  monitor=tap.monitor(in_order=False)  # real time
                                  if tap is not None else None)
            node = FirmwareNode(app, fw_bus, img.rate_hz, link=link)
            th = threading.Thread(target=node.run, args=(stop.is_set,), daemon=True)
            th.start()
        plant = PlantNode(vehicle, plant_bus, t, realtime=True, log=log, record=False)
        sys.stdout.write(f"finhil sim: {vehicle.name}, {img.raw['controller']} controller, "
                         f"MAVLink on {args.mavlink}, CAN on {spec}; Ctrl-C to stop\n")
        sys.stdout.flush()
        t0 = time.monotonic()
        while not stop.is_set():
            plant.step()
        wall = time.monotonic() - t0
        if th is not None:
            th.join(5)
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(10)
        if link is not None:
            link.close()
        log.stop()
        plant_bus.shutdown()
        if fw_bus is not None:
            fw_bus.shutdown()
    summary = {"sim_s": plant.tick * plant.period_s, "wall_s": wall,
               "answers_missing": plant.master.stats.missing,
               "answers_late": plant.master.stats.late,
               "mavlink": dict(link.counts) if link is not None else {}}
    failed = tap.stats.get("error") if tap is not None else None
    if failed:
        summary["telemetry_error"] = failed
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    written = ", ".join(str(p) for p in files_written(out, SIM_FILES))
    sys.stdout.write(f"finhil sim: stopped after {summary['sim_s']:.1f} s; wrote {written}\n")
    if failed:
        sys.stderr.write(f"finhil sim: error: the recording failed during the run ({failed})\n")
        return 1
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="the vehicle in real time, waiting for a ground station")
    p.add_argument("--vehicle", default=None)
    p.add_argument("--controller", choices=("psi-zdot", "r-theta"), default="psi-zdot")
    p.add_argument("--image", default=None, metavar="fw-image.json")
    p.add_argument("--mavlink", default="udpout:127.0.0.1:14550", metavar="ENDPOINT")
    p.add_argument("--mavlink-key", default=None, metavar="FILE")
    p.add_argument("--can", default=None, metavar="SPEC")
    p.add_argument("--processes", action="store_true")
    p.add_argument("--out", default="sim", metavar="DIR")
    add_rerun_argument(p)
    p.set_defaults(func=cmd_sim)
