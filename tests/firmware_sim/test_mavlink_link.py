"""The firmware's MAVLink 2 endpoint (issue 8 §1-§3): telemetry, the PARAM protocol, commands,
who may command (source system, signing, replays) and the operator-loss failsafe.

Each test runs a `finhil.firmware_sim.mavlink_link.MavlinkVehicle` around a `FirmwareApp` with a
verified image on ``udpout:127.0.0.1:PORT`` and an independent pymavlink ground station on
``udpin:127.0.0.1:PORT`` (`mavlink_support.Rig`). The test is the clock: it runs the periods in
the firmware node's order and feeds sensor frames built from raw counts, so every expected value
comes from the counts, the DBC's LSBs and the image's io table, not from the link's code.
Nothing here waits on time except for loopback delivery (a generous limit that only catches a
packet that never comes).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
from mavlink_support import (
    LSB,
    SETPOINT_MASK,
    Rig,
    arm,
    by_type,
    counts_of,
    encoder,
    key_file,
    near_counts,
    with_plant,
    with_ticks,
)
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.firmware_sim.app import FOLLOW_TOLERANCE_RAD, FaultBit, Params, State
from finhil.firmware_sim.image import Image
from finhil.firmware_sim.mavlink_link import load_key

STATUS_OF = {State.STANDBY: mav.MAV_STATE_STANDBY, State.ACTIVE: mav.MAV_STATE_ACTIVE,
             State.FAILSAFE: mav.MAV_STATE_CRITICAL}
F32 = 1e-6  # relative: telemetry floats travel as float32 (24-bit mantissa, 6e-8 relative)


def manual(r: int = 0, z: int = 500, target: int = 1) -> mav.MAVLink_manual_control_message:
    return mav.MAVLink_manual_control_message(target, 0, 0, z, r, 0)


def setpoint(yaw_rate: float, vz: float, mask: int = SETPOINT_MASK, target: int = 1,
             comp: int = 1) -> mav.MAVLink_set_position_target_local_ned_message:
    return mav.MAVLink_set_position_target_local_ned_message(
        0, target, comp, mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, 0, 0, vz, 0, 0, 0, 0, yaw_rate)


def command(cmd: int, p1: float = 0.0, p2: float = 0.0, target: int = 1,
            comp: int = 1) -> mav.MAVLink_command_long_message:
    return mav.MAVLink_command_long_message(target, comp, cmd, 0, p1, p2, 0, 0, 0, 0, 0)


# MAV_PARAM_TYPE_INT32, C-cast values
INT_PARAMS = {"FS_SENS_TMO", "FS_HOLD", "FS_FOLLOW_N", "SYS_FAILURE_EN"}


def param_set(name: str, value: float, ptype: int | None = None) -> mav.MAVLink_param_set_message:
    """PARAM_SET with the parameter's own type (as MAVProxy and QGC send it), or `ptype`."""
    if ptype is None:
        ptype = mav.MAV_PARAM_TYPE_INT32 if name in INT_PARAMS else mav.MAV_PARAM_TYPE_REAL32
    return mav.MAVLink_param_set_message(1, 1, name.encode(), value, ptype)


def texts(msgs: list) -> list[tuple[int, str]]:
    return [(m.severity, m.text) for m in by_type(msgs, "STATUSTEXT")]


def as_text(detail: str) -> str:
    """An event's detail as STATUSTEXT carries it (ASCII, 50 characters)."""
    return detail.replace("→", "->")[:50]


# ------------------------------------------------------------------------------- telemetry
def test_heartbeat_1hz_submarine_state_and_statustext(rig: Rig) -> None:
    """HEARTBEAT every 10 periods as a submarine; the armed flag, custom mode and system status
    follow STANDBY → ACTIVE → FAILSAFE (stale sensors: CRITICAL); SYS_STATUS with each
    heartbeat; one STATUSTEXT per state change (CRITICAL for the failsafe)."""
    states: dict[int, State] = {}

    def run(n: int) -> None:
        for _ in range(n):
            rig.step()
            states[rig.tick] = rig.app.state

    run(25)
    arm(rig)
    run(20)  # to tick 45
    rig.fresh = False  # the sensor frames stop: FAILSAFE after FS_SENS_TMO periods
    run(30)
    msgs = rig.collect()
    hbs = [(t, m) for t, m in with_ticks(msgs) if m.get_type() == "HEARTBEAT"]
    assert [t for t, _ in hbs] == list(range(10, 76, 10))
    for t, hb in hbs:
        assert hb.type == mav.MAV_TYPE_SUBMARINE
        assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.custom_mode == 19 and hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert hb.system_status == STATUS_OF[states[t]], t
        if states[t] != State.FAILSAFE:
            assert bool(hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED) == (
                states[t] == State.ACTIVE), t
    seen = {states[t] for t, _ in hbs}
    assert seen == {State.STANDBY, State.ACTIVE, State.FAILSAFE}
    sys_status = [t for t, m in with_ticks(msgs) if m.get_type() == "SYS_STATUS"]
    assert sys_status == [t for t, _ in hbs]
    # every state change once, in order; BOOT → STANDBY included (reported at the first period)
    states_seen = [e.kind for e in rig.app.events if e.kind in ("standby", "active", "failsafe")]
    assert states_seen == ["standby", "active", "failsafe"]
    # the command computer reports what the bus showed of the fin controller, and its own
    # operator loss; the state changes in the fin controller's own words
    events = [as_text(e.detail) for e in rig.cc.events]
    assert [e for e in events if "->" in e] == [as_text(e.detail) for e in rig.app.events]
    got = [t for _s, t in texts(msgs) if not t.startswith("rig-sentinel")]
    assert got == events
    failsafe = [s for s, t in texts(msgs) if "FAILSAFE" in t]
    assert failsafe == [mav.MAV_SEVERITY_CRITICAL]


