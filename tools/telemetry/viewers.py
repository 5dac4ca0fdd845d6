"""The viewers a recording can go to besides its file: the rerun viewer binary, whether there is
a display, TCP ports (free, open, waited for), a native viewer (`spawn_viewer`), the web viewer
server on 127.0.0.1 (`start_web_server`). The tap's
sinks (`spawn`, `connect`, `serve`) and `finhil view` use them; none of it touches the recording,
so it imports neither rerun nor the bus.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote, urlsplit

from finhil.tools.processes import stop_process

DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"


def rerun_binary() -> str | None:
    """The rerun viewer binary itself (the `rerun` on PATH may be a Python wrapper whose child
    outlives it when the wrapper is stopped)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).with_name("rerun.exe" if sys.platform == "win32" else "rerun")
        if exe.is_file() and os.access(exe, os.X_OK):
            return str(exe)
    return shutil.which("rerun")


def has_display() -> bool:
    """Whether a native window can be opened (Linux: X11 or Wayland)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_open(host: str, port: int, timeout_s: float = 0.3) -> bool:
    """Whether something listens on host:port."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def wait_port(host: str, port: int, timeout_s: float, proc: subprocess.Popen | None = None,
              settle_s: float = 0.0) -> bool:
    """Wait until host:port listens (and `proc`, if given, is still alive `settle_s` later)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc is not None and proc.poll() is not None:
            return False
        if port_open(host, port):
            if settle_s:
                time.sleep(settle_s)
                return proc is None or proc.poll() is None
            return True
        time.sleep(0.05)
    return False


def url_host_port(url: str) -> tuple[str, int]:
    """(host, port) of a rerun gRPC URL such as rerun+http://127.0.0.1:9876/proxy."""
    parts = urlsplit(url)
    return parts.hostname or "127.0.0.1", parts.port or 9876


@dataclass
class WebServer:
    """`rerun --serve-web` on 127.0.0.1 (started by this module): gRPC in, the web viewer out."""

    proc: subprocess.Popen
    grpc_port: int
    web_port: int

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"

    @property
    def viewer_url(self) -> str:
        return f"http://127.0.0.1:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    def stop(self) -> None:
        stop_process(self.proc)


def start_web_server(rrd: Path | None = None, *, grpc_port: int | None = None,
                     web_port: int | None = None, timeout_s: float = 20.0,
                     quiet: bool = True) -> WebServer | None:
    """Start the web viewer server on 127.0.0.1 (serving `rrd`, if given: the viewer binary
    itself, so stopping it stops everything); None if it cannot start."""
    exe = rerun_binary()
    if exe is None:
        return None
    g, w = grpc_port or free_port(), web_port or free_port()
    argv = [exe, "--serve-web", "--bind", "127.0.0.1", "--port", str(g), "--web-viewer-port",
            str(w)]
    if rrd is not None:
        argv.append(str(rrd))
    env = dict(os.environ)
    env.setdefault("RERUN_ANALYTICS", "0")
    out = subprocess.DEVNULL if quiet else None
    proc = subprocess.Popen(argv, stdout=out, stderr=out, stdin=subprocess.DEVNULL, env=env)
    if not (wait_port("127.0.0.1", w, timeout_s, proc) and
            wait_port("127.0.0.1", g, timeout_s, proc)):
        stop_process(proc)
        return None
    return WebServer(proc, g, w)


def spawn_viewer(port: int = 9876, timeout_s: float = 10.0) -> tuple[str | None, str]:
    """Start a native viewer listening on `port` (like `rr.spawn`, with a handle, so a viewer
    that cannot open its window is noticed); (gRPC URL or None, why not)."""
    if not has_display():
        return None, "no display for a local viewer (DISPLAY and WAYLAND_DISPLAY unset)"
    exe = rerun_binary()
    if exe is None:
        return None, "no rerun viewer binary found"
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    if port_open("127.0.0.1", port):
        return url, ""  # a viewer is already there: use it
    proc = subprocess.Popen([exe, "--port", str(port), "--memory-limit", "75%"],
                            stdin=subprocess.DEVNULL, start_new_session=True)
    if not wait_port("127.0.0.1", port, timeout_s, proc, settle_s=1.0):
        stop_process(proc)
        return None, f"the viewer did not start (exit status {proc.returncode})"
    return url, ""
