"""`finhil calibrate`: fit a vehicle's coefficients to published data and report every target."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from finhil.plant import trim as trim_mod
from finhil.tools.design.calibrate import (
    DOCS,
    Calibration,
    Spec,
    _paths,
    comparison_rows,
    format_table,
    load_spec,
    write_vehicle,
)
from finhil.tools.errors import UsageError
from finhil.tools.output import write_atomic


def _installed(path: Path) -> bool:
    """Whether a file belongs to an installed finhil (a wheel in site-packages), not to a
    source checkout."""
    return any(part in ("site-packages", "dist-packages") for part in path.resolve().parts)


def cmd_calibrate(args: argparse.Namespace) -> int:
    spec = load_spec(args.spec)
    cal = Calibration(spec)
    if args.write:
        for target in (cal.vehicle_path, DOCS):
            if _installed(Path(target)):
                raise UsageError(f"calibrate --write rewrites {target}, a file of the installed "
                                 "finhil: run it from a source checkout (pip install -e .)")
    if args.check:
        values = cal.current()
    else:
        sys.stderr.write(f"fitting {len(spec.parameters)} parameters to "
                         f"{cal._n_targets()} published numbers ...\n")
        start = cal.current() if args.start == "current" else None
        values = cal.fit(max_nfev=args.max_nfev, verbose=1 if args.verbose else 0, start=start)
    cal._guess = None
    try:
        out = cal.outputs(values)
    except trim_mod.TrimError as exc:
        raise UsageError(f"the {'current' if args.check else 'fitted'} vehicle has no trim at "
                         f"the design point: {exc}") from None
    rows = comparison_rows(cal, out)
    table = format_table(rows)
    sys.stdout.write(table + "\n")
    failed = [r["name"] for r in rows if r["accepted"] and not r["ok"]]
    sys.stdout.write("all accepted targets within tolerance\n" if not failed else
                      f"outside tolerance: {', '.join(failed)}\n")
    if not args.check:
        sys.stdout.write("\nfitted parameters (prior → fitted, bounds):\n")
        for p, v, pr in zip(spec.parameters, values, cal.prior, strict=True):
            at_bound = " (at bound)" if np.isclose(v, p["bounds"][0]) or np.isclose(
                v, p["bounds"][1]) else ""
            sys.stdout.write(f"  {', '.join(_paths(p)):<44} {pr:+.4g} → {v:+.5g}  "
                             f"[{p['bounds'][0]:g}, {p['bounds'][1]:g}]{at_bound}\n")
    for path, v in cal.derived_values(values):
        sys.stdout.write(f"  {path:<44} derived → {v:+.5g}\n")
    if args.write and not args.check:
        write_atomic(cal.vehicle_path, write_vehicle(cal, values))
        DOCS.parent.mkdir(exist_ok=True)
        write_atomic(DOCS, _docs(spec, rows))
        sys.stdout.write(f"wrote {cal.vehicle_path} and {DOCS}\n")
    return 0 if not failed else 1


def _docs(spec: Spec, rows: list[dict]) -> str:
    return (f"# Calibration of `{spec.vehicle}` to the thesis's published linear model\n\n"
            "Produced by `finhil calibrate --write` from "
            f"`{spec.path.relative_to(spec.path.parent.parent.parent)}`; "
            "`finhil calibrate --check` prints the same table for the shipped file.\n"
            "Design point: 30 kn straight ahead sets the propeller; steady turn at +2° rudder, "
            "sail planes 0, stern planes trimmed for θ = 0. Values in the thesis's units.\n\n"
            + format_table(rows, markdown=True) + "\n")


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil calibrate` to the parser."""
    p = sub.add_parser("calibrate", help="fit a vehicle to a published linear model")
    p.add_argument("--spec", metavar="NAME|PATH", default=None,
                   help="calibration spec (default: thesis-30kt)")
    p.add_argument("--check", action="store_true",
                   help="only compare the vehicle file as it is with the targets")
    p.add_argument("--write", action="store_true",
                   help="write the fitted values into the vehicle file and docs/calibration.md")
    p.add_argument("--start", choices=("prior", "current"), default="prior",
                   help="start the fit at the priors (default, reproducible) or at the values "
                        "the vehicle file holds now")
    p.add_argument("--max-nfev", type=int, default=150,
                   help="least-squares evaluations of stage 1 (default 150)")
    p.add_argument("--verbose", action="store_true", help="print the optimizer's progress")
    p.set_defaults(func=cmd_calibrate)
