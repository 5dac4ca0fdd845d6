"""A campaign's `[environment]`: the sea each case meets, fixed, enumerated or sampled per case.

    [environment]
    sea_state = { each = [3, 4, 5] }                # NATO sea states (Hs, modal period below)
    heading_deg = { each = [0.0, 90.0, 180.0] }     # or a number, or { uniform = [lo, hi] }
    # hs_m = { uniform = [0.5, 3.0] }, tp_s = ...   # instead of sea_state
    spectrum = "jonswap"                            # any other key of a scenario's
                                                    # [environment] (plant.environment), fixed

`{ each = [...] }` lists are enumerated together (every combination, in the file's order; plant
sample k takes combination k mod their number); distributions are drawn per case; the sea's
seed is drawn per case from the case's seed. The table replaces the arm scenario's sea; the
scenario's start depth, starting rudder and current stay unless the campaign gives its own.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from finhil.plant.environment import KEYS, Environment, EnvironmentSpecError, parse_environment
from finhil.plant.sea import SEA_STATES

VARIED = ("sea_state", "hs_m", "tp_s", "heading_deg")  # the keys that may be lists or laws
SEED_COLUMN = "env.seed"


@dataclass(frozen=True)
class SeaPlan:
    """The campaign's sea: fixed keys, enumerated lists (key, values) and drawn laws."""

    fixed: dict
    each: tuple[tuple[str, tuple], ...]
    drawn: dict  # key → spec.Distribution

    def columns(self) -> list[str]:
        """The row's environment columns: enumerated, drawn, then the sea's seed."""
        return [f"env.{k}" for k, _ in self.each] + [f"env.{k}" for k in self.drawn] + [
            SEED_COLUMN]

    def combination(self, sample: int) -> dict:
        """The enumerated values of plant sample `sample`."""
        grid = list(itertools.product(*(v for _, v in self.each)))
        return dict(zip((k for k, _ in self.each), grid[sample % len(grid)], strict=True))

    def table(self, values: dict, seed: int) -> dict:
        """The scenario `[environment]` table of one case's values (sea_state → hs_m, tp_s)."""
        t = {**self.fixed, **values, "seed": seed}
        if "sea_state" in t:
            t["hs_m"], t["tp_s"] = SEA_STATES[t.pop("sea_state")]
        t.setdefault("spectrum", "jonswap")
        return t


def environment_of(plan: SeaPlan, values: dict, seed: int, base: Environment | None,
                   where: str) -> Environment:
    """The case's Environment: the plan's sea over the scenario's start and current."""
    env = parse_environment(plan.table(values, seed), where)
    if base is None:
        return env
    keep = {"start_depth_m": env.start_depth_m if "start_depth_m" in plan.fixed
            else base.start_depth_m,
            "start_rudder_rad": env.start_rudder_rad if "start_rudder_deg" in plan.fixed
            else base.start_rudder_rad,
            "current": env.current if env.current is not None else base.current}
    return Environment(sea=env.sea, second_order=env.second_order, **keep)


def _split(path: str, data: dict, distribution, fail) -> tuple[dict, list, dict]:
    """The table's keys as (fixed values, `each` lists, drawn laws), the sea states checked."""
    fixed, each, drawn = {}, [], {}
    for k, v in data.items():
        key = f"environment.{k}"
        if k in VARIED and isinstance(v, dict) and set(v) == {"each"}:
            vals = v["each"]
            if not isinstance(vals, list) or not vals:
                raise fail(path, key, f"each must list at least one value, got {vals!r}")
            each.append((k, tuple(vals)))
        elif k in VARIED and isinstance(v, dict):
            if k == "sea_state":
                raise fail(path, key, "takes a number or { each = [...] } (a sea state is a row"
                                      " of the table, not drawn)")
            drawn[k] = distribution(path, key, v)
        else:
            fixed[k] = v
    for k, vals in each:
        if k == "sea_state":
            bad = [s for s in vals if isinstance(s, bool) or s not in SEA_STATES]
            if bad:
                raise fail(path, f"environment.{k}", f"sea states are {sorted(SEA_STATES)}, "
                                                     f"got {bad[0]!r}")
    if "sea_state" in fixed and (isinstance(fixed["sea_state"], bool)
                                 or fixed["sea_state"] not in SEA_STATES):
        raise fail(path, "environment.sea_state", f"sea states are {sorted(SEA_STATES)}, got "
                                                  f"{fixed['sea_state']!r}")
    return fixed, each, drawn


def parse_plan(path: str, data, distribution, fail) -> SeaPlan:
    """The `[environment]` table of a campaign file, checked at the ends of every list and law
    (`distribution(path, key, value)` and `fail(path, key, what)` are spec's)."""
    if not isinstance(data, dict):
        raise fail(path, "environment", f"must be a table, got {type(data).__name__}")
    allowed = (set(KEYS) - {"seed"}) | {"sea_state"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise fail(path, "environment", f"unknown key(s): {', '.join(unknown)} (known: "
                                        f"{', '.join(sorted(allowed))})")
    if "sea_state" in data and ({"hs_m", "tp_s"} & set(data)):
        raise fail(path, "environment", "give sea_state or hs_m and tp_s, not both")
    if "sea_state" not in data and not {"hs_m", "tp_s"} <= set(data):
        raise fail(path, "environment", "needs sea_state, or hs_m and tp_s")
    fixed, each, drawn = _split(path, data, distribution, fail)
    plan = SeaPlan(fixed, tuple(each), drawn)
    # every listed value and every law's ends (a normal's mean ± 4 sigma) must parse
    ends = [(k, v) for k, vals in each for v in vals] + [
        (k, x) for k, d in drawn.items()
        for x in ((d.a, d.b) if d.kind == "uniform" else (d.a - 4 * d.b, d.a + 4 * d.b))]
    first = {k: vals[0] for k, vals in each} | {k: d.a for k, d in drawn.items()}
    for k, v in ends or [(None, None)]:
        values = {**first, **({k: v} if k is not None else {})}
        try:
            parse_environment(plan.table(values, 0), path)
        except EnvironmentSpecError as exc:
            raise fail(path, f"environment.{k}" if k else "environment",
                       str(exc).removeprefix(f"{path}: ")) from None
    return plan