def test_system_time_is_simulated_time(rig: Rig) -> None:
    """One SYSTEM_TIME per period, time_boot_ms = tick × 100 (the simulated clock, not the
    wall clock) and a plausible Unix time."""
    rig.step(37)
    st = by_type(rig.collect(), "SYSTEM_TIME")
    assert [m.time_boot_ms for m in st] == [100 * k for k in range(1, 38)]
    assert all(m.time_unix_usec > 1_600_000_000 * 10**6 for m in st)


def test_attitude_vfr_hud_named_values_and_servos(rig: Rig, img: Image) -> None:
    """ATTITUDE, VFR_HUD (heading, speed, depth as negative altitude, climb = −ż),
    NAMED_VALUE_FLOAT (commanded and measured ψ̇, ż) and SERVO_OUTPUT_RAW (the FIN_CMD angles
    as 1500 ± 500 µs at the deflection limit), every second period, from raw sensor counts."""
    raw = {"Phi": 1000, "Theta": -2000, "Psi": round(math.radians(90.4) / LSB["Psi"]),
           "P": 300, "Q": -400, "R": 500, "U": round(15.0 / LSB["U"]), "Depth": 12_345,
           "DepthRate": -819, "PsiDot": 1311}
    rig.sensors.update(raw)
    si = {k: v * LSB[k] for k, v in raw.items()}
    arm(rig)
    rig.send(setpoint(math.radians(1.0), 0.25))
    rig.step(10)
    msgs = rig.collect()
    ticked = with_ticks(msgs)
    for name in ("ATTITUDE", "VFR_HUD", "SERVO_OUTPUT_RAW"):
        assert [t for t, m in ticked if m.get_type() == name] == [2, 4, 6, 8, 10], name
    att = by_type(msgs, "ATTITUDE")[-1]
    for field, sig in (("roll", "Phi"), ("pitch", "Theta"), ("yaw", "Psi"),
                       ("rollspeed", "P"), ("pitchspeed", "Q"), ("yawspeed", "R")):
        assert getattr(att, field) == pytest.approx(si[sig], rel=F32), field
    assert att.time_boot_ms == 1000
    hud = by_type(msgs, "VFR_HUD")[-1]
    assert hud.heading == 90  # 90.4° rounds to the whole degree the field carries
    assert hud.groundspeed == pytest.approx(15.0, rel=F32)
    assert hud.alt == pytest.approx(-12.345, rel=F32)
    assert hud.climb == pytest.approx(-si["DepthRate"], rel=F32) and hud.climb > 0
    named = {}
    for m in by_type(msgs, "NAMED_VALUE_FLOAT"):
        named[m.name] = m.value
    assert named["psidot"] == pytest.approx(si["PsiDot"], rel=F32)
    assert named["zdot"] == pytest.approx(si["DepthRate"], rel=F32)
    assert named["psidot_cmd"] == pytest.approx(math.radians(1.0), rel=F32)
    assert named["zdot_cmd"] == pytest.approx(0.25, rel=F32)
    # SERVO_OUTPUT_RAW of tick 10 against the FIN_CMD of tick 10 (±1 µs: the servo value is
    # rounded from the Q(cmd) angle, FIN_CMD holds it rounded to Q15)
    out = dict(rig.fin_cmds)[10]
    servo = next(m for t, m in ticked if m.get_type() == "SERVO_OUTPUT_RAW" and t == 10)
    for fin, raw_pwm in (("stern", servo.servo1_raw), ("rudder", servo.servo2_raw)):
        angle = out[fin.capitalize()] * 2.0**-15
        want = 1500 + 500 * angle / img.raw["fins"][fin]["max_deflection_rad"]
        assert abs(raw_pwm - want) <= 1.0, fin
    assert servo.servo3_raw == 1500  # the sail, locked at 0


def test_telemetry_survives_71_minutes(rig: Rig) -> None:
    """Telemetry at tick 42950 (4295 s): the µs timestamps of the MAVLink messages are uint32
    and wrap (the MAVLink definition); sending must not raise."""
    rig.link.telemetry(42_950)
    st = [m for m in rig.collect() if m.get_type() == "SERVO_OUTPUT_RAW"]
    assert st and st[0].time_usec == (4_295_000_000 & 0xFFFFFFFF)


