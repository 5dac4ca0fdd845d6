"""The firmware image: what is flashed on the fin-controller MCU, as a JSON file with a CRC-32.

An image holds the format version, the control rate, the Q formats, the integer coefficient
arrays of the compensator (12 states) and the integrator rows (2 fin commands), the design point
(trim fins and outputs), fin limits and slew limits in counts, the output scaling, the design's
hash, the float reference of the same discrete compensator, optionally a gain schedule
(`firmware_sim.schedule`) and a turn feedforward table (`firmware_sim.feedforward`), and a
CRC-32 (zlib's, the IEEE 802.3 polynomial) over the canonical JSON of everything else. `load`
refuses an image with a wrong CRC, an unknown format or version, or inconsistent shapes, with a
message that names the file.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import zlib
from dataclasses import dataclass
from pathlib import Path

from finhil.datafiles.read import read_json
from finhil.defaults import MAX_RATE_HZ
from finhil.firmware_sim.feedforward import SOURCES as FEEDFORWARD_SOURCES
from finhil.firmware_sim.feedforward import FeedforwardTable
from finhil.firmware_sim.pitch_loop import (
    REFERENCE_TAU_S,
    PitchLoop,
    integer_gain,
    reference_weight,
)
from finhil.firmware_sim.schedule_axis import MODES, Axis, reciprocal

FORMAT = "finhil-fw-image"
VERSION = 1
N_STATES = 12
N_IN = 2
N_FINS = 2
FIN_ORDER = ("stern", "rudder")  # the fins the compensator commands (sail planes locked)
TRIM_FINS = ("stern", "sail", "rudder")  # the keys of design_point.trim_fins_rad
MAX_FILE_BYTES = 64 * 2**20  # a single image is ~40 KB; a scheduled one of 64×64 sets ~30 MB
# the outputs an image may control, each by the DBC signal the firmware reads it from
OUTPUT_SIGNALS = {"psidot": ("SENS_DEPTH", "PsiDot"), "zdot": ("SENS_DEPTH", "DepthRate"),
                  "r": ("SENS_RATES", "R"), "theta": ("SENS_ATTITUDE", "Theta")}
FORMS = ("direct", "balanced", "modal")  # the realizations the builder compares
SCHEDULED_FORM = "design-coordinates"  # a scheduled image's (`firmware_sim.schedule`)
# every key an image may hold, per block (None: any content, checked by its own reader)
KEYS = {
    "": {"format", "version", "controller", "rate_hz", "period_us", "design", "design_point",
         "scaling", "q", "error_limit_counts", "io", "fins", "compensator", "float_reference",
         "crc32", "schedule", "feedforward", "pitch_loop"},
    "design": {"sha256", "vehicle", "finhil_version"},
    "design.vehicle": {"name", "sha256", "path"},
    "design_point": {"trim_fins_rad", "trim_outputs", "speed_mps"},
    "design_point.trim_fins_rad": {f"{f}_rad" for f in ("stern", "sail", "rudder")},
    "scaling": {"outputs", "output_units", "Sy", "note"},
    "q": {"x", "e", "cmd", "out", "A", "B", "C", "D"},
    "io": {"outputs", "fin_status", "fin_cmd"},
    "io.fin_status": {"message", "signals", "shift_to_cmd"},
    "io.fin_cmd": {"message", "signals"},
    "fins": {"stern", "rudder", "sail_counts"},
    "fins.stern": {"limit_counts", "slew_counts", "trim_counts", "max_deflection_rad",
                   "rate_limit_rad_s"},
    "compensator": {"form", "update", "A", "B", "C", "D", "states", "integrators"},
    "float_reference": {"Phi", "Gamma", "C", "D"},
    "schedule": {"mode", "speed", "rate", "sets", "default_set", "points", "design_sha256",
                 "note"},
}
KEYS["fins.rudder"] = KEYS["fins.stern"]
REQUIRED_FIELDS = (("controller",), ("design", "sha256"), ("design", "vehicle", "name"),
                   ("design_point", "trim_fins_rad"), ("design_point", "trim_outputs"),
                   ("scaling", "Sy"), ("scaling", "outputs"), ("float_reference",), ("io",))


class ImageError(ValueError):
    """An image that must not be run; the message names the file and what is wrong."""


@dataclass(frozen=True)
class DesignVehicle:
    """The vehicle file the image was designed for: its name, the sha256 of its bytes and the
    path it was read from (a hint: the file may have moved; the hash decides)."""

    name: str
    sha256: str
    path: str | None


@dataclass(frozen=True)
class DesignPoint:
    """Where the compensator was designed (SI): speed, trim fin angles (stern, sail, rudder) and
    the controlled outputs there; the firmware acts on deviations from it."""

    speed_mps: float
    trim_fins_rad: dict[str, float]  # stern, sail, rudder
    trim_outputs: dict[str, float]  # by output name


@dataclass(frozen=True)
class OutputIO:
    """One controlled output as the firmware reads it: the DBC signal, its LSB (SI per count)
    and the fixed-point multiplier and shift taking a count difference to the scaled error."""

    name: str
    message: str
    signal: str
    mult: int
    shift: int
    lsb: float


@dataclass(frozen=True)
class FinLimits:
    """A controlled fin's limits from the vehicle file (SI), kept in the image for the bench."""

    max_deflection_rad: float
    rate_limit_rad_s: float


