"""`finhil vcan up [CHANNEL]`: create and raise a virtual CAN interface where the kernel can."""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from finhil.tools.errors import UsageError


def _run(argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, check=False)


def vcan_up(channel: str) -> str:
    """Create `channel` (type vcan) if missing and set it up; a clear error where impossible."""
    if not re.fullmatch(r"[A-Za-z0-9_.-]{1,15}", channel):
        raise UsageError(f"{channel!r} is not a valid interface name")
    if Path(f"/sys/class/net/{channel}").exists():
        state = _run(["ip", "link", "set", "up", channel])
        if state.returncode != 0:
            raise UsageError(f"{channel} exists but cannot be set up: {state.stderr.strip()}")
        return f"{channel} exists; set up"
    if os.geteuid() != 0:
        raise UsageError(f"creating {channel} needs root (try: sudo finhil vcan up {channel})")
    if shutil.which("ip") is None:
        raise UsageError("the `ip` command (iproute2) is not installed")
    if shutil.which("modprobe"):
        _run(["modprobe", "vcan"])
    add = _run(["ip", "link", "add", "dev", channel, "type", "vcan"])
    if add.returncode != 0:
        raise UsageError(
            f"this kernel cannot create a vcan interface ({add.stderr.strip() or 'ip failed'}): "
            "it lacks the vcan module (CONFIG_CAN_VCAN). Use the in-process virtual bus "
            "(--can virtual:finhil) or run in a Linux VM with vcan (tests/vm/README.md).")
    up = _run(["ip", "link", "set", "up", channel])
    if up.returncode != 0:
        raise UsageError(f"{channel} created but cannot be set up: {up.stderr.strip()}")
    return f"{channel} created and up"


def cmd_vcan(args: argparse.Namespace) -> int:
    sys.stdout.write(vcan_up(args.channel) + "\n")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil vcan up` to the parser."""
    p = sub.add_parser("vcan", help="manage a virtual SocketCAN interface")
    vs = p.add_subparsers(dest="vcan_command", metavar="ACTION", parser_class=type(p))
    vs.required = True
    up = vs.add_parser("up", help="create and raise a vcan interface (needs root and vcan)")
    up.add_argument("channel", nargs="?", default="vcan0")
    up.set_defaults(func=cmd_vcan)
