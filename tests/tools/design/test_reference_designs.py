"""The reference designs (the defaults) against section 2.5, checked independently of the
design code: T rebuilt from design.json with python-control and scipy, its singular values
and crossovers found afresh; the diagnosis of the slowest mode (docs/reference-designs.md)."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest
from scipy import linalg

from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design import point as ds
from finhil.tools.design.analysis import analyse

BAND = (0.07, 0.1)  # thesis 2.5: crossover 0.07-0.1 rad/s, every channel
W = np.logspace(-3, 0, 3001)


def t_from_artifact(art: dict) -> control.StateSpace:
    """T = G_p K from design.json alone: K = ss(A − BG − HC, H, G, 0) (3-15), G_p = (A, B, C)."""
    A, B, C = (np.array(art[k]) for k in ("A", "B", "C"))
    H, G = np.array(art["H"]), np.array(art["G"])
    K = control.ss(A - B @ G - H @ C, H, G, np.zeros((2, 2)))
    return control.series(K, control.ss(A, B, C, np.zeros((2, 2))))


def crossings(w: np.ndarray, s: np.ndarray) -> list[float]:
    """Every frequency where s falls through 1 (linear interpolation in log-log)."""
    k = np.nonzero((s[:-1] >= 1) & (s[1:] < 1))[0]
    return [float(np.exp(np.interp(0.0, np.log(s[[i + 1, i]]), np.log(w[[i + 1, i]]))))
            for i in k]


@pytest.fixture(scope="module")
def artifacts(designs: dict[str, ds.Design]) -> dict[str, dict]:
    """design.json of each default design, through JSON as the firmware builder reads it."""
    return {c: json.loads(json.dumps(d.artifact())) for c, d in designs.items()}


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_t_crosses_over_in_the_band(artifacts: dict[str, dict], controller: str) -> None:
    """2.5-crossover: σmax and σmin of T cross 1 once each, both within 0.07-0.1 rad/s."""
    T = t_from_artifact(artifacts[controller])
    resp = control.frequency_response(T, W)
    Tw = np.moveaxis(np.asarray(resp.frdata), -1, 0)  # (len(W), 2, 2)
    s = np.linalg.svd(Tw, compute_uv=False)
    for k in (0, 1):
        cross = crossings(W, s[:, k])
        assert len(cross) == 1
        assert BAND[0] <= cross[0] <= BAND[1]


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_closed_loop_from_artifact_is_stable_and_tracks(artifacts: dict[str, dict],
                                                         controller: str) -> None:
    """The closed loop of design.json is stable and its DC gain from r to y is I (the command
    integrators: 2.5-steady-state)."""
    T = t_from_artifact(artifacts[controller])
    cl = control.feedback(T, np.eye(2))
    assert np.linalg.eigvals(cl.A).real.max() < 0
    dc = cl.C @ linalg.solve(-cl.A, cl.B) + cl.D
    assert np.allclose(dc, np.eye(2), atol=1e-8)


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_reference_designs_are_robust_and_gentle(designs: dict[str, ds.Design],
                                                 controller: str) -> None:
    """3-2 holds on the whole grid at the off-nominal rudder, and the linear steps keep the
    fins inside their rate limits while each stepped output settles within 60 s."""
    a = analyse(designs[controller])
    assert math.isinf(a.robust_up_to_rad_s)
    for o in designs[controller].outputs:
        st = a.steps[o]
        assert st["within_rate_limits"]
        assert st["settling_time_s"][o] <= 60.0


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_thesis_choices_miss_the_band(thesis_vehicle, lin, controller: str) -> None:
    """The thesis's own choices (ω0 0.09, q 10, its rounded S_y) leave σmin(T) below 0.07 rad/s
    on this plant (the 'before' of docs/reference-designs.md)."""
    d = ds.run_design(thesis_vehicle, ds.DesignRequest(controller=controller,
                                                       **ds.THESIS_CHOICES), lin=lin)
    c = ds.loop_crossover(d.T.A, d.T.B, d.T.C, d.w)
    assert c["min"] < BAND[0] <= c["max"]


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_slowest_pole_is_the_filters_on_a_zero_no_choice_moves(
        thesis_vehicle, lin, structure_designs: dict[str, ds.Design], controller: str) -> None:
    """The diagnosis, on the thesis's structure (no pitch loop): the slowest closed-loop pole is
    a Kalman-filter pole, within 1 % of a transmission zero of G_FOL, and that zero and pole
    stay put (to 3 %) under every S_y, ω0 and q tried — the form of L (4-7, 4-8) fixes them."""
    def slow(d: ds.Design) -> tuple[float, float, float]:
        p = d.plant
        filt = np.linalg.eigvals(p.A - d.H @ p.C)
        reg = np.linalg.eigvals(p.A - p.B @ d.G)
        z = lt.transmission_zeros(p.A, d.L, p.C)
        f = filt[np.argmax(filt.real)]
        return f.real, reg.real.max(), z[np.argmin(np.abs(z - f))].real

    f0, r0, z0 = slow(structure_designs[controller])
    assert f0 > r0  # slower than every regulator pole
    assert abs(f0 - z0) < 0.01 * abs(z0)
    for kw in ({"scaling": "thesis"}, {"scaling": "1,1"}, {"scaling": "10,1"},
               {"crossover_rad_s": 0.2}, {"q": 1000.0}):
        d = ds.run_design(thesis_vehicle, ds.DesignRequest(controller=controller, pitch_gain=0.0,
                                                           **kw), lin=lin)
        f, _, z = slow(d)
        assert z == pytest.approx(z0, rel=0.03)
        assert f == pytest.approx(f0, rel=0.03) or f > f0  # never faster than the zero's pole


def test_thesis_flag_gives_the_thesis_design_and_options_override() -> None:
    """`finhil design --thesis` designs with the thesis's ω0, q and S_y, `--settling` with the
    settling-first choices of the controller; an explicit option still wins over either, and
    without them the reference choices are the defaults."""
    import argparse

    from finhil.tools.commands import design as cmd

    parser = argparse.ArgumentParser()
    cmd.register(parser.add_subparsers())

    def parse(*argv: str) -> dict:
        return cmd.choices(parser.parse_args(["design", "--out", "x", *argv]))

    ref = {**ds.REFERENCE_CHOICES, "pitch_gain": ds.PITCH_GAIN}
    assert parse() == ref == ds.choices_for("reference", "psi-zdot")
    assert parse("--thesis") == ds.THESIS_CHOICES
    assert parse("--thesis", "--q", "30") == {**ds.THESIS_CHOICES, "q": 30.0}
    assert parse("--scaling", "auto") == {**ref, "scaling": "auto"}
    assert parse("--pitch-gain", "0") == {**ref, "pitch_gain": 0.0}
    assert parse("--thesis", "--pitch-gain", "1.5") == {**ds.THESIS_CHOICES, "pitch_gain": 1.5}
    assert parse("--q", "auto")["q"] is None
    for c in lt.CONTROLLERS:
        assert parse("--settling", "--controller", c) == ds.SETTLING_CHOICES[c]
    assert parse("--settling", "--q", "3")["q"] == 3.0
    assert parse("--integrator-noise", "2,0.5") == {**ref, "integrator_noise": (2.0, 0.5)}


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_reference_scaling_is_the_named_rule(thesis_vehicle, lin, designs: dict[str, ds.Design],
                                            controller: str) -> None:
    """The default scaling 'reference' is exactly REFERENCE_SCALING's rule for the controller."""
    mode = ds.REFERENCE_SCALING[controller]
    d = ds.run_design(thesis_vehicle, ds.DesignRequest(controller=controller, scaling=mode),
                      lin=lin)
    assert np.array_equal(d.Sy, designs[controller].Sy)
    assert np.array_equal(d.H, designs[controller].H) and np.array_equal(d.G,
                                                                          designs[controller].G)
