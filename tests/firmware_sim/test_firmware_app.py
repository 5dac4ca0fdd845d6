"""The firmware application (issue 7 §2): state machine, bumpless arming, failsafes, the error
computation and FW_STATUS — driven directly through `FirmwareApp.on_frame/on_sync`, with frames
made by the real encoder and decoded by the firmware's raw decoder, no bus and no clock.

The expected values come from what the frames mean (DBC scalings: FIN_STATUS 2^-13 rad, FIN_CMD
2^-15 rad) and from the image's documented scaling e = Sy⁻¹(command − measured) in Q(qe), not
from the application's own arithmetic.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from hil_fixtures import (
    FIN_CMD_LSB,
    FIN_STATUS_LSB,
    channel,
    fin_status_frame,
    output_counts,
    raw_decoder,
    sensor_frames,
    shared_image,
    trim_theta,
)

from finhil.bus.codec import Decoder, Encoder
from finhil.bus.transport import open_bus
from finhil.firmware_sim.app import FOLLOW_TOLERANCE_RAD, FaultBit, FirmwareApp, Params, State
from finhil.firmware_sim.image import Image, ImageError, load
from finhil.firmware_sim.node import FirmwareNode

# the measured outputs the sensor frames carry in these tests: near the design point
PSIDOT = -0.0185  # rad/s
ZDOT = 0.046  # m/s
STERN_ACTUAL = math.radians(3.0)  # fin angles FIN_STATUS reports, far from trim
RUDDER_ACTUAL = math.radians(-4.0)


@pytest.fixture(scope="module")
def img(tmp_path_factory: pytest.TempPathFactory) -> Image:
    """The session's psi-zdot image."""
    return load(shared_image(tmp_path_factory))


class Rig:
    """An app and the frames it is fed: sensors and FIN_STATUS each tick, as the plant sends."""

    def __init__(self, img: Image, params: Params | None = None) -> None:
        self.img = img
        self.app = FirmwareApp(img, params or Params())
        self.enc = Encoder()
        self.dec = raw_decoder()
        self.psidot, self.zdot = PSIDOT, ZDOT
        self.theta = trim_theta(img)  # the pitch loop adds nothing at its trim
        self.stern, self.rudder = STERN_ACTUAL, RUDDER_ACTUAL
        self.limited = False
        self.trim: tuple[int, int] | None = None

    def measured_counts(self) -> tuple[int, int]:
        """The raw counts of the outputs the sensor frames carry (a command equal to them makes
        the error zero)."""
        return output_counts(self.img, (self.psidot, self.zdot))

    def feed(self, tick: int, sensors: bool = True, status: bool = True) -> None:
        """The frames before SYNC(tick)."""
        msgs = sensor_frames(self.enc, self.psidot, self.zdot, self.theta) if sensors else []
        if status:
            msgs.append(fin_status_frame(self.enc, self.stern, self.rudder,
                                         rate_limited=self.limited))
        for m in msgs:
            fr = self.dec.decode(m)
            assert fr is not None
            self.app.on_frame(fr, tick)

    def period(self, tick: int, *, sensors: bool = True, status: bool = True,
               command: tuple[int, int] | None = None) -> dict | None:
        """One period: frames, the operator's command (if any), SYNC."""
        self.feed(tick, sensors, status)
        if command is not None:
            self.app.set_command(command, tick)
        return self.app.on_sync(tick)

    def status_counts(self) -> tuple[int, int]:
        """FIN_STATUS's angles as the firmware received them (2^-13 rad counts)."""
        return round(self.stern / FIN_STATUS_LSB), round(self.rudder / FIN_STATUS_LSB)


def armed(img: Image, params: Params | None = None, tick: int = 1) -> Rig:
    """A rig armed at `tick` (one STANDBY period first), commanded to what it measures."""
    rig = Rig(img, params)
    out = rig.period(0, command=rig.measured_counts())
    rig.trim = (out["Stern"], out["Rudder"])  # STANDBY commands trim (test_standby_outputs_trim)
    assert rig.app.arm(tick)
    return rig


def fin_cmd_rad(out: dict) -> tuple[float, float]:
    """FIN_CMD raw counts → stern, rudder in rad."""
    return out["Stern"] * FIN_CMD_LSB, out["Rudder"] * FIN_CMD_LSB


def all_ints(d: dict) -> Iterator[bool]:
    """Whether each value is a plain int (not a float, not a bool)."""
    return (type(v) is int for v in d.values())


# ------------------------------------------------------------------------------ boot


