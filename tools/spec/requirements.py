"""Requirements files (TOML): the specification a verdict names, validated into a
`RequirementSet`; every fault is one line naming the file, the requirement and the reason.

    name = "our-boat"
    extends = "thesis"          # optional: the shipped set (or a path), then this file's
    drop = ["2.5-waves"]        # optional, with extends: ids of the base not judged here

    [[requirement]]
    id = "2.5-settling"         # unique; the same id as the base's replaces that one
    title = "..."               # one line
    source = "thesis 2.5"       # where it comes from
    quote = "..."               # the sentence it comes from
    metric = "settling_time_s"  # one of METRICS (finhil.tools.spec.metrics)
    on = ["design", "run"]      # what it judges: the linear design, a nonlinear run, the sea
    unit = "s"                  # the metric's unit (SI); a per-output metric has none
    max = 60.0                  # and/or min; "vehicle" for a fin limit (the vehicle file's)
    band_fraction = 0.05        # parameters the metric takes (settling: its band)
    band_floor = { zdot_m_s = 0.01, ... }

A per-output limit or parameter is a table keyed `<output>_<unit>` (`psidot_rad_s`, `zdot_m_s`,
`r_rad_s`, `theta_rad`): the unit in the key, SI. A requirement `on` a subject nothing measures
yet ("sea") may go without a limit: it is declared, and not judged.

A team brings its own file with `--spec FILE` (finhil design, run, compare, campaign): without
`extends` it replaces the shipped set; with `extends = "thesis"` it keeps it, replacing the
requirements it names again and dropping those in `drop`.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from finhil.datafiles.read import read_toml
from finhil.datafiles.shipped import shipped_file
from finhil.defaults import REQUIREMENTS as DEFAULT
from finhil.tools.errors import UsageError
from finhil.tools.spec.metrics import METRICS, OUTPUT_UNIT_SUFFIX, SUBJECTS

SPEC_DIR = Path(__file__).resolve().parent  # finhil/tools/spec: the shipped sets
_TOP = {"name", "description", "extends", "drop", "requirement"}
#: a metric's parameters (band_floor: per output) → what a value must be, and the test of it
PARAMS = {"band_fraction": ("in (0, 1)", lambda v: 0 < v < 1),
          "band_floor": ("", None),
          "after_s": ("≥ 0 (s)", lambda v: v >= 0),
          "rate_fraction": ("in (0, 1]", lambda v: 0 < v <= 1),
          "band_low_rad_s": ("≥ 0 (rad/s)", lambda v: v >= 0),
          "band_high_rad_s": ("> 0 (rad/s)", lambda v: v > 0)}
_REQ = {"id", "title", "source", "quote", "metric", "on", "unit", "min", "max", *PARAMS}
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
MAX_EXTENDS = 8  # a chain of files extending each other, at most


class SpecError(UsageError):
    """A requirements file that cannot be judged by; the message names file, id and fault."""


Limit = float | str | dict[str, float] | None


@dataclass(frozen=True)
class Requirement:
    """One requirement: what is measured, on what, its limits (SI) and where it comes from."""

    id: str
    metric: str
    on: tuple[str, ...]
    title: str = ""
    source: str = ""
    quote: str = ""
    unit: str | None = None
    min: Limit = None
    max: Limit = None
    params: dict = field(default_factory=dict)  # band_fraction, band_floor, after_s, ...

    def to_dict(self) -> dict:
        """The requirement as the file would write it."""
        d: dict = {"id": self.id, "title": self.title, "source": self.source,
                   "quote": self.quote, "metric": self.metric, "on": list(self.on)}
        for k in ("unit", "min", "max"):
            if getattr(self, k) is not None:
                v = getattr(self, k)
                d[k] = dict(v) if isinstance(v, dict) else v
        for k, v in self.params.items():
            d[k] = dict(v) if isinstance(v, dict) else v
        return d


@dataclass(frozen=True)
class RequirementSet:
    """A validated set of requirements, in file order (the base's first when extended)."""

    name: str
    description: str
    path: str
    requirements: tuple[Requirement, ...]

    @property
    def ids(self) -> list[str]:
        return [r.id for r in self.requirements]

    def get(self, rid: str) -> Requirement:
        """The requirement of that id (a KeyError names the known ones)."""
        for r in self.requirements:
            if r.id == rid:
                return r
        raise KeyError(f"no requirement {rid!r} in {self.name} (known: {', '.join(self.ids)})")

    def on(self, subject: str) -> list[Requirement]:
        """The requirements that judge `subject` (design, run, sea)."""
        return [r for r in self.requirements if subject in r.on]

    def to_dict(self) -> dict:
        """The whole set, flattened (no `extends`): what `from_dict` reads back."""
        return {"name": self.name, "description": self.description,
                "requirement": [r.to_dict() for r in self.requirements]}


def resolve(name_or_path: str) -> Path:
    """A shipped requirement set's name (finhil/tools/spec/NAME.toml) or a path."""
    return shipped_file(name_or_path, SPEC_DIR, "requirements", SpecError)


@functools.lru_cache(maxsize=1)
def shipped() -> RequirementSet:
    """The shipped thesis set, read once."""
    return load(DEFAULT)


def load(name_or_path: str | None = None, _depth: int = 0) -> RequirementSet:
    """Read and validate a requirements file (default: the shipped thesis set), its `extends`
    chain included."""
    path = resolve(name_or_path or DEFAULT)
    data, _raw = read_toml(path, "requirements", SpecError, max_bytes=2**20)  # ~5 KB shipped
    base = None
    if isinstance(data, dict) and "extends" in data:
        ext = data["extends"]
        if not isinstance(ext, str) or not ext:
            raise SpecError(f"{path}: extends must name a requirements file, got {ext!r}")
        if _depth >= MAX_EXTENDS:
            raise SpecError(f"{path}: extends goes more than {MAX_EXTENDS} files deep (a loop?)")
        if "/" in ext or ext.endswith(".toml"):
            ext = str((path.parent / ext).resolve())
        base = load(ext, _depth + 1)
    return from_dict(data, str(path), base)


def _fail(path: str, where: str, what: str) -> SpecError:
    return SpecError(f"{path}: {where}: {what}")


def _number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)


