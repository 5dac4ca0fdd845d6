"""Argument types with the limits a user can read: a number outside them is a one-line
argparse error (exit status 2) before any work starts."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from finhil.tools.errors import UsageError


def bounded(lo: float, hi: float, unit: str, *, lo_open: bool = True) -> Callable[[str], float]:
    """A float type for argparse within (lo, hi] (or [lo, hi] with lo_open=False)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        below = value <= lo if lo_open else value < lo
        if not math.isfinite(value) or below or value > hi:
            left = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(
                f"must lie in {left}{lo:g}, {hi:g}] {unit}, got {text!r}")
        return value
    return parse


def whole(lo: int, hi: int, unit: str) -> Callable[[str], int]:
    """An int type for argparse within [lo, hi]."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must lie in {lo}…{hi}{' ' * bool(unit)}{unit}, "
                                             f"got {text!r}")
        return value
    return parse


def empty_argument(argv: list[str]) -> str | None:
    """What is wrong with the first empty (or blank) argument of a command line, named by the
    option it was given to — `--out ""` would write into the current folder, `--vehicle ""`
    take the default vehicle — or None when there is none."""
    for i, arg in enumerate(argv):
        option, eq, value = arg.partition("=")
        if arg.startswith("--") and eq and not value.strip():
            return f"argument {option}: empty"
        if not arg.strip():
            given_to = next((a for a in reversed(argv[:i]) if a.startswith("--")), None)
            return f"argument {given_to}: empty" if given_to else "an empty argument"
    return None


def image_rate(args: argparse.Namespace, default_hz: int) -> int:
    """The control rate of an image built here; `--image` (a built image: its rate and design
    are in it) with `--rate-hz` or `--design` is refused, not silently ignored."""
    if args.image is not None:
        clash = [o for o, v in (("--design", args.design), ("--rate-hz", args.rate_hz))
                 if v is not None]
        if clash:
            raise UsageError(f"--image is a built image (its rate and design are in it): "
                             f"{' and '.join(clash)} cannot go with it")
    return default_hz if args.rate_hz is None else args.rate_hz


SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")


def scheduler_address(text: str) -> str:
    """A Dask scheduler address for argparse: SCHEME://HOST:PORT (tcp, tls, ws, wss, ucx) or
    inproc://NAME."""
    scheme, sep, rest = text.partition("://")
    host, colon, port = rest.rpartition(":")
    ok = sep and scheme in SCHEDULER_SCHEMES and rest and "/" not in rest and (
        scheme == "inproc" or (colon and host and port.isdigit() and 0 < int(port) < 65536))
    if not ok:
        raise argparse.ArgumentTypeError(
            f"must be SCHEME://HOST:PORT with a scheme of {', '.join(SCHEDULER_SCHEMES[:-1])} "
            f"(e.g. tcp://127.0.0.1:8786), got {text!r}")
    return text


def window_size(text: str) -> str:
    """A window size for argparse: WxH in pixels, each 16…16384."""
    w, x, h = text.partition("x")
    if not (x and w.isdigit() and h.isdigit() and 16 <= int(w) <= 16384
            and 16 <= int(h) <= 16384):
        raise argparse.ArgumentTypeError(f"must be WIDTHxHEIGHT in pixels (16…16384 each, e.g. "
                                         f"1400x900), got {text!r}")
    return text


def check_bus(spec: str) -> None:
    """Open and close the bus once: a spec, driver or device that cannot be had is a one-line
    refusal before anything is written."""
    # deferred: python-can's transports, only for a command that opens a bus
    from finhil.bus.transport import BusError, open_bus

    try:
        open_bus(spec).shutdown()
    except BusError as exc:
        raise UsageError(str(exc)) from None
