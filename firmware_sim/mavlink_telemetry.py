"""The operator link's telemetry: what the vehicle tells the ground station after each period
(HEARTBEAT, SYS_STATUS, SYSTEM_TIME, ATTITUDE, VFR_HUD, SERVO_OUTPUT_RAW, NAMED_VALUE_FLOAT,
STATUSTEXT, HOME_POSITION) from what the command computer knows of the fin controller
(FW_STATUS, FIN_CMD, the sensor frames) and its own failsafes, each message at its own
interval."""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.firmware_sim.app import FaultBit, State
from finhil.firmware_sim.mavlink_wire import (
    CAPABILITIES,
    FIXED_1HZ_IDS,
    FLIGHT_SW_VERSION,
    LINK_REJECTIONS,
    MANUAL_MODE,
    MAVLINK_VERSION,
    ON_REQUEST_IDS,
    PERIODIC_IDS,
    SENSOR_BITS,
    SENSORS,
    STATE_STATUS,
    STATUSTEXT_CHUNKS,
    STATUSTEXT_LEN,
    MAVLink_protocol_version_message,
)

# the measured values telemetry reports, by the sensor frame and signal that carry them
MEASURED = {"phi": ("SENS_ATTITUDE", "Phi"), "theta": ("SENS_ATTITUDE", "Theta"),
            "psi": ("SENS_ATTITUDE", "Psi"), "p": ("SENS_RATES", "P"), "q": ("SENS_RATES", "Q"),
            "r": ("SENS_RATES", "R"), "u": ("SENS_SPEED", "U"), "depth": ("SENS_DEPTH", "Depth"),
            "zdot": ("SENS_DEPTH", "DepthRate"), "psidot": ("SENS_DEPTH", "PsiDot")}


# STATUSTEXT is ASCII here: what the bench's own texts use beyond it, spelled out (else "?")
ASCII_FOR = str.maketrans({"→": "->", "…": "...", "°": " deg", "−": "-", "ψ": "psi",
                           "\u0307": "dot", "θ": "theta", "φ": "phi", "ż": "zdot", "·": "*",
                           "×": "x"})


