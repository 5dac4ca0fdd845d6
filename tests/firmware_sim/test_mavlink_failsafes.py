"""Issue 15 §1, §2, §5: the two operator failsafes as ArduSub has them, bounded parameters and
no non-finite number from the link on any path, and what the vehicle reports about itself
(HEARTBEAT.system_status, SYS_STATUS, ATTITUDE's range, rejections counted once).

Each test runs a `MavlinkVehicle` around a `FirmwareApp` on loopback (`mavlink_support.Rig`);
the test is the clock (one `step` = one control period, 10 Hz).
"""

from __future__ import annotations

import copy
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mavlink_support import (
    LSB,
    SETPOINT_MASK,
    Rig,
    arm,
    by_type,
    counts_of,
    encoder,
    near_counts,
)
from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.firmware_sim.app import FaultBit, State
from finhil.firmware_sim.image import Image
from finhil.firmware_sim.mavlink_link import (
    LINK_REJECTIONS,
    MSG_ID_PROTOCOL_VERSION,
    MavlinkVehicle,
)

GCS_HB = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                       mav.MAV_STATE_ACTIVE, 3)
NON_FINITE = (math.nan, math.inf, -math.inf)


def setpoint(yaw_rate: float, vz: float) -> mav.MAVLink_set_position_target_local_ned_message:
    return mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, SETPOINT_MASK, 0, 0, 0, 0, 0, vz, 0, 0, 0, 0, yaw_rate)


def command(cmd: int, *p: float) -> mav.MAVLink_command_long_message:
    q = list(p) + [0.0] * (7 - len(p))
    return mav.MAVLink_command_long_message(1, 1, cmd, 0, *q)


def heartbeats(rig: Rig, seconds: int, msg=None) -> None:
    """`seconds` of vehicle time with the ground station's 1 Hz heartbeat (and `msg` with
    each, e.g. a joystick that keeps sending)."""
    for _ in range(seconds):
        rig.send(GCS_HB)
        if msg is not None:
            rig.send(msg)
        rig.step(10)


def last_of(msgs: list, name: str):
    got = by_type(msgs, name)
    assert got, f"no {name}"
    return got[-1]


# ------------------------------------------------------------------------ pilot input lost
def test_pilot_input_lost_with_the_heartbeat_alive(rig: Rig, img: Image) -> None:
    """Issue 15's case: a 1.7 °/s turn, then the joystick stops while the ground station's
    heartbeat goes on. After FS_PILOT_TIMEOUT (3 s) the vehicle holds course and depth (commands
    0, 0), 6 s later still; HEARTBEAT says CRITICAL and SYS_STATUS shows the pilot input
    unhealthy and the hold (errors_count1); the ground-station failsafe stays off."""
    arm(rig)
    rig.send(GCS_HB)
    rig.send(setpoint(math.radians(1.7), 0.0))
    t_cmd = rig.tick
    assert near_counts(rig.cc.command, counts_of(img, math.radians(1.7), 0.0))
    heartbeats(rig, 9)
    assert [e.tick for e in rig.cc.events if e.kind == "operator_lost"] == [t_cmd + 31]
    assert not [e for e in rig.cc.events if e.kind == "gcs_lost"]
    assert rig.cc.pilot_lost and rig.app.faults & (1 << FaultBit.OPERATOR_LOST)
    assert rig.cc.command == [0, 0]
    msgs = rig.collect()
    hb = [m for m in by_type(msgs, "HEARTBEAT")]
    assert hb and all(m.system_status == mav.MAV_STATE_CRITICAL for m in hb[-5:])
    ss = last_of(msgs, "SYS_STATUS")
    rc = mav.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
    assert ss.onboard_control_sensors_present & rc and not ss.onboard_control_sensors_health & rc
    assert (ss.errors_count1, ss.errors_count2) == (1, 0)
    cmd = [m for m in by_type(msgs, "NAMED_VALUE_FLOAT") if m.name == "psidot_cmd"]
    assert cmd[-1].value == 0.0


