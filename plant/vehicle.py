"""Vehicle files: TOML, one per vehicle, loaded and validated into a `Vehicle`.

A vehicle file is the one place a vehicle's facts live: geometry, mass properties, every
hydrodynamic coefficient by its Gertler–Hagen name (see `finhil.plant.coefficients`), the propulsion
model, the cross-flow hull profile, the fins and their servos, the sensors and the nominal design
point. Loading checks everything and raises `VehicleError` with the file, the key and what is
wrong; nothing is guessed or defaulted silently.
"""

from __future__ import annotations

import hashlib
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from finhil.datafiles.read import is_file, read_toml
from finhil.datafiles.shipped import shipped_file
from finhil.defaults import VEHICLE as DEFAULT_VEHICLE
from finhil.plant.coefficients import NAMES

VEHICLE_DIR = Path(__file__).parent / "vehicles"
FIN_NAMES = ("stern", "sail", "rudder")  # design-input order of the thesis (Table 2-2)
SENSOR_NAMES = ("p", "q", "r", "phi", "theta", "psi", "psidot", "depth", "depth_rate",
                "u", "v", "w")
PROPULSION_MODELS = ("npsauv2", "gertler-hagen")
KNOT = 1852.0 / 3600.0  # m/s
MAX_FILE_BYTES = 2**20  # a vehicle file is ~10 KB


class VehicleError(ValueError):
    """A vehicle file that cannot be used; the message names the file, the key and the fault."""


@dataclass(frozen=True)
class Fin:
    """One control surface and its servo (the truth model and the design model's lag)."""

    max_deflection_rad: float
    rate_limit_rad_s: float
    natural_frequency_rad_s: float
    damping_ratio: float
    time_constant_s: float  # first-order lag used by the design model (thesis 4.1)


@dataclass(frozen=True)
class Sensor:
    """Error model of one measured channel (all off by default)."""

    noise_std: float = 0.0
    bias: float = 0.0
    resolution: float = 0.0


@dataclass(frozen=True)
class Propulsion:
    """Axial propulsion minus resistance and the propeller factor ε; see `plant.propulsion`."""

    model: str
    params: dict[str, float]
    max_rps: float


@dataclass(frozen=True)
class Crossflow:
    """Hull stations for the cross-flow drag strip integral (thesis Y_CRFL, Z_CRFL, ...)."""

    cdy: float
    cdz: float
    x_m: tuple[float, ...]
    height_m: tuple[float, ...]
    breadth_m: tuple[float, ...]


@dataclass(frozen=True)
class Vehicle:
    """Everything the plant needs to know about one vehicle, in SI units."""

    name: str
    description: str
    source: str
    citation: str
    path: str
    sha256: str
    rho: float
    g: float
    length: float
    mass: float
    weight: float
    buoyancy: float
    cg: tuple[float, float, float]
    cb: tuple[float, float, float]
    Ix: float
    Iy: float
    Iz: float
    Ixy: float
    Iyz: float
    Ixz: float
    coefficients: dict[str, float]
    propulsion: Propulsion
    crossflow: Crossflow
    fins: dict[str, Fin]
    sensors: dict[str, Sensor]
    design_speed_kn: float
    design_rudder_deg: float
    notes: dict[str, str] = field(default_factory=dict)

    @property
    def design_speed_mps(self) -> float:
        """The nominal straight-ahead speed in m/s."""
        return self.design_speed_kn * KNOT


# ----------------------------------------------------------------------------------- loading


def resolve(name_or_path: str | None) -> Path:
    """Map a vehicle name (a file in plant/vehicles) or a path to an existing file (None: the
    default vehicle; an empty name is refused, not taken for the default)."""
    return shipped_file(DEFAULT_VEHICLE if name_or_path is None else name_or_path, VEHICLE_DIR,
                        "vehicle", VehicleError)


def load(name_or_path: str | None = None) -> Vehicle:
    """Load and validate a vehicle by name or path; raises VehicleError on any fault."""
    path = resolve(name_or_path)
    data, raw = read_toml(path, "vehicle", VehicleError, max_bytes=MAX_FILE_BYTES)
    return from_dict(data, path=str(path), sha256=hashlib.sha256(raw).hexdigest())


