"""The suite's parts (tests/tiers.py): every module the slow list names exists (a renamed one
would fall into the fast part unseen), and the marker lands on exactly the listed modules."""

from __future__ import annotations

from pathlib import Path

import pytest
from tiers import SLOW_FOLDERS, SLOW_MODULES, is_slow

TESTS = Path(__file__).resolve().parent


@pytest.mark.parametrize("relpath", SLOW_MODULES + SLOW_FOLDERS)
def test_every_slow_path_exists(relpath: str) -> None:
    assert (TESTS / relpath).exists(), f"tests/tiers.py names {relpath}, which is not there"


def test_the_marker_follows_the_list(request: pytest.FixtureRequest) -> None:
    """This module is fast and unmarked; a listed module's tests are collected marked slow."""
    assert request.node.get_closest_marker("slow") is None
    assert not is_slow("test_tiers.py")
    assert is_slow("vm/test_qemu_m4.py") and is_slow("tools/firmware/test_cfirmware.py")
    assert not is_slow("tools/firmware/test_cfirmware_extra.py")  # exact names, no prefixes
