"""Back-to-back helpers for the C firmware: run a scenario with a firmware, compare streams."""

from __future__ import annotations

from pathlib import Path

from cli_support import run_main

FIN_CMD, FW_STATUS, HEARTBEAT = "182#", "282#", "702#"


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
    perf = frames(log, "482#")
    assert len(perf) == len(frames(log, FW_STATUS))
    cycles = [int.from_bytes(bytes.fromhex(f.split("#")[1])[2:6], "little") for f in perf]
    assert min(cycles) > 0 and max(cycles) < 1 << 24
