"""`finhil simulate`: an open-loop rudder step from a straight run, optionally to CSV."""

from __future__ import annotations

import argparse

from finhil.tools.commands._args import bounded
from finhil.tools.commands._plant import add_design_point_args, cmd_simulate
from finhil.tools.session.scenario import MAX_DURATION_S


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil simulate` to the parser."""
    p = sub.add_parser("simulate", help="open-loop rudder step from a straight run")
    add_design_point_args(p)
    p.add_argument("--duration", type=bounded(0.0, MAX_DURATION_S, "s"), required=True,
                   metavar="S", help=f"seconds (at most {MAX_DURATION_S:g}: six simulated hours)")
    p.add_argument("--step", type=bounded(0.0, 1.0, "s"), default=0.1, metavar="DT",
                   help="integration step in s (default 0.1, see plant/integrate.py)")
    p.add_argument("--out", metavar="FILE.csv", help="write every step's state and controls")
    p.set_defaults(func=cmd_simulate)