def test_recovery_from_pilot_loss_needs_fresh_input(rig: Rig, img: Image) -> None:
    """After the hold nothing stale comes back: heartbeats alone keep it, a setpoint that only
    asks for vz does not bring back the old yaw rate; fresh input resumes the command."""
    arm(rig)
    rig.send(setpoint(math.radians(1.7), 0.4))
    heartbeats(rig, 5)
    assert rig.cc.pilot_lost
    heartbeats(rig, 3)  # the ground station is there, its pilot is not
    assert rig.cc.pilot_lost and rig.cc.command == [0, 0]
    only_vz = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, SETPOINT_MASK | 0x800, 0, 0, 0, 0, 0, 0.2, 0, 0, 0, 0,
        0)
    rig.send(only_vz)
    assert not rig.cc.pilot_lost
    assert near_counts(rig.cc.command, counts_of(img, 0.0, 0.2))  # not the pre-loss 1.7 °/s
    assert [e.kind for e in rig.cc.events].count("operator_regained") == 1
    rig.step(10)
    msgs = rig.collect()
    assert last_of(msgs, "HEARTBEAT").system_status == mav.MAV_STATE_ACTIVE


def test_joystick_that_keeps_sending_keeps_the_command(rig: Rig, img: Image) -> None:
    """MANUAL_CONTROL once a second (a joystick at rest sends continuously): no failsafe."""
    arm(rig)
    stick = mav.MAVLink_manual_control_message(1, 0, 0, 500, 600, 0)
    heartbeats(rig, 8, stick)
    assert not rig.cc.pilot_lost and not rig.cc.gcs_lost
    assert rig.cc.command != [0, 0]


def test_rc_override_is_pilot_input_with_ardusub_channels(rig: Rig, img: Image) -> None:
    """RC_CHANNELS_OVERRIDE (MAVProxy's `rc`): channel 4 yaw → bearing rate, channel 3
    throttle (above 1500 up) → depth rate, 1100…1900 µs, the JS_* deadzone and full scale; 0
    and 65535 leave a channel alone; it refreshes the pilot-input timer."""
    arm(rig)
    ch = [0] * 8
    ch[3] = 1700  # yaw right: (200/400 − 0.05)/0.95 × 3 °/s
    ch[2] = 1300  # throttle down: +ż
    rig.send(mav.MAVLink_rc_channels_override_message(1, 1, *ch))
    f = (0.5 - 0.05) / 0.95
    assert near_counts(rig.cc.command, counts_of(img, math.radians(3.0 * f), 3.0 * f))
    ch[3] = 65535  # leave yaw as it is, throttle to neutral
    ch[2] = 1500
    rig.send(mav.MAVLink_rc_channels_override_message(1, 1, *ch))
    assert near_counts(rig.cc.command, counts_of(img, math.radians(3.0 * f), 0.0))
    for _ in range(6):  # the override keeps coming: no failsafe
        rig.send(mav.MAVLink_rc_channels_override_message(1, 1, *ch))
        rig.step(10)
    assert not rig.cc.pilot_lost
    rig.send(mav.MAVLink_rc_channels_override_message(1, 1, *([0] * 8)))  # `rc clear`
    rig.step(35)
    assert rig.cc.pilot_lost  # a released override is no input


def test_rc_override_beyond_its_range_is_clamped(rig: Rig, img: Image) -> None:
    arm(rig)
    ch = [0, 0, 2500, 900, 0, 0, 0, 0]
    rig.send(mav.MAVLink_rc_channels_override_message(1, 1, *ch))
    assert rig.count("clamped") >= 1
    assert near_counts(rig.cc.command, counts_of(img, math.radians(-3.0), -3.0))


# ---------------------------------------------------------------------- ground station lost
def test_ground_station_lost_holds_and_recovery_needs_fresh_input(rig: Rig, img: Image) -> None:
    """No ground-station heartbeat for FS_GCS_TIMEOUT (5 s) while the pilot input goes on (here
    a setpoint each second): hold course and depth, CRITICAL, SYS_STATUS errors_count2 = 1;
    input during the loss is refused (counted). When the heartbeat is back the hold stays
    until fresh input; nothing from before or during the loss comes back."""
    arm(rig)
    rig.send(GCS_HB)
    t_hb = rig.tick
    sp = setpoint(math.radians(1.0), 0.3)
    for _ in range(7):
        rig.send(sp)
        rig.step(10)
    assert [e.tick for e in rig.cc.events if e.kind == "gcs_lost"] == [t_hb + 51]
    assert rig.cc.gcs_lost and rig.cc.command == [0, 0]
    assert rig.count("held_gcs_lost") >= 1
    msgs = rig.collect()
    assert last_of(msgs, "HEARTBEAT").system_status == mav.MAV_STATE_CRITICAL
    assert last_of(msgs, "SYS_STATUS").errors_count2 == 1
    assert any("no ground station" in m.text for m in by_type(msgs, "STATUSTEXT"))
    rig.send(GCS_HB)
    assert not rig.cc.gcs_lost and rig.cc.pilot_lost  # back, but holding
    rig.step(5)
    assert rig.cc.command == [0, 0]
    rig.send(setpoint(math.radians(-0.5), 0.0))
    assert not rig.cc.pilot_lost
    assert near_counts(rig.cc.command, counts_of(img, math.radians(-0.5), 0.0))


