"""The `--rerun` option of `finhil run` and `finhil sim`: the modes (`SINKS`, where a recording
goes besides its file, and `RERUN_MODES`, those or `off`), `parse_rerun` (the words → mode and
URL) and `add_rerun_argument` (the argparse option with its help and its errors). The words a user
types are defined here once, for the parser and for `TelemetryTap`'s check of its `sink`.
"""

from __future__ import annotations

import argparse
from types import SimpleNamespace
from urllib.parse import urlsplit

from finhil.tools.telemetry.viewers import DEFAULT_CONNECT_URL

SINKS = ("save", "spawn", "connect", "serve")
RERUN_MODES = (*SINKS, "off")  # `--rerun`: a sink, or no recording at all


def parse_rerun(values: list[str]) -> SimpleNamespace:
    """`--rerun` words → (mode, url); ValueError with the reason."""
    if not values or values[0] not in RERUN_MODES:
        raise ValueError(f"--rerun must be one of {', '.join(RERUN_MODES)}")
    if len(values) > 2 or (len(values) == 2 and values[0] != "connect"):
        raise ValueError("only `--rerun connect` takes a URL")
    url = values[1] if len(values) == 2 else None
    if url is not None:
        check_viewer_url(url)
    return SimpleNamespace(mode=values[0], url=url)


VIEWER_SCHEMES = ("rerun", "rerun+http", "rerun+https")


def check_viewer_url(url: str) -> None:
    """A viewer's URL as rerun takes it (SCHEME://HOST[:PORT][/proxy]); ValueError else."""
    try:
        parts = urlsplit(url)
        port_ok = parts.port is None or 0 < parts.port < 65536
    except ValueError:
        port_ok = False
    if not port_ok or parts.scheme not in VIEWER_SCHEMES or not parts.hostname:
        raise ValueError(f"--rerun connect takes a viewer URL such as {DEFAULT_CONNECT_URL} "
                         f"(scheme {', '.join(VIEWER_SCHEMES)}), got {url!r}")


class _RerunAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None) -> None:
        try:
            setattr(namespace, self.dest, parse_rerun(list(values)))
        except ValueError as exc:
            parser.error(str(exc))


def add_rerun_argument(parser: argparse.ArgumentParser) -> None:
    """`--rerun save|spawn|connect [URL]|serve` (default save: DIR/telemetry.rrd)."""
    parser.add_argument("--rerun", nargs="+", metavar="MODE", action=_RerunAction,
                        default=SimpleNamespace(mode="save", url=None),
                        help="telemetry: save (default, DIR/telemetry.rrd), spawn (a local "
                             "viewer), connect [URL] (a running viewer, default "
                             f"{DEFAULT_CONNECT_URL}), serve (the web viewer on 127.0.0.1), "
                             "off (no recording); but for off the file is always written, and "
                             "a recording that cannot be written stops the run before it starts")
