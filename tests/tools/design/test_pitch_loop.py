"""The pitch loop (issue 27, finhil's departure from the thesis's structure): the stern command
gains k·(θ − θ_trim) in the firmware, and the thesis's procedure is carried out on the plant with
that loop closed. What it does to the design model, the mechanism (the slow heave–pitch mode
leaves the closed loop, a stern offset settles within a minute, T stays in 2.5's band), the
design.json and image contracts and their refusals, and the Python firmware's integer loop."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from cli_support import run_main
from hil_fixtures import fin_status_frame, trim_theta
from hypothesis import given, settings
from hypothesis import strategies as st
from image_support import resealed

from finhil.bus.codec import Decoder, Encoder, signal_layout
from finhil.firmware_sim import pitch_loop as pl_mod
from finhil.firmware_sim.app import FirmwareApp, Params, State
from finhil.firmware_sim.image import Image, ImageError, from_dict
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design import point as ds
from finhil.tools.design import references as refs

BAND = (0.07, 0.1)


@settings(max_examples=40, deadline=None)
@given(st.floats(-ds.MAX_PITCH_GAIN, ds.MAX_PITCH_GAIN))
def test_augment_closes_the_loop_on_the_stern_lag_only(lin, thesis_vehicle, k: float) -> None:
    """The loop is one entry of A: the stern lag's input gains k·θ (A[stern_act, θ] = k/τ);
    nothing else of the thesis's eq. 4-2 moves."""
    tau = (thesis_vehicle.fins["stern"].time_constant_s,
           thesis_vehicle.fins["rudder"].time_constant_s)
    a0 = lt.augment(lin, "psi-zdot", *tau)
    ak = lt.augment(lin, "psi-zdot", *tau, k)
    diff = ak.A - a0.A
    assert diff[8, lt.THETA] == pytest.approx(k / tau[0], rel=1e-12, abs=1e-300)
    diff[8, lt.THETA] = 0.0
    assert not diff.any() and np.array_equal(ak.B, a0.B) and np.array_equal(ak.C, a0.C)


def _slowest_plant_mode(aug: lt.Augmented) -> float:
    """The slowest pole of the plant with its lags (no integrators): max real part."""
    return float(np.linalg.eigvals(aug.A[:10, :10]).real.max())


def _closed_loop_from_artifact(art: dict) -> np.ndarray:
    """The closed-loop poles from design.json alone: [A, BG; −HC, A − BG − HC]."""
    A, B, C, H, G = (np.array(art[k]) for k in ("A", "B", "C", "H", "G"))
    return np.linalg.eigvals(np.block([[A, B @ G], [-H @ C, A - B @ G - H @ C]]))


@pytest.mark.parametrize("controller", lt.CONTROLLERS)
def test_the_loop_frees_the_slow_mode_and_settles_a_stern_offset(
        designs: dict[str, ds.Design], structure_designs: dict[str, ds.Design],
        controller: str) -> None:
    """The mechanism: without the loop the plant's slowest mode is the heave–pitch mode at
    −0.0133 rad/s and it stays in the closed loop (a pole slower than −0.02, a 0.5° stern offset
    settling after more than 150 s); with it the plant has no mode slower than −0.04 rad/s, the
    closed loop of design.json none slower than −0.03, and the offset settles within 60 s on
    both outputs — with T's crossovers still in 0.07–0.1 rad/s and 3-2 holding."""
    d, s = designs[controller], structure_designs[controller]
    assert d.request.pitch_gain == ds.PITCH_GAIN > 0 and s.request.pitch_gain == 0
    assert _slowest_plant_mode(s.aug) == pytest.approx(-0.0133, rel=0.03)
    assert _slowest_plant_mode(d.aug) < -0.04
    art = json.loads(json.dumps(d.artifact()))
    assert _closed_loop_from_artifact(art).real.max() < -0.03
    assert _closed_loop_from_artifact(json.loads(json.dumps(s.artifact()))).real.max() > -0.02
    assert max(refs.fin_offset_settling(s).values()) > 150.0
    assert max(refs.fin_offset_settling(d).values()) <= 60.0
    c = ds.loop_crossover(d.T.A, d.T.B, d.T.C, d.w)
    assert BAND[0] <= c["min"] <= c["max"] <= BAND[1]
    row = refs.linear_row(d)
    assert row["robust_3_2_everywhere"]
    assert all(v <= 60.0 for v in row["linear_settling_both_s"].values())