# --------------------------------------------------------------------------- PARAM protocol
def _param_values(msgs: list) -> list:
    return by_type(msgs, "PARAM_VALUE")


def test_param_request_list_sends_every_parameter_once(rig: Rig) -> None:
    """PARAM_REQUEST_LIST → one PARAM_VALUE per parameter, indices 0…N−1 once each, the same
    param_count, the link's values; the names the issue asks for are there (limits, failsafe
    timeouts, joystick mapping) and fit MAVLink's 16 characters."""
    rig.send(mav.MAVLink_param_request_list_message(1, 1))
    pv = _param_values(rig.collect())
    params = rig.link.params()
    assert len(pv) == len(params)
    assert sorted(m.param_index for m in pv) == list(range(len(params)))
    assert {m.param_count for m in pv} == {len(params)}
    assert {m.param_id: m.param_value for m in pv} == pytest.approx(params, rel=F32)
    assert {"FS_PILOT_TIMEOUT", "FS_SENS_TMO", "JS_RATE_FS", "JS_DEPTH_FS", "JS_DEADZONE",
            "LIM_RATE", "LIM_DEPTH"} <= set(params)
    assert all(len(n) <= 16 for n in params)
    specs = rig.link.param_specs()
    assert all(m.param_type == specs[m.param_id].ptype for m in pv)
    assert {m.param_id for m in pv if m.param_type == mav.MAV_PARAM_TYPE_INT32} == INT_PARAMS
    assert params["FS_PILOT_TIMEOUT"] == 3.0  # the default


