"""The telemetry tap's ear on the operator link: MAVLink packets → commands, operator inputs,
link counters and events (issue 9 §1, "listens passively to ... the MAVLink link").

Input: tlog records (8-byte big-endian µs wall time + one MAVLink packet), exactly what the
firmware's `MavlinkVehicle` writes to its tlog for every packet in and out. In one process the
vehicle hands each record to the tap (`monitor=tap.on_mavlink`); with the firmware in another
process, `TlogFollower` reads them as the vehicle appends them to its tlog. Either way nothing is
sent on the link: the tap only listens.

What it takes from the packets:
- the commanded outputs, as the vehicle reports them after its envelope and failsafe
  (NAMED_VALUE_FLOAT `<output>_cmd`, sent at every change, stamped with the step it acts on):
  the tap's "commanded" series come from here when the link carries them;
- the ground station's inputs: SET_POSITION_TARGET_LOCAL_NED (yaw rate, vz) and MANUAL_CONTROL
  axes, at the step that takes them (the vehicle polls the link before each step);
- per vehicle second (SYS_STATUS): packets each way, the vehicle's rejected packets
  (SYS_STATUS.errors_comm) and packets the tap itself could not decode;
- events: the vehicle's STATUSTEXT, the operator's commands (COMMAND_LONG, PARAM_SET) and the
  vehicle's answers (COMMAND_ACK), the ground station's heartbeat appearing, going silent and
  coming back.

Simulated time: the packet's own time_boot_ms where it has one (the commanded values); else the
control period it arrived in, when the packets come in order with the bus frames (one process);
else the vehicle's last SYSTEM_TIME (a followed tlog: SYSTEM_TIME comes every period there).
"""

from __future__ import annotations

import bisect
import contextlib
import math
import os
import struct
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.firmware_sim.command_computer import GCS_TIMEOUT_S
from finhil.firmware_sim.mavlink_link import (
    GCS_SYSID,
    VZ_BIT,
    YAWRATE_BIT,
    parse_datagram,
    setpoint_usable,
)
from finhil.tools.telemetry import blueprint as lay

STAMP = struct.Struct(">Q")  # a tlog record's wall time, µs
V1, V2 = 0xFE, 0xFD
# the operator's heartbeat counts as lost after the vehicle's default ground-station failsafe
GCS_SILENT_S = GCS_TIMEOUT_S
DEG = 180.0 / math.pi

SETPOINT, MANUAL, PACKETS = lay.LINK_SETPOINT, lay.LINK_MANUAL, lay.LINK_PACKETS
SERIES: dict[str, list[tuple[str, tuple[int, int, int], float]]] = {
    SETPOINT: [("bearing-rate setpoint (deg/s)", (255, 140, 0), 1.5),
               ("depth-rate setpoint (m/s, down +)", (31, 119, 180), 1.5)],
    MANUAL: [(f"{a} axis" + note, c, 1.2) for a, note, c in (
        ("x", "", (31, 119, 180)), ("y", "", (44, 160, 44)),
        ("z", " (500 neutral)", (148, 103, 189)), ("r", " (bearing rate)", (255, 140, 0)))],
    PACKETS: [("vehicle → ground station (per s)", (31, 119, 180), 1.5),
              ("ground station → vehicle (per s)", (255, 140, 0), 1.5),
              ("rejected by the vehicle (SYS_STATUS, cumulative)", (214, 39, 40), 2.0),
              ("undecodable at the tap (cumulative)", (120, 120, 120), 1.0)],
}


def packet_length(buf: bytes | bytearray, i: int) -> int | None:
    """The length of the MAVLink packet starting at buf[i] (its magic byte), None when its header
    is not all there yet; 0 when buf[i] is no magic byte."""
    magic = buf[i]
    if magic == V2:
        if len(buf) < i + 3:
            return None
        return 12 + buf[i + 1] + (13 if buf[i + 2] & mav.MAVLINK_IFLAG_SIGNED else 0)
    if magic == V1:
        if len(buf) < i + 2:
            return None
        return 8 + buf[i + 1]
    return 0


