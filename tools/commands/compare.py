"""`finhil compare`: both controllers over the shipped scenarios and a bearing-rate sweep."""

from __future__ import annotations

import argparse
import json
import sys

from finhil.tools.commands._args import whole
from finhil.tools.errors import UsageError
from finhil.tools.output import staged_output, write_atomic
from finhil.tools.session.compare import (
    SPEED_SWEEP_KN,
    SWEEP_DEG_S,
    markdown,
    plot,
    regions_picture,
    run_all,
    schedule_folders,
)
from finhil.tools.spec.args import add_spec_argument, requirements_of

#: What `finhil compare` writes into its folder (a reused folder is cleared of these only): each
#: controller's runs, the schedule made here, the table, the report and the plot.
COMPARE_OWNED = ("compare.json", "compare.md", "compare_sweep.png", "psi-zdot/", "r-theta/",
                 "psi-zdot-scheduled-*/", "r-theta-scheduled-*/", "schedule-psi-zdot/",
                 "schedule-r-theta/", "regions.png")


def _floats(text: str, name: str, unit: str, lo: float, hi: float) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise UsageError(f"{name} must be comma-separated {unit} values, got {text!r}") from None
    if any(not lo <= v <= hi for v in vals):
        raise UsageError(f"{name} must lie within {lo:g}…{hi:g} {unit}, got {text!r}")
    return vals


def command_line(args: argparse.Namespace) -> str:
    """The command that made this comparison, for compare.json (the README's table cites it)."""
    opts = [f"--schedule {d}" for d in args.schedule or []]
    for flag, value in (("--sweep", args.sweep), ("--speeds-kn", args.speeds_kn),
                        ("--spec", args.requirements), ("--vehicle", args.vehicle)):
        if value is not None:
            opts.append(f"{flag}={value}")
    if args.workers != 1:
        opts.append(f"--workers {args.workers}")
    return " ".join(["finhil compare", *opts, "--out", args.out])


def cmd_compare(args: argparse.Namespace) -> int:
    reqs = requirements_of(args)
    sweep = _floats(args.sweep, "--sweep", "deg/s", -3.0, 3.0) if args.sweep else SWEEP_DEG_S
    speeds = (_floats(args.speeds_kn, "--speeds-kn", "kn", 3.0, 35.0) if args.speeds_kn
              else SPEED_SWEEP_KN)
    if args.vehicle is not None:
        from finhil.plant.vehicle import load

        load(args.vehicle)  # a bad vehicle file is refused before the folder is made
    schedule_folders(args.schedule)  # and a --schedule folder without images
    progress = None
    if sys.stderr.isatty():
        def progress(text: str) -> None:
            sys.stderr.write(f"\r\033[K{text[:70]}")
    with staged_output(args.out, COMPARE_OWNED) as staged:
        out = staged.path
        res = run_all(out, args.vehicle, sweep, args.schedule, speeds, progress, reqs,
                      args.workers)
        if progress is not None:
            sys.stderr.write("\r\033[K")
        res["command"] = command_line(args)
        imgs = plot(res, out) + regions_picture(res, out)
        write_atomic(out / "compare.json", json.dumps(res, indent=1, default=str) + "\n")
        write_atomic(out / "compare.md", markdown(res, imgs))
    sys.stdout.write(markdown(res, imgs))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="both controllers on the thesis's scenarios and a "
                                       "bearing-rate sweep (Chapter 5)")
    p.add_argument("--vehicle", default=None)
    p.add_argument("--sweep", default=None, metavar="DEG_S,...",
                   help="commanded bearing rates (default -3 … +1 deg/s in 0.5 steps)")
    p.add_argument("--schedule", action="append", default=None, metavar="DIR",
                   help="`finhil schedule` output with a controller's scheduled images, once "
                        "per controller (default: made here, in DIR/schedule-CONTROLLER)")
    p.add_argument("--speeds-kn", default=None, metavar="KN,...",
                   help="the speed sweep's speeds (default 10,15,20,25,30)")
    p.add_argument("--workers", type=whole(1, 64, "processes"), default=1, metavar="N",
                   help="processes flying the sweep runs at once (default 1)")
    p.add_argument("--out", required=True, metavar="DIR")
    add_spec_argument(p)
    p.set_defaults(func=cmd_compare)
