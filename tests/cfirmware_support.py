"""Back-to-back helpers for the C firmware: run a scenario with a firmware, compare streams."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from cli_support import run_main

from finhil.bus.wire import WIRE


def log_prefix(message: str) -> str:
    """How a can.log line names a frame of the DBC's `message`: its ID as "%03X#"."""
    return f"{WIRE.frame_id(message):03X}#"


FIN_CMD, FW_STATUS, HEARTBEAT, FW_PERF = (log_prefix(m) for m in
                                          ("FIN_CMD", "FW_STATUS", "HB_FIRMWARE", "FW_PERF"))


def run_with(firmware: str, image: Path, scenario: str, out: Path,
             extra: tuple[str, ...] = (), operator: str = "mavlink") -> dict:
    """`finhil run --operator OPERATOR` with a firmware; returns the summary."""
    import json

    code, _out, err = run_main(["run", "--image", str(image), "--scenario", scenario,
                                "--operator", operator, "--rerun", "off", "--firmware",
                                firmware, *extra, "--out", str(out)])
    assert code == 0, err
    return json.loads((out / "summary.json").read_text())


def frames(log: Path, prefix: str) -> list[str]:
    """Every frame of one ID in a can.log as "(timestamp) id#data"."""
    out = []
    for ln in log.read_text().splitlines():
        cols = ln.split()
        if cols[2].startswith(prefix):
            out.append(f"{cols[0]} {cols[2]}")
    return out


def status_by_time(log: Path) -> list[tuple[str, dict]]:
    """FW_STATUS per period as decoded signals without CRC and alive counter, the last one of
    each timestamp (see `assert_back_to_back`)."""
    from finhil.bus.codec import layouts, unpack

    lay = layouts()["FW_STATUS"]
    last: dict[str, dict] = {}
    for f in frames(log, FW_STATUS):
        ts, data = f.split(" ")[0], bytes.fromhex(f.split("#")[1])
        raw = unpack(lay, data)
        last[ts] = {k: v for k, v in raw.items() if k not in ("CRC", "Counter")}
    return list(last.items())


def assert_back_to_back(ref: Path, dut: Path, watchdog_frames: bool = False) -> None:
    """FIN_CMD, FW_STATUS and the heartbeat of two runs bit for bit.

    `watchdog_frames`: the reference is the inline Python firmware, whose SYNC watchdog reads
    the session's clock and reports while the bus is off; a firmware in its own process sees
    no time pass without SYNC in lockstep and reports nothing then (docs/faults.md). FW_STATUS
    is then compared per period by its signals (the alive counter runs on by the frames it
    sent) and the heartbeat per period; FIN_CMD still bit for bit."""
    a, b = frames(ref, FIN_CMD), frames(dut, FIN_CMD)
    assert len(a) > 100 and len(set(a)) > 50  # the commands move: not a constant stream
    assert b == a
    if not watchdog_frames:
        assert frames(dut, FW_STATUS) == frames(ref, FW_STATUS)
        assert frames(dut, HEARTBEAT) == frames(ref, HEARTBEAT)
    else:
        hb = [dict(f.split(" ") for f in frames(log, HEARTBEAT)) for log in (ref, dut)]
        assert hb[1] == hb[0]  # the last heartbeat of each timestamp
        assert status_by_time(dut) == status_by_time(ref)
        assert len(frames(ref, FW_STATUS)) > len(frames(dut, FW_STATUS))


def python_reference_runs(image: Path, root: Path, scenarios, operator: str = "mavlink"
                          ) -> dict[str, tuple[Path, Path]]:
    """The Python firmware's runs (inline, the default), the reference: per scenario its
    can.log and the image it ran (`image` for psi-zdot scenarios, else an image the run
    designed and built itself)."""
    from finhil.tools.session.scenario import load as load_scenario

    runs = {}
    for name in scenarios:
        if load_scenario(name).controller == "psi-zdot":
            run_with("python", image, name, root / name, operator=operator)
            runs[name] = (root / name / "can.log", image)
        else:
            code, _out, err = run_main(["run", "--scenario", name, "--operator", operator,
                                        "--rerun", "off", "--out", str(root / name)])
            assert code == 0, err
            runs[name] = (root / name / "can.log", root / name / "fw-image.json")
    return runs


def m4_back_to_back(refs: dict[str, tuple[Path, Path]], scenario: str, tmp: Path,
                    operator: str = "mavlink") -> None:
    """The M4 firmware in qemu-system-arm against the reference (run with the same operator);
    FW_PERF once per step."""
    from provisioned import require_tool

    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    ref, img = refs[scenario]
    s = run_with("m4", img, scenario, tmp / "run", operator=operator)
    assert s["firmware"]["answers_missing"] == s.get("answers_faulted", 0)
    log = tmp / "run" / "can.log"
    assert_back_to_back(ref, log, watchdog_frames=scenario == "fault-tour")
    perf = frames(log, FW_PERF)
    assert len(perf) == len(frames(log, FW_STATUS))
    cycles = [int.from_bytes(bytes.fromhex(f.split("#")[1])[2:6], "little") for f in perf]
    assert min(cycles) > 0 and max(cycles) < 1 << 24


