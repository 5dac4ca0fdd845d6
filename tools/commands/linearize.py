"""`finhil linearize`: A, B, C, the modes and controllability at a trim."""

from __future__ import annotations

import argparse

from finhil.tools.commands._plant import add_design_point_args, cmd_linearize


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil linearize` to the parser."""
    p = sub.add_parser("linearize", help="A, B, C, modes and controllability at a trim")
    add_design_point_args(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_linearize)
