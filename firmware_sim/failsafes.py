"""The operator failsafes, as ArduSub has them (no I/O, no clock: ticks in, events out).

Two timers, one rule each: no pilot input (a command) for `pilot_timeout` periods, or no
ground-station heartbeat for `gcs_timeout` periods once one was heard → hold course and depth
(commands 0, 0). Entering either drops the command held before it, so nothing stale comes back:
commands resume only from fresh input (and, after a ground-station loss, only once its heartbeat
is back).

The command computer runs both on its MAVLink link (FS_PILOT_TIMEOUT, FS_GCS_TIMEOUT); the fin
controller runs the pilot timer alone on the OP_CMD frames it accepts — its second line, for a
command computer that went silent.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Event:
    """A state change or failsafe, for FW_STATUS, STATUSTEXT and the run summary."""

    tick: int
    kind: str
    detail: str


@dataclass
class OperatorFailsafes:
    """The pilot-input and ground-station timers around the commanded outputs (raw counts)."""

    events: list[Event] = field(default_factory=list)
    lost_text: str = "no pilot input: holding course and depth"
    regained_text: str = "pilot input again"
    command: list[int] = field(default_factory=lambda: [0, 0])
    command_tick: int = 0
    gcs_tick: int | None = None  # the ground station's last heartbeat (None: never heard)
    pilot_lost: bool = False  # the pilot-input failsafe holds
    gcs_lost: bool = False  # the ground-station failsafe holds

    def restart(self, tick: int) -> None:
        """Both timers from `tick`, no command, nothing holding (a boot)."""
        self.command = [0, 0]
        self.command_tick = tick
        self.gcs_tick = None
        self.pilot_lost = self.gcs_lost = False

    @property
    def holding(self) -> bool:
        return self.pilot_lost or self.gcs_lost

    def set_command(self, counts: tuple[int, int] | list[int], tick: int) -> bool:
        """Fresh pilot input. Refused (False) while the ground-station failsafe holds."""
        if self.gcs_lost:
            return False
        self.command = [int(counts[0]), int(counts[1])]
        self.command_tick = tick
        if self.pilot_lost:
            self.pilot_lost = False
            self.events.append(Event(tick, "operator_regained", self.regained_text))
        return True

    def gcs_heartbeat(self, tick: int) -> None:
        """The ground station's heartbeat: it keeps the ground-station failsafe off, never the
        pilot-input one (a heartbeat is no command)."""
        self.gcs_tick = tick
        if self.gcs_lost:
            self.gcs_lost = False
            # the pilot timer restarts: the hold goes on until fresh input comes
            self.command_tick = tick
            self.pilot_lost = True
            self.events.append(Event(tick, "gcs_regained",
                                     "ground station back: holding until pilot input"))

    def check(self, tick: int, pilot_timeout: int, gcs_timeout: int | None) -> list[int]:
        """The period's timers (after its input); returns the command in force: 0, 0 while
        either failsafe holds."""
        if not self.pilot_lost and tick - self.command_tick > pilot_timeout:
            self.pilot_lost = True
            self.command = [0, 0]  # nothing stale comes back after the hold
            self.events.append(Event(tick, "operator_lost", self.lost_text))
        if (gcs_timeout is not None and not self.gcs_lost and self.gcs_tick is not None
                and tick - self.gcs_tick > gcs_timeout):
            self.gcs_lost = True
            self.command = [0, 0]
            self.events.append(Event(tick, "gcs_lost", "no ground station: holding course "
                                     "and depth"))
        return [0, 0] if self.holding else self.command