def packet_checks(pkt: bytes | bytearray) -> bool:
    """Whether a whole packet's checksum is right for its message (the dialect's CRC extra):
    what tells a real record boundary from a magic byte that happens to stand in the data."""
    if pkt[0] == V2:
        n, head = pkt[1], 10
        msgid = pkt[7] | pkt[8] << 8 | pkt[9] << 16
    else:
        n, head = pkt[1], 6
        msgid = pkt[5]
    kind = mav.mavlink_map.get(msgid)
    if kind is None or len(pkt) < head + n + 2:
        return False
    crc = mav.x25crc(bytes(pkt[1:head + n]) + bytes([kind.crc_extra])).crc
    return crc == (pkt[head + n] | pkt[head + n + 1] << 8)


def _record_at(buf: bytes | bytearray, i: int) -> int | None:
    """The end of a whole, checking record at buf[i], else None."""
    if i + STAMP.size >= len(buf):
        return None
    length = packet_length(buf, i + STAMP.size)
    end = i + STAMP.size + (length or 0)
    if not length or end > len(buf) or not packet_checks(buf[i + STAMP.size:end]):
        return None
    return end


def split_records(buf: bytes | bytearray) -> tuple[list[bytes], bytes, int]:
    """(whole tlog records, the unfinished rest, bytes skipped as garbage) of a tlog byte
    stream. A record is a stamp and a packet whose checksum is right; anything else is skipped
    a byte at a time until a record checks again (a packet of a message outside the dialect is
    skipped too: the tap could not read it anyway). A record cut off by the end of `buf` is the
    rest, unless a whole record checks after its start (then it was garbage)."""
    out: list[bytes] = []
    i, skipped, n = 0, 0, len(buf)
    while i + STAMP.size < n:
        end = _record_at(buf, i)
        if end is not None:
            out.append(bytes(buf[i:end]))
            i = end
            continue
        length = packet_length(buf, i + STAMP.size)
        cut = length is None or (length and i + STAMP.size + length > n)
        if cut and not any(_record_at(buf, j) for j in range(i + 1, n - STAMP.size)):
            break  # the start of a record still being written
        i += 1
        skipped += 1
    return out, bytes(buf[i:]), skipped


@dataclass
class LinkSample:
    """One row of a link entity."""

    path: str
    sim_s: float
    wall_s: float
    values: tuple[float, ...]


@dataclass
class LinkEvent:
    """One text-log entry from the link."""

    sim_s: float
    wall_s: float
    level: str
    text: str


def _enum_name(enum: str, value: int, prefix: str) -> str:
    entry = mav.enums.get(enum, {}).get(value)
    return entry.name.removeprefix(prefix) if entry is not None else str(value)