def find(name: str, sha256: str, path: str | None = None) -> Vehicle:
    """The vehicle file a design or image recorded as (name, sha256, path): the file at `path`
    when it still has that hash, else the shipped vehicle of that name. When neither has the
    hash, the last one that loaded (the caller refuses or accepts the difference); VehicleError
    when neither loads."""
    found = None
    for cand in (path, name):
        if not cand or (cand == path and not is_file(cand)):
            continue
        try:
            found = load(cand)
        except VehicleError:
            continue
        if found.sha256 == sha256:
            return found
    if found is None:
        raise VehicleError(f"vehicle {name!r} is neither at {path} nor shipped")
    return found


class _Reader:
    """Pulls typed values out of nested tables, naming the file and dotted key on any fault."""

    def __init__(self, path: str) -> None:
        self.path = path

    def fail(self, key: str, what: str) -> VehicleError:
        return VehicleError(f"{self.path}: [{key}] {what}")

    def table(self, data: dict, key: str, allowed: set[str], required: set[str]) -> dict:
        """Check a table's keys: unknown ones and missing ones are both errors."""
        if not isinstance(data, dict):
            raise self.fail(key, f"must be a table, got {type(data).__name__}")
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise self.fail(key, f"unknown key(s): {', '.join(unknown)}")
        missing = sorted(required - set(data))
        if missing:
            raise self.fail(key, f"missing key(s): {', '.join(missing)}")
        return data

    def sub(self, data: dict, key: str, name: str) -> Any:
        if name not in data:
            raise self.fail(key, f"missing key {name!r}")
        return data[name]

    def number(
        self, data: dict, key: str, name: str, *, positive: bool = False, nonneg: bool = False
    ) -> float:
        value = self.sub(data, key, name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(f"{key}.{name}", f"must be a number, got {type(value).__name__}")
        try:
            value = float(value)
        except OverflowError:
            raise self.fail(f"{key}.{name}", "is too large for a float") from None
        if not math.isfinite(value):
            raise self.fail(f"{key}.{name}", f"must be finite, got {value}")
        if abs(value) > MAX_MAGNITUDE:
            raise self.fail(f"{key}.{name}", f"must be within ±{MAX_MAGNITUDE:g}, got {value:g}"
                            " (no boat's fact is that large)")
        if positive and value <= 0:
            raise self.fail(f"{key}.{name}", f"must be positive, got {value}")
        if nonneg and value < 0:
            raise self.fail(f"{key}.{name}", f"must not be negative, got {value}")
        return value

    def string(self, data: dict, key: str, name: str) -> str:
        value = self.sub(data, key, name)
        if not isinstance(value, str):
            raise self.fail(f"{key}.{name}", f"must be a string, got {type(value).__name__}")
        return value

    def vector(self, data: dict, key: str, name: str, n: int | None = None) -> tuple[float, ...]:
        value = self.sub(data, key, name)
        if not isinstance(value, list) or (n is not None and len(value) != n):
            size = f" of {n} numbers" if n is not None else " of numbers"
            raise self.fail(f"{key}.{name}", f"must be a list{size}, got {value!r}")
        out = []
        for i, v in enumerate(value):
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                    abs(v) <= MAX_MAGNITUDE):
                raise self.fail(f"{key}.{name}[{i}]", "must be a finite number within "
                                f"±{MAX_MAGNITUDE:g}, got {str(v)[:40]}")
            out.append(float(v))
        return tuple(out)


MAX_MAGNITUDE = 1e12  # beyond any boat's mass (kg), weight (N) or inertia (kg m^2)
MAX_LENGTH_M = 1000.0

_TOP = {"vehicle", "environment", "body", "coefficients", "propulsion", "crossflow", "fins",
        "sensors", "design_point", "notes"}
_PROP_PARAMS = {
    "npsauv2": {"cd0", "eta_per_rad_s", "thrust_coeff"},
    "gertler-hagen": {"a", "b", "c", "speed_per_rps"},
}
_FIN_KEYS = {"max_deflection_deg", "rate_limit_deg_s", "natural_frequency_rad_s", "damping_ratio",
             "time_constant_s"}
_SENSOR_KEYS = {"noise_std", "bias", "resolution"}