def canonical(obj: dict) -> bytes:
    """The bytes the CRC covers: sorted keys, no spaces, no NaN."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def crc32(obj: dict) -> str:
    """CRC-32 of the image content without its "crc32" field, as 8 hex digits."""
    body = {k: v for k, v in obj.items() if k != "crc32"}
    return f"{zlib.crc32(canonical(body)) & 0xFFFFFFFF:08x}"


def seal(obj: dict) -> dict:
    """The image with its CRC-32 filled in."""
    out = dict(obj)
    out["crc32"] = crc32(out)
    return out


@dataclass(frozen=True)
class Schedule:
    """A scheduled image's gain sets (`firmware_sim.schedule`): the mode, the two scheduling
    axes (speed, bearing rate), the sets in grid order (speed-major), each (A, B, C, D) with the
    image's Q formats, and the set the firmware starts with (the design point's)."""

    mode: str
    speed: Axis
    rate: Axis
    sets: tuple[tuple, ...]
    default_set: int
    points: tuple[dict, ...]  # per set, where it was designed (bench information)


@dataclass(frozen=True)
class Image:
    """A verified image, integer fields as Python ints (what the firmware step reads)."""

    path: str
    raw: dict
    rate_hz: int
    period_us: int
    update: str  # "delta" or "shift"
    qx: int
    qe: int
    qcmd: int
    qout: int
    qA: tuple[int, ...]
    qB: tuple[int, ...]
    qC: tuple[int, ...]
    qD: tuple[int, ...]
    A: tuple[tuple[int, ...], ...]
    B: tuple[tuple[int, ...], ...]
    C: tuple[tuple[int, ...], ...]
    D: tuple[tuple[int, ...], ...]
    emax: tuple[int, ...]  # error input saturation, counts
    cmd_limit: tuple[int, ...]  # |fin command| limit, Q(qcmd) counts, absolute angle
    slew: tuple[int, ...]  # max |Δ fin command| per period, Q(qcmd) counts
    trim_cmd: tuple[int, ...]  # trim fin angles, Q(qcmd) counts
    controller: str
    vehicle: DesignVehicle
    design_point: DesignPoint
    outputs: tuple[OutputIO, ...]  # the controlled outputs, in the compensator's order
    fin_status_signals: dict[str, str]  # fin → FIN_STATUS angle signal
    fin_status_lsb: float  # rad per FIN_STATUS angle count
    fin_status_shift: int  # FIN_STATUS counts → Q(qcmd)
    fin_limits: dict[str, FinLimits]  # controlled fin → its limits
    sail_counts: int  # the sail planes' fixed FIN_CMD value
    schedule: Schedule | None = None  # the gain sets of a scheduled image (None: one design)
    feedforward: FeedforwardTable | None = None  # the turn offsets (None: none)
    pitch_loop: PitchLoop | None = None  # the stern's θ feedback (None: none)

    @property
    def period_s(self) -> float:
        """The control period, s (one definition: the image's period_us)."""
        return self.period_us / 1e6

    @property
    def watched_signals(self) -> tuple[tuple[str, str], ...]:
        """(message, signal) of every sensor signal the firmware fails safe on: the controlled
        outputs', and the pitch loop's (jumps refused, staleness → FAILSAFE alike)."""
        pl = self.pitch_loop
        return tuple((o.message, o.signal) for o in self.outputs) + (
            ((pl.message, pl.signal),) if pl is not None else ())

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.outputs)

    @property
    def sB(self) -> tuple[int, ...]:
        return tuple(a + self.qx - b - self.qe for a, b in zip(self.qA, self.qB, strict=True))

    @property
    def sD(self) -> tuple[int, ...]:
        return tuple(c + self.qx - d - self.qe for c, d in zip(self.qC, self.qD, strict=True))

    @property
    def shift_C(self) -> tuple[int, ...]:
        """Right shift taking an integrator-row accumulator Q(qC + qx) to Q(qcmd)."""
        return tuple(c + self.qx - self.qcmd for c in self.qC)


def _int_matrix(raw, rows: int, cols: int, name: str, path: str) -> tuple[tuple[int, ...], ...]:
    if not isinstance(raw, list) or len(raw) != rows or any(
            not isinstance(r, list) or len(r) != cols for r in raw):
        raise ImageError(f"{path}: {name} must be a {rows}×{cols} integer matrix")
    out = []
    for r in raw:
        for v in r:
            if isinstance(v, bool) or not isinstance(v, int) or abs(v) > 2**31 - 1:
                raise ImageError(f"{path}: {name} holds {v!r}, not an int32")
        out.append(tuple(r))
    return tuple(out)


def _int_vector(raw, n: int, name: str, path: str, lo: int, hi: int) -> tuple[int, ...]:
    if not isinstance(raw, list) or len(raw) != n or any(
            isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi for v in raw):
        raise ImageError(f"{path}: {name} must be {n} integers in [{lo}, {hi}]")
    return tuple(raw)


