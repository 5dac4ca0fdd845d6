"""Bad input on the operator link (issue 8 §6), each a test: malformed and truncated datagrams,
a wrong target system or component, out-of-range values, and a 1 kHz MANUAL_CONTROL flood
during a lockstep run. The vehicle must ignore or clamp, count, keep going, and miss no step.

The rig (`mavlink_support.Rig`) is a MavlinkVehicle with a verified image on loopback UDP and an
independent pymavlink ground station; raw datagrams go to the vehicle's own socket.
"""

from __future__ import annotations

import copy
import json
import math
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mavlink_support import (
    GCS_COMPID,
    GCS_SYSID,
    SETPOINT_MASK,
    Rig,
    by_type,
    counts_of,
    encoder,
    near_counts,
)
from pymavlink.dialects.v20 import ardupilotmega as mav

import finhil.firmware_sim.mavlink_link as mavlink_link
from finhil.firmware_sim.app import State
from finhil.firmware_sim.image import Image
from finhil.tools.session.scenario import load as load_scenario
from finhil.tools.session.session import Session

AD = mav.MAV_CMD_COMPONENT_ARM_DISARM


@pytest.fixture
def rig(img: Image):
    """An armed vehicle holding a known command (1 °/s, 0.2 m/s)."""
    r = Rig(img)
    r.send(mav.MAVLink_command_long_message(1, 1, AD, 0, 1, 0, 0, 0, 0, 0, 0))
    r.send(setpoint(math.radians(1.0), 0.2))
    r.step()  # the fin controller takes it: OP_CMD before SYNC
    assert r.app.state == State.ACTIVE
    yield r
    r.close()


def setpoint(yaw_rate: float, vz: float, target: int = 1,
             comp: int = 1) -> mav.MAVLink_set_position_target_local_ned_message:
    return mav.MAVLink_set_position_target_local_ned_message(
        0, target, comp, mav.MAV_FRAME_LOCAL_NED, SETPOINT_MASK, 0, 0, 0, 0, 0, vz, 0, 0, 0, 0,
        yaw_rate)


def snapshot(rig: Rig) -> tuple:
    """What a command could change: the command counts, the state, every parameter."""
    return (list(rig.cc.command), rig.app.state, rig.link.params(),
            copy.copy(rig.app.params))


def settle(rig: Rig, quiet_polls: int = 5) -> None:
    """Poll until the link's counters stop moving for `quiet_polls` polls 10 ms apart (every
    datagram sent so far has been read: loopback delivers inside the sender's sendto)."""
    same, last = 0, None
    end = time.monotonic() + 10
    while same < quiet_polls and time.monotonic() < end:
        rig.link.poll(rig.tick)
        now = dict(rig.link.counts)
        same = same + 1 if now == last else 0
        last = now
        time.sleep(0.01)


class _GcsSocket:
    """The ground station's own socket (the only address the vehicle listens to), as a
    context manager that leaves it open."""

    def __init__(self, rig: Rig) -> None:
        self.port = rig.gcs.port

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None

    def sendto(self, data: bytes, addr) -> int:
        return self.port.sendto(data, addr)


def raw_socket(rig: Rig) -> tuple[_GcsSocket, tuple[str, int]]:
    """Raw datagrams from the ground station's address to the vehicle's (its udpout socket's
    local port): what a broken ground station could send."""
    return _GcsSocket(rig), rig.link.conn.port.getsockname()


# ------------------------------------------------------------------ malformed / truncated
def test_random_datagrams_are_ignored_and_counted(rig: Rig, img: Image) -> None:
    """300 datagrams of random bytes (1-300 bytes, some starting with a MAVLink 2 or 1 magic
    byte so they reach the header parser): no exception, counted as malformed, nothing they
    say takes effect; then genuine setpoints work again (within a few: a random header may
    announce a length that swallows the next datagrams — see the truncation test)."""
    before = snapshot(rig)
    rng = random.Random(20260808)
    s, addr = raw_socket(rig)
    with s:
        for i in range(300):
            data = bytearray(rng.randbytes(rng.randint(1, 300)))
            if i % 3 == 0:
                data[0] = 0xFD if i % 2 else 0xFE
            s.sendto(bytes(data), addr)
        settle(rig)
    assert rig.count("malformed") >= 100  # most datagrams are plain garbage
    assert snapshot(rig) == before
    rig.step(3)
    for k in range(40):
        rig.gcs.mav.send(setpoint(math.radians(-0.5), 0.1 + k * 1e-3))
        settle(rig, 2)
        if rig.cc.command != before[0]:
            break
    assert rig.cc.command != before[0], "the link never recovered"
    assert rig.app.state == State.ACTIVE


