"""The scenario player: a scenario played on the ground station (`tools.console.station`)
against the vehicle's simulated time (SYSTEM_TIME). It arms the vehicle, then sends the
commanded outputs as setpoints at every change and, like a joystick, again once a second of
vehicle time (the vehicle's pilot-input failsafe holds after FS_PILOT_TIMEOUT without input; a
heartbeat is no input), and its own HEARTBEAT once a second of vehicle time. `finhil run` plays
its scenario with it, pumped by the time master in lockstep (through an in-process pipe: the
same datagrams, no sockets) or over loopback UDP in real time, so every run exercises the
MAVLink path; `finhil console --scenario` plays one against a running vehicle.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from finhil.defaults import R_THETA
from finhil.tools.console.station import GroundStation
from finhil.tools.session.scenario import Scenario

INPUT_EVERY_S = 1.0  # the player repeats its command this often (vehicle time)
# what a scenario player reads of the vehicle: its clock, its state, what it says
PLAYER_READS = ("SYSTEM_TIME", "HEARTBEAT", "STATUSTEXT", "COMMAND_ACK")
COMMANDS_AHEAD = 256  # pumps whose commands are looked up at once


class ScenarioPlayer:
    """Plays a scenario against the vehicle's simulated time. `pump()` is called once per
    vehicle period (by the time master in lockstep, or by a wall-clock loop)."""

    def __init__(self, gcs: GroundStation, scen: Scenario, period_s: float,
                 speed_mps: float, notice: Callable[[str], object] | None = None) -> None:
        self.gcs, self.scen, self.period_s = gcs, scen, period_s
        # told once, in one line, when the vehicle's clock is past the scenario's start at the
        # first word heard (`finhil console` after `finhil sim`): that part is not played
        self.notice = notice
        self.joined_s: float | None = None  # the vehicle time first heard
        self.speed = speed_mps
        self.armed = False
        self.last_hb_s = -math.inf
        self.last_sent: tuple[float, float] | None = None
        self.last_sent_s = -math.inf
        self._rearm = list(scen.rearm_s)  # the operator arms again at these times
        self._seen_ms: int | None = None  # the vehicle time last heard (SYSTEM_TIME)
        self._pumps_since = 0  # pumps since it: a vehicle that sends SYSTEM_TIME less often
        self._ahead: dict[float, tuple[float, float]] = {}  # commands at the coming pumps' t

    def pump(self) -> None:
        """One vehicle period: the vehicle's time is its last SYSTEM_TIME plus a period for
        every pump since (one pump per period), the commands are the next step's."""
        g = self.gcs
        g.drain()
        if self.joined_s is None and g.vehicle_time_ms is not None:
            self._joined(g.vehicle_time_ms / 1000.0)
        if g.vehicle_time_ms != self._seen_ms:
            self._seen_ms, self._pumps_since = g.vehicle_time_ms, 0
        else:
            self._pumps_since += 1
        if g.vehicle_time_ms is None:
            t = 0.0  # before the vehicle's clock is heard: the first step
        else:
            t = g.vehicle_time_ms / 1000.0 + (1 + self._pumps_since) * self.period_s
        if t - self.last_hb_s >= 1.0:
            g.heartbeat()
            self.last_hb_s = t
        if not self.armed:
            g.arm(True)
            self.armed = True
        while self._rearm and t >= self._rearm[0] - 1e-9:
            self._rearm.pop(0)
            g.arm(True)  # after a failsafe or a reset: arming is the operator's
        a, b = self._commands(t)
        if self.scen.controller == R_THETA:  # θ travels as the depth rate it gives
            b = -self.speed * math.sin(b)
        cmd = (a, b)
        if cmd != self.last_sent or t - self.last_sent_s >= INPUT_EVERY_S - 1e-9:
            g.setpoint(a, b)
            self.last_sent, self.last_sent_s = cmd, t

    def _joined(self, t_s: float) -> None:
        """The first vehicle time heard: beyond the first period (a vehicle that was running
        before this player), the part of the scenario before it is skipped; say so."""
        self.joined_s = t_s
        if self.notice is not None and t_s > 1.5 * self.period_s:
            end = self.scen.duration_s
            skipped = min(t_s, end)
            self.notice(f"the vehicle's clock was at {t_s:.1f} s when the console joined: the "
                        f"first {skipped:.1f} s of {self.scen.name} ({end:g} s) are not played "
                        "(start the console before the vehicle to play it all)")

    def _commands(self, t: float) -> tuple[float, float]:
        """scen.commands(t), looked up for a run of coming pumps at once: the times the next
        pumps will compute from the same vehicle clock, interpolated in one call (the same
        floats; a pump whose time was not foreseen computes its own)."""
        got = self._ahead.pop(t, None)
        if got is not None:
            return got
        if self._seen_ms is None:
            return self.scen.commands(t)
        base, n = self._seen_ms / 1000.0, self._pumps_since
        ts = [base + (1 + k) * self.period_s for k in range(n, n + COMMANDS_AHEAD)]
        if ts[0] != t:
            return self.scen.commands(t)
        self._ahead = dict(zip(ts, self.scen.commands_many(ts), strict=True))
        return self._ahead.pop(t)
