"""Scheduled r–θ (issue 31, item 3): `finhil schedule --controller r-theta` on a part of the
envelope its designs cover. The chosen points' regions cover every node, each region is robust
by eq. 3-2 (recomputed here from the designs, independently of the schedule's matrix), the
images schedule on the yaw rate r the r–θ firmware reads, and the Python firmware flies them."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from rtheta_schedule_support import RATES_DEG_S, SPEEDS_KN, rtheta_schedule

from finhil.bus.codec import signal_layout
from finhil.firmware_sim.image import load as load_image
from finhil.plant.vehicle import KNOT
from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design.envelope import Grid, design_grid
from finhil.tools.design.regions import plant_response, robust_from_responses
from finhil.tools.session.compare import sweep_row, sweep_scenario
from finhil.tools.session.config import load_config


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory):
    folder, summary = rtheta_schedule(tmp_path_factory)
    regions = json.loads((folder / "regions.json").read_text())
    return folder, summary, regions


@pytest.fixture(scope="module")
def nodes():
    return design_grid(load_vehicle(None), Grid(SPEEDS_KN, RATES_DEG_S), "r-theta")


def test_the_regions_cover_the_envelope(made) -> None:
    _folder, summary, regions = made
    assert regions["controller"] == "r-theta" and summary["controller"] == "r-theta"
    assert regions["chosen"]["uncovered"] == [] and summary["uncovered"] == []
    assert sorted(regions["chosen"]["covered"]) == list(range(len(SPEEDS_KN) * len(RATES_DEG_S)))
    # every node is in the region of the chosen point whose switching box holds it
    nr = len(RATES_DEG_S)
    rows, cols = regions["chosen"]["speed_rows"], regions["chosen"]["rate_columns"]
    for g in range(len(regions["nodes"])):
        a, b = divmod(g, nr)
        k = min(rows, key=lambda c: (abs(c - a), c)) * nr + min(cols, key=lambda c: (abs(c - b),
                                                                                     c))
        assert g in regions["nodes"][k]["region"], (g, k)


def test_each_region_is_robust_by_eq_3_2(made, nodes) -> None:
    """The region of every chosen point holds only nodes where σmax[E_pre] ≤ σmin[I + T⁻¹]
    on the whole frequency grid, with E_pre from that node's own linearization; and the
    schedule's robust lists are exactly where that test holds."""
    _folder, _summary, regions = made
    Sy = nodes[0].design.Sy
    w = nodes[0].design.w
    G = [plant_response(n, w, Sy) for n in nodes]
    for k in regions["chosen"]["points"]:
        d = nodes[k].design
        Tw = lt.freqresp(d.T.A, d.T.B, d.T.C, w)
        holds = {g for g in range(len(nodes)) if robust_from_responses(G[k], G[g], Tw)}
        assert set(regions["nodes"][k]["robust"]) == holds
        assert set(regions["nodes"][k]["region"]) <= holds
        assert k in holds


def test_the_images_schedule_on_the_yaw_rate(made, nodes) -> None:
    """An r–θ image's rate axis is SENS_RATES.R at the columns' trim yaw rates (r = ψ̇ cos φ
    cos θ: smaller than the bearing rate in a banked turn), not at the bearing rates."""
    _folder, summary, _regions = made
    img = load_image(summary["images"]["interpolate"]["path"])
    axis = img.schedule.rate
    assert (axis.message, axis.signal) == ("SENS_RATES", "R")
    scale = signal_layout("SENS_RATES", "R").scale
    nr = len(RATES_DEG_S)
    for b, count in enumerate(axis.breaks):
        r = np.mean([n.lin.trim.state[5] for n in nodes[b::nr]])
        assert abs(count - r / scale) <= 0.5
        assert abs(count * scale) < abs(math.radians(RATES_DEG_S[b]))  # |r| < |ψ̇|
    assert [p["rate_deg_s"] for p in img.schedule.points[:nr]] == list(RATES_DEG_S)


@pytest.mark.parametrize("mode", ["switch", "interpolate"])
def test_the_python_firmware_flies_a_scheduled_r_theta_image(made, mode, tmp_path) -> None:
    """From 25 kn toward −2 °/s: no failsafe, the commanded fin rates within the servo rate
    (a switch moves no integrator), and the switched firmware ends in the −2 °/s column."""
    _folder, summary, _regions = made
    cfg = load_config(summary["images"][mode]["path"], controller="r-theta")
    cfg = dataclasses.replace(cfg, start_speed_mps=25 * KNOT, start_rudder_rad=math.radians(2))
    start = math.degrees(cfg.start_trim().state[5])
    row = sweep_row(cfg, sweep_scenario(-2.0, "r-theta", start), tmp_path, -2.0)
    assert row["failsafe_events"] == 0
    for f in ("stern", "rudder"):
        lim = math.degrees(cfg.vehicle.fins[f].rate_limit_rad_s)
        assert row["max_commanded_rate_deg_s"][f] <= lim + 0.01, row
    assert row["depth_excursion_peak_m"] >= abs(row["depth_excursion_end_m"])
    if mode == "switch":
        assert row["final_set"]["rate_deg_s"] == -2.0
