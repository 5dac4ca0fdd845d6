"""`finhil console`, `finhil sim` and the run's MAVLink recording (issue 8 §4, §5, §7's tlog).

- `finhil sim` (a subprocess, real time, on a free UDP port) played by `finhil console
  --scenario` (another subprocess): the console's setpoints change the vehicle's commanded
  rates, SIGTERM stops the sim with exit 0 and closed recordings (summary.json, can.log,
  mavlink.tlog), and pymavlink's `mavlogdump.py` (a subprocess) reads the tlog.
- `finhil run` (lockstep) writes DIR/mavlink.tlog, and every command of its scenario went
  through MAVLink: the vehicle's own NAMED_VALUE_FLOAT psidot_cmd/zdot_cmd in the tlog equal the
  schedule at each period.
- The interactive console under tmux (when tmux is installed): keys arm, change the commanded
  rates, disarm and quit, against a MavlinkVehicle in this process.

Every process started here is stopped by its own PID (and the tmux server by its own socket).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from cli_support import run_main
from mavlink_support import counts_of, key_file, near_counts, shared_image, wait_bound
from provisioned import require_tool
from pymavlink import mavutil

from finhil.firmware_sim.app import State
from finhil.firmware_sim.image import Image
from finhil.firmware_sim.image import load as load_image
from finhil.firmware_sim.mavlink_link import MavlinkVehicle, load_key
from finhil.tools.processes import stop_process
from finhil.tools.session.scenario import load as load_scenario
from finhil.tools.session.session import free_udp_port

FINHIL = [sys.executable, "-m", "finhil.tools.cli"]
SHORT = """name = "console-short"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.5, -1.0, 0.3], [4.0, -1.0, 0.3]]
"""
RUN = """name = "run-ramps"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0.0, -0.5, 0.0], [3.0, -0.5, 0.0], [5.0, -1.2, 0.0], [8.0, -1.2, 0.15],
          [20.0, -1.2, 0.15]]
"""
F32 = 1e-6  # relative: NAMED_VALUE_FLOAT and setpoints travel as float32


@pytest.fixture(scope="module")
def img_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return shared_image(tmp_path_factory)


@contextlib.contextmanager
def started(argv: list[str], **kw) -> Iterator[subprocess.Popen]:
    """A subprocess that is ended (by its PID) however the test leaves."""
    proc = subprocess.Popen(argv, **kw)
    try:
        yield proc
    finally:
        stop_process(proc, 10.0)


def mavlogdump(tlog: Path, types: str) -> list[dict]:
    """pymavlink's mavlogdump.py on a tlog, JSON lines with the sources."""
    script = shutil.which("mavlogdump.py") or str(Path(sys.executable).parent / "mavlogdump.py")
    r = subprocess.run([sys.executable, script, "--format", "json", "--show-source",
                        "--types", types, str(tlog)], capture_output=True, text=True,
                       timeout=120, check=False)
    assert r.returncode == 0, r.stderr
    return [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]


