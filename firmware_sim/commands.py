"""Operator commands as the fin controller takes them, for runs without an operator link: one
pair of raw counts of the output signals per control period (what the MAVLink endpoint would
hand over), and arming at the first SYNC.

The bench turns a scenario (SI, ramps) into this schedule once (`tools.session.scenario`), the
edge where floats become the firmware's integers; the firmware only reads integers — in this
process, or from a JSON file when it is its own process (`firmware_sim.node --commands FILE`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

FORMAT = "finhil-command-schedule"


class ScheduleError(ValueError):
    """A command schedule file that cannot be played; the message names the file."""


@dataclass(frozen=True)
class CommandSchedule:
    """`counts[k]`: the commanded outputs' raw counts for period k (the last one holds on);
    `rearm`: the periods at which the operator arms again (after a failsafe or a reset)."""

    counts: tuple[tuple[int, int], ...]
    rearm: tuple[int, ...] = ()

    def at(self, tick: int) -> tuple[int, int]:
        return self.counts[min(tick, len(self.counts) - 1)]

    def source(self, app) -> Callable[[int], tuple[int, int]]:
        """The firmware node's command source: arm the app at the first SYNC, then play."""
        armed = []
        rearm = set(self.rearm)

        def src(tick: int) -> tuple[int, int]:
            if not armed or tick in rearm:
                app.arm(tick)
                armed.append(tick)
            return self.at(tick)
        return src

    def to_json(self) -> dict:
        return {"format": FORMAT, "counts": [list(c) for c in self.counts],
                "rearm": list(self.rearm)}


def load(path: str | Path) -> CommandSchedule:
    """Read a schedule file written by `CommandSchedule.to_json`."""
    try:
        raw = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ScheduleError(f"{path}: cannot read the command schedule ({exc})") from None
    if not isinstance(raw, dict):
        raise ScheduleError(f"{path}: not a command schedule (a JSON object)")
    counts = raw.get("counts")
    if raw.get("format") != FORMAT or not isinstance(counts, list) or not counts or any(
            not isinstance(c, list) or len(c) != 2
            or any(isinstance(v, bool) or not isinstance(v, int) for v in c) for c in counts):
        raise ScheduleError(f"{path}: not a command schedule (pairs of integer counts)")
    rearm = raw.get("rearm", [])
    if not isinstance(rearm, list) or any(isinstance(v, bool) or not isinstance(v, int)
                                          or v < 0 for v in rearm):
        raise ScheduleError(f"{path}: rearm must list period numbers")
    return CommandSchedule(tuple((c[0], c[1]) for c in counts), tuple(rearm))