def test_the_step_rates_count_the_loops_term(designs: dict[str, ds.Design]) -> None:
    """The linear steps' fin rates are the lags' own derivatives (A's rows, the loop's θ term
    included; (integrator − fin)/τ alone would miss k·θ/τ): integrated (trapezoid) they give
    the simulated fin angles to 1 % of their peak, in every step case."""
    from scipy.integrate import cumulative_trapezoid

    from finhil.tools.design.analysis import step_responses

    _summary, traces = step_responses(designs["psi-zdot"])
    for tr in traces.values():
        fins, t, rates = (np.asarray(tr[k]) for k in ("fins", "t", "rates"))
        integral = cumulative_trapezoid(rates, t, axis=0, initial=0.0)
        assert np.abs(fins - fins[0] - integral).max() <= 0.01 * np.abs(fins).max()


def test_design_json_carries_the_loop_and_the_builder_checks_it(designs, tmp_path) -> None:
    """design.json names the loop (stern on θ, the gain, the trim θ) and A closes it; `finhil
    firmware build` puts it in the image in the DBC's counts, and refuses in one line, exit 2,
    a design.json whose loop A does not close, a bad gain, or an unknown field in the block."""
    d = designs["psi-zdot"]
    art = json.loads(json.dumps(d.artifact()))
    assert art["pitch_loop"] == {"fin": "stern", "state": "theta",
                                 "gain_rad_per_rad": ds.PITCH_GAIN,
                                 "trim_rad": d.lin.trim.state[7],
                                 "reference_rad_per_output": list(d.pitch_reference)}
    assert "pitch_loop" not in ds.run_design(d.vehicle, ds.DesignRequest(
        pitch_gain=0.0), lin=d.lin).artifact()
    good = tmp_path / "design.json"
    good.write_text(json.dumps(art))
    code, _, err = run_main(["firmware", "build", "--design", str(good), "--out",
                             str(tmp_path / "img.json")])
    assert code == 0, err
    raw = json.loads((tmp_path / "img.json").read_text())
    lsb = signal_layout("SENS_ATTITUDE", "Theta").scale
    assert raw["pitch_loop"]["trim_counts"] == round(d.lin.trim.state[7] / lsb)
    k = raw["pitch_loop"]["mult"] * 2.0 ** -raw["pitch_loop"]["shift"]
    assert k == pytest.approx(ds.PITCH_GAIN * lsb * 2.0 ** raw["q"]["cmd"], rel=2**-28)
    for change, why in ((lambda a: a["pitch_loop"].update(gain_rad_per_rad=1.0),
                         "A does not close this pitch loop"),
                        (lambda a: a["pitch_loop"].update(gain_rad_per_rad=25.0),
                         "gain_rad_per_rad"),
                        (lambda a: a["pitch_loop"].update(extra=1), "pitch_loop")):
        bad = json.loads(json.dumps(art))
        change(bad)
        p = tmp_path / "bad.json"
        p.write_text(json.dumps(bad))
        code, _, err = run_main(["firmware", "build", "--design", str(p), "--out",
                                   str(tmp_path / "x.json")])
        assert code == 2 and why in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "x.json").exists()
    for bad in ("nan", "21", "x"):
        code, _, err = run_main(["design", "--pitch-gain", bad, "--out", str(tmp_path / "y")])
        assert code == 2 and "--pitch-gain" in err


@pytest.mark.parametrize(("edit", "why"), [
    (lambda b: b.update(mult=b["mult"] + 1), "are not its gain's"),
    (lambda b: b.update(signal="Phi"), "must read SENS_ATTITUDE.Theta"),
    (lambda b: b.update(fin="rudder"), "pitch_loop.fin"),
    (lambda b: b.update(gain_rad_per_rad=0.0), "gain_rad_per_rad"),
    (lambda b: b.update(trim_counts=1 << 20), "trim_counts"),
    (lambda b: b.update(note="x"), "unknown key"),
    (lambda b: b["reference"][1].update(mult=b["reference"][1]["mult"] + 1),
     r"reference\[1\]'s trim_counts, mult, shift"),
    (lambda b: b["reference"][0].update(trim_counts=0), r"reference\[0\]'s trim_counts"),
    (lambda b: b["reference"].pop(), "one per controlled output"),
    (lambda b: b.update(reference_weight=b["reference_weight"] * 2), "reference_weight"),
    (lambda b: b.update(reference_tau_s=1.0), "the firmware's lag is"),
])
def test_an_edited_pitch_loop_block_is_refused(img: Image, edit, why: str) -> None:
    """The image's block is checked on load against its own gain, the DBC and Q(cmd): an edit
    that keeps the CRC valid is still refused with its reason."""
    assert img.pitch_loop is not None
    with pytest.raises(ImageError, match=why):
        from_dict(resealed(img.raw, lambda r: edit(r["pitch_loop"])))