def test_param_request_read_by_name_and_by_index(rig: Rig) -> None:
    """By name (index −1) and by index; an unknown name or an index past the end is counted
    and answered by nothing."""
    names = list(rig.link.params())
    rig.send(mav.MAVLink_param_request_read_message(1, 1, b"JS_DEADZONE", -1))
    rig.send(mav.MAVLink_param_request_read_message(1, 1, b"", 3))
    rig.send(mav.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
    rig.send(mav.MAVLink_param_request_read_message(1, 1, b"", len(names)))
    pv = _param_values(rig.collect())
    assert [(m.param_id, m.param_index) for m in pv] == [
        ("JS_DEADZONE", names.index("JS_DEADZONE")), (names[3], 3)]
    assert pv[0].param_value == pytest.approx(0.05, rel=F32)
    assert rig.count("param_unknown") == 2


def test_param_set_applies_and_echoes(rig: Rig) -> None:
    """PARAM_SET changes the parameters (FS_PILOT_TIMEOUT in seconds → the command computer's
    pilot timeout in periods; FS_SENS_TMO → the fin controller's sensor_timeout, by OP_PARAM at
    the next period) and is echoed by PARAM_VALUE with its index."""
    names = list(rig.link.params())
    rig.send(param_set("FS_PILOT_TIMEOUT", 1.5))
    rig.send(param_set("FS_SENS_TMO", 8))
    rig.send(param_set("JS_DEADZONE", 0.1))
    pv = _param_values(rig.collect())
    assert [(m.param_id, round(m.param_value, 6), m.param_index, m.param_count) for m in pv] == [
        ("FS_PILOT_TIMEOUT", 1.5, names.index("FS_PILOT_TIMEOUT"), len(names)),
        ("FS_SENS_TMO", 8.0, names.index("FS_SENS_TMO"), len(names)),
        ("JS_DEADZONE", 0.1, names.index("JS_DEADZONE"), len(names))]
    assert rig.cc.pilot_timeout == 15  # 1.5 s at 10 Hz
    assert rig.app.params.sensor_timeout == 5  # on its way: OP_PARAM before the next SYNC
    rig.step()
    assert rig.app.params.sensor_timeout == 8 == rig.cc.params.sensor_timeout
    assert not rig.app.refused
    assert rig.link.params()["JS_DEADZONE"] == pytest.approx(0.1, rel=F32)


def test_param_set_timeout_changes_the_operator_failsafe(rig: Rig) -> None:
    """The new FS_PILOT_TIMEOUT is the one the failsafe uses: with 1.5 s the operator is lost 16
    periods after the last command (the application's test is `> timeout`), not 31."""
    rig.send(param_set("FS_PILOT_TIMEOUT", 1.5))
    arm(rig)
    rig.send(manual(r=600))
    last = rig.tick
    rig.step(40)
    lost = [e.tick for e in rig.cc.events if e.kind == "operator_lost"]
    assert lost == [last + 16]


@pytest.mark.parametrize(("name", "value", "ptype", "why"), [
    ("JS_DEADZONE", 1.5, None, "param_out_of_range"),
    ("JS_DEADZONE", -0.1, None, "param_out_of_range"),
    ("FS_SENS_TMO", -1.0, None, "param_out_of_range"),
    ("FS_SENS_TMO", 2.5, None, "param_wrong_type"),  # a fraction for an integer
    ("FS_SENS_TMO", 8.0, mav.MAV_PARAM_TYPE_UINT8, "param_wrong_type"),
    ("FS_SENS_TMO", 8.5, mav.MAV_PARAM_TYPE_REAL32, "param_wrong_type"),
    ("LIM_RATE", 2.0, mav.MAV_PARAM_TYPE_INT32, "param_wrong_type"),
    ("FS_PILOT_TIMEOUT", 0.0, None, "param_out_of_range"),
    ("FS_PILOT_TIMEOUT", 1e30, None, "param_out_of_range"),  # the failsafe cannot be removed
    ("FS_GCS_TIMEOUT", 1e30, None, "param_out_of_range"),
    ("LIM_RATE", 1e30, None, "param_out_of_range"),  # nor the envelope widened
    ("LIM_RATE", 3.5, None, "param_out_of_range"),
    ("LIM_DEPTH", 1e30, None, "param_out_of_range"),
    ("JS_RATE_FS", 1e30, None, "param_out_of_range"),
    ("JS_DEPTH_FS", 1e30, None, "param_out_of_range"),
    ("LIM_RATE", math.nan, None, "param_non_finite"),
    ("LIM_DEPTH", math.inf, None, "param_non_finite"),
    ("FS_HOLD", -math.inf, None, "param_non_finite"),
    ("JS_RATE_FS", -3.0, None, "param_out_of_range")])
def test_param_set_invalid_is_rejected_and_answered(rig: Rig, name: str, value: float,
                                                    ptype: int | None, why: str) -> None:
    """Out of range, the wrong type (or a fraction for an integer), not finite: nothing
    changes, the rejection is counted by its reason and reported by STATUSTEXT, and PARAM_VALUE
    answers with the value still in force (so a ground station shows the refusal instead of
    timing out)."""
    before = (rig.link.params(), copy.copy(rig.app.params))
    rig.send(param_set(name, value, ptype), key="param_rejected")
    msgs = rig.collect()
    pv = _param_values(msgs)
    assert [(m.param_id, m.param_value) for m in pv] == [
        (name, pytest.approx(before[0][name], rel=F32))]
    rig.step()  # no OP_PARAM went out
    assert (rig.link.params(), rig.app.params) == before
    assert rig.count("param_rejected") == 1 and rig.count(why) == 1
    assert any(name in t and "rejected" in t for _s, t in texts(msgs))


def test_integer_parameter_as_a_real32_number(rig: Rig) -> None:
    """MAVProxy sends every PARAM_SET of an ArduPilot vehicle as REAL32: an integral value for
    an integer parameter is taken, and answered with the parameter's own type."""
    rig.send(param_set("FS_SENS_TMO", 8.0, mav.MAV_PARAM_TYPE_REAL32))
    pv = _param_values(rig.collect())
    assert [(m.param_id, m.param_value, m.param_type) for m in pv] == [
        ("FS_SENS_TMO", 8.0, mav.MAV_PARAM_TYPE_INT32)]
    rig.step()
    assert rig.app.params.sensor_timeout == 8


def test_param_set_unknown_name_is_rejected(rig: Rig) -> None:
    """An unknown name: counted, reported, no PARAM_VALUE (there is no value to show)."""
    before = rig.link.params()
    rig.send(param_set("NOT_A_PARAM", 1.0), key="param_rejected")
    msgs = rig.collect()
    assert _param_values(msgs) == []
    assert rig.link.params() == before and rig.count("param_unknown") == 1


def test_every_parameter_has_type_range_unit_and_its_default_inside(rig: Rig) -> None:
    with_plant(rig)  # (SYS_FAILURE_EN = 1 needs the plant in reach)
    for name, sp in rig.link.param_specs().items():
        assert sp.unit and sp.lo < sp.hi, name
        assert sp.lo <= rig.link.params()[name] <= sp.hi, name
        assert rig.link.check_param(name, sp.hi) is None
        over = sp.hi + 1 if sp.integer else sp.hi * 1.01 + 1e-3
        assert rig.link.check_param(name, over) == "param_out_of_range"


# -------------------------------------------------------------------------------- commands
def _js_expected(x: int, neutral: int, half: float, fs: float, dz: float) -> float:
    """The documented joystick mapping, written out: the deflection as a fraction of the half
    range; nothing inside the deadzone; outside it the rest of the travel rescaled so full
    deflection still gives full scale."""
    f = (x - neutral) / half
    if abs(f) <= dz:
        return 0.0
    f = max(-1.0, min(1.0, f))
    return math.copysign((abs(f) - dz) / (1 - dz), f) * fs


@pytest.mark.parametrize(("r", "z"), [
    (1000, 500), (-1000, 500), (0, 1000), (0, 0), (50, 525), (-40, 480), (100, 500),
    (525, 700), (-777, 123), (1000, 1000), (-1000, 0)])
def test_manual_control_mapping(rig: Rig, img: Image, r: int, z: int) -> None:
    """MANUAL_CONTROL → the raw command counts the application receives: r ±1000 ↔
    ±JS_RATE_FS °/s, z 0…1000 with 500 neutral and z above 500 up (negative ż) ↔ ∓JS_DEPTH_FS
    m/s, JS_DEADZONE around neutral (the defaults 3 °/s, 3 m/s, 0.05)."""
    rig.send(manual(r=r, z=z))
    rate = math.radians(_js_expected(r, 0, 1000, 3.0, 0.05))
    depth = -_js_expected(z, 500, 500, 3.0, 0.05)
    assert near_counts(rig.cc.command, counts_of(img, rate, depth)), (rig.cc.command, rate,
                                                                        depth)
    assert rig.count("clamped") == 0  # full scale is exactly the envelope, not beyond it
    if z > 500 + 25:
        assert rig.cc.command[1] < 0


def test_manual_control_follows_its_parameters(rig: Rig, img: Image) -> None:
    """JS_RATE_FS, JS_DEPTH_FS and JS_DEADZONE set over PARAM_SET change the mapping."""
    for name, v in (("JS_RATE_FS", 2.0), ("JS_DEPTH_FS", 1.0), ("JS_DEADZONE", 0.2)):
        rig.send(param_set(name, v))
    rig.send(manual(r=150, z=590))  # both inside the 20 % deadzone
    assert rig.cc.command == [0, 0]
    rig.send(manual(r=-1000, z=1000))
    assert near_counts(rig.cc.command, counts_of(img, math.radians(-2.0), -1.0))
    rig.send(manual(r=600, z=300))
    want = counts_of(img, math.radians(2.0 * 0.4 / 0.8), 1.0 * 0.2 / 0.8)
    assert near_counts(rig.cc.command, want)


def test_setpoint_with_vz_and_yaw_rate(rig: Rig, img: Image) -> None:
    """SET_POSITION_TARGET_LOCAL_NED selecting only vz and yaw_rate sets both exactly; a mask
    that ignores one of them (MAVProxy's `velocity` sends vx, vy, vz and ignores yaw_rate)
    changes only the other."""
    rig.send(setpoint(math.radians(-1.3), 0.4))
    assert near_counts(rig.cc.command, counts_of(img, math.radians(-1.3), 0.4))
    rig.send(setpoint(math.radians(2.0), -0.7, mask=4039))  # vz used, yaw_rate ignored
    assert near_counts(rig.cc.command, counts_of(img, math.radians(-1.3), -0.7))
    rig.send(setpoint(math.radians(0.5), 2.0, mask=SETPOINT_MASK | 0x020))  # vz ignored
    assert near_counts(rig.cc.command, counts_of(img, math.radians(0.5), -0.7))
    assert rig.count("setpoint_unsupported") == 0


@pytest.mark.parametrize("mask", [0, 0x0FF8, SETPOINT_MASK & ~0x004, SETPOINT_MASK & ~0x040,
                                  SETPOINT_MASK & ~0x400, SETPOINT_MASK | 0x020 | 0x800])
def test_setpoint_asking_for_other_control_is_refused(rig: Rig, mask: int) -> None:
    """Position, acceleration or yaw-angle control (or a setpoint that selects nothing the
    vehicle can follow) is refused, counted, and changes nothing."""
    rig.send(setpoint(math.radians(1.0), 0.5))
    before = list(rig.cc.command)
    rig.send(setpoint(math.radians(-2.0), -1.0, mask=mask))
    assert rig.cc.command == before
    assert rig.count("setpoint_unsupported") == 1


def _acks(rig: Rig) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in by_type(rig.collect(), "COMMAND_ACK")]


