"""`finhil console`: a ground station on the operator link (scenario player or interactive)."""

from __future__ import annotations

import argparse
import sys
import time

from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.console.station import (
    GroundStation,
    ScenarioPlayer,
    interactive,
    signing_key,
)
from finhil.tools.errors import UsageError
from finhil.tools.firmware.build import DEFAULT_RATE_HZ


def cmd_console(args: argparse.Namespace) -> int:
    from finhil.tools.session.scenario import ScenarioError, load

    g = GroundStation(args.mavlink, signing_key(args.key))
    try:
        if args.scenario:
            try:
                scen = load(args.scenario)
            except ScenarioError as exc:
                raise UsageError(str(exc)) from None
            vehicle = load_vehicle(args.vehicle)
            player = ScenarioPlayer(g, scen, 1.0 / args.rate_hz, vehicle.design_speed_mps)
            last = None
            end = time.monotonic() + args.timeout
            while time.monotonic() < end:
                g.drain()
                if g.vehicle_time_ms != last:
                    last = g.vehicle_time_ms
                    player.pump()
                    if last is not None and last / 1000.0 >= scen.duration_s:
                        break
                time.sleep(0.005)
            sys.stdout.write(f"played {scen.name} to vehicle time "
                             f"{(last or 0) / 1000.0:.1f} s\n")
        else:
            interactive(g)
    finally:
        g.close()
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("console", help="the operator's ground station (MAVLink)")
    p.add_argument("--mavlink", default="udpin:127.0.0.1:14550", metavar="ENDPOINT")
    p.add_argument("--scenario", default=None, metavar="NAME|PATH",
                   help="play this schedule against the vehicle's time (default: interactive)")
    p.add_argument("--key", default=None, metavar="FILE", help="MAVLink 2 signing key file")
    p.add_argument("--vehicle", default=None, metavar="NAME|PATH",
                   help="the boat (its design speed turns an r-theta pitch command into the "
                        "depth rate the link carries)")
    p.add_argument("--rate-hz", type=int, default=DEFAULT_RATE_HZ,
                   help=f"the vehicle's control rate (default {DEFAULT_RATE_HZ})")
    p.add_argument("--timeout", type=float, default=3600.0,
                   help="give up after this many seconds of wall time")
    p.set_defaults(func=cmd_console)
