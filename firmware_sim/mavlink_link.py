"""The firmware's MAVLink 2 endpoint (pymavlink): the vehicle a ground station talks to.

Polled once per control period, before the step (`poll`: commands in) and after it (`telemetry`:
HEARTBEAT at 1 Hz with MAV_TYPE_SUBMARINE and the state in base_mode/custom_mode/system_status
(CRITICAL in FAILSAFE and while an operator failsafe holds an armed vehicle, as ArduSub);
SYS_STATUS (sensors, fin outputs and pilot input present/enabled/healthy, a healthy GEOFENCE
bit, rejections in errors_comm, the pilot-input and ground-station holds in errors_count1/2);
ATTITUDE (yaw −π…π); VFR_HUD; SERVO_OUTPUT_RAW for the fins; NAMED_VALUE_FLOAT for commanded and
measured outputs; STATUSTEXT at every state change and failsafe; SYSTEM_TIME; the PARAM
protocol for the firmware's parameters, each with a type, a range and a unit).

Commands (pilot input: each refreshes the pilot-input failsafe; a HEARTBEAT refreshes only the
ground-station failsafe): MANUAL_CONTROL (r axis → bearing-rate command, z axis 0…1000 with 500
neutral → depth-rate command, ArduSub's convention: z above 500 is up, i.e. negative ż; a
deadzone and the full-scale values are parameters), RC_CHANNELS_OVERRIDE with ArduSub's channel
map (4 yaw, 3 throttle), SET_POSITION_TARGET_LOCAL_NED with only vz and yaw_rate selected;
COMMAND_LONG and COMMAND_INT (ARM_DISARM, DO_SET_MODE, REQUEST_MESSAGE, SET_MESSAGE_INTERVAL,
REQUEST_AUTOPILOT_CAPABILITIES, REQUEST_PROTOCOL_VERSION) answered by COMMAND_ACK. What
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
and counted once (`signature_rejected`).

Every packet in and out is written to a tlog when one is given (flushed every second, so another
process can follow it) and handed to a `monitor` (the telemetry tap) as the same tlog record,
stamped with the wall clock or, in lockstep (`epoch_s`), with the epoch plus simulated time.
SYS_STATUS.errors_comm carries the number of packets the link rejected (`LINK_REJECTIONS`), so a
listener sees the rejections, not just the packets that got through.

Floats exist here only at the edge: a command in SI units becomes raw counts of the output
signals (what the integer firmware consumes); measured counts become SI for telemetry.
"""

from __future__ import annotations

import ipaddress
import math
import os
import socket
import struct
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.bus.codec import layouts
from finhil.firmware_sim.app import Fault, FirmwareApp, State, resolve_timeouts

GCS_SYSID = 255  # the operator's system id: MAVLink's convention for a ground station
MANUAL_MODE = 19  # ArduSub MANUAL: ground stations show it by name for a submarine
STATE_STATUS = {State.BOOT: mav.MAV_STATE_BOOT, State.STANDBY: mav.MAV_STATE_STANDBY,
                State.ACTIVE: mav.MAV_STATE_ACTIVE, State.FAILSAFE: mav.MAV_STATE_CRITICAL}
# SET_POSITION_TARGET_LOCAL_NED type_mask: position, acceleration and yaw must be ignored
POS_BITS, VZ_BIT, ACC_BITS, YAW_BIT, YAWRATE_BIT = 0x007, 0x020, 0x1C0, 0x400, 0x800


def setpoint_usable(mask: int) -> bool:
    """Whether a SET_POSITION_TARGET_LOCAL_NED type_mask asks only for what this vehicle does:
    position, acceleration and yaw ignored, at least one of vz and yaw rate used."""
    return ((mask & POS_BITS) == POS_BITS and (mask & ACC_BITS) == ACC_BITS
            and bool(mask & YAW_BIT) and not (mask & VZ_BIT and mask & YAWRATE_BIT))


# the counts of packets the link refused, summed into SYS_STATUS.errors_comm: each rejected
# packet (or datagram) counts once, under one reason
LINK_REJECTIONS = ("malformed", "truncated", "wrong_peer", "wrong_source", "wrong_target",
                   "non_finite", "setpoint_unsupported", "signature_rejected")
# the counts of PARAM_SETs refused, by reason (each answered by PARAM_VALUE of the old value)
PARAM_REJECTIONS = ("param_unknown", "param_out_of_range", "param_wrong_type",
                    "param_non_finite")

# RC_CHANNELS_OVERRIDE, ArduSub's default channel map (RCMAP_*): 1 pitch, 2 roll, 3 throttle
# (vertical), 4 yaw, 5 forward, 6 lateral; PWM 1100…1900 µs with 1500 neutral; 0 and 65535 leave
# a channel alone
RC_THROTTLE, RC_YAW = 3, 4
RC_MIN, RC_NEUTRAL, RC_MAX = 1100, 1500, 1900
RC_IGNORE = (0, 0xFFFF)