def test_corrupted_packet_fails_its_crc(rig: Rig) -> None:
    """A valid MANUAL_CONTROL with one payload byte changed: a CRC error, counted, ignored."""
    before = snapshot(rig)
    buf = bytearray(mav.MAVLink_manual_control_message(1, 0, 0, 0, 1000, 0).pack(encoder()))
    buf[12] ^= 0x40
    rig.write(bytes(buf), "malformed")
    assert snapshot(rig) == before
    assert rig.count("rx_MANUAL_CONTROL") == 0


@pytest.mark.parametrize("keep", [1, 3, 9, 16])
def test_truncated_packet_is_ignored(rig: Rig, keep: int) -> None:
    """The first `keep` bytes of a valid full-deflection MANUAL_CONTROL: no effect, no
    exception, the vehicle keeps stepping."""
    before = snapshot(rig)
    buf = mav.MAVLink_manual_control_message(1, 0, 0, 0, 1000, 0).pack(encoder())
    s, addr = raw_socket(rig)
    with s:
        s.sendto(buf[:keep], addr)
        settle(rig)
    rig.step(2)
    assert snapshot(rig) == before


def test_truncated_packet_does_not_swallow_the_next(rig: Rig, img: Image) -> None:
    """A truncated datagram followed by a genuine setpoint: the setpoint takes effect, the
    truncated one is counted."""
    bad_before = rig.count("malformed") + rig.count("truncated")
    buf = mav.MAVLink_manual_control_message(1, 0, 0, 0, 1000, 0).pack(encoder())
    rig.gcs.write(buf[:9])
    rig.gcs.mav.send(setpoint(math.radians(-2.0), -0.4))
    settle(rig)
    assert near_counts(rig.cc.command, counts_of(img, math.radians(-2.0), -0.4))
    assert rig.count("malformed") + rig.count("truncated") == bad_before + 1


def test_mavlink1_and_unknown_messages_are_harmless(rig: Rig) -> None:
    """A MAVLink 1 packet and a message the dialect does not know: no exception, no effect."""
    before = snapshot(rig)
    v1 = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    s, addr = raw_socket(rig)
    with s:
        s.sendto(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(v1, force_mavlink1=True),
                 addr)
        # a well-formed MAVLink 2 frame with an unassigned message id (0xFFFF00)
        s.sendto(bytes([0xFD, 2, 0, 0, 7, 255, 190, 0x00, 0xFF, 0xFF, 1, 2, 0x12, 0x34]), addr)
        settle(rig)
    rig.step(2)
    assert snapshot(rig) == before


# ---------------------------------------------------------------------- wrong target
@pytest.mark.parametrize(("target", "comp"), [(2, 1), (7, 0), (1, 5), (0, 9)])
def test_command_for_another_system_or_component_is_ignored(rig: Rig, target: int,
                                                           comp: int) -> None:
    """COMMAND_LONG (disarm), SET_POSITION_TARGET_LOCAL_NED and PARAM_SET addressed to another
    system or component: ignored (no ACK, no effect) and counted."""
    before = snapshot(rig)
    rig.collect()  # the fixture's ACKs
    rig.send(mav.MAVLink_command_long_message(target, comp, AD, 0, 0, 0, 0, 0, 0, 0, 0),
             key="wrong_target")
    rig.send(setpoint(math.radians(-3.0), 1.0, target, comp), key="wrong_target")
    rig.send(mav.MAVLink_param_set_message(target, comp, b"LIM_RATE", 0.5,
                                           mav.MAV_PARAM_TYPE_REAL32), key="wrong_target")
    rig.send(mav.MAVLink_param_request_list_message(target, comp), key="wrong_target")
    assert snapshot(rig) == before
    assert rig.count("wrong_target") == 4
    msgs = rig.collect()
    assert by_type(msgs, "COMMAND_ACK") == [] and by_type(msgs, "PARAM_VALUE") == []


def test_broadcast_target_is_accepted(rig: Rig) -> None:
    """Target system and component 0 (broadcast) address every vehicle: a disarm works."""
    rig.send(mav.MAVLink_command_long_message(0, 0, AD, 0, 0, 0, 0, 0, 0, 0, 0))
    rig.step()
    assert rig.app.state == State.STANDBY


