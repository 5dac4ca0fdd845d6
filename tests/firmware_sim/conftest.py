"""Fixtures of the firmware tests: the operator-link rig around the run's one image (the
image itself: `img` and `img_path` in tests/conftest.py)."""

from __future__ import annotations

import pytest
from mavlink_support import Rig

from finhil.firmware_sim.image import Image


@pytest.fixture
def rig(img: Image):
    """A vehicle and a ground station on loopback UDP around a fresh FirmwareApp."""
    r = Rig(img)
    yield r
    r.close()