class Telemetry:
    """The output side of `mavlink_link.MavlinkVehicle` (a mixin: its connection, command
    computer, counts and rates)."""

    def _announce(self) -> None:
        """A heartbeat at boot, so a listening ground station learns where the vehicle is."""
        self.tx.heartbeat_send(mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL_MODE,
                                     self._system_status())

    def _autopilot_version(self) -> None:
        crc = (self.cc.image.raw.get("crc32", "") if self.cc.image is not None else "")
        custom = list(crc.encode("ascii", "replace")[:8].ljust(8, b"\0"))
        uid = int(crc, 16) if crc and all(c in "0123456789abcdefABCDEF" for c in crc) else 0
        self.tx.autopilot_version_send(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, custom,
                                             [0] * 8, [0] * 8, 0, 0, uid)

    def _protocol_version(self) -> None:
        self.conn.mav.send(MAVLink_protocol_version_message(
            MAVLINK_VERSION, MAVLINK_VERSION, MAVLINK_VERSION, [0] * 8, [0] * 8))

    def _now_s(self) -> float:
        """The link's time: the wall clock, or in lockstep the epoch plus simulated time."""
        if self.epoch_s is None:
            return time.time()
        return self.epoch_s + self.tick / self.rate_hz

    def _system_status(self) -> int:
        cc = self.cc
        holding = cc.state == State.ACTIVE and cc.faults & (1 << FaultBit.OPERATOR_LOST)
        if holding or cc.state == State.FAILSAFE:
            return mav.MAV_STATE_CRITICAL  # ArduSub: a failsafe of an armed vehicle
        return STATE_STATUS[cc.state]

    def _heartbeat(self) -> None:
        cc = self.cc
        armed = mav.MAV_MODE_FLAG_SAFETY_ARMED if cc.state in (State.ACTIVE,
                                                                State.FAILSAFE) else 0
        self.tx.heartbeat_send(mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     armed | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                     MANUAL_MODE, self._system_status())

    def _sys_status(self) -> None:
        """SYS_STATUS: the sensors, fin outputs and pilot input present, enabled and healthy
        (pilot input unhealthy while a failsafe holds), the rejected packets in errors_comm,
        the failsafes' holds in errors_count1 (pilot input) and errors_count2 (ground
        station) as 0/1."""
        cc = self.cc
        health = SENSORS | mav.MAV_SYS_STATUS_GEOFENCE
        if cc.faults & (1 << FaultBit.SENSOR_STALE):
            health &= ~SENSOR_BITS
        if cc.faults & (1 << FaultBit.FIN_NOT_FOLLOWING):
            health &= ~mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        if cc.pilot_lost or cc.gcs_lost:
            health &= ~mav.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        rejected = min(0xFFFF, sum(self.counts[k] for k in LINK_REJECTIONS))
        self.tx.sys_status_send(SENSORS, SENSORS, health, 0, 0, -1, -1, 0, rejected,
                                      int(cc.pilot_lost), int(cc.gcs_lost), 0, 0)

    def _system_time(self, tick: int) -> None:
        t_ms = round(tick * 1000 / self.rate_hz) & 0xFFFFFFFF  # uint32: wraps after 49.7 days
        self.tx.system_time_send(int(self._now_s() * 1e6), t_ms)

    def interval_periods(self, msg_id: int) -> int | None:
        """How many control periods apart `msg_id` is sent: its own interval (set by
        SET_MESSAGE_INTERVAL), else its default (0: not streamed; None: not a message this
        vehicle sends)."""
        own = self.intervals.get(msg_id)
        if own is not None:
            return own
        if msg_id in PERIODIC_IDS:
            return self.telemetry_every
        if msg_id == mav.MAVLINK_MSG_ID_SYSTEM_TIME:
            return self.system_time_every
        if msg_id in FIXED_1HZ_IDS:
            return self.rate_hz
        return 0 if msg_id in ON_REQUEST_IDS else None

    def _due(self, msg_id: int, tick: int) -> bool:
        n = self.interval_periods(msg_id)
        return bool(n) and tick % n == 0

    def _home_position(self) -> None:
        """HOME_POSITION: the run's start point, where the vehicle first reported its depth:
        in the local frame (NED, its origin on the surface above the start) x = y = 0 and z
        the start depth; latitude and longitude 0 (the bench has no geodetic position: no GPS
        under water), altitude the start depth below the surface (mm, negative)."""
        depth = self.home_depth_m
        self.tx.home_position_send(0, 0, round(-depth * 1000), 0.0, 0.0, depth,
                                   [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                   int(self._now_s() * 1e6))

    def _note_home(self) -> None:
        """The start point, from the first depth the sensors report (None before)."""
        if self.home_depth_m is None:
            raw = self.cc.sensor_raw()
            if "SENS_DEPTH.Depth" in raw:
                self.home_depth_m = self._measured()["depth"]

    def telemetry(self, tick: int) -> None:
        """The period's telemetry (after the step)."""
        cc = self.cc
        self.tick = tick
        if self.home_depth_m is None:
            self._note_home()
        if self._due(mav.MAVLINK_MSG_ID_SYSTEM_TIME, tick):
            self._system_time(tick)
        while self._events_sent < len(cc.events):
            ev = cc.events[self._events_sent]
            self._events_sent += 1
            sev = (mav.MAV_SEVERITY_CRITICAL if ev.kind in ("failsafe", "operator_lost",
                                                            "gcs_lost", "fin_not_following")
                   else mav.MAV_SEVERITY_INFO)
            self._text(sev, ev.detail)
        second = tick % self.rate_hz == 0
        if second:
            self._heartbeat()
            self._sys_status()
        if cc.pilot_lost or cc.gcs_lost:
            self._cmd_si = [0.0, 0.0]  # the failsafe holds course and depth; nothing stale
        cmd = self._cmd_si  # replaced, never changed in place: what was reported stays
        named = self._due(mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, tick)
        if named or cmd != self._cmd_reported:  # every change of the command, when it acts
            t_ms = round(tick * 1000 / self.rate_hz) & 0xFFFFFFFF  # uint32: wraps in 49.7 d
            send = self.tx.named_value_float_send
            for name, value in zip(self._cmd_names, cmd, strict=True):
                send(t_ms, name, value)
            self._cmd_reported = cmd
        due = [mid for mid in PERIODIC_IDS if self._due(mid, tick)]
        if due:
            self._periodic(tick, due)
        if self.home_depth_m is not None and self._due(mav.MAVLINK_MSG_ID_HOME_POSITION, tick):
            self._home_position()
        if second and self.tlog is not None:
            # once a second (of simulated time, and at most once a wall-clock second): a
            # follower in another process sees the traffic within a second
            now = time.monotonic()
            if now - getattr(self, "_flushed_at", -math.inf) >= 1.0:
                self.tlog.flush()
                self._flushed_at = now

    def _periodic(self, tick: int, due=PERIODIC_IDS) -> None:
        """The periodic telemetry of the ids in `due` (ATTITUDE, VFR_HUD, SERVO_OUTPUT_RAW,
        NAMED_VALUE_FLOAT of the measured outputs), in that order."""
        cc, c = self.cc, self.tx
        t_ms = round(tick * 1000 / self.rate_hz) & 0xFFFFFFFF
        s = self._measured()
        if mav.MAVLINK_MSG_ID_ATTITUDE in due:
            yaw = math.remainder(s["psi"], math.tau)  # MAVLink: −π…π
            c.attitude_send(t_ms, s["phi"], s["theta"], yaw, s["p"], s["q"], s["r"])
        if mav.MAVLINK_MSG_ID_VFR_HUD in due:
            c.vfr_hud_send(s["u"], s["u"], round(math.degrees(s["psi"])) % 360, 0,
                           -s["depth"], -s["zdot"])
        if mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW in due:
            # fin commands as servo outputs: 1500 µs at 0, ±500 µs at the deflection limit
            out = cc.fin_commands()
            img = cc.image
            if out is None or img is None:
                fins, lim = [0, 0], (1, 1)
            else:  # FIN_CMD's Q(qout) counts in the limits' Q(qcmd)
                fins, lim = [v << (img.qcmd - img.qout) for v in out], img.cmd_limit
            pwm = [1500 + round(500 * f / max(1, li)) for f, li in zip(fins, lim, strict=True)]
            c.servo_output_raw_send((t_ms * 1000) & 0xFFFFFFFF, 0, pwm[0], pwm[1], 1500,
                                    0, 0, 0, 0, 0)
        if mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT in due:
            for n in self._names:
                c.named_value_float_send(t_ms, n.encode(), s[n])

    def _measured(self) -> dict[str, float]:
        raw = self.cc.sensor_raw()
        return {name: raw.get(key, 0) * scale + offset if key is not None else 0.0
                for name, key, scale, offset in self._scales()}

    def _scales(self) -> list[tuple[str, str | None, float, float]]:
        """(measured value, "MSG.Signal", scale, offset) of the values telemetry reports, from
        the DBC's layouts (looked up once)."""
        got = getattr(self, "_scale_rows", None)
        if got is None:
            got = []
            for name, (msg, sig) in MEASURED.items():
                s = next((s for s in self._lays[msg].signals if s.name == sig), None)
                got.append((name, f"{msg}.{sig}", s.scale, s.offset) if s is not None
                           else (name, None, 0.0, 0.0))
            self._scale_rows = got
        return got

    def _text(self, severity: int, text: str) -> None:
        """STATUSTEXT, in ASCII. Up to 50 characters: one message with id 0 (the only chunk).
        Longer: MAVLink 2's chunks, as ArduPilot sends them: one id (1…65535, never 0) for
        the text, 50 characters a chunk with chunk_seq 0, 1, …, the last shorter than 50 (an
        empty one after a last chunk of exactly 50), which is how a ground station knows it
        has it all (MAVProxy and QGroundControl reassemble them)."""
        data = text.translate(ASCII_FOR).encode("ascii", "replace")
        if len(data) <= STATUSTEXT_LEN:
            self.tx.statustext_send(severity, data)
            return
        self._text_id = getattr(self, "_text_id", 0) % 0xFFFF + 1
        n = STATUSTEXT_LEN
        chunks = [data[i:i + n] for i in range(0, len(data), n)][:STATUSTEXT_CHUNKS]
        if len(chunks) == STATUSTEXT_CHUNKS:  # chunk_seq is a byte: the last one ends it
            chunks[-1] = chunks[-1][:n - 1]
        elif len(chunks[-1]) == n:
            chunks.append(b"")
        for seq, chunk in enumerate(chunks):
            self.tx.statustext_send(severity, chunk, self._text_id, seq)