def _number(node: dict, key: str, where: str, path: str, *, positive: bool = False) -> float:
    v = node.get(key) if isinstance(node, dict) else None
    if isinstance(v, bool) or not isinstance(v, int | float) or v != v or abs(v) == float("inf"):
        raise ImageError(f"{path}: {where}.{key} must be a finite number, not {v!r}")
    if positive and v <= 0:
        raise ImageError(f"{path}: {where}.{key} must be positive, not {v!r}")
    return float(v)


def _text(node: dict, key: str, where: str, path: str) -> str:
    v = node.get(key) if isinstance(node, dict) else None
    if not isinstance(v, str) or not v:
        raise ImageError(f"{path}: {where}.{key} must be a name, not {v!r}")
    return v


def _typed_blocks(raw: dict, path: str) -> dict:
    """The design point, io and fins blocks as typed values, each checked (a re-sealed image
    with a wrong type or a zero LSB is refused here, not found out in a run)."""
    dp, io, fins, des = raw["design_point"], raw["io"], raw["fins"], raw["design"]["vehicle"]
    for name, node in (("design_point", dp), ("io", io), ("fins", fins),
                       ("design_point.trim_fins_rad", dp.get("trim_fins_rad")),
                       ("design_point.trim_outputs", dp.get("trim_outputs"))):
        if not isinstance(node, dict):
            raise ImageError(f"{path}: {name} must be an object")
    trim_fins = {f: _number(dp["trim_fins_rad"], f"{f}_rad", "design_point.trim_fins_rad",
                            path) for f in TRIM_FINS}
    outs = io.get("outputs")
    if not isinstance(outs, list) or len(outs) != N_IN:
        raise ImageError(f"{path}: io.outputs must list {N_IN} outputs")
    outputs = []
    for k, o in enumerate(outs):
        w = f"io.outputs[{k}]"
        outputs.append(OutputIO(
            name=_text(o, "name", w, path), message=_text(o, "message", w, path),
            signal=_text(o, "signal", w, path),
            mult=_int_vector([o.get("mult") if isinstance(o, dict) else None], 1, f"{w}.mult",
                             path, 1, 2**31 - 1)[0],
            shift=_int_vector([o.get("shift") if isinstance(o, dict) else None], 1,
                              f"{w}.shift", path, 1, 62)[0],
            lsb=_number(o, "lsb", w, path, positive=True)))
    _check_signals(outputs, path)
    trim_outputs = {o.name: _number(dp["trim_outputs"], o.name, "design_point.trim_outputs",
                                    path) for o in outputs}
    st = io.get("fin_status")
    if not isinstance(st, dict) or not isinstance(st.get("signals"), dict):
        raise ImageError(f"{path}: io.fin_status must name its signals")
    signals = {f: _text(st["signals"], f, "io.fin_status.signals", path)
               for f in (*FIN_ORDER, "sail")}
    shift = _int_vector([st.get("shift_to_cmd")], 1, "io.fin_status.shift_to_cmd", path, 0,
                        31)[0]
    lsb = 2.0 ** -(raw["q"]["cmd"] - shift)  # the DBC's FIN_STATUS scale, as the build took it
    limits = {f: FinLimits(_number(fins[f], "max_deflection_rad", f"fins.{f}", path,
                                   positive=True),
                           _number(fins[f], "rate_limit_rad_s", f"fins.{f}", path,
                                   positive=True)) for f in FIN_ORDER}
    return dict(
        controller=_text(raw, "controller", "image", path),
        vehicle=DesignVehicle(_text(des, "name", "design.vehicle", path),
                              _text(des, "sha256", "design.vehicle", path),
                              des.get("path") if isinstance(des.get("path"), str) else None),
        design_point=DesignPoint(_number(dp, "speed_mps", "design_point", path,
                                         positive=True), trim_fins, trim_outputs),
        outputs=tuple(outputs), fin_status_signals=signals,
        fin_status_lsb=_number({"lsb": lsb}, "lsb", "io.fin_status", path, positive=True),
        fin_status_shift=shift, fin_limits=limits,
        sail_counts=_int_vector([fins.get("sail_counts", 0)], 1, "fins.sail_counts", path,
                                -(2**31 - 1), 2**31 - 1)[0])


def _check_signals(outputs: list, path: str) -> None:
    """Every measured output a signal of the DBC (the one contract), with the DBC's LSB."""
    # deferred: bus.codec parses the DBC with cantools; an image is read without it elsewhere
    from finhil.bus.codec import signal_layout

    for k, o in enumerate(outputs):
        sig = signal_layout(o.message, o.signal)
        if sig is None:
            raise ImageError(f"{path}: io.outputs[{k}] names {o.message}.{o.signal}, not a "
                             "signal of the CAN database")
        if abs(sig.scale - o.lsb) > 1e-12 * sig.scale:
            raise ImageError(f"{path}: io.outputs[{k}].lsb is {o.lsb:g}, the CAN database's "
                             f"{o.message}.{o.signal} has {sig.scale:g}")


_OUTPUT_KEYS = {"name", "message", "signal", "mult", "shift", "lsb"}


