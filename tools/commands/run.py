"""`finhil run`: the HIL loop on CAN — plant, firmware and ground station — for one scenario."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from finhil.bus.transport import DEFAULT_SPEC
from finhil.firmware_sim.image import load as load_image
from finhil.plant.vehicle import KNOT
from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.commands._args import check_bus, image_rate, whole
from finhil.tools.design.controllers import OUTPUT_UNITS, integral_unit
from finhil.tools.errors import UsageError
from finhil.tools.firmware.build import DEFAULT_RATE_HZ, MAX_RATE_HZ
from finhil.tools.output import (
    Progress,
    emit_json,
    files_written,
    staged_output,
    write_atomic,
)
from finhil.tools.session.config import RunConfig, load_config
from finhil.tools.session.run import float_comparison, prepare, run_scenario
from finhil.tools.session.scenario import DEFAULT_SCENARIO, ScenarioError, within_envelope
from finhil.tools.session.scenario import load as load_scenario
from finhil.tools.session.session import DEVICES, FIRMWARE_MODES, OPERATOR_MODES, Options
from finhil.tools.session.wave_metrics import run_sea_metrics
from finhil.tools.spec.args import add_spec_argument, requirements_of
from finhil.tools.spec.judge import judge_run, verdict_line
from finhil.tools.telemetry.args import add_rerun_argument
from finhil.tools.telemetry.tap import DEFAULT_FILE, check_recording, open_tap


def _image_controller(path: str) -> str:
    """The controller an image was built for (a bad image: the usual refusal, from prepare)."""
    try:
        return load_image(Path(path)).controller
    except (ValueError, OSError, KeyError):
        return "psi-zdot"


def _scenario(args: argparse.Namespace):
    """The scenario to play, and the controller settled from it (`args.controller` when given,
    else the scenario's own, else the image's, else psi-zdot)."""
    try:
        scen = load_scenario(args.scenario) if args.scenario else None
        if args.controller is None:
            args.controller = (scen.controller if scen is not None else
                               _image_controller(args.image) if args.image else "psi-zdot")
        if scen is None:
            scen = load_scenario(DEFAULT_SCENARIO[args.controller])
        scen, warnings = within_envelope(scen.for_controller(args.controller))
        for w in warnings:  # up front, before any work
            sys.stderr.write(f"finhil run: warning: {w}\n")
        return scen
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None


#: What a run folder may hold, in the order the closing line names them.
RUN_FILES = ("summary.json", "can.log", "mavlink.tlog", DEFAULT_FILE, "can-float.log",
             "mavlink-float.tlog", "fw-image.json", "fw-image.report.json", "design/design.json",
             "design/report.md")
#: The entries of a run folder a run owns: a reused folder is cleared of these (and only these)
#: when the run starts, so that it holds this run's files and no earlier run's.
RUN_OWNED = (*(n for n in RUN_FILES if "/" not in n), "design/")


def closing_lines(summary: dict, out: Path) -> list[str]:
    """What `finhil run` prints: every figure with its unit, then the files that exist."""
    lines = [f"{summary['scenario']} with the {summary['controller']} controller: "
             f"{summary['sim_s']:g} s simulated in {summary['wall_s']:.2f} s "
             f"({summary['realtime_factor']:.0f}x real time)"]
    for name, m in summary["outputs"].items():
        u = integral_unit(name)
        lines.append(f"  {name} ({OUTPUT_UNITS[name]}): integral error {m['integral_error']:+.4g}"
                     f" {u} (first 100 s {m['integral_error_0_100s']:+.4g} {u})")
    dep = summary["depth_excursion_m"]
    lines.append(f"  depth change: largest {dep['peak_abs']:.2f} m, at the end {dep['end']:+.2f} m"
                 f" (+ = deeper: z is down; the run starts at {summary['start_depth_m']:g} m)")
    lines.append("  fins max: " + ", ".join(
        f"{f} {v['max_angle_deg']:.2f} deg at {v['max_rate_deg_s']:.2f} deg/s"
        for f, v in summary["fins"].items() if f != "sail"))
    lines.append(f"  firmware {summary['firmware']['steps']} steps, "
                 f"{summary['firmware']['deadline_misses']} deadline misses; bus load "
                 f"{summary['bus']['load_percent']:.1f} %, "
                 f"{sum(summary['bus']['rejected'].values())} frames rejected")
    if "sea" in summary:
        sea = summary["sea"]
        lines.append(f"  sea: depth RMS {sea['depth_rms_m']:.2f} m (shallowest "
                     f"{sea['depth_min_m']:.2f} m{', broached' if sea.get('broached') else ''}),"
                     f" pitch RMS {sea['pitch_rms_deg']:.2f} deg, stern-plane rate RMS "
                     f"{sea['stern']['rate_rms_deg_s']:.2f} deg/s")
    if "requirements" in summary:
        lines.append(f"  {verdict_line(summary['requirements'])}")
    for f in summary.get("faults", []):
        r = f["reaction"]
        bits = ", ".join(r["fault_bits"]) or "no fault bit"
        lines.append(f"  fault at {f['start_s']:g} s: {f['what']} → {' → '.join(r['states'])}"
                     f" ({bits}){'' if r['recovered'] else '; not recovered'}")
    written = files_written(out, RUN_FILES)
    lines.append("wrote " + ", ".join(str(p) for p in written))
    if out / DEFAULT_FILE in written:
        lines.append(f"view the recording: finhil view {out}")
    return lines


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
    scen = _scenario(args)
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
                           progress=Progress.of("run", args))
        return _finish(args, cfg, scen, opts, res, tap, out)


def prepared_config(args: argparse.Namespace, staged) -> RunConfig:
    """The run's configuration, its design and image made in the staging folder, then the
    folder committed: what follows (the session, its live recordings) writes in place, where a
    signal leaves what was recorded (see `tools.output.staged_output`)."""
    if args.rerun.mode != "off":
        check_recording(staged.path / DEFAULT_FILE)  # before the design: fail before the work
    img_path = prepare(staged.path, args.controller, args.vehicle, args.design, args.image,
                       args.rate_hz, progress=Progress.of(args.command, args))
    cfg = load_config(img_path, args.vehicle, any_vehicle=args.any_vehicle,
                      controller=args.controller)
    staged.commit()
    return dataclasses.replace(cfg, image_path=staged.final(img_path))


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
        res = run_scenario(s.config, s.scenario, out, s.options, telemetry=tap)
        res.summary["campaign_case"] = case_summary(args.campaign, s, res)
        return _finish(args, s.config, s.scenario, s.options, res, tap, out)


def _finish(args: argparse.Namespace, cfg, scen, opts: Options, res, tap, out: Path) -> int:
    """The float reference if asked, summary.json, the closing lines (inside the folder's lock)."""
    summary = res.summary
    if args.float_reference:
        fopts = Options(bus=None if opts.bus is None or opts.bus.startswith("virtual")
                        else opts.bus, operator=opts.operator, engine="float",
                        log_name="can-float.log")
        fres = run_scenario(cfg, scen, out, fopts)
        summary["float_reference"] = float_comparison(res.plant, fres.plant, scen)
    summary["vehicle"] = cfg.vehicle.name
    if not cfg.vehicle_checked:
        summary["vehicle_mismatch"] = {"image_designed_for": cfg.image.vehicle.name,
                                       "vehicle_file": cfg.vehicle.path}
    summary["start_depth_m"] = (scen.run_config(cfg) if scen is not None else cfg).start_depth_m
    if scen is not None and scen.environment is not None and scen.environment.sea is not None:
        summary["sea"] = run_sea_metrics(res.plant, cfg.vehicle)
    summary.update(judge_run(args.requirement_set, res.plant, scen, cfg.vehicle))
    summary["design_point"] = {"speed_kn": cfg.image.design_point.speed_mps / KNOT}
    failed = tap.stats.get("error") if tap is not None else None
    if failed:
        summary["telemetry_error"] = failed
    write_atomic(out / "summary.json", json.dumps(summary, indent=1, allow_nan=False) + "\n")
    if args.json:
        emit_json(summary)
    else:
        sys.stdout.write("\n".join(closing_lines(summary, out)) + "\n")
    if failed:
        sys.stderr.write(f"finhil run: error: the recording failed during the run ({failed})\n")
        return 1
    if tap is not None and args.rerun.mode == "serve":  # interactive: keep the web viewer up
        sys.stdout.flush()
        tap.hold()
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil run` to the parser."""
    p = sub.add_parser("run", help="the HIL loop: plant and firmware on CAN, a scenario")
    p.add_argument("--scenario", metavar="NAME|PATH", default=None,
                   help="default: appendix-c (psi-zdot) or table-5-1 (r-theta)")
    p.add_argument("--controller", choices=("psi-zdot", "r-theta"), default=None,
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
