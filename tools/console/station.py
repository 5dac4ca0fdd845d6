"""`finhil console`: the operator's ground station over MAVLink 2 (pymavlink).

The ground station (`GroundStation`: sysid 255, signing, arm, setpoints as
SET_POSITION_TARGET_LOCAL_NED with vz and yaw_rate only, the vehicle's clock and status read
back) and, without a scenario, the interactive console in a terminal: keys change the commanded
ψ̇ and ż, arm and disarm, with a live status line. A scenario is played on this ground station
by `tools.session.player.ScenarioPlayer` (`finhil console --scenario`, and every `finhil run`).
"""

from __future__ import annotations

import math
import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.firmware_sim.mavlink_link import GCS_SYSID, load_key, parse_datagram
from finhil.firmware_sim.mavlink_packets import Sender
from finhil.firmware_sim.mavlink_pipe import PipeEnd
from finhil.firmware_sim.mavlink_wire import StatusTexts
from finhil.tools.errors import UsageError

SETPOINT_MASK = 0x007 | 0x008 | 0x010 | 0x1C0 | 0x400  # use only vz and yaw_rate


class GroundStation:
    """A MAVLink connection as a ground station (sysid 255), optionally signing."""

    def __init__(self, endpoint: str | PipeEnd = "udpin:127.0.0.1:14550",
                 key: bytes | None = None, target: int = 1,
                 reads: tuple[str, ...] | None = None) -> None:
        if isinstance(endpoint, PipeEnd):  # the vehicle in this process (mavlink_pipe)
            self.conn = endpoint.speak_as(GCS_SYSID, mav.MAV_COMP_ID_MISSIONPLANNER)
        else:
            self.conn = mavutil.mavlink_connection(
                endpoint, source_system=GCS_SYSID,
                source_component=mav.MAV_COMP_ID_MISSIONPLANNER, dialect="ardupilotmega")
        self.conn.mav.WIRE_PROTOCOL_VERSION = "2.0"
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        # its packets, packed by code compiled per message (signed ones by pymavlink)
        self.tx = Sender(self.conn.mav)
        self.target = target
        self.vehicle_time_ms: int | None = None
        self.status: dict[str, object] = {}
        self.texts: list[str] = []
        self._chunks = StatusTexts()  # long STATUSTEXTs come in chunks
        # `reads`: the only messages handed to pymavlink's parser (the others are stepped over
        # by their header: a player at 1000x real time reads the clock, not the telemetry)
        self._reads = (None if reads is None else
                       frozenset(getattr(mav, f"MAVLINK_MSG_ID_{n}") for n in reads))

    def drain(self) -> None:
        """Read what the vehicle sent: SYSTEM_TIME, HEARTBEAT, STATUSTEXT, outputs. A datagram
        at a time through pymavlink's parser (`recv_match` costs twice as much per packet: its
        bookkeeping is for features the player does not use)."""
        while data := self.conn.recv():  # one UDP datagram: whole packets
            if self._reads is not None:
                data = _packets_of(data, self._reads)
                if not data:
                    continue
            for m in parse_datagram(self.conn.mav, data).msgs:
                self._take(m)

    def _take(self, m) -> None:
        t = m.get_type()
        if t == "SYSTEM_TIME":
            self.vehicle_time_ms = m.time_boot_ms
        elif t == "HEARTBEAT" and m.type == mav.MAV_TYPE_SUBMARINE:
            self.status["armed"] = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            self.status["system_status"] = m.system_status
        elif t == "STATUSTEXT":
            self._statustext(m)
        elif t == "NAMED_VALUE_FLOAT":
            self.status[m.name] = m.value

    def _statustext(self, m) -> None:
        """A STATUSTEXT, or a chunk of a long one: the text once it is whole."""
        text = self._chunks.add(m)
        if text is not None:
            self.texts.append(text)

    def heartbeat(self) -> None:
        self.tx.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                     mav.MAV_STATE_ACTIVE)

    def arm(self, arm: bool = True) -> None:
        self.tx.command_long_send(self.target, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                        1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0)

    def setpoint(self, yaw_rate: float, vz: float) -> None:
        """Exact setpoint: bearing rate (rad/s) and depth rate (m/s, down positive)."""
        self.tx.set_position_target_local_ned_send(
            0, self.target, 1, mav.MAV_FRAME_LOCAL_NED, SETPOINT_MASK, 0, 0, 0, 0, 0, vz,
            0, 0, 0, 0, yaw_rate)

    def close(self) -> None:
        self.conn.close()


