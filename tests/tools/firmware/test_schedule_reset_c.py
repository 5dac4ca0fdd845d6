"""A scheduled image across an NMT reset (the question of fw_ff_boot, asked of the gain
schedule): the native C firmware starts again from the default gain set with no scheduling
sample (app_boot → sched_init clears `have`, and the measured outputs' `have_meas`), as the
Python firmware's fresh ScheduledCompensator and sensor table — the same FIN_CMD, FW_STATUS and
FW_SCHED answers while the speed log stays silent after the reset."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from cfirmware_support import (
    ANSWERS,
    NMT_RESET,
    Script,
    op_cmd,
    play_native,
    play_python,
    sensor_frames,
)
from provisioned import require_tool
from schedule_support import DEFAULT, RATES_DEG_S, SPEEDS_KN, scheduled_images

from finhil.bus.codec import signal_layout
from finhil.firmware_sim.image import load
from finhil.plant.vehicle import KNOT

QUIET_AFTER_RESET = range(5, 10)  # periods without the speed log
ACCEPT = ANSWERS | {"FW_SCHED"}


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> dict[str, Path]:
    return scheduled_images(tmp_path_factory)


def _script(img) -> Script:
    """Armed at the grid's lowest speed and bearing rate (far from the default set);
    an NMT reset in period 5, armed again in that period; no speed log in QUIET_AFTER_RESET,
    then the speed log again."""
    speed = round(SPEEDS_KN[0] * KNOT / signal_layout("SENS_SPEED", "U").scale)
    rate = round(math.radians(RATES_DEG_S[0]) / signal_layout("SENS_DEPTH", "PsiDot").scale)
    assert (img.schedule.speed.key, img.schedule.rate.key) == ("SENS_SPEED.U",
                                                               "SENS_DEPTH.PsiDot")
    full = sensor_frames(img, SENS_SPEED={"U": speed}, SENS_DEPTH={"PsiDot": rate})
    quiet = [f for f in full if f[0] != "SENS_SPEED"]
    script = []
    for k in range(12):
        frames = [*full, NMT_RESET, *quiet] if k == 5 else list(
            quiet if k in QUIET_AFTER_RESET else full)
        frames.append(op_cmd(k, arm=1 if k in (0, 5) else 0, c=(-400, 0)))
        script.append((frames, False))
    return script


@pytest.mark.parametrize("mode", ["switch", "interpolate"])
def test_an_nmt_reset_starts_the_schedule_again_in_both_firmwares(mode: str, images,
                                                                 tmp_path: Path) -> None:
    require_tool("gcc")
    from finhil.firmware_sim.app import FirmwareApp, Params

    img = load(images[mode])
    script = _script(img)
    node, py = play_python(FirmwareApp(img, Params()), script, f"sched-reset-{mode}", ACCEPT)
    assert node.resets == 1
    sets = [raw["Set"] for _t, name, raw in py if name == "FW_SCHED"]
    assert sets[4] != DEFAULT  # before the reset: scheduled away from the default set
    assert sets[5:10] == [DEFAULT] * 5  # after it: no speed log, the default set
    assert sets[10] != DEFAULT  # the speed log again
    assert play_native(img, script, tmp_path, accept=ACCEPT) == py
