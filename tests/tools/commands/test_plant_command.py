"""`finhil plant` (issue 19 part 2): the plant, the command computer and the ground station as
the time master for a firmware the bench does not start — here the native C firmware, started
by the test on an SLCAN line over loopback TCP, as a board would sit on its adapter — and its
refusals: a bus that cannot be opened, a device that does not answer."""

from __future__ import annotations

import json
import socket
import subprocess
import threading
from pathlib import Path

import pytest
from cfirmware_support import FIN_CMD, frames
from cli_support import run_main
from provisioned import require_tool

from finhil.firmware_sim.image import load
from finhil.tools.firmware import cfirmware


@pytest.fixture(scope="module")
def image(tmp_path_factory) -> Path:
    from builds import shared_image

    return shared_image(tmp_path_factory)


def test_plant_drives_a_firmware_it_did_not_start(image: Path, tmp_path: Path) -> None:
    """The native firmware as its own process, listening for SLCAN; `finhil plant` connects,
    runs nominal-small in lockstep with the MAVLink operator and writes the run folder; its
    FIN_CMD stream equals `finhil run`'s with the Python firmware, bit for bit."""
    require_tool("gcc")
    binary = cfirmware.build(load(image), "native")
    port = cfirmware.free_tcp_port()
    proc = subprocess.Popen([str(binary), "--slcan-listen", str(port), "--lockstep"],
                            stdout=subprocess.DEVNULL)
    try:
        cfirmware.wait_listening(port, proc)
        code, out, err = run_main(["plant", "--can", f"slcan:socket://127.0.0.1:{port}",
                                   "--image", str(image), "--scenario", "nominal-small",
                                   "--out", str(tmp_path / "board")])
        assert code == 0, err
    finally:
        proc.terminate()
        proc.wait(10)
    board = tmp_path / "board"
    for name in ("summary.json", "can.log", "mavlink.tlog", "telemetry.rrd"):
        assert (board / name).is_file(), name
    assert str(board / "summary.json") in out
    s = json.loads((board / "summary.json").read_text())
    assert s["firmware"]["steps"] == 2000 and s["firmware"]["answers_missing"] == 0
    assert s["firmware"]["final_state"] == "ACTIVE"
    code, _out, err = run_main(["run", "--image", str(image), "--scenario", "nominal-small",
                                "--rerun", "off", "--out", str(tmp_path / "python")])
    assert code == 0, err
    want = frames(tmp_path / "python" / "can.log", FIN_CMD)
    got = frames(board / "can.log", FIN_CMD)
    assert len(want) == 2000 and len(set(want)) > 50
    assert got == want


def test_plant_refuses_a_bus_it_cannot_open(image: Path, tmp_path: Path) -> None:
    """Nothing listening, an unknown interface, the in-process bus: one line, exit 2, no
    run files."""
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    for spec, why in ((f"slcan:socket://127.0.0.1:{free}", "refused"),
                      ("bogus:x", "unknown CAN interface"),
                      ("virtual:x", "needs a bus it can reach")):
        out = tmp_path / spec.split(":")[0]
        code, _out, err = run_main(["plant", "--can", spec, "--image", str(image),
                                    "--scenario", "nominal-small", "--rerun", "off",
                                    "--out", str(out)])
        assert code == 2, (spec, err)
        assert why in err and len(err.strip().splitlines()) == 1, err
        assert not (out / "can.log").exists()


def test_plant_says_how_long_it_waited_for_a_silent_device(image: Path,
                                                           tmp_path: Path) -> None:
    """A device that takes the connection but never answers SYNC: one line naming the bus and
    the wait, exit 2."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    held: list[socket.socket] = []
    th = threading.Thread(target=lambda: held.append(server.accept()[0]), daemon=True)
    th.start()
    try:
        code, _out, err = run_main(["plant", "--can", f"slcan:socket://127.0.0.1:{port}",
                                    "--image", str(image), "--scenario", "nominal-small",
                                    "--rerun", "off", "--wait-s", "0.5",
                                    "--out", str(tmp_path / "silent")])
    finally:
        th.join(5)
        for c in held:
            c.close()
        server.close()
    assert code == 2
    assert "no answer from the device" in err and "within 0.5 s" in err
    assert f"127.0.0.1:{port}" in err and len(err.strip().splitlines()) == 1