def _check_keys(raw: dict, path: str) -> None:
    """No key an image does not have: a misspelt or invented field is refused, not ignored."""
    for where, allowed in KEYS.items():
        node = raw
        for k in where.split(".") if where else ():
            node = node.get(k) if isinstance(node, dict) else None
        if isinstance(node, dict) and set(node) - allowed:
            unknown = ", ".join(sorted(map(str, set(node) - allowed)))
            raise ImageError(f"{path}: {where or 'the image'} has unknown key(s) {unknown}")
    outs = raw.get("io", {}).get("outputs") if isinstance(raw.get("io"), dict) else None
    for k, o in enumerate(outs if isinstance(outs, list) else []):
        if isinstance(o, dict) and set(o) - _OUTPUT_KEYS:
            unknown = ", ".join(sorted(set(o) - _OUTPUT_KEYS))
            raise ImageError(f"{path}: io.outputs[{k}] has unknown key(s) {unknown}")


def _float_matrix(raw, rows: int, cols: int, name: str, path: str) -> None:
    if not isinstance(raw, list) or len(raw) != rows or any(
            not isinstance(r, list) or len(r) != cols or any(
                isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
                for v in r) for r in raw):
        raise ImageError(f"{path}: {name} must be a {rows}×{cols} matrix of finite numbers")


def period_us_of(rate_hz: int) -> int:
    """The control period of a rate, µs: the image stores both and `load` checks them one
    against the other with this (one rule, used by the builder too)."""
    return round(1e6 / rate_hz)


def _check_period(raw: dict, img: Image, path: str) -> None:
    """One period: rate_hz and period_us agree (the compensator was discretized for one)."""
    if img.period_us != period_us_of(img.rate_hz):
        raise ImageError(f"{path}: rate_hz {img.rate_hz} and period_us {img.period_us} disagree "
                         f"({img.rate_hz} Hz is a period of {period_us_of(img.rate_hz)} µs): the "
                         "compensator was discretized for one period and would run at another")


def _check_output_names(raw: dict, img: Image, path: str) -> None:
    """Output names the firmware knows, each on its own signal, none twice."""
    for k, o in enumerate(img.outputs):
        if o.name not in OUTPUT_SIGNALS:
            raise ImageError(f"{path}: io.outputs[{k}].name {o.name!r} is not an output the "
                             f"firmware knows ({', '.join(OUTPUT_SIGNALS)})")
        if (o.message, o.signal) != OUTPUT_SIGNALS[o.name]:
            want = ".".join(OUTPUT_SIGNALS[o.name])
            raise ImageError(f"{path}: io.outputs[{k}] reads {o.name} from {o.message}."
                             f"{o.signal}, the firmware measures it on {want}")
    if len(set(img.output_names)) != N_IN:
        raise ImageError(f"{path}: io.outputs names {img.output_names[0]!r} twice")


def _check_scaling(raw: dict, img: Image, path: str) -> None:
    """The output scaling S_y: on the outputs io.outputs reads, finite and positive, the one
    the error multipliers were made from."""
    sc = raw["scaling"]
    if not isinstance(sc, dict) or sc.get("outputs") != list(img.output_names):
        raise ImageError(f"{path}: scaling.outputs must be {list(img.output_names)} (the "
                         "outputs io.outputs reads), not "
                         f"{sc.get('outputs') if isinstance(sc, dict) else sc!r}")
    Sy = sc["Sy"]
    if not isinstance(Sy, list) or len(Sy) != N_IN or any(
            isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
            or v <= 0 for v in Sy):
        raise ImageError(f"{path}: scaling.Sy must be {N_IN} finite positive numbers, not "
                         f"{str(Sy)[:60]}")
    for k, (o, sy) in enumerate(zip(img.outputs, Sy, strict=True)):
        want = o.lsb / sy * 2.0**img.qe  # error counts per signal count (tools.firmware.build)
        if abs(o.mult * 2.0**-o.shift - want) > 1e-6 * want:
            raise ImageError(f"{path}: io.outputs[{k}].mult/2^shift is "
                             f"{o.mult * 2.0**-o.shift:.6g}, the scaling S_y = {sy:g} and the "
                             f"signal's LSB give {want:.6g}")
    units = sc.get("output_units", [])
    if not isinstance(units, list) or not all(isinstance(u, str) for u in units):
        raise ImageError(f"{path}: scaling.output_units must list unit names")


def _check_design(raw: dict, img: Image, path: str) -> None:
    """The design's hash, the design point's outputs and the bench's notes (text)."""
    sha = raw["design"].get("sha256")
    if not isinstance(sha, str) or len(sha) != 64 or set(sha) - set("0123456789abcdef"):
        raise ImageError(f"{path}: design.sha256 must be the design file's sha256 (64 hex "
                         f"digits), not {repr(sha)[:70]}")
    if set(raw["design_point"]["trim_outputs"]) != set(img.output_names):
        raise ImageError(f"{path}: design_point.trim_outputs must give exactly "
                         f"{', '.join(img.output_names)}")
    for where, node, key in (("design", raw["design"], "finhil_version"),
                             ("scaling", raw["scaling"], "note")):
        if not isinstance(node.get(key, ""), str):
            raise ImageError(f"{path}: {where}.{key} must be text")


