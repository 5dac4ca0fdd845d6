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
    design = "reference"            # its nominal design's choices: reference, thesis, settling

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
    "2.5-settling" = true                           # a requirement id: judged by its limits
    firmware_saturation = 0                         # an arm may add its own `criteria` table

A distribution is `{ uniform = [low, high] }` or `{ normal = [mean, sigma] }`. Relative errors
scale a value by (1 + error).

Faults on purpose (`plant.faults`, docs/faults.md), drawn per case and merged with the
scenario's own `[[faults]]`:

    [faults]
    rearm_after_s = 2.0         # the operator re-arms this long after each drawn fault ends
    rearm_s = [250.0]           # and at these times (added to the scenario's rearm_s)
    [[faults.one_of]]           # exactly one of these per case, chosen by weight
    name = "stern-jammed"       # its columns' label (default: target.type)
    weight = 2.0                # default 1
    target = "fin.stern"        # targets and types as in a scenario's [[faults]]
    type = "jammed"
    t_s = { uniform = [100.0, 160.0] }      # each a number or { uniform = [low, high] }
    duration_s = { uniform = [5.0, 30.0] }  # optional: without it, to the end of the run
    value = { uniform = [-6.0, 6.0] }       # as the type needs (a delay: rounded to periods)
    [[faults.each]]             # each of these on its own, with its probability
    probability = 0.5
    target = "sensor.depth_rate"
    type = "bias"
    t_s = 120.0
    duration_s = 20.0
    value = { uniform = [-0.05, 0.05] }

