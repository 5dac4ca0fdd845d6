"""`finhil firmware build | inspect | replay | codegen`: the firmware image on the bench."""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

from finhil.datafiles.read import check_regular
from finhil.defaults import MAX_RATE_HZ
from finhil.defaults import RATE_HZ as DEFAULT_RATE_HZ
from finhil.firmware_sim.compensator import Compensator
from finhil.firmware_sim.image import FIN_ORDER, Image, ImageError, load
from finhil.tools.errors import UsageError
from finhil.tools.firmware import c_sources, cfirmware, codegen
from finhil.tools.firmware.toolchain import build, read_design
from finhil.tools.output import Progress, check_file_target, staged_files


def _report_text(report: dict, fidelity: dict) -> str:
    lines = [f"rate {report['rate_hz']} Hz: {report['rate_justification']}",
             f"discretization: {report['discretization']}",
             "",
             "realizations measured (closed-loop pole error |Δz|/|1 − z| against float):",
             f"  {'form':<11}{'update':<7}{'32 bit':>11}{'20 bit':>11}{'16 bit':>11}"
             f"{'nonzeros':>10}"]
    rows = report["comparison"]
    keys = sorted({(r["form"], r["update"]) for r in rows}, key=lambda k: (k[0] == "polynomial",
                                                                           k))
    for form, upd in keys:
        cells = []
        for bits in (32, 20, 16):
            r = next(x for x in rows if x["form"] == form and x["update"] == upd
                     and x["bits"] == bits)
            v = r["closed_loop_pole_error"] if form != "polynomial" else r[
                "compensator_pole_error"]
            cells.append(f"{v:11.2e}" + ("" if r["closed_loop_stable"] in (True, None) else "!"))
        nz = next(x["nonzeros"] for x in rows if x["form"] == form and x["update"] == upd)
        lines.append(f"  {form:<11}{upd:<7}{''.join(cells)}{nz:>10}")
    lines.append("  (polynomial: the compensator's characteristic polynomial in direct form, "
                 "its own pole error)")
    ch = report["chosen"]
    lines += [f"chosen: {ch['form']} {ch['update']} (sensitivity {ch['sensitivity']:.3g}: "
              "cheapest within 2x of the least sensitive)",
              f"state bounds (l1 × error limit) {max(report['state_bound']):.4g} of a Q range "
              f"±{report['state_range']:g}; accumulator bound "
              f"2^{report['accumulator_bound_bits']:.2f} < 2^63",
              f"fin command LSB {report['lsb_deg']['fin_command_output']:.3g} deg (integrator "
              f"{report['lsb_deg']['integrator']:.3g} deg)",
              "",
              "closed-loop poles, float → quantized (relative error):"]
    for p in report["closed_loop_poles"][:6]:
        f, q = p["float"], p["quantized"]
        lines.append(f"  {f[0]:+.9f}{f[1]:+.9f}i → {q[0]:+.9f}{q[1]:+.9f}i  "
                     f"({p['relative_error']:.2e})")
    lines.append(f"  … {len(report['closed_loop_poles'])} poles, worst relative error "
                 f"{max(p['relative_error'] for p in report['closed_loop_poles']):.2e}")
    ol, cl = fidelity["open_loop"], fidelity["closed_loop"]
    lines += ["", "fidelity against the float64 reference:"]
    for k, v in ol.items():
        lines.append(f"  open loop, {k} errors: max {v['max_lsb']:.3f} LSB "
                     f"({v['max_deg']:.2e} deg), rms {v['rms_lsb']:.3f} LSB [target ≤ 2 LSB]")
    for k, v in cl.items():
        if "max_diff_percent_of_command" in v:
            lines.append(f"  closed loop, {k}: max difference "
                         f"{v['max_diff_percent_of_command']:.4f} % of the command "
                         "[target ≤ 0.5 %]")
        else:
            lines.append(f"  closed loop, {k}: max {v['max_lsb']:.3f} LSB, "
                         f"rms {v['rms_lsb']:.3f} LSB")
    return "\n".join(lines) + "\n"


