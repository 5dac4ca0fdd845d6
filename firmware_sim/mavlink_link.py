"""The command computer's MAVLink 2 endpoint (pymavlink): the vehicle a ground station talks to.

It acts on the vehicle through the command computer (`command_computer.CommandComputer`: arm,
disarm, commands, the fin controller's parameters, all sent to it as CAN frames) and reports
what the bus shows of the fin controller. Its concerns, one module each: the wire
(`mavlink_wire`: constants, keys, endpoints, datagrams), the parameters (`mavlink_params`), the
telemetry (`mavlink_telemetry`); here the input side.

Polled once per control period, before the SYNC (`poll`: commands in) and after the fin
controller answered (`telemetry`:
HEARTBEAT at 1 Hz with MAV_TYPE_SUBMARINE and the state in base_mode/custom_mode/system_status
(CRITICAL in FAILSAFE and while an operator failsafe holds an armed vehicle, as ArduSub);
SYS_STATUS (sensors, fin outputs and pilot input present/enabled/healthy, a healthy GEOFENCE
bit, rejections in errors_comm, the pilot-input and ground-station holds in errors_count1/2);
ATTITUDE (yaw −π…π); VFR_HUD; SERVO_OUTPUT_RAW for the fins; NAMED_VALUE_FLOAT for commanded and
measured outputs; STATUSTEXT at every state change and failsafe (over 50 characters in MAVLink
2 chunks); SYSTEM_TIME; HOME_POSITION (the start point) when asked or at its interval; the
PARAM protocol for the firmware's parameters, each with a type, a range and a unit, held as
what the vehicle can hold and read back as that).

Commands (pilot input: each refreshes the pilot-input failsafe; a HEARTBEAT refreshes only the
ground-station failsafe): MANUAL_CONTROL (r axis → bearing-rate command, z axis 0…1000 with 500
neutral → depth-axis command, ArduSub's convention: z above 500 is up, i.e. negative ż, or
for r-theta positive θ (bow up), so a stick up climbs with either controller; a deadzone and the
full-scale values are parameters), RC_CHANNELS_OVERRIDE with ArduSub's channel
map (4 yaw, 3 throttle), SET_POSITION_TARGET_LOCAL_NED with only vz and yaw_rate selected;
COMMAND_LONG and COMMAND_INT (ARM_DISARM, DO_SET_MODE, REQUEST_MESSAGE, SET_MESSAGE_INTERVAL
and GET_MESSAGE_INTERVAL per message id, GET_HOME_POSITION, REQUEST_AUTOPILOT_CAPABILITIES,
REQUEST_PROTOCOL_VERSION, INJECT_FAILURE) answered by COMMAND_ACK; legacy SET_MODE answered as
ArduPilot answers it (a COMMAND_ACK whose command is 11). What
QGroundControl asks at connect is answered: AUTOPILOT_VERSION with the capabilities this
vehicle has, PROTOCOL_VERSION, empty mission/fence/rally lists (MISSION_COUNT 0),
REQUEST_DATA_STREAM, TIMESYNC. Commands beyond the envelope (LIM_* parameters) are clamped; the
first clamp of each kind is reported by STATUSTEXT and every one is counted; a non-finite value
never reaches the firmware.

Who may talk: an outgoing UDP socket to a loopback ground station is bound to loopback; an
endpoint beyond loopback needs a signing key (or `insecure`); datagrams from another address
than the ground station's (the udpout peer, or for udpin the first that sent a heartbeat) are
dropped and counted (`wrong_peer`); only the ground-station system (255) may command; with a
signing key, unsigned or wrongly signed packets and replays are rejected (pymavlink's signing)
and counted once (`signature_rejected`). In a lockstep session the endpoint is the vehicle's end
of an in-process pipe (`mavlink_pipe`) to the session's own player: nothing beyond the process.
What it sends is packed by code compiled per message (`mavlink_packets`; signed packets by
pymavlink), what it reads parsed by it where a datagram is one plain packet (`parse_datagram`).

Every packet in and out is written to a tlog when one is given (flushed each second of simulated
time at most once a wall-clock second, so another process can follow it within a second) and
handed to a `monitor` (the telemetry tap) as the same tlog record,
stamped with the wall clock or, in lockstep (`epoch_s`), with the epoch plus simulated time.
SYS_STATUS.errors_comm carries the number of packets the link rejected (`LINK_REJECTIONS`), so a
listener sees the rejections, not just the packets that got through.

Floats exist here only at the edge: a command in SI units becomes raw counts of the output
signals (what the integer firmware consumes); measured counts become SI for telemetry.
"""