MAVLINK_VERSION = 200  # MAVLink 2 only (PROTOCOL_VERSION min and max)
# AUTOPILOT_VERSION.capabilities: what this vehicle really does (no missions, fence, rally, FTP)
CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
FLIGHT_SW_VERSION = (0 << 24) | (15 << 16) | (0 << 8) | mav.FIRMWARE_VERSION_TYPE_DEV
# SYS_STATUS bits: the sensors the firmware reads (rates, attitude, depth), its fin outputs and
# the pilot's input; GEOFENCE healthy (no fence, never breached: what ArduPilot reports)
SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_AHRS
           | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | mav.MAV_SYS_STATUS_SENSOR_RC_RECEIVER)
SENSOR_BITS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_AHRS
               | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
# the telemetry group whose interval REQUEST_DATA_STREAM / SET_MESSAGE_INTERVAL set
PERIODIC_IDS = (mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_VFR_HUD,
                mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT)
FIXED_1HZ_IDS = (mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_SYS_STATUS)
MSG_ID_PROTOCOL_VERSION = 300


class MAVLink_protocol_version_message(mav.MAVLink_message):  # noqa: N801 — pymavlink's naming
    """PROTOCOL_VERSION (common.xml id 300), absent from pymavlink 2.4.50's generated dialects:
    QGroundControl asks for it at connect."""

    id = MSG_ID_PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    fieldnames = ("version", "min_version", "max_version", "spec_version_hash",
                  "library_version_hash")
    ordered_fieldnames = fieldnames
    fieldtypes = ("uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t")
    fielddisplays_by_name: ClassVar[dict] = {}
    fieldenums_by_name: ClassVar[dict] = {}
    fieldunits_by_name: ClassVar[dict] = {}
    native_format = bytearray(b"<HHHBB")
    orders = (0, 1, 2, 3, 4)
    lengths = (1, 1, 1, 8, 8)
    array_lengths = (0, 0, 0, 8, 8)
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(self, version, min_version, max_version, spec_version_hash,
                 library_version_hash):
        mav.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field, self._instance_offset = None, -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = list(spec_version_hash)
        self.library_version_hash = list(library_version_hash)

    def pack(self, mv, force_mavlink1: bool = False) -> bytes:
        return self._pack(mv, self.crc_extra, self.unpacker.pack(
            self.version, self.min_version, self.max_version, *self.spec_version_hash,
            *self.library_version_hash), force_mavlink1=force_mavlink1)


mav.mavlink_map.setdefault(MSG_ID_PROTOCOL_VERSION, MAVLink_protocol_version_message)


def load_key(path: str | Path) -> bytes:
    """A signing key file: the 32-byte secret as 64 hexadecimal characters."""
    text = Path(path).read_text().strip()
    if len(text) != 64 or any(c not in "0123456789abcdefABCDEF" for c in text):
        raise ValueError(f"{path}: a signing key is 64 hexadecimal characters (32 bytes)")
    return bytes.fromhex(text)


class LinkSecurityError(ValueError):
    """An endpoint beyond loopback without a signing key (and without the insecure flag)."""


def _loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):
        return False


def check_endpoint(endpoint: str, *, signed: bool, insecure: bool = False) -> None:
    """Refuse (LinkSecurityError) a UDP or TCP endpoint beyond loopback unless the link signs
    or `insecure` says so explicitly; a serial port passes (it reaches no network)."""
    kind, _, rest = endpoint.partition(":")
    if kind not in ("udp", "udpin", "udpout", "udpbcast", "tcp", "tcpin"):
        if endpoint.startswith(("/", "COM")) and ":" not in endpoint.split(",")[0][4:]:
            return  # a serial port (a path, or COMn on Windows), with an optional ,baud
        raise LinkSecurityError(f"{endpoint}: not a MAVLink endpoint (udpin:HOST:PORT, "
                                "udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a serial "
                                "port such as /dev/ttyACM0,115200)")
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise LinkSecurityError(f"{endpoint}: the endpoint needs HOST:PORT with a port "
                                "1…65535")
    if (kind == "udpbcast" or not _loopback(host)) and not (signed or insecure):
        raise LinkSecurityError(
            f"{endpoint}: a MAVLink endpoint beyond loopback needs a signing key "
            "(--mavlink-key FILE), or --mavlink-insecure to accept unsigned commands "
            "from the network")


@dataclass
class Datagram:
    """What one datagram (or tlog record) held: its packets, and what was wrong with it."""

    msgs: list
    malformed: bool = False  # the parser raised
    truncated: bool = False  # it ended inside a packet


