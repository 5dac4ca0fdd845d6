"""Shared fixtures: the shipped NPS AUV II and its trims for the plant tests (helpers in
vehicle_support), the thesis vehicle and its designs, and the run's one firmware build.

Test modules import helpers from support modules, never from a conftest (there is more than one).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from tiers import is_slow
from vehicle_support import SPEED_MPS, TURN_RUDDER_RAD

from finhil.plant import trim as trim_mod
from finhil.plant.dynamics import Plant
from finhil.plant.linearize import Linearization, linearize
from finhil.plant.vehicle import Vehicle, load

TESTS = Path(__file__).resolve().parent


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark the slow part's tests `slow` (tests/tiers.py): `-m "not slow"` is the fast part."""
    for item in items:
        path = Path(str(item.fspath)).resolve()
        if path.is_relative_to(TESTS) and is_slow(path.relative_to(TESTS).as_posix()):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def vehicle() -> Vehicle:
    """The shipped NPS AUV II."""
    return load("npsauv2")


@pytest.fixture(scope="session")
def plant(vehicle: Vehicle) -> Plant:
    """NPS AUV II compiled for evaluation."""
    return Plant(vehicle)


@pytest.fixture(scope="session")
def straight_trim(plant: Plant) -> trim_mod.Trim:
    """Straight and level at 3 kn."""
    return trim_mod.straight(plant, SPEED_MPS)


@pytest.fixture(scope="session")
def turn_trim(plant: Plant) -> trim_mod.Trim:
    """Steady +2 degree rudder turn, propeller of the 3 kn straight run."""
    return trim_mod.turn(plant, SPEED_MPS, TURN_RUDDER_RAD)


@pytest.fixture(scope="session")
def straight_lin(plant: Plant, straight_trim: trim_mod.Trim) -> Linearization:
    """Linearization at the straight run."""
    return linearize(plant, straight_trim)


@pytest.fixture(scope="session")
def turn_lin(plant: Plant, turn_trim: trim_mod.Trim) -> Linearization:
    """Linearization at the +2 degree turn."""
    return linearize(plant, turn_trim)


# ------------------------------------------------------------------ the thesis's designs
@pytest.fixture(scope="session")
def thesis_vehicle() -> Vehicle:
    """The default vehicle, thesis-30kt."""
    return load(None)


@pytest.fixture(scope="session")
def lin(thesis_vehicle: Vehicle) -> Linearization:
    """The linearization at the vehicle's design point (30 kn, +2° rudder)."""
    from finhil.tools.design import point as ds

    return ds.design_point(thesis_vehicle, None, None)


@pytest.fixture(scope="session")
def designs(thesis_vehicle: Vehicle, lin: Linearization) -> dict:
    """One default design (finhil's reference choices: ω0 = 0.1 rad/s, q = 30, S_y by the rule
    of 4.3, the pitch loop) per controller, shared by the design tests (read only)."""
    from finhil.tools.design import point as ds
    from finhil.tools.design.lqg_ltr import CONTROLLERS

    return {c: ds.run_design(thesis_vehicle, ds.DesignRequest(controller=c), lin=lin)
            for c in CONTROLLERS}


@pytest.fixture(scope="session")
def structure_designs(thesis_vehicle: Vehicle, lin: Linearization) -> dict:
    """The reference procedure on the thesis's structure (no pitch loop: the choice set
    `no-pitch-loop`), one per controller: what the slow-mode studies depart from (read only)."""
    from finhil.tools.design import point as ds
    from finhil.tools.design.lqg_ltr import CONTROLLERS

    return {c: ds.run_design(thesis_vehicle, ds.DesignRequest(
        controller=c, **ds.choices_for("no-pitch-loop", c)), lin=lin) for c in CONTROLLERS}


@pytest.fixture(scope="session")
def auto_designs(thesis_vehicle: Vehicle, lin: Linearization) -> dict:
    """The reference procedure with `--scaling auto` (the rule of 4.3 on this plant's own
    separation) on the thesis's structure (no pitch loop), for the tests of that rule."""
    from finhil.tools.design import point as ds
    from finhil.tools.design.lqg_ltr import CONTROLLERS

    return {c: ds.run_design(thesis_vehicle, ds.DesignRequest(controller=c, scaling="auto",
                                                              pitch_gain=0.0),
                             lin=lin) for c in CONTROLLERS}


# ------------------------------------------------------------------ the firmware tests' build
@pytest.fixture(scope="session")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session's shared design + image folder (`builds.shared_build`)."""
    from builds import shared_build

    return shared_build(tmp_path_factory)


@pytest.fixture(scope="session")
def img_path(built: Path) -> Path:
    """The run's one image file (`builds.shared_image`)."""
    return built / "img.json"


@pytest.fixture(scope="session")
def img(built: Path):
    """The image of the default design at 10 Hz (modules with their own `img` override it)."""
    from finhil.firmware_sim.image import load as load_image

    return load_image(built / "img.json")
