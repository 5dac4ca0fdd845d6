"""Interoperability (issue 8 §7): MAVProxy, a ground station nobody here wrote, drives
`finhil sim`.

`finhil sim` runs as a subprocess in real time with its MAVLink endpoint `udpout` to MAVProxy's
`udpin` on a free loopback port; MAVProxy (installed by `scripts/provision.sh`: the package without
its GUI dependencies, then pyserial; without it the test skips, under CI=true it fails) is driven
through its standard input, its printed replies are matched, and it forwards the vehicle's traffic
(`--out`) to a passive pymavlink listener of ours, which sees what the vehicle reports. Checked: it
connects and sees a submarine heartbeat; it fetches the parameters with PARAM_REQUEST_LIST
(`param_ftp 0`); `param set` is applied and echoed; `arm throttle` is ACCEPTED and the heartbeat
shows the vehicle armed; `velocity 0 0 0.5` (SET_POSITION_TARGET_LOCAL_NED) and `message
MANUAL_CONTROL …` change the vehicle's commanded rates; its GET_HOME_POSITION and
REQUEST_DATA_STREAM are tolerated; the sim stops on SIGTERM with exit 0.

Under CI (CI=true) a MAVProxy that cannot be installed fails the test; elsewhere it skips.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mavlink_support import mavproxy_or_skip, shared_image, wait_bound
from pymavlink import mavutil

from finhil.firmware_sim.app import FirmwareApp
from finhil.firmware_sim.image import load as load_image
from finhil.firmware_sim.mavlink_link import MavlinkVehicle
from finhil.tools.session.session import free_udp_port

F32 = 1e-6  # relative: NAMED_VALUE_FLOAT carries float32


@pytest.fixture(scope="module")
def mavproxy() -> Path:
    return mavproxy_or_skip()


@pytest.fixture(scope="module")
def img_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return shared_image(tmp_path_factory)


class MavProxy:
    """MAVProxy as a subprocess: commands on stdin, replies read by a thread."""

    def __init__(self, script: Path, master: str, out: str, home: Path) -> None:
        env = dict(os.environ, HOME=str(home), PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, str(script), f"--master={master}", f"--out={out}", "--no-state",
             "--cmd=set param_ftp 0"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, env=env, cwd=home)
        self.lines: list[str] = []
        self._cursor = 0
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = 30.0) -> re.Match:
        """The first line from the cursor on matching `pattern`; moves the cursor past it."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            while self._cursor < len(self.lines):
                line = self.lines[self._cursor]
                self._cursor += 1
                if m := rx.search(line):
                    return m
            if self.proc.poll() is not None and self._cursor >= len(self.lines):
                break
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never printed /{pattern}/; its output:\n"
                             + "\n".join(self.lines[-60:]))

    def close(self) -> None:
        """Closing stdin ends it (its exit code is always 1); by PID if it does not."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
                self.proc.wait(15)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.terminate()
                try:
                    self.proc.wait(10)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(10)
        self._reader.join(5)


class Listener:
    """A passive pymavlink endpoint on MAVProxy's --out: what the vehicle reports."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}",
                                               dialect="ardupilotmega")
        self.msgs: list = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is not None and m.get_type() != "BAD_DATA" and m.get_srcSystem() == 1:
                self.msgs.append(m)

    def wait(self, cond, what: str, timeout_s: float = 30.0):
        """The first message (from the start) satisfying cond."""
        end = time.monotonic() + timeout_s
        seen = 0
        while time.monotonic() < end:
            for m in self.msgs[seen:]:
                if cond(m):
                    return m
            seen = len(self.msgs)
            time.sleep(0.05)
        raise AssertionError(f"the vehicle never reported {what}")

    def named(self, name: str, value: float, what: str):
        return self.wait(lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.name == name
                         and math.isclose(m.value, value, rel_tol=F32, abs_tol=1e-9), what)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.conn.close()


