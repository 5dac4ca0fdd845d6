"""Tools outside Python that some tests need, as `scripts/provision.sh` installs them.

The test suite installs nothing: without a tool a test skips with a one-line reason naming the
provisioning script, except under CI (CI=true), where a missing tool is a failure.
"""

from __future__ import annotations

import os
import shutil

import pytest

PROVISION = "bash scripts/provision.sh"


def in_ci() -> bool:
    """True when the suite runs as CI (CI=true): nothing may skip for want of a tool there."""
    return os.environ.get("CI", "").lower() == "true"


def missing(reason: str) -> None:
    """Skip the test (fail it under CI) because something it needs is not installed."""
    text = f"{reason}: run `{PROVISION}`"
    if in_ci():
        pytest.fail(f"CI=true: {text}", pytrace=False)
    pytest.skip(text)


def require_tool(name: str) -> str:
    """The path of the program `name`, or skip/fail (see `missing`)."""
    path = shutil.which(name)
    if path is None:
        missing(f"{name} is not installed")
    return path
