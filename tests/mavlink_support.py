"""Helpers for the operator-link tests (issue 8): the shared firmware image, a vehicle/ground
station rig on loopback UDP, and where MAVProxy is (``scripts/provision.sh`` installs it).

Not a conftest: the MAVLink test modules import what they use.

The image is built once per session under pytest's base temp folder, in the same folder and with
the same done-marker as ``hil_fixtures.shared_image`` (so a session that runs both the HIL and
the MAVLink tests builds it once).
"""

from __future__ import annotations

import contextlib
import copy
import importlib
import importlib.util
import itertools
import os
import shutil
import sys
import sysconfig
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
# the HIL tests' image: one build per session, one cache folder (re-exported for the callers)
from hil_fixtures import shared_image  # noqa: F401
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.bus.codec import Decoder, Encoder, Frame, database
from finhil.bus.inprocess import LockstepBus
from finhil.firmware_sim.app import FirmwareApp, Params
from finhil.firmware_sim.command_computer import CommandComputer
from finhil.firmware_sim.image import Image
from finhil.firmware_sim.mavlink_link import MavlinkVehicle
from finhil.firmware_sim.node import FirmwareNode
from finhil.tools.session.session import free_udp_port

GCS_SYSID, GCS_COMPID = 255, mav.MAV_COMP_ID_MISSIONPLANNER
SENSOR_MESSAGES = {"SENS_DEPTH": ("Depth", "DepthRate", "PsiDot"),
                   "SENS_ATTITUDE": ("Phi", "Theta", "Psi"), "SENS_RATES": ("P", "Q", "R"),
                   "SENS_SPEED": ("U",)}
# physical LSBs of the sensor signals, read from bus/finhil.dbc, for raw frames built by hand
LSB = {s: database().get_message_by_name(m).get_signal_by_name(s).scale
       for m, names in SENSOR_MESSAGES.items() for s in names}
SETPOINT_MASK = 0x007 | 0x008 | 0x010 | 0x1C0 | 0x400  # only vz and yaw_rate used
SENTINEL = "rig-sentinel"


def udp_bound(port: int) -> bool:
    """Whether some socket on this machine is bound to UDP `port` (Linux's /proc/net/udp):
    how a test knows another process's `udpin` endpoint is listening, without binding."""
    try:
        table = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return True  # cannot tell: let the caller go on
    return any(int(line.split()[1].split(":")[1], 16) == port for line in table)


def wait_bound(port: int, timeout_s: float = 60.0) -> None:
    """Until a process has bound UDP `port` (the limit only catches one that never does)."""
    end = time.monotonic() + timeout_s
    while not udp_bound(port):
        if time.monotonic() > end:
            raise AssertionError(f"nothing bound UDP port {port} within {timeout_s} s")
        time.sleep(0.05)


def key_file(path: Path, key: bytes) -> Path:
    """A signing key file as `sim` and `console` read it: 64 hexadecimal characters."""
    path.write_text(key.hex() + "\n")
    return path


def encoder(src_system: int = GCS_SYSID, src_component: int = GCS_COMPID,
            key: bytes | None = None, link_id: int = 0,
            timestamp: int | None = None) -> mav.MAVLink:
    """A bare MAVLink 2 encoder (no socket) for packets built byte by byte: other senders,
    forged signatures, replays. Signed packets carry the signing timestamp from now, or from
    `timestamp` (10 µs units since 2015) for bytes that must not depend on the clock."""
    m = mav.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    m.WIRE_PROTOCOL_VERSION = "2.0"
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = link_id
        m.signing.timestamp = (int((time.time() - 1420070400) * 100 * 1000) if timestamp is None
                               else timestamp)
    return m


_CHANNELS = itertools.count()


class Vehicle:
    """The vehicle's two computers on one in-process CAN channel, stepped by the caller as the
    time master steps them: the command computer (`cc`) and the fin controller (`app` in a
    FirmwareNode). A period: the sensor frames, the command computer's OP_PARAM/OP_CMD, SYNC,
    the fin controller's step and answers; then the command computer takes the answers and sends
    that period's MAVLink telemetry."""

    def __init__(self, img: Image | None, params: Params | None = None) -> None:
        rate = img.rate_hz if img is not None else 10
        chan = f"mavlink-rig-{next(_CHANNELS)}-{id(self):x}"
        self.master, fw_bus = LockstepBus(chan), LockstepBus(chan)
        params = params or Params()
        self.app = FirmwareApp(img, params)
        self.node = FirmwareNode(self.app, fw_bus, rate)
        self.cc = CommandComputer(img, rate_hz=rate, params=copy.copy(params))
        self.enc = Encoder()
        self.dec = Decoder(accept={"FIN_CMD", "FW_STATUS", "HB_FIRMWARE"})
        self._answers: list[Frame] = []
        self._sent: list = []

    def step(self, tick: int, sensors: dict[str, int] | None) -> dict | None:
        """One period; the FIN_CMD raw values it answered (None: none)."""
        frames = [] if sensors is None else [
            self.enc.encode(name, {"V": 0, "W": 0} | {s: sensors[s] for s in sigs}, raw=True)
            for name, sigs in SENSOR_MESSAGES.items()]
        frames += self.cc.period(tick, self._answers, self._sent)
        for f in frames:
            self.master.send(f)
        self.master.send(self.enc.encode("SYNC", {"Tick": tick}))
        self.node.service()
        answers = []
        while (m := self.master.recv(0.0)) is not None:
            fr = self.dec.decode(m)
            if fr is not None:
                answers.append(fr)
        self._answers, self._sent = answers, frames
        self.cc.answered(tick, answers, frames)
        fin = [fr.raw for fr in answers if fr.name == "FIN_CMD"]
        return {k: v for k, v in fin[-1].items() if k != "CRC"} if fin else None

    def close(self) -> None:
        self.cc.close()
        self.master.shutdown()
        self.node.bus.shutdown()