def test_boot_to_standby_with_a_verified_image(img: Image) -> None:
    """A verified image: BOOT → STANDBY at once, no fault, the event names the image's CRC."""
    app = FirmwareApp(img)
    assert app.state == State.STANDBY
    assert app.faults == 0
    assert [e.kind for e in app.events] == ["standby"]
    assert img.raw["crc32"] in app.events[0].detail


def test_bad_image_stays_in_boot(img: Image, tmp_path: Path) -> None:
    """A corrupted image file is refused by the loader; without an image the firmware stays in
    BOOT with IMAGE_INVALID, cannot be armed and sends no fin command (on_sync → None)."""
    raw = json.loads(Path(img.path).read_text())
    raw["compensator"]["A"][0][0] += 1  # one coefficient changed, CRC not updated
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(raw))
    with pytest.raises(ImageError, match="CRC mismatch"):
        load(bad)
    app = FirmwareApp(None)
    assert app.state == State.BOOT
    assert app.faults == 1 << FaultBit.IMAGE_INVALID
    assert not app.arm(1)
    for tick in range(3):
        assert app.on_sync(tick) is None
    assert app.state == State.BOOT
    Encoder().encode("FW_STATUS", app.status_raw(), raw=True)  # still reports its status


def test_node_without_image_reports_boot_and_sends_no_fin_cmd(img: Image) -> None:
    """On the bus, SYNC to an image-less firmware node: FW_STATUS (BOOT, IMAGE_INVALID) and the
    heartbeat (BOOT_UP) come back, FIN_CMD does not (the servos will time out to trim)."""
    spec = channel("fw-boot")
    fw_bus, other = open_bus(spec), open_bus(spec)
    try:
        node = FirmwareNode(FirmwareApp(None), fw_bus, 10)
        assert node.handle(Encoder().encode("SYNC", {"Tick": 0}))
        dec = Decoder()
        got = []
        while (m := other.recv(timeout=0.5)) is not None:
            got.append(dec.decode(m))
        names = [f.name for f in got]
        assert names == ["FW_STATUS", "HB_FIRMWARE"]
        assert got[0].raw["State"] == State.BOOT
        assert got[0].raw["Faults"] == 1 << FaultBit.IMAGE_INVALID
        assert got[1].raw["NmtState"] == 0
    finally:
        fw_bus.shutdown()
        other.shutdown()


@pytest.mark.parametrize("kind", ["lockstep", "virtual"])
def test_node_receives_only_the_frames_it_reads(kind: str) -> None:
    """The node's acceptance filters: on the lockstep bus (filtered at delivery) the plant's
    diagnostic truth and heartbeats never reach it (nothing to ignore); on python-can's virtual
    bus (which would filter inside recv) it takes every frame and ignores them. Either way the
    frames it reads arrive and SYNC runs the step."""
    spec = f"{kind}:{channel('fw-filters').split(':', 1)[1]}"
    fw_bus, other = open_bus(spec), open_bus(spec)
    try:
        node = FirmwareNode(FirmwareApp(None), fw_bus, 10)
        enc = Encoder()
        other.send(enc.encode("DIAG_POS_XY", {"X": 1.0, "Y": 2.0}))
        other.send(enc.encode("HB_PLANT", {"NmtState": 5}, raw=True))
        other.send(enc.encode("FIN_STATUS", {s.name: 0 for s in enc.db.get_message_by_name(
            "FIN_STATUS").signals if s.name not in ("CRC", "Counter")}, raw=True))
        other.send(enc.encode("SYNC", {"Tick": 0}))
        node.service()  # one pump takes everything that arrived
        assert node.syncs == 1 and node.filtered == (kind == "lockstep")
        assert node.dec.ignored == (0 if kind == "lockstep" else 2)
        assert node.dec.rejected_total == 0
        assert dict(node.dec.accepted) == {"FIN_STATUS": 1, "SYNC": 1}
    finally:
        fw_bus.shutdown()
        other.shutdown()


# ------------------------------------------------------------------- standby and arming


def test_standby_outputs_trim(img: Image) -> None:
    """STANDBY: whatever the sensors and the fins say, FIN_CMD is the design point's trim fins
    (image design_point, rad) to within one FIN_CMD LSB; the compensator is held (states 0)."""
    rig = Rig(img)
    trim = img.raw["design_point"]["trim_fins_rad"]
    for tick in range(5):
        out = rig.period(tick, command=(12345, -999))
        assert rig.app.state == State.STANDBY
        assert abs(out["Stern"] - trim["stern_rad"] / FIN_CMD_LSB) <= 1
        assert abs(out["Rudder"] - trim["rudder_rad"] / FIN_CMD_LSB) <= 1
        assert out["Sail"] == 0
        assert out["Tick"] == tick
        assert all(v == 0 for v in rig.app.comp.z)


