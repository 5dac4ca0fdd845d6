"""`finhil schedule` end to end on a small grid (issue 20): the designs, regions.json, the
plot and both scheduled images written and loadable; --json quiet; bad grids refused in one
line with exit status 2."""

from __future__ import annotations

import json

from cli_support import run_main

from finhil.firmware_sim.image import load as load_image


def test_schedule_writes_designs_regions_plot_and_images(tmp_path) -> None:
    out = tmp_path / "s"
    code, stdout, stderr = run_main(["schedule", "--controller", "psi-zdot", "--speeds-kn",
                                     "25,30", "--rates-deg-s=-2,-1", "--out", str(out),
                                     "--json"])
    assert code == 0, stderr
    assert stderr == ""
    res = json.loads(stdout)
    assert res["nodes"] == 4 and (out / "regions.png").stat().st_size > 1000
    regions = json.loads((out / "regions.json").read_text())
    assert len(regions["nodes"]) == 4 and len(list((out / "designs").iterdir())) == 4
    for n in regions["nodes"]:
        assert n["index"] in n["robust"]  # a nominal point is in its own 3-2 region
        assert set(n["region"]) <= set(n["robust"]) & set(n["performs"])
    for mode in ("switch", "interpolate"):
        img = load_image(res["images"][mode]["path"])
        assert img.schedule.mode == mode
        assert len(img.schedule.sets) == res["images"][mode]["sets"]
    # the switch image holds the chosen points only
    assert res["images"]["switch"]["sets"] == len(regions["chosen"]["points"])


def test_bad_grids_are_refused_in_one_line(tmp_path) -> None:
    for args in (["--speeds-kn", "30,20"], ["--rates-deg-s", "a,b"], ["--speeds-kn", "99"]):
        code, _out, err = run_main(["schedule", *args, "--out", str(tmp_path / "x")])
        assert code == 2 and len(err.strip().splitlines()) == 1, err