def sensor_frames(img, **changed: dict) -> list[tuple[str, dict]]:
    """One period's plant frames of a frame script, raw: the four sensor frames (the start
    depth, the design speed, small rates), FIN_STATUS last (fins at 0, no limit); `changed`:
    per message the signal values to replace (`SENS_SPEED={"U": 21072}`)."""
    from finhil.bus.codec import signal_layout
    from finhil.tools.session.config import START_DEPTH_M

    depth_lsb, speed_lsb = (signal_layout(msg, sig).scale for msg, sig in  # SI per count
                            (("SENS_DEPTH", "Depth"), ("SENS_SPEED", "U")))
    frames = [("SENS_DEPTH", {"Depth": round(START_DEPTH_M / depth_lsb), "DepthRate": 40,
                              "PsiDot": -30}),
              ("SENS_ATTITUDE", {"Phi": 0, "Theta": 12, "Psi": 100}),
              ("SENS_RATES", {"P": 0, "Q": 3, "R": -30}),
              ("SENS_SPEED", {"U": round(img.design_point.speed_mps / speed_lsb), "V": 0,
                              "W": 0}),
              ("FIN_STATUS", {f"{f}{k}": 0 for f in ("Stern", "Rudder", "Sail")
                              for k in ("RateLimited", "PosLimited", "Timeout", "Angle")})]
    return [(name, {**raw, **changed.get(name, {})}) for name, raw in frames]


def op_cmd(tick: int, arm: int = 0, hold: int = 0, mode: int = 0, c=(200, -150)
           ) -> tuple[str, dict]:
    """An OP_CMD for period `tick` (raw: Arm 1 arms, Mode 0 is MANUAL, c the two commands)."""
    return ("OP_CMD", {"Tick": tick % WIRE.modulus("OP_CMD", "Tick"), "Arm": arm,
                       "Hold": hold, "Mode": mode, "Cmd0": c[0], "Cmd1": c[1]})


# NMT reset of the fin controller (at the next SYNC: what came before it is lost)
NMT_RESET = ("NMT", {"Command": WIRE.choices("NMT", "Command")["RESET_NODE"],
                     "NodeId": WIRE.node_id("HB_FIRMWARE")})

# a frame script: per period the frames before SYNC (DBC name, raw values) and whether to
# corrupt that period's OP_CMD CRC
Script = list[tuple[list[tuple[str, dict]], bool]]


ANSWERS = frozenset({"FIN_CMD", "FW_STATUS"})  # what a frame script's players collect


def play_script(send: Callable, recv: Callable[[int], list], script: Script,
                accept: frozenset[str] = ANSWERS) -> list:
    """Send each period's frames and SYNC; the answers of the messages in `accept`, raw,
    without the CRC, as (tick, name, values)."""
    from finhil.bus.codec import Decoder, Encoder

    enc = Encoder()
    dec = Decoder(accept=set(accept), physical=False)
    out = []
    for tick, (frames, bad_crc) in enumerate(script):
        for name, raw in frames:
            m = enc.encode(name, raw, raw=True)
            if name == "OP_CMD" and bad_crc:
                m.data[0] ^= 0x5A
            send(m)
        send(enc.encode("SYNC", {"Tick": tick}))
        for m in recv(tick):
            fr = dec.decode(m)
            if fr is not None:
                out.append((tick, fr.name, {k: v for k, v in fr.raw.items() if k != "CRC"}))
    return out


def until(bus, message: str, timeout_s: float = 10.0) -> list:
    """The frames received up to the first of the DBC's `message` (FIN_CMD ends an answer,
    the heartbeat the boot), or those of `timeout_s` without it."""
    frame_id = WIRE.frame_id(message)
    got: list = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not (got and got[-1].arbitration_id == frame_id):
        if (msg := bus.recv(0.2)) is not None:
            got.append(msg)
    return got


def play_python(app, script: Script, channel: str, accept: frozenset[str] = ANSWERS
                ) -> tuple[object, list]:
    """The script to the Python firmware node running `app` (a FirmwareApp) on an in-process
    lockstep bus: (the node, the answers)."""
    from finhil.bus.inprocess import LockstepBus
    from finhil.firmware_sim.node import FirmwareNode

    master, fw_bus = LockstepBus(channel), LockstepBus(channel)
    node = FirmwareNode(app, fw_bus, app.image.rate_hz)

    def recv(_tick: int) -> list:
        node.service()
        return list(iter(lambda: master.recv(0.0), None))

    try:
        return node, play_script(master.send, recv, script, accept)
    finally:
        master.shutdown()
        fw_bus.shutdown()


def play_native(img, script: Script, workdir: Path, db=None,
                accept: frozenset[str] = ANSWERS) -> list:
    """The script to the native C firmware of `img` (built with database `db`, the shipped
    one unless given) on its SLCAN line: the answers."""
    from finhil.tools.firmware import cfirmware

    dev = cfirmware.start(img, "native", bus=None, workdir=workdir, db=db)
    bus = cfirmware.open_device_bus(dev.spec)
    try:
        until(bus, "HB_FIRMWARE")  # the boot-up heartbeat
        return play_script(bus.send, lambda _tick: until(bus, "FIN_CMD"), script, accept)
    finally:
        bus.shutdown()
        dev.proc.terminate()
        dev.proc.wait(10)
