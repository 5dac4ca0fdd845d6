"""`finhil console`: a ground station on the operator link (scenario player or interactive)."""

from __future__ import annotations

import argparse
import sys
import time

from finhil.defaults import MAX_RATE_HZ
from finhil.defaults import RATE_HZ as DEFAULT_RATE_HZ
from finhil.firmware_sim.mavlink_link import LinkSecurityError, check_endpoint
from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.commands._args import bounded
from finhil.tools.console.station import GroundStation, interactive, signing_key
from finhil.tools.errors import UsageError
from finhil.tools.session.player import ScenarioPlayer
from finhil.tools.session.scenario import ScenarioError, load


def cmd_console(args: argparse.Namespace) -> int:
    key = signing_key(args.key)
    try:
        check_endpoint(args.mavlink, signed=key is not None, insecure=True)
    except LinkSecurityError as exc:
        raise UsageError(str(exc)) from None
    scen = vehicle = None
    if args.scenario:
        try:
            scen = load(args.scenario)
        except ScenarioError as exc:
            raise UsageError(str(exc)) from None
        vehicle = load_vehicle(args.vehicle)
    elif not (sys.stdin.isatty() and sys.stdout.isatty()):
        raise UsageError("the interactive console needs a terminal; --scenario plays one "
                         "without")
    g = GroundStation(args.mavlink, key)
    try:
        if scen is None:
            interactive(g)
            return 0
        player = ScenarioPlayer(g, scen, 1.0 / args.rate_hz, vehicle.design_speed_mps,
                                notice=lambda line: sys.stderr.write(f"finhil console: {line}\n"))
        last = None
        start = time.monotonic()
        end = start + args.timeout
        while time.monotonic() < end:
            g.drain()
            if g.vehicle_time_ms is None and time.monotonic() - start > args.wait:
                raise UsageError(f"no vehicle heard on {args.mavlink} within {args.wait:g} s "
                                 "(is `finhil sim` running?)")
            if g.vehicle_time_ms != last:
                last = g.vehicle_time_ms
                player.pump()
                if last is not None and last / 1000.0 >= scen.duration_s:
                    break
            time.sleep(0.005)
        done = last is not None and last / 1000.0 >= scen.duration_s
        sys.stdout.write(f"played {scen.name} to vehicle time {(last or 0) / 1000.0:.1f} s"
                         f"{'' if done else f' of {scen.duration_s:g} s: gave up (--timeout)'}\n")
        return 0 if done else 1
    finally:
        g.close()


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("console", help="the operator's ground station (MAVLink)")
    p.add_argument("--mavlink", default="udpin:127.0.0.1:14550", metavar="ENDPOINT")
    p.add_argument("--scenario", default=None, metavar="NAME|PATH",
                   help="play this schedule against the vehicle's time (default: interactive)")
    p.add_argument("--key", default=None, metavar="FILE", help="MAVLink 2 signing key file")
    p.add_argument("--vehicle", default=None, metavar="NAME|PATH",
                   help="the boat (its design speed turns an r-theta pitch command into the "
                        "depth rate the link carries)")
    p.add_argument("--rate-hz", type=bounded(1, MAX_RATE_HZ, "Hz", lo_open=False),  # an image's
                   default=DEFAULT_RATE_HZ,
                   help=f"the vehicle's control rate (default {DEFAULT_RATE_HZ})")
    p.add_argument("--timeout", type=bounded(0, 1e6, "s"), default=3600.0,
                   help="give up after this many seconds of wall time")
    p.add_argument("--wait", type=bounded(0, 3600, "s"), default=30.0,
                   help="how long to wait for the vehicle's first word (default 30 s)")
    p.set_defaults(func=cmd_console)