def _check_compensator(raw: dict, img: Image, path: str) -> None:
    """The realization's form (a scheduled image's own) and the state count of every matrix,
    the float reference's included."""
    comp = raw["compensator"]
    form = comp.get("form")
    if form not in (*FORMS, SCHEDULED_FORM) or (form == SCHEDULED_FORM) != (
            img.schedule is not None):
        known = ", ".join(FORMS) + f" (a scheduled image: {SCHEDULED_FORM})"
        raise ImageError(f"{path}: compensator.form {form!r} is not one of {known}")
    if comp.get("states") != N_STATES or comp.get("integrators") != N_FINS:
        raise ImageError(f"{path}: compensator.states and .integrators must be {N_STATES} and "
                         f"{N_FINS} (the matrices' sizes), not {comp.get('states')!r} and "
                         f"{comp.get('integrators')!r}")
    ref = raw["float_reference"]
    if not isinstance(ref, dict):
        raise ImageError(f"{path}: float_reference must be an object")
    for name, rows, cols in (("Phi", N_STATES, N_STATES), ("Gamma", N_STATES, N_IN),
                             ("C", N_FINS, N_STATES), ("D", N_FINS, N_IN)):
        _float_matrix(ref.get(name), rows, cols, f"float_reference.{name}", path)


def _check_q_formats(raw: dict, img: Image, path: str) -> None:
    """The update rule and Q formats the step can run: no negative shift, every rounding shift
    at least 1 (round half up)."""
    if img.update not in ("delta", "shift"):
        raise ImageError(f"{path}: compensator.update must be 'delta' or 'shift'")
    if min(img.sB + img.sD) < 0 or min(img.shift_C) < 0 or img.qout > img.qcmd:
        raise ImageError(f"{path}: inconsistent Q formats (a negative shift)")
    if min(img.qA) < 1 or min(img.shift_C) < 1 or img.qout >= img.qcmd:
        raise ImageError(f"{path}: inconsistent Q formats (a rounding shift below 1: the "
                         "round-half-up rule needs s ≥ 1)")


def _check_bounds(raw: dict, img: Image, path: str) -> None:
    """The proved int64 accumulator bound of every row, and trim fin angles within limits."""
    for arow, brow, s in [*zip(img.A, img.B, img.sB, strict=True),
                          *zip(img.C, img.D, img.sD, strict=True)]:
        bound = 2**31 * sum(abs(a) for a in arow) + 2**s * sum(
            abs(b) * e for b, e in zip(brow, img.emax, strict=True))
        if bound >= 2**63:
            raise ImageError(f"{path}: the coefficients break the int64 accumulator bound "
                             f"(2^{bound.bit_length() - 1} ≥ 2^63)")
    if any(abs(t) > lim for t, lim in zip(img.trim_cmd, img.cmd_limit, strict=True)):
        raise ImageError(f"{path}: a trim fin angle is beyond its limit")


#: what no single field shows, checked in this order on every image (each raises ImageError)
_STEP_CHECKS = (_check_q_formats, _check_bounds)
_CONSISTENCY_CHECKS = (_check_period, _check_output_names, _check_scaling, _check_design,
                       _check_compensator)


def _check_consistency(raw: dict, img: Image, path: str) -> None:
    """What no single field shows: one period (rate_hz and period_us agree), the output scaling
    S_y (finite, positive, the one the error multipliers were made from), output names the
    firmware knows on their own signals, and the state count of every matrix."""
    for check in _CONSISTENCY_CHECKS:
        check(raw, img, path)


def _check_header(raw: dict, path: str) -> None:
    """An image at all: an object of our format and version, its CRC right, its required
    fields present and no key it does not have."""
    if not isinstance(raw, dict):
        raise ImageError(f"{path}: not a firmware image (top level is not an object)")
    if raw.get("format") != FORMAT:
        raise ImageError(f"{path}: not a firmware image (format {raw.get('format')!r})")
    if raw.get("version") != VERSION:
        raise ImageError(f"{path}: unknown image version {raw.get('version')!r} "
                         f"(this firmware reads version {VERSION})")
    if "crc32" not in raw:
        raise ImageError(f"{path}: no crc32 field")
    try:
        expected = crc32(raw)
    except (TypeError, ValueError) as exc:
        raise ImageError(f"{path}: content cannot be checksummed ({exc})") from None
    if raw["crc32"] != expected:
        raise ImageError(f"{path}: CRC mismatch (stored {raw['crc32']}, computed {expected}): "
                         "the image is corrupt or was edited")
    for keys in REQUIRED_FIELDS:
        node = raw
        for k in keys:
            if not isinstance(node, dict) or k not in node:
                raise ImageError(f"{path}: missing field {'.'.join(keys)}")
            node = node[k]
    _check_keys(raw, path)


