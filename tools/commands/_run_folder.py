"""What `finhil run` and `finhil plant` share: the scenario a run plays, the run folder (what it
may hold, the image made in it, summary.json and the closing lines)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from finhil.defaults import CONTROLLER
from finhil.defaults import SCENARIO as DEFAULT_SCENARIO
from finhil.firmware_sim.image import load as load_image
from finhil.tools.design.controllers import OUTPUT_UNITS, integral_unit
from finhil.tools.errors import UsageError
from finhil.tools.output import Progress, emit_json, files_written, write_atomic
from finhil.tools.session.config import RunConfig, load_config
from finhil.tools.session.run import prepare
from finhil.tools.session.scenario import ScenarioError, within_envelope
from finhil.tools.session.scenario import load as load_scenario
from finhil.tools.spec.judge import verdict_line
from finhil.tools.telemetry.tap import DEFAULT_FILE, check_recording


def _image_controller(path: str) -> str:
    """The controller an image was built for (a bad image: the usual refusal, from prepare)."""
    try:
        return load_image(Path(path)).controller
    except (ValueError, OSError, KeyError):
        return CONTROLLER


def scenario_for(args: argparse.Namespace):
    """The scenario to play, and the controller settled from it (`args.controller` when given,
    else the scenario's own, else the image's, else psi-zdot)."""
    try:
        scen = load_scenario(args.scenario) if args.scenario else None
        if args.controller is None:
            args.controller = (scen.controller if scen is not None else
                               _image_controller(args.image) if args.image else CONTROLLER)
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


def finish(args: argparse.Namespace, res, tap, out: Path) -> int:
    """summary.json (the session's summary), then the closing lines or the summary as JSON
    (inside the folder's lock); exit status 1 when the recording failed during the run."""
    summary = res.summary
    failed = summary.get("telemetry_error")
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
