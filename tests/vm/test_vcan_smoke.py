"""Smoke tests of real SocketCAN on vcan0: python-can socketcan buses and can-utils' candump.

One script (written to the run's workdir) does every check in one VM boot; it records what it saw
in ``smoke.json`` and candump's capture in ``candump.log``, and the assertions run here on the
host. Two more short runs check the harness itself: exit code and streams, and the timeout.
"""

from __future__ import annotations

import json
import re
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import pytest

from .harness import BOOT_ALLOWANCE_S, Result, VcanRunner, host_has_vcan

pytestmark = pytest.mark.vcan

#: Frames cansend puts on the bus for candump, then the python-can ones (ID, extended, data).
CANSEND_FRAMES: tuple[str, ...] = ("123#DEADBEEF", "1ABCDE0F#0011223344556677")
PYCAN_FRAMES: tuple[tuple[int, bool, bytes], ...] = (
    (0x321, False, b"\x01\x02\x03"),
    (0x7FF, False, b""),
)

#: Guard on the smoke script's run (boot time comes on top in the VM).
SMOKE_TIMEOUT_S: float = 120.0

SMOKE_SCRIPT: str = textwrap.dedent(
    r'''
    """vcan0 smoke checks; writes smoke.json (and candump.log) into the folder given as argv[1]."""
    import json, os, signal, socket, statistics, subprocess, sys, time, traceback
    from pathlib import Path

    out = Path(sys.argv[1])
    cansend_frames = json.loads(sys.argv[2])
    pycan_frames = [(i, e, bytes.fromhex(d)) for i, e, d in json.loads(sys.argv[3])]
    report = {"where": os.environ.get("FINHIL_VCAN_WHERE"), "kernel": os.uname().release,
              "python": sys.executable, "timings": {}}
    t_start = time.monotonic()

    def vcan_receivers():
        """Receivers registered on vcan0 (lines of /proc/net/can/rcvlist_all), or None."""
        try:
            text = Path("/proc/net/can/rcvlist_all").read_text()
        except OSError:
            return None
        return sum(1 for line in text.splitlines() if line.split()[:1] == ["vcan0"])

    try:
        t0 = time.monotonic()
        import can
        report["timings"]["import_can_s"] = time.monotonic() - t0
        report["python_can"] = can.__version__
        report["arphrd"] = int(Path("/sys/class/net/vcan0/type").read_text())
        report["operstate_flags"] = Path("/sys/class/net/vcan0/flags").read_text().strip()

        # (a) two socketcan buses: one sends, the other receives
        t0 = time.monotonic()
        with can.Bus(interface="socketcan", channel="vcan0") as tx, \
                can.Bus(interface="socketcan", channel="vcan0") as rx:
            a = {"tx_channel_info": tx.channel_info, "rx_channel_info": rx.channel_info,
                 "tx_family": int(tx.socket.family), "rx_family": int(rx.socket.family),
                 "rx_type": int(rx.socket.type), "AF_CAN": int(socket.AF_CAN),
                 "SOCK_RAW": int(socket.SOCK_RAW), "bus_class": type(tx).__name__}
            sent = [can.Message(arbitration_id=0x123, data=b"\x11\x22\x33\x44",
                                is_extended_id=False),
                    can.Message(arbitration_id=0x1ABCDE0F, data=bytes(range(8)),
                                is_extended_id=True),
                    can.Message(arbitration_id=0x000, data=b"", is_extended_id=False)]
            for msg in sent:
                tx.send(msg, timeout=1.0)
            got = []
            for _ in sent:
                msg = rx.recv(timeout=5.0)
                if msg is None:
                    break
                got.append({"id": msg.arbitration_id, "ext": msg.is_extended_id,
                            "data": bytes(msg.data).hex(), "dlc": msg.dlc,
                            "channel": msg.channel, "timestamp": msg.timestamp})
            a["sent"] = [{"id": m.arbitration_id, "ext": m.is_extended_id,
                          "data": bytes(m.data).hex()} for m in sent]
            a["received"] = got
            a["tx_saw_own"] = tx.recv(timeout=0.2) is not None
            latencies = []
            for k in range(20):
                t1 = time.perf_counter()
                tx.send(can.Message(arbitration_id=0x555, data=bytes([k])), timeout=1.0)
                msg = rx.recv(timeout=5.0)
                if msg is None or msg.data[0] != k:
                    break
                latencies.append(time.perf_counter() - t1)
            a["latency_median_us"] = statistics.median(latencies) * 1e6 if latencies else None
            a["latency_count"] = len(latencies)
        report["pycan"] = a
        report["timings"]["pycan_s"] = time.monotonic() - t0

        # (b) candump -L captures frames from cansend and from python-can
        t0 = time.monotonic()
        expected = len(cansend_frames) + len(pycan_frames)
        before = vcan_receivers()
        b = {"expected": expected, "receivers_before": before}
        with open(out / "candump.log", "w") as log, open(out / "candump.err", "w") as err:
            dump = subprocess.Popen(["candump", "-L", "-n", str(expected), "vcan0"],
                                    stdout=log, stderr=err)
        deadline = time.monotonic() + 15.0
        ready = False
        while time.monotonic() < deadline and dump.poll() is None:
            now = vcan_receivers()
            if now is not None and before is not None and now > before:
                ready = True
                break
            time.sleep(0.05)
        b["ready_by_rcvlist"] = ready
        time.sleep(0.2 if ready else 2.0)
        b["cansend_rc"] = [subprocess.run(["cansend", "vcan0", f], timeout=20).returncode
                           for f in cansend_frames]
        with can.Bus(interface="socketcan", channel="vcan0") as bus:
            for ident, ext, data in pycan_frames:
                bus.send(can.Message(arbitration_id=ident, is_extended_id=ext, data=data),
                         timeout=1.0)
        try:
            b["candump_rc"] = dump.wait(timeout=15.0)
            b["candump_stopped"] = False
        except subprocess.TimeoutExpired:
            dump.send_signal(signal.SIGINT)  # candump flushes its output on SIGINT
            b["candump_rc"] = dump.wait(timeout=10.0)
            b["candump_stopped"] = True
        report["candump"] = b
        report["timings"]["candump_s"] = time.monotonic() - t0
    except BaseException:
        report["error"] = traceback.format_exc()
    report["timings"]["script_s"] = time.monotonic() - t_start
    (out / "smoke.json").write_text(json.dumps(report, indent=2))
    sys.exit(1 if "error" in report else 0)
    '''
).lstrip()

