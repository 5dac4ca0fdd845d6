"""Issue 15 §5: the logs of a lockstep `finhil run` in simulated time from a real epoch.

The tlog (read by pymavlink's reader, what mavlogdump, mavsummarize and MAVExplorer use) spans
the run's simulated time, not the few wall-clock seconds it took; can.log starts at the same
epoch and never goes backwards; ATTITUDE.yaw is in MAVLink's −π…π.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import pytest
from cli_support import run_main
from mavlink_support import shared_image

from finhil.plant.node import LOG_EPOCH_S

RUN = """name = "log-epoch"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0.0, -1.5, 0.0], [30.0, -1.5, 0.1]]
"""


@pytest.fixture(scope="module")
def img_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return shared_image(tmp_path_factory)


def test_lockstep_logs_are_in_simulated_time(img_path: Path, tmp_path: Path) -> None:
    scen = tmp_path / "s.toml"
    scen.write_text(RUN)
    out = tmp_path / "run"
    code, _o, err = run_main(["run", "--image", str(img_path), "--scenario", str(scen),
                              "--out", str(out), "--rerun", "off"])
    assert code == 0, err
    stamps = [float(re.match(r"\((\d+\.\d+)\)", line).group(1))
              for line in (out / "can.log").read_text().splitlines()]
    assert stamps[0] == LOG_EPOCH_S and stamps == sorted(stamps)
    assert stamps[-1] - stamps[0] == pytest.approx(29.9, abs=1e-5)
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(out / "mavlink.tlog"))
    ts, yaws = [], []
    while (m := log.recv_match()) is not None:
        ts.append(m._timestamp)
        if m.get_type() == "ATTITUDE":
            yaws.append(m.yaw)
    assert ts[0] == LOG_EPOCH_S and ts == sorted(ts)
    assert 29.0 <= ts[-1] - ts[0] <= 29.9 + 1e-6  # 30 s of simulated time, not wall time
    assert yaws and all(-math.pi <= y <= math.pi for y in yaws)
    assert any(y < 0 for y in yaws)  # the turn to port crosses north: negative, not 2π − x
