"""The `finhil` command: one entry point, one subcommand per job (cantools-style)."""

from __future__ import annotations

import argparse
import sys

from bus.codec import CodecError
from bus.transport import BusError
from firmware_sim.image import ImageError
from plant.trim import TrimError
from plant.vehicle import VehicleError
from tools import (
    calibrate,
    compare,
    design_command,
    firmware_command,
    plant_commands,
    run,
    vcan_command,
)
from tools.errors import UsageError
from tools.lqg_ltr import DesignError


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad argument in one line and exits with status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The full finhil argument parser."""
    parser = _Parser(prog="finhil", description="submarine fin-control HIL emulator")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    plant_commands.register(sub)
    calibrate.register(sub)
    design_command.register(sub)
    firmware_command.register(sub)
    vcan_command.register(sub)
    run.register(sub)
    compare.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one finhil command; user errors become a one-line message and exit status 2."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UsageError, VehicleError, TrimError, DesignError, ImageError, BusError,
            CodecError) as exc:
        sys.stderr.write(f"finhil {args.command}: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # the reader went away (e.g. `| head`): stop quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