@settings(max_examples=200, deadline=None)
@given(st.integers(-(1 << 15), (1 << 15) - 1), st.integers(-(1 << 15), (1 << 15) - 1),
       st.floats(0.01, 20.0), st.integers(20, 30))
def test_the_integer_offset_is_the_gain_rounded(raw: int, trim: int, k: float, qcmd: int
                                                ) -> None:
    """offset = round((raw − trim)·mult / 2^shift) is k·(raw − trim)·lsb in Q(cmd) counts to
    within a count and the multiplier's relative error, held within ±limit."""
    lsb = 2.0**-15
    mult, shift = pl_mod.integer_gain(k, lsb, qcmd)
    assert 2**29 <= mult < 2**31 and shift > 0
    loop = pl_mod.PitchLoop(0, "SENS_ATTITUDE", "Theta", k, trim, mult, shift)
    exact = k * (raw - trim) * lsb * 2.0**qcmd
    lim = round(0.5 * 2**qcmd)
    got = pl_mod.offset(loop, raw, trim, lim)
    assert abs(got - max(-lim, min(lim, exact))) <= 1 + abs(exact) * 2**-29
    assert pl_mod.offset(loop, None, trim, lim) == 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-(1 << 15), (1 << 15) - 1), min_size=2, max_size=2),
       st.lists(st.integers(-(1 << 15), (1 << 15) - 1), min_size=2, max_size=2),
       st.lists(st.floats(-2.0, 2.0), min_size=2, max_size=2))
def test_the_reference_is_the_commands_steady_pitch(cmd: list[int], trims: list[int],
                                                    ratios: list[float]) -> None:
    """θ_ref = θ_trim + Σ ratio_j·(cmd_j − trim_j) in θ counts, each term within half a count
    plus the ratio's relative error; at θ = θ_ref the loop adds nothing (to a count)."""
    ref = []
    for t, x in zip(trims, ratios, strict=True):
        m, sh = pl_mod.integer_gain(x, 1.0, 0)
        ref.append((t, m, sh))
    loop = pl_mod.PitchLoop(0, "SENS_ATTITUDE", "Theta", 2.5, 100, *pl_mod.integer_gain(
        2.5, 2.0**-15, 26), tuple(ref))
    exact = 100 + sum(x * (c - t) for c, t, x in zip(cmd, trims, ratios, strict=True))
    got = pl_mod.reference(loop, cmd)
    assert abs(got - exact) <= 1.0 + abs(exact) * 2**-28
    k_counts = 2.5 * 2.0**-15 * 2**26  # Q(cmd) counts of offset per θ count
    assert pl_mod.offset(loop, got, got, 1 << 30) == 0
    assert abs(pl_mod.offset(loop, got + 10, got, 1 << 30) - 10 * k_counts) <= 1 + 1e-6 * k_counts


@settings(max_examples=200, deadline=None)
@given(st.integers(-(1 << 17), 1 << 17), st.integers(-(1 << 17), 1 << 17),
       st.floats(0.02, 0.5))
