"""Campaign files (TOML): what a Monte Carlo campaign runs and what it samples, validated into a
`CampaignSpec`; every fault is one line naming the file, the key and the reason.

A campaign names its arms (a controller, or an image, and the scenario it flies), the number of
plant samples, the campaign's seed, the distributions to sample and the pass/fail criteria:

    name = "coefficient-tolerance"
    seed = 1984
    cases = 60                      # plant samples; each arm flies every sample
    rate_hz = 10                    # of the nominal images built for the arms
    speed_kn = { uniform = [27.0, 33.0] }   # the boat's speed (absolute; before any table)

    [[arm]]
    controller = "psi-zdot"         # or image = "path/fw-image.json"
    scenario = "step-small"         # a shipped scenario or a path

    [coefficients.group.heave]      # one relative error shared by the group's coefficients
    equations = ["Z", "M"]          # or names = ["Zw", "Mq", ...]; independent = true: one each
    error = { uniform = [-0.2, 0.2] }
    [coefficients.each]             # one relative error per named coefficient
    Zds = { normal = [0.0, 0.1] }
    [initial]                                       # offsets added to the trim state
    theta_deg = { normal = [0.0, 0.5] }
    [sensors.depth]                                 # absolute, SI (m, rad, m/s, rad/s)
    noise_std = { uniform = [0.0, 0.05] }
    bias = { normal = [0.0, 0.1] }
    [servo.rudder]                                  # relative errors
    rate_limit = { uniform = [-0.3, 0.0] }
    natural_frequency = { uniform = [-0.3, 0.3] }
    [criteria]                                      # see finhil.tools.campaign.criteria
    settling_time_s = 60.0                          # an arm may add its own `criteria` table

A distribution is `{ uniform = [low, high] }` or `{ normal = [mean, sigma] }`. Relative errors
scale a value by (1 + error). `[faults]` is reserved for the fault-injection distributions and
refused until campaigns support them.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from finhil.plant.coefficients import NAMES as COEFFICIENT_NAMES
from finhil.plant.shipped import shipped_file
from finhil.plant.vehicle import FIN_NAMES, SENSOR_NAMES
from finhil.tools.campaign.criteria import CRITERIA, Criteria, criteria_from
from finhil.tools.design.controllers import CONTROLLER_OUTPUTS
from finhil.tools.errors import UsageError
from finhil.tools.firmware.build import DEFAULT_RATE_HZ

CAMPAIGN_DIR = Path(__file__).resolve().parent / "campaigns"  # finhil/tools/campaign/campaigns
DISTRIBUTIONS = ("uniform", "normal")
# offsets of the start state (added to the trim), in the unit each name says; SI inside
INITIAL = {"u_mps": ("u", 1.0), "v_mps": ("v", 1.0), "w_mps": ("w", 1.0),
           "p_deg_s": ("p", math.pi / 180), "q_deg_s": ("q", math.pi / 180),
           "r_deg_s": ("r", math.pi / 180), "phi_deg": ("phi", math.pi / 180),
           "theta_deg": ("theta", math.pi / 180), "z_m": ("z", 1.0),
           "psi_deg": ("psi", math.pi / 180)}
SERVO_KEYS = ("rate_limit", "natural_frequency", "damping_ratio")
SENSOR_KEYS = ("noise_std", "bias")
_TOP = {"name", "description", "seed", "cases", "rate_hz", "arm", "coefficients", "speed_kn",
        "initial", "sensors", "servo", "criteria", "faults"}


class CampaignError(UsageError):
    """A campaign file that cannot be run; the message names the file, the key and the fault."""


@dataclass(frozen=True)
class Distribution:
    """One sampled quantity's law: uniform on [a, b] or normal with mean a and deviation b."""

    kind: str
    a: float
    b: float


@dataclass(frozen=True)
class Arm:
    """One controller (or a given image) flying one scenario against every plant sample."""

    name: str
    controller: str | None
    image: str | None
    scenario: str
    criteria: Criteria  # the campaign's, with the arm's own `criteria` table over them


