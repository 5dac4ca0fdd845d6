"""The sweep `finhil compare` flies, in every firmware (issue 31 §2): compare's own sweep
scenarios (`compare.sweep_scenario` from the single ψ̇–ż design's trim bearing rate) at the two
turn reversals that cross the most region edges (+1 °/s and −3 °/s), flown by compare's own run
configurations (`compare.scheduled_configs`: started in the single design's trim;
`compare.feedforward_configs`: the single design with the turn feedforward) with
`finhil run --firmware python`, `native` and `m4`; FIN_CMD, FW_STATUS, the heartbeat and FW_SCHED
bit for bit against the Python firmware.

The scheduled images are the small test grids' (tests/schedule_support.py for ψ̇–ż,
tests/rtheta_schedule_support.py for r–θ), not compare's full `finhil schedule` grids (minutes to
design). The Python and native firmwares fly compare's scenarios whole (100 s); the m4 firmware
(qemu, ~10× slower) flies them cut to `M4_S` (the scenario object's hold cut, its 5 s ramp kept;
the ψ̇–ż switch image's set changes all come before it), against the Python firmware on the same
cut scenario, for one scheduled image of each mode (ψ̇–ż) and the feedforward image."""

from __future__ import annotations

import argparse
import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from builds import shared_image
from cfirmware_support import FIN_CMD, assert_back_to_back, frames
from provisioned import require_tool
from rtheta_schedule_support import rtheta_schedule
from schedule_support import scheduled_images

from finhil.bus.codec import layouts, unpack
from finhil.defaults import PSI_ZDOT, R_THETA
from finhil.tools.commands.run import options
from finhil.tools.design.scheduling import IMAGES
from finhil.tools.session import compare
from finhil.tools.session.config import load_config
from finhil.tools.session.run import run_scenario

COMMANDS_DEG_S = (1.0, -3.0)  # the reversal and the tightening: both cross region edges
M4_S = 40.0  # the m4 runs' scenario length (compare flies compare.SWEEP_S, 100 s)
FW_SCHED = f"{layouts()['FW_SCHED'].frame_id:03X}#"
IMAGE_NAMES = (*(f"{c}-scheduled-{m}" for c in (PSI_ZDOT, R_THETA) for m in IMAGES),
               f"{PSI_ZDOT}-feedforward")
M4_NAMES = (f"{PSI_ZDOT}-scheduled-switch", f"{PSI_ZDOT}-scheduled-interpolate",
            f"{PSI_ZDOT}-feedforward")
COUNTED: dict[str, int] = {"FIN_CMD": 0, "FW_SCHED": 0}  # frames compared (printed at the end)


def _schedules(factory, out: Path, psi_name: str) -> tuple[object, Path, Path]:
    """The single ψ̇–ż configuration, a ψ̇–ż schedule folder `out/psi_name` of the session's
    scheduled images, and the session's r–θ schedule folder."""
    single = load_config(shared_image(factory), None, controller=PSI_ZDOT)
    psi = out / psi_name
    psi.mkdir()
    for mode, p in scheduled_images(factory).items():
        shutil.copy(p, psi / IMAGES[mode])
    rtheta, _summary = rtheta_schedule(factory)
    return single, psi, rtheta


@pytest.fixture(scope="module")
def everyone(tmp_path_factory) -> tuple[dict, float]:
    """compare's run configurations of the scheduled (both controllers, both modes) and the
    feedforward designs, and the single ψ̇–ż design's trim bearing rate (°/s) compare's sweep
    starts from."""
    out = tmp_path_factory.mktemp("sweep-compare")
    single, psi, rtheta = _schedules(tmp_path_factory, out, "schedule-psi-zdot")
    cfgs, _folders = compare.scheduled_configs(out, None, [str(psi), str(rtheta)], single)
    cfgs.update(compare.feedforward_configs(out, single))
    assert set(cfgs) == set(IMAGE_NAMES)
    # as compare.run_all: the single ψ̇–ż design's bearing rate, for every controller
    start = math.degrees(single.image.design_point.trim_outputs.get("psidot", -0.0183))
    return cfgs, start


def test_a_relative_schedule_folder_is_recorded_absolute(tmp_path_factory, monkeypatch) -> None:
    """`finhil compare --schedule sch-pz` from the folder holding it: compare.json names the
    folder so that DIR/regions.png (drawn inside DIR's staging folder) finds its regions.json
    — a relative name was joined to DIR and the picture failed after every run."""
    out = tmp_path_factory.mktemp("relative-compare")
    single, _psi, rtheta = _schedules(tmp_path_factory, out, "sch-pz")
    monkeypatch.chdir(out)
    _cfgs, folders = compare.scheduled_configs(out / "cmp", None, ["sch-pz", str(rtheta)],
                                               single)
    assert Path(folders[PSI_ZDOT]).is_absolute()
    assert (out / "cmp" / folders[PSI_ZDOT] / IMAGES["switch"]).exists()


def scenario(cfg, cmd: float, start: float, cut_s: float | None = None):
    """compare's sweep scenario of `cmd`, whole or its hold cut at `cut_s`."""
    s = compare.sweep_scenario(cmd, cfg.controller, start)
    if cut_s is None:
        return s
    keep = s.t < cut_s
    t = np.append(s.t[keep], cut_s)
    values = np.vstack([s.values[keep], [np.interp(cut_s, s.t, s.values[:, i])
                                         for i in range(2)]])
    return dataclasses.replace(s, t=t, values=values)


