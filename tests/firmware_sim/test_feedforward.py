"""The turn feedforward in the Python firmware (firmware_sim.feedforward): the lookup kernel
against exact arithmetic (hypothesis), the slew and limit of the applied offset, the image
block's checks, and the app: without the block nothing changes, with it the fin command is the
compensator's plus the slewed table offset."""

from __future__ import annotations

import itertools
from fractions import Fraction

import pytest
from hil_fixtures import trim_theta
from hypothesis import given, settings
from hypothesis import strategies as st

from finhil.bus.codec import Decoder, Encoder
from finhil.firmware_sim.app import FirmwareApp
from finhil.firmware_sim.feedforward import Feedforward, FeedforwardTable, lookup
from finhil.firmware_sim.fixed_point import round_shift
from finhil.firmware_sim.image import Image, ImageError, from_dict, load, seal
from finhil.firmware_sim.schedule_axis import QW, Axis, reciprocal


def _axis(breaks: list[int], msg: str = "SENS_DEPTH", sig: str = "PsiDot") -> Axis:
    return Axis(msg, sig, tuple(breaks), tuple(reciprocal(c - b) for b, c in
                                               itertools.pairwise(breaks)), 0)


@st.composite
def tables(draw, span: int = 2**30):
    """A random 2-axis table (16-bit signal breakpoints) and a point to read it at."""
    def breaks():
        b = sorted(draw(st.sets(st.integers(-32768, 32767), min_size=1, max_size=6)))
        return b
    bs, br = breaks(), breaks()
    vals = draw(st.lists(st.integers(-span, span), min_size=len(bs) * len(br),
                         max_size=len(bs) * len(br)))
    s = draw(st.integers(-40000, 40000))
    r = draw(st.integers(-40000, 40000))
    ff = FeedforwardTable(_axis(bs, "SENS_SPEED", "U"), (_axis(br), _axis(br)),
                          ("command", "measured"), (tuple(vals), tuple(vals)), (1, 1))
    return ff, s, r


def _exact(ff: FeedforwardTable, s: int, r: int) -> tuple[Fraction, Fraction]:
    """The exact bilinear interpolation at (s, r) (clamped to the grid), and the bound the
    kernel is proved to meet there: ½ for the rounding plus 2^-(QW-1) of the cell's spans (the
    truncated fractions, 0 ≤ F − f < 2 units of 2^-QW per axis)."""
    def pos(b, v):
        if len(b) == 1:
            return 0, 0, Fraction(0)
        i = 0
        while i < len(b) - 2 and v >= b[i + 1]:
            i += 1
        x = min(max(v - b[i], 0), b[i + 1] - b[i])
        return i, i + 1, Fraction(x, b[i + 1] - b[i])
    bs, br = ff.speed.breaks, ff.axes[0].breaks
    i, j, fs = pos(bs, s)
    k, m, fr = pos(br, r)
    t = ff.table[0]
    nr = len(br)
    c00, c01, c10, c11 = t[i * nr + k], t[i * nr + m], t[j * nr + k], t[j * nr + m]
    exact = (c00 * (1 - fs) * (1 - fr) + c01 * (1 - fs) * fr + c10 * fs * (1 - fr)
             + c11 * fs * fr)
    span_s = max(abs(c10 - c00), abs(c11 - c01))
    span_r = max(abs(c01 - c00), abs(c11 - c10))
    return exact, Fraction(1, 2) + Fraction(2 * (span_s + span_r), 2**QW)


@settings(max_examples=400, deadline=None)
@given(tables())
def test_the_lookup_is_the_bilinear_interpolation_within_its_proved_bound(case) -> None:
    ff, s, r = case
    exact, bound = _exact(ff, s, r)
    got = lookup(ff, 0, s, r)
    assert abs(got - exact) <= bound
    t = ff.table[0]
    assert min(t) <= got <= max(t)  # a convex blend of the nodes stays between them


@settings(max_examples=400, deadline=None)
@given(tables(span=2**8))
def test_the_lookup_is_within_one_lsb_where_the_table_is_smooth(case) -> None:
    """Nodes within 2^8 counts of each other (any two neighbours ≤ 2^9 apart: the trim tables'
    offsets change by far less per count of the axes): one LSB of Q(cmd)."""
    ff, s, r = case
    exact, _bound = _exact(ff, s, r)
    assert abs(lookup(ff, 0, s, r) - exact) <= 1


def test_the_lookup_hits_the_nodes_exactly() -> None:
    ff = FeedforwardTable(_axis([0, 100], "SENS_SPEED", "U"), (_axis([-50, 0, 70]),) * 2,
                          ("command", "command"), ((1, -2, 3, 4, 5, -6),) * 2, (1, 1))
    for (s, r), want in zip(itertools.product((0, 100), (-50, 0, 70)), (1, -2, 3, 4, 5, -6),
                            strict=True):
        assert lookup(ff, 0, s, r) == want
    assert lookup(ff, 0, -999, -999) == 1 and lookup(ff, 0, 999, 999) == -6  # clamped