def parse_datagram(mv: mav.MAVLink, data: bytes | bytearray) -> Datagram:
    """The packets of one UDP datagram through pymavlink's parser `mv` (signature checks
    included when `mv` has a key). A datagram holds whole packets: a packet it cuts off is
    dropped, not joined with the next datagram's bytes (whose first packet it would swallow)."""
    out = Datagram([])
    try:
        out.msgs = mv.parse_buffer(bytearray(data)) or []
    except Exception:  # pymavlink raises on some malformed input; the node goes on
        out.malformed = True
    if mv.buf_len() > 0:
        out.truncated = True
        mv.buf, mv.buf_index = bytearray(), 0
        mv.expected_length = mav.HEADER_LEN_V1 + 2
    return out


# The depth-axis envelope by controller: the thesis's largest command with 20 % margin, so its
# own schedules pass unclipped (Appendix C-1: ż 10 ft/s = 3.048 m/s; Table 5-1: θ 5°).
LIM_DEPTH_DEFAULT = {"psi-zdot": 3.6, "r-theta": 6.0}  # m/s, deg
LIM_RATE_MAX = 3.0  # deg/s: the bearing-rate envelope's widest (Fig 5-6's largest with margin)
DEPTH_UNIT = {"psi-zdot": "m/s", "r-theta": "deg"}


@dataclass
class LinkParams:
    """The operator-side parameters (SI inside; the PARAM protocol shows the units in names)."""

    js_rate_fs_deg_s: float = 3.0  # MANUAL_CONTROL r = ±1000 ↔ ±this bearing rate
    js_depth_fs: float = 3.0  # z = 0/1000 ↔ ±this depth rate (m/s), or pitch (deg) for r-theta
    js_deadzone: float = 0.05  # fraction of full deflection ignored around neutral
    lim_rate_deg_s: float = 3.0  # envelope of the bearing-rate command
    # envelope of the depth-rate (m/s) or pitch (deg) command (the vehicle sets it by its
    # controller)
    lim_depth: float = LIM_DEPTH_DEFAULT["psi-zdot"]
    pilot_timeout_s: float = 3.0  # pilot-input failsafe (ArduSub FS_PILOT_TIMEOUT)
    gcs_timeout_s: float = 5.0  # ground-station failsafe (ArduSub FS_GCS_TIMEOUT)

    @property
    def op_timeout_s(self) -> float:
        """The pilot-input timeout under its former name (FS_OP_TMO_S)."""
        return self.pilot_timeout_s


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its MAVLink type, range (inclusive) and unit; `get` reads it in the
    unit, `put` sets it from a checked value."""

    name: str
    ptype: int  # MAV_PARAM_TYPE_REAL32 or _INT32 (C-cast encoding, as ArduPilot)
    lo: float
    hi: float
    unit: str
    get: Callable[[], float]
    put: Callable[[float], None]
    doc: str = ""

    @property
    def integer(self) -> bool:
        return self.ptype != mav.MAV_PARAM_TYPE_REAL32


def _f32(x: float) -> float:
    """x as float32 would carry it (a range edge the wire can hold exactly)."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