def test_mavproxy_drives_finhil_sim(mavproxy: Path, img_path: Path, tmp_path: Path) -> None:
    """Connect, submarine heartbeat, parameters, param set, arm, velocity and MANUAL_CONTROL
    change the commanded rates; the vehicle tolerates GET_HOME_POSITION and
    REQUEST_DATA_STREAM and stops cleanly."""
    img = load_image(img_path)
    probe = MavlinkVehicle(FirmwareApp(img), f"udpout:127.0.0.1:{free_udp_port()}",
                           rate_hz=img.rate_hz, controller=img.controller)
    expected_params = probe.params()
    probe.close()
    port, out_port = free_udp_port(), free_udp_port()
    home = tmp_path / "home"
    home.mkdir()
    out = tmp_path / "sim"
    listener = Listener(out_port)
    mp = MavProxy(mavproxy, f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{out_port}", home)
    sim = None
    try:
        wait_bound(port)  # MAVProxy listens before the vehicle starts
        sim = subprocess.Popen([sys.executable, "-m", "finhil.tools.cli", "sim", "--image",
                                str(img_path), "--mavlink", f"udpout:127.0.0.1:{port}",
                                "--out", str(out)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        mp.expect(r"Detected vehicle 1:1", 60)
        mp.expect(r"Mode MANUAL")  # the ArduSub mode table: it took the vehicle for a sub
        n = int(mp.expect(r"Received (\d+) parameters").group(1))
        assert n == len(expected_params)
        mp.send("status HEARTBEAT")
        hb = mp.expect(r"HEARTBEAT \{type : (\d+),")
        assert int(hb.group(1)) == 12  # MAV_TYPE_SUBMARINE
        mp.send("param show *")
        shown = {}
        for _ in expected_params:
            m = mp.expect(r"([A-Z_]+)\s+(-?[0-9.e+-]+)\s*$")
            shown[m.group(1)] = float(m.group(2))
        assert shown == pytest.approx(expected_params, rel=F32)
        mp.send("param set FS_OP_TMO_S 5")
        listener.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "FS_OP_TMO_S"
                      and m.param_value == 5.0, "the PARAM_SET echo")
        mp.send("set streamrate 2")  # REQUEST_DATA_STREAM
        mp.send("arm throttle")
        mp.expect(r"ARM_DISARM: ACCEPTED")
        mp.expect(r"ARMED")
        listener.wait(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & 128,
                      "an armed heartbeat")
        listener.named("zdot_cmd", 0.0, "zdot_cmd = 0 before the commands")
        mp.send("velocity 0 0 0.5")
        listener.named("zdot_cmd", 0.5, "zdot_cmd = 0.5 after `velocity 0 0 0.5`")
        mp.send("module load message")
        mp.expect(r"Loaded module message")
        # r = 300, z = 600: 3 °/s × (0.3 − 0.05)/0.95 and −3 m/s × (0.2 − 0.05)/0.95 (up)
        mp.send("message MANUAL_CONTROL 1 500 0 600 300 0")
        listener.named("psidot_cmd", math.radians(3.0 * 0.25 / 0.95), "psidot_cmd after "
                       "MANUAL_CONTROL")
        listener.named("zdot_cmd", -3.0 * 0.15 / 0.95, "zdot_cmd after MANUAL_CONTROL")
        time.sleep(2.5)  # MAVProxy asks GET_HOME_POSITION every 2 s: let one more come
        mp.close()
        assert sim.poll() is None, "the sim died"
        sim.send_signal(signal.SIGTERM)
        _out, s_err = sim.communicate(timeout=60)
        assert sim.returncode == 0, s_err
    finally:
        mp.close()
        if sim is not None and sim.poll() is None:
            sim.terminate()
            sim.wait(10)
        listener.close()
    counts = json.loads((out / "summary.json").read_text())["mavlink"]
    assert counts["rx_PARAM_REQUEST_LIST"] >= 1 and counts["rx_PARAM_SET"] >= 1
    assert counts["rx_SET_POSITION_TARGET_LOCAL_NED"] >= 1
    assert counts["rx_MANUAL_CONTROL"] >= 1
    assert counts["rx_REQUEST_DATA_STREAM"] >= 1
    assert counts["command_unsupported"] >= 1  # GET_HOME_POSITION, answered UNSUPPORTED
    assert counts.get("wrong_source", 0) == 0
    assert (out / "mavlink.tlog").stat().st_size > 0
