"""From a design file to a sealed firmware image, its build report and its measured fidelity:
what `finhil firmware build` and `finhil run` call."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from finhil.firmware_sim.image import FIN_ORDER
from finhil.plant.vehicle import Vehicle, VehicleError
from finhil.plant.vehicle import find as find_vehicle
from finhil.plant.vehicle import load as load_vehicle
from finhil.tools.errors import UsageError
from finhil.tools.firmware.build import DEFAULT_RATE_HZ, build_image
from finhil.tools.firmware.fidelity import closed_loop, open_loop

REQUIRED = ("controller", "vehicle", "design_point", "A", "B", "C", "H", "G", "Sy", "outputs")


def read_design(path: str) -> tuple[dict, bytes]:
    """A design artifact and its bytes (for the hash), with clear errors."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise UsageError(f"{p}: no such design file (make one with `finhil design`)") from None
    except OSError as exc:
        raise UsageError(f"{p}: cannot read ({exc.strerror})") from None
    try:
        art = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"{p}: not a design.json ({exc})") from None
    missing = [k for k in REQUIRED if not isinstance(art, dict) or k not in art]
    if missing:
        raise UsageError(f"{p}: not a design artifact, missing {', '.join(missing)}")
    return art, data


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
          vehicle: str | None = None) -> tuple[dict, dict, dict]:
    """Image, build report and fidelity for a design file (its vehicle: see design_vehicle)."""
    art, data = read_design(design_path)
    vehicle = design_vehicle(art, design_path, vehicle)
    fins = {f: {"max_deflection_rad": vehicle.fins[f].max_deflection_rad,
                "rate_limit_rad_s": vehicle.fins[f].rate_limit_rad_s} for f in FIN_ORDER}
    image, report = build_image(art, hashlib.sha256(data).hexdigest(), rate_hz, fins)
    from finhil.firmware_sim.image import from_dict

    img = from_dict(image, "<new image>")
    fidelity = {"open_loop": open_loop(img), "closed_loop": closed_loop(img, art)}
    return image, report, fidelity