def wait_named(port: int, name: str, value: float, timeout_s: float = 30.0) -> None:
    """Listen on the vehicle's udpout port until NAMED_VALUE_FLOAT `name` shows `value`."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
    try:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = conn.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=0.5)
            if m is not None and m.name == name and math.isclose(m.value, value, rel_tol=F32):
                return
        raise AssertionError(f"the vehicle never reported {name} = {value}")
    finally:
        conn.close()


# ---------------------------------------------------------------------- sim + console
def test_sim_played_by_the_console(img_path: Path, tmp_path: Path) -> None:
    """`finhil console --scenario --key` against a running `finhil sim --mavlink-key` (one key
    file for both, so the link is signed): it arms the vehicle and its setpoints become the
    vehicle's commanded rates; SIGTERM stops the sim (exit 0) with its recordings written; the
    tlog holds the vehicle's HEARTBEATs and the console's setpoints."""
    port = free_udp_port()
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT)
    out = tmp_path / "sim"
    key = key_file(tmp_path / "operator.key", bytes(range(100, 132)))
    console_argv = [*FINHIL, "console", "--scenario", str(scen), "--mavlink",
                    f"udpin:127.0.0.1:{port}", "--timeout", "90", "--key", str(key)]
    sim_argv = [*FINHIL, "sim", "--image", str(img_path), "--mavlink",
                f"udpout:127.0.0.1:{port}", "--out", str(out), "--mavlink-key", str(key)]
    with started(console_argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                 text=True) as console:
        wait_bound(port)  # the console listens before the vehicle starts
        with started(sim_argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                     text=True) as sim:
            c_out, c_err = console.communicate(timeout=120)
            assert console.returncode == 0, c_err
            assert "played console-short to vehicle time" in c_out
            played = float(c_out.split("vehicle time")[1].split()[0])
            assert played >= 4.0
            # the console has let the port go: listen there for the vehicle's own report
            wait_named(port, "psidot_cmd", math.radians(-1.0))
            sim.send_signal(signal.SIGTERM)
            s_out, s_err = sim.communicate(timeout=60)
            assert sim.returncode == 0, s_err
    assert "stopped after" in s_out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sim_s"] >= 4.0
    mv = summary["mavlink"]
    assert mv["rx_COMMAND_LONG"] >= 1 and mv["rx_SET_POSITION_TARGET_LOCAL_NED"] >= 2
    assert mv["rx_HEARTBEAT"] >= 3  # the console's, once a second of vehicle time
    assert mv["signature_rejected"] == 0 and mv["bad_signature"] == 0  # all signed, rightly
    assert (out / "can.log").stat().st_size > 0
    hbs = mavlogdump(out / "mavlink.tlog", "HEARTBEAT")
    vehicle = [h for h in hbs if h["meta"]["srcSystem"] == 1]
    assert len(vehicle) >= 4 and all(h["data"]["type"] == 12 for h in vehicle)
    assert any(h["data"]["base_mode"] & 128 for h in vehicle)  # armed by the console
    sps = [m["data"] for m in mavlogdump(out / "mavlink.tlog", "SET_POSITION_TARGET_LOCAL_NED")
           if m["meta"]["srcSystem"] == 255]
    assert sps[-1]["yaw_rate"] == pytest.approx(math.radians(-1.0), rel=F32)
    assert sps[-1]["vz"] == pytest.approx(0.3, rel=F32)
    arms = [m["data"] for m in mavlogdump(out / "mavlink.tlog", "COMMAND_LONG")
            if m["meta"]["srcSystem"] == 255]
    assert any(a["command"] == 400 and a["param1"] == 1.0 for a in arms)
    # every packet both ways carries a good signature for the shared key
    log = mavutil.mavlink_connection(str(out / "mavlink.tlog"), dialect="ardupilotmega")
    log.setup_signing(load_key(key))
    kinds = [(m.get_type(), m._signed) for m in iter(log.recv_match, None)]
    log.close()
    assert len(kinds) > 100 and {s for _t, s in kinds} == {True}
    # the sim's telemetry tap listened to the (signed) link: with no scenario, its commanded
    # series are the vehicle's reports, its setpoint rows the console's
    from recording_support import read_recording

    rec = read_recording(out / "telemetry.rrd")
    psidot = rec["/heading/psidot_deg_s#Scalars:scalars"]["values"]
    assert len(psidot[-1]) == 3  # commanded, measured, error
    assert psidot[-1][0] == pytest.approx(-1.0, rel=F32)
    assert rec["/depth/zdot_m_s#Scalars:scalars"]["values"][-1][0] == pytest.approx(0.3, rel=F32)
    sp = rec["/link/setpoint#Scalars:scalars"]["values"]
    assert sp[-1] == pytest.approx([-1.0, 0.3], rel=F32)


# ------------------------------------------------------------------------- finhil run
def test_run_commands_go_through_mavlink(img_path: Path, tmp_path: Path) -> None:
    """`finhil run` writes DIR/mavlink.tlog; the console's player sent a setpoint at every
    change of the (sampled) schedule, and the vehicle's commanded values (NAMED_VALUE_FLOAT,
    periodic and at each change) equal the schedule at their periods: the run's commands
    arrived over MAVLink, not around it."""

    scen_path = tmp_path / "run.toml"
    scen_path.write_text(RUN)
    out = tmp_path / "run"
    assert run_main(["run", "--image", str(img_path), "--scenario", str(scen_path), "--out",
                 str(out), "--json"])[0] == 0
    tlog = out / "mavlink.tlog"
    assert (out / "summary.json").is_file() and tlog.is_file()
    scen = load_scenario(str(scen_path))
    n = round(scen.duration_s * 10)
    sampled = [scen.commands(k * 0.1) for k in range(n)]
    changes = 1 + sum(1 for a, b in itertools.pairwise(sampled) if a != b)
    sps = [m["data"] for m in mavlogdump(tlog, "SET_POSITION_TARGET_LOCAL_NED")
           if m["meta"]["srcSystem"] == 255]
    assert len(sps) >= changes > 40
    named: dict[tuple[int, str], float] = {}
    for m in mavlogdump(tlog, "NAMED_VALUE_FLOAT"):
        if m["meta"]["srcSystem"] == 1:
            named[(m["data"]["time_boot_ms"], m["data"]["name"])] = m["data"]["value"]
    from finhil.tools.session.session import LOCKSTEP_TELEMETRY_EVERY_S

    every = round(LOCKSTEP_TELEMETRY_EVERY_S / load_image(img_path).period_s)

    # the commanded values: every `every` periods (the decimation the run asked for) and at
    # every change of the command, stamped with the step it acts on (what the telemetry tap
    # reads as "commanded"), each equal to the schedule
    want = {k for k in range(n) if k % every == 0 or (k and sampled[k] != sampled[k - 1])}
    got = {t // 100 for t, name in named if name == "psidot_cmd"}
    assert got == want
    for k in sorted(want - {0}):
        rate, depth = sampled[k]
        assert named[(100 * k, "psidot_cmd")] == pytest.approx(rate, rel=F32, abs=1e-9), k
        assert named[(100 * k, "zdot_cmd")] == pytest.approx(depth, rel=F32, abs=1e-9), k
    assert len(want) > n // every + 40  # the ramps' changes are in it


# ----------------------------------------------------------------------- interactive
def test_interactive_console_exists() -> None:
    """The interactive mode's entry point is there (the tmux test drives it)."""
    from finhil.tools.console.station import interactive

    assert callable(interactive)
    assert "arm" in (interactive.__doc__ or "")


