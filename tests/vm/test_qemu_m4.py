"""The C firmware on an emulated Cortex-M4 (issue 19 §4), every shipped scenario back to back
with the Python firmware in qemu-system-arm. With the slow tests (minutes: the M4 runs at about
10× real time), not the VM: qemu-system-arm needs no vcan0."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = sorted(p.stem for p in (REPO / "scenarios").glob("*.toml"))


@pytest.fixture(scope="module")
def python_runs(tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    from builds import shared_image
    from cfirmware_support import python_reference_runs

    return python_reference_runs(shared_image(tmp_path_factory),
                                 tmp_path_factory.mktemp("python-runs"), SCENARIOS)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_m4_firmware_matches_the_python_one_on_every_scenario(scenario: str, python_runs,
                                                                  tmp_path: Path) -> None:
    from cfirmware_support import m4_back_to_back

    m4_back_to_back(python_runs, scenario, tmp_path)
