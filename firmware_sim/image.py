"""The firmware image: what is flashed on the fin-controller MCU, as a JSON file with a CRC-32.

An image holds the format version, the control rate, the Q formats, the integer coefficient
arrays of the compensator (12 states) and the integrator rows (2 fin commands), the design point
(trim fins and outputs), fin limits and slew limits in counts, the output scaling, the design's
hash, the float reference of the same discrete compensator, and a CRC-32 (zlib's, the IEEE 802.3
polynomial) over the canonical JSON of everything else. `load` refuses an image with a wrong CRC,
an unknown format or version, or inconsistent shapes, with a message that names the file.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass
from pathlib import Path

FORMAT = "finhil-fw-image"
VERSION = 1
N_STATES = 12
N_IN = 2
N_FINS = 2
FIN_ORDER = ("stern", "rudder")
REQUIRED_FIELDS = (("controller",), ("design", "sha256"), ("design", "vehicle", "name"),
                   ("design_point", "trim_fins_rad"), ("design_point", "trim_outputs"),
                   ("scaling", "Sy"), ("scaling", "outputs"), ("float_reference",), ("io",))


class ImageError(ValueError):
    """An image that must not be run; the message names the file and what is wrong."""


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


def from_dict(raw: dict, path: str = "<image>") -> Image:
    """Verify and unpack an image; raises ImageError with the reason."""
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
    try:
        q = raw["q"]
        comp = raw["compensator"]
        fins = raw["fins"]
        qv = lambda name, n: _int_vector(q[name], n, f"q.{name}", path, 0, 62)  # noqa: E731
        img = Image(
            path=path, raw=raw,
            rate_hz=_int_vector([raw["rate_hz"]], 1, "rate_hz", path, 1, 10_000)[0],
            period_us=_int_vector([raw["period_us"]], 1, "period_us", path, 100, 10_000_000)[0],
            update=comp["update"],
            qx=_int_vector([q["x"]], 1, "q.x", path, 0, 31)[0],
            qe=_int_vector([q["e"]], 1, "q.e", path, 0, 31)[0],
            qcmd=_int_vector([q["cmd"]], 1, "q.cmd", path, 0, 31)[0],
            qout=_int_vector([q["out"]], 1, "q.out", path, 0, 31)[0],
            qA=qv("A", N_STATES), qB=qv("B", N_STATES), qC=qv("C", N_FINS), qD=qv("D", N_FINS),
            A=_int_matrix(comp["A"], N_STATES, N_STATES, "compensator.A", path),
            B=_int_matrix(comp["B"], N_STATES, N_IN, "compensator.B", path),
            C=_int_matrix(comp["C"], N_FINS, N_STATES, "compensator.C", path),
            D=_int_matrix(comp["D"], N_FINS, N_IN, "compensator.D", path),
            emax=_int_vector(raw["error_limit_counts"], N_IN, "error_limit_counts", path, 1,
                             2**31 - 1),
            cmd_limit=_int_vector([fins[f]["limit_counts"] for f in FIN_ORDER], N_FINS,
                                  "fins.*.limit_counts", path, 1, 2**31 - 1),
            slew=_int_vector([fins[f]["slew_counts"] for f in FIN_ORDER], N_FINS,
                             "fins.*.slew_counts", path, 1, 2**31 - 1),
            trim_cmd=_int_vector([fins[f]["trim_counts"] for f in FIN_ORDER], N_FINS,
                                 "fins.*.trim_counts", path, -(2**31 - 1), 2**31 - 1),
        )
    except (KeyError, TypeError) as exc:
        raise ImageError(f"{path}: missing or malformed field {exc}") from None
    if img.update not in ("delta", "shift"):
        raise ImageError(f"{path}: compensator.update must be 'delta' or 'shift'")
    if min(img.sB + img.sD) < 0 or min(img.shift_C) < 0 or img.qout > img.qcmd:
        raise ImageError(f"{path}: inconsistent Q formats (a negative shift)")
    if min(img.qA) < 1 or min(img.shift_C) < 1 or img.qout >= img.qcmd:
        raise ImageError(f"{path}: inconsistent Q formats (a rounding shift below 1: the "
                         "round-half-up rule needs s ≥ 1)")
    for arow, brow, s in [*zip(img.A, img.B, img.sB, strict=True),
                          *zip(img.C, img.D, img.sD, strict=True)]:
        bound = 2**31 * sum(abs(a) for a in arow) + 2**s * sum(
            abs(b) * e for b, e in zip(brow, img.emax, strict=True))
        if bound >= 2**63:
            raise ImageError(f"{path}: the coefficients break the int64 accumulator bound "
                             f"(2^{bound.bit_length() - 1} ≥ 2^63)")
    if any(abs(t) > lim for t, lim in zip(img.trim_cmd, img.cmd_limit, strict=True)):
        raise ImageError(f"{path}: a trim fin angle is beyond its limit")
    return img


def load(path: str | Path) -> Image:
    """Read, verify and unpack an image file."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ImageError(f"{p}: no such image file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ImageError(f"{p}: cannot read ({exc})") from None
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ImageError(f"{p}: not JSON ({exc})") from None
    return from_dict(raw, str(p))
