"""Criteria and the report's statistics on analytic cases: the metrics read from a summary,
each criterion's verdict at its limit, the Wilson interval's published values, Spearman's ρ of
monotone and anti-monotone data, and the severity ordering."""

from __future__ import annotations

import math

import numpy as np
import pytest

from finhil.tools.campaign import criteria as crit
from finhil.tools.campaign.report import severity, spearman, wilson
from finhil.tools.campaign.spec import from_dict
from finhil.tools.session.scenario import Scenario


def summary(settling=(30.0, 40.0), steady=0.0005, depth=3.0, rate_limited=0.0,
            sat=0, failsafes=0) -> dict:
    fin = {"max_angle_deg": 2.0, "max_rate_deg_s": 0.5, "time_rate_limited_s": rate_limited,
           "time_position_limited_s": 0.0}
    return {"outputs": {
        "psidot": {"settling": [{"settling_time_s": s} for s in settling],
                   "integral_error": 0.1},
        "zdot": {"settling": [], "integral_error": -1.0}},
        "depth_excursion_m": {"max_abs": depth, "final": depth},
        "fins": {"stern": fin, "sail": fin, "rudder": fin},
        "firmware": {"saturation": {"error_clamped": [sat, 0], "state_saturated": 0,
                                    "rate_limited": [0, 0], "position_limited": [0, 0],
                                    "windup_held": [0, 0]},
                     "failsafe_events": [{}] * failsafes}}, {"psidot": steady, "zdot": 0.01}


def metrics_of(**kw) -> dict:
    return crit.metrics(*summary(**kw))


def test_steady_errors_start_60_s_after_the_last_change_of_either_command() -> None:
    """A step of ψ̇ at 10-12 s and of ż at 40-41 s: the window opens at 101 s for both outputs,
    so ż's transient after ψ̇'s step (here 1.0 before 101 s) is not a steady error."""
    scen = Scenario("s", "<test>", "psi-zdot", ("psidot", "zdot"), np.array([0, 10, 12, 40, 41,
                                                                             200.0]),
                    np.array([[0, 0], [0, 0], [1, 0], [1, 0], [1, 0.5], [1, 0.5]]))
    t = np.arange(0, 200, 0.1)
    cmd0 = np.interp(t, scen.t, scen.values[:, 0])
    cmd1 = np.interp(t, scen.t, scen.values[:, 1])
    late = t >= 101.0
    y0 = cmd0 + np.where(late, 0.02 * np.cos(t), 0.7)
    y1 = cmd1 - np.where(late, 0.003, 1.0)
    e = crit.steady_errors(t, {"psidot": y0, "zdot": y1}, scen)
    assert e["psidot"] == pytest.approx(np.abs(0.02 * np.cos(t[late])).max())
    assert e["zdot"] == pytest.approx(0.003)
    short = t < 100.0
    assert math.isnan(crit.steady_errors(t[short], {"psidot": y0[short], "zdot": y1[short]},
                                         scen)["zdot"])


def test_metrics_of_a_summary() -> None:
    m = metrics_of()
    assert m["settling_time_s"] == 40.0 and m["settling_time_s.psidot"] == 40.0
    assert m["settling_time_s.zdot"] == 0.0  # no step: nothing to settle
    assert m["steady_error.psidot"] == 0.0005 and m["depth_excursion_m"] == 3.0
    assert m["rate_limited_s"] == 0.0 and m["firmware_saturation"] == 0.0
    assert metrics_of(settling=(30.0, None))["settling_time_s"] == math.inf


@pytest.mark.parametrize(("kw", "failed"), [
    ({}, []),
    ({"settling": (60.0,)}, []),  # at the limit: holds
    ({"settling": (60.1,)}, ["settling_time_s"]),
    ({"settling": (None,)}, ["settling_time_s"]),  # never settled
    ({"steady": math.radians(0.06)}, ["steady_error_psidot_deg_s"]),
    ({"depth": 10.5}, ["depth_excursion_m"]),
    ({"rate_limited": 0.1}, ["rate_limited_s"]),
    ({"sat": 1}, ["firmware_saturation"]),
    ({"failsafes": 1}, ["failsafe_events"]),
])
def test_each_criterion_at_its_limit(kw: dict, failed: list[str]) -> None:
    c = crit.criteria_from({})
    assert crit.failed(crit.judge(metrics_of(**kw), c)) == failed


def test_a_diverged_case_fails_everything() -> None:
    m = {"diverged": 1.0}
    assert crit.failed(crit.judge(m, crit.criteria_from({}))) == list(crit.CRITERIA)


def test_wilson_interval_published_values() -> None:
    # Wilson (1927) / Newcombe (1998) method 3: 0 of 10 → [0, 0.2775]; 81 of 263 →
    # [0.2553, 0.3662]; 50 of 100 → [0.4038, 0.5962]
    assert wilson(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson(81, 263) == pytest.approx((0.2553, 0.3662), abs=1e-4)
    assert wilson(50, 100) == pytest.approx((0.4038, 0.5962), abs=1e-4)
    lo, hi = wilson(10, 10)
    assert hi == 1.0 and lo == pytest.approx(1 - 0.2775, abs=1e-4)


def test_spearman_of_monotone_data() -> None:
    x = np.linspace(0, 1, 20)
    assert spearman(x, x**3)[0] == pytest.approx(1.0)
    assert spearman(x, -np.exp(x))[0] == pytest.approx(-1.0)
    assert math.isnan(spearman(x, np.ones(20))[0])  # nothing to rank


def test_severity_orders_by_the_worst_ratio() -> None:
    spec = from_dict({"arm": [{"name": "a", "controller": "psi-zdot", "scenario": "x"}]})
    base = metrics_of()
    ok = {**base, "arm": "a"}
    assert severity(ok, spec) == pytest.approx(40.0 / 60.0)
    assert severity({**ok, "depth_excursion_m": 15.0}, spec) == pytest.approx(1.5)
    assert severity({**ok, "rate_limited_s": 0.5}, spec) == pytest.approx(1.5)
    assert severity({**ok, "diverged": 1.0}, spec) == math.inf
