"""The generated C of a scheduled image (issue 20) against the Python step, bit for bit:
outputs, states, integrators, the active set and the counters at every step, over wandering
scheduling inputs (inside and beyond the grid) with forced switches, in both modes; and C that
compiles under the strict flags with nothing but <stdint.h>."""

from __future__ import annotations

import random
import subprocess

import pytest
from cli_support import run_main
from provisioned import require_tool
from schedule_support import scheduled_images

from finhil.firmware_sim.image import load as load_image
from finhil.firmware_sim.schedule import ScheduledCompensator
from finhil.tools.firmware import codegen_schedule


@pytest.fixture(autouse=True)
def _gcc() -> None:
    require_tool("gcc")


@pytest.fixture(scope="module")
def paths(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return scheduled_images(tmp_path_factory)


@pytest.mark.parametrize("mode", ["switch", "interpolate"])
def test_back_to_back_with_forced_switches(paths, mode: str) -> None:
    img = load_image(paths[mode])
    py, c = ScheduledCompensator(img), codegen_schedule.CScheduledEngine(img)
    sch = img.schedule
    sp, rt = sch.speed.breaks, sch.rate.breaks
    rnd = random.Random(2020)
    s, r = sp[0], rt[0]
    big = max(img.emax) * 2
    for k in range(20_000):
        s = min(max(s + rnd.randint(-400, 400), sp[0] - 4000), sp[-1] + 4000)
        r = min(max(r + rnd.randint(-400, 400), rt[0] - 4000), rt[-1] + 4000)
        if k % 997 == 500:
            py.force(k % 9)
            c.force(k % 9)
        else:
            py.schedule(s, r)
            c.schedule(s, r)
        e = ((rnd.randint(-big, big), rnd.randint(-big, big)) if (k // 100) % 5 == 0 else
             (rnd.randint(-40000, 40000), rnd.randint(-40000, 40000)))
        assert py.step(*e) == c.step(*e), k
        assert py.z == c.z and py.cmd == c.cmd and py.active == c.active, k
        if k % 2000 == 1999:
            py.reset()
            c.reset()
    cnt = py.counters
    st = c.state
    assert (list(st.error_clamped), st.state_saturated, list(st.rate_limited),
            list(st.position_limited), list(st.windup_held)) == (
        cnt.error_clamped, cnt.state_saturated, cnt.rate_limited, cnt.position_limited,
        cnt.windup_held)
    assert py.switches == c.switches > 0
    assert sum(cnt.error_clamped) > 0 and sum(cnt.rate_limited) > 0


def test_codegen_command_writes_strict_c(paths, tmp_path) -> None:
    code, out, _err = run_main(["firmware", "codegen", str(paths["switch"]),
                                "--out", str(tmp_path)])
    assert code == 0 and codegen_schedule.SOURCE in out
    src = tmp_path / codegen_schedule.SOURCE
    assert "float" not in src.read_text() and "double" not in src.read_text()
    subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic",
                    "-ffreestanding", "-c", str(src), "-o", str(tmp_path / "o.o")], check=True)
    syms = subprocess.run(["nm", "-u", str(tmp_path / "o.o")], capture_output=True, text=True,
                          check=True).stdout.split()
    assert [s for s in syms if s not in ("U",)] == []