def _per_output(path: str, where: str, key: str, v, positive: bool) -> dict[str, float]:
    """A table `{<output>_<unit> = number}`: known outputs, their SI unit in the key."""
    if not isinstance(v, dict) or not v:
        raise _fail(path, where, f"{key} must be a table of {{<output>_<unit> = number}} "
                                 f"({', '.join(OUTPUT_UNIT_SUFFIX.values())}), got {v!r}")
    known = set(OUTPUT_UNIT_SUFFIX.values())
    out = {}
    for k, x in v.items():
        if k not in known:
            raise _fail(path, where, f"{key}.{k}: unknown output or unit (known: "
                                     f"{', '.join(sorted(known))}; SI, the unit in the key)")
        if not _number(x) or (positive and not x > 0) or x < 0:
            raise _fail(path, where, f"{key}.{k} must be a finite number "
                                     f"{'> 0' if positive else '≥ 0'}, got {x!r}")
        out[k] = float(x)
    return out


def _identity(path: str, i: int, raw) -> tuple[str, str]:
    """The entry's id and the name its messages use; its keys and texts checked."""
    where = f"requirement[{i}]"
    if not isinstance(raw, dict):
        raise _fail(path, where, f"must be a table, got {type(raw).__name__}")
    rid = raw.get("id")
    if not isinstance(rid, str) or not _ID.match(rid):
        raise _fail(path, where, f"id must be a word of letters, digits, '.', '-', '_' (at "
                                 f"most 64), got {rid!r}")
    where = f"requirement {rid!r}"
    unknown = sorted(set(raw) - _REQ)
    if unknown:
        raise _fail(path, where, f"unknown key(s): {', '.join(unknown)} (known: "
                                 f"{', '.join(sorted(_REQ))})")
    for k in ("title", "source", "quote"):
        if not isinstance(raw.get(k, ""), str):
            raise _fail(path, where, f"{k} must be a string, got {raw[k]!r}")
    if not raw.get("quote"):
        raise _fail(path, where, "quote is missing: the sentence of the specification it "
                                 "comes from")
    return rid, where


def _subjects(path: str, where: str, raw: dict, name: str, m) -> list[str]:
    """`on`: what the entry judges, each a subject its metric measures, none twice."""
    on = raw.get("on")
    if isinstance(on, str):
        on = [on]
    if not isinstance(on, list) or not on or not all(isinstance(s, str) for s in on):
        raise _fail(path, where, f"on must list what it judges ({', '.join(SUBJECTS)}), got "
                                 f"{raw.get('on')!r}")
    bad = [s for s in on if s not in m.subjects]
    if bad:
        raise _fail(path, where, f"metric {name} measures {', '.join(m.subjects)}, not "
                                 f"{', '.join(bad)}")
    if len(set(on)) != len(on):
        raise _fail(path, where, f"on names a subject twice: {on}")
    return on


def _unit(path: str, where: str, raw: dict, name: str, m) -> str | None:
    """`unit`: the metric's SI unit; none for a per-output metric (its keys carry them)."""
    unit = raw.get("unit")
    if m.per_output:
        if unit is not None:
            raise _fail(path, where, f"metric {name} is per output: its limits carry their "
                                     "units in their keys (zdot_m_s), no unit key")
    elif unit != m.unit:
        raise _fail(path, where, f"unit must be {m.unit!r} (metric {name}, SI), got {unit!r}")
    return unit


