"""`finhil view DIR`: open a run's recording (DIR/telemetry.rrd, or an .rrd file) in rerun.

    finhil view DIR                 the native viewer (needs a display)
    finhil view DIR --web           the web viewer on 127.0.0.1 (prints the address; Ctrl-C stops)
    finhil view DIR --screenshot OUT.png
                                    a headless screenshot by the native viewer (software
                                    Vulkan, e.g. Debian's mesa-vulkan-drivers; the recording
                                    may still be loading when it is taken)

The recording carries its layout (the blueprint of `tools.telemetry_blueprint`). Only the viewer
process this command starts is stopped when it ends.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from finhil.tools.commands._args import whole, window_size
from finhil.tools.errors import UsageError
from finhil.tools.telemetry.viewers import has_display, rerun_binary, start_web_server


def recording_path(target: str) -> Path:
    """The .rrd of a run folder (or the file itself); a clear error when there is none."""
    # deferred: the tap's module imports the telemetry stack, only for a default file name here
    from finhil.tools.telemetry.tap import DEFAULT_FILE

    p = Path(target)
    rrd = p / DEFAULT_FILE if p.is_dir() else p
    if not rrd.is_file():
        if p.is_dir():
            raise UsageError(f"{p} has no {DEFAULT_FILE} (write one with `finhil run --out {p}`)")
        raise UsageError(f"{target} is neither a run folder nor an .rrd file")
    return rrd


def _viewer() -> str:
    exe = rerun_binary()
    if exe is None:
        raise UsageError("the rerun viewer is not installed (pip install rerun-sdk)")
    return exe


def cmd_view(args: argparse.Namespace) -> int:
    rrd = recording_path(args.target)
    env = dict(os.environ)
    env.setdefault("RERUN_ANALYTICS", "0")
    if args.screenshot:
        out = Path(args.screenshot)
        argv = [_viewer(), str(rrd), "--headless", "--screenshot-to", str(out),
                "--window-size", args.window_size]
        res = subprocess.run(argv, env=env, capture_output=True, text=True, check=False)
        if res.returncode != 0 or not out.is_file():
            last = (res.stderr.strip().splitlines() or ["no output"])[-1]
            raise UsageError(f"the headless viewer could not take the screenshot ({last}); it "
                             "needs a software Vulkan driver (apt-get install mesa-vulkan-drivers)"
                             " — or use scripts/screenshot_viewer.py (headless Chromium)")
        sys.stdout.write(f"wrote {out}\n")
        return 0
    if args.web:
        server = start_web_server(rrd, grpc_port=args.port, web_port=args.web_port)
        if server is None:
            raise UsageError("the rerun web viewer server did not start (ports taken?)")
        sys.stdout.write(f"web viewer: {server.viewer_url}\n(Ctrl-C to stop)\n")
        sys.stdout.flush()
        try:
            server.proc.wait()
        except KeyboardInterrupt:
            pass
        finally:
            server.stop()
        return 0

    if not has_display():
        raise UsageError("no display for the native viewer (DISPLAY and WAYLAND_DISPLAY unset): "
                         f"use `finhil view {args.target} --web` and open the address it prints")
    proc = subprocess.Popen([_viewer(), str(rrd)], env=env)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        proc.terminate()
        proc.wait(10)
        return 130


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil view` to the parser."""
    p = sub.add_parser("view", help="open a run's telemetry recording in rerun")
    p.add_argument("target", metavar="DIR", help="a run folder (DIR/telemetry.rrd) or an .rrd")
    p.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1")
    p.add_argument("--port", type=whole(1, 65535, ""), default=None,
                   help="--web: gRPC port (default: free)")
    p.add_argument("--web-port", type=whole(1, 65535, ""), default=None,
                   help="--web: web viewer port (default: free)")
    p.add_argument("--screenshot", metavar="OUT.png", default=None,
                   help="a headless screenshot by the native viewer instead")
    p.add_argument("--window-size", type=window_size, default="1400x900",
                   help="--screenshot size (WxH)")
    p.set_defaults(func=cmd_view)