def test_the_offset_moves_at_its_slew_and_the_command_stays_in_its_limit() -> None:
    ff = FeedforwardTable(_axis([0], "SENS_SPEED", "U"), (_axis([0]),) * 2,
                          ("command", "command"), ((1000,), (-1000,)), (300, 300))
    f = Feedforward(ff, (900, 900), qcmd=4, qout=2)
    seen = []
    for _ in range(5):
        f.apply([0, 0], 0, (0, 0))
        seen.append(tuple(f.offset))
    assert seen == [(300, -300), (600, -600), (900, -900), (1000, -1000), (1000, -1000)]
    assert f.apply([500, -500], 0, (0, 0)) == (round_shift(900, 2), round_shift(-900, 2))
    f.reset()
    assert f.offset == [0, 0]


# ------------------------------------------------------------------ the image block and the app
@pytest.fixture(scope="module")
def img(tmp_path_factory) -> Image:
    from builds import shared_image

    return load(shared_image(tmp_path_factory))


def _block(img: Image, value_rad: float, source: str = "command") -> dict:
    """A constant-offset block on the image's first output and the speed log."""
    from finhil.firmware_sim.fixed_point import to_q

    o = img.outputs[0]
    c = to_q(value_rad, img.qcmd)
    ax = {"message": o.message, "signal": o.signal, "breaks": [-1000, 1000],
          "recip": [reciprocal(2000)], "hysteresis": 0}
    sp = {"message": "SENS_SPEED", "signal": "U", "breaks": [0, 40000],
          "recip": [reciprocal(40000)], "hysteresis": 0}
    return {"speed": sp, "slew_fraction": 2,
            "stern": {"axis": ax, "source": source, "counts": [c] * 4},
            "rudder": {"axis": ax, "source": source, "counts": [-c] * 4}}


def _with(img: Image, block: dict) -> Image:
    raw = {k: v for k, v in img.raw.items() if k != "crc32"}
    raw["feedforward"] = block
    return from_dict(seal(raw), "<ff image>")


@pytest.mark.parametrize("edit, why", [
    (lambda b: b.update(extra=1), "unknown key"),
    (lambda b: b["stern"].update(source="sideways"), "source must be one of"),
    (lambda b: b["stern"]["axis"].update(signal="DepthRate"), "must be the first output"),
    (lambda b: b["rudder"]["counts"].append(0), "rudder.counts must be 4 integers"),
    (lambda b: b["stern"]["counts"].__setitem__(0, 2**31 - 1), "stern.counts must be"),
    (lambda b: b["speed"].update(recip=[1]), "recip does not match"),
    (lambda b: b.update(slew_fraction=0), "slew_fraction"),
])
def test_a_bad_feedforward_block_is_refused_with_its_reason(img: Image, edit, why) -> None:
    b = _block(img, 0.01)
    edit(b)
    with pytest.raises(ImageError, match=why):
        _with(img, b)


def _fly(image: Image, periods: int = 40) -> list[tuple[int, int]]:
    """STANDBY one period, armed, then a constant command and sensor frames: FIN_CMD counts."""
    app = FirmwareApp(image)
    enc, dec = Encoder(), Decoder(physical=False)
    out = []
    for tick in range(periods):
        for m in (enc.encode("SENS_DEPTH", {"Depth": 10.0, "DepthRate": 0.01, "PsiDot": -0.02}),
                  enc.encode("SENS_ATTITUDE", {"Phi": 0.0, "Theta": trim_theta(image),
                                               "Psi": 0.0}),
                  enc.encode("SENS_SPEED", {"U": 15.0, "V": 0.0, "W": 0.0})):
            app.on_frame(dec.decode(m), tick)
        app.set_command((-2000, 0), tick)
        if tick == 1:
            assert app.arm(tick)
        f = app.on_sync(tick)
        out.append((f["Stern"], f["Rudder"]))
    return out


def test_the_app_adds_the_slewed_offset_to_the_compensators_command(img: Image) -> None:
    base = _fly(img)
    off = 0.02  # rad: four periods of half the stern's slew at 10 Hz and more
    ff_img = _with(img, _block(img, off))
    got = _fly(ff_img)
    assert got[0] == base[0] and got[1] != base[1]  # STANDBY: trim, no offset
    s = ff_img.qcmd - ff_img.qout
    want = round_shift(round(off * 2**ff_img.qcmd), s)
    assert got[-1][0] - base[-1][0] in (want - 1, want, want + 1)  # two roundings
    assert got[-1][1] - base[-1][1] in (-want - 1, -want, -want + 1)
    steps = [abs((g[0] - b[0]) - (h[0] - c[0])) for g, b, h, c in
             zip(got[2:], base[2:], got[1:], base[1:], strict=False)]
    # the offset's slew per period: each of got − base is within one count of offset/2^s (two
    # roundings), so their change is within two counts of slew/2^s
    assert max(steps) <= (ff_img.feedforward.slew[0] >> s) + 2


def test_an_all_zero_table_sends_what_the_image_without_it_sends(img: Image) -> None:
    assert _fly(_with(img, _block(img, 0.0, "measured"))) == _fly(img)
    assert img.feedforward is None
