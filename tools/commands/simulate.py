"""`finhil simulate`: an open-loop rudder step from a straight run, optionally to CSV."""

from __future__ import annotations

import argparse

from finhil.tools.commands._plant import add_design_point_args, cmd_simulate


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil simulate` to the parser."""
    p = sub.add_parser("simulate", help="open-loop rudder step from a straight run")
    add_design_point_args(p)
    p.add_argument("--duration", type=float, required=True, metavar="S", help="seconds")
    p.add_argument("--step", type=float, default=0.1, metavar="DT",
                   help="integration step in s (default 0.1, see plant/integrate.py)")
    p.add_argument("--out", metavar="FILE.csv", help="write every step's state and controls")
    p.set_defaults(func=cmd_simulate)