class VehicleLoop:
    """The command computer's MavlinkVehicle and the fin controller behind it on CAN
    (`mavlink_support.Vehicle`) stepped at 20 Hz of wall time by a thread, with fresh sensor
    frames (all zero apart from depth and speed) each period."""

    def __init__(self, img: Image, port: int) -> None:
        from mavlink_support import Vehicle

        self.vehicle = Vehicle(img)
        self.app = self.vehicle.app
        self.link = MavlinkVehicle(self.vehicle.cc, f"udpout:127.0.0.1:{port}",
                                   rate_hz=img.rate_hz, controller=img.controller)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        tick = 0
        sens = {"Depth": 10_000, "DepthRate": 0, "PsiDot": 0, "Phi": 0, "Theta": 0, "Psi": 0,
                "P": 0, "Q": 0, "R": 0, "U": 30_000}
        while not self.stop.is_set():
            tick += 1
            self.vehicle.step(tick, sens)
            time.sleep(0.05)

    def __enter__(self) -> VehicleLoop:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(5)
        self.vehicle.close()


def _until(cond, what: str, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def test_interactive_console_under_tmux(img_path: Path) -> None:
    """`finhil console` without a scenario in a tmux terminal: `a` arms, three → and two ↑
    command +0.3 °/s and −0.2 m/s (↑ is up), the status line shows them, `d` disarms, `q`
    quits."""
    require_tool("tmux")
    img = load_image(img_path)
    port = free_udp_port()
    sock = f"finhil-test-{os.getpid()}-{port}"
    tmux = ["tmux", "-L", sock]

    def screen() -> str:
        r = subprocess.run([*tmux, "capture-pane", "-p", "-t", "console"], capture_output=True,
                           text=True, check=False)
        return r.stdout

    def keys(*k: str) -> None:
        subprocess.run([*tmux, "send-keys", "-t", "console", *k], check=True)

    cmd = shlex.join([*FINHIL, "console", "--mavlink", f"udpin:127.0.0.1:{port}"])
    subprocess.run([*tmux, "new-session", "-d", "-s", "console", "-x", "120", "-y", "30",
                    f"cd {shlex.quote(str(Path.cwd()))} && {cmd}"], check=True)
    try:
        _until(lambda: "commanded psidot" in screen(), "the console's screen")
        wait_bound(port)
        with VehicleLoop(img, port) as v:
            _until(lambda: "vehicle time 0.0 s" not in screen(), "the vehicle's time on screen")
            keys("a")
            _until(lambda: v.app.state == State.ACTIVE, "arming")
            for k in ("Right", "Right", "Right", "Up", "Up"):
                keys(k)
                time.sleep(0.1)
            want = counts_of(img, math.radians(0.3), -0.2)
            _until(lambda: near_counts(v.app.op.command, want), "the commanded rates")
            _until(lambda: "psidot +0.30 deg/s  zdot -0.20 m/s" in screen(), "the status line")
            keys("d")
            _until(lambda: v.app.state == State.STANDBY, "disarming")
            keys("q")
            _until(lambda: subprocess.run([*tmux, "has-session", "-t", "console"],
                                          capture_output=True, check=False).returncode != 0,
                   "the console to quit")
    finally:
        subprocess.run([*tmux, "kill-server"], capture_output=True, check=False)
