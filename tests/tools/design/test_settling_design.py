"""The settling-first designs (`finhil design --settling`, issue 27): fictitious noise on the
fin-command integrators in the Kalman filter (`lqg_ltr.filter_input`). What it adds to the
filter, that the filter still solves its own Riccati equation, the mechanism (the slow filter
pole leaves the heave–pitch mode and a stern offset is rejected within a minute), the nonlinear
bench's verdict, and the refusals of bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from cli_support import run_main
from hypothesis import given, settings
from hypothesis import strategies as st

from finhil.defaults import PSI_ZDOT, R_THETA
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design import point as ds
from finhil.tools.design import references as refs
from finhil.tools.design.analysis import analyse
from finhil.tools.design.verify import run_check


@pytest.fixture(scope="module")
def settling(thesis_vehicle) -> dict[str, ds.Design]:
    """Both controllers with SETTLING_CHOICES."""
    return {c: ds.run_design(thesis_vehicle, ds.DesignRequest(controller=c,
                                                             **ds.SETTLING_CHOICES[c]))
            for c in lt.CONTROLLERS}


@settings(max_examples=60, deadline=None)
@given(st.floats(0, 50), st.floats(0, 50),
       st.lists(st.floats(-10, 10), min_size=24, max_size=24))
def test_filter_input_adds_one_column_per_noisy_fin(s_stern: float, s_rudder: float,
                                                    flat: list[float]) -> None:
    """Γ = [L, …]: L unchanged in front, then per nonzero σ one column that is σ times L's
    largest column norm on that fin's command integrator and zero elsewhere."""
    L = np.array(flat).reshape(12, 2)
    G = lt.filter_input(L, (s_stern, s_rudder))
    assert np.array_equal(G[:, :2], L)
    scale = np.linalg.norm(L, axis=0).max()
    extra = [(st_, s) for st_, s in zip(lt.INTEGRATOR_STATES, (s_stern, s_rudder), strict=True)
             if s]
    assert G.shape == (12, 2 + len(extra))
    for k, (state, sigma) in enumerate(extra):
        col = G[:, 2 + k]
        assert col[state] == pytest.approx(sigma * scale)
        assert np.count_nonzero(np.delete(col, state)) == 0


def test_no_noise_is_the_procedure_unchanged(thesis_vehicle, designs) -> None:
    """integrator_noise (0, 0) is the reference design, bit for bit, and its design.json has no
    noise keys (the firmware image of a default design is what it was)."""
    d = ds.run_design(thesis_vehicle, ds.DesignRequest(controller=PSI_ZDOT,
                                                        integrator_noise=(0.0, 0.0)))
    assert d.Gamma is None
    assert np.array_equal(d.H, designs[PSI_ZDOT].H)
    assert "integrator_noise" not in d.artifact() and "filter_noise" not in d.artifact()


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_filter_solves_its_riccati_with_the_noise(settling, controller: str) -> None:
    """The Kalman filter equality (3-25) holds with Ξ = ΓΓᵀ (it fails with L alone: the filter
    is the noisy one), and Σ solves the FARE with Γ to rounding."""
    d = settling[controller]
    assert analyse(d).kfe_max_error < 1e-6
    p, S, Gm = d.plant, d.Sigma, d.filter_noise
    res = p.A @ S + S @ p.A.T + Gm @ Gm.T - S @ p.C.T @ p.C @ S / d.mu
    assert np.abs(res).max() < 1e-8 * np.abs(Gm @ Gm.T).max()
    res_L = p.A @ S + S @ p.A.T + d.L @ d.L.T - S @ p.C.T @ p.C @ S / d.mu
    assert np.abs(res_L).max() > 1e-3 * np.abs(Gm @ Gm.T).max()


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_noise_frees_the_slow_filter_pole_and_rejects_a_fin_offset(settling, structure_designs,
                                                                    controller: str) -> None:
    """The mechanism: the reference filter's slowest pole sits by the heave–pitch mode
    (−0.0133 rad/s) and a stern offset takes minutes to die out; with the noise the slowest
    filter pole is the plant's transmission zero near −0.037 rad/s (a zero of C(sI − A)⁻¹B)
    and the offset settles within 60 s on both outputs, with 3-2 still holding everywhere."""
    ref, s = structure_designs[controller], settling[controller]
    slow = lambda d: np.linalg.eigvals(d.plant.A - d.H @ d.plant.C).real.max()  # noqa: E731
    assert slow(ref) > -0.02
    zeros = lt.transmission_zeros(s.plant.A, s.plant.B, s.plant.C)
    assert min(abs(z - slow(s)) for z in zeros) < 0.002
    assert max(refs.fin_offset_settling(ref).values()) > 200.0
    assert max(refs.fin_offset_settling(s).values()) <= 60.0
    assert math.isinf(analyse(s).robust_up_to_rad_s)


@pytest.mark.parametrize(("controller", "scenario"), [(PSI_ZDOT, "step-small"),
                                                      (R_THETA, "step-small-r-theta")])
def test_every_step_settles_on_the_nonlinear_bench(settling, tmp_path, controller: str,
                                                   scenario: str) -> None:
    """2.5-settling on the bench: every commanded step, both outputs, within 60 s, with the
    fins inside their rate limits (`verify.run_check` on the design.json `--settling` writes)."""
    path = tmp_path / "design.json"
    path.write_text(json.dumps(settling[controller].artifact(), allow_nan=False))
    r = run_check(path, scenario, controller, tmp_path / "run")
    assert len(r["settling"]) == 2 * (4 if controller == R_THETA else 2)
    assert all(row["settling_time_s"] <= 60.0 for row in r["settling"]), r["settling"]
    assert r["passed"]


def test_cli_settling_writes_the_noise_and_refuses_bad_input(tmp_path) -> None:
    """`--settling` writes a design.json with its noise that `finhil firmware build` takes; a bad
    --integrator-noise, --settling with --thesis, and a hand-edited design.json with one noise
    key and not the other are refused in one line with exit status 2."""
    out = tmp_path / "d"
    code, _, err = run_main(["design", "--settling", "--controller", R_THETA, "--out",
                             str(out)])
    assert code == 0, err
    art = json.loads((out / "design.json").read_text())
    assert art["integrator_noise"] == list(ds.SETTLING_CHOICES[R_THETA]["integrator_noise"])
    assert np.array(art["filter_noise"]).shape == (12, 3)
    code, _, err = run_main(["firmware", "build", "--design", str(out / "design.json"),
                             "--out", str(tmp_path / "img.json")])
    assert code == 0, err
    for bad in ("1,-1", "1", "nan,0", "2000,0"):
        code, _, err = run_main(["design", "--integrator-noise", bad, "--out",
                                 str(tmp_path / "x")])
        assert code == 2 and "--integrator-noise" in err and len(err.strip().splitlines()) <= 2
    code, _, err = run_main(["design", "--thesis", "--settling", "--out", str(tmp_path / "y")])
    assert code == 2 and "--settling" in err
    del art["filter_noise"]
    (tmp_path / "edited.json").write_text(json.dumps(art))
    code, _, err = run_main(["firmware", "build", "--design", str(tmp_path / "edited.json"),
                             "--out", str(tmp_path / "img2.json")])
    assert code == 2 and "filter_noise" in err and len(err.strip().splitlines()) == 1