def test_arm_disarm_with_ack(rig: Rig) -> None:
    """ARM_DISARM: STANDBY → ACTIVE → STANDBY, each ACCEPTED; arming when armed is ACCEPTED
    too; the ACK goes to the sender; the fin controller follows at the next period."""
    ad = mav.MAV_CMD_COMPONENT_ARM_DISARM
    rig.send(command(ad, 1.0))
    rig.step()
    assert rig.app.state == State.ACTIVE
    rig.send(command(ad, 1.0))
    rig.step()
    rig.send(command(ad, 0.0))
    rig.step()
    assert rig.app.state == State.STANDBY
    acks = by_type(rig.collect(), "COMMAND_ACK")
    assert [(m.command, m.result) for m in acks] == [(ad, mav.MAV_RESULT_ACCEPTED)] * 3
    assert {(m.target_system, m.target_component) for m in acks} == {(255, 190)}


def test_arm_without_a_verified_image_is_denied() -> None:
    """A vehicle stuck in BOOT (no verified image) answers ARM with DENIED."""
    rig = Rig(None)
    try:
        rig.send(command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
        assert rig.app.state == State.BOOT
        assert _acks(rig) == [(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_DENIED)]
    finally:
        rig.close()


def test_do_set_mode(rig: Rig) -> None:
    """DO_SET_MODE as ArduPilot answers it: ArduSub MANUAL (19) ACCEPTED; another custom mode
    FAILED (the vehicle cannot enter it); without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED DENIED."""
    sm = mav.MAV_CMD_DO_SET_MODE
    flag = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    for mode in (19, 0, 2, 4):
        rig.send(command(sm, flag, mode))
    rig.send(command(sm, mav.MAV_MODE_FLAG_SAFETY_ARMED, 19))
    assert _acks(rig) == ([(sm, mav.MAV_RESULT_ACCEPTED)] + [(sm, mav.MAV_RESULT_FAILED)] * 3
                          + [(sm, mav.MAV_RESULT_DENIED)])
    assert rig.app.state == State.STANDBY


@pytest.mark.parametrize("cmd", [0, 31000, 65535])
def test_unknown_command_is_unsupported(rig: Rig, cmd: int) -> None:
    """Unknown commands (0; 31000; 65535) are answered UNSUPPORTED,
    counted, and leave the vehicle as it was."""
    arm(rig)
    rig.send(command(cmd, 1.0, 1.0))
    assert _acks(rig) == [(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_ACCEPTED),
                          (cmd, mav.MAV_RESULT_UNSUPPORTED)]
    assert rig.count("command_unsupported") == 1
    assert rig.app.state == State.ACTIVE
    rig.step(3)  # and the vehicle carries on


def test_request_data_stream_is_tolerated(rig: Rig, img: Image) -> None:
    """REQUEST_DATA_STREAM (MAVProxy and QGroundControl send it): accepted silently; the
    telemetry and commands carry on."""
    rig.send(mav.MAVLink_request_data_stream_message(1, 1, 0, 4, 1))
    rig.send(mav.MAVLink_request_data_stream_message(1, 1, 10, 0, 0))
    rig.step(2)
    rig.send(setpoint(math.radians(0.7), 0.1))
    assert near_counts(rig.cc.command, counts_of(img, math.radians(0.7), 0.1))
    assert by_type(rig.collect(), "SYSTEM_TIME")


def test_beyond_envelope_is_clamped_reported_once_counted_each_time(rig: Rig,
                                                                    img: Image) -> None:
    """A bearing-rate setpoint beyond LIM_RATE (3 °/s) and a depth rate beyond LIM_DEPTH
    (3.6 m/s for psi-zdot) become the envelope's edge; each kind is reported once by
    STATUSTEXT and counted every time."""
    for _ in range(3):
        rig.send(setpoint(math.radians(10.0), 0.0))
    assert near_counts(rig.cc.command, counts_of(img, math.radians(3.0), 0.0))
    for _ in range(2):
        rig.send(setpoint(math.radians(-1.0), -5.0))
    assert rig.link.params()["LIM_DEPTH"] == 3.6
    assert near_counts(rig.cc.command, counts_of(img, math.radians(-1.0), -3.6))
    assert rig.count("clamped") == 5
    warn = [t for s, t in texts(rig.collect()) if "clamp" in t]
    assert len(warn) == 2 and len(set(warn)) == 2


def test_lim_rate_parameter_moves_the_envelope(rig: Rig, img: Image) -> None:
    """With LIM_RATE = 1 °/s a full-scale joystick (3 °/s) is clamped to 1 °/s."""
    rig.send(param_set("LIM_RATE", 1.0))
    rig.send(manual(r=1000))
    assert near_counts(rig.cc.command, counts_of(img, math.radians(1.0), 0.0))
    assert rig.count("clamped") == 1


# ------------------------------------------------------------------------ who may command
def test_other_source_system_is_ignored(rig: Rig, img: Image) -> None:
    """Commands, arming and parameter changes from a system other than the ground station
    (255) are ignored and counted, whatever they carry."""
    rig.send(setpoint(math.radians(1.0), 0.2))
    before = list(rig.cc.command)
    other = encoder(src_system=42)
    for m in (manual(r=-1000, z=0), setpoint(math.radians(-2.0), 1.0),
              command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), param_set("FS_PILOT_TIMEOUT", 9.0),
              mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)):
        rig.write(m.pack(other), "wrong_source")
    assert rig.cc.command == before
    assert rig.app.state == State.STANDBY
    assert rig.link.params()["FS_PILOT_TIMEOUT"] == 3.0
    assert rig.count("wrong_source") == 5
    assert _acks(rig) == []