def _rate(raw: dict, path: str) -> tuple[int, int]:
    """rate_hz and period_us, whole numbers, the rate within the bench's (1 Hz to
    `finhil.defaults.MAX_RATE_HZ`); that they agree is `_check_period`'s."""
    rate, period = raw["rate_hz"], raw["period_us"]
    if isinstance(rate, bool) or not isinstance(rate, int) or not 1 <= rate <= MAX_RATE_HZ:
        raise ImageError(f"{path}: rate_hz must be a whole number of Hz in 1..{MAX_RATE_HZ} "
                         f"(the bench's largest control rate), not {rate!r}")
    if isinstance(period, bool) or not isinstance(period, int):
        raise ImageError(f"{path}: period_us must be a whole number of µs, not {period!r}")
    return rate, period


def _unpack(raw: dict, path: str) -> Image:
    """The image's fields as the typed, shape-checked values the step reads."""
    q = raw["q"]
    comp = raw["compensator"]
    fins = raw["fins"]
    qv = lambda name, n: _int_vector(q[name], n, f"q.{name}", path, 0, 62)  # noqa: E731
    q1 = lambda name: _int_vector([q[name]], 1, f"q.{name}", path, 0, 31)[0]  # noqa: E731
    per_fin = lambda key, lo: _int_vector([fins[f][key] for f in FIN_ORDER], N_FINS,  # noqa: E731
                                          f"fins.*.{key}", path, lo, 2**31 - 1)
    rate_hz, period_us = _rate(raw, path)
    return Image(
        path=path, raw=raw, rate_hz=rate_hz, period_us=period_us, update=comp["update"],
        qx=q1("x"), qe=q1("e"), qcmd=q1("cmd"), qout=q1("out"),
        qA=qv("A", N_STATES), qB=qv("B", N_STATES), qC=qv("C", N_FINS), qD=qv("D", N_FINS),
        A=_int_matrix(comp["A"], N_STATES, N_STATES, "compensator.A", path),
        B=_int_matrix(comp["B"], N_STATES, N_IN, "compensator.B", path),
        C=_int_matrix(comp["C"], N_FINS, N_STATES, "compensator.C", path),
        D=_int_matrix(comp["D"], N_FINS, N_IN, "compensator.D", path),
        emax=_int_vector(raw["error_limit_counts"], N_IN, "error_limit_counts", path, 1,
                         2**31 - 1),
        cmd_limit=per_fin("limit_counts", 1), slew=per_fin("slew_counts", 1),
        trim_cmd=per_fin("trim_counts", -(2**31 - 1)),
        **_typed_blocks(raw, path),
    )


def from_dict(raw: dict, path: str = "<image>") -> Image:
    """Verify and unpack an image; raises ImageError with the reason."""
    _check_header(raw, path)
    try:
        img = _unpack(raw, path)
    except (KeyError, TypeError, AttributeError) as exc:
        raise ImageError(f"{path}: missing or malformed field {exc}") from None
    for check in _STEP_CHECKS:
        check(raw, img, path)
    if "schedule" in raw:
        img = dataclasses.replace(img, schedule=_schedule(raw["schedule"], img, path))
    if "feedforward" in raw:
        img = dataclasses.replace(img, feedforward=_feedforward(raw["feedforward"], img, path))
    _check_consistency(raw, img, path)
    if "pitch_loop" in raw:  # after the consistency checks: its lag needs a valid period
        img = dataclasses.replace(img, pitch_loop=_pitch_loop(raw["pitch_loop"], img, path))
    return img


def _axis(node, name: str, img: Image, path: str, block: str = "schedule"):
    """One scheduling axis, checked: a DBC signal, ascending breakpoints, the reciprocals
    recomputed and compared (an edited table is refused, not run)."""
    # deferred: bus.codec parses the DBC with cantools (as in _check_signals)
    from finhil.bus.codec import signal_layout

    w = f"{block}.{name}"
    if not isinstance(node, dict):
        raise ImageError(f"{path}: {w} must be an object")
    msg, sig = _text(node, "message", w, path), _text(node, "signal", w, path)
    layout = signal_layout(msg, sig)
    if layout is None:
        raise ImageError(f"{path}: {w} names {msg}.{sig}, not a signal of the CAN database")
    raw_b = node.get("breaks")
    if not isinstance(raw_b, list) or not 1 <= len(raw_b) <= 64:
        raise ImageError(f"{path}: {w}.breaks must list 1 to 64 breakpoints")
    breaks = _int_vector(raw_b, len(raw_b), f"{w}.breaks", path, layout.raw_min,
                         layout.raw_max)
    if any(b >= c for b, c in itertools.pairwise(breaks)):
        raise ImageError(f"{path}: {w}.breaks must be strictly ascending")
    recip = tuple(reciprocal(c - b) for b, c in itertools.pairwise(breaks))
    if node.get("recip") != list(recip):
        raise ImageError(f"{path}: {w}.recip does not match its breakpoints")
    hyst = _int_vector([node.get("hysteresis")], 1, f"{w}.hysteresis", path, 0,
                       layout.raw_max - layout.raw_min)[0]
    return Axis(msg, sig, breaks, recip, hyst)


