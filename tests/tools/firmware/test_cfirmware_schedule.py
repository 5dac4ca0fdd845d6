"""Scheduled images in the C firmware (issue 31 §2): the native process and the Cortex-M4 in
qemu-system-arm run the small grid's switch and interpolate images (tests/schedule_support.py)
back to back with the Python firmware through a turn reversal that crosses region edges
(−1.05 → −3 → +1 °/s at 30 kn: the boat slows in the turn), FIN_CMD, FW_STATUS, the heartbeat
and FW_SCHED bit for bit; FW_SCHED's account in summary.json and the recording; single designs
send none; a corrupted gain-set section does not boot."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from cfirmware_support import (
    FW_PERF,
    FW_STATUS,
    assert_back_to_back,
    frames,
    log_prefix,
    run_with,
)
from provisioned import require_tool
from schedule_support import scheduled_images

from finhil.bus.codec import layouts, unpack
from finhil.firmware_sim.image import load
from finhil.firmware_sim.schedule_axis import QW
from finhil.tools.firmware import cfirmware
from finhil.tools.telemetry.gain_set import from_log, weights

MODES = ("switch", "interpolate")
REVERSAL = """name = "sched-reversal"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0, -1.05, 0.0], [3, -3.0, 0.0], [21, -3.0, 0.0], [25, 1.0, 0.0], [45, 1.0, 0.0]]
"""
FW_SCHED = log_prefix("FW_SCHED")


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> dict[str, Path]:
    return scheduled_images(tmp_path_factory)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("sched-scenario") / "reversal.toml"
    p.write_text(REVERSAL)
    return p


@pytest.fixture(scope="module")
def python_runs(images, scenario, tmp_path_factory) -> dict[str, tuple[Path, dict]]:
    """The Python firmware's runs of the reversal (the reference): can.log and summary."""
    root = tmp_path_factory.mktemp("sched-python")
    out = {}
    for mode in MODES:
        s = run_with("python", images[mode], str(scenario), root / mode, operator="direct")
        out[mode] = (root / mode / "can.log", s)
    return out


def sched_rows(log: Path) -> list[dict]:
    lay = layouts()["FW_SCHED"]
    return [unpack(lay, bytes.fromhex(f.split("#")[1])) for f in frames(log, FW_SCHED)]


def assert_same_schedule(ref: Path, dut: Path) -> None:
    assert_back_to_back(ref, dut)
    assert frames(dut, FW_SCHED) == frames(ref, FW_SCHED)
    assert len(frames(ref, FW_SCHED)) == len(frames(ref, FW_STATUS))  # one per step


def test_the_reversal_crosses_region_edges(images, python_runs) -> None:
    """The reference is worth comparing: the switch image leaves its default set for a faster
    turn's and comes back through it to the reversed turn's (both rate edges, both ways); the
    interpolating one changes cells and blends inside them."""
    sch = load(images["switch"]).schedule
    nr = len(sch.rate.breaks)
    sets = [r["Set"] for r in sched_rows(python_runs["switch"][0])]
    rates = [s % nr for s in sets]
    assert sets[0] == sch.default_set and rates[0] == 1
    assert 0 in rates and rates[-1] == 2 and rates.index(2) > rates.index(0)
    rows = sched_rows(python_runs["interpolate"][0])
    assert {r["Mode"] for r in rows} == {1}
    assert len({r["Set"] for r in rows}) >= 2
    assert len({(r["SpeedFrac"], r["RateFrac"]) for r in rows}) > 50


@pytest.mark.parametrize("mode", MODES)
def test_the_native_firmware_runs_scheduled_images_bit_for_bit(mode: str, images, scenario,
                                                               python_runs, tmp_path: Path
                                                               ) -> None:
    require_tool("gcc")
    ref, _s = python_runs[mode]
    s = run_with("native", images[mode], str(scenario), tmp_path / "run", operator="direct")
    assert s["firmware"]["answers_missing"] == 0
    assert_same_schedule(ref, tmp_path / "run" / "can.log")


@pytest.mark.parametrize("mode", MODES)
def test_the_m4_firmware_runs_scheduled_images_bit_for_bit(mode: str, images, scenario,
                                                           python_runs, tmp_path: Path) -> None:
    """The same on the emulated Cortex-M4; FW_PERF's step cycles stay inside SysTick's 24
    bits."""
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    ref, _s = python_runs[mode]
    s = run_with("m4", images[mode], str(scenario), tmp_path / "run", operator="direct")
    assert s["firmware"]["answers_missing"] == 0
    log = tmp_path / "run" / "can.log"
    assert_same_schedule(ref, log)
    cycles = [int.from_bytes(bytes.fromhex(f.split("#")[1])[2:6], "little")
              for f in frames(log, FW_PERF)]
    assert len(cycles) == len(frames(log, FW_SCHED)) and 0 < min(cycles) < max(cycles) < 1 << 24


