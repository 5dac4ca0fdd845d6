"""The turn feedforward in the C firmware (fw_feedforward.c, fw_ff_table.c generated): an image
with the block flies nominal-small on the native firmware sending the Python firmware's FIN_CMD
(and FW_STATUS, the heartbeat) bit for bit, with the stern read at the measured roll or bearing
rate and the rudder at the command; an image without it generates the empty table."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cfirmware_support import FIN_CMD, assert_back_to_back, frames, run_with
from provisioned import require_tool

from finhil.firmware_sim.image import load
from finhil.plant.vehicle import find
from finhil.tools.design.feedforward import add_to_image
from finhil.tools.firmware import codegen_feedforward


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    from builds import shared_image

    return shared_image(tmp_path_factory)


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