def test_manual_control_for_another_system_is_ignored(rig: Rig) -> None:
    """MANUAL_CONTROL with target 2: not for this vehicle."""
    before = snapshot(rig)
    rig.gcs.mav.send(mav.MAVLink_manual_control_message(2, 0, 0, 0, -1000, 0))
    settle(rig)
    assert snapshot(rig) == before
    assert rig.count("wrong_target") == 1


# ---------------------------------------------------------------------- out of range
@pytest.mark.parametrize(("yaw_rate", "vz"), [(math.nan, 0.1), (0.01, math.nan),
                                              (math.inf, 0.0), (0.0, -math.inf)])
def test_non_finite_setpoint_is_ignored_and_counted(rig: Rig, yaw_rate: float,
                                                    vz: float) -> None:
    """NaN or infinite setpoints change nothing and are counted."""
    before = snapshot(rig)
    rig.send(setpoint(yaw_rate, vz))
    assert snapshot(rig) == before
    assert rig.count("non_finite") == 1


def test_huge_setpoint_is_clamped_and_counted(rig: Rig, img: Image) -> None:
    """±3e38 (float32's edge) becomes the envelope's edge (LIM_RATE, LIM_DEPTH); both clamps
    counted."""
    rig.send(setpoint(3e38, -3e38))
    p = rig.link.params()
    assert near_counts(rig.cc.command, counts_of(img, math.radians(p["LIM_RATE"]),
                                                   -p["LIM_DEPTH"]))
    assert rig.count("clamped") == 2
    rig.step(3)
    assert rig.app.state == State.ACTIVE


@pytest.mark.parametrize(("r", "z", "rate_deg", "depth"), [
    (0, 32767, 0.0, -3.0), (0, -32768, 0.0, 3.0), (-32768, 500, -3.0, 0.0),
    (32767, 1001, 3.0, -3.0)])
def test_manual_control_beyond_its_axes_is_clamped(rig: Rig, img: Image, r: int, z: int,
                                                   rate_deg: float, depth: float) -> None:
    """Axis values beyond ±1000 / 0…1000 (MANUAL_CONTROL carries int16) count as full
    deflection and are counted as clamped."""
    rig.send(mav.MAVLink_manual_control_message(1, 0, 0, z, r, 0))
    assert near_counts(rig.cc.command, counts_of(img, math.radians(rate_deg), depth))
    assert rig.count("clamped") >= 1


@pytest.mark.parametrize("mode", [math.nan, math.inf])
def test_do_set_mode_with_a_non_finite_mode_does_not_crash(rig: Rig, mode: float) -> None:
    """DO_SET_MODE with a NaN or infinite mode is refused with an ACK, not an exception."""
    rig.send(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, mode, 0, 0,
                                              0, 0, 0))
    acks = by_type(rig.collect(), "COMMAND_ACK")
    assert acks[-1].command == mav.MAV_CMD_DO_SET_MODE
    assert acks[-1].result != mav.MAV_RESULT_ACCEPTED


def test_arm_disarm_with_a_nan_param_is_refused(rig: Rig) -> None:
    """ARM_DISARM with param1 = NaN leaves an armed vehicle armed and is not ACCEPTED."""
    rig.send(mav.MAVLink_command_long_message(1, 1, AD, 0, math.nan, 0, 0, 0, 0, 0, 0))
    assert rig.app.state == State.ACTIVE
    assert by_type(rig.collect(), "COMMAND_ACK")[-1].result != mav.MAV_RESULT_ACCEPTED


def test_param_set_non_finite_is_rejected(rig: Rig) -> None:
    """PARAM_SET with NaN or ±inf for every parameter: all rejected and counted."""
    before = snapshot(rig)
    names = list(rig.link.params())
    for v in (math.nan, math.inf, -math.inf):
        for n in names:
            rig.send(mav.MAVLink_param_set_message(1, 1, n.encode(), v,
                                                   mav.MAV_PARAM_TYPE_REAL32),
                     key="param_rejected")
    assert snapshot(rig) == before
    assert rig.count("param_rejected") == 3 * len(names)


# ------------------------------------------------------------------------------ flood
FLOOD_SCENARIO = """name = "flood"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [6.0, -1.0, 0.2], [240.0, -1.0, 0.2]]
"""


