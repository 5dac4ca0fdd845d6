"""`finhil sim`: the vehicle in real time — plant, firmware and its MAVLink link — waiting for
a ground station (QGroundControl, MAVProxy, `finhil console`) until SIGINT or SIGTERM, when it
shuts down cleanly and closes its recordings (can.log, mavlink.tlog, telemetry.rrd,
summary.json)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import threading
from pathlib import Path

from finhil.defaults import CONTROLLER, CONTROLLER_NAMES
from finhil.firmware_sim.mavlink_link import LinkSecurityError, check_endpoint
from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.commands._args import check_bus
from finhil.tools.console.station import signing_key
from finhil.tools.errors import UsageError
from finhil.tools.output import Progress, files_written, staged_output, write_atomic
from finhil.tools.session.config import RunConfig, load_config
from finhil.tools.session.run import prepare
from finhil.tools.session.session import Options, Session
from finhil.tools.telemetry.args import add_rerun_argument
from finhil.tools.telemetry.tap import DEFAULT_FILE, check_recording, open_tap

#: What a sim folder may hold, in the order the closing line names them.
SIM_FILES = ("summary.json", "can.log", "mavlink.tlog", DEFAULT_FILE, "fw-image.json",
             "fw-image.report.json", "design/design.json", "design/report.md")
#: The entries of a sim folder `finhil sim` owns (cleared when it reuses a folder).
SIM_OWNED = (*(n for n in SIM_FILES if "/" not in n), "design/")


def cmd_sim(args: argparse.Namespace) -> int:
    key = signing_key(args.mavlink_key)
    opts = Options(bus=args.can or None, realtime=True,
                   firmware="process" if args.processes else "thread", link=args.mavlink,
                   link_key_file=args.mavlink_key,
                   link_insecure=args.mavlink_insecure, record=False,
                   failure_injection=args.failure_injection)
    opts.check()

    try:  # before the design: a refusal costs nothing
        check_endpoint(args.mavlink, signed=key is not None, insecure=args.mavlink_insecure)
    except LinkSecurityError as exc:
        raise UsageError(str(exc)) from None
    if args.vehicle is not None:
        load_vehicle(args.vehicle)
    if opts.bus is not None:
        check_bus(opts.bus)  # a bus that cannot be opened, before the folder is made
    with staged_output(args.out, SIM_OWNED) as staged:
        if args.rerun.mode != "off":
            check_recording(staged.path / DEFAULT_FILE)  # before the design: fail before work
        img_path = prepare(staged.path, args.controller, args.vehicle, None, args.image,
                           progress=Progress.of("sim", args))
        cfg = load_config(img_path, args.vehicle, any_vehicle=args.any_vehicle,
                          controller=args.controller if args.image is None else None)
        staged.commit()  # the live recordings go in place: a signal keeps them
        cfg = dataclasses.replace(cfg, image_path=staged.final(img_path))
        return _sim(cfg, staged.path, opts, args)


def _sim(cfg: RunConfig, out: Path, opts: Options, args: argparse.Namespace) -> int:
    """The real-time session until SIGINT/SIGTERM, then the recordings closed and the summary."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    tap = open_tap(args.rerun, out, period_s=cfg.period_s, length_m=cfg.vehicle.length,
                   commanded=cfg.outputs)  # as the link reports them
    session = Session(cfg, out, opts, telemetry=tap)
    sys.stdout.write(f"finhil sim: {cfg.vehicle.name}, {cfg.controller} controller, "
                     f"MAVLink on {args.mavlink}, CAN on {session.spec}; Ctrl-C to stop\n")
    sys.stdout.flush()
    res = session.run(stop=stop)
    plant = res.plant
    summary = {"sim_s": plant.tick * plant.period_s, "wall_s": res.wall_s,
               "answers_missing": plant.master.stats.missing,
               "answers_late": plant.master.stats.late, "mavlink": res.link_counts}
    failed = tap.stats.get("error") if tap is not None else None
    if failed:
        summary["telemetry_error"] = failed
    write_atomic(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    written = ", ".join(str(p) for p in files_written(out, SIM_FILES))
    sys.stdout.write(f"finhil sim: stopped after {summary['sim_s']:.1f} s; wrote {written}\n")
    if failed:
        sys.stderr.write(f"finhil sim: error: the recording failed during the run ({failed})\n")
        return 1
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="the vehicle in real time, waiting for a ground station")
    p.add_argument("--vehicle", default=None)
    p.add_argument("--controller", choices=CONTROLLER_NAMES, default=CONTROLLER)
    p.add_argument("--image", default=None, metavar="fw-image.json")
    p.add_argument("--mavlink", default="udpout:127.0.0.1:14550", metavar="ENDPOINT")
    p.add_argument("--mavlink-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key (64 hex characters); needed beyond loopback")
    p.add_argument("--failure-injection", action="store_true",
                   help="let MAV_CMD_INJECT_FAILURE take effect from the start (SYS_FAILURE_EN "
                        "starts at 1; a ground station may also set it during the run)")
    p.add_argument("--mavlink-insecure", action="store_true",
                   help="listen beyond loopback without a signing key: any host on the network "
                        "can command the vehicle")
    p.add_argument("--can", default=None, metavar="SPEC")
    p.add_argument("--processes", action="store_true",
                   help="the firmware as its own OS process (needs --can socketcan:...)")
    p.add_argument("--any-vehicle", action="store_true",
                   help="run --vehicle even if the image was designed for another vehicle file")
    p.add_argument("--out", default="sim", metavar="DIR")
    add_rerun_argument(p)
    p.set_defaults(func=cmd_sim)