def cmd_build(args: argparse.Namespace) -> int:
    if args.rate_hz < 1 or args.rate_hz > MAX_RATE_HZ:
        raise UsageError(f"--rate-hz must be an integer in 1..{MAX_RATE_HZ}, got {args.rate_hz}")
    out = Path(args.out)
    rep = out.with_suffix(".report.json")
    design = read_design(args.design)  # the input first: its mistakes are named before the output's
    check_file_target(out)
    check_file_target(rep)
    Progress.of("firmware build")(f"building the image at {args.rate_hz} Hz (realizations "
                                  "compared, quantized, fidelity checked)")
    image, report, fidelity = build(args.design, args.rate_hz, args.vehicle, design)
    try:  # both files or neither
        with staged_files(out, rep) as (tmp_image, tmp_report):
            tmp_image.write_text(json.dumps(image, indent=1) + "\n")
            tmp_report.write_text(json.dumps({"build": report, "fidelity": fidelity}, indent=1,
                                             default=str) + "\n")
    except OSError as exc:
        raise UsageError(f"cannot write {out}: {exc.strerror}") from None
    sys.stdout.write(_report_text(report, fidelity))
    sys.stdout.write(f"wrote {out} (crc32 {image['crc32']}) and {rep}\n")
    return 0


def inspect_text(img: Image) -> str:
    raw = img.raw
    lsb = math.degrees(2.0**-img.qout)
    lines = [f"{img.path}: {raw['format']} v{raw['version']}, crc32 {raw['crc32']} (verified)",
             f"controller {raw['controller']}, {img.rate_hz} Hz ({img.period_us} µs), vehicle "
             f"{raw['design']['vehicle']['name']}, design sha256 {raw['design']['sha256'][:16]}…",
             f"compensator: {len(img.A)} states, {raw['compensator']['form']} realization, "
             f"{img.update} update, + 2 integrators",
             f"Q formats: states Q{img.qx}, errors Q{img.qe}, integrators Q{img.qcmd}, "
             f"output Q{img.qout} (LSB {lsb:.3g} deg)",
             f"row exponents A {list(img.qA)}",
             f"             B {list(img.qB)}",
             f"             C {list(img.qC)}, D {list(img.qD)}",
             f"error limits (counts): {list(img.emax)} = "
             + ", ".join(f"{e * 2.0**-img.qe:.4g}" for e in img.emax) + " (scaled units)",
             f"scaling Sy: {raw['scaling']['Sy']} for outputs {raw['scaling']['outputs']}"]
    for i, f in enumerate(FIN_ORDER):
        q = 2.0**-img.qcmd
        lines.append(f"fin {f}: limit ±{math.degrees(img.cmd_limit[i] * q):.4g} deg, slew "
                     f"{math.degrees(img.slew[i] * q) * img.rate_hz:.4g} deg/s, trim "
                     f"{math.degrees(img.trim_cmd[i] * q):+.4f} deg")
    lines.append("trim outputs: " + ", ".join(
        f"{k} {v:+.6g}" for k, v in raw["design_point"]["trim_outputs"].items()))
    nz = sum(1 for M in (img.A, img.B, img.C, img.D) for r in M for v in r if v)
    lines.append(f"{nz} nonzero int32 coefficients")
    return "\n".join(lines) + "\n"


def cmd_inspect(args: argparse.Namespace) -> int:
    sys.stdout.write(inspect_text(load(args.image)))
    return 0


def read_inputs(path: str) -> list[tuple[int, int]]:
    """Integer error counts, one row per step, two columns (header line first)."""
    rows = []
    check_regular(path, "replay input", UsageError, f"{path}: no such input file")
    try:
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None or len(header) != 2:
                raise UsageError(f"{path}: the first line must name the 2 error columns")
            for n, row in enumerate(reader, start=2):
                if not row:
                    continue
                if len(row) != 2:
                    raise UsageError(f"{path}:{n}: expected 2 values, got {len(row)}")
                try:
                    a, b = int(row[0]), int(row[1])
                except ValueError:
                    raise UsageError(f"{path}:{n}: error counts must be integers, got "
                                     f"{row}") from None
                if not (min(a, b) >= -(2**31) and max(a, b) <= 2**31 - 1):
                    raise UsageError(f"{path}:{n}: value outside int32")
                rows.append((a, b))
    except FileNotFoundError:
        raise UsageError(f"{path}: no such input file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read ({exc})") from None
    return rows


