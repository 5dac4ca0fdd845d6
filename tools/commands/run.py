"""`finhil run`: the HIL loop on CAN — plant, firmware and ground station — for one scenario."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from finhil.bus.transport import DEFAULT_SPEC, parse_spec
from finhil.firmware_sim.image import load as load_image
from finhil.plant.vehicle import KNOT
from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.errors import UsageError
from finhil.tools.output import emit_json, files_written, output_folder
from finhil.tools.session.run import _RUNS, START_DEPTH_M, float_comparison, prepare, simulate
from finhil.tools.session.scenario import (
    DEFAULT_SCENARIO,
    OUTPUT_UNITS,
    ScenarioError,
    integral_unit,
)
from finhil.tools.session.scenario import load as load_scenario
from finhil.tools.telemetry.tap import (
    DEFAULT_FILE,
    add_rerun_argument,
    check_recording,
    open_tap,
)


def _image_controller(path: str) -> str:
    """The controller an image was built for (a bad image: the usual refusal, from prepare)."""
    try:
        return str(load_image(Path(path)).raw["controller"])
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
        return scen.for_controller(args.controller)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None


#: What a run folder may hold, in the order the closing line names them.
RUN_FILES = ("summary.json", "can.log", "mavlink.tlog", DEFAULT_FILE, "can-float.log",
             "mavlink-float.tlog", "fw-image.json", "fw-image.report.json", "design/design.json",
             "design/report.md")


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
    lines.append(f"  depth change: largest {dep['max_abs']:.2f} m, at the end {dep['final']:+.2f} m"
                 f" (+ = deeper: z is down; the run starts at {summary['start_depth_m']:g} m)")
    lines.append("  fins max: " + ", ".join(
        f"{f} {v['max_angle_deg']:.2f} deg at {v['max_rate_deg_s']:.2f} deg/s"
        for f, v in summary["fins"].items() if f != "sail"))
    lines.append(f"  firmware {summary['firmware']['steps']} steps, "
                 f"{summary['firmware']['deadline_misses']} deadline misses; bus load "
                 f"{summary['bus']['load_percent']:.1f} %, "
                 f"{sum(summary['bus']['rejected'].values())} frames rejected")
    written = files_written(out, RUN_FILES)
    lines.append("wrote " + ", ".join(str(p) for p in written))
    if out / DEFAULT_FILE in written:
        lines.append(f"view the recording: finhil view {out}")
    return lines


def cmd_run(args: argparse.Namespace) -> int:
    vehicle = load_vehicle(args.vehicle)
    scen = _scenario(args)
    spec = args.can or f"virtual:finhil-{os.getpid()}-{next(_RUNS)}"
    interface, _ = parse_spec(spec)
    if args.processes and interface == "virtual":
        raise UsageError("--processes needs a bus between processes (the virtual bus lives in "
                         "one process): add --can socketcan:vcan0")
    with output_folder(args.out) as out:
        if args.rerun.mode != "off":
            check_recording(out / DEFAULT_FILE)  # before the design: fail before the work
        img_path = prepare(out, args.controller, args.vehicle, args.design, args.image)
        img = load_image(img_path)
        tap = open_tap(args.rerun, out, scenario=scen, period_s=1.0 / img.rate_hz,
                       length_m=vehicle.length,
                       keep_serving=args.rerun.mode == "serve" and sys.stdin.isatty())
        summary, plant = simulate(vehicle=vehicle, img_path=img_path, scen=scen, out=out,
                                  spec=spec, realtime=args.realtime, processes=args.processes,
                                  telemetry=tap)
    if args.float_reference:
        fspec = f"virtual:finhil-{os.getpid()}-{next(_RUNS)}" if interface == "virtual" else spec
        _, fplant = simulate(vehicle=vehicle, img_path=img_path, scen=scen, out=out, spec=fspec,
                             engine="float", log_name="can-float.log")
        summary["float_reference"] = float_comparison(plant, fplant, scen)
    summary["vehicle"] = vehicle.name
    summary["start_depth_m"] = START_DEPTH_M
    summary["design_point"] = {"speed_kn": img.raw["design_point"]["speed_mps"] / KNOT}
    failed = tap.stats.get("error") if tap is not None else None
    if failed:
        summary["telemetry_error"] = failed
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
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
    p.add_argument("--processes", action="store_true",
                   help="firmware as a separate OS process (needs --can socketcan:...)")
    p.add_argument("--float-reference", action="store_true",
                   help="also run the float64 compensator and compare")
    p.add_argument("--design", metavar="design.json", default=None)
    p.add_argument("--image", metavar="fw-image.json", default=None)
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--json", action="store_true")
    add_rerun_argument(p)
    p.set_defaults(func=cmd_run)