class LinkModel:
    """MAVLink tlog records → command schedule, link rows and events. No I/O, no rerun."""

    def __init__(self, period_s: float, vehicle_sysid: int = 1,
                 gcs_sysid: int = GCS_SYSID) -> None:
        self.period_s = period_s
        self.vehicle = vehicle_sysid
        self.gcs = gcs_sysid
        self._vehicle_known = False  # a packet from the vehicle seen: its id is fixed
        self._strangers: set[int] = set()
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        self.time_ms: int | None = None  # the vehicle's simulated time, latest seen
        self.schedule: dict[str, list[tuple[float, float]]] = {}  # output → [(t, SI value)]
        self.counts: Counter[str] = Counter()
        self.samples: list[LinkSample] = []
        self.events: list[LinkEvent] = []
        self._up = self._down = 0  # packets since the last SYS_STATUS
        self._gcs_hb: float | None = None  # vehicle time of the last ground-station heartbeat
        self._gcs_silent = False
        self._clock: float | None = None  # the caller's period for this packet (feed)

    # -------------------------------------------------------------------- input
    def feed(self, record: bytes, now_s: float | None = None) -> None:
        """One tlog record (stamp + packet). `now_s`: the control period it came in, when the
        caller knows (packets handed over in order with the bus frames): the clock of the
        packets without a time of their own, and of the ground station's (the step that polls
        them); else the vehicle's last SYSTEM_TIME. Never raises: what cannot be read is
        counted."""
        self._clock = now_s
        if now_s is not None:
            ms = round(now_s * 1000)
            self.time_ms = ms if self.time_ms is None else max(self.time_ms, ms)
        if len(record) <= STAMP.size:
            self.counts["undecodable"] += 1
            return
        wall = STAMP.unpack_from(record)[0] / 1e6
        msgs = parse_datagram(self.parser, record[STAMP.size:]).msgs  # one record, one packet
        good = [m for m in msgs if m.get_type() != "BAD_DATA"
                and not m.get_type().startswith("UNKNOWN")]
        if not good:
            self.counts["undecodable"] += 1
            return
        for m in good:
            try:
                self._packet(m, wall)
            except Exception:  # a field the model did not expect: counted, never raised
                self.counts["undecodable"] += 1

    def command_at(self, name: str, t: float) -> float | None:
        """The commanded value of an output at sim time t, as the link reported it (None before
        the first report)."""
        sched = self.schedule.get(name)
        k = bisect.bisect_right(sched, t + 1e-9, key=lambda e: e[0]) if sched else 0
        return sched[k - 1][1] if k else None

    def drain(self) -> tuple[list[LinkSample], list[LinkEvent]]:
        """The rows and events since the last drain."""
        s, e = self.samples, self.events
        self.samples, self.events = [], []
        return s, e

    # -------------------------------------------------------------------- packets
    def _now(self) -> float:
        if self._clock is not None:
            return self._clock
        return 0.0 if self.time_ms is None else self.time_ms / 1000.0

    def _packet(self, m, wall: float) -> None:
        t = m.get_type()
        src = m.get_srcSystem()
        if (t == "HEARTBEAT" and m.type == mav.MAV_TYPE_SUBMARINE and not self._vehicle_known
                and src != self.gcs):
            self.vehicle = src  # learned once, from the vehicle's first (boot) heartbeat
        if src == self.vehicle:
            self._vehicle_known = True
            self._from_vehicle(t, m, wall)
        elif src == self.gcs:
            self._from_gcs(t, m, wall)
        else:  # a third system: the vehicle ignores it (and counts it); so does the tap
            self.counts["other_source"] += 1
            if src not in self._strangers:
                self._strangers.add(src)
                self._event(self._now(), wall, "WARN", f"operator link: packets from system "
                            f"{src}, neither the vehicle nor the ground station")

    def _from_vehicle(self, t: str, m, wall: float) -> None:
        self._up += 1
        self.counts["from_vehicle"] += 1
        if t == "SYSTEM_TIME":
            if self._clock is None:
                self.time_ms = m.time_boot_ms
            self._check_gcs(wall)
        elif t == "NAMED_VALUE_FLOAT" and m.name.endswith("_cmd"):
            name = m.name.removesuffix("_cmd")
            sched = self.schedule.setdefault(name, [])
            at = m.time_boot_ms / 1000.0
            if math.isfinite(m.value) and (not sched or sched[-1][1] != m.value):
                # in time order, also when a follower delivers out of order
                bisect.insort(sched, (at, float(m.value)), key=lambda e: e[0])
        elif t == "STATUSTEXT":
            level = ("ERROR" if m.severity <= mav.MAV_SEVERITY_ERROR else
                     "WARN" if m.severity == mav.MAV_SEVERITY_WARNING else "INFO")
            self._event(self._now(), wall, level, f"vehicle says: {m.text}")
        elif t == "COMMAND_ACK":
            cmd = _enum_name("MAV_CMD", m.command, "MAV_CMD_")
            res = _enum_name("MAV_RESULT", m.result, "MAV_RESULT_")
            self._event(self._now(), wall, "INFO" if m.result == mav.MAV_RESULT_ACCEPTED
                        else "WARN", f"vehicle answers {cmd}: {res}")
        elif t == "SYS_STATUS":
            self.samples.append(LinkSample(PACKETS, self._now(), wall, (
                float(self._up), float(self._down), float(m.errors_comm),
                float(self.counts["undecodable"]))))
            self._up = self._down = 0

    def _from_gcs(self, t: str, m, wall: float) -> None:
        self._down += 1
        self.counts["from_gcs"] += 1
        if self._clock is not None:
            at = self._clock  # polled at the start of this period's step
        else:  # polled before the step after the vehicle's last SYSTEM_TIME
            at = self._now() + (self.period_s if self.time_ms is not None else 0.0)
        if t == "HEARTBEAT":
            if self._gcs_hb is None:
                self._event(at, wall, "INFO", f"operator link: ground station (system {self.gcs}) "
                            "heard")
            elif self._gcs_silent:
                self._event(at, wall, "INFO", "operator link: ground-station heartbeat back")
            self._gcs_hb, self._gcs_silent = at, False
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            used = [v for v, bit in ((m.yaw_rate, YAWRATE_BIT), (m.vz, VZ_BIT))
                    if not m.type_mask & bit]
            rate = math.nan if m.type_mask & YAWRATE_BIT else m.yaw_rate * DEG
            vz = math.nan if m.type_mask & VZ_BIT else m.vz
            if (m.target_system not in (0, self.vehicle) or not setpoint_usable(m.type_mask)
                    or not all(math.isfinite(v) for v in used)):
                self.counts["setpoint_refused"] += 1  # the vehicle refuses it too: no row
                return
            self.samples.append(LinkSample(SETPOINT, at, wall, (rate, vz)))
        elif t == "MANUAL_CONTROL":
            if m.target not in (0, self.vehicle):
                self.counts["manual_refused"] += 1
                return
            self.samples.append(LinkSample(MANUAL, at, wall, (float(m.x), float(m.y),
                                                               float(m.z), float(m.r))))
        elif t == "COMMAND_LONG":
            cmd = _enum_name("MAV_CMD", m.command, "MAV_CMD_")
            what = {"COMPONENT_ARM_DISARM": "arm" if m.param1 == 1 else "disarm",
                    "DO_SET_MODE": f"mode {m.param2:g}"}.get(cmd, f"param1 {m.param1:g}")
            self._event(at, wall, "INFO", f"operator commands {cmd} ({what})")
        elif t == "PARAM_SET":
            self._event(at, wall, "INFO", f"operator sets {m.param_id} = {m.param_value:g}")

    def _check_gcs(self, wall: float) -> None:
        now = self._now()
        if self._gcs_hb is not None and not self._gcs_silent and now - self._gcs_hb > GCS_SILENT_S:
            self._gcs_silent = True
            self._event(now, wall, "WARN", f"operator link: no ground-station heartbeat for "
                        f"{GCS_SILENT_S:g} s")

    def _event(self, t: float, wall: float, level: str, text: str) -> None:
        self.events.append(LinkEvent(t, wall, level, text))