CANDUMP_LINE = re.compile(
    r"^\((?P<ts>\d+\.\d+)\) (?P<chan>\S+) (?P<id>[0-9A-F]{3}|[0-9A-F]{8})#(?P<data>[0-9A-F]*)$"
)


@dataclass(frozen=True)
class Smoke:
    """One run of SMOKE_SCRIPT: the harness result, its JSON report and candump's log."""

    result: Result
    report: dict[str, Any]
    candump_log: str
    workdir: Path


@pytest.fixture(scope="module")
def smoke(vcan_runner: VcanRunner, tmp_path_factory: pytest.TempPathFactory) -> Smoke:
    """Run every vcan0 check in one go (one VM boot where the host has no vcan)."""
    workdir = tmp_path_factory.mktemp("vcan-smoke")
    script = workdir / "smoke.py"
    script.write_text(SMOKE_SCRIPT)
    pycan = [[i, e, d.hex()] for i, e, d in PYCAN_FRAMES]
    argv = [sys.executable, str(script), str(workdir), json.dumps(list(CANSEND_FRAMES)),
            json.dumps(pycan)]
    # About 10 s of wall time in the VM on an idle 2-core machine, 40 s under heavy load.
    result = vcan_runner(argv, SMOKE_TIMEOUT_S, workdir)
    report_path = workdir / "smoke.json"
    assert report_path.exists(), f"the smoke script wrote no report\n{result.describe()}"
    report = json.loads(report_path.read_text())
    assert "error" not in report, f"{report['error']}\n{result.describe()}"
    assert result.ok, result.describe()
    log = workdir / "candump.log"
    return Smoke(result, report, log.read_text() if log.exists() else "", workdir)


def test_runs_where_vcan_exists(smoke: Smoke, vcan_runner: VcanRunner) -> None:
    """It ran on the host if that has vcan0, else in the VM; vcan0 is a CAN device (ARPHRD 280)."""
    expected = "host" if host_has_vcan() else "vm"
    assert vcan_runner.where == expected
    assert smoke.result.where == expected
    assert smoke.report["where"] == expected
    assert smoke.report["arphrd"] == 280  # ARPHRD_CAN
    assert int(smoke.report["operstate_flags"], 16) & 0x1  # IFF_UP
    if expected == "vm":
        assert smoke.report["kernel"] == vcan_runner.vm.kernel_version  # type: ignore[union-attr]
    print(
        f"\nvcan smoke: where={smoke.result.where} wall={smoke.result.duration_s:.1f}s "
        f"boot={smoke.result.boot_s} command={smoke.result.command_s} "
        f"timings={smoke.report['timings']}"
    )