def test_no_heartbeat_ever_is_no_ground_station_failsafe(rig: Rig) -> None:
    """As ArduSub: the ground-station failsafe arms with the first heartbeat heard."""
    arm(rig)
    for _ in range(8):
        rig.send(setpoint(0.0, 0.1))
        rig.step(10)
    assert not rig.cc.gcs_lost and not rig.cc.pilot_lost


def test_fs_gcs_timeout_parameter(rig: Rig) -> None:
    rig.send(mav.MAVLink_param_set_message(1, 1, b"FS_GCS_TIMEOUT", 2.0,
                                           mav.MAV_PARAM_TYPE_REAL32))
    assert rig.cc.gcs_timeout == 20
    arm(rig)
    rig.send(GCS_HB)
    t_hb = rig.tick
    for _ in range(3):
        rig.send(setpoint(0.0, 0.1))
        rig.step(10)
    assert [e.tick for e in rig.cc.events if e.kind == "gcs_lost"] == [t_hb + 21]


def test_arming_starts_from_zero_not_the_pre_disarm_command(rig: Rig, img: Image) -> None:
    """A setpoint that took effect, then disarm and arm again: the command starts from zero."""
    arm(rig)
    rig.send(setpoint(math.radians(1.5), 0.2))
    before = counts_of(img, math.radians(1.5), 0.2)
    assert before != (0, 0) and near_counts(rig.cc.command, before)  # in effect before disarm
    rig.send(command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0))
    arm(rig)
    assert rig.cc.command == [0, 0]


# ------------------------------------------------------------------------- non-finite input
def _float_fields(cls) -> list[str]:
    return [n for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)
            if t in ("float", "double")]


def _accepted_messages(rig: Rig) -> list:
    """One valid instance of every accepted message type with float fields (every command the
    vehicle answers for COMMAND_LONG and COMMAND_INT, every parameter for PARAM_SET)."""
    msgs = [setpoint(math.radians(0.5), 0.2)]
    cmds = [(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0), (mav.MAV_CMD_DO_SET_MODE, 1.0, 19.0),
            (mav.MAV_CMD_REQUEST_MESSAGE, 148.0, 0.0),
            (mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 200000.0),
            (mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1.0, 0.0),
            (mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1.0, 0.0)]
    for c, p1, p2 in cmds:
        msgs.append(command(c, p1, p2))
        msgs.append(mav.MAVLink_command_int_message(1, 1, 0, c, 0, 0, p1, p2, 0, 0, 0, 0, 0.0))
    for name, sp in rig.link.param_specs().items():
        msgs.append(mav.MAVLink_param_set_message(1, 1, name.encode(), sp.get(), sp.ptype))
    return msgs


def _fins_finite(rig: Rig, img: Image) -> None:
    for _tick, out in rig.fin_cmds:
        assert out is not None
        for fin, lim in zip(("Stern", "Rudder"), img.cmd_limit, strict=True):
            assert isinstance(out[fin], int) and abs(out[fin]) <= lim, (fin, out)
    assert all(isinstance(v, int) for v in rig.cc.command)
    assert all(math.isfinite(v) for v in rig.link._cmd_si)
    assert all(math.isfinite(v) for v in rig.link.params().values())