def _packets_of(data: bytes, ids: frozenset[int]) -> bytes:
    """The MAVLink 2 packets of a datagram whose message id is in `ids`, found by their
    headers alone (magic 0xFD, payload length, incompat flags: signed or not; id in bytes 7-9).
    Anything else (MAVLink 1, a cut or garbled packet) goes to the parser whole."""
    n = len(data)
    if n >= 12 and data[0] == 0xFD and n == 12 + data[1] + (13 if data[2] & 0x01 else 0):
        # one packet (what the vehicle's every send is): kept or dropped whole
        return data if (data[7] | data[8] << 8 | data[9] << 16) in ids else b""
    out = []
    i = 0
    while i < n:
        if data[i] != 0xFD or i + 12 > n:
            return data
        size = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        if (data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16) in ids:
            out.append(data[i:i + size])
        i += size
    if i != n:
        return data
    return out[0] if len(out) == 1 else b"".join(out)


def signing_key(path: str | None) -> bytes | None:
    """The MAVLink signing key of a `--key`/`--mavlink-key` file, or None without one; a file
    that is missing or not 64 hex characters is the user's mistake (UsageError)."""
    if not path:
        return None

    try:
        return load_key(path)
    except (OSError, ValueError) as exc:
        raise UsageError(str(exc)) from None


#: the console's arrow keys: (bearing rate °/s, depth rate m/s) added per press. ↑ is up: a
#: negative ż, which the link turns into a positive θ (bow up) for r-theta, so ↑ climbs with
#: either controller.
ARROW_STEPS = {"KEY_LEFT": (-0.1, 0.0), "KEY_RIGHT": (0.1, 0.0), "KEY_UP": (0.0, -0.1),
               "KEY_DOWN": (0.0, 0.1)}


def interactive(g: GroundStation) -> None:
    """Keys: ←/→ bearing rate ∓0.1 °/s, ↑/↓ depth rate ∓0.1 m/s (↑ is up), a arm, d disarm,
    0 zero both, q quit."""
    # deferred: curses only for the interactive console (a terminal; not on every platform)
    import curses

    def loop(scr) -> None:
        scr.nodelay(True)
        rate, depth = 0.0, 0.0
        last_hb = 0.0
        while True:
            g.drain()
            if time.monotonic() - last_hb > 0.5:
                g.heartbeat()
                g.setpoint(math.radians(rate), depth)
                last_hb = time.monotonic()
            k = scr.getch()
            if k == ord("q"):
                return
            changes = {getattr(curses, key): step for key, step in ARROW_STEPS.items()}
            if k in changes:
                rate += changes[k][0]
                depth += changes[k][1]
                g.setpoint(math.radians(rate), depth)
            elif k == ord("a"):
                g.arm(True)
            elif k == ord("d"):
                g.arm(False)
            elif k == ord("0"):
                rate = depth = 0.0
                g.setpoint(0.0, 0.0)
            scr.erase()
            st = g.status
            scr.addstr(0, 0, f"commanded psidot {rate:+.2f} deg/s  zdot {depth:+.2f} m/s   "
                             f"(arrows, a/d arm/disarm, 0 zero, q quit)")
            scr.addstr(1, 0, f"vehicle time {(g.vehicle_time_ms or 0) / 1000:.1f} s  armed "
                             f"{st.get('armed')}  status {st.get('system_status')}")
            scr.addstr(2, 0, f"measured psidot {math.degrees(float(st.get('psidot', 0))):+.3f} "
                             f"deg/s  zdot {float(st.get('zdot', 0)):+.3f} m/s")
            for i, text in enumerate(g.texts[-5:]):
                scr.addstr(4 + i, 0, text[:78])
            scr.refresh()
            time.sleep(0.05)

    curses.wrapper(loop)


