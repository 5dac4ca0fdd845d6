"""The scheduled image and step (issue 20): every gain set sealed by the CRC and checked on
load, the bumpless transfer at a forced switch (fin command continuous, its rate within the
servo limits), switching and blending from the scheduling sensors inside the application."""

from __future__ import annotations

import json
import random

import pytest
from image_support import edited, resealed
from schedule_support import DEFAULT, scheduled_images

from finhil.firmware_sim.app import FirmwareApp
from finhil.firmware_sim.compensator import Compensator
from finhil.firmware_sim.image import ImageError, from_dict
from finhil.firmware_sim.image import load as load_image
from finhil.firmware_sim.schedule import ScheduledCompensator, blended_set


@pytest.fixture(scope="module")
def paths(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return scheduled_images(tmp_path_factory)


@pytest.fixture(scope="module")
def raw(paths) -> dict:
    return json.loads(paths["switch"].read_text())


def test_scheduled_image_loads_with_every_set(paths) -> None:
    for mode, p in paths.items():
        img = load_image(p)
        assert img.schedule.mode == mode
        assert len(img.schedule.sets) == 9
        assert img.schedule.default_set == DEFAULT
        assert img.schedule.sets[DEFAULT] == (img.A, img.B, img.C, img.D)
        assert len({s[0] for s in img.schedule.sets}) == 9  # nine different designs


def test_an_edit_of_any_set_breaks_the_crc(raw: dict) -> None:
    """The last set's coefficient, the rate axis's breakpoint: covered by the seal."""
    def last_set(r):
        r["schedule"]["sets"][-1]["A"][0][0] += 1

    def breaks(r):
        r["schedule"]["rate"]["breaks"][0] -= 1

    for edit in (last_set, breaks):
        with pytest.raises(ImageError, match="CRC mismatch"):
            from_dict(edited(raw, edit))


@pytest.mark.parametrize("edit, match", [
    (lambda r: r["schedule"]["rate"]["recip"].__setitem__(0, 7), "recip does not match"),
    (lambda r: r["schedule"]["speed"].__setitem__("breaks", [3, 2, 1]), "strictly ascending"),
    (lambda r: r["schedule"].__setitem__("mode", "fuzzy"), "schedule.mode"),
    (lambda r: r["schedule"]["sets"].pop(), "9 gain sets"),
    (lambda r: r["schedule"].__setitem__("default_set", 0), "not the image's compensator"),
    (lambda r: r["schedule"]["speed"].__setitem__("signal", "Nope"), "not a signal"),
    (lambda r: r["schedule"]["sets"][3].__setitem__(
        "C", [[2**31 - 1] * 12, [2**31 - 1] * 12]), "accumulator bound"),
])
def test_bad_schedules_are_refused_even_when_resealed(raw: dict, edit, match: str) -> None:
    with pytest.raises(ImageError, match=match):
        from_dict(resealed(raw, edit))


def _drive(comp, rnd: random.Random, n: int) -> list[tuple[int, int]]:
    return [comp.step(rnd.randint(-30000, 30000), rnd.randint(-30000, 30000)) for _ in range(n)]


def test_bumpless_transfer_at_forced_switches(paths) -> None:
    """At every forced switch between any two sets, mid-manoeuvre: the integrators (the fin
    commands) are untouched by the switch, the fin command of the next period differs from the
    last by at most the servo's rate limit over one period, and so does every step's."""
    img = load_image(paths["switch"])
    slew_out = [s >> (img.qcmd - img.qout) for s in img.slew]
    rnd = random.Random(20)
    for a in range(9):
        for b in range(9):
            if a == b:
                continue
            comp = ScheduledCompensator(img)
            comp.force(a)
            outs = _drive(comp, rnd, 150)
            before_cmd, before_z = list(comp.cmd), list(comp.z)
            comp.force(b)
            assert comp.cmd == before_cmd and comp.z == before_z and comp.active == b
            outs += _drive(comp, rnd, 50)
            for k in range(1, len(outs)):
                for i in range(2):
                    assert abs(outs[k][i] - outs[k - 1][i]) <= slew_out[i] + 1, (a, b, k)
            assert comp.switches == 1 + (a != DEFAULT)


def test_the_switch_count_wraps_at_the_dbcs_modulus(paths) -> None:
    """FW_SCHED.Switches reports the count modulo 2 ** its DBC length (a wrapping counter)."""
    from finhil.bus.wire import WIRE

    comp = ScheduledCompensator(load_image(paths["switch"]))
    mod = WIRE.modulus("FW_SCHED", "Switches")
    for n in (0, 1, mod - 1, mod, mod + 3, 5 * mod + 7):
        comp.switches = n
        assert comp.report()["Switches"] == n % mod
    assert comp.report()["Switches"] < mod


def test_default_set_steps_as_the_single_design_step(paths) -> None:
    """The scheduled step without a switch is the single-design step of its default set."""
    img = load_image(paths["interpolate"])
    a, b = ScheduledCompensator(img), Compensator(img)
    rnd = random.Random(3)
    for _ in range(500):
        e = (rnd.randint(-50000, 50000), rnd.randint(-50000, 50000))
        assert a.step(*e) == b.step(*e)
    assert a.z == b.z


def test_blend_at_a_node_is_that_nodes_set(paths) -> None:
    img = load_image(paths["interpolate"])
    sch = img.schedule
    for i_s in range(3):
        for i_r in range(2):
            assert blended_set(sch, i_s, i_r, 0, 0) == sch.sets[i_s * 3 + i_r]
    assert blended_set(sch, 1, 1, 4096, 4096) == sch.sets[2 * 3 + 2]


class _F:
    def __init__(self, name: str, raw: dict) -> None:
        self.name, self.raw = name, raw


def test_app_schedules_on_the_speed_log_and_the_gyro(paths) -> None:
    """Inside the application: the measured speed and bearing rate (raw counts of SENS_SPEED.U
    and SENS_DEPTH.PsiDot) choose the set; a switch with hysteresis happens once."""
    img = load_image(paths["switch"])
    app = FirmwareApp(img)
    sch = img.schedule
    sp, rt = sch.speed.breaks, sch.rate.breaks
    tick = 0

    def period(u: int, psidot: int) -> None:
        nonlocal tick
        app.on_frame(_F("SENS_SPEED", {"U": u, "V": 0, "W": 0}), tick)
        app.on_frame(_F("SENS_DEPTH", {"Depth": 600000, "DepthRate": 0, "PsiDot": psidot}),
                     tick)
        app.on_frame(_F("SENS_RATES", {"P": 0, "Q": 0, "R": psidot}), tick)
        app.on_frame(_F("SENS_ATTITUDE", {"Phi": 0, "Theta": 0, "Psi": 0}), tick)
        app.on_sync(tick)
        tick += 1

    period(sp[2], rt[1])
    assert app.arm(tick)
    period(sp[2], rt[1])
    assert app.comp.active == 2 * 3 + 1
    for k in range(40):  # slowing down through the 25–30 kn edge, wobbling inside the band
        u = (sp[1] + sp[2]) // 2 + (sch.speed.hysteresis - 1) * (1 if k % 2 else -1)
        period(u, rt[1])
    assert app.comp.active == 2 * 3 + 1 and app.comp.switches == 0
    period(sp[1], rt[0])  # a jump of the gyro: refused as implausible once, taken the second time
    period(sp[1], rt[0])
    # the speed switched in the first period, the bearing rate (taken a period later) next
    assert app.comp.active == 1 * 3 + 0 and app.comp.switches == 2