def test_no_non_finite_number_reaches_the_fins(rig: Rig, img: Image) -> None:
    """NaN, +inf and −inf in every float field of every accepted message: the fin commands
    stay integers within the deflection limit, every parameter and command finite, the link
    answers (nothing raises), and what uses the field counts the packet (non_finite, a refused
    PARAM_SET, a denied command)."""
    arm(rig)
    rig.send(setpoint(math.radians(1.0), 0.2))
    base = _accepted_messages(rig)
    sent = 0
    for msg in base:
        for field in _float_fields(type(msg)):
            for bad in NON_FINITE:
                m = copy.copy(msg)
                setattr(m, field, bad)
                rig.send(m)
                sent += 1
                rig.step(1)
        rig.send(setpoint(math.radians(1.0), 0.2))  # stay armed and commanded
        if rig.app.state != State.ACTIVE:
            arm(rig)
    assert sent > 250
    _fins_finite(rig, img)
    assert rig.count("non_finite") >= 6  # the setpoint's vz and yaw_rate
    assert rig.count("param_non_finite") == 3 * len(rig.link.param_specs())
    assert rig.link.params() == pytest.approx({n: sp.get()
                                               for n, sp in rig.link.param_specs().items()})


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=11,
                max_size=11), st.integers(0, 0xFFFF))
def test_fuzzed_setpoints_keep_the_fins_finite(rig: Rig, img: Image, fields: list[float],
                                               mask: int) -> None:
    """Any float32 in every field of SET_POSITION_TARGET_LOCAL_NED, any type_mask: fins stay
    integers within their limit, the command within the envelope."""
    if rig.app.state != State.ACTIVE:
        arm(rig)
    m = mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, mav.MAV_FRAME_LOCAL_NED,
                                                          mask, *fields)
    rig.gcs.mav.send(m)
    rig.poll_until(lambda: rig.count("rx_SET_POSITION_TARGET_LOCAL_NED") > 0)
    rig.step(1)
    _fins_finite(rig, img)
    lim = counts_of(img, math.radians(3.0), 3.6)
    assert all(abs(c) <= li + 1 for c, li in zip(rig.cc.command, lim, strict=True))


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(-32768, 32767), st.integers(-32768, 32767),
       st.lists(st.integers(0, 0xFFFF), min_size=8, max_size=8))
def test_fuzzed_sticks_keep_the_fins_finite(rig: Rig, img: Image, r: int, z: int,
                                            ch: list[int]) -> None:
    if rig.app.state != State.ACTIVE:
        arm(rig)
    rig.gcs.mav.send(mav.MAVLink_manual_control_message(1, 0, 0, z, r, 0))
    rig.gcs.mav.send(mav.MAVLink_rc_channels_override_message(1, 1, *ch))
    n = rig.count("rx_RC_CHANNELS_OVERRIDE")
    rig.poll_until(lambda: rig.count("rx_RC_CHANNELS_OVERRIDE") > n)
    rig.step(1)
    _fins_finite(rig, img)


@settings(max_examples=80, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(["FS_PILOT_TIMEOUT", "FS_GCS_TIMEOUT", "FS_SENS_TMO", "FS_HOLD",
                        "FS_FOLLOW_N", "FS_FOLLOW_DEG", "JS_RATE_FS", "JS_DEPTH_FS",
                        "JS_DEADZONE", "LIM_RATE", "LIM_DEPTH"]),
       st.floats(allow_nan=True, allow_infinity=True, width=32),
       st.sampled_from([mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT32,
                        mav.MAV_PARAM_TYPE_UINT8]))
def test_fuzzed_param_set_stays_in_range(rig: Rig, name: str, value: float,
                                         ptype: int) -> None:
    """Any float32 and type for any parameter: afterwards every parameter is inside its range,
    and a refused one was answered by PARAM_VALUE with the old value (checked through the
    link's counters: each PARAM_SET either applied or counted under one reason)."""
    before = dict(rig.link.counts)
    rig.gcs.mav.send(mav.MAVLink_param_set_message(1, 1, name.encode(), value, ptype))
    rig.poll_until(lambda: rig.count("rx_PARAM_SET") > before.get("rx_PARAM_SET", 0))
    reasons = ("param_out_of_range", "param_wrong_type", "param_non_finite")
    grew = sum(rig.count(k) - before.get(k, 0) for k in reasons)
    assert grew == rig.count("param_rejected") - before.get("param_rejected", 0) <= 1
    for n, sp in rig.link.param_specs().items():
        assert sp.lo - 1e-6 <= rig.link.params()[n] <= sp.hi + 1e-6, n