def test_load_key_reads_64_hex_and_refuses_others(tmp_path: Path) -> None:
    """The key file: 32 bytes as 64 hexadecimal characters (whitespace around is allowed)."""
    key = bytes(range(32))
    assert load_key(key_file(tmp_path / "k", key)) == key
    for bad in ("00" * 31, "00" * 33, "zz" * 32, ""):
        (tmp_path / "bad").write_text(bad)
        with pytest.raises(ValueError, match="64 hexadecimal"):
            load_key(tmp_path / "bad")


@pytest.fixture
def signed(img: Image, tmp_path: Path):
    """Vehicle and ground station sharing one key file."""
    key = load_key(key_file(tmp_path / "signing.key", bytes.fromhex("5a" * 16 + "c3" * 16)))
    r = Rig(img, key=key, gcs_key=key)
    yield r, key
    r.close()


def test_signed_link_accepts_the_ground_station(signed, img: Image) -> None:
    """With the key on both sides, the ground station's signed commands take effect and the
    vehicle signs its own packets."""
    rig, _key = signed
    rig.send(setpoint(math.radians(1.0), 0.3))
    assert near_counts(rig.cc.command, counts_of(img, math.radians(1.0), 0.3))
    arm(rig)
    rig.step(10)
    msgs = rig.collect()
    assert msgs and all(m._signed for m in msgs)