# the flood's sender process (argv: PORT GCS_SYSID GCS_COMPID): MANUAL_CONTROL at 5 kHz (bursts
# of five per ms) to 127.0.0.1:PORT from its own address, every tenth from a foreign system,
# until its stdin closes; prints its counts
FLOOD_SENDER = """
import json, random, select, socket, sys, time
from pymavlink.dialects.v20 import ardupilotmega as mav
def enc(sysid):
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=int(sys.argv[3]))
    m.WIRE_PROTOCOL_VERSION = "2.0"
    return m
gcs, foreign = enc(int(sys.argv[2])), enc(42)
rng = random.Random(1)
sent = {"gcs": 0, "foreign": 0}
addr = ("127.0.0.1", int(sys.argv[1]))
with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
    end = time.perf_counter() + 60.0
    k = 0
    while time.perf_counter() < end:
        if select.select([sys.stdin], [], [], 0.001 if k % 5 == 0 else 0)[0]:
            break
        who = "foreign" if k % 10 == 9 else "gcs"
        m = mav.MAVLink_manual_control_message(1, 0, 0, rng.randint(0, 1000),
                                               rng.randint(-1000, 1000), 0)
        s.sendto(m.pack(foreign if who == "foreign" else gcs), addr)
        sent[who] += 1
        k += 1
print(json.dumps(sent))
"""


def test_manual_control_flood_during_a_lockstep_run(img_path: Path, tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """MANUAL_CONTROL at 5 kHz from another process and address than the ground station's
    (every tenth also from a foreign system) to the vehicle's socket for the whole of a lockstep
    `tools.session.run.simulate` run (240 s simulated, a few seconds of wall
    time): every period answered, no deadline miss, the run ends ACTIVE, and the link counted
    what it read. (A lockstep run gives its firmware no wall-clock step budget, so its
    deadline_misses is 0 by construction; what the flood could break here is the run itself:
    an exception in poll, an unanswered period, a stuck parser.)"""
    links: list[mavlink_link.MavlinkVehicle] = []

    class Recorded(mavlink_link.MavlinkVehicle):
        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            links.append(self)

    scen_path = tmp_path / "flood.toml"
    scen_path.write_text(FLOOD_SCENARIO)
    scen = load_scenario(str(scen_path))
    from finhil.tools.session.config import load_config
    from finhil.tools.session.run import run_scenario

    # the flood is its own process (a thread here would share the run's GIL and be starved
    # under load): it starts once the link's socket exists and stops when its stdin closes
    flooder: list[subprocess.Popen] = []

    class Flooded(Recorded):
        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            port = self.conn.port.getsockname()[1]
            argv = [sys.executable, "-c", FLOOD_SENDER, str(port), str(GCS_SYSID), str(GCS_COMPID)]
            flooder.append(subprocess.Popen(argv,
                                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                            text=True))

    monkeypatch.setattr(mavlink_link, "MavlinkVehicle", Flooded)
    # the player on loopback UDP, as an outside ground station would be (a lockstep run's own
    # player talks through an in-process pipe: no socket another process could flood)
    monkeypatch.setattr(Session, "_link_endpoint", lambda self: self._player_endpoint(udp=True))
    try:
        summary = run_scenario(load_config(img_path), scen, tmp_path).summary
    finally:
        for proc in flooder:
            out, _ = proc.communicate(timeout=30)  # closes stdin: the sender stops and counts
    assert len(flooder) == 1 and flooder[0].returncode == 0
    at_end = json.loads(out)
    fw = summary["firmware"]
    assert fw["steps"] == 2400
    assert fw["deadline_misses"] == 0
    assert fw["answers_missing"] == 0 and fw["answers_late"] == 0
    c = links[0].counts
    assert fw["final_state"] == "ACTIVE", (dict(c), fw["events"])
    # the run lasts about half a second, so the flood sent thousands; every datagram that
    # arrived while the run polled was read (5000 per period allowed, the socket buffer holds
    # hundreds): at least half is a loose bound that still proves the flood went through the parser
    assert at_end["gcs"] >= 500
    # none of it came from the ground station's address: dropped before parsing, counted
    assert c["wrong_peer"] >= (at_end["gcs"] + at_end["foreign"]) // 2
    assert c["rx_MANUAL_CONTROL"] == 0 and c["wrong_source"] == 0
    assert c["malformed"] == 0
