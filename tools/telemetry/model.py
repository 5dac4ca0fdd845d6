"""The core of the telemetry tap: bus traffic (and the operator link's packets) → one `Period` per
SYNC, plus text-log `Event`s (`TelemetryModel`). It does no I/O, reads no clock and knows nothing
of rerun, so that it works the same in the worker process and in the caller's, and the tests can
drive it frame by frame.

A period is the traffic of one SYNC: the frames the plant side sends before SYNC(k) (sensors,
FIN_STATUS, truth, heartbeats) and the firmware's answers after it (the DBC says who sends what).
Every period is one row of every per-period entity: nothing is sampled or dropped
(`tests/test_telemetry.py` reads the recording back and counts).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

from finhil.bus.codec import Decoder, Frame
from finhil.bus.load import frame_bits
from finhil.firmware_sim.app import FaultBit
from finhil.tools.telemetry import blueprint as lay
from finhil.tools.telemetry.link import LinkModel, LinkSample

LINK_WAIT_S = 3.0  # a period waits at most this long (wall time) for a followed link's reports


@dataclass
class Event:
    """One text-log entry."""

    tick: int
    sim_s: float
    wall_s: float
    level: str  # rerun TextLogLevel: INFO, WARN, ERROR
    text: str


@dataclass
class Period:
    """What the bus carried in one control period (one SYNC)."""

    tick: int
    sim_s: float
    wall_s: float
    frames: dict[str, Frame]
    commands: dict[str, float] = field(default_factory=dict)  # SI, the outputs commanded
    answered: bool = False  # a FIN_CMD with this tick arrived
    load_percent: float = 0.0  # bus load over the last simulated second (or since the start)
    frames_seen: int = 0  # the period's frames, SYNC and rejected ones included
    rejected: dict[str, int] = field(default_factory=dict)  # cumulative, by reason


class TelemetryModel:
    """Bus traffic → one `Period` per SYNC, plus events. No I/O, no clock, no rerun.

    `feed(msg, wall_s)` every frame in bus order; `drain()` takes the periods and events finished
    so far; `finish()` closes the last period. Commands: `scenario.commands(t)` (a
    `finhil.tools.session.scenario.Scenario`) or the schedule given to `set_commands`.
    """

    def __init__(self, *, period_s: float | None = None, scenario=None,
                 decoder: Decoder | None = None) -> None:
        self.dec = decoder or Decoder()
        db = self.dec.db
        sync = db.get_message_by_name("SYNC")
        self.period_s = period_s or sync.cycle_time / 1000.0
        attrs = db.dbc.attributes if db.dbc else {}
        self.bitrate = int(attrs["BusBitrate"].value) if "BusBitrate" in attrs else 500_000
        self._sync_id = sync.frame_id
        self._answers = {m.name for m in db.messages if "FIRMWARE" in (m.senders or ())}
        fw = db.get_message_by_name("FW_STATUS").get_signal_by_name("State")
        self.state_names = {int(k): str(v) for k, v in (fw.choices or {}).items()}
        self._answer_tick_bits = db.get_message_by_name("FIN_CMD").get_signal_by_name(
            "Tick").length

        self.fault_names = {int(f): f.name.lower().replace("_", " ") for f in FaultBit}
        self.scenario = scenario
        self.commanded: tuple[str, ...] = tuple(scenario.outputs) if scenario is not None else ()
        self._schedule: list[tuple[float, dict[str, float]]] = []
        self._pending: dict[str, Frame] = {}
        self._cur: Period | None = None
        self._bits = self._frames = 0  # the open period's traffic
        self._next_bits = self._next_frames = 0  # the plant side's, before the next SYNC
        self._window: deque[int] = deque(maxlen=max(1, round(1.0 / self.period_s)))
        self._periods: list[Period] = []
        self._events: list[Event] = []
        self._state: int | None = None
        self._faults = 0
        self._answering = True
        self._missing_since: int | None = None
        self._timeouts: dict[str, bool] = {}
        self._last_tick: int | None = None
        self._rejected_seen = 0
        self.late_answers = 0
        self.periods_total = 0
        self.link: LinkModel | None = None  # the operator link, once a packet of it arrives
        self._link_lags = False  # its packets come from a followed tlog: periods wait for them
        self._final = False

    # -------------------------------------------------------------------- input
    def set_commands(self, t: float, values: Mapping[str, float]) -> None:
        """Commands (SI, by output name: psidot, zdot, r, theta) in effect from sim time t on.
        Declare every output before the first period is written (its plot has one series per
        value)."""
        self._schedule.append((float(t), dict(values)))
        self._schedule.sort(key=lambda e: e[0])
        for name in values:
            if name not in self.commanded and name in lay.OUTPUTS:
                self.commanded = (*self.commanded, name)

    def add_event(self, t: float, level: str, text: str, wall_s: float = 0.0) -> None:
        """An event the bus does not carry (a fault injected on purpose, by the bench) at sim
        time t; `wall_s`: when the bench said so."""
        self._events.append(Event(round(t / self.period_s) if self.period_s else 0, float(t),
                                  float(wall_s), level, text))

    def commands_at(self, t: float) -> dict[str, float]:
        """The commanded outputs at sim time t (SI): as the operator link reported them when it
        carries them (what the firmware took, after its envelope and failsafe), else from the
        scenario or `set_commands`."""
        if self.scenario is not None:
            out = dict(zip(self.scenario.outputs, self.scenario.commands(t), strict=True))
        else:
            out = {}
            for t0, vals in self._schedule:
                if t0 > t + 1e-9:
                    break
                out.update(vals)
        if self.link is not None:
            for name in self.link.schedule:
                v = self.link.command_at(name, t)
                if v is None:
                    out.pop(name, None)
                else:
                    out[name] = v
        return out

    def feed_mavlink(self, record: bytes, in_order: bool = True) -> None:
        """One packet of the operator link, as a tlog record (8-byte µs stamp + packet).
        `in_order`: it came in its place among the bus frames (the vehicle's monitor, one
        process): it belongs to the open period; else (a followed tlog) its time comes from
        the vehicle's SYSTEM_TIME."""
        if self.link is None:
            self.link = LinkModel(self.period_s)
        now = None
        if in_order:
            now = self._cur.sim_s if self._cur is not None else 0.0
        else:
            self._link_lags = True
        self.link.feed(record, now)
        for e in self.link.events:
            self._events.append(Event(round(e.sim_s / self.period_s), e.sim_s, e.wall_s,
                                      e.level, e.text))
        self.link.events = []

    def drain_link(self) -> list[LinkSample]:
        """The operator link's rows since the last call."""
        if self.link is None:
            return []
        return self.link.drain()[0]

    def feed(self, msg, wall_s: float) -> None:
        """One frame (a can.Message or anything with its attributes), in bus order."""
        bits = frame_bits(min(max(int(msg.dlc), 0), 8), bool(msg.is_extended_id))
        fr = self.dec.decode(msg)
        if fr is None or (fr.name in self._answers and self._cur is not None):
            self._bits += bits  # the open period's (rejected frames: where they were seen)
            self._frames += 1
        else:  # the plant side's frames and SYNC: the coming period's
            self._next_bits += bits
            self._next_frames += 1
        if fr is None:
            return
        if fr.frame_id == self._sync_id:
            self._on_sync(fr, wall_s)
        elif fr.name in self._answers and self._cur is not None:
            if fr.name == "FIN_CMD":
                want = self._cur.tick % (1 << self._answer_tick_bits)
                if fr.raw["Tick"] != want:
                    self.late_answers += 1
                    self._event(self._cur, "WARN", f"late FIN_CMD (tick {fr.raw['Tick']} mod "
                                f"{1 << self._answer_tick_bits}) in period {self._cur.tick}")
                    return
                self._cur.answered = True
            self._cur.frames[fr.name] = fr
        else:
            self._pending[fr.name] = fr

    def finish(self) -> None:
        """Close the open period (the end of the run): every period can be drained now."""
        if self._cur is not None:
            self._commit(self._cur)
            self._cur = None
        self._final = True

    def drain(self) -> tuple[list[Period], list[Event]]:
        """The periods ready (`finished`) and the events since the last drain. A period's
        commands are looked up here: with a followed operator link, once the link's time has
        passed the period (its command reports are in), or `LINK_WAIT_S` of wall time after it;
        packets in order with the frames are in before their period closes."""
        k = self.finished
        p, self._periods = self._periods[:k], self._periods[k:]
        for q in p:
            q.commands = self.commands_at(q.sim_s)
        e, self._events = self._events, []
        return p, e

    @property
    def finished(self) -> int:
        """Periods finished and ready to drain."""
        n = len(self._periods)
        if self._final or not self._link_lags or not n:
            return n
        # covered: the link has reported a later period (SYSTEM_TIME(k) comes before the
        # period's command reports, so k itself is not in yet)
        covered = self.link.time_ms / 1000.0 - 1e-9 if self.link.time_ms is not None else -1.0
        oldest = self._periods[-1].wall_s - LINK_WAIT_S
        k = 0
        while k < n and (self._periods[k].sim_s < covered or self._periods[k].wall_s < oldest):
            k += 1
        return k

    # -------------------------------------------------------------------- periods
    def _on_sync(self, fr: Frame, wall_s: float) -> None:
        tick = fr.raw["Tick"]
        if self._cur is not None:
            self._commit(self._cur)
        self._bits, self._frames = self._next_bits, self._next_frames
        self._next_bits = self._next_frames = 0
        z = self._pending.get("DIAG_POS_Z")
        sim = z.signals["SimTimeMs"] / 1000.0 if z is not None else tick * self.period_s
        frames = self._pending
        frames["SYNC"] = fr
        self._pending = {}
        self._cur = Period(tick, sim, wall_s, frames)
        if self._last_tick is not None and tick != self._last_tick + 1:
            self._event(self._cur, "WARN", f"SYNC tick jumped from {self._last_tick} to {tick}")
        self._last_tick = tick

    def _commit(self, p: Period) -> None:
        """Finish a period: load, rejections, commands, events."""
        self._window.append(self._bits)
        p.frames_seen = self._frames
        p.load_percent = 100.0 * sum(self._window) / (len(self._window) * self.period_s) / (
            self.bitrate)
        if self.periods_total == 0:
            what = (f"scenario {self.scenario.name} ({self.scenario.controller})"
                    if self.scenario is not None else "no scenario")
            self._event(p, "INFO", f"telemetry from tick {p.tick}: {what}, control period "
                        f"{self.period_s:g} s, commanded: {', '.join(self.commanded) or 'none'}")
        p.rejected = dict(self.dec.rejected)
        total = sum(p.rejected.values())
        if total > self._rejected_seen:
            so_far = ", ".join(f"{r} {n}" for r, n in p.rejected.items() if n)
            self._event(p, "WARN", f"the tap rejected {total - self._rejected_seen} frame(s); "
                        f"so far: {so_far}")
            self._rejected_seen = total
        fw = p.frames.get("FW_STATUS")
        if fw is not None:
            self._firmware_events(p, fw)
        if not p.answered and self._answering:
            self._event(p, "WARN", f"no FIN_CMD answer to SYNC {p.tick}")
            self._answering, self._missing_since = False, p.tick
        elif p.answered and not self._answering:
            self._event(p, "INFO", f"FIN_CMD answers resumed at tick {p.tick} after "
                        f"{p.tick - (self._missing_since or p.tick)} period(s) without")
            self._answering = True
        fs = p.frames.get("FIN_STATUS")
        if fs is not None:
            for fin in ("Stern", "Rudder", "Sail"):
                to = bool(fs.raw[f"{fin}Timeout"])
                if to != self._timeouts.get(fin, False):
                    self._event(p, "WARN" if to else "INFO",
                                f"{fin.lower()} servo: " + ("no valid FIN_CMD: command timeout"
                                                            if to else "commands again"))
                    self._timeouts[fin] = to
        self.periods_total += 1
        self._periods.append(p)

    def _firmware_events(self, p: Period, fw: Frame) -> None:
        st = fw.raw["State"]
        if st != self._state:
            old = "none" if self._state is None else self.state_names.get(self._state,
                                                                            str(self._state))
            new = self.state_names.get(st, str(st))
            self._event(p, "ERROR" if new == "FAILSAFE" else "INFO",
                        f"firmware state {old} → {new}")
            self._state = st
        faults = fw.raw["Faults"]
        if faults != self._faults:
            for bit in range(8):
                m = 1 << bit
                name = self.fault_names.get(bit, f"bit {bit}")
                if faults & m and not self._faults & m:
                    self._event(p, "WARN", f"fault set: {name}")
                elif self._faults & m and not faults & m:
                    self._event(p, "INFO", f"fault cleared: {name}")
            self._faults = faults

    def _event(self, p: Period, level: str, text: str) -> None:
        self._events.append(Event(p.tick, p.sim_s, p.wall_s, level, text))