def cmd_replay(args: argparse.Namespace) -> int:
    img = load(args.image)
    inputs = read_inputs(args.inputs)
    check_file_target(args.out)
    if img.schedule is not None:
        raise UsageError(f"{args.image} is a scheduled image: replay takes single designs (the "
                         "scheduled step needs the scheduling inputs too)")
    if args.engine == "c":
        try:
            eng = codegen.CEngine(img)
        except (RuntimeError, subprocess.CalledProcessError) as exc:
            raise UsageError(f"cannot build the C engine: {exc}") from None
    else:
        eng = Compensator(img)
    rows = []
    for k, (a, b) in enumerate(inputs):
        out = eng.step(a, b)
        rows.append([k, out[0], out[1], *eng.z, *eng.cmd])
    try:  # whole or not at all
        with staged_files(args.out) as (tmp,), open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["step", "cmd_stern", "cmd_rudder",
                        *(f"z{i}" for i in range(len(img.A))), "int_stern", "int_rudder"])
            w.writerows(rows)
    except OSError as exc:
        raise UsageError(f"cannot write {args.out}: {exc.strerror}") from None
    sys.stdout.write(f"replayed {len(inputs)} steps with the {args.engine} engine → {args.out}\n")
    return 0


def cmd_codegen(args: argparse.Namespace) -> int:
    img = load(args.image)
    try:
        paths = c_sources.write(img, Path(args.out))
    except OSError as exc:
        raise UsageError(f"cannot write into {args.out}: {exc.strerror}") from None
    sys.stdout.write("wrote " + ", ".join(str(p) for p in paths) + "\n")
    return 0


def cmd_c(args: argparse.Namespace) -> int:
    """Build the C firmware for a target (cached), or write its sources."""
    img = load(args.image)
    if args.sources:
        out = Path(args.sources)
        try:
            out.mkdir(parents=True, exist_ok=True)
            for name, text in cfirmware.sources(img, args.target).items():
                (out / name).write_text(text)
        except OSError as exc:
            raise UsageError(f"cannot write into {out}: {exc.strerror}") from None
        sys.stdout.write(f"wrote the {args.target} firmware's sources into {out}\n")
        return 0
    try:
        binary = cfirmware.build(img, args.target, progress=Progress.of("firmware c"))
        line = f"the {args.target} firmware: {binary}"
        if args.target == "m4":
            sz = cfirmware.size(binary)
            line += f" (flash {sz['flash']} B, RAM {sz['ram']} B)"
    except cfirmware.FirmwareBuildError as exc:
        raise UsageError(str(exc)) from None
    sys.stdout.write(line + "\n")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil firmware …` to the parser."""
    p = sub.add_parser("firmware", help="build, inspect, replay and generate the firmware")
    fsub = p.add_subparsers(dest="firmware_command", metavar="ACTION", parser_class=type(p))
    fsub.required = True
    b = fsub.add_parser("build", help="discretize, realize, quantize: design.json → image")
    b.add_argument("--design", required=True, metavar="DIR/design.json")
    b.add_argument("--rate-hz", type=int, default=DEFAULT_RATE_HZ,
                   help=f"control rate (default {DEFAULT_RATE_HZ})")
    b.add_argument("--vehicle", metavar="NAME|PATH", default=None,
                   help="the vehicle file (default: the one the design names; checked by hash)")
    b.add_argument("--out", required=True, metavar="fw-image.json")
    b.set_defaults(func=cmd_build)
    i = fsub.add_parser("inspect", help="print an image readably (verifies its CRC)")
    i.add_argument("image")
    i.set_defaults(func=cmd_inspect)
    r = fsub.add_parser("replay", help="run the integer step on integer error inputs")
    r.add_argument("image")
    r.add_argument("--inputs", required=True, metavar="IN.csv",
                   help="a header line naming 2 columns, then one row per step: the scaled "
                        "errors e = Sy^-1 (command - measured) of the image's 2 outputs, in the "
                        "order and Q format `firmware inspect` prints (integers: with errors "
                        "Q27, 2^27 is one scaled unit); beyond the image's error limits they are "
                        "clamped and counted")
    r.add_argument("--engine", choices=("python", "c"), default="python")
    r.add_argument("--out", required=True, metavar="OUT.csv",
                   help="step, cmd_stern and cmd_rudder (fin commands, radians in the output Q "
                        "format), z0... (the states, states' Q), int_stern, int_rudder (the "
                        "integrators, integrators' Q)")
    r.set_defaults(func=cmd_replay)
    c = fsub.add_parser("codegen", help="generate C99 header and source")
    c.add_argument("image")
    c.add_argument("--out", required=True, metavar="DIR")
    c.set_defaults(func=cmd_codegen)
    k = fsub.add_parser("c", help="build the C firmware (native process or Cortex-M4 ELF)")
    k.add_argument("image")
    k.add_argument("--target", choices=("native", "m4"), default="native")
    k.add_argument("--sources", metavar="DIR", default=None,
                   help="write the sources (generated and shipped) here instead of building")
    k.set_defaults(func=cmd_c)


__all__ = ["ImageError", "register"]