from __future__ import annotations

import math
import os
import socket
import struct
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar

from finhil.defaults import PSI_ZDOT

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.bus.codec import layouts
from finhil.firmware_sim.mavlink_packets import Sender
from finhil.firmware_sim.mavlink_params import (  # noqa: F401 — the link's names, in one place
    DEPTH_UNIT,
    LIM_DEPTH_DEFAULT,
    LIM_RATE_MAX,
    LinkParams,
    ParamSpec,
    ParamTable,
)
from finhil.firmware_sim.mavlink_pipe import PipeEnd
from finhil.firmware_sim.mavlink_telemetry import Telemetry
from finhil.firmware_sim.mavlink_wire import (  # noqa: F401 — the link's names, in one place
    ACC_BITS,
    CAPABILITIES,
    FIXED_1HZ_IDS,
    GCS_SYSID,
    INTERVAL_MAX_S,
    LINK_REJECTIONS,
    MANUAL_MODE,
    MSG_ID_PROTOCOL_VERSION,
    ON_REQUEST_IDS,
    PARAM_REJECTIONS,
    PERIODIC_IDS,
    POS_BITS,
    RC_IGNORE,
    RC_MAX,
    RC_MIN,
    RC_NEUTRAL,
    RC_THROTTLE,
    RC_YAW,
    VZ_BIT,
    YAW_BIT,
    YAWRATE_BIT,
    Datagram,
    LinkSecurityError,
    MAVLink_protocol_version_message,
    _loopback,
    check_endpoint,
    load_key,
    parse_datagram,
    setpoint_usable,
)

_STAMP = struct.Struct(">Q").pack  # a tlog record's time: µs since the Unix epoch, big-endian


def set_mode_result(base_mode: float, custom_mode: float) -> int:
    """DO_SET_MODE's and SET_MODE's answer, as ArduPilot's common mode handling gives it: with
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ArduSub's MANUAL (19, this vehicle's one mode) ACCEPTED
    and any other custom mode FAILED (ArduPilot's answer for a mode the vehicle cannot enter);
    without the flag DENIED (no MAV_MODE maps to a custom mode). Non-finite: DENIED."""
    if not (math.isfinite(base_mode) and math.isfinite(custom_mode)):
        return mav.MAV_RESULT_DENIED
    if not int(base_mode) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return mav.MAV_RESULT_DENIED
    return mav.MAV_RESULT_ACCEPTED if custom_mode == MANUAL_MODE else mav.MAV_RESULT_FAILED