# ---------------------------------------------------------------------- reporting (issue §5)
def test_attitude_yaw_is_within_minus_pi_pi(rig: Rig) -> None:
    """A heading of 350° travels as −10° (MAVLink: yaw −π…π); VFR_HUD keeps 0…360."""
    rig.sensors["Psi"] = round(math.radians(350.0) / LSB["Psi"])
    rig.step(2)
    msgs = rig.collect()
    att = last_of(msgs, "ATTITUDE")
    assert att.yaw == pytest.approx(math.radians(-10.0), abs=1e-3)
    assert -math.pi <= att.yaw <= math.pi
    assert last_of(msgs, "VFR_HUD").heading == 350


def test_sys_status_reports_sensors_and_a_healthy_fence(rig: Rig) -> None:
    """Present, enabled, healthy: the sensors the firmware reads, the fin outputs, the pilot
    input; GEOFENCE healthy (so MAVProxy does not announce a fence breach); sensor frames stale
    → the sensors unhealthy."""
    rig.step(10)
    ss = last_of(rig.collect(), "SYS_STATUS")
    gyro = mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    assert ss.onboard_control_sensors_present & gyro
    assert ss.onboard_control_sensors_health & gyro
    assert ss.onboard_control_sensors_health & mav.MAV_SYS_STATUS_GEOFENCE
    rig.fresh = False
    rig.step(20)
    ss = last_of(rig.collect(), "SYS_STATUS")
    assert not ss.onboard_control_sensors_health & gyro


def test_protocol_version_packs_and_parses(rig: Rig) -> None:
    rig.send(command(mav.MAV_CMD_REQUEST_MESSAGE, float(MSG_ID_PROTOCOL_VERSION)))
    pv = last_of(rig.collect(), "PROTOCOL_VERSION")
    assert (pv.version, pv.min_version, pv.max_version) == (200, 200, 200)


def test_signature_rejections_are_counted_once(img: Image) -> None:
    """A packet with a bad signature is signature_rejected, not also malformed: errors_comm
    grows by one per rejected packet."""
    key = bytes(range(32))
    rig = Rig(img, key=key, gcs_key=key)
    try:
        forged = encoder(key=bytes(32))  # another key
        for _ in range(2):
            rig.gcs.write(bytes(GCS_HB.pack(forged)))
        rig.gcs.write(bytes(GCS_HB.pack(encoder())))  # unsigned
        rig.poll_until(lambda: rig.count("signature_rejected") >= 3)
        assert rig.count("malformed") == 0
        rig.step(10)
        ss = last_of(rig.collect(), "SYS_STATUS")
        assert ss.errors_comm == sum(rig.link.counts[k] for k in LINK_REJECTIONS) == 3
    finally:
        rig.close()


def test_lockstep_link_stamps_simulated_time_from_the_epoch(img: Image, tmp_path) -> None:
    """With an epoch the tlog's stamps and SYSTEM_TIME are the epoch plus tick / rate."""
    import struct

    from finhil.firmware_sim.command_computer import CommandComputer
    from finhil.tools.session.session import free_udp_port

    cc = CommandComputer(img, rate_hz=img.rate_hz)
    tlog = tmp_path / "t.tlog"
    link = MavlinkVehicle(cc, f"udpout:127.0.0.1:{free_udp_port()}", tlog=tlog,
                          rate_hz=img.rate_hz, controller=img.controller, epoch_s=1.7e9)
    for k in range(1, 31):
        link.poll(k)
        link.telemetry(k)
    link.close()
    data = tlog.read_bytes()
    stamps = []
    i = 0
    while i + 8 < len(data):
        stamps.append(struct.unpack(">Q", data[i:i + 8])[0])
        # the packet after the stamp: MAVLink 2 (0xFD), payload length at +1
        assert data[i + 8] == 0xFD
        n = data[i + 9]
        i += 8 + 10 + n + 2 + (13 if data[i + 10] & 1 else 0)
    assert stamps == sorted(stamps)
    assert stamps[-1] == int((1.7e9 + 30 / img.rate_hz) * 1e6)
    assert stamps[0] == int(1.7e9 * 1e6)


def test_other_system_over_the_ground_stations_socket_is_wrong_source(rig: Rig) -> None:
    """The address filter does not replace the system-id check."""
    rig.write(bytes(GCS_HB.pack(encoder(7))), "wrong_source")
    assert rig.count("wrong_peer") == 0