def test_unsigned_commands_are_rejected(signed) -> None:
    """Unsigned packets from the right system do not take effect and are counted."""
    rig, _key = signed
    plain = encoder()
    before = list(rig.cc.command)
    rig.write(manual(r=1000, z=0).pack(plain), "signature_rejected")
    rig.write(command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).pack(plain), "signature_rejected")
    rig.write(param_set("LIM_RATE", 9.0).pack(plain), "signature_rejected")
    assert rig.cc.command == before and rig.app.state == State.STANDBY
    assert rig.link.params()["LIM_RATE"] == 3.0
    assert rig.count("rx_MANUAL_CONTROL") == 0 and rig.count("rx_COMMAND_LONG") == 0


def test_unsigned_rejections_have_their_own_counter(signed) -> None:
    """The summary's unsigned_rejected counts the unsigned packets refused."""
    rig, _key = signed
    rig.write(manual(r=1000).pack(encoder()), "signature_rejected")
    assert rig.count("unsigned_rejected") == 1
    assert rig.count("bad_signature") == 0


def test_wrongly_signed_commands_are_rejected(signed) -> None:
    """Packets signed with another key (same system, component and link id) do not take
    effect and are counted as bad signatures."""
    rig, key = signed
    wrong = encoder(key=bytes(b ^ 1 for b in key), link_id=rig.gcs.mav.signing.link_id)
    before = list(rig.cc.command)
    rig.write(manual(r=-1000, z=1000).pack(wrong), "bad_signature")
    rig.write(command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).pack(wrong), "bad_signature")
    assert rig.cc.command == before and rig.app.state == State.STANDBY
    assert rig.count("bad_signature") == 2 and rig.count("signature_rejected") == 2


def test_replayed_command_is_refused(signed, img: Image) -> None:
    """Resending the identical bytes of a signed packet (a disarm recorded and played back
    after the operator re-armed) is refused: its timestamp is not newer than the stream's."""
    rig, _key = signed
    ad = mav.MAV_CMD_COMPONENT_ARM_DISARM
    arm(rig)
    disarm = command(ad, 0.0).pack(rig.gcs.mav)
    rig.write(disarm, "rx_COMMAND_LONG")
    rig.step()
    assert rig.app.state == State.STANDBY
    arm(rig)
    rig.write(disarm, "bad_signature")  # the replay
    rig.step()
    assert rig.app.state == State.ACTIVE
    sp = setpoint(math.radians(0.5), 0.5).pack(rig.gcs.mav)
    rig.write(sp, "rx_SET_POSITION_TARGET_LOCAL_NED")
    rig.send(setpoint(0.0, 0.0))
    rig.write(sp, "bad_signature")
    assert near_counts(rig.cc.command, (0, 0))
    assert rig.count("bad_signature") == 2


def test_wrongly_signed_packet_cannot_lock_out_the_operator(signed, img: Image) -> None:
    """A forged packet with the ground station's ids and a timestamp years ahead is rejected
    and leaves the genuine stream working."""
    rig, _key = signed
    forger = encoder(key=bytes(32), link_id=rig.gcs.mav.signing.link_id)
    forger.signing.timestamp = 2**48 - 100
    rig.write(manual(r=1000).pack(forger), "bad_signature")
    handled = rig.count("rx_SET_POSITION_TARGET_LOCAL_NED") + rig.count("bad_signature")
    rig.gcs.mav.send(setpoint(math.radians(-1.0), 0.2))  # genuine, correctly signed
    rig.poll_until(lambda: rig.count("rx_SET_POSITION_TARGET_LOCAL_NED")
                   + rig.count("bad_signature") > handled)
    assert rig.count("bad_signature") == 1
    assert near_counts(rig.cc.command, counts_of(img, math.radians(-1.0), 0.2))