def _limit(path: str, where: str, k: str, v, name: str, m):
    """One limit (`min` or `max`): per output, "vehicle" (a fin limit) or a number."""
    if m.per_output:
        return _per_output(path, where, k, v, positive=False)
    if v == "vehicle":
        if not m.vehicle_limit:
            raise _fail(path, where, f"{k} = \"vehicle\" is for fin limits; metric {name} "
                                     "takes a number")
        return v
    if not _number(v):
        raise _fail(path, where, f"{k} must be a finite number in {m.unit}"
                                 + (' or "vehicle"' if m.vehicle_limit else "")
                                 + f", got {v!r}")
    return float(v)


def _limits(path: str, where: str, raw: dict, name: str, m) -> tuple:
    """(min, max), each None when not given; a measured metric needs one, min ≤ max."""
    limits = {k: _limit(path, where, k, raw[k], name, m)
              for k in ("min", "max") if raw.get(k) is not None}
    if not limits and m.measured:
        raise _fail(path, where, "gives no limit (min and/or max)")
    lo, hi = limits.get("min"), limits.get("max")
    if isinstance(lo, float) and isinstance(hi, float) and not lo <= hi:
        raise _fail(path, where, f"min {lo:g} is above max {hi:g}")
    return lo, hi


def _params(path: str, where: str, raw: dict, name: str, m) -> dict:
    """The metric's parameters: each one it takes, each in its range, none missing."""
    params = {}
    for k in PARAMS:
        if k not in raw:
            continue
        if k not in m.params:
            raise _fail(path, where, f"{k} is not a parameter of metric {name} (it takes: "
                                     f"{', '.join(m.params) or 'none'})")
        v = raw[k]
        if k == "band_floor":
            params[k] = _per_output(path, where, k, v, positive=True)
            continue
        what, ok = PARAMS[k]
        if not _number(v) or not ok(v):
            raise _fail(path, where, f"{k} must be a number {what}, got {v!r}")
        params[k] = float(v)
    if params.get("band_low_rad_s", 0.0) >= params.get("band_high_rad_s", math.inf):
        raise _fail(path, where, "band_low_rad_s must lie below band_high_rad_s")
    missing = [k for k in m.params if k not in params]
    if missing:
        raise _fail(path, where, f"metric {name} needs {', '.join(missing)}")
    return params


def requirement(path: str, i: int, raw) -> Requirement:
    """One `[[requirement]]` entry, checked against its metric."""
    rid, where = _identity(path, i, raw)
    name = raw.get("metric")
    if name not in METRICS:
        raise _fail(path, where, f"metric must be one of {', '.join(sorted(METRICS))}, got "
                                 f"{name!r}")
    m = METRICS[name]
    on = _subjects(path, where, raw, name, m)
    unit = _unit(path, where, raw, name, m)
    lo, hi = _limits(path, where, raw, name, m)
    params = _params(path, where, raw, name, m)
    return Requirement(id=rid, metric=name, on=tuple(on), title=raw.get("title", ""),
                       source=raw.get("source", ""), quote=raw["quote"], unit=unit,
                       min=lo, max=hi, params=params)


def from_dict(data, path: str = "<dict>", base: RequirementSet | None = None) -> RequirementSet:
    """Validate a parsed requirements file (over `base`, the set it extends)."""
    if not isinstance(data, dict):
        raise SpecError(f"{path}: must be a table of keys, got {type(data).__name__}")
    unknown = sorted(set(data) - _TOP)
    if unknown:
        raise SpecError(f"{path}: unknown key(s): {', '.join(unknown)} (known: "
                        f"{', '.join(sorted(_TOP))})")
    name = data.get("name", Path(path).stem)
    desc = data.get("description", "")
    if not isinstance(name, str) or not name or not isinstance(desc, str):
        raise SpecError(f"{path}: name and description must be strings")
    entries = data.get("requirement", [])
    if not isinstance(entries, list):
        raise SpecError(f"{path}: requirement must be a list of tables ([[requirement]])")
    own = [requirement(path, i, e) for i, e in enumerate(entries)]
    seen: set[str] = set()
    for r in own:
        if r.id in seen:
            raise SpecError(f"{path}: requirement {r.id!r}: the id is given twice")
        seen.add(r.id)
    drop = data.get("drop", [])
    if not isinstance(drop, list) or not all(isinstance(d, str) for d in drop):
        raise SpecError(f"{path}: drop must list requirement ids, got {drop!r}")
    if drop and base is None:
        raise SpecError(f"{path}: drop needs extends (there is nothing to drop from)")
    reqs: list[Requirement] = []
    if base is not None:
        for d in drop:
            if d not in base.ids:
                raise SpecError(f"{path}: drop: {base.name} has no requirement {d!r} (it has "
                                f"{', '.join(base.ids)})")
        mine = {r.id: r for r in own}
        reqs = [mine.pop(r.id, r) for r in base.requirements if r.id not in drop]
        own = list(mine.values())
    reqs += own
    if not reqs:
        raise SpecError(f"{path}: holds no requirement")
    return RequirementSet(name, desc, path, tuple(reqs))
