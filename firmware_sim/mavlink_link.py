"""The firmware's MAVLink 2 endpoint (pymavlink): the vehicle a ground station talks to.

Polled once per control period, before the step (`poll`: commands in) and after it (`telemetry`:
HEARTBEAT at 1 Hz with MAV_TYPE_SUBMARINE and the state in base_mode/custom_mode/system_status
(CRITICAL in FAILSAFE); SYS_STATUS; ATTITUDE; VFR_HUD; SERVO_OUTPUT_RAW for the fins;
NAMED_VALUE_FLOAT for commanded and measured outputs; STATUSTEXT at every state change and
failsafe; SYSTEM_TIME carrying simulated time; the PARAM protocol for the firmware's parameters).

Commands: MANUAL_CONTROL (r axis → bearing-rate command, z axis 0…1000 with 500 neutral →
depth-rate command, ArduSub's convention: z above 500 is up, i.e. negative ż; a deadzone and the
full-scale values are parameters), SET_POSITION_TARGET_LOCAL_NED with only vz and yaw_rate
selected, COMMAND_LONG ARM_DISARM and DO_SET_MODE answered by COMMAND_ACK. Commands beyond the
envelope (LIM_* parameters) are clamped; the first clamp of each kind is reported by STATUSTEXT and
every one is counted. Only the configured ground-station system may command; with a signing key,
unsigned or wrongly signed packets and replays are rejected (pymavlink's signing) and counted.
Every packet in and out is written to a tlog when one is given (flushed every second, so another
process can follow it) and handed to a `monitor` (the telemetry tap) as the same tlog record.
SYS_STATUS.errors_comm carries the number of packets the link rejected (`LINK_REJECTIONS`), so a
listener sees the rejections, not just the packets that got through.

Floats exist here only at the edge: a command in SI units becomes raw counts of the output
signals (what the integer firmware consumes); measured counts become SI for telemetry.
"""

from __future__ import annotations

import math
import os
import struct
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.bus.codec import layouts
from finhil.firmware_sim.app import Fault, FirmwareApp, State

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


# the counts of packets the link refused, summed into SYS_STATUS.errors_comm
LINK_REJECTIONS = ("malformed", "truncated", "wrong_source", "wrong_target", "non_finite",
                   "setpoint_unsupported", "signature_rejected")


def load_key(path: str | Path) -> bytes:
    """A signing key file: the 32-byte secret as 64 hexadecimal characters."""
    text = Path(path).read_text().strip()
    if len(text) != 64 or any(c not in "0123456789abcdefABCDEF" for c in text):
        raise ValueError(f"{path}: a signing key is 64 hexadecimal characters (32 bytes)")
    return bytes.fromhex(text)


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
    op_timeout_s: float = 3.0  # operator-loss failsafe


