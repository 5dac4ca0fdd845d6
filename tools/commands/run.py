"""`finhil run`: the HIL loop on CAN — plant, firmware and ground station — for one scenario."""

from __future__ import annotations

import argparse
import sys

from finhil.bus.transport import DEFAULT_SPEC
from finhil.defaults import CONTROLLER_NAMES, MAX_RATE_HZ
from finhil.defaults import RATE_HZ as DEFAULT_RATE_HZ
from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.commands._args import check_bus, image_rate, whole
from finhil.tools.commands._run_folder import (
    RUN_OWNED,
    finish,
    prepared_config,
    scenario_for,
)
from finhil.tools.errors import UsageError
from finhil.tools.output import Progress, staged_output
from finhil.tools.session.run import run_scenario
from finhil.tools.session.session import DEVICES, FIRMWARE_MODES, OPERATOR_MODES, Options
from finhil.tools.spec.args import add_spec_argument, requirements_of
from finhil.tools.telemetry.args import add_rerun_argument
from finhil.tools.telemetry.tap import DEFAULT_FILE, check_recording, open_tap


def options(args: argparse.Namespace) -> Options:
    """The session's options from `finhil run`'s flags (`--processes` = `--firmware process`;
    `--realtime` runs an inline firmware in its own thread)."""
    firmware = "process" if args.processes else args.firmware
    device = "python"
    if firmware == "python":  # the Python firmware, inline (the default)
        firmware = "inline"
    elif firmware in DEVICES:  # the C firmware: its own process
        firmware, device = "process", firmware
    if args.realtime and firmware == "inline":
        firmware = "thread"
    operator = args.operator or "mavlink"
    return Options(bus=args.can, realtime=args.realtime, firmware=firmware,
                   operator=operator, failure_injection=args.failure_injection,
                   device=device)


def cmd_run(args: argparse.Namespace) -> int:
    args.requirement_set = requirements_of(args)  # a bad --spec: refused before any work
    if args.campaign is not None or args.case is not None:
        return _campaign_case(args)
    args.rate_hz = image_rate(args, DEFAULT_RATE_HZ)
    scen = scenario_for(args)
    opts = options(args)
    opts.check()
    if args.vehicle is not None:
        load_vehicle(args.vehicle)  # a bad vehicle file is refused before anything is made
    if opts.bus is not None:
        check_bus(opts.bus)  # a bus that cannot be opened, too
    with staged_output(args.out, RUN_OWNED) as staged:
        cfg = prepared_config(args, staged)
        out = staged.path
        tap = open_tap(args.rerun, out, scenario=scen, period_s=cfg.period_s,
                       length_m=cfg.vehicle.length, vehicle_path=cfg.vehicle.path,
                       keep_serving=args.rerun.mode == "serve" and sys.stdin.isatty())
        res = run_scenario(cfg, scen, out, opts, telemetry=tap,
                           progress=Progress.of("run", args), requirements=args.requirement_set,
                           float_reference=args.float_reference)
        return finish(args, res, tap, out)


def _campaign_case(args: argparse.Namespace) -> int:
    """`--campaign DIR --case N`: that case again, exactly (its image, sampled plant, session
    options), into a run folder with the usual files; its metrics in summary.json."""
    if args.campaign is None or args.case is None:
        raise UsageError("--campaign DIR and --case N go together")
    # deferred: the campaign stack (pyarrow), only for `finhil run --case`
    from finhil.tools.campaign.rerun import campaign_requirements, case_summary, setup_case

    if args.requirements is None:  # judged as the campaign was
        args.requirement_set = campaign_requirements(args.campaign)
    s = setup_case(args.campaign, args.case)
    with staged_output(args.out, RUN_OWNED) as staged:
        if args.rerun.mode != "off":
            check_recording(staged.path / DEFAULT_FILE)
        staged.commit()
        out = staged.path
        tap = open_tap(args.rerun, out, scenario=s.scenario, period_s=s.config.period_s,
                       length_m=s.config.vehicle.length,
                       keep_serving=args.rerun.mode == "serve" and sys.stdin.isatty())
        res = run_scenario(s.config, s.scenario, out, s.options, telemetry=tap,
                           requirements=args.requirement_set,
                           float_reference=args.float_reference)
        res.summary["campaign_case"] = case_summary(args.campaign, s, res)  # the campaign's
        return finish(args, res, tap, out)


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil run` to the parser."""
    p = sub.add_parser("run", help="the HIL loop: plant and firmware on CAN, a scenario")
    p.add_argument("--scenario", metavar="NAME|PATH", default=None,
                   help="default: appendix-c (psi-zdot) or table-5-1 (r-theta)")
    p.add_argument("--controller", choices=CONTROLLER_NAMES, default=None,
                   help="default: the scenario's controller (or the image's; else psi-zdot)")
    p.add_argument("--vehicle", metavar="NAME|PATH", default=None)
    p.add_argument("--realtime", action="store_true", help="pace SYNC by the wall clock")
    p.add_argument("--can", metavar="SPEC", default=None,
                   help=f"bus spec (default: a fresh in-process {DEFAULT_SPEC.split(':')[0]} "
                        "bus)")
    p.add_argument("--firmware", choices=(*FIRMWARE_MODES, *DEVICES), default="inline",
                   help="how the fin controller runs: inline (in the time master's period: "
                        "cooperative lockstep, the default; also: python), thread (its own "
                        "thread), process (its own OS process; needs --can socketcan:...); or "
                        "the C firmware: native (a Linux process, on --can socketcan:IFACE or "
                        "an SLCAN line on loopback), m4 (cross-compiled, in qemu-system-arm, "
                        "SLCAN on its UART); every one takes its commands from the command "
                        "computer's OP_CMD frames")
    p.add_argument("--processes", action="store_true", help="the same as --firmware process")
    p.add_argument("--operator", choices=OPERATOR_MODES, default=None,
                   help="mavlink: a ground station plays the scenario over MAVLink to the "
                        "command computer (default); direct: the command computer plays the "
                        "scenario as a command schedule, no link; either way the fin "
                        "controller gets OP_CMD frames")
    p.add_argument("--failure-injection", action="store_true",
                   help="let MAV_CMD_INJECT_FAILURE take effect (SYS_FAILURE_EN 1): faults "
                        "injected live by the ground station")
    p.add_argument("--rate-hz", type=whole(1, MAX_RATE_HZ, "Hz"), default=None,
                   help=f"control rate of an image built here (default {DEFAULT_RATE_HZ})")
    p.add_argument("--any-vehicle", action="store_true",
                   help="run --vehicle even if the image was designed for another vehicle file")
    p.add_argument("--float-reference", action="store_true",
                   help="also run the float64 compensator and compare")
    p.add_argument("--design", metavar="design.json", default=None)
    p.add_argument("--image", metavar="fw-image.json", default=None)
    p.add_argument("--campaign", metavar="DIR", default=None,
                   help="rerun a case of the campaign in DIR exactly (with --case)")
    p.add_argument("--case", type=int, metavar="N", default=None,
                   help="the case of --campaign to rerun")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--json", action="store_true")
    add_rerun_argument(p)
    add_spec_argument(p)
    p.set_defaults(func=cmd_run)