def test_arm_is_bumpless(img: Image) -> None:
    """Armed with the fins at 3° and −4° (far from trim), the first FIN_CMD is where FIN_STATUS
    says the fins are, to within one FIN_CMD LSB — not the trim it commanded in STANDBY."""
    rig = Rig(img)
    standby = rig.period(0, command=rig.measured_counts())
    assert rig.app.arm(1)
    assert rig.app.state == State.ACTIVE
    out = rig.period(1, command=rig.measured_counts())
    s_counts, r_counts = rig.status_counts()
    assert abs(out["Stern"] - s_counts * FIN_STATUS_LSB / FIN_CMD_LSB) <= 1
    assert abs(out["Rudder"] - r_counts * FIN_STATUS_LSB / FIN_CMD_LSB) <= 1
    # the test can tell: trim is hundreds of LSB away
    assert abs(out["Stern"] - standby["Stern"]) > 1000
    assert abs(out["Rudder"] - standby["Rudder"]) > 1000
    assert [e.kind for e in rig.app.events][-1] == "active"
    assert "armed" in rig.app.events[-1].detail


def test_arm_without_fin_status_starts_at_trim(img: Image) -> None:
    """No FIN_STATUS received yet: nothing better is known than trim, so the integrators start
    there (bumpless with respect to the STANDBY command)."""
    rig = Rig(img)
    standby = rig.period(0, status=False, command=rig.measured_counts())
    assert rig.app.arm(1)
    out = rig.period(1, status=False, command=rig.measured_counts())
    assert abs(out["Stern"] - standby["Stern"]) <= 1
    assert abs(out["Rudder"] - standby["Rudder"]) <= 1


# ------------------------------------------------------------------- the error computation


def test_zero_error_keeps_the_integrators_still(img: Image) -> None:
    """Command = measured: the error is exactly 0, the compensator states stay 0 and the fin
    integrators do not move, period after period."""
    rig = armed(img)
    seen: list[tuple[int, int]] = []
    rig.app.comp.step = _spy(rig.app.comp.step, seen)
    cmd0 = list(rig.app.comp.cmd)
    outs = [rig.period(t, command=rig.measured_counts()) for t in range(1, 30)]
    assert seen == [(0, 0)] * 29
    assert all(v == 0 for v in rig.app.comp.z)
    assert rig.app.comp.cmd == cmd0
    assert len({(o["Stern"], o["Rudder"]) for o in outs}) == 1


def _spy(step: Callable[[int, int], tuple[int, int]],
         seen: list[tuple[int, int]]) -> Callable[[int, int], tuple[int, int]]:
    """Wrap the compensator's step to record the error counts it is given."""
    def wrapped(e0: int, e1: int) -> tuple[int, int]:
        seen.append((e0, e1))
        return step(e0, e1)
    return wrapped


@pytest.mark.parametrize("delta", [(1000, 0), (0, -400), (-2500, 300)])
def test_error_is_scaled_command_minus_measured(img: Image, delta: tuple[int, int]) -> None:
    """e = Sy⁻¹(command − measured) in Q(qe) (Fig 5-1), from raw counts: checked against the
    image's scaling (Sy, signal LSBs, qe) computed in floats here — to within one count plus
    the multiplier's relative rounding (2^-shift·mult is exact to < 1e-8)."""
    rig = armed(img)
    seen: list[tuple[int, int]] = []
    rig.app.comp.step = _spy(rig.app.comp.step, seen)
    m = rig.measured_counts()
    rig.period(1, command=(m[0] + delta[0], m[1] + delta[1]))
    sy = img.raw["scaling"]["Sy"]
    lsb = [o["lsb"] for o in img.raw["io"]["outputs"]]
    for k in range(2):
        expected = delta[k] * lsb[k] / sy[k] * 2.0**img.qe
        assert abs(seen[0][k] - expected) <= 1 + 1e-8 * abs(expected), (k, seen, expected)
    assert seen[0] != (0, 0)


# --------------------------------------------------------------------------- failsafes


def _run_until_failsafe(rig: Rig, stop_sensors_after: int, limit: int = 200) -> int:
    """Sensors each tick up to `stop_sensors_after`, then none; returns the FAILSAFE tick."""
    for tick in range(1, limit):
        rig.period(tick, sensors=tick <= stop_sensors_after, command=rig.measured_counts())
        if rig.app.state == State.FAILSAFE:
            return tick
    raise AssertionError("never entered FAILSAFE")


