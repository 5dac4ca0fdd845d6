"""Operator commands for runs without an operator link: one pair of raw counts of the output
signals per control period (what the MAVLink endpoint would hand over), and arming at the first
period. The command computer plays it (`player`) and sends it to the fin controller as OP_CMD
frames, the same path as the MAVLink operator's commands.

The bench turns a scenario (SI, ramps) into this plan once (`tools.session.scenario`), the
edge where floats become the firmware's integers. ("Plan", not "schedule": a schedule in finhil
is gain scheduling.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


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
