"""The one design and firmware image a test run builds, shared by every test that needs one.

`shared_build` makes the default design (what `finhil design` writes) and runs `finhil firmware
build` on it at the default rate, in-process through the CLI, once per test session, cached in
pytest's base temp folder (~10 s); `shared_image` is that image file. Modules declare their own
fixtures over these (tests/conftest.py has `built` and `img`).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cli_support import run_main


def shared_build(factory: pytest.TempPathFactory, controller: str = "psi-zdot",
                 which: str = "reference") -> Path:
    """Folder holding design.json, img.json (+ img.report.json) and build.stdout, for the
    design of `controller` with the choice set `which` (default: the reference, what `finhil
    design` writes)."""
    name = "firmware-shared" + ("" if controller == "psi-zdot" else f"-{controller}") + (
        "" if which == "reference" else f"-{which}")
    root = factory.getbasetemp() / name
    done = root / "done"
    if done.exists():
        return root
    from finhil.plant.vehicle import load as load_vehicle
    from finhil.tools.design.point import DesignRequest, choices_for, run_design

    root.mkdir(exist_ok=True)
    design = run_design(load_vehicle(None), DesignRequest(controller=controller,
                                                          **choices_for(which, controller)))
    # exactly what `finhil design` writes (tools.design.report.write_design)
    (root / "design.json").write_text(json.dumps(design.artifact(), indent=1,
                                                 allow_nan=False) + "\n")
    code, out, err = run_main(["firmware", "build", "--design", str(root / "design.json"),
                               "--out", str(root / "img.json")])
    assert code == 0, f"finhil firmware build failed on the default design: {err}"
    (root / "build.stdout").write_text(out)
    done.touch()
    return root


def shared_image(factory: pytest.TempPathFactory) -> Path:
    """The psi-zdot image of the default vehicle at the default rate (the image `finhil run`
    builds without --image)."""
    return shared_build(factory) / "img.json"


def shared_image_of(factory: pytest.TempPathFactory, controller: str) -> Path:
    """The default image of `controller` (psi-zdot: `shared_image`), built once per session."""
    return shared_build(factory, controller) / "img.json"
