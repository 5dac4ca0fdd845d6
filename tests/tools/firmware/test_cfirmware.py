"""The C firmware (issue 19 §3-5): its codec generated from the DBC packs as cantools does, its
image section is sealed and checked at boot, and back to back with the Python firmware it sends
the same FIN_CMD and FW_STATUS streams bit for bit — as a native process on an SLCAN line over
loopback (here; on SocketCAN vcan0 in tests/vm) and cross-compiled for a Cortex-M4 in
qemu-system-arm."""

from __future__ import annotations

import random
import subprocess
import time
import zlib
from pathlib import Path

import cantools
import pytest
from cfirmware_support import (
    Script,
    assert_back_to_back,
    m4_back_to_back,
    op_cmd,
    play_native,
    play_python,
    python_reference_runs,
    run_with,
    sensor_frames,
)
from cli_support import run_main
from provisioned import require_tool

from finhil.bus.codec import DBC_PATH, e2e_crc, layouts
from finhil.bus.wire import WIRE
from finhil.firmware_sim.image import load
from finhil.tools.firmware import cfirmware

REPO = Path(__file__).resolve().parents[3]
SCENARIOS = sorted(p.stem for p in (REPO / "scenarios").glob("*.toml"))

HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include "fw_dbc.h"
/* stdin: "pack M v0 v1 ..." or "unpack M hex"; stdout: the bytes, or the raw values, and the
 * E2E CRC byte of the frame */
int main(void)
{
    char op[8];
    int m;
    while (scanf("%7s %d", op, &m) == 2) {
        const fw_msg_t *msg = &fw_msgs[m];
        int64_t raw[FW_MAX_SIGS];
        uint8_t data[8] = {0};
        int i;
        if (op[0] == 'p') {
            for (i = 0; i < msg->nsig; ++i) if (scanf("%lld", (long long *)&raw[i]) != 1) return 1;
            fw_pack(msg, raw, data);
            for (i = 0; i < msg->dlc; ++i) printf("%02X", data[i]);
        } else {
            for (i = 0; i < msg->dlc; ++i) {
                unsigned v;
                if (scanf("%2x", &v) != 1) return 1;
                data[i] = (uint8_t)v;
            }
            fw_unpack(msg, data, raw);
            for (i = 0; i < msg->nsig; ++i) printf("%lld ", (long long)raw[i]);
        }
        printf(" %u\n", fw_e2e_crc(msg->id, data, msg->dlc));
    }
    return 0;
}
"""


@pytest.fixture(scope="module")
def image(tmp_path_factory) -> Path:
    from builds import shared_image

    return shared_image(tmp_path_factory)


@pytest.fixture(scope="module")
def harness(tmp_path_factory) -> Path:
    """The generated codec with a small driver, compiled with the firmware's flags."""
    gcc = require_tool("gcc")
    d = tmp_path_factory.mktemp("codec")
    for name, text in cfirmware.generate_dbc().items():
        (d / name).write_text(text)
    (d / "fw_can.c").write_text((cfirmware.C_DIR / "fw_can.c").read_text())
    (d / "main.c").write_text(HARNESS)
    subprocess.run([gcc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-Wno-format",
                    "-I", str(d), "-o", str(d / "codec"), str(d / "main.c"), str(d / "fw_can.c"),
                    str(d / "fw_dbc.c")], check=True, capture_output=True, text=True)
    return d / "codec"