Every candidate is checked with the scenario parser (`plant.faults.parse_faults`) at the ends
of its ranges against every arm's scenario, so every draw is a fault the plant can schedule.
A case's table row has, per candidate, `fault.<name>` (1 injected, 0 not: the one-hot code of
the choice) and `fault.<name>.<t_s|duration_s|value>` for each drawn quantity (NaN when the
candidate was not injected), and `injected_faults` (what was injected, in words).
"""

from __future__ import annotations

import hashlib
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

from finhil.datafiles.read import is_file, read_toml
from finhil.datafiles.shipped import shipped_file
from finhil.defaults import MAX_RATE_HZ
from finhil.defaults import RATE_HZ as DEFAULT_RATE_HZ
from finhil.firmware_sim.image import ImageError
from finhil.firmware_sim.image import load as load_image
from finhil.plant.coefficients import NAMES as COEFFICIENT_NAMES
from finhil.plant.faults import FaultError, parse_faults
from finhil.plant.vehicle import FIN_NAMES, SENSOR_NAMES
from finhil.tools.campaign.criteria import Criteria, criteria_from
from finhil.tools.campaign.seaway import SeaPlan, parse_plan
from finhil.tools.design.choice_sets import CHOICE_SETS
from finhil.tools.design.controllers import CONTROLLER_OUTPUTS
from finhil.tools.errors import UsageError
from finhil.tools.session.scenario import ScenarioError, frame_names
from finhil.tools.session.scenario import load as load_scenario
from finhil.tools.spec.requirements import RequirementSet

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
        "initial", "sensors", "servo", "criteria", "faults",
        "environment"}


FAULT_QUANTITIES = ("t_s", "duration_s", "value")
MAX_FILE_BYTES = 2**20  # a campaign file is ~3 KB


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
    #: the choice set its nominal design is made with (`choice_sets.CHOICE_SETS`; a controller
    #: arm only)
    design: str = "reference"


@dataclass(frozen=True)
class Group:
    """Coefficients sharing one relative error (or, `independent`, each its own)."""

    name: str
    names: tuple[str, ...]
    error: Distribution
    independent: bool = False


@dataclass(frozen=True)
class FaultCandidate:
    """One fault a case may get: target and type, its time, duration and value each fixed (a
    float), drawn (a Distribution, uniform) or absent (None), and how it is chosen."""

    name: str
    target: str
    type: str
    t_s: float | Distribution
    duration_s: float | Distribution | None
    value: float | Distribution | None
    weight: float = 1.0  # in `one_of`
    probability: float = 1.0  # in `each`

    def drawn(self) -> list[str]:
        """The quantities that are distributions, in the order they are drawn."""
        return [q for q in FAULT_QUANTITIES if isinstance(getattr(self, q), Distribution)]


@dataclass(frozen=True)
class FaultPlan:
    """The campaign's faults: one of `one_of` per case (by weight), each of `each` with its
    probability, and when the operator re-arms."""

    one_of: tuple[FaultCandidate, ...] = ()
    each: tuple[FaultCandidate, ...] = ()
    rearm_after_s: float | None = None
    rearm_s: tuple[float, ...] = ()

    @property
    def candidates(self) -> tuple[FaultCandidate, ...]:
        return self.one_of + self.each

    def columns(self) -> list[str]:
        """The sampled fault columns of a row: per candidate its indicator, then each drawn
        quantity."""
        out = []
        for c in self.candidates:
            out.append(f"fault.{c.name}")
            out += [f"fault.{c.name}.{q}" for q in c.drawn()]
        return out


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
    faults: FaultPlan | None = None
    environment: SeaPlan | None = None  # the sea per case (seaway)

    @property
    def sampled_columns(self) -> list[str]:
        """Every sampled parameter's column: the distributions', the faults', the sea's."""
        return (list(self.parameters) + (self.faults.columns() if self.faults else [])
                + (self.environment.columns() if self.environment else []))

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

    def with_requirements(self, reqs: RequirementSet) -> CampaignSpec:
        """The same campaign judged by another requirement set (`--spec`, or the one its
        folder keeps)."""
        return from_dict(self.raw, self.path, self.sha256, reqs).with_cases(self.cases)

    def with_cases(self, cases: int) -> CampaignSpec:
        """The same campaign with another number of plant samples (`--cases`)."""
        if cases < 1:
            raise CampaignError(f"--cases must be at least 1, got {cases}")
        return CampaignSpec(**{**self.__dict__, "cases": cases})


def resolve(name_or_path: str) -> Path:
    """A campaign name (shipped in finhil/tools/campaign/campaigns) or a path."""
    return shipped_file(name_or_path, CAMPAIGN_DIR, "campaign", CampaignError)


def load(name_or_path: str, reqs: RequirementSet | None = None) -> CampaignSpec:
    """Read and validate a campaign file (by shipped name or path), its criteria over the
    requirement set `reqs` (default: the shipped thesis set)."""
    path = resolve(name_or_path)
    data, raw = read_toml(path, "campaign", CampaignError, max_bytes=MAX_FILE_BYTES)
    return from_dict(data, str(path), hashlib.sha256(raw).hexdigest(), reqs)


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


def _criteria(path: str, key: str, table: dict, reqs: RequirementSet | None) -> Criteria:
    try:
        return criteria_from(_table(path, table, key), reqs)
    except ValueError as exc:
        raise _fail(path, key, str(exc)) from None


def _arms(path: str, data, criteria: dict, reqs: RequirementSet | None) -> tuple[Arm, ...]:
    if not isinstance(data, list) or not data:
        raise _fail(path, "arm", "must list at least one [[arm]] (controller or image, and a "
                                 "scenario)")
    arms = []
    for i, a in enumerate(data):
        key = f"arm[{i}]"
        a = _table(path, a, key, {"name", "controller", "image", "scenario", "criteria",
                                  "design"})
        ctl, img = a.get("controller"), a.get("image")
        if (ctl is None) == (img is None):
            raise _fail(path, key, "needs exactly one of controller and image")
        design = a.get("design", CHOICE_SETS[0])
        if ctl is None and "design" in a:
            raise _fail(path, f"{key}.design", "an image arm flies its image: no design")
        if design not in CHOICE_SETS:
            raise _fail(path, f"{key}.design", f"must be one of {', '.join(CHOICE_SETS)}, got "
                                               f"{str(design)[:40]!r}")
        if ctl is not None and (not isinstance(ctl, str) or ctl not in CONTROLLER_OUTPUTS):
            raise _fail(path, f"{key}.controller", f"must be one of "
                                                   f"{', '.join(CONTROLLER_OUTPUTS)}, got {ctl!r}")
        if img is not None:
            if not isinstance(img, str):
                raise _fail(path, f"{key}.image", "must be a path")
            img = str((Path(path).parent / img).resolve())
            if not is_file(img):
                raise _fail(path, f"{key}.image", f"no such file {img}")
        scen = a.get("scenario")
        if not isinstance(scen, str):
            raise _fail(path, f"{key}.scenario", "must name a scenario (shipped name or path)")
        if "/" in scen or scen.endswith(".toml"):
            scen = str((Path(path).parent / scen).resolve())
        name = a.get("name", f"{ctl or Path(img).stem}/{Path(scen).stem}")
        if not isinstance(name, str) or not name:
            raise _fail(path, f"{key}.name", "must be a non-empty string")
        own = _table(path, a.get("criteria", {}), f"{key}.criteria")
        arms.append(Arm(name, ctl, img, scen, _criteria(path, f"{key}.criteria",
                                                        {**criteria, **own}, reqs), design))
    names = [a.name for a in arms]
    if len(set(names)) != len(names):
        raise _fail(path, "arm", f"arm names must differ, got {names}")
    return tuple(arms)


def _speed(path: str, d: Distribution) -> Distribution:
    """The sampled speed stays ahead: uniform on low > 0, or normal with mean - 4 sigma > 0 (a
    draw beyond that is a case that fails, not a campaign; a speed no trim exists for is a
    diverged case, as a plant that does not trim)."""
    low, high = (d.a, d.b) if d.kind == "uniform" else (d.a - 4 * d.b, d.a + 4 * d.b)
    if not low > 0:
        raise _fail(path, "speed_kn", f"must sample positive speeds (normal: mean - 4 sigma > 0)"
                                      f", got {low:g} … {high:g} kn")
    return d


def _check_arms(path: str, arms: tuple[Arm, ...]) -> None:
    """Every arm's image and scenario read and checked now, and the scenario playable by the
    arm's controller (not found out inside a worker)."""
    for i, a in enumerate(arms):
        controller = a.controller
        if a.image is not None:
            try:
                controller = load_image(a.image).controller
            except ImageError as exc:
                raise _fail(path, f"arm[{i}].image", str(exc)) from None
        try:
            load_scenario(a.scenario).for_controller(controller)
        except ScenarioError as exc:
            raise _fail(path, f"arm[{i}].scenario", str(exc)) from None


