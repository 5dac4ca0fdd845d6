"""Faults of the HIL loop (issue 7 §9), in one process with threads: the firmware node runs
`FirmwareNode.run(stop, watchdog_s)` in its own thread, the plant node (the lockstep time master)
is stepped by the test thread, each on its own python-can virtual-bus connection to one channel.

Timing: the only wall-clock assertion is a lower bound that follows from the watchdog's own
sleep-free `monotonic` comparison (FAILSAFE cannot come before `watchdog_s` of silence); every
wait is a poll with a generous bound, so a slow machine makes the tests slower, not red.
"""

from __future__ import annotations

import math
import random
import threading
import time
from collections.abc import Callable

import can
import pytest
from hil_fixtures import (
    FIN_CMD_LSB,
    FIN_STATUS_LSB,
    Collector,
    FirmwareThread,
    channel,
    default_vehicle,
    output_counts,
    plant_on,
    shared_image,
)

from finhil.bus.codec import Decoder, e2e_crc, layouts
from finhil.bus.transport import open_bus
from finhil.bus.wire import WIRE
from finhil.firmware_sim.app import State
from finhil.firmware_sim.image import Image, load
from finhil.plant.node import ServoSettings
from finhil.plant.sensors import truth
from finhil.plant.vehicle import Vehicle

TURN = math.radians(-2.0)  # a commanded bearing rate that moves the fins away from trim
LOCKSTEP_TIMEOUT_S = 5.0  # generous: a thread answer on a loaded machine
DEAD_TIMEOUT_S = 0.01  # the master's wait once the firmware is known to be gone


@pytest.fixture(scope="module")
def img(tmp_path_factory: pytest.TempPathFactory) -> Image:
    """The session's psi-zdot image."""
    return load(shared_image(tmp_path_factory))


@pytest.fixture(scope="module")
def vehicle() -> Vehicle:
    """The default vehicle (the image's)."""
    return default_vehicle()


