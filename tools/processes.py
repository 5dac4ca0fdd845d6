"""Child processes the bench starts (a viewer, the telemetry worker, a firmware process): stopped
the same way everywhere, and only the ones it started."""

from __future__ import annotations

import subprocess


def stop_process(proc: subprocess.Popen | None, timeout_s: float = 5.0) -> None:
    """Stop a process this program started: terminate, then kill if it does not end."""
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout_s)
