"""`finhil compare` with every controller (issue 31): the single designs and both controllers'
scheduled images (switch and interpolate) fly the same sweep; compare.json carries the peak and
end depth excursion of every one, per run and as its worst over the goal's range; sweep runs
over worker processes give what they give in one; the regions picture is written."""

from __future__ import annotations

import json
import shutil

import pytest
from rtheta_schedule_support import rtheta_schedule
from schedule_support import scheduled_images

import finhil.tools.session.compare as compare
from finhil.tools.design.scheduling import IMAGES

CONTROLLERS = ["psi-zdot", "r-theta", "psi-zdot-scheduled-switch",
               "psi-zdot-scheduled-interpolate", "r-theta-scheduled-switch",
               "r-theta-scheduled-interpolate"]


@pytest.fixture(scope="module")
def result(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, object]:
    base = tmp_path_factory.mktemp("compare-all")
    pz = base / "schedule-pz"  # the shared small ψ̇–ż images as a `finhil schedule` folder
    pz.mkdir()
    for mode, path in scheduled_images(tmp_path_factory).items():
        shutil.copy(path, pz / IMAGES[mode])
    rt, _summary = rtheta_schedule(tmp_path_factory)
    mp = pytest.MonkeyPatch()
    mp.setattr(compare, "MATCHING", {"psi-zdot": (), "r-theta": ()})  # the sweeps only
    try:
        out = base / "cmp"
        out.mkdir()
        res = compare.run_all(out, None, (-1.0,), [str(pz), str(rt)], (25.0,), workers=2)
    finally:
        mp.undo()
    return res, out


def test_every_controller_has_peak_and_end(result) -> None:
    res, _out = result
    assert list(res["sweep"]) == CONTROLLERS
    text = json.dumps(res, allow_nan=False)  # compare.json: no NaN on any row
    back = json.loads(text)
    for c in CONTROLLERS:
        rows = back["sweep"][c] + back["speed_sweep"][c]
        assert len(rows) == 2
        for r in rows:
            assert r["depth_excursion_peak_m"] >= abs(r["depth_excursion_end_m"]) >= 0.0
            assert r["end_speed_kn"] > 0.0
        for part in ("sweep", "speed_sweep"):
            d = back["depth"][c][part]
            mine = back[part][c]
            assert d["peak_max_m"] == max(r["depth_excursion_peak_m"] for r in mine)
            assert d["end_max_abs_m"] == max(abs(r["depth_excursion_end_m"]) for r in mine)
        assert back["goal"][c]["runs"] == 2
    # the scheduled r–θ firmware scheduled on its own gain sets
    assert "switches" in back["sweep"]["r-theta-scheduled-switch"][0]
    assert "switches" not in back["sweep"]["r-theta-scheduled-interpolate"][0]


def test_the_report_lists_every_controller(result) -> None:
    res, _out = result
    lines = compare.depth_tables(res)
    assert lines[0] == "| ψ̇c (°/s) | " + " | ".join(CONTROLLERS) + " |"
    for c in CONTROLLERS:
        d = res["depth"][c]["sweep"]
        row = next(x for x in lines if x.startswith(f"| {c} |"))
        assert f"{d['peak_max_m']:.2f} / {d['end_max_abs_m']:.2f}" in row


def test_workers_give_what_one_process_gives(result, tmp_path) -> None:
    """A sweep run flown in a worker process is the same run as in this one."""
    res, _out = result
    from finhil.tools.session.config import load_config
    from finhil.tools.session.run import prepare

    cfg = load_config(prepare(tmp_path / "pz", "psi-zdot", None, None, None), None,
                      controller="psi-zdot")
    start = compare.math.degrees(cfg.image.design_point.trim_outputs["psidot"])
    row = compare.sweep_row(cfg, compare.sweep_scenario(-1.0, "psi-zdot", start),
                            tmp_path / "run", -1.0)
    assert row["depth_excursion_peak_m"] == res["sweep"]["psi-zdot"][0][
        "depth_excursion_peak_m"]
    assert row["depth_excursion_end_m"] == res["sweep"]["psi-zdot"][0]["depth_excursion_end_m"]


def test_the_regions_picture_is_written(result) -> None:
    """From the r–θ schedule's regions.json (the ψ̇–ż images here come without one)."""
    res, out = result
    only = {**res, "schedules": {"r-theta": res["schedules"]["r-theta"]}}
    assert compare.regions_picture(only, out) == ["regions.png"]
    assert (out / "regions.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_two_schedules_of_one_controller_are_refused(tmp_path_factory) -> None:
    rt, _summary = rtheta_schedule(tmp_path_factory)
    with pytest.raises(compare.UsageError, match="both hold r-theta"):
        compare.schedule_folders([str(rt), str(rt)])
    with pytest.raises(compare.UsageError, match=r"no fw-scheduled-switch\.json"):
        compare.schedule_folders([str(tmp_path_factory.mktemp("empty"))])


def test_compare_refuses_a_schedule_folder_without_images(tmp_path) -> None:
    from cli_support import run_main

    code, _out, err = run_main(["compare", "--schedule", str(tmp_path), "--out",
                                str(tmp_path / "cmp")])
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "no fw-scheduled-switch.json" in err and not (tmp_path / "cmp").exists()
