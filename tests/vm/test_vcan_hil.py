"""The full loop over real SocketCAN (issue 7 §8): plant and firmware as separate OS processes
over vcan0, a short scenario, inside the VM harness (directly where vcan0 exists)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.vcan

SHORT = """
name = "vcan-short"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0, -1.0, 0.0], [3, -1.0, 0.0], [5, -1.5, 0.2], [12, -1.5, 0.2]]
"""


@pytest.fixture(scope="module")
def image(tmp_path_factory) -> Path:
    from builds import shared_image

    return shared_image(tmp_path_factory)


def test_full_loop_as_two_processes_over_vcan0(vcan_runner, tmp_path, image):
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT)
    img = tmp_path / "fw-image.json"
    img.write_bytes(image.read_bytes())
    out = tmp_path / "run"
    res = vcan_runner([sys.executable, "-m", "finhil.tools.cli", "run", "--processes", "--can",
                       "socketcan:vcan0", "--image", str(img), "--scenario", str(scen),
                       "--out", str(out)], 900.0, tmp_path)
    assert res.ok, res.describe()
    s = json.loads((out / "summary.json").read_text())
    assert s["sim_s"] == pytest.approx(12.0)
    fw = s["firmware"]
    # lockstep over the real bus: every period answered by the firmware process
    assert fw["answers_missing"] == 0 and fw["answers_late"] == 0
    assert sum(s["bus"]["rejected"].values()) == 0
    # the loop closed: the rudder moved away from trim towards the new bearing-rate command
    assert s["fins"]["rudder"]["max_angle_deg"] > 2.05
    # the capture is candump format on vcan0 and decodes with our DBC
    log = (out / "can.log").read_text()
    assert " vcan0 " in log.splitlines()[0]
    dec = subprocess.run([sys.executable, "-m", "cantools", "decode", "bus/finhil.dbc"],
                         input=log, capture_output=True, text=True, check=True)
    assert dec.stdout.count("FIN_CMD(") == 120 and dec.stdout.count("SYNC(") == 120
    # the telemetry tap followed the firmware process's operator link through its tlog: the
    # commanded series are the link's reports (float32), the link's own rows are there
    from recording_support import by_tick, read_recording

    rec = read_recording(out / "telemetry.rrd")
    psidot = by_tick(rec["/heading/psidot_deg_s#Scalars:scalars"])
    zdot = by_tick(rec["/depth/zdot_m_s#Scalars:scalars"])
    assert len(psidot) == 120
    assert psidot[20][0] == pytest.approx(-1.0, rel=1e-6)  # on the plateaus of the scenario
    assert psidot[110][0] == pytest.approx(-1.5, rel=1e-6) and psidot[110][0] != -1.5
    assert zdot[110][0] == pytest.approx(0.2, rel=1e-6)
    assert len(rec["/link/packets#Scalars:scalars"]["values"]) >= 10
    assert any("operator commands COMPONENT_ARM_DISARM (arm)" in str(e)
               for e in rec["/events#TextLog:text"]["values"])


def test_same_fin_cmd_stream_inline_thread_and_two_processes_over_vcan0(vcan_runner, tmp_path,
                                                                       image):
    """Invariance (ArduPilot SITL's test): the same scenario run cooperatively in one process,
    with the firmware in its own thread stepped in lockstep, and as two OS processes over
    vcan0 gives the identical FIN_CMD stream, bit for bit (the scenario goes to the firmware as
    its command schedule: a UDP operator link between processes would race the SYNC frame)."""
    from cli_support import run_main
    from hil_fixtures import fin_cmd_stream

    scen = tmp_path / "short.toml"
    scen.write_text(SHORT)
    img = tmp_path / "fw-image.json"
    img.write_bytes(image.read_bytes())
    common = ["--image", str(img), "--scenario", str(scen), "--operator", "direct",
              "--rerun", "off"]
    streams = {}
    for mode in ("inline", "thread"):
        code, _out, err = run_main(["run", *common, "--firmware", mode, "--out",
                                    str(tmp_path / mode)])
        assert code == 0, err
        streams[mode] = fin_cmd_stream(tmp_path / mode / "can.log")
    res = vcan_runner([sys.executable, "-m", "finhil.tools.cli", "run", *common, "--firmware",
                       "process", "--can", "socketcan:vcan0", "--out", str(tmp_path / "proc")],
                      900.0, tmp_path)
    assert res.ok, res.describe()
    streams["process"] = fin_cmd_stream(tmp_path / "proc" / "can.log")
    assert len(streams["inline"]) == 120
    assert len(set(streams["inline"])) > 100  # the commands move: not a constant stream
    assert streams["thread"] == streams["inline"]
    assert streams["process"] == streams["inline"]
