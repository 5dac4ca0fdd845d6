"""`finhil plant`: the plant and the command computer (and the ground station for a scenario) as
the time master for a fin controller the bench does not start — a board on a CAN adapter, or a
firmware process someone else started — with the DBC as the only contract."""

from __future__ import annotations

import argparse

from finhil.defaults import CONTROLLER_NAMES, MAX_RATE_HZ
from finhil.defaults import RATE_HZ as DEFAULT_RATE_HZ
from finhil.tools.commands._args import image_rate, whole
from finhil.tools.commands._run_folder import RUN_OWNED, finish, prepared_config, scenario_for
from finhil.tools.errors import UsageError
from finhil.tools.output import Progress, staged_output
from finhil.tools.session.run import run_scenario
from finhil.tools.session.session import EXTERNAL, EXTERNAL_WAIT_S, OPERATOR_MODES, Options
from finhil.tools.spec.args import requirements_of
from finhil.tools.telemetry.args import add_rerun_argument
from finhil.tools.telemetry.tap import open_tap


def _wait_s(text: str) -> float:
    """--wait-s: a positive number of seconds."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not 0.1 <= v <= 600.0:
        raise argparse.ArgumentTypeError("the wait is 0.1 … 600 s")
    return v


def cmd_plant(args: argparse.Namespace) -> int:
    args.rate_hz = image_rate(args, DEFAULT_RATE_HZ)
    requirement_set = requirements_of(args)  # what the session judges by (the shipped set)
    scen = scenario_for(args)
    opts = Options(bus=args.can, realtime=args.realtime, firmware="process",
                   operator=args.operator, device=EXTERNAL, answer_timeout_s=args.wait_s)
    opts.check()
    with staged_output(args.out, RUN_OWNED) as staged:
        cfg = prepared_config(args, staged)
        out = staged.path
        tap = open_tap(args.rerun, out, scenario=scen, period_s=cfg.period_s,
                       length_m=cfg.vehicle.length, vehicle_path=cfg.vehicle.path,
                       keep_serving=False)
        try:
            res = run_scenario(cfg, scen, out, opts, telemetry=tap,
                               progress=Progress.of("plant", args),
                               requirements=requirement_set)
        except UsageError:
            if tap is not None:
                tap.stop()
            raise
        return finish(args, res, tap, out)


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil plant` to the parser."""
    p = sub.add_parser("plant", help="the plant and the command computer as the time master "
                                     "for a firmware the bench does not start (a board)")
    p.add_argument("--can", required=True, metavar="SPEC",
                   help="the device's bus: socketcan:can0, slcan:/dev/ttyACM0, "
                        "slcan:socket://127.0.0.1:PORT, or any python-can spec")
    p.add_argument("--scenario", metavar="NAME|PATH", default=None,
                   help="default: appendix-c (psi-zdot) or table-5-1 (r-theta)")
    p.add_argument("--controller", choices=CONTROLLER_NAMES, default=None,
                   help="default: the scenario's controller (or the image's; else psi-zdot)")
    p.add_argument("--image", metavar="fw-image.json", default=None,
                   help="the image the device runs (its rate, outputs and design point); "
                        "without it one is designed and built here, which the device must "
                        "then carry")
    p.add_argument("--design", metavar="design.json", default=None)
    p.add_argument("--rate-hz", type=whole(1, MAX_RATE_HZ, "Hz"), default=None,
                   help=f"control rate of an image built here (default {DEFAULT_RATE_HZ})")
    p.add_argument("--vehicle", metavar="NAME|PATH", default=None)
    p.add_argument("--any-vehicle", action="store_true",
                   help="run --vehicle even if the image was designed for another vehicle file")
    p.add_argument("--operator", choices=OPERATOR_MODES, default="mavlink",
                   help="mavlink (default): the ground station plays the scenario over MAVLink "
                        "to the command computer; direct: the command computer plays it")
    p.add_argument("--realtime", action="store_true",
                   help="pace SYNC by the wall clock (default: lockstep, the master waits for "
                        "every answer)")
    p.add_argument("--wait-s", type=_wait_s, default=EXTERNAL_WAIT_S, metavar="S",
                   help=f"how long to wait for the device's answer to a SYNC (default "
                        f"{EXTERNAL_WAIT_S:g} s; no answer to the first: exit 2)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--json", action="store_true")
    add_rerun_argument(p)
    p.set_defaults(func=cmd_plant)