class MavlinkVehicle:
    """The vehicle side of the operator link."""

    def __init__(self, app: FirmwareApp, endpoint: str = "udpout:127.0.0.1:14550", *,
                 sysid: int = 1, compid: int = 1, gcs_sysid: int = GCS_SYSID,
                 key: bytes | None = None, insecure: bool = False,
                 tlog: str | Path | None = None,
                 rate_hz: int, controller: str,
                 telemetry_every: int = 2, system_time_every: int = 1,
                 epoch_s: float | None = None,
                 monitor: Callable[[bytes], None] | None = None,
                 failure_injection: bool = False, injector=None) -> None:
        check_endpoint(endpoint, signed=key is not None, insecure=insecure)
        self.app = app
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
        # the time the tlog and SYSTEM_TIME carry: the wall clock (None), or in lockstep this
        # epoch (Unix s) plus the simulated time of the period (`tick / rate_hz`)
        self.epoch_s = epoch_s
        self.p = LinkParams(lim_depth=LIM_DEPTH_DEFAULT.get(controller, LinkParams.lim_depth))
        resolve_timeouts(app.params, rate_hz)  # an app without an image has not yet
        self.p.pilot_timeout_s = app.params.operator_timeout / rate_hz
        self.p.gcs_timeout_s = app.params.gcs_timeout / rate_hz
        # the commanded outputs' names in NAMED_VALUE_FLOAT (with _cmd: the command)
        self._names = (app.image.output_names if app.image is not None
                       else ("output0", "output1"))
        self.conn = mavutil.mavlink_connection(endpoint, source_system=sysid,
                                               source_component=compid, dialect="ardupilotmega",
                                               autoreconnect=True)
        self.conn.mav.WIRE_PROTOCOL_VERSION = "2.0"
        self._peer = self._bind(endpoint)
        self._gcs_heard = False  # a ground-station heartbeat passed every check
        self.signed = key is not None
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True,
                                    allow_unsigned_callback=lambda *_: False)
            self._guard_stream_timestamps()
        self.tlog = open(tlog, "ab") if tlog else None  # noqa: SIM115 — closed in close()
        # every packet in and out, as a tlog record: the tlog file, the telemetry tap
        self._sinks: list[Callable[[bytes], object]] = [self.tlog.write] if self.tlog else []
        if monitor is not None:
            self._sinks.append(monitor)
        if self._sinks:
            self.conn.mav.set_send_callback(self._log_sent)
        self.counts: Counter[str] = Counter()
        self.clamp_reported: set[str] = set()
        self.tick = 0
        self._events_sent = 0
        self._cmd_si = [0.0, 0.0]
        self._cmd_reported: list[float] | None = None  # the commanded values last sent
        img = app.image
        self._lsb = [o.lsb for o in img.outputs] if img is not None else [1.0, 1.0]
        self._speed = img.design_point.speed_mps if img is not None else 0.0
        self._fin_lsb = img.fin_status_lsb if img is not None else 0.0
        self._lays = layouts()
        self._specs = self._param_specs()
        self._announce()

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

    def _announce(self) -> None:
        """A heartbeat at boot, so a listening ground station learns where the vehicle is."""
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL_MODE,
                                     self._system_status())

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

    # ------------------------------------------------------------------ params
    def _param_specs(self) -> dict[str, ParamSpec]:
        """Every parameter with its type, range and unit (ArduSub's names where it has one)."""
        a, lp, hz = self.app.params, self.p, self.rate_hz
        i32, f32 = mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_REAL32
        depth_max = LIM_DEPTH_DEFAULT.get(self.controller, LinkParams.lim_depth)
        depth_unit = DEPTH_UNIT.get(self.controller, "m/s")
        lsb = self._fin_lsb or 1.0

        def put_pilot(v: float) -> None:
            lp.pilot_timeout_s = v
            a.operator_timeout = max(1, round(v * hz))

        def put_gcs(v: float) -> None:
            lp.gcs_timeout_s = v
            a.gcs_timeout = max(1, round(v * hz))

        specs = [
            ParamSpec("FS_PILOT_TIMEOUT", f32, 0.1, 3.0, "s", lambda: lp.pilot_timeout_s,
                      put_pilot, "no MANUAL_CONTROL, setpoint or RC override: hold"),
            ParamSpec("FS_GCS_TIMEOUT", f32, 1.0, 30.0, "s", lambda: lp.gcs_timeout_s, put_gcs,
                      "no ground-station heartbeat: hold"),
            ParamSpec("FS_SENS_TMO", i32, 1, 50, "periods", lambda: a.sensor_timeout,
                      lambda v: setattr(a, "sensor_timeout", int(v)),
                      "sensor frames stale: FAILSAFE"),
            ParamSpec("FS_HOLD", i32, 0, 100, "periods", lambda: a.failsafe_hold,
                      lambda v: setattr(a, "failsafe_hold", int(v)),
                      "FAILSAFE holds the last good fins this long, then trim"),
            ParamSpec("FS_FOLLOW_N", i32, 1, 1000, "periods", lambda: a.follow_periods,
                      lambda v: setattr(a, "follow_periods", int(v)),
                      "a fin off its command this long: fault"),
            ParamSpec("FS_FOLLOW_DEG", f32, 0.5, 30.0, "deg",
                      lambda: math.degrees((a.follow_tolerance_counts or 0) * self._fin_lsb),
                      lambda v: setattr(a, "follow_tolerance_counts",
                                        max(1, round(math.radians(v) / lsb))),
                      "the gap that counts as not following"),
            ParamSpec("JS_RATE_FS", f32, 0.1, LIM_RATE_MAX, "deg/s",
                      lambda: lp.js_rate_fs_deg_s, lambda v: setattr(lp, "js_rate_fs_deg_s", v),
                      "full joystick/RC yaw deflection"),
            ParamSpec("JS_DEPTH_FS", f32, 0.1, depth_max, depth_unit, lambda: lp.js_depth_fs,
                      lambda v: setattr(lp, "js_depth_fs", v),
                      "full joystick/RC throttle deflection"),
            ParamSpec("JS_DEADZONE", f32, 0.0, 0.5, "fraction", lambda: lp.js_deadzone,
                      lambda v: setattr(lp, "js_deadzone", v), "ignored around neutral"),
            ParamSpec("LIM_RATE", f32, 0.1, LIM_RATE_MAX, "deg/s", lambda: lp.lim_rate_deg_s,
                      lambda v: setattr(lp, "lim_rate_deg_s", v),
                      "bearing-rate envelope (can only be narrowed)"),
            ParamSpec("LIM_DEPTH", f32, 0.1, depth_max, depth_unit, lambda: lp.lim_depth,
                      lambda v: setattr(lp, "lim_depth", v),
                      "depth-rate (pitch for r-theta) envelope (can only be narrowed)"),
            ParamSpec("SYS_FAILURE_EN", i32, 0, 1, "0/1", lambda: int(self.failure_injection),
                      lambda v: setattr(self, "failure_injection", bool(v)),
                      "1: MAV_CMD_INJECT_FAILURE takes effect (a bench; never on a boat)"),
        ]
        return {sp.name: sp for sp in specs}

    def param_specs(self) -> dict[str, ParamSpec]:
        return dict(self._specs)

    def params(self) -> dict[str, float]:
        """Every parameter by its MAVLink name (≤ 16 characters), in the units of the name."""
        return {n: float(sp.get()) for n, sp in self._specs.items()}

    def check_param(self, name: str, value: float,
                    ptype: int | None = None) -> str | None:
        """Why a value cannot be set (a PARAM_REJECTIONS key), or None when it can."""
        sp = self._specs.get(name)
        if sp is None:
            return "param_unknown"
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            return "param_non_finite"
        # its own type, or REAL32: "a number", what MAVProxy and pymavlink send for any
        # parameter of an ArduPilot vehicle (which takes the value by C cast whatever the type)
        if ptype is not None and ptype not in (sp.ptype, mav.MAV_PARAM_TYPE_REAL32):
            return "param_wrong_type"
        if sp.integer and value != math.floor(value):
            return "param_wrong_type"
        if not min(sp.lo, _f32(sp.lo)) <= value <= max(sp.hi, _f32(sp.hi)):
            return "param_out_of_range"
        return None

    def set_param(self, name: str, value: float, ptype: int | None = None) -> bool:
        """Set one parameter; False (and counted by reason) for an unknown name, a value of the
        wrong type, out of range or not finite."""
        why = self.check_param(name, value, ptype)
        if why is not None:
            self.counts[why] += 1
            return False
        self._specs[name].put(float(value))
        return True

    # ------------------------------------------------------------------ input
    def poll(self, tick: int, budget: int = 5000) -> None:
        """Handle every packet that has arrived (at most `budget`), before the step."""
        self.tick = tick
        mv = self.conn.mav
        for data in self._datagrams(budget):
            d = parse_datagram(mv, data)
            self.counts["malformed"] += d.malformed
            self.counts["truncated"] += d.truncated
            for m in d.msgs:
                self._handle(m)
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
            self.app.gcs_heartbeat(self.tick)  # keeps the GCS failsafe off; commands nothing

    def _on_manual_control(self, m) -> None:
        fs_r = self.p.js_rate_fs_deg_s
        r = self._dead(m.r / 1000.0)
        z = self._dead((m.z - 500) / 500.0)
        if m.z < 0 or m.z > 1000 or abs(m.r) > 1000:
            self._clamp("joystick axis beyond its range")
        rate = math.radians(max(-1.0, min(1.0, r)) * fs_r)
        depth = -max(-1.0, min(1.0, z)) * self.p.js_depth_fs  # z above 500: up
        self._command(rate, self._depth_axis(depth))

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
        depth = cur[1] if thr in RC_IGNORE else self._depth_axis(-axis(thr)
                                                                  * self.p.js_depth_fs)
        self._command(rate, depth)

    def _depth_axis(self, depth: float) -> float:
        """The depth-axis value of a stick: m/s (ψ̇–ż) or, for r-theta, degrees as radians."""
        return depth if self.controller == "psi-zdot" else math.radians(depth)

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
        elif self.controller == "psi-zdot":
            depth = m.vz
        else:  # r-theta: the depth rate as the pitch that gives it at the design speed
            depth = -math.asin(max(-1.0, min(1.0, m.vz / self._speed)))
        self._command(rate, depth)

    def _on_param_request_list(self, m) -> None:
        names = list(self._specs)
        for i, n in enumerate(names):
            self._param_value(n, i, len(names))

    def _on_param_request_read(self, m) -> None:
        names = list(self._specs)
        name = m.param_id if m.param_index < 0 else (
            names[m.param_index] if m.param_index < len(names) else "")
        if name in names:
            self._param_value(name, names.index(name), len(names))
        else:
            self.counts["param_unknown"] += 1

    def _on_param_set(self, m) -> None:
        names = list(self._specs)
        if not self.set_param(m.param_id, m.param_value, m.param_type):
            self.counts["param_rejected"] += 1
            self._text(mav.MAV_SEVERITY_WARNING, f"param {m.param_id} rejected")
            if m.param_id not in self._specs:
                return  # nothing to show: the ground station learns from its timeout
        # PARAM_VALUE with the value now in force: the new one, or the unchanged one
        self._param_value(m.param_id, names.index(m.param_id), len(names))

    def _on_mission_request_list(self, m) -> None:
        """No missions, fence or rally points on this vehicle: an empty list of each."""
        self.conn.mav.mission_count_send(m.get_srcSystem(), m.get_srcComponent(), 0,
                                         m.mission_type)

    def _on_mission_upload(self, m) -> None:
        """MISSION_COUNT (an upload) or items: this vehicle flies no missions."""
        if getattr(m, "count", 1) == 0:
            result = mav.MAV_MISSION_ACCEPTED
        else:
            result = mav.MAV_MISSION_UNSUPPORTED
        self.conn.mav.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(), result,
                                       m.mission_type)

    def _on_mission_request(self, m) -> None:
        self.conn.mav.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(),
                                       mav.MAV_MISSION_INVALID_SEQUENCE, m.mission_type)

    def _on_mission_clear_all(self, m) -> None:
        self.conn.mav.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(),
                                       mav.MAV_MISSION_ACCEPTED, m.mission_type)

    def _on_request_data_stream(self, m) -> None:
        """The rate of the periodic telemetry (no reply in MAVLink: the stream is the answer);
        a stop request is ignored (the vehicle's telemetry is its failsafe's witness)."""
        if m.start_stop and m.req_message_rate > 0:
            self.telemetry_every = max(1, round(self.rate_hz / m.req_message_rate))

    def _on_timesync(self, m) -> None:
        if m.tc1 == 0:  # a request: answer with our time, its timestamp mirrored
            self.conn.mav.timesync_send(int(self._now_s() * 1e9), m.ts1)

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
        lim_d = self.p.lim_depth if self.controller == "psi-zdot" else math.radians(
            self.p.lim_depth)
        if abs(rate) > lim_r:
            rate = math.copysign(lim_r, rate)
            self._clamp("bearing-rate command clamped to the envelope")
        if abs(depth) > lim_d:
            depth = math.copysign(lim_d, depth)
            self._clamp("depth command clamped to the envelope")
        if self.app.set_command(self._counts([rate, depth]), self.tick):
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
            ok = self.app.arm(self.tick) if p1 == 1.0 else self.app.disarm(self.tick)
            result = mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_DENIED
            if ok and p1 == 1.0:
                # arming starts from a zero command: what the pilot held before is stale
                self._cmd_si = [0.0, 0.0]
                self.app.set_command((0, 0), self.tick)
        elif cmd == mav.MAV_CMD_DO_SET_MODE:
            result = (mav.MAV_RESULT_ACCEPTED if p2 == MANUAL_MODE
                      else mav.MAV_RESULT_UNSUPPORTED)
        elif cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES and p1 == 1.0:
            result, after = mav.MAV_RESULT_ACCEPTED, self._autopilot_version
        elif cmd == mav.MAV_CMD_REQUEST_PROTOCOL_VERSION and p1 == 1.0:
            result, after = mav.MAV_RESULT_ACCEPTED, self._protocol_version
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            after = self._one_message(p1)
            result = mav.MAV_RESULT_ACCEPTED if after is not None else (
                mav.MAV_RESULT_UNSUPPORTED)
        elif cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(p1, p2)
        elif cmd == mav.MAV_CMD_INJECT_FAILURE or (
                cmd == mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and p1 == 1.0):
            result = self._inject(cmd, m, p1, p2, p3, p4)
        else:
            self.counts["command_unsupported"] += 1
        self.conn.mav.command_ack_send(cmd, result, 0, 0, src, comp)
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
            self._text(mav.MAV_SEVERITY_WARNING, f"failure refused: {exc}"[:50])
            return mav.MAV_RESULT_DENIED
        self.counts["inject_accepted"] += 1
        self._text(mav.MAV_SEVERITY_WARNING, text[:50])
        return mav.MAV_RESULT_ACCEPTED

    def _one_message(self, msg_id: float) -> Callable[[], None] | None:
        """MAV_CMD_REQUEST_MESSAGE: the message to send once (None: not one this vehicle has)."""
        if not math.isfinite(msg_id):
            return None
        once = {mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
                MSG_ID_PROTOCOL_VERSION: self._protocol_version,
                mav.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
                mav.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
                mav.MAVLINK_MSG_ID_SYSTEM_TIME: lambda: self._system_time(self.tick),
                mav.MAVLINK_MSG_ID_ATTITUDE: lambda: self._periodic(self.tick)}
        return once.get(int(msg_id)) if msg_id == int(msg_id) else None

    def _set_interval(self, msg_id: float, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: the periodic group (ATTITUDE, VFR_HUD,
        SERVO_OUTPUT_RAW, NAMED_VALUE_FLOAT) at any multiple of the control period; HEARTBEAT
        and SYS_STATUS stay at 1 Hz; others are not sent."""
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            self.counts["non_finite"] += 1
            return mav.MAV_RESULT_DENIED
        mid = int(msg_id)
        if mid in FIXED_1HZ_IDS:
            return (mav.MAV_RESULT_ACCEPTED if interval_us in (0, 1e6)
                    else mav.MAV_RESULT_DENIED)
        if mid not in PERIODIC_IDS:
            return mav.MAV_RESULT_UNSUPPORTED
        if interval_us == 0:  # the default
            self.telemetry_every = 2
        elif interval_us > 0:
            self.telemetry_every = max(1, round(interval_us * 1e-6 * self.rate_hz))
        else:  # -1: stop; the vehicle's telemetry is not switched off from outside
            return mav.MAV_RESULT_DENIED
        return mav.MAV_RESULT_ACCEPTED

    def _autopilot_version(self) -> None:
        crc = (self.app.image.raw.get("crc32", "") if self.app.image is not None else "")
        custom = list(crc.encode("ascii", "replace")[:8].ljust(8, b"\0"))
        uid = int(crc, 16) if crc and all(c in "0123456789abcdefABCDEF" for c in crc) else 0
        self.conn.mav.autopilot_version_send(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, custom,
                                             [0] * 8, [0] * 8, 0, 0, uid)

    def _protocol_version(self) -> None:
        self.conn.mav.send(MAVLink_protocol_version_message(
            MAVLINK_VERSION, MAVLINK_VERSION, MAVLINK_VERSION, [0] * 8, [0] * 8))

    # ------------------------------------------------------------------ output
    def _now_s(self) -> float:
        """The link's time: the wall clock, or in lockstep the epoch plus simulated time."""
        if self.epoch_s is None:
            return time.time()
        return self.epoch_s + self.tick / self.rate_hz

    def _system_status(self) -> int:
        app = self.app
        holding = app.state == State.ACTIVE and app.faults & (1 << Fault.OPERATOR_LOST)
        if holding or app.state == State.FAILSAFE:
            return mav.MAV_STATE_CRITICAL  # ArduSub: a failsafe of an armed vehicle
        return STATE_STATUS[app.state]

    def _heartbeat(self) -> None:
        app = self.app
        armed = mav.MAV_MODE_FLAG_SAFETY_ARMED if app.state in (State.ACTIVE,
                                                                State.FAILSAFE) else 0
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     armed | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                     MANUAL_MODE, self._system_status())

    def _sys_status(self) -> None:
        """SYS_STATUS: the sensors, fin outputs and pilot input present, enabled and healthy
        (pilot input unhealthy while a failsafe holds), the rejected packets in errors_comm,
        the failsafes' holds in errors_count1 (pilot input) and errors_count2 (ground
        station) as 0/1."""
        app = self.app
        health = SENSORS | mav.MAV_SYS_STATUS_GEOFENCE
        if app.faults & (1 << Fault.SENSOR_STALE):
            health &= ~SENSOR_BITS
        if app.faults & (1 << Fault.FIN_NOT_FOLLOWING):
            health &= ~mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        if app.pilot_lost or app.gcs_lost:
            health &= ~mav.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        rejected = min(0xFFFF, sum(self.counts[k] for k in LINK_REJECTIONS))
        self.conn.mav.sys_status_send(SENSORS, SENSORS, health, 0, 0, -1, -1, 0, rejected,
                                      int(app.pilot_lost), int(app.gcs_lost), 0, 0)

    def _system_time(self, tick: int) -> None:
        t_ms = round(tick * 1000 / self.rate_hz) & 0xFFFFFFFF  # uint32: wraps after 49.7 days
        self.conn.mav.system_time_send(int(self._now_s() * 1e6), t_ms)

    def telemetry(self, tick: int) -> None:
        """The period's telemetry (after the step)."""
        app, c = self.app, self.conn.mav
        self.tick = tick
        t_ms = round(tick * 1000 / self.rate_hz) & 0xFFFFFFFF  # uint32: wraps after 49.7 days
        if tick % self.system_time_every == 0:
            self._system_time(tick)
        while self._events_sent < len(app.events):
            ev = app.events[self._events_sent]
            self._events_sent += 1
            sev = (mav.MAV_SEVERITY_CRITICAL if ev.kind in ("failsafe", "operator_lost",
                                                            "gcs_lost", "fin_not_following")
                   else mav.MAV_SEVERITY_INFO)
            self._text(sev, ev.detail)
        if tick % self.rate_hz == 0:
            self._heartbeat()
            self._sys_status()
        names = self._names
        if app.pilot_lost or app.gcs_lost:
            self._cmd_si = [0.0, 0.0]  # the failsafe holds course and depth; nothing stale
        cmd = list(self._cmd_si)
        periodic = tick % self.telemetry_every == 0
        if periodic or cmd != self._cmd_reported:  # every change of the command, when it acts
            for i, n in enumerate(names):
                c.named_value_float_send(t_ms, f"{n}_cmd".encode(), cmd[i])
            self._cmd_reported = cmd
        if periodic:
            self._periodic(tick)
        if self.tlog is not None and tick % self.rate_hz == 0:
            self.tlog.flush()  # once a second: a follower in another process sees the traffic

    def _periodic(self, tick: int) -> None:
        app, c = self.app, self.conn.mav
        t_ms = round(tick * 1000 / self.rate_hz) & 0xFFFFFFFF
        s = self._measured()
        yaw = math.remainder(s["psi"], math.tau)  # MAVLink: −π…π
        c.attitude_send(t_ms, s["phi"], s["theta"], yaw, s["p"], s["q"], s["r"])
        c.vfr_hud_send(s["u"], s["u"], round(math.degrees(s["psi"])) % 360, 0,
                       -s["depth"], -s["zdot"])
        # fin commands as servo outputs: 1500 µs at 0, ±500 µs at the deflection limit
        fins = app.comp.cmd if app.comp is not None else [0, 0]
        lim = app.image.cmd_limit if app.image is not None else (1, 1)
        pwm = [1500 + round(500 * f / max(1, li)) for f, li in zip(fins, lim, strict=True)]
        c.servo_output_raw_send((t_ms * 1000) & 0xFFFFFFFF, 0, pwm[0], pwm[1], 1500,
                                0, 0, 0, 0, 0)
        for n in self._names:
            c.named_value_float_send(t_ms, n.encode(), s[n])

    def _measured(self) -> dict[str, float]:
        raw = {k: v[0] for k, v in self.app._sensors.items()}

        def si(msg: str, sig: str) -> float:
            for s in self._lays[msg].signals:
                if s.name == sig:
                    return raw.get(f"{msg}.{sig}", 0) * s.scale + s.offset
            return 0.0
        return {"phi": si("SENS_ATTITUDE", "Phi"), "theta": si("SENS_ATTITUDE", "Theta"),
                "psi": si("SENS_ATTITUDE", "Psi"), "p": si("SENS_RATES", "P"),
                "q": si("SENS_RATES", "Q"), "r": si("SENS_RATES", "R"),
                "u": si("SENS_SPEED", "U"), "depth": si("SENS_DEPTH", "Depth"),
                "zdot": si("SENS_DEPTH", "DepthRate"), "psidot": si("SENS_DEPTH", "PsiDot")}

    def _text(self, severity: int, text: str) -> None:
        ascii_text = text.replace("→", "->").encode("ascii", "replace")[:50]
        self.conn.mav.statustext_send(severity, ascii_text)

    def _param_value(self, name: str, index: int, count: int) -> None:
        sp = self._specs[name]
        self.conn.mav.param_value_send(name.encode(), float(sp.get()), sp.ptype, count, index)

    # ------------------------------------------------------------------ tlog
    def _log(self, buf: bytes) -> None:
        record = struct.pack(">Q", int(self._now_s() * 1e6)) + bytes(buf)
        for sink in self._sinks:
            sink(record)

    def _log_sent(self, msg, *args) -> None:
        self._log(msg.get_msgbuf())

    def close(self) -> None:
        self._sinks = []
        if self.tlog is not None:
            self.tlog.close()
        self.conn.close()

    _HANDLERS: ClassVar[dict[str, Callable]] = {
        "HEARTBEAT": _on_heartbeat, "MANUAL_CONTROL": _on_manual_control,
        "RC_CHANNELS_OVERRIDE": _on_rc_override, "SET_POSITION_TARGET_LOCAL_NED": _on_setpoint,
        "COMMAND_LONG": _on_command_long, "COMMAND_INT": _on_command_int,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read, "PARAM_SET": _on_param_set,
        "MISSION_REQUEST_LIST": _on_mission_request_list, "MISSION_COUNT": _on_mission_upload,
        "MISSION_REQUEST_INT": _on_mission_request, "MISSION_REQUEST": _on_mission_request,
        "MISSION_CLEAR_ALL": _on_mission_clear_all,
        "REQUEST_DATA_STREAM": _on_request_data_stream, "TIMESYNC": _on_timesync,
    }
