"""From a design file to a sealed firmware image, its build report and its measured fidelity:
what `finhil firmware build` and `finhil run` call."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from pathlib import Path

from finhil.datafiles.read import read_json
from finhil.firmware_sim.image import (
    FIN_ORDER,
    MAX_PITCH_GAIN,
    MAX_PITCH_REFERENCE,
    N_IN,
    N_STATES,
    from_dict,
)
from finhil.plant.vehicle import Vehicle, VehicleError
from finhil.plant.vehicle import find as find_vehicle
from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.design.controllers import CONTROLLER_OUTPUTS
from finhil.tools.errors import UsageError
from finhil.tools.firmware.build import DEFAULT_RATE_HZ, build_image
from finhil.tools.firmware.fidelity import closed_loop, open_loop

REQUIRED = ("controller", "vehicle", "design_point", "A", "B", "C", "H", "G", "Sy", "outputs")
# what else design.json holds (tools.design.point.Design.artifact): read by people, not the build
OPTIONAL = ("output_units", "inputs", "states", "L", "mu", "q", "crossover_rad_s",
            "finhil_version", "integrator_noise", "filter_noise", "pitch_loop")
MAX_FILE_BYTES = 16 * 2**20  # a design.json is ~15 KB
# the matrices' shapes in states n (the image's 12) and outputs m (its 2)
SHAPES = {"A": ("n", "n"), "B": ("n", "m"), "C": ("m", "n"), "H": ("n", "m"), "G": ("m", "n"),
          "L": ("n", "m")}


def read_design(path: str) -> tuple[dict, bytes]:
    """A design artifact, checked whole (`check_design`), and its bytes (for the hash)."""
    p = Path(path)
    art, data = read_json(p, "design", UsageError, max_bytes=MAX_FILE_BYTES,
                          missing=f"{p}: no such design file (make one with `finhil design`)")
    missing = [k for k in REQUIRED if not isinstance(art, dict) or k not in art]
    if missing:
        raise UsageError(f"{p}: not a design artifact, missing {', '.join(missing)}")
    check_design(art, str(p))
    return art, data


def _finite(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)


def _check_design_point(dp, outs: tuple[str, ...], fail: Callable[[str, str], UsageError],
                        ) -> None:
    """`design_point`: a positive speed, the trim fins and outputs as finite numbers."""
    if not isinstance(dp, dict):
        raise fail("design_point", "must be an object")
    if not _finite(dp.get("speed_mps")) or dp["speed_mps"] <= 0:
        raise fail("design_point.speed_mps", f"must be a positive number, got "
                                             f"{str(dp.get('speed_mps'))[:40]}")
    for key, names in (("trim_fins", [f"{f}_rad" for f in ("stern", "sail", "rudder")]),
                       ("trim_outputs", list(outs))):
        t = dp.get(key)
        if not isinstance(t, dict) or not all(_finite(t.get(n)) for n in names):
            raise fail(f"design_point.{key}", f"must give {', '.join(names)} as finite numbers")


def check_design(art: dict, path: str) -> None:
    """Every field the image builder reads, with its type, shape and range; unknown keys refused
    (a design.json edited by hand fails here in one line, not inside the build)."""
    def fail(key: str, what: str) -> UsageError:
        return UsageError(f"{path}: [{key}] {what}")

    unknown = sorted(set(art) - set(REQUIRED) - set(OPTIONAL))
    if unknown:
        raise fail("top level", f"unknown key(s): {', '.join(unknown)}")
    ctl = art["controller"]
    if not isinstance(ctl, str) or ctl not in CONTROLLER_OUTPUTS:
        raise fail("controller", f"must be one of {', '.join(CONTROLLER_OUTPUTS)}, got "
                                 f"{repr(ctl)[:40]}")
    outs = CONTROLLER_OUTPUTS[ctl]
    if art["outputs"] != list(outs):
        raise fail("outputs", f"the {ctl} controller's are {list(outs)}, got "
                              f"{str(art['outputs'])[:60]}")
    veh = art["vehicle"]
    if not isinstance(veh, dict) or not all(isinstance(veh.get(k), str) and veh.get(k)
                                            for k in ("name", "sha256")) or not isinstance(
            veh.get("path"), str | None) or set(veh) - {"name", "sha256", "path"}:
        raise fail("vehicle", "must be {name, sha256, path} (strings)")
    _check_design_point(art["design_point"], outs, fail)
    size = {"n": N_STATES, "m": N_IN}
    for name, (r, c) in SHAPES.items():
        M = art.get(name, [[0.0] * size[c]] * size[r])
        if not isinstance(M, list) or len(M) != size[r] or not all(
                isinstance(row, list) and len(row) == size[c] and all(map(_finite, row))
                for row in M):
            raise fail(name, f"must be a {size[r]}×{size[c]} matrix of finite numbers")
    Sy = art["Sy"]
    if not isinstance(Sy, list) or len(Sy) != N_IN or not all(
            _finite(v) and v > 0 for v in Sy):
        raise fail("Sy", f"must be {N_IN} finite positive numbers, got {str(Sy)[:60]}")
    for k in ("mu", "q", "crossover_rad_s"):
        if k in art and not (_finite(art[k]) and art[k] > 0):
            raise fail(k, f"must be a positive number, got {str(art[k])[:40]}")
    _check_filter_noise(art, fail)
    _check_pitch_loop(art, fail)
    for k in ("output_units", "inputs", "states", "finhil_version"):
        v = art.get(k, [])
        if not (isinstance(v, str) if k == "finhil_version" else isinstance(v, list) and all(
                isinstance(x, str) for x in v)):
            raise fail(k, "must be a string" if k == "finhil_version" else
                       "must be a list of names")


def _check_filter_noise(art: dict, fail: Callable[[str, str], UsageError]) -> None:
    """`integrator_noise` (σ per fin, ≥ 0) and `filter_noise` (Γ, n rows) come together."""
    if ("integrator_noise" in art) != ("filter_noise" in art):
        raise fail("filter_noise", "integrator_noise and filter_noise come together")
    if "integrator_noise" not in art:
        return
    v = art["integrator_noise"]
    if not isinstance(v, list) or len(v) != N_IN or not all(_finite(x) and x >= 0 for x in v):
        raise fail("integrator_noise", f"must be {N_IN} finite numbers ≥ 0, got {str(v)[:60]}")
    M = art["filter_noise"]
    if not isinstance(M, list) or len(M) != N_STATES or not all(
            isinstance(row, list) and len(row) == len(M[0]) >= N_IN and all(map(_finite, row))
            for row in M):
        raise fail("filter_noise", f"must be a {N_STATES}×k matrix (k ≥ {N_IN}) of finite "
                                   "numbers")


def _check_pitch_loop(art: dict, fail: Callable[[str, str], UsageError]) -> None:
    """`pitch_loop` (the stern on θ, `tools.design.point.PITCH_GAIN`): a finite gain and trim,
    and A's stern-lag row closing it (gain·A[stern_act][stern_cmd] at θ): the loop the design
    was made with is the loop the image gets."""
    if "pitch_loop" not in art:
        return
    pl = art["pitch_loop"]
    keys = {"fin", "state", "gain_rad_per_rad", "trim_rad", "reference_rad_per_output"}
    if not isinstance(pl, dict) or set(pl) != keys or pl["fin"] != "stern" \
            or pl["state"] != "theta":
        raise fail("pitch_loop", "must be {fin: \"stern\", state: \"theta\", gain_rad_per_rad, "
                                 "trim_rad, reference_rad_per_output}")
    k, t, m = pl["gain_rad_per_rad"], pl["trim_rad"], pl["reference_rad_per_output"]
    if not (_finite(k) and 0 < abs(k) <= MAX_PITCH_GAIN and _finite(t) and abs(t) < 1.0):
        raise fail("pitch_loop", f"needs 0 < |gain_rad_per_rad| ≤ {MAX_PITCH_GAIN:g} and a trim "
                                 f"|θ| < 1 rad, got {str(k)[:20]}, {str(t)[:20]}")
    if not (isinstance(m, list) and len(m) == N_IN and all(
            _finite(v) and abs(v) <= MAX_PITCH_REFERENCE for v in m)):
        raise fail("pitch_loop.reference_rad_per_output",
                   f"must be {N_IN} numbers within ±{MAX_PITCH_REFERENCE:g}, got {str(m)[:60]}")
    A = art["A"]
    row = FIN_ORDER.index("stern") + 8  # the stern lag's state (lqg_ltr.AUG_STATES)
    want = k * A[row][row + 2]
    if not math.isclose(A[row][7], want, rel_tol=1e-9):
        raise fail("pitch_loop", f"A[{row}][7] is {A[row][7]:.6g}, the loop's gain × A[{row}]"
                                 f"[{row + 2}] is {want:.6g}: A does not close this pitch loop")


def design_vehicle(art: dict, design_path: str, vehicle: str | None = None) -> Vehicle:
    """The vehicle file a design was made for: `vehicle` (name or path) when given, else the
    path the design names, else the shipped vehicle of its name — whichever it is, its bytes
    must hash to the design's sha256 (a changed file is refused, not silently built)."""
    want = art["vehicle"]
    if vehicle is not None:
        seen = load_vehicle(vehicle)
    else:
        try:
            seen = find_vehicle(want.get("name"), want.get("sha256"), want.get("path"))
        except VehicleError as exc:
            raise UsageError(f"{design_path}: {exc}; name its file with --vehicle") from None
    if seen.sha256 == want.get("sha256"):
        return seen
    raise UsageError(f"{design_path}: designed for another version of vehicle "
                     f"{want.get('name')!r} (file hash differs from {seen.path}); run "
                     "`finhil design` again")


def build(design_path: str, rate_hz: int = DEFAULT_RATE_HZ,
          vehicle: str | None = None,
          design: tuple[dict, bytes] | None = None) -> tuple[dict, dict, dict]:
    """Image, build report and fidelity for a design file (its vehicle: see design_vehicle);
    `design` is the file as `read_design` returned it, when the caller has read it already."""
    art, data = design if design is not None else read_design(design_path)
    vehicle = design_vehicle(art, design_path, vehicle)
    fins = {f: {"max_deflection_rad": vehicle.fins[f].max_deflection_rad,
                "rate_limit_rad_s": vehicle.fins[f].rate_limit_rad_s} for f in FIN_ORDER}
    image, report = build_image(art, hashlib.sha256(data).hexdigest(), rate_hz, fins)

    img = from_dict(image, "<new image>")
    fidelity = {"open_loop": open_loop(img), "closed_loop": closed_loop(img, art)}
    return image, report, fidelity
