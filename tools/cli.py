"""The `finhil` command: one entry point, one subcommand per job (cantools-style), each found as
a module of `finhil.tools.commands`.

Only the module of the requested subcommand is imported (the design bench pulls in matplotlib
and python-control; a node or `finhil run` inside an emulated VM should not pay for them).
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading

from finhil.tools import commands
from finhil.tools.commands._args import empty_argument
from finhil.tools.errors import UsageError


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad argument in one line and exits with status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The finhil argument parser: every command of `finhil.tools.commands`, or only the `only`
    command's module when that names one (the others are not imported)."""
    parser = _Parser(prog="finhil", description="submarine fin-control HIL emulator")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    available = commands.names()
    for name in [only] if only in available else available:
        importlib.import_module(f"{commands.__name__}.{name}").register(sub)
    return parser


def _user_errors() -> tuple[type[Exception], ...]:
    """The exceptions that are answers to a user's request, not bugs."""
    # deferred: only when a command raised; these pull in cantools, python-can and scipy
    from finhil.bus.codec import CodecError
    from finhil.bus.transport import BusError
    from finhil.firmware_sim.image import ImageError
    from finhil.plant.trim import TrimError
    from finhil.plant.vehicle import VehicleError

    errors: list[type[Exception]] = [UsageError, VehicleError, TrimError, ImageError, BusError,
                                     CodecError]
    if "finhil.tools.design.lqg_ltr" in sys.modules:
        errors.append(sys.modules["finhil.tools.design.lqg_ltr"].DesignError)
    if "finhil.tools.session.scenario" in sys.modules:
        errors.append(sys.modules["finhil.tools.session.scenario"].ScenarioError)
    return tuple(errors)


def main(argv: list[str] | None = None) -> int:
    """Run one finhil command; user errors become a one-line message and exit status 2."""
    argv = sys.argv[1:] if argv is None else argv
    first = next((a for a in argv if not a.startswith("-")), None)
    empty = empty_argument(argv)
    if empty:  # before the parser: an empty value is never a default
        sys.stderr.write(f"finhil{f' {first}' if first and first.strip() else ''}: error: "
                         f"{empty}\n")
        return 2
    args = build_parser(first).parse_args(argv)
    got: list[int] = []

    def terminated(signum: int, _frame) -> None:
        got.append(signum)
        raise KeyboardInterrupt  # SIGTERM ends a command the way Ctrl-C does: files closed

    previous = signal.getsignal(signal.SIGTERM)
    in_main = threading.current_thread() is threading.main_thread()
    if in_main:
        signal.signal(signal.SIGTERM, terminated)
    try:
        return int(args.func(args) or 0)
    except _user_errors() as exc:
        sys.stderr.write(f"finhil {args.command}: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        name = "SIGTERM" if got else "interrupt"
        sys.stderr.write(f"finhil {args.command}: stopped by {name}; what it wrote is closed\n")
        return 128 + (got[0] if got else signal.SIGINT)
    except BrokenPipeError:  # the reader went away (e.g. `| head`): stop quietly

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