def _check_sea_criteria(path: str, arms: tuple[Arm, ...]) -> None:
    """A requirement judged only in waves (2.5-waves) needs a sea: the campaign's [environment]
    (checked by the caller) or the arm's scenario's."""
    for i, a in enumerate(arms):
        sea_only = [r.id for r in a.criteria.requirements.requirements if "run" not in r.on]
        env = load_scenario(a.scenario).environment if sea_only else None
        if sea_only and (env is None or env.sea is None):
            raise _fail(path, f"arm[{i}].criteria", f"{sea_only[0]} is judged in waves: give the "
                                                    "campaign an [environment] or the arm a "
                                                    "scenario with a sea")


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


def _fault_quantity(path: str, key: str, v, required: bool) -> float | Distribution | None:
    if v is None:
        if required:
            raise _fail(path, key, "is missing")
        return None
    if isinstance(v, dict):
        d = distribution(path, key, v)
        if d.kind != "uniform":
            raise _fail(path, key, "takes a number or { uniform = [low, high] } (every draw "
                                   "must be a fault the plant can schedule)")
        return d
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _fail(path, key, f"must be a number or {{ uniform = [low, high] }}, got {v!r}")
    return float(v)


def _ends(q: float | Distribution | None) -> list[float | None]:
    if isinstance(q, Distribution):
        return [q.a, q.b]
    return [q]


def fault_entry(c: FaultCandidate, t_s: float, duration_s: float | None,
                value: float | None) -> dict:
    """A drawn candidate as a scenario's `[[faults]]` entry (a delay's value in whole periods)."""
    e: dict = {"t_s": t_s, "target": c.target, "type": c.type}
    if duration_s is not None:
        e["duration_s"] = duration_s
    if value is not None:
        e["value"] = float(round(value)) if c.type == "delay" else value
    return e


def _check_candidate(path: str, key: str, c: FaultCandidate, durations: list[float],
                     period_s: float) -> None:
    """The candidate at every end of its ranges is a fault the scenario parser takes, in the
    shortest of the arms' scenarios."""

    if c.type == "clear":
        raise _fail(path, f"{key}.type", "'clear' has no place in a campaign: give duration_s")
    for t, d, v in itertools.product(_ends(c.t_s), _ends(c.duration_s), _ends(c.value)):
        entry = fault_entry(c, t, d, v)
        try:
            parse_faults([entry], period_s=period_s, duration_s=min(durations),
                         frames=frame_names(), path="@")
        except FaultError as exc:
            reason = str(exc).removeprefix("@: faults[0]: ")
            at = ", ".join(f"{k} = {entry[k]:g}" for k in FAULT_QUANTITIES if k in entry)
            raise _fail(path, key, f"{reason} (at {at}; the shortest arm's scenario lasts "
                                   f"{min(durations):g} s)") from None