def test_stale_sensors_enter_failsafe_after_sensor_timeout(img: Image) -> None:
    """The last sensor frame arrives before SYNC 10; with sensor_timeout = 5 the frames are
    stale at SYNC 15 (5 periods without one) or at the latest SYNC 16 (older than 5)."""
    rig = armed(img, Params(sensor_timeout=5))
    t = _run_until_failsafe(rig, 10)
    assert t in (15, 16), f"FAILSAFE at tick {t}"


def test_failsafe_holds_last_good_command_then_trim(img: Image) -> None:
    """Sensor frames stop: FAILSAFE (SENSOR_STALE set, a 'failsafe' event), FIN_CMD held at the
    last ACTIVE command for exactly failsafe_hold periods, then trim; sensors coming back do not
    leave FAILSAFE (the fault clears, the state does not)."""
    p = Params(sensor_timeout=3, failsafe_hold=7)
    rig = armed(img, p)
    rig.period(1, command=rig.measured_counts())
    # move the fins' integrators away from the fin positions so "held" ≠ "actual" ≠ "trim"
    m = rig.measured_counts()
    outs = {}
    for tick in range(2, 100):
        outs[tick] = rig.period(tick, sensors=tick <= 10, command=(m[0] + 3000, m[1] - 3000))
        if rig.app.state == State.FAILSAFE:
            break
    assert rig.app.state == State.FAILSAFE
    t = tick
    assert rig.app.faults & (1 << FaultBit.SENSOR_STALE)
    assert rig.app.events[-1].kind == "failsafe"
    assert "stale" in rig.app.events[-1].detail
    last_good = outs[t - 1]
    trim = rig.trim
    assert (last_good["Stern"], last_good["Rudder"]) != trim
    held = [outs[t]]
    for tick in range(t + 1, t + 20):
        held.append(rig.period(tick, sensors=False, command=m))
    pairs = [(o["Stern"], o["Rudder"]) for o in held]
    assert pairs[:p.failsafe_hold] == [(last_good["Stern"], last_good["Rudder"])] * p.failsafe_hold
    assert pairs[p.failsafe_hold:] == [trim] * (len(pairs) - p.failsafe_hold)
    # sensors back: the fault clears, the state stays until an explicit re-arm
    for tick in range(t + 20, t + 40):
        rig.period(tick, command=m)
    assert not rig.app.faults & (1 << FaultBit.SENSOR_STALE)
    assert rig.app.state == State.FAILSAFE


def test_leaving_failsafe_takes_a_bumpless_rearm(img: Image) -> None:
    """After FAILSAFE, arm() → ACTIVE ('re-armed'), and the first command is the fins' actual
    position (FIN_STATUS, now at another angle than at the first arming), within one LSB."""
    rig = armed(img, Params(sensor_timeout=2, failsafe_hold=3))
    t = _run_until_failsafe(rig, 5)
    for tick in range(t + 1, t + 10):
        rig.period(tick, command=rig.measured_counts())
    assert rig.app.state == State.FAILSAFE
    rig.stern, rig.rudder = math.radians(-6.0), math.radians(1.5)
    tick = t + 10
    rig.feed(tick)
    assert rig.app.arm(tick)
    assert rig.app.state == State.ACTIVE
    assert rig.app.events[-1].kind == "active" and "re-armed" in rig.app.events[-1].detail
    out = rig.period(tick, command=rig.measured_counts())
    s_counts, r_counts = rig.status_counts()
    assert abs(out["Stern"] - s_counts * 4) <= 1  # 2^-13 → 2^-15 rad: four FIN_CMD LSBs
    assert abs(out["Rudder"] - r_counts * 4) <= 1
    assert rig.app.state == State.ACTIVE


def test_sync_lost_enters_failsafe(img: Image) -> None:
    """The node's SYNC watchdog calls sync_lost(): ACTIVE → FAILSAFE with SENSOR_STALE."""
    rig = armed(img)
    rig.period(1, command=rig.measured_counts())
    rig.app.sync_lost()
    assert rig.app.state == State.FAILSAFE
    assert rig.app.faults & (1 << FaultBit.SENSOR_STALE)
    assert "SYNC lost" in rig.app.events[-1].detail


@pytest.mark.parametrize("case,expect", [("far", True), ("far_rate_limited", False),
                                         ("near", False), ("interrupted", False),
                                         ("closing", False)])