def fly(cfg, scen, firmware: str, out: Path) -> Path:
    """One run as `finhil run --firmware FIRMWARE` (the operator over MAVLink, as compare's);
    its can.log."""
    opts = options(argparse.Namespace(processes=False, firmware=firmware, realtime=False,
                                      operator=None, can=None, failure_injection=False))
    opts.check()
    out.mkdir(parents=True)
    res = run_scenario(cfg, scen, out, opts)
    assert res.summary["firmware"]["answers_missing"] == 0
    return out / "can.log"


@pytest.fixture(scope="module")
def python_runs(everyone, tmp_path_factory) -> dict[tuple[str, float, float | None], Path]:
    """The Python firmware's can.log of every image and command, whole and (for the m4
    images) cut at M4_S: the reference."""
    cfgs, start = everyone
    root = tmp_path_factory.mktemp("sweep-python")
    runs = [(n, c, None) for n in IMAGE_NAMES for c in COMMANDS_DEG_S]
    runs += [(n, c, M4_S) for n in M4_NAMES for c in COMMANDS_DEG_S]
    return {(n, c, cut): fly(cfgs[n], scenario(cfgs[n], c, start, cut), "python",
                             root / f"{n}{c:+.0f}-{cut or compare.SWEEP_S:g}s")
            for n, c, cut in runs}


def first_difference(a: list[str], b: list[str]) -> str:
    """Where two frame streams part: the step (frame index) and both frames."""
    i = next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), min(len(a), len(b)))
    return (f"first at step {i} of {len(a)}: python {a[i] if i < len(a) else None}, "
            f"C {b[i] if i < len(b) else None}")


def assert_same_run(ref: Path, dut: Path, scheduled: bool) -> None:
    """FIN_CMD, FW_STATUS and the heartbeat bit for bit; FW_SCHED too, one per step, for a
    scheduled image (none for the feedforward one, a single design)."""
    for prefix in (FIN_CMD, FW_SCHED):
        a, b = frames(ref, prefix), frames(dut, prefix)
        assert b == a, f"{dut.parent.name}: {prefix} differs, {first_difference(a, b)}"
    assert_back_to_back(ref, dut)
    n, sched = len(frames(ref, FIN_CMD)), len(frames(ref, FW_SCHED))
    assert sched == n if scheduled else sched == 0
    COUNTED["FIN_CMD"] += n
    COUNTED["FW_SCHED"] += sched
    print(f"\n{dut.parent.name}: {n} FIN_CMD, {sched} FW_SCHED equal; so far {COUNTED}")


def sets_of(log: Path) -> list[int]:
    """The active gain set of every step (FW_SCHED.Set)."""
    lay = layouts()["FW_SCHED"]
    return [unpack(lay, bytes.fromhex(f.split("#")[1]))["Set"] for f in frames(log, FW_SCHED)]


def test_the_sweeps_cross_region_edges(python_runs) -> None:
    """The comparison is worth making: the ψ̇–ż switch image changes its set at both commands,
    the reversal and the tightening ending in different sets, also within the m4 runs' cut;
    the r–θ one crosses two edges (rate, then speed) in the tightening; the interpolating images
    blend (their FW_SCHED rows move)."""
    switch = f"{PSI_ZDOT}-scheduled-switch"
    for cut in (None, M4_S):
        ends = {sets_of(python_runs[(switch, c, cut)])[-1] for c in COMMANDS_DEG_S}
        assert ends.isdisjoint({sets_of(python_runs[(switch, 1.0, cut)])[0]}) and len(ends) == 2
    assert len(set(sets_of(python_runs[(switch, -3.0, M4_S)]))) >= 3
    assert len(set(sets_of(python_runs[(f"{R_THETA}-scheduled-switch", -3.0, None)]))) >= 3
    for ctl in (PSI_ZDOT, R_THETA):
        for c in COMMANDS_DEG_S:
            rows = frames(python_runs[(f"{ctl}-scheduled-interpolate", c, None)], FW_SCHED)
            assert len({f.split("#")[1] for f in rows}) > 10


@pytest.mark.parametrize("name", IMAGE_NAMES)
def test_the_native_firmware_flies_the_sweep_bit_for_bit(name: str, everyone, python_runs,
                                                         tmp_path: Path) -> None:
    require_tool("gcc")
    cfgs, start = everyone
    for c in COMMANDS_DEG_S:
        log = fly(cfgs[name], scenario(cfgs[name], c, start), "native",
                  tmp_path / f"native-{name}{c:+.0f}")
        assert_same_run(python_runs[(name, c, None)], log, "scheduled" in name)


@pytest.mark.parametrize("name", M4_NAMES)
def test_the_m4_firmware_flies_the_sweep_bit_for_bit(name: str, everyone, python_runs,
                                                     tmp_path: Path) -> None:
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    cfgs, start = everyone
    for c in COMMANDS_DEG_S:
        log = fly(cfgs[name], scenario(cfgs[name], c, start, M4_S), "m4",
                  tmp_path / f"m4-{name}{c:+.0f}")
        assert_same_run(python_runs[(name, c, M4_S)], log, "scheduled" in name)
