"""The lockstep run's own ground station through an in-process pipe (issue 21 §2): the same
datagrams as loopback UDP, without the sockets.

- The pipe keeps each datagram whole and in order, both ways; pymavlink's connection API works
  on its ends (a heartbeat awaited, a command sent, its COMMAND_ACK read back).
- Back to back: the same scenario in lockstep with the player on the pipe (the default) and on
  loopback UDP (as before) gives the same mavlink.tlog byte for byte, the same can.log and the
  same summary (but for the wall clock).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from cli_support import run_main
from hil_fixtures import shared_image

os.environ.setdefault("MAVLINK20", "1")
from mavlink_support import Vehicle
from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.firmware_sim.image import load as load_image
from finhil.firmware_sim.mavlink_link import GCS_SYSID, MavlinkVehicle
from finhil.firmware_sim.mavlink_pipe import pipe
from finhil.tools.session.session import Session

SHORT = """name = "pipe-short"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0.0, -1.0, 0.0], [4.0, -1.0, 0.0], [6.0, -1.4, 0.15], [12.0, -1.4, 0.15]]
"""
WALL_CLOCK = {"wall_s", "realtime_factor"}


@pytest.fixture(scope="module")
def image(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return shared_image(tmp_path_factory)


def test_the_pipe_keeps_datagrams_whole_and_in_order() -> None:
    a, b = pipe()
    assert a.recv() == b.recv() == b""
    for d in (b"\xfd\x01", b"", b"x" * 300, bytearray(b"abc")):
        a.write(d)
    b.write(b"back")
    assert [b.recv() for _ in range(5)] == [b"\xfd\x01", b"", b"x" * 300, b"abc", b""]
    assert a.recv() == b"back" and a.recv() == b""


def test_a_vehicle_answers_a_ground_station_through_the_pipe(image: Path) -> None:
    img = load_image(image)
    vehicle = Vehicle(img)
    v_end, g_end = pipe()
    link = MavlinkVehicle(vehicle.cc, v_end, rate_hz=img.rate_hz, controller=img.controller)
    gcs = g_end.speak_as(GCS_SYSID, mav.MAV_COMP_ID_MISSIONPLANNER)
    try:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=False)  # the boot announcement
        assert hb is not None and hb.type == mav.MAV_TYPE_SUBMARINE
        vehicle.step(1, None)
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        vehicle.step(2, None)
        assert link.counts["rx_COMMAND_LONG"] == 1
        acks = []
        while (m := gcs.recv_match(blocking=False)) is not None:
            if m.get_type() == "COMMAND_ACK":
                acks.append(m)
        assert [(m.command, m.result) for m in acks] == [
            (mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_ACCEPTED)]
    finally:
        vehicle.close()


def _run(image: Path, scenario: Path, out: Path) -> dict:
    code, _out, err = run_main(["run", "--image", str(image), "--scenario", str(scenario),
                                  "--out", str(out), "--json", "--rerun", "off"])
    assert code == 0, err
    return {k: v for k, v in json.loads((out / "summary.json").read_text()).items()
            if k not in WALL_CLOCK}


def test_the_player_on_the_pipe_runs_as_on_loopback_udp(image: Path, tmp_path: Path,
                                                        monkeypatch) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT)
    piped = _run(image, scenario, tmp_path / "pipe")
    monkeypatch.setattr(Session, "_link_endpoint",
                        lambda self: self._player_endpoint(udp=True))
    udp = _run(image, scenario, tmp_path / "udp")
    tlog = (tmp_path / "pipe" / "mavlink.tlog").read_bytes()
    assert len(tlog) > 1000 and tlog == (tmp_path / "udp" / "mavlink.tlog").read_bytes()
    assert ((tmp_path / "pipe" / "can.log").read_bytes()
            == (tmp_path / "udp" / "can.log").read_bytes())
    assert piped == udp and piped["outputs"]