@dataclass(frozen=True)
class Group:
    """Coefficients sharing one relative error (or, `independent`, each its own)."""

    name: str
    names: tuple[str, ...]
    error: Distribution
    independent: bool = False


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign: arms, samples, seed, distributions (parameter name → law), criteria.

    `parameters` maps each sampled parameter's name (a column of the results table) to its
    distribution, in a fixed order: the order the sampler draws them in."""

    name: str
    description: str
    path: str
    sha256: str
    seed: int
    cases: int
    rate_hz: int
    arms: tuple[Arm, ...]
    groups: tuple[Group, ...]
    parameters: dict[str, Distribution]
    criteria: Criteria
    raw: dict = field(repr=False, default_factory=dict)

    @property
    def total_cases(self) -> int:
        """Cases in the campaign: every arm flies every plant sample."""
        return self.cases * len(self.arms)

    def case(self, index: int) -> tuple[Arm, int]:
        """The arm and the plant sample of case `index` (cases interleave the arms, so a larger
        `cases` keeps every case's number)."""
        if not 0 <= index < self.total_cases:
            raise CampaignError(f"{self.path}: case {index} does not exist (0 … "
                                f"{self.total_cases - 1})")
        return self.arms[index % len(self.arms)], index // len(self.arms)

    def arm(self, name: str) -> Arm:
        """The arm of that name."""
        return next(a for a in self.arms if a.name == name)

    def with_cases(self, cases: int) -> CampaignSpec:
        """The same campaign with another number of plant samples (`--cases`)."""
        if cases < 1:
            raise CampaignError(f"--cases must be at least 1, got {cases}")
        return CampaignSpec(**{**self.__dict__, "cases": cases})


def resolve(name_or_path: str) -> Path:
    """A campaign name (shipped in finhil/tools/campaign/campaigns) or a path."""
    return shipped_file(name_or_path, CAMPAIGN_DIR, "campaign", CampaignError)


def load(name_or_path: str) -> CampaignSpec:
    """Read and validate a campaign file (by shipped name or path)."""
    path = resolve(name_or_path)
    raw = path.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CampaignError(f"{path}: not valid TOML: {exc}") from None
    return from_dict(data, str(path), hashlib.sha256(raw).hexdigest())


def _fail(path: str, key: str, what: str) -> CampaignError:
    return CampaignError(f"{path}: [{key}] {what}")


def _table(path: str, data, key: str, allowed: set[str] | None = None) -> dict:
    if not isinstance(data, dict):
        raise _fail(path, key, f"must be a table, got {type(data).__name__}")
    if allowed is not None:
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise _fail(path, key, f"unknown key(s): {', '.join(unknown)} (known: "
                                   f"{', '.join(sorted(allowed))})")
    return data


def _int(path: str, data: dict, key: str, default: int, low: int) -> int:
    v = data.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise _fail(path, key, f"must be an integer ≥ {low}, got {v!r}")
    return v


def distribution(path: str, key: str, value) -> Distribution:
    """`{ uniform = [low, high] }` or `{ normal = [mean, sigma] }`, checked."""
    if not isinstance(value, dict) or len(value) != 1 or next(iter(value)) not in DISTRIBUTIONS:
        raise _fail(path, key, "must be { uniform = [low, high] } or { normal = [mean, sigma] }"
                               f", got {value!r}")
    kind, args = next(iter(value.items()))
    if (not isinstance(args, list) or len(args) != 2
            or any(isinstance(a, bool) or not isinstance(a, int | float) or not math.isfinite(a)
                   for a in args)):
        raise _fail(path, key, f"{kind} takes two finite numbers, got {args!r}")
    a, b = float(args[0]), float(args[1])
    if kind == "uniform" and not a <= b:
        raise _fail(path, key, f"uniform needs low ≤ high, got [{a}, {b}]")
    if kind == "normal" and b < 0:
        raise _fail(path, key, f"normal needs sigma ≥ 0, got {b}")
    return Distribution(kind, a, b)


def _criteria(path: str, key: str, table: dict) -> Criteria:
    try:
        return criteria_from(_table(path, table, key, set(CRITERIA)))
    except ValueError as exc:
        raise _fail(path, key, str(exc)) from None


def _arms(path: str, data, criteria: dict) -> tuple[Arm, ...]:
    if not isinstance(data, list) or not data:
        raise _fail(path, "arm", "must list at least one [[arm]] (controller or image, and a "
                                 "scenario)")
    arms = []
    for i, a in enumerate(data):
        key = f"arm[{i}]"
        a = _table(path, a, key, {"name", "controller", "image", "scenario", "criteria"})
        ctl, img = a.get("controller"), a.get("image")
        if (ctl is None) == (img is None):
            raise _fail(path, key, "needs exactly one of controller and image")
        if ctl is not None and ctl not in CONTROLLER_OUTPUTS:
            raise _fail(path, f"{key}.controller", f"must be one of "
                                                   f"{', '.join(CONTROLLER_OUTPUTS)}, got {ctl!r}")
        if img is not None:
            if not isinstance(img, str):
                raise _fail(path, f"{key}.image", "must be a path")
            img = str((Path(path).parent / img).resolve())
            if not Path(img).is_file():
                raise _fail(path, f"{key}.image", f"no such file {img}")
        scen = a.get("scenario")
        if not isinstance(scen, str):
            raise _fail(path, f"{key}.scenario", "must name a scenario (shipped name or path)")
        if "/" in scen or scen.endswith(".toml"):
            scen = str((Path(path).parent / scen).resolve())
        name = a.get("name", f"{ctl or Path(img).stem}/{Path(scen).stem}")
        if not isinstance(name, str) or not name:
            raise _fail(path, f"{key}.name", "must be a non-empty string")
        own = _table(path, a.get("criteria", {}), f"{key}.criteria", set(CRITERIA))
        arms.append(Arm(name, ctl, img, scen, _criteria(path, f"{key}.criteria",
                                                        {**criteria, **own})))
    names = [a.name for a in arms]
    if len(set(names)) != len(names):
        raise _fail(path, "arm", f"arm names must differ, got {names}")
    return tuple(arms)


def _coefficients(path: str, data) -> tuple[tuple[Group, ...], dict[str, Distribution]]:
    data = _table(path, data, "coefficients", {"group", "each"})
    groups, params = [], {}
    for gname, g in _table(path, data.get("group", {}), "coefficients.group").items():
        key = f"coefficients.group.{gname}"
        g = _table(path, g, key, {"names", "equations", "error", "independent"})
        for k in ("names", "equations"):
            if not isinstance(g.get(k, []), list) or not all(isinstance(x, str)
                                                             for x in g.get(k, [])):
                raise _fail(path, f"{key}.{k}", f"must be a list of names, got {g[k]!r}")
        names: list[str] = []
        for n in g.get("names", []):
            if n not in COEFFICIENT_NAMES:
                raise _fail(path, f"{key}.names", f"unknown coefficient {n!r}")
            names.append(n)
        for eq in g.get("equations", []):
            if eq not in "XYZKMN" or len(eq) != 1:
                raise _fail(path, f"{key}.equations", f"must be among X Y Z K M N, got {eq!r}")
            names += [n for n in COEFFICIENT_NAMES if n[0] == eq and n not in names]
        if not names:
            raise _fail(path, key, "names no coefficient (give names or equations)")
        if "error" not in g:
            raise _fail(path, key, "missing key 'error' (its distribution)")
        indep = g.get("independent", False)
        if not isinstance(indep, bool):
            raise _fail(path, f"{key}.independent", "must be true or false")
        dist = distribution(path, f"{key}.error", g["error"])
        groups.append(Group(gname, tuple(names), dist, indep))
        for n in names if indep else [gname]:
            params[f"coef.{n}" if indep else f"group.{n}"] = dist
    for n, d in _table(path, data.get("each", {}), "coefficients.each").items():
        if n not in COEFFICIENT_NAMES:
            raise _fail(path, f"coefficients.each.{n}", "unknown coefficient")
        if f"coef.{n}" in params:
            raise _fail(path, f"coefficients.each.{n}", "already sampled by an independent group")
        params[f"coef.{n}"] = distribution(path, f"coefficients.each.{n}", d)
    return tuple(groups), params


def from_dict(data: dict, path: str = "<dict>", sha256: str = "") -> CampaignSpec:
    """Validate a parsed campaign file."""
    data = _table(path, data, "top level", _TOP)
    if "faults" in data:
        raise _fail(path, "faults", "fault distributions are not supported by campaigns yet")
    name = data.get("name", Path(path).stem)
    if not isinstance(name, str):
        raise _fail(path, "name", "must be a string")
    seed = _int(path, data, "seed", 0, 0)
    cases = _int(path, data, "cases", 10, 1)
    rate = _int(path, data, "rate_hz", DEFAULT_RATE_HZ, 1)
    criteria_table = _table(path, data.get("criteria", {}), "criteria", set(CRITERIA))
    criteria = _criteria(path, "criteria", criteria_table)
    arms = _arms(path, data.get("arm"), criteria_table)
    groups, params = _coefficients(path, data.get("coefficients", {}))
    if "speed_kn" in data:
        params["speed_kn"] = distribution(path, "speed_kn", data["speed_kn"])
    for k, d in _table(path, data.get("initial", {}), "initial", set(INITIAL)).items():
        params[f"init.{k}"] = distribution(path, f"initial.{k}", d)
    for ch, t in _table(path, data.get("sensors", {}), "sensors", set(SENSOR_NAMES)).items():
        for k, d in _table(path, t, f"sensors.{ch}", set(SENSOR_KEYS)).items():
            dist = distribution(path, f"sensors.{ch}.{k}", d)
            if k == "noise_std" and (dist.kind != "uniform" or dist.a < 0):
                raise _fail(path, f"sensors.{ch}.noise_std", "must be uniform on [low ≥ 0, "
                                                              "high] (a deviation)")
            params[f"sensor.{ch}.{k}"] = dist
    for fin, t in _table(path, data.get("servo", {}), "servo", set(FIN_NAMES)).items():
        for k, d in _table(path, t, f"servo.{fin}", set(SERVO_KEYS)).items():
            dist = distribution(path, f"servo.{fin}.{k}", d)
            if (dist.kind == "uniform" and dist.a <= -1) or (dist.kind == "normal"
                                                             and dist.a - 4 * dist.b <= -1):
                raise _fail(path, f"servo.{fin}.{k}", "a relative error must keep the value "
                                                       "positive (> -1, normal: mean - 4 sigma)")
            params[f"servo.{fin}.{k}"] = dist
    desc = data.get("description", "")
    return CampaignSpec(name=name, description=str(desc), path=path, sha256=sha256, seed=seed,
                        cases=cases, rate_hz=rate, arms=arms, groups=groups, parameters=params,
                        criteria=criteria, raw=data)