def _schedule(node, img: Image, path: str) -> Schedule:
    """The schedule block: axes, every set's shapes and int32 coefficients, and the proved
    accumulator bound over the elementwise largest coefficient of all sets (which bounds every
    blend of them as well, `firmware_sim.schedule`)."""
    if not isinstance(node, dict):
        raise ImageError(f"{path}: schedule must be an object")
    mode = node.get("mode")
    if mode not in MODES:
        raise ImageError(f"{path}: schedule.mode must be one of {', '.join(MODES)}")
    speed = _axis(node.get("speed"), "speed", img, path)
    rate = _axis(node.get("rate"), "rate", img, path)
    raw_sets = node.get("sets")
    n = len(speed.breaks) * len(rate.breaks)
    if not isinstance(raw_sets, list) or len(raw_sets) != n:
        raise ImageError(f"{path}: schedule.sets must hold {n} gain sets (one per grid node)")
    sets = []
    for k, s in enumerate(raw_sets):
        if not isinstance(s, dict):
            raise ImageError(f"{path}: schedule.sets[{k}] must be an object")
        w = f"schedule.sets[{k}]"
        sets.append((_int_matrix(s.get("A"), N_STATES, N_STATES, f"{w}.A", path),
                     _int_matrix(s.get("B"), N_STATES, N_IN, f"{w}.B", path),
                     _int_matrix(s.get("C"), N_FINS, N_STATES, f"{w}.C", path),
                     _int_matrix(s.get("D"), N_FINS, N_IN, f"{w}.D", path)))
    default = _int_vector([node.get("default_set")], 1, "schedule.default_set", path, 0,
                          n - 1)[0]
    if sets[default] != (img.A, img.B, img.C, img.D):
        raise ImageError(f"{path}: schedule.default_set is not the image's compensator")
    for m, shifts in ((0, img.sB), (2, img.sD)):
        for i, s in enumerate(shifts):
            arow = [max(abs(st[m][i][j]) for st in sets) for j in range(len(sets[0][m][i]))]
            brow = [max(abs(st[m + 1][i][j]) for st in sets) for j in range(N_IN)]
            bound = 2**31 * sum(arow) + 2**s * sum(b * e for b, e in zip(brow, img.emax,
                                                                          strict=True))
            if bound >= 2**63:
                raise ImageError(f"{path}: the gain sets break the int64 accumulator bound "
                                 f"(row {i}: 2^{bound.bit_length() - 1} ≥ 2^63)")
    points = node.get("points", [])
    if not isinstance(points, list) or len(points) != n or not all(
            isinstance(p, dict) for p in points):
        raise ImageError(f"{path}: schedule.points must describe each of the {n} sets")
    return Schedule(mode, speed, rate, tuple(sets), default, tuple(points))


def load(path: str | Path) -> Image:
    """Read (bounded: `datafiles.read`), verify and unpack an image file."""
    p = Path(path)
    raw, _data = read_json(p, "firmware image", ImageError, max_bytes=MAX_FILE_BYTES,
                           missing=f"{p}: no such image file")
    return from_dict(raw, str(p))


