"""`finhil schedule`: designs over speed × bearing rate, their regions, a cover and the
scheduled firmware images (thesis 5.4)."""

from __future__ import annotations

import argparse
import itertools
import sys

from tqdm import tqdm

from finhil.defaults import CONTROLLER
from finhil.tools.commands._args import bounded
from finhil.tools.design.envelope import DEFAULT_RATES_DEG_S, DEFAULT_SPEEDS_KN, Grid
from finhil.tools.design.lqg_ltr import CONTROLLERS
from finhil.tools.design.regions import PerformanceSpec
from finhil.tools.design.scheduling import run_schedule
from finhil.tools.errors import UsageError
from finhil.tools.output import emit_json, staged_output

#: What `finhil schedule` writes into its folder (a reused folder is cleared of these only).
SCHEDULE_OWNED = ("regions.json", "regions.png", "designs/", "fw-scheduled-*.json")


def _axis(text: str, name: str, lo: float, hi: float) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"--{name} must be comma-separated numbers, got {text!r}") from None
    if not vals or any(not lo <= v <= hi for v in vals) or any(
            b >= c for b, c in itertools.pairwise(vals)):
        raise UsageError(f"--{name} must be strictly ascending values within [{lo:g}, {hi:g}], "
                         f"got {text!r}")
    return vals


def cmd_schedule(args: argparse.Namespace) -> int:
    speeds = _axis(args.speeds_kn, "speeds-kn", 3.0, 35.0)
    rates = _axis(args.rates_deg_s, "rates-deg-s", -4.0, 4.0)
    grid = Grid(speeds, rates, args.max_rudder_deg)
    spec = PerformanceSpec(depth_excursion_m=args.depth_m)
    bar = None
    progress = None
    if not args.json and sys.stderr.isatty():
        total = 2 * len(speeds) * len(rates) + 3
        bar = tqdm(total=total, unit="step", dynamic_ncols=True, file=sys.stderr)

        def progress(text: str) -> None:
            bar.set_description(text[:48])
            bar.update(1)
    try:
        with staged_output(args.out, SCHEDULE_OWNED) as staged:
            res = run_schedule(args.controller, staged.path, grid, args.vehicle, spec,
                               progress=progress)
    finally:
        if bar is not None:
            bar.close()
    res["out"] = str(staged.final(res["out"]))  # where they are now, not where they were made
    for im in res["images"].values():
        im["path"] = str(staged.final(im["path"]))
    if args.json:
        emit_json(res)
        return 0
    im = res["images"]
    sys.stdout.write(
        f"{res['controller']}: {res['nodes']} nodes ({res['reachable']} reachable), chosen "
        f"points {res['chosen_points']}, uncovered {res['uncovered'] or 'none'}\n"
        + "".join(f"  {m}: {v['sets']} gain sets, crc32 {v['crc32']}, starts at node "
                  f"{v['default_node']}, quantized loops "
                  f"{'all stable' if v['all_sets_stable'] else 'NOT all stable'}\n"
                  for m, v in im.items())
        + f"wrote {', '.join(f'{args.out}/{w}' for w in res['written'])}\n")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil schedule` to the parser."""
    p = sub.add_parser("schedule", help="designs over speed × bearing rate, their robust and "
                                        "performance regions, a cover, scheduled images")
    p.add_argument("--controller", choices=sorted(CONTROLLERS), default=CONTROLLER)
    p.add_argument("--vehicle", metavar="NAME|PATH", default=None)
    p.add_argument("--speeds-kn", default=",".join(f"{v:g}" for v in DEFAULT_SPEEDS_KN),
                   metavar="KN,...", help="speeds through the water of the grid (default "
                                          "10,15,20,25,30)")
    p.add_argument("--rates-deg-s", default=",".join(f"{v:g}" for v in DEFAULT_RATES_DEG_S),
                   metavar="DEG_S,...", help="bearing rates of the grid (default -3…3 by 1)")
    p.add_argument("--max-rudder-deg", type=bounded(0.0, 30.0, "deg"), default=25.0,
                   help="the hardest trim turn a node may take (default 25)")
    p.add_argument("--depth-m", type=bounded(0.0, 1000.0, "m"),
                   default=PerformanceSpec.depth_excursion_m,
                   help="depth excursion a performing point may show in its 100 s step")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--json", action="store_true", help="print the summary as JSON, no progress")
    p.set_defaults(func=cmd_schedule)