def test_python_can_socketcan_frames_cross(smoke: Smoke) -> None:
    """A python-can socketcan bus sends three frames; a second bus on vcan0 receives them."""
    a = smoke.report["pycan"]
    assert a["bus_class"] == "SocketcanBus"
    assert a["tx_channel_info"] == "socketcan channel 'vcan0'"
    assert a["tx_family"] == a["rx_family"] == a["AF_CAN"] == 29  # a real AF_CAN socket
    assert a["rx_type"] == a["SOCK_RAW"]
    received = [{k: m[k] for k in ("id", "ext", "data")} for m in a["received"]]
    assert received == a["sent"]
    assert [m["dlc"] for m in a["received"]] == [4, 8, 0]
    assert all(m["channel"] == "vcan0" for m in a["received"])
    stamps = [m["timestamp"] for m in a["received"]]
    assert stamps == sorted(stamps) and stamps[0] > 1e9  # kernel receive timestamps
    assert a["tx_saw_own"] is False  # receive_own_messages defaults to off
    assert a["latency_count"] == 20
    assert a["latency_median_us"] is not None and a["latency_median_us"] < 100_000


def _parse_candump(text: str) -> list[tuple[str, int, bool, bytes]]:
    """(channel, id, extended, data) per ``candump -L`` line; any other line fails the test."""
    frames = []
    for line in text.splitlines():
        match = CANDUMP_LINE.match(line)
        assert match, f"not a candump -L line: {line!r}"
        ident, data = match["id"], bytes.fromhex(match["data"])
        frames.append((match["chan"], int(ident, 16), len(ident) == 8, data))
    return frames


def test_candump_captures_cansend_and_python_can(smoke: Smoke) -> None:
    """candump -L logged exactly the frames cansend and python-can sent, in order."""
    b = smoke.report["candump"]
    assert b["cansend_rc"] == [0] * len(CANSEND_FRAMES)
    assert b["candump_rc"] == 0 and not b["candump_stopped"], (b, smoke.candump_log)
    expected = []
    for frame in CANSEND_FRAMES:
        ident, data = frame.split("#")
        expected.append(("vcan0", int(ident, 16), len(ident) == 8, bytes.fromhex(data)))
    expected += [("vcan0", i, e, d) for i, e, d in PYCAN_FRAMES]
    got = _parse_candump(smoke.candump_log)
    if smoke.result.where == "vm":
        assert got == expected  # the VM's vcan0 carries nothing else
    else:
        assert [f for f in got if f in expected] == expected[: len(got)]
    # python-can's own reader understands the log too (the format our runs write as can.log).
    read = [
        (m.channel, m.arbitration_id, m.is_extended_id, bytes(m.data))
        for m in can.CanutilsLogReader(smoke.workdir / "candump.log")
    ]
    assert read == got


def test_exit_code_and_streams(vcan_runner: VcanRunner) -> None:
    """The command's exit code, stdout and stderr come back separately; cwd is the repo root."""
    repo = Path(__file__).resolve().parents[2]
    res = vcan_runner(
        ["sh", "-c", "pwd; ip -o link show vcan0 | grep -c vcan0; echo oops >&2; exit 3"], 30.0
    )
    assert res.returncode == 3 and not res.timed_out, res.describe()
    assert res.stdout.split() == [str(repo), "1"], res.describe()
    assert res.stderr.strip() == "oops"
    assert res.output == res.stdout + res.stderr


def test_timeout_is_enforced(vcan_runner: VcanRunner) -> None:
    """A command that outlives timeout_s is killed and reported as timed out."""
    res = vcan_runner(["sleep", "120"], 3.0)
    assert res.timed_out and res.returncode != 0, res.describe()
    limit = 3.0 + (BOOT_ALLOWANCE_S if res.where == "vm" else 5.0)
    assert res.duration_s < limit, res.describe()
    if res.command_s is not None:
        assert res.command_s < 30.0, res.describe()