class Rig:
    """A MavlinkVehicle on a command computer, the fin controller behind it on CAN
    (`Vehicle`), on ``udpout:127.0.0.1:PORT`` and a pymavlink ground station (sysid 255) on
    ``udpin:127.0.0.1:PORT``; the test is the clock.

    `step` runs control periods in the session's order (the command computer's poll and OP_CMD,
    the sensor frames, SYNC, the fin controller's step, the telemetry); the sensor frames carry
    `sensors` (raw counts) unless `fresh` is False. Packets from the ground station reach the
    command computer only when it polls: `expect` polls until a counter of the link moved, which
    proves the packet was handled; the fin controller sees the result at the next step.
    """

    def __init__(self, img: Image | None, *, key: bytes | None = None,
                 gcs_key: bytes | None = None, tlog: Path | None = None,
                 params: Params | None = None, monitor=None) -> None:
        self.port = free_udp_port()
        self.gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}",
                                              source_system=GCS_SYSID,
                                              source_component=GCS_COMPID,
                                              dialect="ardupilotmega")
        self.gcs.mav.WIRE_PROTOCOL_VERSION = "2.0"
        if gcs_key is not None:
            self.gcs.setup_signing(gcs_key, sign_outgoing=True)
        self.vehicle = Vehicle(img, params)
        self.app, self.cc = self.vehicle.app, self.vehicle.cc
        self.link = MavlinkVehicle(self.cc, f"udpout:127.0.0.1:{self.port}", key=key,
                                   tlog=tlog, monitor=monitor,
                                   rate_hz=img.rate_hz if img is not None else 10,
                                   controller=img.controller if img is not None else "none")
        hb = self.gcs.wait_heartbeat(timeout=5)  # the boot announcement: the GCS learns where
        assert hb is not None, "no boot heartbeat from the vehicle"
        self.tick = 0
        self.fresh = True
        self.sensors: dict[str, int] = {"Depth": 10_000, "DepthRate": 0, "PsiDot": 0,
                                        "Phi": 0, "Theta": 0, "Psi": 0, "P": 0, "Q": 0,
                                        "R": 0, "U": round(15.4 / LSB["U"])}
        self.fin_cmds: list[tuple[int, dict | None]] = []
        self.inbox: list = []  # every message the GCS has read (collect)
        self._pending: list = []  # read by _drain, not yet returned by collect
        self._sentinels = 0

    # ---------------------------------------------------------------- the vehicle's clock
    def step(self, n: int = 1) -> None:
        """n control periods."""
        for _ in range(n):
            self.tick += 1
            fin = self.vehicle.step(self.tick, self.sensors if self.fresh else None)
            self.fin_cmds.append((self.tick, fin))
            self._drain()

    def _drain(self) -> None:
        """Read what has arrived (loopback delivery happens inside the sender's sendto), so
        the ground station's socket buffer never overflows during a long run of periods."""
        while (m := self.gcs.recv_match(blocking=False)) is not None:
            if m.get_type() != "BAD_DATA":
                self._pending.append(m)

    def feed(self, app: FirmwareApp, tick: int) -> None:
        """This period's sensor frames (raw counts from `sensors`) straight into `app`: a twin
        of the fin controller that a test commands by hand."""
        for name, sigs in SENSOR_MESSAGES.items():
            app.on_frame(Frame(name, 0, {}, {s: self.sensors[s] for s in sigs}, 0.0), tick)

    def count(self, key: str) -> int:
        return self.link.counts[key]

    def poll_until(self, done: Callable[[], bool], timeout_s: float = 5.0) -> None:
        """Poll the link (without a step) until `done()`; fails after `timeout_s` (loopback UDP
        delivers in microseconds: the limit only catches a packet that never comes)."""
        end = time.monotonic() + timeout_s
        while True:
            self.link.poll(self.tick)
            if done():
                return
            if time.monotonic() > end:
                raise AssertionError(f"the link did not get there in {timeout_s} s: "
                                     f"{dict(self.link.counts)}")
            time.sleep(0.001)

    @contextlib.contextmanager
    def expect(self, key: str, n: int = 1) -> Iterator[None]:
        """Send inside the block; on leaving, poll until the link's counter `key` grew by n."""
        before = self.count(key)
        yield
        self.poll_until(lambda: self.count(key) >= before + n)

    def send(self, msg, key: str | None = None) -> None:
        """Send `msg` from the ground station and wait until the vehicle handled it (counted
        as rx_<TYPE>, or under `key` for a packet the link rejects)."""
        with self.expect(key or f"rx_{msg.get_type()}"):
            self.gcs.mav.send(msg)

    def write(self, data: bytes, key: str, n: int = 1) -> None:
        """Raw bytes to the vehicle through the ground station's socket; wait for `key`."""
        with self.expect(key, n):
            self.gcs.write(data)

    # ---------------------------------------------------------------- what the GCS hears
    def collect(self, timeout_s: float = 5.0) -> list:
        """Everything the vehicle sent since the last call, in order: the vehicle sends a
        sentinel STATUSTEXT through its own socket, and loopback UDP keeps the order."""
        self._sentinels += 1
        tag = f"{SENTINEL} {self._sentinels}"
        self.link.conn.mav.statustext_send(mav.MAV_SEVERITY_DEBUG, tag.encode())
        out, self._pending = self._pending, []
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = self.gcs.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_type() == "BAD_DATA":
                continue
            if m.get_type() == "STATUSTEXT" and m.text == tag:
                self.inbox += out
                return out
            out.append(m)
        raise AssertionError("the vehicle's sentinel never arrived")

    def close(self) -> None:
        self.vehicle.close()
        self.gcs.close()


