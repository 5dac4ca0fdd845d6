"""pytest wiring for the real-SocketCAN tests: the ``vcan`` marker and the ``vcan_runner`` fixture.

``vcan_runner(argv, timeout_s, workdir=None, *, env=None) -> Result`` runs a command (cwd = the
repo root) where ``vcan0`` exists: directly on a host that has it, otherwise in the qemu VM built by
:mod:`.harness` (provisioned once per session). If neither is possible the test is skipped with the
reason, except under ``CI=true``, where it fails: a skipped vcan test in CI is a failure.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from .harness import VcanRunner, VMUnavailable, make_runner


def pytest_configure(config: pytest.Config) -> None:
    """Register the ``vcan`` marker (so ``--strict-markers`` accepts it)."""
    config.addinivalue_line(
        "markers",
        "vcan: needs a real SocketCAN vcan0 (the host's, or the qemu VM of tests/vm/harness.py)",
    )


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() == "true"


@pytest.fixture(scope="session")
def vcan_runner(tmp_path_factory: pytest.TempPathFactory) -> VcanRunner:
    """Run commands where vcan0 exists; skip (fail under CI=true) when that is impossible."""
    counter = iter(range(1_000_000))

    def make_workdir() -> Path:
        return tmp_path_factory.mktemp(f"vcan{next(counter)}", numbered=True)

    try:
        return make_runner(make_workdir)
    except VMUnavailable as exc:
        reason = f"no vcan0 on this host and the qemu VM is unavailable: {exc}"
        if _in_ci():
            pytest.fail(f"CI=true: a vcan test must run, not skip. {reason}", pytrace=False)
        pytest.skip(reason)