def test_the_generated_codec_packs_and_unpacks_as_cantools(harness: Path) -> None:
    """Random raw values for every signal of every message of the DBC: the generated tables
    pack the bytes cantools encodes, unpack what cantools decodes, and compute the E2E CRC
    of bus/codec.py."""
    db = cantools.database.load_file(str(DBC_PATH))
    lays = list(layouts().values())
    rng = random.Random(19)
    cases = []
    for _ in range(40):
        for m, lay in enumerate(lays):
            raw = {}
            for s in lay.signals:
                raw[s.name] = rng.choice([s.raw_min, s.raw_max, 0,
                                          rng.randint(s.raw_min, s.raw_max)])
            cases.append((m, lay, raw))
    text = "".join(f"pack {m} " + " ".join(str(raw[s.name]) for s in lay.signals) + "\n"
                   for m, lay, raw in cases)
    text += "".join(f"unpack {m} "
                    + db.get_message_by_name(lay.name).encode(raw, scaling=False,
                                                               strict=False).hex() + "\n"
                    for m, lay, raw in cases)
    out = subprocess.run([str(harness)], input=text, capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert len(out) == 2 * len(cases)
    for (_m, lay, raw), packed, unpacked in zip(cases, out[:len(cases)], out[len(cases):],
                                              strict=True):
        msg = db.get_message_by_name(lay.name)
        want = msg.encode(raw, scaling=False, strict=False)
        data, crc = packed.split()
        assert bytes.fromhex(data) == want, lay.name
        assert int(crc) == e2e_crc(lay.frame_id, want)
        got = [int(v) for v in unpacked.split()[:-1]]
        decoded = msg.decode(want, scaling=False, decode_choices=False)
        assert got == [decoded[s.name] for s in lay.signals], lay.name


def test_the_image_section_is_sealed_with_its_crc(image: Path) -> None:
    """The words the firmware checks at boot: the CRC-32 of every word before it, and a
    changed coefficient is a different word with the same seal."""
    img = load(image)
    w = cfirmware.image_words(img)
    assert w[-1] == zlib.crc32(cfirmware.words_bytes(w[:-1]))
    assert "(int32_t)" not in cfirmware.generate_image(img)
    assert cfirmware.generate_image(img) != cfirmware.generate_image(img, corrupt=True)
    assert f"0x{w[-1]:08x}u" in cfirmware.generate_image(img, corrupt=True)


def _exchange(spec: str, syncs: int) -> list:
    """Open the device's bus, send SYNC 0..syncs-1, return every frame it answered."""
    from finhil.bus.codec import Encoder

    bus = cfirmware.open_device_bus(spec)
    enc = Encoder()
    got = []
    try:
        end = time.monotonic() + 10
        while time.monotonic() < end:  # the boot-up heartbeat
            msg = bus.recv(0.2)
            if msg is not None:
                got.append(msg)
                break
        for k in range(syncs):
            bus.send(enc.encode("SYNC", {"Tick": k}))
            end = time.monotonic() + 2
            while time.monotonic() < end:
                msg = bus.recv(0.2)
                if msg is None:
                    break
                got.append(msg)
    finally:
        bus.shutdown()
    return got


@pytest.mark.parametrize("target", cfirmware.TARGETS)
def test_a_corrupt_image_section_keeps_the_firmware_in_boot(target: str, image: Path,
                                                           tmp_path: Path) -> None:
    """Failure injection: one coefficient changed after sealing. The firmware's boot check
    refuses it: BOOT with IMAGE_INVALID in FW_STATUS, heartbeats, and never a FIN_CMD (the
    servos time out to trim), as the Python firmware without an image."""
    require_tool("gcc" if target == "native" else "arm-none-eabi-gcc")
    if target == "m4":
        require_tool("qemu-system-arm")
    img = load(image)
    dev = cfirmware.start(img, target, bus=None, workdir=tmp_path, corrupt=True)
    try:
        got = _exchange(dev.spec, 3)
    finally:
        dev.proc.terminate()
        dev.proc.wait(10)
    ids = [m.arbitration_id for m in got]
    assert ids[0] == WIRE.frame_id("HB_FIRMWARE") and got[0].data[0] == 0  # boot-up
    assert WIRE.frame_id("FIN_CMD") not in ids
    status = [m for m in got if m.arbitration_id == WIRE.frame_id("FW_STATUS")]
    assert len(status) == 3
    lay = layouts()["FW_STATUS"]
    from finhil.bus.codec import unpack

    for m in status:
        raw = unpack(lay, bytes(m.data))
        assert raw["State"] == 0 and raw["Faults"] == 1 << 4


def test_the_c_firmware_refuses_what_it_cannot_run(image: Path, tmp_path: Path) -> None:
    """One line and exit 2: a bus the M4 cannot have."""
    common = ["run", "--image", str(image), "--scenario", "nominal-small", "--rerun", "off"]
    code, _out, err = run_main([*common, "--firmware", "m4", "--can", "virtual:x", "--out",
                                str(tmp_path / "b")])
    assert code == 2 and "no --can" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "b").exists()


def _operator_script(img) -> Script:
    """Per period: the frames before SYNC (name, raw values) and whether to corrupt the
    OP_CMD's CRC — arming, a command, then what the fin controller's own checks refuse: an
    OP_CMD for another period, in another mode, with a bad CRC, a hold, OP_PARAM values out of
    range and one in range (the sensor timeout), the sensors going quiet, a disarm."""
    *sens, status = sensor_frames(img)
    script = []
    for k in range(16):
        frames = [] if 9 <= k <= 12 else list(sens)
        frames.append(status)
        bad_crc = False
        if k == 0:
            frames.append(op_cmd(k, arm=1))
        elif k == 3:
            frames.append(op_cmd(k, mode=3, c=(900, 900)))  # not MANUAL: refused
        elif k == 4:
            frames.append(op_cmd(k, c=(900, 900)))
            bad_crc = True  # the decoder's rejection
        elif k == 5:
            frames.append(op_cmd(k, hold=1, c=(900, 900)))
        elif k == 13:  # for another period: refused; the next one's counter then goes back
            frames.append(op_cmd(k + 2, c=(900, 900)))  # (rejected by the decoder as skipped)
        elif k == 6:
            frames += [("OP_PARAM", {"Index": 0, "Value": 0}),  # out of range
                       ("OP_PARAM", {"Index": 1, "Value": 101}),
                       ("OP_PARAM", {"Index": 0, "Value": 2})]
            frames.append(op_cmd(k))
        elif k == 15:
            frames.append(op_cmd(k, arm=2))
        elif k not in (10, 11):  # two periods without any command
            frames.append(op_cmd(k))
        script.append((frames, bad_crc))
    return script


