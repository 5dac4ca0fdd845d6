"""Recordings that survive any stop (issue 28, item 6), with each operator (mavlink, direct):

- SIGTERM, once or twice 50 ms apart, to the run's process group (the command and its
  telemetry worker) or to the command alone: the loop ends after its period, everything closes
  as after the last one, exit status 143 with one line and no traceback; the recording closes
  (rerun verifies it) and holds every period can.log holds;
- SIGKILL of the process group at an arbitrary moment: the recording holds every period the
  run had written to can.log three batches earlier. The bound is the mechanism's, not the
  machine's: the worker says when a batch is written and flushed, the tap hands a batch over
  only once all but the last one are (`TelemetryTap._put`), and can.log is written (flushed)
  before its batch is handed over; so once can.log has grown by more than two of its batches
  past a moment, everything can.log held at that moment is in the recording, however loaded
  the machine. A batch is at most `batch_frames` lines plus one period's (< 64).
"""

from __future__ import annotations

import inspect
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from builds import shared_image
from recording_support import read_recording

from finhil.bus.codec import layouts, unpack
from finhil.bus.transport import CandumpLog

LONG = """name = "stops-long"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0.0, -1.0, 0.0], [4.0, -1.0, 0.0], [6.0, -1.2, 0.1], [20000.0, -1.2, 0.1]]
"""
PSIDOT = "/heading/psidot_deg_s#Scalars:scalars"
PER_PERIOD = (PSIDOT, "/depth/zdot_m_s#Scalars:scalars", "/heading/r_deg_s#Scalars:scalars",
              "/depth/theta_deg#Scalars:scalars")
PERIOD_LINES = 64  # more than one period's frames (about 15)
BATCH_LINES = inspect.signature(CandumpLog).parameters["batch_frames"].default + PERIOD_LINES


@pytest.fixture(scope="module")
def image(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return shared_image(tmp_path_factory)


@pytest.fixture(scope="module")
def long_scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("stops") / "long.toml"
    p.write_text(LONG)
    return p


def whole_lines(log: Path) -> list[bytes]:
    """The whole lines can.log holds now (the last may be half written)."""
    return log.read_bytes().split(b"\n")[:-1] if log.exists() else []


def sync_ticks(lines: list[bytes]) -> list[int]:
    """The SYNC ticks of can.log lines (decoded by the DBC's SYNC layout)."""
    lay = layouts()["SYNC"]
    prefix = f"{lay.frame_id:03X}#".encode()
    out = []
    for ln in lines:
        parts = ln.split()
        if len(parts) >= 3 and parts[2].startswith(prefix):
            data = bytes.fromhex(parts[2][len(prefix):].decode())
            out.append(unpack(lay, data)["Tick"])
    return out


def start(image: Path, scenario: Path, out: Path, operator: str) -> subprocess.Popen:
    """`finhil run` in a process group of its own, once its loop is well under way."""
    proc = subprocess.Popen([sys.executable, "-m", "finhil.tools.cli", "run", "--image",
                             str(image), "--scenario", str(scenario), "--operator", operator,
                             "--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    wait_for(proc, lambda: len(whole_lines(out / "can.log")) > 3 * BATCH_LINES)
    return proc


def wait_for(proc: subprocess.Popen, condition, limit_s: float = 180.0) -> None:
    """Wait on a condition of the run's files (bounded only to notice a run that died)."""
    end = time.monotonic() + limit_s
    while not condition():
        assert proc.poll() is None, f"the run ended first: {proc.stderr.read()}"
        assert time.monotonic() < end, "the run made no progress"
        time.sleep(0.005)


def rerun_verifies(rrd: Path) -> None:
    """rerun's own check of the file (no footer: the worker writes none, see its Backend)."""
    rerun = Path(sys.executable).with_name("rerun")
    check = subprocess.run([str(rerun), "rrd", "verify", "--check-footers", "false", str(rrd)],
                           capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stderr


@pytest.mark.parametrize(("times", "to"), [(1, "group"), (2, "group"), (2, "process")],
                         ids=["once", "twice", "twice-to-the-command"])
@pytest.mark.parametrize("operator", ["mavlink", "direct"])
def test_sigterm_closes_the_run_and_its_whole_recording(operator: str, times: int, to: str,
                                                        image: Path, long_scenario: Path,
                                                        tmp_path: Path) -> None:
    out = tmp_path / "term"
    proc = start(image, long_scenario, out, operator)
    term = os.killpg if to == "group" else os.kill
    try:
        term(proc.pid, signal.SIGTERM)
        if times == 2:
            time.sleep(0.05)  # the second one while the run closes
            term(proc.pid, signal.SIGTERM)
        _o, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 143, err
    assert err.strip().splitlines() == ["finhil run: stopped by SIGTERM; what it wrote is closed"]
    syncs = sync_ticks(whole_lines(out / "can.log"))
    assert syncs == list(range(len(syncs))) and len(syncs) > 3 * BATCH_LINES // PERIOD_LINES
    rec = read_recording(out / "telemetry.rrd")
    for key in PER_PERIOD:  # every period can.log saw; the last one's answer may not have come
        ticks = rec[key]["tick"]
        assert ticks == list(range(len(ticks))) and len(syncs) - 1 <= len(ticks) <= len(syncs)
    rerun_verifies(out / "telemetry.rrd")
    assert not (out / "summary.json").exists()  # no claim about a run that did not finish


@pytest.mark.parametrize("operator", ["mavlink", "direct"])
def test_kill_9_keeps_everything_can_log_held_three_batches_earlier(operator: str, image: Path,
                                                                    long_scenario: Path,
                                                                    tmp_path: Path) -> None:
    out = tmp_path / "killed"
    log = out / "can.log"
    proc = start(image, long_scenario, out, operator)
    try:
        then = whole_lines(log)  # a moment of the run, as its own log shows it
        reached = sync_ticks(then)[-1]
        wait_for(proc, lambda: len(whole_lines(log)) > len(then) + 2 * BATCH_LINES)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    rec = read_recording(out / "telemetry.rrd")  # raises on a file rerun cannot read
    for key in PER_PERIOD:  # every period up to that moment (its last one's answer came later)
        ticks = rec[key]["tick"]
        assert ticks[:reached] == list(range(reached)), key
    rerun_verifies(out / "telemetry.rrd")