def test_fin_not_following(img: Image, case: str, expect: bool) -> None:
    """FIN_STATUS 2° beyond the tolerance (FOLLOW_TOLERANCE_RAD, 3°) from the command, not
    limited, for follow_periods = 6 periods → FIN_NOT_FOLLOWING and an event, on the 6th. Not
    when the servo says it is rate limited, not within tolerance (1° inside it), not when one
    good period breaks the run, and not when the fin is far but moving toward its command by
    more than a tenth of its rate limit each period (9° → 4.5° behind at 0.5° a period: a
    healthy servo lagging a ramp, as the second-order truth servo does by 2ζ/ωn ≈ 1.3 s)."""
    p = Params(follow_periods=6)
    rig = armed(img, p)
    rig.period(1, command=rig.measured_counts())  # comp.cmd = the fins' actual position
    tol = math.degrees(FOLLOW_TOLERANCE_RAD)
    offset = math.radians(tol - 1.0 if case == "near" else tol + 2.0)
    rig.limited = case == "far_rate_limited"
    base = rig.stern
    flagged_at = None
    for k, tick in enumerate(range(2, 12)):  # 10 periods: 4 bad, 1 good, 5 bad
        good = case == "interrupted" and k == 4
        rig.stern = base if good else base + offset
        if case == "closing":
            rig.stern = base - math.radians(9.0 - 0.5 * k)
        rig.period(tick, command=rig.measured_counts())
        if flagged_at is None and rig.app.faults & (1 << FaultBit.FIN_NOT_FOLLOWING):
            flagged_at = k + 1
    if expect:
        assert flagged_at == p.follow_periods
        assert [e.kind for e in rig.app.events].count("fin_not_following") == 1
        assert "stern" in rig.app.events[-1].detail
        assert rig.app.state == State.ACTIVE  # a fault flag, not a failsafe
    else:
        assert flagged_at is None
        assert "fin_not_following" not in [e.kind for e in rig.app.events]


def test_operator_lost_holds_course_and_depth(img: Image) -> None:
    """No operator command for operator_timeout = 8 periods: the firmware commands ψ̇ = 0, ż = 0
    (the same FIN_CMD as a twin told (0, 0) explicitly), sets OPERATOR_LOST and logs the event
    once; a new command clears the fault and logs 'operator_regained'."""
    p = Params(operator_timeout=8)
    quiet, twin = armed(img, p, tick=0), armed(img, p, tick=0)
    cmd = (quiet.measured_counts()[0] - 2000, quiet.measured_counts()[1] + 500)
    lost_at = None
    for tick in range(0, 30):
        a = quiet.period(tick, command=cmd if tick == 0 else None)
        b = twin.period(tick, command=cmd if tick <= p.operator_timeout else (0, 0))
        assert a == b, f"tick {tick}"
        if lost_at is None and quiet.app.faults & (1 << FaultBit.OPERATOR_LOST):
            lost_at = tick
    assert lost_at == p.operator_timeout + 1
    assert [e.kind for e in quiet.app.events].count("operator_lost") == 1
    assert not twin.app.faults & (1 << FaultBit.OPERATOR_LOST)
    assert quiet.app.state == State.ACTIVE
    quiet.period(30, command=cmd)
    assert not quiet.app.faults & (1 << FaultBit.OPERATOR_LOST)
    assert quiet.app.events[-1].kind == "operator_regained"


# ----------------------------------------------------------------------- outputs are ints


def test_outputs_and_status_are_integers_that_encode(img: Image) -> None:
    """Through STANDBY, ACTIVE, FAILSAFE and back: every on_sync output and every FW_STATUS
    value is a Python int, and FW_STATUS encodes raw without error (ranges respected) — also
    with every fault bit set and a step time beyond 16 bits."""
    enc = Encoder()
    rig = Rig(img, Params(sensor_timeout=2, failsafe_hold=2, operator_timeout=5))
    outs = [rig.period(0, command=rig.measured_counts())]
    visited = {rig.app.state}
    rig.app.arm(1)
    for tick in range(1, 40):
        outs.append(rig.period(tick, sensors=not 10 <= tick < 20,
                               command=rig.measured_counts() if tick < 25 else None))
        if tick == 30:
            rig.app.arm(tick)
        st = rig.app.status_raw()
        assert all(all_ints(st)), st
        enc.encode("FW_STATUS", st, raw=True)
        enc.encode("FIN_CMD", outs[-1], raw=True)
        visited.add(rig.app.state)
    assert visited == {State.STANDBY, State.ACTIVE, State.FAILSAFE}
    for o in outs:
        assert all(all_ints(o)), o
    rig.app.faults = 0x1F
    rig.app.last_step_us = 10**6
    st = rig.app.status_raw()
    assert st["StepTimeUs"] == 65535 and st["Faults"] == 0x1F
    dec = Decoder()
    fr = dec.decode(enc.encode("FW_STATUS", st, raw=True))
    assert fr is not None and fr.raw["Faults"] == 0x1F
