"""The vertical channel alone (`tools/design/vertical_limit.py`, docs/reference-designs.md): the
channel is the design plant's stern → second-output entry, the compensator is the transfer it
names with the loop crossing over where asked, the responses are python-control's, and the
best a grid gives improves as the crossover rises."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design import point as ds
from finhil.tools.design import vertical_limit as vl

W = np.logspace(-3, 0, 50)


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_the_channel_is_the_plants_stern_to_vertical_entry(structure_designs: dict[str, ds.Design],
                                                           controller: str) -> None:
    """Leaving out the rudder's integrator changes nothing the stern reaches."""
    d = structure_designs[controller]
    ch = vl.channel(d)
    full = lt.freqresp(d.plant.A, d.plant.B, d.plant.C, W)[:, 1, 0]
    assert np.allclose(lt.freqresp(ch.A, ch.B, ch.C, W)[:, 0, 0], full, rtol=1e-9)
    # the offset enters where the stern command does: E = B's path through the integrator
    stern = lt.freqresp(d.plant.A, d.plant.B, d.plant.C, W)[:, 1, 0] * (1j * W)
    assert np.allclose(lt.freqresp(ch.A, ch.E, ch.C, W)[:, 0, 0], stern, rtol=1e-6)


@pytest.mark.parametrize("zeros,poles,wc", [((0.01, 0.05), (0.3, 1.0), 0.1),
                                            ((0.004, 0.2), (0.08, 3.0), 0.07)])
def test_the_compensator_is_the_named_transfer_crossing_where_asked(
        structure_designs: dict[str, ds.Design], zeros, poles, wc: float) -> None:
    ch = vl.channel(structure_designs["psi-zdot"])
    K = vl.compensator(ch, zeros, poles, wc)
    Kw = lt.freqresp(*K[:3], W, K[3])[:, 0, 0]
    s = 1j * W
    shape = (s + zeros[0]) * (s + zeros[1]) / ((s + poles[0]) * (s + poles[1]))
    k = Kw / shape
    assert np.allclose(k, k[0].real, rtol=1e-9)  # a real gain times the named shape
    Pc = lt.freqresp(ch.A, ch.B, ch.C, np.array([wc]))[0, 0, 0]
    Kc = lt.freqresp(*K[:3], np.array([wc]), K[3])[0, 0, 0]
    assert abs(Pc * Kc) == pytest.approx(1.0, rel=1e-9)


def test_the_responses_are_python_controls(structure_designs: dict[str, ds.Design]) -> None:
    """The step's and the offset's settling agree with python-control's closed loop (to the
    1 s sample), and the slowest pole is the feedback loop's."""
    ch = vl.channel(structure_designs["psi-zdot"])
    K = vl.compensator(ch, (0.0482, 0.0982), (0.49, 0.896), 0.1)
    r = vl.responses(ch, K)
    assert r is not None and r["crossover_rad_s"] == pytest.approx(0.1, rel=0.02)
    P = control.ss(ch.A, np.hstack([ch.B, ch.E]), ch.C, np.zeros((1, 2)))
    Kss = control.ss(*K)
    # u = K (r − y); y = P [u; d]
    loop = control.feedback(control.series(Kss, P[:, 0]), 1)
    Ak, Bk, Ck, Dk = K  # u = −K y acting on the stern's input, d on the offset's
    K2 = control.ss(Ak, Bk, np.vstack([Ck, 0 * Ck]), np.vstack([Dk, 0 * Dk]))
    offset = control.feedback(P, K2, sign=-1)[:, 1]
    t = np.arange(0.0, vl.WINDOW_S + vl.DT_S, vl.DT_S)
    ys = control.forced_response(loop, t, np.ones_like(t)).outputs
    yd = control.forced_response(offset, t, np.ones_like(t)).outputs

    def settle(e: np.ndarray, band: float) -> float:
        late = np.nonzero(np.abs(e) > band)[0]
        return float(t[late[-1] + 1])

    assert r["step_s"] == pytest.approx(settle(ys - 1, vl.BAND), abs=vl.DT_S)
    assert r["offset_s"] == pytest.approx(settle(yd, vl.BAND * np.abs(yd).max()), abs=vl.DT_S)
    assert r["slowest_pole_rad_s"] == pytest.approx(float(control.poles(loop).real.max()),
                                                    rel=1e-6)


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_the_best_of_a_grid_settles_faster_as_the_crossover_rises(
        structure_designs: dict[str, ds.Design], controller: str) -> None:
    """On a coarse grid (every other zero and pole of the doc's): the best offset settling falls
    from 0.07 to 0.1 to 0.2 rad/s, and at 0.07 no loop settles both responses within 60 s."""
    zeros, poles = vl.ZEROS_RAD_S[::2], vl.POLES_RAD_S[::2]
    best = [vl.best(structure_designs[controller], wc, zeros, poles) for wc in (0.07, 0.1, 0.2)]
    offsets = [b["offset"]["offset_s"] for b in best]
    assert offsets[0] > offsets[1] > offsets[2]
    both = best[0]["both"]
    assert max(both["step_s"], both["offset_s"]) > 60.0
    assert all(math.isfinite(v) for v in offsets)