def _feedforward(node, img: Image, path: str) -> FeedforwardTable:
    """The image's `feedforward` block (`firmware_sim.feedforward`) checked against the image:
    axes on DBC signals with their reciprocals, a commanded axis only on the first output's
    signal, one offset per node and fin within the fin's limit, a slew fraction."""
    if not isinstance(node, dict):
        raise ImageError(f"{path}: feedforward must be an object")
    unknown = set(node) - {"speed", *FIN_ORDER, "slew_fraction", "note"}
    if unknown:
        raise ImageError(f"{path}: feedforward has unknown key(s) {', '.join(sorted(unknown))}")
    speed = _axis(node.get("speed"), "speed", img, path, "feedforward")
    first = img.outputs[0]
    axes, sources, tables = [], [], []
    for f, lim in zip(FIN_ORDER, img.cmd_limit, strict=True):
        fn = node.get(f)
        if not isinstance(fn, dict):
            raise ImageError(f"{path}: feedforward.{f} must be an object")
        ax = _axis(fn.get("axis"), f"{f}.axis", img, path, "feedforward")
        src = fn.get("source")
        if src not in FEEDFORWARD_SOURCES:
            raise ImageError(f"{path}: feedforward.{f}.source must be one of "
                             f"{', '.join(FEEDFORWARD_SOURCES)}")
        if src == "command" and (ax.message, ax.signal) != (first.message, first.signal):
            raise ImageError(f"{path}: feedforward.{f} reads the command: its axis must be the "
                             f"first output's signal {first.message}.{first.signal}")
        n = len(speed.breaks) * len(ax.breaks)
        tables.append(_int_vector(fn.get("counts"), n, f"feedforward.{f}.counts", path, -lim,
                                  lim))
        axes.append(ax)
        sources.append(src)
    frac = _int_vector([node.get("slew_fraction")], 1, "feedforward.slew_fraction", path, 1,
                       1024)[0]
    return FeedforwardTable(speed, tuple(axes), tuple(sources), tuple(tables),
                            tuple(max(1, s // frac) for s in img.slew))


PITCH_LOOP_KEYS = {"fin", "message", "signal", "gain_rad_per_rad", "trim_counts", "mult", "shift",
                   "reference", "reference_tau_s", "reference_weight"}
PITCH_REFERENCE_KEYS = {"output", "rad_per_unit", "trim_counts", "mult", "shift"}
MAX_PITCH_GAIN = 20.0  # rad/rad: the design's bound (tools.design.point.MAX_PITCH_GAIN)
MAX_PITCH_REFERENCE = 10.0  # rad of θ_ref per SI unit of a command (the steady pitch: ~0.07)


def _pitch_loop(node, img: Image, path: str) -> PitchLoop:
    """The image's `pitch_loop` block (`firmware_sim.pitch_loop`) checked: the stern on the
    attitude sensor's θ, a finite gain, the trim within the signal's range, and the integer gain
    recomputed from the gain, the DBC's scale and Q(cmd) (an edited block is refused)."""
    # deferred: bus.codec parses the DBC with cantools (as in _check_signals)
    from finhil.bus.codec import signal_layout

    if not isinstance(node, dict):
        raise ImageError(f"{path}: pitch_loop must be an object")
    unknown = set(node) - PITCH_LOOP_KEYS
    if unknown:
        raise ImageError(f"{path}: pitch_loop has unknown key(s) {', '.join(sorted(unknown))}")
    if node.get("fin") != "stern":
        raise ImageError(f"{path}: pitch_loop.fin must be \"stern\", got {node.get('fin')!r}")
    want = OUTPUT_SIGNALS["theta"]
    if (node.get("message"), node.get("signal")) != want:
        raise ImageError(f"{path}: pitch_loop must read {'.'.join(want)}, got "
                         f"{node.get('message')}.{node.get('signal')}")
    k = node.get("gain_rad_per_rad")
    if isinstance(k, bool) or not isinstance(k, int | float) or not math.isfinite(k) or not (
            0 < abs(k) <= MAX_PITCH_GAIN):
        raise ImageError(f"{path}: pitch_loop.gain_rad_per_rad must be a number with 0 < |k| ≤ "
                         f"{MAX_PITCH_GAIN:g}, got {k!r}")
    sig = signal_layout(*want)
    trim = _int_vector([node.get("trim_counts")], 1, "pitch_loop.trim_counts", path,
                       sig.raw_min, sig.raw_max)[0]
    mult, shift = integer_gain(float(k), sig.scale, img.qcmd)
    got = (node.get("mult"), node.get("shift"))
    if got != (mult, shift):
        raise ImageError(f"{path}: pitch_loop's mult, shift {got} are not its gain's "
                         f"({mult}, {shift}) at Q{img.qcmd} and the DBC's scale {sig.scale:g}")
    tau = node.get("reference_tau_s")
    if tau != REFERENCE_TAU_S or node.get("reference_weight") != reference_weight(img.period_s):
        raise ImageError(f"{path}: pitch_loop.reference_tau_s, reference_weight are "
                         f"{tau!r}, {node.get('reference_weight')!r}; the firmware's lag is "
                         f"{REFERENCE_TAU_S:g} s, weight {reference_weight(img.period_s)} at "
                         f"{img.rate_hz} Hz")
    return PitchLoop(FIN_ORDER.index("stern"), want[0], want[1], float(k), trim, mult, shift,
                     _pitch_reference(node.get("reference"), img, sig.scale, path),
                     reference_weight(img.period_s))


def _pitch_reference(node, img: Image, theta_lsb: float, path: str
                     ) -> tuple[tuple[int, int, int], ...]:
    """`pitch_loop.reference`: per controlled output, in the image's order, its trim in raw
    counts (the design point's) and θ_ref's integer ratio, recomputed from rad_per_unit and the
    DBC's scales."""
    # deferred: bus.codec parses the DBC with cantools (as in _check_signals)
    from finhil.bus.codec import signal_layout

    w = "pitch_loop.reference"
    if not isinstance(node, list) or len(node) != len(img.outputs):
        raise ImageError(f"{path}: {w} must be a list of {len(img.outputs)} objects, one per "
                         "controlled output")
    out = []
    for j, (r, o) in enumerate(zip(node, img.outputs, strict=True)):
        if not isinstance(r, dict) or set(r) != PITCH_REFERENCE_KEYS or r["output"] != o.name:
            raise ImageError(f"{path}: {w}[{j}] must be {{{', '.join(sorted(PITCH_REFERENCE_KEYS))}"
                             f"}} for the output {o.name}")
        m = r["rad_per_unit"]
        if isinstance(m, bool) or not isinstance(m, int | float) or not math.isfinite(m) or abs(
                m) > MAX_PITCH_REFERENCE:
            raise ImageError(f"{path}: {w}[{j}].rad_per_unit must be a number within "
                             f"±{MAX_PITCH_REFERENCE:g}, got {m!r}")
        lay = signal_layout(o.message, o.signal)
        trim = round(img.design_point.trim_outputs[o.name] / lay.scale)
        mult, shift = integer_gain(float(m), lay.scale / theta_lsb, 0)
        if (r["trim_counts"], r["mult"], r["shift"]) != (trim, mult, shift):
            raise ImageError(f"{path}: {w}[{j}]'s trim_counts, mult, shift are not the design "
                             f"point's trim and its rad_per_unit ({trim}, {mult}, {shift})")
        out.append((trim, mult, shift))
    return tuple(out)
