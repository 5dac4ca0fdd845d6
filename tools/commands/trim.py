"""`finhil trim`: the equilibrium at a speed (and rudder angle)."""

from __future__ import annotations

import argparse

from finhil.tools.commands._plant import add_design_point_args, cmd_trim


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil trim` to the parser."""
    p = sub.add_parser("trim", help="equilibrium at a speed (and rudder angle)")
    add_design_point_args(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_trim)