def test_operator_frames_are_checked_alike_by_both_firmwares(image: Path, tmp_path: Path
                                                             ) -> None:
    """Failure injection on the DBC contract: the same OP_CMD/OP_PARAM script (good, stale,
    wrong mode, bad CRC, hold, out-of-range and good parameters, commands stopping) to the
    Python firmware node and to the native C process: the same FIN_CMD and FW_STATUS answers,
    and both firmwares took what they should (ACTIVE, the sensor timeout of 2 periods in force:
    stale within three quiet periods) and refused the rest."""
    require_tool("gcc")
    from finhil.firmware_sim.app import FaultBit, FirmwareApp, Params

    img = load(image)
    script = _operator_script(img)
    app = FirmwareApp(img, Params())
    node, py = play_python(app, script, "op-script-py")
    assert app.refused == {"command_stale": 1, "mode_refused": 1, "param_out_of_range": 2}
    assert node.dec.rejected["crc_mismatch"] == 1 and node.dec.rejected["counter_skipped"] == 1
    assert app.params.sensor_timeout == 2
    status = [raw for _t, name, raw in py if name == "FW_STATUS"]
    assert [s["State"] for s in status][:2] == [2, 2] and status[-1]["State"] == 1
    assert status[5]["Faults"] & (1 << FaultBit.OPERATOR_LOST)  # the hold
    assert not status[4]["Faults"] & (1 << FaultBit.OPERATOR_LOST)
    assert any(s["State"] == 3 for s in status)  # stale sensors: FAILSAFE
    c = play_native(img, script, tmp_path)
    assert c == py


@pytest.fixture(scope="module")
def python_runs(image: Path, tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    """The Python firmware's runs of the shipped scenarios with the MAVLink operator (the
    ground station's player over the command computer): the reference."""
    return python_reference_runs(image, tmp_path_factory.mktemp("python-runs"), SCENARIOS)


@pytest.fixture(scope="module")
def python_direct_runs(image: Path, tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    """The same with `--operator direct` (the command computer playing the schedule)."""
    return python_reference_runs(image, tmp_path_factory.mktemp("python-direct"),
                                 ["nominal-small"], operator="direct")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_native_firmware_matches_the_python_one_bit_for_bit(scenario: str, image: Path,
                                                                python_runs, tmp_path: Path
                                                                ) -> None:
    """Every shipped scenario, lockstep, the MAVLink operator (ground station → command
    computer → OP_CMD), the native C firmware on an SLCAN line: FIN_CMD and FW_STATUS as the
    Python firmware sends them (fault-tour: see assert_back_to_back)."""
    require_tool("gcc")
    ref, img = python_runs[scenario]
    s = run_with("native", img, scenario, tmp_path / "run")
    assert s["firmware"]["answers_missing"] == s.get("answers_faulted", 0)
    assert_back_to_back(ref, tmp_path / "run" / "can.log",
                        watchdog_frames=scenario == "fault-tour")
    if scenario == "fault-tour":  # every fault's reaction as the bus showed it (docs/faults.md)
        import json

        want = json.loads((ref.parent / "summary.json").read_text())["faults"]
        bus_only = [{k: v for k, v in f["reaction"].items() if k != "firmware_events"}
                    for f in want]  # events: the Python app's own list, not the bus
        assert [{k: v for k, v in f["reaction"].items() if k != "firmware_events"}
                for f in s["faults"]] == bus_only
        assert len(bus_only) == 14


@pytest.mark.parametrize("scenario", ["nominal-small"])
def test_the_m4_firmware_matches_the_python_one_bit_for_bit(scenario: str, image: Path,
                                                            python_runs, tmp_path: Path) -> None:
    """The same C cross-compiled for a Cortex-M4 in qemu-system-arm (-icount), SLCAN on its
    UART, the MAVLink operator: the same streams; FW_PERF carries each step's cycles. (Here one
    scenario; every shipped one in tests/vm/test_qemu_m4.py, with the slow tests.)"""
    m4_back_to_back(python_runs, scenario, tmp_path)


@pytest.mark.parametrize("target", cfirmware.TARGETS)
def test_the_c_firmware_matches_with_the_direct_operator(target: str, python_direct_runs,
                                                         tmp_path: Path) -> None:
    """`--operator direct`: the command computer plays the schedule on the same OP_CMD path;
    native and M4 as the Python firmware, bit for bit."""
    if target == "native":
        require_tool("gcc")
        ref, img = python_direct_runs["nominal-small"]
        run_with("native", img, "nominal-small", tmp_path / "run", operator="direct")
        assert_back_to_back(ref, tmp_path / "run" / "can.log")
    else:
        m4_back_to_back(python_direct_runs, "nominal-small", tmp_path, operator="direct")