def wait_for(cond: Callable[[], bool], timeout_s: float = 20.0, poll_s: float = 0.01) -> bool:
    """Poll `cond()` until true or `timeout_s` passes (a bound, not a timing assertion)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(poll_s)
    return cond()


def test_plant_killed_firmware_enters_failsafe(img: Image, vehicle: Vehicle) -> None:
    """The time master stops mid-run: with no SYNC for watchdog_s the firmware goes ACTIVE →
    FAILSAFE ('SYNC lost'), not before watchdog_s of silence, and says so on FW_STATUS."""
    spec = channel("kill-plant")
    watchdog_s = 0.3
    with plant_on(spec, vehicle, img, timeout_s=LOCKSTEP_TIMEOUT_S) as plant:
        fw = FirmwareThread(img, spec, plant=plant, watchdog_s=watchdog_s,
                            command=lambda _t: output_counts(img, (TURN, 0.0))).start()
        try:
            for _ in range(20):
                t_last = time.monotonic()
                plant.step()
            assert plant.master.stats.answered == 20
            assert fw.app.state == State.ACTIVE
            # the plant is dead from here on: it sends nothing more
            assert wait_for(lambda: fw.app.state == State.FAILSAFE)
            t_failsafe = time.monotonic()
            assert t_failsafe - t_last >= watchdog_s
            assert fw.app.events[-1].kind == "failsafe"
            assert "SYNC lost" in fw.app.events[-1].detail
            assert fw.app.steps == 20
            # the node keeps reporting: a FW_STATUS saying FAILSAFE reaches the bus
            dec = Decoder(accept={"FW_STATUS"})
            states = []
            assert wait_for(lambda: _drain_states(plant.bus, dec, states))
        finally:
            fw.kill()


def _drain_states(bus: can.BusABC, dec: Decoder, states: list[int]) -> bool:
    """Read what is queued; True once a FW_STATUS with State FAILSAFE has been seen."""
    while (m := bus.recv(timeout=0.0)) is not None:
        fr = dec.decode(m)
        if fr is not None:
            states.append(fr.raw["State"])
    return State.FAILSAFE in states


@pytest.mark.parametrize("behaviour", ["hold-then-trim", "hold"])
def test_firmware_killed_servos_time_out(img: Image, vehicle: Vehicle, behaviour: str) -> None:
    """The firmware stops mid-run: the master counts every missing answer; the servos keep the
    last command, time out after servo_timeout_s (FIN_STATUS Timeout flags) and then, as
    configured, return to trim after servo_hold_s or hold where they are."""
    spec = channel("kill-fw")
    log = Collector()
    servo_timeout_s, hold_s = 0.35, 0.5  # off the 0.1 s grid: unambiguous boundaries
    with plant_on(spec, vehicle, img, timeout_s=LOCKSTEP_TIMEOUT_S, log=log,
                  servos=ServoSettings(servo_timeout_s, hold_s, behaviour)) as plant:
        fw = FirmwareThread(img, spec, plant=plant,
                             command=lambda _t: output_counts(img, (TURN, 0.0)))
        fw.start()
        try:
            for _ in range(80):
                plant.step()
        finally:
            fw.kill()
        assert plant.master.stats.missing == 0
        trim = {f: s.trim for f, s in plant.servos.items()}
        last_cmd = {f: s.command for f, s in plant.servos.items()}
        # the turn moved the rudder well away from trim (else "returns to trim" is vacuous)
        assert abs(plant.servos["rudder"].angle - trim["rudder"]) > math.radians(1.0)
        plant.master.timeout_s = DEAD_TIMEOUT_S
        n_dead = 100
        flags = []
        for _ in range(n_dead):
            plant.step()
            flags.append(plant.servos["rudder"].flags.timeout)
        m = plant.master.stats
        assert m.missing == n_dead and m.answered == 80 and m.late == 0
        assert plant.rec.answered[-n_dead:] == [False] * n_dead
        # the last command came at the start of the last answered period, so after the j-th
        # dead period (j + 1)·0.1 s have passed: no timeout for j = 1, 2; from j = 3 for good
        assert flags[:2] == [False, False] and all(flags[2:])
        fs = log.decoded("FIN_STATUS")[-1].raw
        assert fs["SternTimeout"] == fs["RudderTimeout"] == fs["SailTimeout"] == 1
        for f in ("stern", "rudder"):
            s = plant.servos[f]
            assert s.command == last_cmd[f]  # no new command ever arrived
            target = trim[f] if behaviour == "hold-then-trim" else last_cmd[f]
            # 10 s after the hold ended a ζ = 0.9 servo is within 1e-3 of its step's size
            span = max(abs(last_cmd[f] - trim[f]), math.radians(0.1))
            assert abs(s.angle - target) < 1e-3 * span + FIN_STATUS_LSB, f
            assert abs(fs[f"{f.capitalize()}Angle"] * FIN_STATUS_LSB - s.angle) <= FIN_STATUS_LSB


@pytest.mark.parametrize("arm_after", [0, 1])
def test_firmware_restart_rearms_bumplessly(img: Image, vehicle: Vehicle,
                                            arm_after: int) -> None:
    """The firmware dies and a new one (new app, node and bus connection) starts mid-run, armed
    at its first SYNC (or, working around the bug above, at its second): its first ACTIVE
    FIN_CMD equals the fins' actual angles in that period's FIN_STATUS within one FIN_CMD LSB —
    no jump to trim — and the loop carries on, answered, ACTIVE."""
    spec = channel("restart-fw")
    log = Collector()
    with plant_on(spec, vehicle, img, timeout_s=LOCKSTEP_TIMEOUT_S, log=log) as plant:
        fw1 = FirmwareThread(img, spec, plant=plant,
                             command=lambda _t: output_counts(img, (TURN, 0.0)))
        fw1.start()
        try:
            for _ in range(60):
                plant.step()
        finally:
            fw1.kill()
        plant.master.timeout_s = DEAD_TIMEOUT_S
        for _ in range(3):
            plant.step()  # three periods without firmware (shorter than the servo timeout)
        assert plant.master.stats.missing == 3
        # the new firmware's operator holds what the boat does now, so its first error is 0
        # and its first command shows the bumpless start alone
        # (as the boat is when the firmware arms: with arm_after = 1 one period later, so the
        # hold is taken again then — else that period's drift of ψ̇, ż is a real error whose
        # control action, 2 counts with the issue-17 design, would be counted as a bump)
        def hold_now() -> tuple[int, int]:
            y = truth(plant.x)
            return output_counts(img, (y["psidot"], y["depth_rate"]))

        hold = [hold_now()]
        fw2 = FirmwareThread(img, spec, plant=plant, arm_after=arm_after,
                             command=lambda _t: hold[0]).start()
        try:
            plant.master.timeout_s = LOCKSTEP_TIMEOUT_S
            arm_tick = plant.tick + arm_after
            for _ in range(arm_after):
                plant.step()
            hold[0] = hold_now()
            mark = len(log.messages)
            for _ in range(30):
                plant.step()
        finally:
            fw2.kill()
        assert fw2.first_tick == arm_tick
        assert plant.master.stats.missing == 3
        assert plant.master.stats.answered == 60 + arm_after + 30
        assert [e.kind for e in fw2.app.events] == ["standby", "active"]
        assert fw2.app.state == State.ACTIVE
        dec = Decoder(accept={"FIN_STATUS", "FIN_CMD"})
        period = [f for f in (dec.decode(m) for m in log.messages[mark:]) if f is not None]
        status = next(f for f in period if f.name == "FIN_STATUS")
        first_cmd = next(f for f in period if f.name == "FIN_CMD")
        assert first_cmd.raw["Tick"] == arm_tick % WIRE.modulus("FIN_CMD", "Tick")
        for fin in ("Stern", "Rudder"):
            actual = status.raw[f"{fin}Angle"] * FIN_STATUS_LSB / FIN_CMD_LSB
            assert abs(first_cmd.raw[fin] - actual) <= 1, fin
        # the check can fail: after the turn the rudder is far from trim
        trim = img.raw["fins"]["rudder"]["trim_counts"] * 2.0**-img.qcmd / FIN_CMD_LSB
        assert abs(status.raw["RudderAngle"] * FIN_STATUS_LSB / FIN_CMD_LSB - trim) > 100


def test_flood_of_foreign_and_corrupt_frames(img: Image, vehicle: Vehicle) -> None:
    """While lockstep runs, another connection floods the channel with frames on unknown IDs
    (11- and 29-bit), known IDs with a wrong CRC, known IDs with the wrong DLC, and remote
    frames: no answer is missing or late, the firmware stays ACTIVE, and each decoder counts
    exactly the rejections it was sent, by reason."""
    spec = channel("flood")
    lay = layouts()
    known = {v.frame_id: v for v in lay.values()}
    unknown_ids = [i for i in range(0x7FF) if i not in known]
    rng = random.Random(20240607)
    sent: list[tuple[str, str | None]] = []  # (reason, message name or None)

    def corrupt_frames(n: int) -> list[can.Message]:
        out = []
        for _ in range(n):
            kind = rng.choice(("unknown", "unknown_ext", "crc", "dlc", "remote"))
            if kind in ("unknown", "unknown_ext"):
                ext = kind == "unknown_ext"
                fid = rng.randrange(0x800, 1 << 29) if ext and rng.random() < 0.5 else (
                    rng.choice(list(known)) if ext else rng.choice(unknown_ids))
                out.append(can.Message(arbitration_id=fid, is_extended_id=ext,
                                       data=rng.randbytes(rng.randrange(9))))
                sent.append(("unknown_id", None))
                continue
            lt = lay[rng.choice([n for n, v in lay.items() if v.crc is not None])]
            if kind == "crc":
                data = bytearray(rng.randbytes(lt.dlc))
                data[0] = e2e_crc(lt.frame_id, data) ^ (1 << rng.randrange(8))
                out.append(can.Message(arbitration_id=lt.frame_id, is_extended_id=False,
                                       data=bytes(data)))
                sent.append(("crc_mismatch", lt.name))
            elif kind == "dlc":
                dlc = rng.choice([d for d in range(9) if d != lt.dlc])
                out.append(can.Message(arbitration_id=lt.frame_id, is_extended_id=False,
                                       data=rng.randbytes(dlc)))
                sent.append(("wrong_dlc", lt.name))
            else:
                out.append(can.Message(arbitration_id=lt.frame_id, is_extended_id=False,
                                       is_remote_frame=True, dlc=lt.dlc))
                sent.append(("malformed", lt.name))
        return out

    frames = corrupt_frames(3000)
    flood_bus = open_bus(spec)
    go = threading.Event()

    def flood() -> None:
        go.wait(10)
        for k, m in enumerate(frames):
            flood_bus.send(m)
            if k % 20 == 0:
                time.sleep(0.002)  # spread over the run, between and inside periods

    with plant_on(spec, vehicle, img, timeout_s=LOCKSTEP_TIMEOUT_S) as plant:
        fw = FirmwareThread(img, spec, plant=plant,
                             command=lambda _t: output_counts(img, (TURN, 0.0)))
        fw.start()
        flooder = threading.Thread(target=flood, daemon=True)
        flooder.start()
        try:
            go.set()
            steps = 0
            while flooder.is_alive() or steps < 20:
                plant.step()
                steps += 1
            for _ in range(5):  # every flood frame is now queued ahead of these SYNCs
                plant.step()
                steps += 1
            flooder.join()
        finally:
            fw.kill()
            flood_bus.shutdown()
        m = plant.master.stats
        assert steps > 20
        assert m.missing == 0 and m.late == 0 and m.answered == steps
        assert fw.app.state == State.ACTIVE and fw.app.steps == steps
        assert [e.kind for e in fw.app.events] == ["standby", "active"]
        plant_reads = {"FIN_CMD", "FW_STATUS", "HB_FIRMWARE"}
        fw_reads = {"SYNC", "SENS_RATES", "SENS_ATTITUDE", "SENS_DEPTH", "SENS_SPEED",
                    "FIN_STATUS", "OP_CMD", "OP_PARAM"}
        for dec, reads in ((plant.dec, plant_reads), (fw.node.dec, fw_reads)):
            expected = {r: 0 for r in dec.rejected}
            for reason, name in sent:
                # unknown IDs and remote frames are rejected before the node's filter; the
                # others only by a node that reads that message (the rest it ignores)
                if name is None or reason == "malformed" or name in reads:
                    expected[reason] += 1
            assert dict(dec.rejected) == expected
            assert expected["crc_mismatch"] > 0 and expected["wrong_dlc"] > 0