def _faults(path: str, data, arms: tuple[Arm, ...], rate_hz: int) -> FaultPlan:
    data = _table(path, data, "faults", {"one_of", "each", "rearm_after_s", "rearm_s"})
    durations = []
    for i, a in enumerate(arms):
        try:
            durations.append(load_scenario(a.scenario).duration_s)
        except ScenarioError as exc:
            raise _fail(path, f"arm[{i}].scenario", str(exc)) from None
    lists: dict[str, list[FaultCandidate]] = {"one_of": [], "each": []}
    names: set[str] = set()
    for group in ("one_of", "each"):
        entries = data.get(group, [])
        if not isinstance(entries, list):
            raise _fail(path, f"faults.{group}", f"must be a list of tables ([[faults.{group}]])")
        for i, e in enumerate(entries):
            key = f"faults.{group}[{i}]"
            own = "weight" if group == "one_of" else "probability"
            e = _table(path, e, key, {"name", "target", "type", own, *FAULT_QUANTITIES})
            for k in ("target", "type"):
                if not isinstance(e.get(k), str):
                    raise _fail(path, f"{key}.{k}", "must be a string (as in a scenario's "
                                                    "[[faults]])")
            name = e.get("name", f"{e['target']}.{e['type']}")
            if not isinstance(name, str) or not name or any(ch in name for ch in " ,"):
                raise _fail(path, f"{key}.name", f"must be a non-empty word, got {name!r}")
            if name in names:
                raise _fail(path, f"{key}.name", f"{name!r} names another candidate already")
            names.add(name)
            w = e.get(own, 1.0)
            if isinstance(w, bool) or not isinstance(w, int | float) or not (
                    w > 0 if own == "weight" else 0 <= w <= 1) or not math.isfinite(w):
                raise _fail(path, f"{key}.{own}", "must be a number > 0" if own == "weight"
                            else "must be a probability in [0, 1]")
            c = FaultCandidate(
                name, e["target"], e["type"],
                _fault_quantity(path, f"{key}.t_s", e.get("t_s"), True),
                _fault_quantity(path, f"{key}.duration_s", e.get("duration_s"), False),
                _fault_quantity(path, f"{key}.value", e.get("value"), False),
                **{own: float(w)})
            _check_candidate(path, key, c, durations, 1.0 / rate_hz)
            lists[group].append(c)
    if not lists["one_of"] and not lists["each"]:
        raise _fail(path, "faults", "lists no fault ([[faults.one_of]] or [[faults.each]])")
    after = data.get("rearm_after_s")
    if after is not None and (isinstance(after, bool) or not isinstance(after, int | float)
                              or not 0 <= after < math.inf):
        raise _fail(path, "faults.rearm_after_s", f"must be a time ≥ 0 s, got {after!r}")
    rearm = data.get("rearm_s", [])
    if not isinstance(rearm, list) or any(
            isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v <= min(
                durations) for v in rearm):
        raise _fail(path, "faults.rearm_s", f"must list times within every arm's scenario "
                                            f"(0…{min(durations):g} s)")
    return FaultPlan(tuple(lists["one_of"]), tuple(lists["each"]),
                     None if after is None else float(after),
                     tuple(sorted(float(v) for v in rearm)))


def from_dict(data: dict, path: str = "<dict>", sha256: str = "",
              reqs: RequirementSet | None = None) -> CampaignSpec:
    """Validate a parsed campaign file (its criteria over the requirement set `reqs`; default:
    the shipped thesis set)."""
    data = _table(path, data, "top level", _TOP)
    name = data.get("name", Path(path).stem)
    if not isinstance(name, str):
        raise _fail(path, "name", "must be a string")
    seed = _int(path, data, "seed", 0, 0)
    cases = _int(path, data, "cases", 10, 1)
    rate = _int(path, data, "rate_hz", DEFAULT_RATE_HZ, 1)
    if rate > MAX_RATE_HZ:
        raise _fail(path, "rate_hz", f"must be at most {MAX_RATE_HZ}, got {rate}")
    criteria_table = _table(path, data.get("criteria", {}), "criteria")
    criteria = _criteria(path, "criteria", criteria_table, reqs)
    arms = _arms(path, data.get("arm"), criteria_table, reqs)
    _check_arms(path, arms)
    groups, params = _coefficients(path, data.get("coefficients", {}))
    if "speed_kn" in data:
        params["speed_kn"] = _speed(path, distribution(path, "speed_kn", data["speed_kn"]))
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
    faults = _faults(path, data["faults"], arms, rate) if "faults" in data else None
    sea = (parse_plan(path, data["environment"], distribution, _fail) if "environment" in data
           else None)
    if sea is None:
        _check_sea_criteria(path, arms)
    desc = data.get("description", "")
    return CampaignSpec(name=name, description=str(desc), path=path, sha256=sha256, seed=seed,
                        cases=cases, rate_hz=rate, arms=arms, groups=groups, parameters=params,
                        criteria=criteria, raw=data, faults=faults, environment=sea)
