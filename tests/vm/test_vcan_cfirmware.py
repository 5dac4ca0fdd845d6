"""The C firmware as a native process on real SocketCAN (issue 19 §3): plant and C firmware as
two OS processes over vcan0 in the VM harness, back to back with the Python firmware's run of
the same scenarios, FIN_CMD and FW_STATUS bit for bit (fault-tour: see assert_back_to_back)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.vcan

SCENARIOS = ("nominal-small", "fault-tour")


@pytest.fixture(scope="module")
def image(tmp_path_factory) -> Path:
    from builds import shared_image

    return shared_image(tmp_path_factory)


def test_the_native_firmware_on_vcan0_matches_the_python_one(vcan_runner, tmp_path, image):
    from cfirmware_support import assert_back_to_back, run_with
    from provisioned import require_tool

    from finhil.firmware_sim.image import load
    from finhil.tools.firmware import cfirmware

    require_tool("gcc")
    img = tmp_path / "fw-image.json"
    img.write_bytes(image.read_bytes())
    cache = tmp_path / "fw-cache"  # built here; the guest's HOME is a tmpfs
    cfirmware.build(load(img), "native", cache=cache)
    jobs = []
    for name in SCENARIOS:
        run_with("python", img, name, tmp_path / f"py-{name}")
        jobs.append(" ".join([sys.executable, "-m", "finhil.tools.cli", "run", "--firmware",
                              "native", "--can", "socketcan:vcan0", "--operator", "mavlink",
                              "--rerun", "off", "--image", str(img), "--scenario", name,
                              "--out", str(tmp_path / f"c-{name}")]))
    res = vcan_runner(["/bin/sh", "-c", " && ".join(jobs)], 1500.0, tmp_path,
                      env={"FINHIL_FW_CACHE": str(cache)})
    assert res.ok, res.describe()
    for name in SCENARIOS:
        log = tmp_path / f"c-{name}" / "can.log"
        assert " vcan0 " in log.read_text().splitlines()[0]
        assert_back_to_back(tmp_path / f"py-{name}" / "can.log", log,
                            watchdog_frames=name == "fault-tour")
