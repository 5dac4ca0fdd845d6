"""`finhil compare`: both controllers over the shipped scenarios and a bearing-rate sweep."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from finhil.tools.errors import UsageError
from finhil.tools.output import ensure_dir, write_atomic
from finhil.tools.session.compare import SPEED_SWEEP_KN, SWEEP_DEG_S, markdown, plot, run_all


def cmd_compare(args: argparse.Namespace) -> int:
    out = Path(args.out)
    ensure_dir(out)
    sweep = SWEEP_DEG_S
    if args.sweep:
        try:
            sweep = tuple(float(x) for x in args.sweep.split(","))
        except ValueError:
            raise UsageError(f"--sweep must be comma-separated deg/s values, got "
                             f"{args.sweep!r}") from None
    speeds = SPEED_SWEEP_KN
    if args.speeds_kn:
        try:
            speeds = tuple(float(x) for x in args.speeds_kn.split(","))
        except ValueError:
            raise UsageError(f"--speeds-kn must be comma-separated knots, got "
                             f"{args.speeds_kn!r}") from None
        if any(not 3.0 <= v <= 35.0 for v in speeds):
            raise UsageError(f"--speeds-kn must lie within 3…35 kn, got {args.speeds_kn!r}")
    progress = None
    if sys.stderr.isatty():
        def progress(text: str) -> None:
            sys.stderr.write(f"\r\033[K{text[:70]}")
    res = run_all(out, args.vehicle, sweep, args.schedule, speeds, progress)
    if progress is not None:
        sys.stderr.write("\r\033[K")
    imgs = plot(res, out)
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
    p.add_argument("--schedule", default=None, metavar="DIR",
                   help="`finhil schedule --controller psi-zdot` output with the scheduled "
                        "images (default: made here, in DIR/schedule-psi-zdot)")
    p.add_argument("--speeds-kn", default=None, metavar="KN,...",
                   help="the speed sweep's speeds (default 10,15,20,25,30)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.set_defaults(func=cmd_compare)