# -------------------------------------------------------------------- operator-loss failsafe
def test_operator_loss_holds_course_and_depth(rig: Rig, img: Image) -> None:
    """No MANUAL_CONTROL, setpoint or heartbeat for FS_PILOT_TIMEOUT (3 s = 30 periods): from the
    31st period the firmware steps with commands (0, 0) — its fin commands are those of a twin
    commanded (0, 0) at that period and differ from a twin still holding the old command —
    with the OPERATOR_LOST fault and a CRITICAL STATUSTEXT. A command brings it back."""
    arm(rig)
    rig.send(setpoint(math.radians(2.0), 0.5))
    t_cmd = rig.tick
    loss = t_cmd + 31
    rig.step(loss - 1 - rig.tick)
    assert not rig.app.faults & (1 << FaultBit.OPERATOR_LOST)
    held, still = copy.deepcopy(rig.app), copy.deepcopy(rig.app)
    held.set_command((0, 0), loss)
    still.set_command(tuple(rig.cc.command), loss)
    twins: dict[str, list] = {"held": [], "still": []}
    for _ in range(20):
        rig.step()
        for name, app in (("held", held), ("still", still)):
            rig.feed(app, rig.tick)
            twins[name].append(app.on_sync(rig.tick))
    ours = [o for _t, o in rig.fin_cmds[-20:]]
    assert ours == twins["held"]
    assert ours != twins["still"]
    assert [e.tick for e in rig.cc.events if e.kind == "operator_lost"] == [loss]
    assert rig.app.faults & (1 << FaultBit.OPERATOR_LOST)
    lost = [(s, t) for s, t in texts(rig.collect()) if "no pilot" in t]
    assert lost == [(mav.MAV_SEVERITY_CRITICAL, "no pilot input: holding course and depth")]
    rig.send(manual(r=500))
    rig.step()
    assert not rig.app.faults & (1 << FaultBit.OPERATOR_LOST)


def test_ground_station_heartbeat_does_not_keep_the_command(rig: Rig, img: Image) -> None:
    """A ground station that only sends its HEARTBEAT (1 Hz) is there, but its pilot is not:
    the pilot-input failsafe holds course and depth after FS_PILOT_TIMEOUT (issue 15: a heartbeat
    alone does not refresh commands), and the ground-station failsafe stays off."""
    arm(rig)
    rig.send(setpoint(math.radians(1.7), 0.0))
    t_cmd = rig.tick
    for _ in range(6):
        rig.step(10)
        rig.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                               mav.MAV_STATE_ACTIVE, 3))
    assert [e.tick for e in rig.cc.events if e.kind == "operator_lost"] == [t_cmd + 31]
    assert not [e for e in rig.cc.events if e.kind == "gcs_lost"]
    assert rig.cc.pilot_lost and not rig.cc.gcs_lost
    assert rig.cc.command == [0, 0]


def test_commanded_telemetry_shows_the_failsafe_command(rig: Rig) -> None:
    """What the ground station shows as commanded is what the firmware follows."""
    arm(rig)
    rig.send(setpoint(math.radians(2.0), 0.5))
    rig.step(40)
    named = {m.name: m.value for m in by_type(rig.collect(), "NAMED_VALUE_FLOAT")}
    assert rig.app.faults & (1 << FaultBit.OPERATOR_LOST)
    assert (named["psidot_cmd"], named["zdot_cmd"]) == (0.0, 0.0)


# ------------------------------------------------------------------------------------ tlog
def test_tlog_records_both_directions(img: Image, tmp_path: Path) -> None:
    """The tlog holds what the vehicle received (the ground station's setpoint) and what it
    sent (heartbeats, SYSTEM_TIME), readable by pymavlink's tlog reader."""
    tlog = tmp_path / "mavlink.tlog"
    rig = Rig(img, tlog=tlog)
    try:
        rig.send(setpoint(math.radians(1.5), 0.1))
        rig.step(12)
        rig.collect()
    finally:
        rig.close()
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    seen: dict[tuple[str, int], int] = {}
    while (m := log.recv_match()) is not None:
        seen[(m.get_type(), m.get_srcSystem())] = seen.get((m.get_type(), m.get_srcSystem()),
                                                            0) + 1
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            assert m.yaw_rate == pytest.approx(math.radians(1.5), rel=F32)
    assert seen[("SET_POSITION_TARGET_LOCAL_NED", 255)] == 1
    assert seen[("HEARTBEAT", 1)] == 2  # the boot announcement and tick 10
    assert seen[("SYSTEM_TIME", 1)] == 12


def test_params_default_match_the_application(img: Image) -> None:
    """The parameters the link shows are the application's (periods shown in their unit)."""
    rig = Rig(img, params=Params(sensor_timeout=7, failsafe_hold=11, follow_periods=40))
    try:
        p = rig.link.params()
        assert (p["FS_SENS_TMO"], p["FS_HOLD"], p["FS_FOLLOW_N"]) == (7.0, 11.0, 40.0)
        # the tolerance in FIN_STATUS counts (2^-13 rad), shown in degrees
        counts = round(FOLLOW_TOLERANCE_RAD / 2.0**-13)
        assert p["FS_FOLLOW_DEG"] == pytest.approx(counts * 2.0**-13 * 180 / math.pi)
    finally:
        rig.close()