def from_dict(data: dict, path: str = "<dict>", sha256: str = "") -> Vehicle:
    """Validate a parsed vehicle file; every fault names the file and key."""
    r = _Reader(path)
    r.table(data, "top level", _TOP, _TOP - {"notes", "sensors"})

    meta = r.table(data["vehicle"], "vehicle", {"name", "description", "source", "citation",
                                                 "units"},
                   {"name", "source", "citation", "units"})
    units = r.string(meta, "vehicle", "units")
    if units != "SI":
        raise r.fail("vehicle.units", f"must be \"SI\" (convert at the edge), got {units!r}")

    env = r.table(data["environment"], "environment", {"water_density_kg_m3", "gravity_m_s2"},
                  {"water_density_kg_m3", "gravity_m_s2"})
    body_keys = {"length_m", "mass_kg", "weight_n", "buoyancy_n", "cg_m", "cb_m", "inertia_kg_m2"}
    body = r.table(data["body"], "body", body_keys, body_keys)
    inertia = r.table(body["inertia_kg_m2"], "body.inertia_kg_m2",
                      {"Ix", "Iy", "Iz", "Ixy", "Iyz", "Ixz"},
                      {"Ix", "Iy", "Iz", "Ixy", "Iyz", "Ixz"})

    coeffs_raw = r.table(data["coefficients"], "coefficients", set(NAMES), set(NAMES))
    coefficients = {n: r.number(coeffs_raw, "coefficients", n) for n in NAMES}

    prop = data["propulsion"]
    if not isinstance(prop, dict):
        raise r.fail("propulsion", "must be a table")
    model = r.string(prop, "propulsion", "model")
    if model not in _PROP_PARAMS:
        raise r.fail("propulsion.model",
                     f"unknown model {model!r} (known: {', '.join(PROPULSION_MODELS)})")
    params = _PROP_PARAMS[model]
    r.table(prop, "propulsion", params | {"model", "max_rps"}, params | {"model", "max_rps"})
    propulsion = Propulsion(model, {k: r.number(prop, "propulsion", k) for k in sorted(params)},
                            r.number(prop, "propulsion", "max_rps", positive=True))

    cf_keys = {"cdy", "cdz", "x_m", "height_m", "breadth_m"}
    cf = r.table(data["crossflow"], "crossflow", cf_keys, cf_keys)
    xs = r.vector(cf, "crossflow", "x_m")
    if len(xs) < 2 or any(b <= a for a, b in itertools.pairwise(xs)):
        raise r.fail("crossflow.x_m", "must hold at least 2 stations in increasing order")
    hs = r.vector(cf, "crossflow", "height_m", len(xs))
    bs = r.vector(cf, "crossflow", "breadth_m", len(xs))
    if any(v < 0 for v in hs + bs):
        raise r.fail("crossflow", "section heights and breadths must not be negative")
    crossflow = Crossflow(r.number(cf, "crossflow", "cdy", nonneg=True),
                          r.number(cf, "crossflow", "cdz", nonneg=True), xs, hs, bs)

    fins_raw = r.table(data["fins"], "fins", set(FIN_NAMES), set(FIN_NAMES))
    fins = {}
    for name in FIN_NAMES:
        key = f"fins.{name}"
        f = r.table(fins_raw[name], key, _FIN_KEYS, _FIN_KEYS)
        fins[name] = Fin(
            math.radians(r.number(f, key, "max_deflection_deg", positive=True)),
            math.radians(r.number(f, key, "rate_limit_deg_s", positive=True)),
            r.number(f, key, "natural_frequency_rad_s", positive=True),
            r.number(f, key, "damping_ratio", positive=True),
            r.number(f, key, "time_constant_s", positive=True),
        )

    sensors_raw = r.table(data.get("sensors", {}), "sensors", set(SENSOR_NAMES), set())
    sensors = {}
    for name in SENSOR_NAMES:
        key = f"sensors.{name}"
        s = r.table(sensors_raw.get(name, {}), key, _SENSOR_KEYS, set())
        sensors[name] = Sensor(*(r.number(s, key, k, nonneg=(k != "bias")) if k in s else 0.0
                                 for k in ("noise_std", "bias", "resolution")))

    dp = r.table(data["design_point"], "design_point", {"speed_kn", "rudder_deg"},
                 {"speed_kn", "rudder_deg"})
    notes_raw = data.get("notes", {})
    if not isinstance(notes_raw, dict) or not all(isinstance(v, str) for v in notes_raw.values()):
        raise r.fail("notes", "must be a table of strings")

    vehicle = Vehicle(
        name=r.string(meta, "vehicle", "name"),
        description=(r.string(meta, "vehicle", "description") if "description" in meta
                     else ""),
        source=r.string(meta, "vehicle", "source"),
        citation=r.string(meta, "vehicle", "citation"),
        path=path,
        sha256=sha256,
        rho=r.number(env, "environment", "water_density_kg_m3", positive=True),
        g=r.number(env, "environment", "gravity_m_s2", positive=True),
        length=_length(r.number(body, "body", "length_m", positive=True), r),
        mass=r.number(body, "body", "mass_kg", positive=True),
        weight=r.number(body, "body", "weight_n", positive=True),
        buoyancy=r.number(body, "body", "buoyancy_n", positive=True),
        cg=r.vector(body, "body", "cg_m", 3),  # type: ignore[arg-type]
        cb=r.vector(body, "body", "cb_m", 3),  # type: ignore[arg-type]
        Ix=r.number(inertia, "body.inertia_kg_m2", "Ix", positive=True),
        Iy=r.number(inertia, "body.inertia_kg_m2", "Iy", positive=True),
        Iz=r.number(inertia, "body.inertia_kg_m2", "Iz", positive=True),
        Ixy=r.number(inertia, "body.inertia_kg_m2", "Ixy"),
        Iyz=r.number(inertia, "body.inertia_kg_m2", "Iyz"),
        Ixz=r.number(inertia, "body.inertia_kg_m2", "Ixz"),
        coefficients=coefficients,
        propulsion=propulsion,
        crossflow=crossflow,
        fins=fins,
        sensors=sensors,
        design_speed_kn=r.number(dp, "design_point", "speed_kn", positive=True),
        design_rudder_deg=r.number(dp, "design_point", "rudder_deg"),
        notes=dict(notes_raw),
    )
    _check_physics(vehicle, r)
    return vehicle


