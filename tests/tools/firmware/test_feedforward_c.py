"""The turn feedforward in the C firmware (fw_feedforward.c, fw_ff_table.c generated): an image
with the block flies nominal-small on the native firmware sending the Python firmware's FIN_CMD
(and FW_STATUS, the heartbeat) bit for bit, with the stern read at the measured roll or bearing
rate and the rudder at the command; an image without it generates the empty table."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cfirmware_support import (
    FIN_CMD,
    NMT_RESET,
    Script,
    assert_back_to_back,
    frames,
    op_cmd,
    play_native,
    play_python,
    run_with,
    sensor_frames,
)
from provisioned import require_tool

from finhil.firmware_sim.image import load
from finhil.plant.vehicle import find
from finhil.tools.design.feedforward import add_to_image
from finhil.tools.firmware import codegen_feedforward


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """The image the feedforward is added to: the thesis's structure (no pitch loop), so that
    the reset script can withhold SENS_ATTITUDE's roll angle without the loop's θ going stale."""
    from builds import shared_build

    return shared_build(tmp_path_factory, which="no-pitch-loop") / "img.json"


def _ff_image(base: Path, source: str, out: Path) -> Path:
    img = load(base)
    v = img.vehicle
    new = add_to_image(img.raw, find(v.name, v.sha256, v.path), source,
                       speeds_mps=(13.0, 15.5), rates_deg_s=(-2.0, -1.0, 0.0, 1.0))
    p = out / f"ff-{source}.json"
    p.write_text(json.dumps(new, indent=1) + "\n")
    return p


def test_an_image_without_the_block_generates_the_empty_table(base: Path) -> None:
    src = codegen_feedforward.generate(load(base))
    assert "fw_ff_table = {0};" in src and "table_0" not in src


@pytest.mark.parametrize("source", ["roll", "mixed"])
def test_the_native_firmware_applies_the_feedforward_as_the_python_one(source: str, base: Path,
                                                                       tmp_path: Path) -> None:
    require_tool("gcc")
    img = _ff_image(base, source, tmp_path)
    src = codegen_feedforward.generate(load(img))
    assert "table_1[8]" in src  # 2 speeds × 4 nodes per fin
    run_with("python", img, "nominal-small", tmp_path / "py")
    run_with("native", img, "nominal-small", tmp_path / "c")
    assert_back_to_back(tmp_path / "py" / "can.log", tmp_path / "c" / "can.log")
    a = frames(tmp_path / "py" / "can.log", FIN_CMD)
    run_with("python", base, "nominal-small", tmp_path / "base")
    assert frames(tmp_path / "base" / "can.log", FIN_CMD) != a  # the offsets act


SPEED_RAW, PHI_RAW = 31744, 6000  # SENS_SPEED.U at the grid's top speed, SENS_ATTITUDE.Phi


def _cmd0(k: int) -> int:
    """Period k's OP_CMD.Cmd0 (raw PsiDot counts): within the rudder table's cell next to its
    lowest node, where the offsets at the two speeds differ by more than a slew step and both
    are reached within a few periods (a reset starts them again from 0)."""
    return -1800 + 20 * k

QUIET_AFTER_RESET = range(5, 13)  # periods without the speed log or the roll angle


def _reset_script(img) -> Script:
    """Armed and flying with the speed log and roll angle; an NMT reset in period 5 with the
    node armed again in that same period (no STANDBY step between); a second reset in period 9
    (one STANDBY step) and armed again in 10; neither speed log nor roll angle from the first
    reset until period 13; a command every period (`_cmd0`)."""
    full = sensor_frames(img, SENS_SPEED={"U": SPEED_RAW}, SENS_ATTITUDE={"Phi": PHI_RAW})
    quiet = [f for f in full if f[0] not in ("SENS_SPEED", "SENS_ATTITUDE")]
    script = []
    for k in range(16):
        frames = list(quiet if k in QUIET_AFTER_RESET else full)
        if k == 5:
            frames = [*full, NMT_RESET, *quiet]  # what came before the reset is lost
        elif k == 9:
            frames = [NMT_RESET]
        frames.append(op_cmd(k, arm=1 if k in (0, 5, 10) else 0, c=(_cmd0(k), -150)))
        script.append((frames, False))
    return script


def test_an_nmt_reset_forgets_the_feedforward_inputs_in_both_firmwares(base: Path,
                                                                       tmp_path: Path) -> None:
    """Across an NMT reset the RAM is gone: the speed log and the roll angle read 0 (the
    grid's clamped edge) and the offsets start at 0 until new frames arrive, in the C firmware
    (fw_ff_boot) as in the Python one (a fresh sensor table at _boot) — the same FIN_CMD and
    FW_STATUS answers, armed in the reset's own period and a period after one."""
    require_tool("gcc")
    from finhil.firmware_sim.app import FirmwareApp, Params, State
    from finhil.firmware_sim.feedforward import lookup

    img = load(_ff_image(base, "roll", tmp_path))
    ff = img.feedforward
    assert [a.key for a in ff.axes] == ["SENS_ATTITUDE.Phi", "SENS_DEPTH.PsiDot"]
    assert ff.source == ("measured", "command")
    # the inputs kept across the reset would be read elsewhere in the table than 0
    assert lookup(ff, 0, SPEED_RAW, PHI_RAW) != lookup(ff, 0, 0, 0)
    assert all(lookup(ff, 1, SPEED_RAW, _cmd0(k)) != lookup(ff, 1, 0, _cmd0(k))
               for k in QUIET_AFTER_RESET)
    script = _reset_script(img)
    app = FirmwareApp(img, Params())
    node, py = play_python(app, script, "ff-reset-py")
    assert node.resets == 2
    states = [raw["State"] for _t, name, raw in py if name == "FW_STATUS"]
    assert states == [State.ACTIVE] * 9 + [State.STANDBY] + [State.ACTIVE] * 6
    assert play_native(img, script, tmp_path / "c") == py
