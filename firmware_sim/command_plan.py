"""Operator commands for runs without an operator link: one pair of raw counts of the output
signals per control period (what the MAVLink endpoint would hand over), and arming at the first
period. The command computer plays it (`player`) and sends it to the fin controller as OP_CMD
frames, the same path as the MAVLink operator's commands.

The bench turns a scenario (SI, ramps) into this plan once (`tools.session.scenario`), the
edge where floats become the firmware's integers; a plan file (`to_json`, `load`) keeps one
for another process. ("Plan", not "schedule": a schedule in finhil is gain scheduling.)
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

FORMAT = "finhil-command-plan"


class PlanError(ValueError):
    """A command plan file that cannot be played; the message names the file."""


@dataclass(frozen=True)
class CommandPlan:
    """`counts[k]`: the commanded outputs' raw counts for period k (the last one holds on);
    `rearm`: the periods at which the operator arms again (after a failsafe or a reset)."""

    counts: tuple[tuple[int, int], ...]
    rearm: tuple[int, ...] = ()

    def at(self, tick: int) -> tuple[int, int]:
        return self.counts[min(tick, len(self.counts) - 1)]

    def player(self) -> Callable[[int], tuple[bool, tuple[int, int]]]:
        """The command computer's source: tick → (arm now, counts); arms at the first period
        played and at every re-arm period."""
        armed = []
        rearm = set(self.rearm)

        def play(tick: int) -> tuple[bool, tuple[int, int]]:
            arm = not armed or tick in rearm
            if arm:
                armed.append(tick)
            return arm, self.at(tick)
        return play

    def to_json(self) -> dict:
        return {"format": FORMAT, "counts": [list(c) for c in self.counts],
                "rearm": list(self.rearm)}


def load(path: str | Path) -> CommandPlan:
    """Read a plan file written by `CommandPlan.to_json`."""
    try:
        raw = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PlanError(f"{path}: cannot read the command plan ({exc})") from None
    if not isinstance(raw, dict):
        raise PlanError(f"{path}: not a command plan (a JSON object)")
    counts = raw.get("counts")
    if raw.get("format") != FORMAT or not isinstance(counts, list) or not counts or any(
            not isinstance(c, list) or len(c) != 2
            or any(isinstance(v, bool) or not isinstance(v, int) for v in c) for c in counts):
        raise PlanError(f"{path}: not a command plan (pairs of integer counts)")
    rearm = raw.get("rearm", [])
    if not isinstance(rearm, list) or any(isinstance(v, bool) or not isinstance(v, int)
                                          or v < 0 for v in rearm):
        raise PlanError(f"{path}: rearm must list period numbers")
    return CommandPlan(tuple((c[0], c[1]) for c in counts), tuple(rearm))
