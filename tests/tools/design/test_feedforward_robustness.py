"""The measured-rate path of the turn feedforward through eq. 3-2 (issue 31): the module's margin
against an independent python-control interconnection, and a failure injection."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.design import feedforward_robustness as fr
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design.point import DesignRequest, run_design


@pytest.fixture(scope="module")
def design():
    v = load_vehicle(None)
    return v, run_design(v, DesignRequest())


def _independent_margin(d, k: float, w: np.ndarray) -> tuple[float, np.ndarray]:
    """3-2 margin and closed-loop poles by python-control: servo + rigid body P(s) from the fin
    command, the path δs += k·y₀ closed by control.feedback, integrators in series, outputs
    scaled by Sy⁻¹; T = G K from the design's own K."""
    a = d.aug  # unscaled outputs
    P = control.ss(a.A[:10, :10], a.A[:10, 10:12], a.C[:, :10], np.zeros((2, 2)))
    F = np.array([[k, 0.0], [0.0, 0.0]])
    Pk = control.feedback(P, control.ss([], [], [], F), sign=1)
    integ = control.ss(np.zeros((2, 2)), np.eye(2), np.eye(2), np.zeros((2, 2)))
    Syinv = np.diag(1.0 / np.diag(d.Sy))
    G0 = control.series(integ, P, control.ss([], [], [], Syinv))
    Gk = control.series(integ, Pk, control.ss([], [], [], Syinv))
    resp = lambda S: np.moveaxis(S(1j * w), -1, 0)  # noqa: E731  (ω, out, in)
    G, Gt, T = resp(G0), resp(Gk), resp(control.series(d.K, G0))
    E = (Gt - G) @ np.linalg.inv(G)
    emax = np.linalg.svd(E, compute_uv=False)[:, 0]
    bound = np.linalg.svd(np.eye(2)[None] + np.linalg.inv(T), compute_uv=False)[:, -1]
    cl = control.feedback(control.series(d.K, Gk), np.eye(2))
    return float(np.min(bound / emax)), control.poles(cl)


def test_margin_with_path_agrees_with_python_control(design):
    v, d = design
    art = d.artifact()
    c = fr.from_artifact(art)
    tau = v.fins["stern"].time_constant_s
    for k in (1.6, -4.0):  # the table's slope at the design point (≈ 1.6 s), and another
        g = fr.with_rate_path(c.plant, k, c.Sy, tau)
        ours = fr.margin_32(c, lt.freqresp(g.A, g.B, g.C, c.w))
        ref, poles = _independent_margin(d, k, c.w)
        assert ours == pytest.approx(ref, rel=1e-6)
        mine = np.sort_complex(fr.closed_loop_poles(c, g))
        assert np.max(mine.real) == pytest.approx(np.max(poles.real), rel=1e-6, abs=1e-9)
    # without the path the plant is the design's own: E = 0, nothing to fail
    assert math.isinf(fr.margin_32(c, lt.freqresp(c.plant.A, c.plant.B, c.plant.C, c.w)))


def test_large_gain_is_unstable_and_fails_32(design):
    v, d = design
    art = d.artifact()
    c = fr.from_artifact(art)
    tau = v.fins["stern"].time_constant_s
    scales = np.logspace(0, 3, 61)
    s = fr.destabilizing_scale(c, c.plant, 1.0, tau, scales=scales)
    assert math.isfinite(s)
    big = fr.with_rate_path(c.plant, s, c.Sy, tau)
    assert np.max(fr.closed_loop_poles(c, big).real) >= 0
    # the scale before it, of either sign, is still stable: s is the first that is not
    before = scales[np.searchsorted(scales, abs(s)) - 1]
    for sign in (1.0, -1.0):
        g = fr.with_rate_path(c.plant, sign * before, c.Sy, tau)
        assert np.max(fr.closed_loop_poles(c, g).real) < 0
    assert fr.margin_32(c, lt.freqresp(big.A, big.B, big.C, c.w)) < 1.0
    # a tiny gain is within 3-2 (E_pre → 0 as k → 0) and keeps the loop stable
    small = fr.with_rate_path(c.plant, 1e-4, c.Sy, tau)
    assert fr.margin_32(c, lt.freqresp(small.A, small.B, small.C, c.w)) > 1.0
    assert np.max(fr.closed_loop_poles(c, small).real) < 0


def test_check_at_design_point_and_slope(design):
    """check(): the design point's k is the held trims' stern slope, positive in a port turn
    (more stern to hold depth as the turn tightens), and zero k leaves the margin unchanged."""
    v, d = design
    art = d.artifact()
    at, nodes = fr.check(art, v, [art["design_point"]["speed_mps"]], [-1.5, -1.0, -0.5])
    assert at.k > 0 and all(n.k > 0 for n in nodes)
    assert math.isinf(at.margin[0]) and at.stable == (True, True)
    at0, nodes0 = fr.check(art, v, [art["design_point"]["speed_mps"]], [-1.5, -1.0],
                            k_scale=0.0)
    assert at0.k == 0.0 and all(n.margin[0] == n.margin[1] for n in nodes0)
    with pytest.raises(ValueError, match="two bearing rates"):
        fr.check(art, v, [art["design_point"]["speed_mps"]], [-1.0])