class TlogFollower:
    """Reads a tlog as another process appends to it and hands each whole record to `deliver`
    (a background thread; `stop()` reads what is left first). Starts at the file's end when it
    exists already (a tlog opened for appending keeps older runs)."""

    def __init__(self, path: str | Path, deliver: Callable[[bytes], None], *,
                 poll_s: float = 0.05) -> None:
        self.path = Path(path)
        self.deliver = deliver
        self.poll_s = poll_s
        self.skipped = 0
        self._offset = self.path.stat().st_size if self.path.exists() else 0
        self._rest = b""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="finhil-tlog-follower",
                                        daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            size = self.path.stat().st_size
        except OSError:
            return
        if size < self._offset:  # truncated or replaced: start over
            self._offset, self._rest = 0, b""
        if size == self._offset:
            return
        with contextlib.suppress(OSError), self.path.open("rb") as f:
            f.seek(self._offset)
            data = f.read(size - self._offset)
            self._offset += len(data)
            records, self._rest, skipped = split_records(self._rest + data)
            self.skipped += skipped
            for r in records:
                self.deliver(r)

    def _run(self) -> None:
        while not self._stop.wait(self.poll_s):
            self._read()

    def stop(self) -> None:
        """Stop following, after delivering every whole record written so far (what is left of
        an unfinished one counts as skipped)."""
        self._stop.set()
        self._thread.join(5.0)
        if not self._thread.is_alive():  # else its own last read is still running
            self._read()
        self.skipped += len(self._rest)
        self._rest = b""