def with_plant(rig: Rig):
    """The plant's faults in reach of the rig's link (as a session puts them): live failures
    land on the returned `FaultSet`, and SYS_FAILURE_EN may be set."""
    from finhil.bus.codec import layouts
    from finhil.plant.faults import FaultSet
    from finhil.tools.session.live_faults import LiveFaults

    faults = FaultSet()
    rig.link.injector = LiveFaults(faults, lambda: rig.tick, tuple(layouts()))
    return faults


def arm(rig: Rig) -> None:
    """ARM_DISARM 1 from the ground station, and the period in which the fin controller takes
    it (OP_CMD.Arm): ACTIVE after it."""
    from finhil.firmware_sim.app import State

    rig.send(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0,
                                              0, 0, 0, 0, 0, 0))
    rig.step()
    assert rig.app.state == State.ACTIVE


def by_type(msgs: list, name: str) -> list:
    """The messages of one type."""
    return [m for m in msgs if m.get_type() == name]


def with_ticks(msgs: list) -> list[tuple[int | None, object]]:
    """(tick, message) pairs: each period's telemetry starts with SYSTEM_TIME (time_boot_ms =
    tick × 100), so a message belongs to the tick of the SYSTEM_TIME before it (None before the
    first: the boot announcement)."""
    tick = None
    out = []
    for m in msgs:
        if m.get_type() == "SYSTEM_TIME":
            tick = m.time_boot_ms // 100
        out.append((tick, m))
    return out


def counts_of(img: Image, rate_rad_s: float, depth_m_s: float) -> tuple[int, int]:
    """SI commands → raw counts of the image's output signals (the io table's LSBs)."""
    lsb = [o["lsb"] for o in img.raw["io"]["outputs"]]
    return round(rate_rad_s / lsb[0]), round(depth_m_s / lsb[1])


def near_counts(got: list[int] | tuple[int, int], want: tuple[int, int]) -> bool:
    """Equal within one count per output: SI → counts rounds once, and the link's arithmetic
    (deadzone scaling, degrees → radians) may order the float operations differently from the
    test's, which can move a value that sits on a rounding boundary by one count."""
    return all(abs(int(g) - w) <= 1 for g, w in zip(got, want, strict=True))


# -------------------------------------------------------------------- MAVProxy
def _mavproxy_script() -> Path | None:
    for d in (sysconfig.get_path("scripts"), str(Path(sys.executable).parent)):
        p = Path(d) / "mavproxy.py"
        if p.is_file():
            return p
    found = shutil.which("mavproxy.py")
    return Path(found) if found else None


def _installed() -> bool:
    importlib.invalidate_caches()
    return (importlib.util.find_spec("MAVProxy") is not None
            and importlib.util.find_spec("serial") is not None
            and _mavproxy_script() is not None)


def mavproxy_or_skip() -> Path:
    """For a test: MAVProxy's script, as `scripts/provision.sh` installs it (the test suite
    installs nothing). Missing: under CI (CI=true) the test fails, elsewhere it skips."""
    script = _mavproxy_script()
    if _installed() and script is not None:
        return script
    reason = "MAVProxy is not installed: run `bash scripts/provision.sh`"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"CI=true: {reason}", pytrace=False)
    pytest.skip(reason)
