"""The pytest plugin (entry point `pytest11: finhil`): a team's HIL tests of its own firmware.

Options choose the device under test (`--finhil-firmware python|native|m4|can`, or
`python:MODULE:FACTORY` for a firmware double), its bus (`--finhil-can`), the image, the vehicle
and where the run folders go (`--finhil-out`). The fixture `hil` hands each test a `Hil` on that
tier (parametrize it indirectly with tier names to run a test over several); its measurements go
into the JUnit XML as properties and into `report.md` beside the run folders, with a plot of the
signals around each failed one.
"""

from __future__ import annotations

import importlib
import os
import re
import shutil
from pathlib import Path

import pytest

from finhil.defaults import PSI_ZDOT
from finhil.tools.errors import UsageError
from finhil.tools.testing.tiers import TIERS

_REPORT_KEY = pytest.StashKey[list]()


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("finhil", "finhil HIL tests of a fin-control firmware")
    g.addoption("--finhil-firmware", default="python", metavar="TIER",
                help="device under test: python, native, m4 (lockstep), can (a board or a "
                     "process on --finhil-can, real time), or python:MODULE:FACTORY (a Python "
                     "firmware made by FACTORY(image, params, step_timer=...)); default python")
    g.addoption("--finhil-can", default=None, metavar="SPEC",
                help="the bus of --finhil-firmware can: socketcan:can0, slcan:/dev/ttyACM0, ...")
    g.addoption("--finhil-image", default=None, metavar="FILE",
                help="the firmware image (default: the default design, built once per session)")
    g.addoption("--finhil-vehicle", default=None, metavar="NAME|PATH",
                help="the vehicle to run against (default: the one the image was designed for)")
    g.addoption("--finhil-rrd", action="store_true", default=False,
                help="record telemetry.rrd (rerun) in each test's run folder (a worker process "
                     "per test: slower)")
    g.addoption("--finhil-out", default=None, metavar="DIR",
                help="run folders, one per test, and report.md (default: pytest's temp folder)")


def pytest_configure(config: pytest.Config) -> None:
    """A bad --finhil-firmware is a usage error before any test runs (one line, exit 4)."""
    try:
        parse_firmware(config.getoption("finhil_firmware"))
    except UsageError as exc:
        raise pytest.UsageError(str(exc)) from None


def parse_firmware(text: str) -> tuple[str, object]:
    """`TIER` or `python:MODULE:FACTORY` → (tier, factory or None); UsageError otherwise."""
    if text.startswith("python:"):
        parts = text.split(":")
        if len(parts) != 3 or not all(parts[1:]):
            raise UsageError(f"--finhil-firmware {text}: write python:MODULE:FACTORY")
        try:
            factory = getattr(importlib.import_module(parts[1]), parts[2])
        except (ImportError, AttributeError) as exc:
            raise UsageError(f"--finhil-firmware {text}: {exc}") from None
        return "python", factory
    if text not in TIERS:
        raise UsageError(f"--finhil-firmware must be one of {', '.join(TIERS)} or "
                         f"python:MODULE:FACTORY, not {text!r}")
    return text, None


def _out_root(config: pytest.Config) -> Path:
    given = config.getoption("finhil_out")
    if given:
        return Path(given)
    factory = config._tmp_path_factory  # type: ignore[attr-defined]
    return factory.getbasetemp() / "finhil"


@pytest.fixture(scope="session")
def hil_image(request: pytest.FixtureRequest) -> Path:
    """The image the tests run: --finhil-image, else the default design built once."""
    given = request.config.getoption("finhil_image")
    if given:
        if not Path(given).is_file():
            raise pytest.UsageError(f"--finhil-image {given}: no such file")
        return Path(given)
    # deferred: the plugin loads in every pytest run; the session stack only for `hil`
    from finhil.tools.session.run import prepare

    root = _out_root(request.config) / "_image"
    path = root / "fw-image.json"
    if not path.exists():
        root.mkdir(parents=True, exist_ok=True)
        prepare(root, PSI_ZDOT, request.config.getoption("finhil_vehicle"), None, None)
    return path


@pytest.fixture
def hil(request: pytest.FixtureRequest, hil_image: Path):
    """A `finhil.tools.testing.Hil` on the tier of --finhil-firmware (or the tier this test is
    parametrized with, `indirect=["hil"]`), not yet started: call `hil.start(...)`. Its run
    folder is --finhil-out/MODULE-TEST; closed after the test."""
    cfg = request.config
    try:
        tier, factory = parse_firmware(getattr(request, "param", None)
                                       or cfg.getoption("finhil_firmware"))
    except UsageError as exc:
        raise pytest.UsageError(str(exc)) from None
    if tier == "m4" and not (shutil.which("arm-none-eabi-gcc")
                             and shutil.which("qemu-system-arm")):
        why = ("the Cortex-M4 toolchain (arm-none-eabi-gcc, qemu-system-arm) is not "
               "provisioned: run `bash scripts/provision.sh`")
        if os.environ.get("CI", "").lower() == "true":  # CI skips nothing for want of it
            pytest.fail(f"CI=true: {why}", pytrace=False)
        pytest.skip(why)
    # deferred: the plugin loads in every pytest run; the session stack only for `hil`
    from finhil.tools.testing.hil import Hil

    # MODULE-TEST[PARAMS]: one folder per test of the run
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{request.node.path.stem}-{request.node.name}")
    h = Hil(hil_image, _out_root(cfg) / name, tier=tier, can_spec=cfg.getoption("finhil_can"),
            vehicle=cfg.getoption("finhil_vehicle"), app_factory=factory,
            telemetry=cfg.getoption("finhil_rrd"))
    request.node.stash[_HIL_KEY] = h
    yield h
    h.close()
    for m in h.records:
        request.node.user_properties.append((m.name, m.verdict()))


_HIL_KEY = pytest.StashKey[object]()  # the test's Hil


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    rep = yield
    h = item.stash.get(_HIL_KEY, None)
    if h is not None and rep.when == "call":
        entries = item.config.stash.setdefault(_REPORT_KEY, [])
        entries.append((item.nodeid, h, rep.passed, rep.longreprtext if rep.failed else ""))
    return rep


def pytest_sessionfinish(session: pytest.Session) -> None:
    entries = session.config.stash.get(_REPORT_KEY, [])
    if not entries:
        return
    # deferred: the report draws with matplotlib, only at the end of a run that used `hil`
    from finhil.tools.testing.report import write_report

    write_report(_out_root(session.config), entries)


__all__ = ["hil", "hil_image", "parse_firmware"]