def mass_matrix(v: Vehicle) -> np.ndarray:
    """The 6×6 rigid-body plus added-mass matrix M of M·[u̇ v̇ ẇ ṗ q̇ ṙ] = F (thesis A.2 LHS)."""
    m = v.mass
    xg, yg, zg = v.cg
    c = v.coefficients
    h = 0.5 * v.rho
    L = v.length
    rb = np.array([
        [m, 0, 0, 0, m * zg, -m * yg],
        [0, m, 0, -m * zg, 0, m * xg],
        [0, 0, m, m * yg, -m * xg, 0],
        [0, -m * zg, m * yg, v.Ix, -v.Ixy, -v.Ixz],
        [m * zg, 0, -m * xg, -v.Ixy, v.Iy, -v.Iyz],
        [-m * yg, m * xg, 0, -v.Ixz, -v.Iyz, v.Iz],
    ], dtype=float)
    added = np.zeros((6, 6))
    added[0, 0] = h * L**3 * c["Xudot"]
    added[1, 1] = h * L**3 * c["Yvdot"]
    added[1, 3] = h * L**4 * c["Ypdot"]
    added[1, 5] = h * L**4 * c["Yrdot"]
    added[2, 2] = h * L**3 * c["Zwdot"]
    added[2, 4] = h * L**4 * c["Zqdot"]
    added[3, 1] = h * L**4 * c["Kvdot"]
    added[3, 3] = h * L**5 * c["Kpdot"]
    added[3, 5] = h * L**5 * c["Krdot"]
    added[4, 2] = h * L**4 * c["Mwdot"]
    added[4, 4] = h * L**5 * c["Mqdot"]
    added[5, 1] = h * L**4 * c["Nvdot"]
    added[5, 3] = h * L**5 * c["Npdot"]
    added[5, 5] = h * L**5 * c["Nrdot"]
    return rb - added


def _check_physics(v: Vehicle, r: _Reader) -> None:
    """Faults no single key shows: a mass matrix that is not positive definite, and the like."""
    M = mass_matrix(v)
    sym = 0.5 * (M + M.T)
    eig = np.linalg.eigvalsh(sym)
    if eig.min() <= 0:
        raise r.fail("body/coefficients",
                     "the rigid-body plus added-mass matrix is not positive definite "
                     f"(smallest eigenvalue of its symmetric part {eig.min():.4g}); check the "
                     "mass, inertia and the *dot coefficients (added masses are negative in "
                     "prime form)")
    inertia = np.array([[v.Ix, -v.Ixy, -v.Ixz], [-v.Ixy, v.Iy, -v.Iyz], [-v.Ixz, -v.Iyz, v.Iz]])
    if np.linalg.eigvalsh(inertia).min() <= 0:
        raise r.fail("body.inertia_kg_m2", "the inertia tensor is not positive definite")
    for name, fin in v.fins.items():
        if fin.max_deflection_rad >= math.pi / 2:
            raise r.fail(f"fins.{name}.max_deflection_deg", "must be below 90 degrees")


def _length(value: float, r) -> float:
    """The hull length, within what a submersible can be."""
    if value > MAX_LENGTH_M:
        raise r.fail("body.length_m", f"must be at most {MAX_LENGTH_M:g} m, got {value:g}")
    return value