def test_the_applied_reference_is_the_exact_discrete_lag(start: int, target: int,
                                                          period_s: float) -> None:
    """θ_ref applied follows its target as the exact discrete first-order lag of
    REFERENCE_TAU_S: after n periods its distance is (1 − w)^n of the first to within a count
    per period, it never passes the target, and it ends on it."""
    w = pl_mod.reference_weight(period_s)
    a = w / 2**pl_mod.REFERENCE_QA
    assert a == pytest.approx(1 - math.exp(-period_s / pl_mod.REFERENCE_TAU_S), abs=2**-24)
    v = start << pl_mod.REFERENCE_FRAC_BITS
    d0 = (target - start)
    for n in range(1, 400):
        v_next = pl_mod.lagged(v, target, w)
        tgt = target << pl_mod.REFERENCE_FRAC_BITS
        assert (v_next - tgt) * (v - tgt) >= 0  # never past the target
        v = v_next
        exact = d0 * (1 - a) ** n
        assert abs((target - v / 2**pl_mod.REFERENCE_FRAC_BITS) - exact) <= n * 2**-15 + 1e-9
    assert abs(pl_mod.applied_counts(v) - target) <= max(1, abs(d0) * (1 - a) ** 399 + 1)


class _Rig:
    """The Python firmware fed SENS_DEPTH at the design point's outputs and SENS_ATTITUDE at a
    given θ each period, commanded to what it measures (no error)."""

    def __init__(self, img: Image) -> None:
        self.img = img
        self.app = FirmwareApp(img, Params())
        self.enc, self.dec = Encoder(), Decoder(physical=False)
        to = img.design_point.trim_outputs
        self.depth = {"Depth": 10.0, "DepthRate": to["zdot"], "PsiDot": to["psidot"]}
        raw = Decoder(physical=False).decode(Encoder().encode("SENS_DEPTH", self.depth)).raw
        self.cmd = tuple(raw[o.signal] for o in img.outputs)

    def period(self, tick: int, theta: float | None) -> dict:
        frames = [self.enc.encode("SENS_DEPTH", self.depth)] + ([] if theta is None else [
            self.enc.encode("SENS_ATTITUDE", {"Phi": 0.0, "Theta": theta, "Psi": 0.0})])
        for m in frames:
            self.app.on_frame(self.dec.decode(m), tick)
        self.app.set_command(self.cmd, tick)
        return self.app.on_sync(tick)


def test_the_firmware_adds_the_loops_offset_and_fails_safe_without_attitude(img: Image
                                                                            ) -> None:
    """The Python firmware (default image): armed at the trim θ and driven by a θ held 0.5°
    above it, the stern command exceeds the same run at the trim θ by k·0.5° (to the integer
    gain and two roundings) from the first ACTIVE period, the rudder is unchanged; when
    SENS_ATTITUDE stops, the loop's signal goes stale and the firmware enters FAILSAFE after
    the sensor timeout though SENS_DEPTH still arrives."""
    pl = img.pitch_loop
    theta0 = trim_theta(img)
    d_theta = math.radians(0.5)
    at_trim, above = _Rig(img), _Rig(img)
    outs = []
    for tick in range(30):
        a = at_trim.period(tick, theta0)
        b = above.period(tick, theta0 + (d_theta if tick >= 2 else 0.0))
        if tick == 1:
            assert at_trim.app.arm(tick) and above.app.arm(tick)
        outs.append((a, b))
    lsb = signal_layout("FIN_CMD", "Stern").scale
    want = pl.gain_rad_per_rad * round(d_theta / signal_layout(pl.message, pl.signal).scale) \
        * signal_layout(pl.message, pl.signal).scale / lsb
    for a, b in outs[2:]:
        assert abs((b["Stern"] - a["Stern"]) - want) <= 2 + abs(want) * 1e-6
        assert b["Rudder"] == a["Rudder"]
    assert above.app.state == State.ACTIVE
    timeout = above.app.params.sensor_timeout
    for tick in range(30, 30 + timeout + 2):
        above.period(tick, None)
    assert above.app.state == State.FAILSAFE


def test_arming_off_trim_is_bumpless(img: Image) -> None:
    """Armed with θ 1° off its trim and the fins reported at trim, the first ACTIVE command is
    the fins' actual angle: the integrator starts at the fin less the loop's offset."""
    rig = _Rig(img)
    theta = trim_theta(img) + math.radians(1.0)
    standby = rig.period(0, theta)
    trim = [c * 2.0**-img.qcmd for c in img.trim_cmd]
    rig.app.on_frame(rig.dec.decode(fin_status_frame(rig.enc, trim[0], trim[1])), 1)
    assert rig.app.arm(1)
    first = rig.period(1, theta)
    assert abs(first["Stern"] - standby["Stern"]) <= 2
    assert abs(first["Rudder"] - standby["Rudder"]) <= 2