@pytest.mark.parametrize("mode", MODES)
def test_the_summary_accounts_for_every_step(mode: str, images, python_runs) -> None:
    """summary.json's gain_schedule from FW_SCHED: the time in the sets (cells) is the run's,
    and the switches counted from the set's changes agree with the firmware's own counter."""
    log, s = python_runs[mode]
    g = s["firmware"]["gain_schedule"]
    assert g == json.loads(json.dumps(from_log(log, 1 / load(images[mode]).rate_hz)))
    assert g["mode"] == mode and g["steps"] == s["firmware"]["steps"]
    held = g["time_in_set_s" if mode == "switch" else "time_in_cell_s"]
    assert sum(held.values()) == pytest.approx(s["sim_s"])
    rows = sched_rows(log)
    assert g["final_set"] == rows[-1]["Set"]
    if mode == "switch":
        assert g["switches"] == rows[-1]["Switches"] >= 3
    else:
        assert g["cell_changes"] >= 1 and all(r["Switches"] == 0 for r in rows)


def test_blend_weights_are_the_firmware_s() -> None:
    """gain_set.weights of the wire's fractions are the integer weights the blend uses
    (schedule.blend: (W−fs)(W−fr), (W−fs)fr, fs(W−fr), fs·fr over W², W = 2^QW), summing
    to one."""
    W = 1 << QW
    for fs, fr in ((0, 0), (W, 0), (1234, 4000), (W, W), (2048, 1)):
        w = weights(fs / W, fr / W)
        want = ((W - fs) * (W - fr), (W - fs) * fr, fs * (W - fr), fs * fr)
        assert w == pytest.approx([x / W**2 for x in want], abs=1e-15)
        assert sum(w) == pytest.approx(1.0)


def test_single_designs_send_no_fw_sched(tmp_path: Path, tmp_path_factory) -> None:
    """A single design's run has no FW_SCHED frame and no gain_schedule (its can.log as
    before)."""
    from builds import shared_image

    img = shared_image(tmp_path_factory)
    short = tmp_path / "short.toml"
    short.write_text(REVERSAL.replace("[21, -3.0, 0.0], [25, 1.0, 0.0], [45, 1.0, 0.0]",
                                      "[5, -3.0, 0.0]"))
    s = run_with("python", img, str(short), tmp_path / "run", operator="direct")
    assert not frames(tmp_path / "run" / "can.log", FW_SCHED)
    assert "gain_schedule" not in s["firmware"]


def test_a_corrupted_gain_set_section_does_not_boot(images, tmp_path: Path) -> None:
    """The gain sets are sealed as the image is: one coefficient changed after sealing and the
    native firmware stays in BOOT with IMAGE_INVALID (FW_STATUS), never sending FIN_CMD."""
    require_tool("gcc")
    img = load(images["switch"])
    files = cfirmware.sources(img, "native")
    words = cfirmware.schedule_words(img)
    text = files["fw_image.c"]
    assert f".crc32 = 0x{words[-1]:08x}u" in text
    head, tail = text.split("const fw_sched_image_t fw_sched_image", 1)
    a = tail.index(".A = {{{") + len(".A = {{{")
    b = tail.index(",", a)
    tail = tail[:a] + str(int(tail[a:b]) + 1) + tail[b:]
    files["fw_image.c"] = head + "const fw_sched_image_t fw_sched_image" + tail
    for name, body in files.items():
        (tmp_path / name).write_text(body)
    exe = tmp_path / "fw"
    srcs = [str(tmp_path / n) for n in cfirmware.units("native")]
    subprocess.run([require_tool("gcc"), *cfirmware.CFLAGS, "-I", str(tmp_path), "-o", str(exe),
                    *srcs], check=True)
    port = cfirmware.free_tcp_port()
    proc = subprocess.Popen([str(exe), "--slcan-listen", str(port), "--lockstep"],
                            stdout=subprocess.DEVNULL)
    try:
        cfirmware.wait_listening(port, proc)
        bus = cfirmware.open_device_bus(f"slcan:socket://127.0.0.1:{port}")
        try:
            got = _answer_to_sync(bus)
        finally:
            bus.shutdown()
    finally:
        proc.terminate()
        proc.wait(10)
    lay = layouts()["FW_STATUS"]
    status = [unpack(lay, bytes(m.data)) for m in got if m.arbitration_id == lay.frame_id]
    assert len(status) == 2 and status[-1]["State"] == 0 and status[-1]["Faults"] & (1 << 4)
    never = {layouts()[name].frame_id for name in ("FIN_CMD", "FW_SCHED")}
    assert not [m for m in got if m.arbitration_id in never]


def _answer_to_sync(bus) -> list:
    """The frames a firmware sends for SYNC ticks 1 and 2: the whole first answer, up to the
    second one's FW_STATUS."""
    import time

    from finhil.bus.codec import Encoder

    enc = Encoder()
    got = []
    status_id = layouts()["FW_STATUS"].frame_id
    for tick in (1, 2):
        bus.send(enc.encode("SYNC", {"Tick": tick, "DepthRate": 0.0, "PsiDot": 0.0}))
        end = time.monotonic() + 10
        while time.monotonic() < end:
            msg = bus.recv(0.5)
            if msg is None:
                continue
            got.append(msg)
            if msg.arbitration_id == status_id:
                break
    return got