class MavlinkVehicle(ParamTable, Telemetry):
    """The vehicle side of the operator link."""

    def __init__(self, cc, endpoint: str | PipeEnd = "udpout:127.0.0.1:14550", *,
                 sysid: int = 1, compid: int = 1, gcs_sysid: int = GCS_SYSID,
                 key: bytes | None = None, insecure: bool = False,
                 tlog: str | Path | None = None,
                 rate_hz: int, controller: str,
                 telemetry_every: int = 2, system_time_every: int = 1,
                 epoch_s: float | None = None,
                 monitor: Callable[[bytes], None] | None = None,
                 failure_injection: bool = False, injector=None) -> None:
        if isinstance(endpoint, str):
            check_endpoint(endpoint, signed=key is not None, insecure=insecure)
        self.cc = cc  # the command computer (command_computer.CommandComputer)
        # faults injected live (MAV_CMD_INJECT_FAILURE): off unless enabled, as PX4's
        # SYS_FAILURE_EN; `injector` (tools.session.live_faults.LiveFaults) puts them on the
        # plant, None where the plant is out of reach (answered UNSUPPORTED)
        self.failure_injection = bool(failure_injection)
        self.injector = injector
        self.sysid, self.compid, self.gcs = sysid, compid, gcs_sysid
        self.rate_hz = rate_hz
        self.controller = controller
        # ATTITUDE, VFR_HUD, SERVO_OUTPUT_RAW and NAMED_VALUE_FLOAT every this many periods
        # (2: 5 Hz); HEARTBEAT and SYS_STATUS at 1 Hz; SYSTEM_TIME every period
        self.telemetry_every = max(1, int(telemetry_every))
        # SYSTEM_TIME every this many periods (1: every period, what a ground station pacing
        # itself on the vehicle's clock needs; lockstep runs, whose player counts periods, less)
        self.system_time_every = max(1, int(system_time_every))
        # each message's own interval in periods (SET_MESSAGE_INTERVAL), over those defaults
        self.intervals: dict[int, int] = {}
        self.home_depth_m: float | None = None  # the start point's depth (HOME_POSITION)
        # the time the tlog and SYSTEM_TIME carry: the wall clock (None), or in lockstep this
        # epoch (Unix s) plus the simulated time of the period (`tick / rate_hz`)
        self.epoch_s = epoch_s
        self.p = LinkParams(lim_depth=LIM_DEPTH_DEFAULT.get(controller, LinkParams.lim_depth))
        self.p.pilot_timeout_s = cc.pilot_timeout / rate_hz
        self.p.gcs_timeout_s = cc.gcs_timeout / rate_hz
        # the commanded outputs' names in NAMED_VALUE_FLOAT (with _cmd: the command)
        self._names = (cc.image.output_names if cc.image is not None
                       else ("output0", "output1"))
        self._cmd_names = tuple(f"{n}_cmd".encode() for n in self._names)
        self._inbox = None  # an in-process pipe's inbox (nothing to read: nothing to do)
        if isinstance(endpoint, PipeEnd):  # in this process (mavlink_pipe): no sockets
            self.conn = endpoint.speak_as(sysid, compid)
            self._peer, self._inbox = None, endpoint.inbox
        else:
            self.conn = mavutil.mavlink_connection(endpoint, source_system=sysid,
                                                   source_component=compid,
                                                   dialect="ardupilotmega", autoreconnect=True)
            self._peer = self._bind(endpoint)
        self.conn.mav.WIRE_PROTOCOL_VERSION = "2.0"
        self._gcs_heard = False  # a ground-station heartbeat passed every check
        self.signed = key is not None
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True,
                                    allow_unsigned_callback=lambda *_: False)
            self._guard_stream_timestamps()
        self.tlog = open(tlog, "ab") if tlog else None  # noqa: SIM115 — closed in close()
        self._stamp_tick, self._stamp = -1, b""  # the last tlog record's time, and its tick
        # every packet in and out, as a tlog record: the tlog file, the telemetry tap
        self._sinks: list[Callable[[bytes], object]] = [self.tlog.write] if self.tlog else []
        if monitor is not None:
            self._sinks.append(monitor)
        self._monitor = monitor
        # in a lockstep session the command computer polls before SYNC, but what it reads
        # belongs to that SYNC's period: the poll's records reach the monitor when the session
        # calls `release_records` after SYNC (the tlog gets them at once)
        self.defer_poll_records = False
        self._held: list[bytes] = []
        if self._sinks:
            self.conn.mav.set_send_callback(self._log_sent)
        # what the vehicle sends, packed by code compiled per message (mavlink_packets;
        # signed packets by pymavlink, through the send callback)
        self.tx = Sender(self.conn.mav, on_packet=self._log if self._sinks else None)
        self.counts: Counter[str] = Counter()
        self.clamp_reported: set[str] = set()
        self.tick = 0
        self._events_sent = 0
        self._cmd_si = [0.0, 0.0]
        self._cmd_reported: list[float] | None = None  # the commanded values last sent
        img = cc.image
        self._lsb = [o.lsb for o in img.outputs] if img is not None else [1.0, 1.0]
        self._speed = img.design_point.speed_mps if img is not None else 0.0
        self._fin_lsb = img.fin_status_lsb if img is not None else 0.0
        self._lays = layouts()
        self._specs = self._param_specs()
        self._announce()
        cc.link = self  # the command computer polls it before each SYNC

    # ------------------------------------------------------------------ who may talk
    def _bind(self, endpoint: str) -> tuple[str, int] | None:
        """Bind an outgoing UDP socket to loopback when its ground station is on loopback
        (pymavlink leaves it to the kernel: 0.0.0.0); the peer packets may come from (None: an
        incoming endpoint, which takes the first ground station that speaks and keeps it)."""
        kind, _, rest = endpoint.partition(":")
        if kind != "udpout" or not hasattr(self.conn, "port"):
            return None
        host, _, port = rest.rpartition(":")
        ip = socket.gethostbyname(host)
        self.conn.port.bind(("127.0.0.1" if _loopback(ip) else "0.0.0.0", 0))
        return (ip, int(port))

    def _datagrams(self, budget: int):
        """The datagrams that arrived (at most `budget`), each from the ground station's
        address; others are dropped and counted (`wrong_peer`)."""
        port = getattr(self.conn, "port", None)
        if not isinstance(port, socket.socket) or port.type != socket.SOCK_DGRAM:
            for _ in range(budget):  # another kind of endpoint: pymavlink reads it
                data = self.conn.recv()
                if not data:
                    return
                yield data
            return
        for _ in range(budget):
            try:
                data, addr = port.recvfrom(65535)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return
            except OSError:
                return
            if self._peer is not None and addr[:2] != self._peer:
                self.counts["wrong_peer"] += 1
                continue
            yield data
            if self._peer is None and self._gcs_heard:
                # an incoming endpoint: the first ground station heard is the one
                self._peer = addr[:2]
                if getattr(self.conn, "udp_server", False):
                    self.conn.clients = {self._peer}
                    self.conn.clients_last_alive[self._peer] = math.inf


    def _guard_stream_timestamps(self) -> None:
        """pymavlink's check_signature stores a packet's timestamp for its stream before it
        compares the signature: keep the stream timestamps of packets whose signature fails
        (else one forged packet with a future timestamp locks the operator out)."""
        mv = self.conn.mav
        check = mv.check_signature

        def checked(msgbuf, src_system, src_component) -> bool:
            saved = dict(mv.signing.stream_timestamps)
            if check(msgbuf, src_system, src_component):
                return True
            mv.signing.stream_timestamps = saved
            return False
        mv.check_signature = checked

    # ------------------------------------------------------------------ input
    def poll(self, tick: int, budget: int = 5000) -> None:
        """Handle every packet that has arrived (at most `budget`), before the step."""
        self.tick = tick
        if self._inbox is not None and not self._inbox:  # an in-process pipe, empty
            if self.signed:
                self._sign_counts()
            return
        mv = self.conn.mav
        sinks = self._sinks
        if self.defer_poll_records and self._monitor is not None:  # the monitor's, held back
            self._sinks = [self._held.append if s is self._monitor else s for s in sinks]
        try:
            for data in self._datagrams(budget):
                d = parse_datagram(mv, data)
                self.counts["malformed"] += d.malformed
                self.counts["truncated"] += d.truncated
                for m in d.msgs:
                    self._handle(m)
        finally:
            if self._sinks:  # (not closed meanwhile)
                self._sinks = sinks
        self._sign_counts()

    def _sign_counts(self) -> None:
        if self.signed:
            s = self.conn.mav.signing
            self.counts["unsigned_rejected"] = s.reject_count - s.badsig_count
            self.counts["bad_signature"] = s.badsig_count
            self.counts["signature_rejected"] = s.reject_count

    def _handle(self, m) -> None:
        t = m.get_type()
        if self._sinks and t != "BAD_DATA":
            self._log(m.get_msgbuf())
        if t == "BAD_DATA":
            # a signature failure is counted once, as signature_rejected (pymavlink's count)
            if getattr(m, "reason", "") != "Invalid signature":
                self.counts["malformed"] += 1
            return
        self.counts[f"rx_{t}"] += 1
        if m.get_srcSystem() != self.gcs:
            self.counts["wrong_source"] += 1
            return
        target = m.target if t == "MANUAL_CONTROL" else getattr(m, "target_system", None)
        if target is not None and target not in (0, self.sysid):
            self.counts["wrong_target"] += 1
            return
        comp = getattr(m, "target_component", None)
        if comp is not None and t != "MANUAL_CONTROL" and comp not in (0, self.compid):
            self.counts["wrong_target"] += 1
            return
        handler = self._HANDLERS.get(t)
        if handler is not None:
            handler(self, m)

    def _on_heartbeat(self, m) -> None:
        if m.type == mav.MAV_TYPE_GCS or m.autopilot == mav.MAV_AUTOPILOT_INVALID:
            self._gcs_heard = True
            self.cc.gcs_heartbeat(self.tick)  # keeps the GCS failsafe off; commands nothing

    def _on_manual_control(self, m) -> None:
        fs_r = self.p.js_rate_fs_deg_s
        r = self._dead(m.r / 1000.0)
        z = self._dead((m.z - 500) / 500.0)
        if m.z < 0 or m.z > 1000 or abs(m.r) > 1000:
            self._clamp("joystick axis beyond its range")
        rate = math.radians(max(-1.0, min(1.0, r)) * fs_r)
        self._command(rate, self._depth_axis(max(-1.0, min(1.0, z))))  # z above 500: up

    def _on_rc_override(self, m) -> None:
        """RC_CHANNELS_OVERRIDE as ArduSub maps it: channel 4 (yaw) the bearing rate, channel 3
        (throttle, above 1500 up) the depth axis; a channel at 0 or 65535 keeps its value."""
        raw = {RC_YAW: m.chan4_raw, RC_THROTTLE: m.chan3_raw}
        if all(v in RC_IGNORE for v in raw.values()):
            return  # no axis of ours: not pilot input for this vehicle
        cur = self._cmd_si
        span = (RC_MAX - RC_MIN) / 2

        def axis(v: int) -> float:
            if not RC_MIN <= v <= RC_MAX:
                self._clamp("RC channel beyond 1100...1900")
            return max(-1.0, min(1.0, self._dead((v - RC_NEUTRAL) / span)))
        yaw, thr = raw[RC_YAW], raw[RC_THROTTLE]
        rate = cur[0] if yaw in RC_IGNORE else math.radians(axis(yaw) * self.p.js_rate_fs_deg_s)
        depth = cur[1] if thr in RC_IGNORE else self._depth_axis(axis(thr))
        self._command(rate, depth)

    def _depth_axis(self, up: float) -> float:
        """The depth-axis command of a stick deflected `up` (−1…1, +1 full up, i.e. climb):
        ż = −up·JS_DEPTH_FS m/s (ψ̇–ż; ż > 0 dives) or, for r-theta, θ = +up·JS_DEPTH_FS
        degrees, in radians (θ > 0 is bow up, which climbs). Both climb for a stick up."""
        fs = self.p.js_depth_fs
        return -up * fs if self.controller == PSI_ZDOT else math.radians(up * fs)

    def _on_setpoint(self, m) -> None:
        mask = m.type_mask
        if not setpoint_usable(mask):
            self.counts["setpoint_unsupported"] += 1
            return
        rate = self._cmd_si[0] if mask & YAWRATE_BIT else m.yaw_rate
        if mask & VZ_BIT:
            depth = self._cmd_si[1]
        elif not math.isfinite(m.vz):
            depth = m.vz  # refused by _command
        elif self.controller == PSI_ZDOT:
            depth = m.vz
        else:  # r-theta: the depth rate as the pitch that gives it at the design speed
            depth = -math.asin(max(-1.0, min(1.0, m.vz / self._speed)))
        self._command(rate, depth)

    def _on_mission_request_list(self, m) -> None:
        """No missions, fence or rally points on this vehicle: an empty list of each."""
        self.tx.mission_count_send(m.get_srcSystem(), m.get_srcComponent(), 0,
                                         m.mission_type)

    def _on_mission_upload(self, m) -> None:
        """MISSION_COUNT (an upload) or items: this vehicle flies no missions."""
        if getattr(m, "count", 1) == 0:
            result = mav.MAV_MISSION_ACCEPTED
        else:
            result = mav.MAV_MISSION_UNSUPPORTED
        self.tx.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(), result,
                                       m.mission_type)

    def _on_mission_request(self, m) -> None:
        self.tx.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(),
                                       mav.MAV_MISSION_INVALID_SEQUENCE, m.mission_type)

    def _on_mission_clear_all(self, m) -> None:
        self.tx.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(),
                                       mav.MAV_MISSION_ACCEPTED, m.mission_type)

    def _on_request_data_stream(self, m) -> None:
        """The rate of the periodic telemetry (no reply in MAVLink: the stream is the answer);
        a stop request is ignored (the vehicle's telemetry is its failsafe's witness)."""
        if m.start_stop and m.req_message_rate > 0:
            self.telemetry_every = max(1, round(self.rate_hz / m.req_message_rate))

    def _on_timesync(self, m) -> None:
        if m.tc1 == 0:  # a request: answer with our time, its timestamp mirrored
            self.tx.timesync_send(int(self._now_s() * 1e9), m.ts1)

    def _on_command_long(self, m) -> None:
        self._command_long(m, m.param1, m.param2, m.param3, m.param4)

    def _on_command_int(self, m) -> None:
        """COMMAND_INT as COMMAND_LONG (x, y, z are its params 5-7)."""
        self._command_long(m, m.param1, m.param2, m.param3, m.param4)

    def _dead(self, x: float) -> float:
        dz = self.p.js_deadzone
        if abs(x) <= dz:
            return 0.0
        return math.copysign((abs(x) - dz) / (1.0 - dz), x)

    def _command(self, rate: float, depth: float) -> None:
        if not (math.isfinite(rate) and math.isfinite(depth)):
            self.counts["non_finite"] += 1
            return
        lim_r = math.radians(self.p.lim_rate_deg_s)
        lim_d = self.p.lim_depth if self.controller == PSI_ZDOT else math.radians(
            self.p.lim_depth)
        if abs(rate) > lim_r:
            rate = math.copysign(lim_r, rate)
            self._clamp("bearing-rate command clamped to the envelope")
        if abs(depth) > lim_d:
            depth = math.copysign(lim_d, depth)
            self._clamp("depth command clamped to the envelope")
        if self.cc.set_command(self._counts([rate, depth]), self.tick):
            self._cmd_si = [rate, depth]
        else:
            self.counts["held_gcs_lost"] += 1

    def _counts(self, si: list[float]) -> tuple[int, int]:
        return round(si[0] / self._lsb[0]), round(si[1] / self._lsb[1])

    def _clamp(self, why: str) -> None:
        self.counts["clamped"] += 1
        if why not in self.clamp_reported:
            self.clamp_reported.add(why)
            self._text(mav.MAV_SEVERITY_WARNING, why)

    def _command_long(self, m, p1: float, p2: float, p3: float, p4: float) -> None:
        cmd = m.command
        result = mav.MAV_RESULT_UNSUPPORTED
        src, comp = m.get_srcSystem(), m.get_srcComponent()
        after = None  # what to send after the ACK
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM and p1 not in (0.0, 1.0):
            self.counts["out_of_range"] += 1
            result = mav.MAV_RESULT_DENIED
        elif cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            ok = self.cc.arm(self.tick) if p1 == 1.0 else self.cc.disarm(self.tick)
            result = mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_DENIED
            if ok and p1 == 1.0:
                # arming starts from a zero command: what the pilot held before is stale
                self._cmd_si = [0.0, 0.0]
                self.cc.set_command((0, 0), self.tick)
        elif cmd == mav.MAV_CMD_DO_SET_MODE:
            result = set_mode_result(p1, p2)
        elif cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES and p1 == 1.0:
            result, after = mav.MAV_RESULT_ACCEPTED, self._autopilot_version
        elif cmd == mav.MAV_CMD_REQUEST_PROTOCOL_VERSION and p1 == 1.0:
            result, after = mav.MAV_RESULT_ACCEPTED, self._protocol_version
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            result, after = self._one_message(p1)
        elif cmd == mav.MAV_CMD_GET_HOME_POSITION:
            result, after = self._one_message(mav.MAVLINK_MSG_ID_HOME_POSITION)
        elif cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(p1, p2)
        elif cmd == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            result, after = self._get_interval(p1)
        elif cmd == mav.MAV_CMD_INJECT_FAILURE or (
                cmd == mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and p1 == 1.0):
            result = self._inject(cmd, m, p1, p2, p3, p4)
        else:
            self.counts["command_unsupported"] += 1
        self.tx.command_ack_send(cmd, result, 0, 0, src, comp)
        if after is not None:
            after()

    def _inject(self, cmd: int, m, p1: float, p2: float, p3: float, p4: float) -> int:
        """A failure on purpose: DENIED unless SYS_FAILURE_EN, UNSUPPORTED where the plant is
        out of reach, DENIED for a unit, type or value that does not apply; each counted."""
        if not self.failure_injection:
            self.counts["inject_denied"] += 1
            return mav.MAV_RESULT_DENIED
        if self.injector is None:
            self.counts["inject_unsupported"] += 1
            return mav.MAV_RESULT_UNSUPPORTED
        try:
            if cmd == mav.MAV_CMD_INJECT_FAILURE:
                p5 = float(getattr(m, "param5", getattr(m, "x", 0.0)) or 0.0)
                text = self.injector.inject(p1, p2, p3, p4, p5)
            else:
                text = self.injector.reset_firmware()
        except ValueError as exc:
            self.counts["inject_invalid"] += 1
            self._text(mav.MAV_SEVERITY_WARNING, f"failure refused: {exc}")
            return mav.MAV_RESULT_DENIED
        self.counts["inject_accepted"] += 1
        self._text(mav.MAV_SEVERITY_WARNING, text)
        return mav.MAV_RESULT_ACCEPTED

    def _one_message(self, msg_id: float) -> tuple[int, Callable[[], None] | None]:
        """MAV_CMD_REQUEST_MESSAGE: the result and the message to send once after the ACK
        (UNSUPPORTED: not one this vehicle has; FAILED: HOME_POSITION before the sensors gave
        the start point, ArduPilot's answer before its home is set)."""
        none = mav.MAV_RESULT_UNSUPPORTED, None
        if not math.isfinite(msg_id) or msg_id != int(msg_id):
            return none
        mid = int(msg_id)
        if mid == mav.MAVLINK_MSG_ID_HOME_POSITION and self.home_depth_m is None:
            self._note_home()
            if self.home_depth_m is None:
                return mav.MAV_RESULT_FAILED, None
        once = {mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
                MSG_ID_PROTOCOL_VERSION: self._protocol_version,
                mav.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
                mav.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
                mav.MAVLINK_MSG_ID_SYSTEM_TIME: lambda: self._system_time(self.tick),
                mav.MAVLINK_MSG_ID_HOME_POSITION: self._home_position}
        if mid in PERIODIC_IDS:
            return mav.MAV_RESULT_ACCEPTED, lambda: self._periodic(self.tick, (mid,))
        send = once.get(mid)
        return none if send is None else (mav.MAV_RESULT_ACCEPTED, send)

    def _set_interval(self, msg_id: float, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: one message's interval, rounded to a whole number of
        control periods (at most INTERVAL_MAX_S; 0: back to its default). HEARTBEAT and
        SYS_STATUS stay at 1 Hz; only HOME_POSITION's stream may be stopped (-1: the
        others witness the failsafes); a message this vehicle does not send is UNSUPPORTED."""
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            self.counts["non_finite"] += 1
            return mav.MAV_RESULT_DENIED
        mid = int(msg_id)
        if mid in FIXED_1HZ_IDS:
            return (mav.MAV_RESULT_ACCEPTED if interval_us in (0, 1e6)
                    else mav.MAV_RESULT_DENIED)
        if mid != msg_id or self.interval_periods(mid) is None:
            return mav.MAV_RESULT_UNSUPPORTED
        if interval_us == 0:  # the default
            self.intervals.pop(mid, None)
        elif interval_us > 0:
            self.intervals[mid] = max(1, min(round(INTERVAL_MAX_S * self.rate_hz),
                                             round(interval_us * 1e-6 * self.rate_hz)))
        elif interval_us == -1 and mid in ON_REQUEST_IDS:
            self.intervals[mid] = 0
        else:  # -1 for telemetry the vehicle keeps sending, or another negative value
            return mav.MAV_RESULT_DENIED
        return mav.MAV_RESULT_ACCEPTED

    def _get_interval(self, msg_id: float) -> tuple[int, Callable[[], None] | None]:
        """MAV_CMD_GET_MESSAGE_INTERVAL: MESSAGE_INTERVAL with the interval in force (µs; -1:
        not streamed; 0: not a message this vehicle sends, with the ACK UNSUPPORTED)."""
        mid = int(msg_id) if math.isfinite(msg_id) and msg_id == int(msg_id) else None
        n = self.interval_periods(mid) if mid is not None and 0 <= mid <= 0xFFFF else None
        if n is None:
            if mid is None or not 0 <= mid <= 0xFFFF:
                self.counts["out_of_range"] += 1
                return mav.MAV_RESULT_DENIED, None
            return mav.MAV_RESULT_UNSUPPORTED, lambda: self.tx.message_interval_send(mid, 0)
        us = round(n * 1e6 / self.rate_hz) if n else -1
        return mav.MAV_RESULT_ACCEPTED, lambda: self.tx.message_interval_send(mid, us)

    def _on_set_mode(self, m) -> None:
        """Legacy SET_MODE (message 11) as ArduPilot takes it: the same modes and results as
        DO_SET_MODE, answered by a COMMAND_ACK whose command is 11, the message's id (what
        ArduPilot sends, and what pymavlink scripts for ArduSub wait for)."""
        result = set_mode_result(float(m.base_mode), float(m.custom_mode))
        self.tx.command_ack_send(mav.MAVLINK_MSG_ID_SET_MODE, result, 0, 0,
                                 m.get_srcSystem(), m.get_srcComponent())

    # ------------------------------------------------------------------ tlog
    def _log(self, buf: bytes | bytearray) -> None:
        if self._stamp_tick != self.tick or self.epoch_s is None:  # lockstep: one per period
            self._stamp_tick = self.tick
            self._stamp = _STAMP(int(self._now_s() * 1e6))
        record = self._stamp + buf  # bytes
        for sink in self._sinks:
            sink(record)

    def _log_sent(self, msg, *args) -> None:
        self._log(msg.get_msgbuf())

    def release_records(self) -> None:
        """Hand the monitor the records the last poll held back (`defer_poll_records`)."""
        if not self._held:
            return
        held, self._held = self._held, []
        for record in held:
            self._monitor(record)

    def close(self) -> None:
        self._sinks = []
        if self.tlog is not None:
            self.tlog.close()
        self.conn.close()

    _HANDLERS: ClassVar[dict[str, Callable]] = {
        "HEARTBEAT": _on_heartbeat, "MANUAL_CONTROL": _on_manual_control,
        "RC_CHANNELS_OVERRIDE": _on_rc_override, "SET_POSITION_TARGET_LOCAL_NED": _on_setpoint,
        "COMMAND_LONG": _on_command_long, "COMMAND_INT": _on_command_int,
        "PARAM_REQUEST_LIST": ParamTable._on_param_request_list,
        "PARAM_REQUEST_READ": ParamTable._on_param_request_read,
        "PARAM_SET": ParamTable._on_param_set,
        "MISSION_REQUEST_LIST": _on_mission_request_list, "MISSION_COUNT": _on_mission_upload,
        "MISSION_REQUEST_INT": _on_mission_request, "MISSION_REQUEST": _on_mission_request,
        "MISSION_CLEAR_ALL": _on_mission_clear_all,
        "REQUEST_DATA_STREAM": _on_request_data_stream, "TIMESYNC": _on_timesync,
        "SET_MODE": _on_set_mode,
    }