class MavlinkVehicle:
    """The vehicle side of the operator link."""

    def __init__(self, app: FirmwareApp, endpoint: str = "udpout:127.0.0.1:14550", *,
                 sysid: int = 1, compid: int = 1, gcs_sysid: int = GCS_SYSID,
                 key: bytes | None = None, tlog: str | Path | None = None,
                 rate_hz: int, controller: str,
                 telemetry_every: int = 2, system_time_every: int = 1,
                 monitor: Callable[[bytes], None] | None = None) -> None:
        self.app = app
        self.sysid, self.compid, self.gcs = sysid, compid, gcs_sysid
        self.rate_hz = rate_hz
        self.controller = controller
        # ATTITUDE, VFR_HUD, SERVO_OUTPUT_RAW and NAMED_VALUE_FLOAT every this many periods
        # (2: 5 Hz); HEARTBEAT and SYS_STATUS at 1 Hz; SYSTEM_TIME every period
        self.telemetry_every = max(1, int(telemetry_every))
        # SYSTEM_TIME every this many periods (1: every period, what a ground station pacing
        # itself on the vehicle's clock needs; lockstep runs, whose player counts periods, less)
        self.system_time_every = max(1, int(system_time_every))
        self.p = LinkParams(lim_depth=LIM_DEPTH_DEFAULT.get(controller, LinkParams.lim_depth))
        # the commanded outputs' names in NAMED_VALUE_FLOAT (with _cmd: the command)
        self._names = (app.image.output_names if app.image is not None
                       else ("output0", "output1"))
        self.conn = mavutil.mavlink_connection(endpoint, source_system=sysid,
                                               source_component=compid, dialect="ardupilotmega",
                                               autoreconnect=True)
        self.conn.mav.WIRE_PROTOCOL_VERSION = "2.0"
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
        self._stamp = time.time
        self._announce()

    def _announce(self) -> None:
        """A heartbeat at boot, so a listening ground station learns where the vehicle is."""
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL_MODE,
                                     STATE_STATUS[self.app.state])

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
    def params(self) -> dict[str, float]:
        """Every parameter by its MAVLink name (≤ 16 characters), in the units of the name."""
        a = self.app.params
        return {
            "FS_SENS_TMO": float(a.sensor_timeout), "FS_HOLD": float(a.failsafe_hold),
            "FS_OP_TMO_S": self.p.op_timeout_s, "FS_FOLLOW_N": float(a.follow_periods),
            "FS_FOLLOW_DEG": math.degrees((a.follow_tolerance_counts or 0) * self._fin_lsb),
            "JS_RATE_FS": self.p.js_rate_fs_deg_s, "JS_DEPTH_FS": self.p.js_depth_fs,
            "JS_DEADZONE": self.p.js_deadzone, "LIM_RATE": self.p.lim_rate_deg_s,
            "LIM_DEPTH": self.p.lim_depth,
        }

    def set_param(self, name: str, value: float) -> bool:
        """Set one parameter; False for an unknown name or an invalid value."""
        if not math.isfinite(value):
            return False
        a = self.app.params
        positive = value > 0
        setters = {
            "FS_SENS_TMO": lambda v: setattr(a, "sensor_timeout", int(v)) if positive else 0,
            "FS_HOLD": lambda v: setattr(a, "failsafe_hold", int(v)) if value >= 0 else 0,
            "FS_OP_TMO_S": lambda v: (setattr(self.p, "op_timeout_s", v),
                                      setattr(a, "operator_timeout", round(v * self.rate_hz))),
            "FS_FOLLOW_N": lambda v: setattr(a, "follow_periods", int(v)),
            "FS_FOLLOW_DEG": lambda v: setattr(a, "follow_tolerance_counts",
                                               round(math.radians(v) / self._fin_lsb)),
            "JS_RATE_FS": lambda v: setattr(self.p, "js_rate_fs_deg_s", v),
            "JS_DEPTH_FS": lambda v: setattr(self.p, "js_depth_fs", v),
            "JS_DEADZONE": lambda v: setattr(self.p, "js_deadzone", v),
            "LIM_RATE": lambda v: setattr(self.p, "lim_rate_deg_s", v),
            "LIM_DEPTH": lambda v: setattr(self.p, "lim_depth", v),
        }
        if name not in setters:
            return False
        if name == "JS_DEADZONE" and not 0 <= value < 1:
            return False
        if name != "FS_HOLD" and name != "JS_DEADZONE" and not positive:
            return False
        setters[name](value)
        return True

    # ------------------------------------------------------------------ input
    def poll(self, tick: int, budget: int = 5000) -> None:
        """Handle every packet that has arrived (at most `budget`), before the step."""
        self.tick = tick
        mv = self.conn.mav
        for _ in range(budget):
            data = self.conn.recv()  # one UDP datagram
            if not data:
                break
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
        if t == "HEARTBEAT":
            self._operator_alive()
        elif t == "MANUAL_CONTROL":
            fs_r = self.p.js_rate_fs_deg_s
            r = self._dead(m.r / 1000.0)
            z = self._dead((m.z - 500) / 500.0)
            if m.z < 0 or m.z > 1000 or abs(m.r) > 1000:
                self._clamp("joystick axis beyond its range")
            rate = math.radians(max(-1.0, min(1.0, r)) * fs_r)
            depth = -max(-1.0, min(1.0, z)) * self.p.js_depth_fs  # z above 500: up
            self._command(rate, depth if self.controller == "psi-zdot" else math.radians(depth))
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            mask = m.type_mask
            if not setpoint_usable(mask):
                self.counts["setpoint_unsupported"] += 1
                return
            rate = self._cmd_si[0] if mask & YAWRATE_BIT else m.yaw_rate
            if mask & VZ_BIT:
                depth = self._cmd_si[1]
            elif self.controller == "psi-zdot":
                depth = m.vz
            else:  # r-theta: the depth rate as the pitch that gives it at the design speed
                depth = -math.asin(max(-1.0, min(1.0, m.vz / self._speed)))
            self._command(rate, depth)
        elif t == "COMMAND_LONG":
            self._command_long(m)
        elif t == "PARAM_REQUEST_LIST":
            names = list(self.params())
            for i, n in enumerate(names):
                self._param_value(n, i, len(names))
        elif t == "PARAM_REQUEST_READ":
            names = list(self.params())
            name = m.param_id if m.param_index < 0 else (
                names[m.param_index] if m.param_index < len(names) else "")
            if name in names:
                self._param_value(name, names.index(name), len(names))
            else:
                self.counts["param_unknown"] += 1
        elif t == "PARAM_SET":
            names = list(self.params())
            if self.set_param(m.param_id, m.param_value):
                self._param_value(m.param_id, names.index(m.param_id), len(names))
            else:
                self.counts["param_rejected"] += 1
                self._text(mav.MAV_SEVERITY_WARNING, f"param {m.param_id} rejected")

    def _dead(self, x: float) -> float:
        dz = self.p.js_deadzone
        if abs(x) <= dz:
            return 0.0
        return math.copysign((abs(x) - dz) / (1.0 - dz), x)

    def _operator_alive(self) -> None:
        self.app.set_command(self._counts(self._cmd_si), self.tick)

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
        self._cmd_si = [rate, depth]
        self.app.set_command(self._counts(self._cmd_si), self.tick)

    def _counts(self, si: list[float]) -> tuple[int, int]:
        return round(si[0] / self._lsb[0]), round(si[1] / self._lsb[1])

    def _clamp(self, why: str) -> None:
        self.counts["clamped"] += 1
        if why not in self.clamp_reported:
            self.clamp_reported.add(why)
            self._text(mav.MAV_SEVERITY_WARNING, why)

    def _command_long(self, m) -> None:
        cmd = m.command
        result = mav.MAV_RESULT_UNSUPPORTED
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 not in (0.0, 1.0):
            self.counts["out_of_range"] += 1
            result = mav.MAV_RESULT_DENIED
        elif cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            ok = self.app.arm(self.tick) if m.param1 == 1.0 else self.app.disarm(self.tick)
            result = mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_DENIED
            if ok and m.param1 == 1.0:
                self._operator_alive()
        elif cmd == mav.MAV_CMD_DO_SET_MODE:
            result = (mav.MAV_RESULT_ACCEPTED if m.param2 == MANUAL_MODE
                      else mav.MAV_RESULT_UNSUPPORTED)
        else:
            self.counts["command_unsupported"] += 1
        self.conn.mav.command_ack_send(cmd, result, 0, 0, m.get_srcSystem(),
                                       m.get_srcComponent())

    # ------------------------------------------------------------------ output
    def telemetry(self, tick: int) -> None:
        """The period's telemetry (after the step)."""
        app, c = self.app, self.conn.mav
        t_ms = round(tick * 1000 / self.rate_hz) & 0xFFFFFFFF  # uint32: wraps after 49.7 days
        if tick % self.system_time_every == 0:
            c.system_time_send(int(self._stamp() * 1e6), t_ms)
        while self._events_sent < len(app.events):
            ev = app.events[self._events_sent]
            self._events_sent += 1
            sev = (mav.MAV_SEVERITY_CRITICAL if ev.kind in ("failsafe", "operator_lost",
                                                            "fin_not_following")
                   else mav.MAV_SEVERITY_INFO)
            self._text(sev, ev.detail)
        if tick % self.rate_hz == 0:
            armed = mav.MAV_MODE_FLAG_SAFETY_ARMED if app.state in (State.ACTIVE,
                                                                    State.FAILSAFE) else 0
            c.heartbeat_send(mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                             armed | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL_MODE,
                             STATE_STATUS[app.state])
            rejected = min(0xFFFF, sum(self.counts[k] for k in LINK_REJECTIONS))
            c.sys_status_send(0, 0, 0, 0, 0, -1, -1, 0, rejected, 0, 0, 0, 0)
        names = self._names
        lost = app.faults & (1 << Fault.OPERATOR_LOST)
        cmd = [0.0, 0.0] if lost else list(self._cmd_si)  # the failsafe holds course and depth
        periodic = tick % self.telemetry_every == 0
        if periodic or cmd != self._cmd_reported:  # every change of the command, when it acts
            for i, n in enumerate(names):
                c.named_value_float_send(t_ms, f"{n}_cmd".encode(), cmd[i])
            self._cmd_reported = cmd
        if periodic:
            s = self._measured()
            c.attitude_send(t_ms, s["phi"], s["theta"], s["psi"], s["p"], s["q"], s["r"])
            c.vfr_hud_send(s["u"], s["u"], round(math.degrees(s["psi"])) % 360, 0,
                           -s["depth"], -s["zdot"])
            # fin commands as servo outputs: 1500 µs at 0, ±500 µs at the deflection limit
            fins = app.comp.cmd if app.comp is not None else [0, 0]
            lim = app.image.cmd_limit if app.image is not None else (1, 1)
            pwm = [1500 + round(500 * f / max(1, li)) for f, li in zip(fins, lim, strict=True)]
            c.servo_output_raw_send((t_ms * 1000) & 0xFFFFFFFF, 0, pwm[0], pwm[1], 1500,
                                    0, 0, 0, 0, 0)
            for n in names:
                c.named_value_float_send(t_ms, n.encode(), s[n])
        if self.tlog is not None and tick % self.rate_hz == 0:
            self.tlog.flush()  # once a second: a follower in another process sees the traffic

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
        self.conn.mav.param_value_send(name.encode(), float(self.params()[name]),
                                       mav.MAV_PARAM_TYPE_REAL32, count, index)

    # ------------------------------------------------------------------ tlog
    def _log(self, buf: bytes) -> None:
        record = struct.pack(">Q", int(self._stamp() * 1e6)) + bytes(buf)
        for sink in self._sinks:
            sink(record)

    def _log_sent(self, msg, *args) -> None:
        self._log(msg.get_msgbuf())

    def close(self) -> None:
        self._sinks = []
        if self.tlog is not None:
            self.tlog.close()
        self.conn.close()
