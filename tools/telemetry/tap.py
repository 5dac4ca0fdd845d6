"""The telemetry tap (issue 9): listens passively to the CAN bus and the MAVLink operator link and
streams to rerun.

`TelemetryTap` is a python-can `Listener`. The plant node's time master hands it every frame of
the bus, sent or received, in bus order (`PlantNode(log=...)`; beside the candump `can.Logger`
through `FanOut`). The firmware's MAVLink endpoint hands it every packet in and out
(`MavlinkVehicle(monitor=tap.on_mavlink)`), or the tap follows the endpoint's tlog when the
firmware runs in another process (`follow_tlog`); `finhil.tools.telemetry.link` reads those. The tap
decodes the frames with its own `finhil.bus.codec.Decoder` (so it counts its own rejections), groups
them into control periods and records every period in a rerun recording:

- timelines `tick` (the SYNC tick), `sim_time` (DIAG_POS_Z.SimTimeMs, else tick x period: in
  lockstep the frames' timestamps) and `wall_time` (when the tap saw the period's SYNC);
- commanded against measured ψ̇, ż, r, θ and their errors (commanded − measured). The commands
  are not on the bus: they come from the operator link (the vehicle's NAMED_VALUE_FLOAT
  `<output>_cmd` reports: what the firmware took), else from the scenario or
  `set_commands(t, {...})` (held from t on). Measured: SENS_DEPTH.PsiDot, SENS_DEPTH.DepthRate,
  SENS_RATES.R, SENS_ATTITUDE.Theta;
- the operator link's own rows (ground-station setpoints and joystick, packets each way and the
  vehicle's rejections) and events (STATUSTEXT, the operator's commands and their answers);
- per fin FIN_CMD against the FIN_STATUS angle, with its rate-limit, position-limit and timeout
  flags; FW_STATUS saturation counters, state, faults and step time; bus load over the last
  simulated second (`bus.load.frame_bits` of every frame seen) and the tap's rejection counters;
- text-log events: firmware state changes, fault bits set and cleared, missing or late FIN_CMD
  answers, servo command timeouts, rejected frames, SYNC tick jumps;
- 3D: the track in the earth frame (DIAG_POS_XY/DIAG_POS_Z: x north, y east, z down; drawn
  with z down, coloured by depth) with the boat at its position in its attitude (DIAG_ATT);
  and the boat (hull, fairwater, fins at their actual angles, red while rate- or
  position-limited) pitched and rolled, its heading taken out, seen from port;
- the layout (`finhil.tools.telemetry.blueprint`).

A period is the traffic of one SYNC: the frames the plant side sends before SYNC(k) (sensors,
FIN_STATUS, truth, heartbeats) and the firmware's answers after it (the DBC says who sends what).
Every period is one row of every per-period entity: nothing is sampled or dropped
(`tests/test_telemetry.py` reads the recording back and counts).

Cost: decoding every frame in Python costs about a fifth of a lockstep run, more than the 15 %
the run may lose. So by default (`process=True`) the tap only packs each frame into a buffer
(~1 µs) and a worker process (`python -m finhil.tools.telemetry.tap --worker`, fed through a
pipe) decodes
and streams, in columns (`rr.send_columns`) of up to `chunk_steps` periods, on another core.
`process=False` does the same work in the caller's process (deterministic; tests, small runs).

Sinks: `save` (the default: DIR/telemetry.rrd only), `spawn` (also a local viewer),
`connect [URL]` (also a running viewer), `serve` (also the web viewer on 127.0.0.1). The file is
always written, by its own recording stream: a viewer that is missing, cannot start (no display)
or goes away gets one warning and the run goes on.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import importlib.util
import itertools
import math
import os
import pickle
import queue
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from urllib.parse import quote, urlsplit

import can
import numpy as np

from finhil.bus.codec import REASONS, Decoder, Frame, database
from finhil.bus.load import frame_bits
from finhil.tools.errors import UsageError
from finhil.tools.telemetry import blueprint as lay
from finhil.tools.telemetry.link import SERIES as LINK_SERIES
from finhil.tools.telemetry.link import LinkModel, LinkSample, TlogFollower

SINKS = ("save", "spawn", "connect", "serve")
RERUN_MODES = (*SINKS, "off")  # `--rerun`: a sink, or no recording at all
WORKER_START_S = 60.0  # the worker imports rerun and opens the file; it says "ready" or why not


class TelemetryError(UsageError):
    """The recording asked for cannot be written: the one-line reason (a run stops before it
    starts, exit status 2), with the way out."""

    def __init__(self, reason: str) -> None:
        super().__init__(f"{reason}; `--rerun off` runs without a recording")
        self.reason = reason
DEFAULT_FILE = "telemetry.rrd"
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
APPLICATION_ID = "finhil"
RAD_TO_DEG = 180.0 / math.pi

# one frame as the tap's front end packs it: bus timestamp, wall time, id, flags, dlc, data
# length, 8 data bytes
_REC = struct.Struct("<ddIBBB8s")
_F_EXT, _F_RTR, _F_ERR, _F_RX, _F_FD, _F_LONG = 1, 2, 4, 8, 16, 32
# one operator-link packet as the front end buffers it: how many frames of the frame buffer came
# before it (the order of the two), its length; then the tlog record
_MREC = struct.Struct("<IIB")  # ... and whether it came in order with the frames
LINK_WAIT_S = 3.0  # a period waits at most this long (wall time) for a followed link's reports


def _warn(text: str) -> None:
    sys.stderr.write(f"finhil telemetry: warning: {text}\n")
    sys.stderr.flush()


# ============================================================================ the core: periods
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


class _Rx:
    """The attributes of a can.Message that the Decoder reads (cheaper than a can.Message)."""

    __slots__ = ("arbitration_id", "data", "dlc", "is_error_frame", "is_extended_id", "is_fd",
                 "is_remote_frame", "timestamp")

    def __init__(self, ts: float, arb: int, flags: int, dlc: int, data: bytes) -> None:
        self.timestamp = ts
        self.arbitration_id = arb
        self.is_extended_id = bool(flags & _F_EXT)
        self.is_remote_frame = bool(flags & _F_RTR)
        self.is_error_frame = bool(flags & (_F_ERR | _F_LONG))  # longer than 8: malformed
        self.is_fd = bool(flags & _F_FD)
        self.dlc = dlc
        self.data = data


def pack(msg: can.Message, wall_s: float) -> bytes:
    """A frame as the front end buffers it (`unpack_all` reverses it)."""
    data = bytes(msg.data)
    flags = ((_F_EXT if msg.is_extended_id else 0) | (_F_RTR if msg.is_remote_frame else 0)
             | (_F_ERR if msg.is_error_frame else 0) | (_F_RX if msg.is_rx else 0)
             | (_F_FD if msg.is_fd else 0) | (_F_LONG if len(data) > 8 else 0))
    return _REC.pack(float(msg.timestamp or 0.0), wall_s, msg.arbitration_id & 0xFFFFFFFF,
                     flags, msg.dlc & 0xFF, min(len(data), 8), data[:8])


def unpack_all(buf: bytes) -> Iterable[tuple[_Rx, float]]:
    """(frame, wall time) for every packed frame in `buf`."""
    for ts, wall, arb, flags, dlc, n, data in _REC.iter_unpack(buf):
        yield _Rx(ts, arb, flags, dlc, data[:n]), wall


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
        from finhil.firmware_sim.app import Fault  # the fault bit numbers of FW_STATUS.Faults

        self.fault_names = {int(f): f.name.lower().replace("_", " ") for f in Fault}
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


# ============================================================================ rerun side
def quaternions(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Body → NED rotation R = Rz(ψ) Ry(θ) Rx(φ) as quaternions (x, y, z, w), n × 4."""
    cr, sr = np.cos(phi / 2), np.sin(phi / 2)
    cp, sp = np.cos(theta / 2), np.sin(theta / 2)
    cy, sy = np.cos(psi / 2), np.sin(psi / 2)
    return np.column_stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])


def _axis_quaternions(axis: list[float], angle: np.ndarray) -> np.ndarray:
    s, c = np.sin(angle / 2), np.cos(angle / 2)
    return np.column_stack([axis[0] * s, axis[1] * s, axis[2] * s, c])


def _depth_colors(z: np.ndarray) -> np.ndarray:
    """Shallow light cyan → deep violet, over the depth range shown."""
    span = float(z.max() - z.min()) if len(z) else 0.0
    f = (z - z.min()) / span if span > 1e-9 else np.zeros_like(z)
    a, b = np.array([120, 230, 255]), np.array([150, 40, 200])
    rgb = a[None, :] * (1 - f[:, None]) + b[None, :] * f[:, None]
    return np.column_stack([rgb, np.full(len(z), 255)]).astype(np.uint8)


def _nanos(seconds: np.ndarray) -> np.ndarray:
    """Seconds → exact integer nanoseconds (4.1 s is 4100000000 ns, not 4099999999)."""
    return np.rint(np.asarray(seconds, dtype=float) * 1e9).astype(np.int64).astype(
        "timedelta64[ns]")


Series = list[tuple[str, tuple[int, int, int], float]]  # (name, colour, width) per value


class RerunWriter:
    """Periods and events → rerun entities, in columns; one or more recording streams (the file
    first: a viewer stream that fails is dropped with one warning, the file goes on).

    A plotted entity carries all its series in one row per period (`series()`: e.g. commanded,
    measured, error), NaN where a frame of the period was missing; a row is written for every
    period that carried any of them."""

    def __init__(self, streams: list, *, commanded: tuple[str, ...], length_m: float,
                 warn: Callable[[str], None] = _warn, track_max_points: int = 5000,
                 period_s: float = 0.1) -> None:
        import rerun as rr

        self.rr = rr
        self.period_s = period_s
        self.streams = list(streams)
        self.warn = warn
        self.commanded = commanded
        self.shape = lay.BoatShape(length_m)
        self.track_max_points = track_max_points
        self._track: list[np.ndarray] = []
        self.rows_sent: dict[str, int] = {}
        self._static()

    # -------------------------------------------------------------------- plumbing
    def _each(self, fn: Callable) -> None:
        for i, rec in enumerate(list(self.streams)):
            try:
                fn(rec)
            except Exception as exc:  # a viewer that went away must not stop the recording
                if i == 0:
                    raise
                self.warn(f"viewer stream dropped ({exc}); the recording goes on to the file")
                self.streams.remove(rec)

    def _log_static(self, path: str, *archetypes) -> None:
        self._each(lambda rec: rec.log(path, *archetypes, static=True))

    def _send(self, path: str, idx: list, columns, count: int | None = None) -> None:
        self._each(lambda rec: self.rr.send_columns(path, indexes=idx, columns=columns,
                                                    recording=rec))
        if count is not None:
            self.rows_sent[path] = self.rows_sent.get(path, 0) + count

    def series(self) -> dict[str, Series]:
        """The plotted entities: path → its series, in the order of each row's values."""
        out: dict[str, Series] = {}
        for name, (path, _f, label) in lay.OUTPUTS.items():
            cmd = name in self.commanded
            out[path] = ([(f"{label} commanded", lay.COMMANDED, 2.0)] if cmd else []) + [
                (f"{label} measured", lay.MEASURED, 1.5)] + (
                [(f"{label} error", lay.ERROR, 1.0)] if cmd else [])
        for fin, path in lay.FIN_ENTITIES.items():
            out[path] = [(f"{fin} commanded (FIN_CMD)", lay.COMMANDED, 2.0),
                         (f"{fin} actual (FIN_STATUS)", lay.MEASURED, 1.5)]
        out[lay.DEPTH] = [("depth sensor", lay.MEASURED, 1.5),
                          ("depth truth (DIAG_POS_Z)", lay.TRUTH, 1.5)]
        palette = [(31, 119, 180), (255, 127, 14), (44, 160, 44)]
        out[lay.FIN_LIMITS] = [(f"{fin} {flag}", palette[i], 1.0 + 0.75 * j)
                               for i, fin in enumerate(lay.FIN_ORDER)
                               for j, flag in enumerate(lay.FIN_FLAGS)]
        out[lay.SATURATION] = [("state saturations", (148, 103, 189), 1.5),
                               ("rate-limit events", (255, 127, 14), 1.5),
                               ("position-limit events", (214, 39, 40), 1.5)]
        out[lay.REJECTED] = [("total", (214, 39, 40), 2.0)] + [
            (r.replace("_", " "), (100 + 20 * i, 110, 210 - 20 * i), 1.0)
            for i, r in enumerate(REASONS)]
        for path, name in ((lay.FW_STATE, "state"), (lay.FW_FAULTS, "fault bits"),
                           (lay.FW_STEP_TIME, "step time (µs)"),
                           (lay.FW_ANSWERED, "FIN_CMD answered (1/0)"),
                           (lay.BUS_LOAD, "bus load (%)"),
                           (lay.BUS_FRAMES, "frames per period")):
            out[path] = [(name, (31, 119, 180), 1.5)]
        out.update(LINK_SERIES)
        return out

    def _static(self) -> None:
        rr = self.rr
        sh = self.shape
        L = sh.length_m
        for root in (lay.WORLD, lay.ATTITUDE):
            self._log_static(root, rr.ViewCoordinates.RIGHT_HAND_Z_DOWN)
        c, h = sh.hull()
        self._log_static(f"{lay.BODY}/hull", rr.Ellipsoids3D(
            centers=[c], half_sizes=[h], colors=[(150, 160, 175)], fill_mode="solid"))
        c, h = sh.fairwater()
        self._log_static(f"{lay.BODY}/fairwater", rr.Boxes3D(
            centers=[c], half_sizes=[h], colors=[(120, 130, 145)], fill_mode="solid"))
        for fin, (_pos, _axis, half) in sh.fins().items():
            self._log_static(f"{lay.BODY}/{fin}_fin", rr.Boxes3D(
                half_sizes=[half], fill_mode="solid"))
        a = 0.75 * L
        self._log_static(f"{lay.ATTITUDE}/level", rr.Arrows3D(
            vectors=[[a, 0, 0], [0, a, 0], [0, 0, a / 2]],
            colors=[(230, 80, 80), (80, 200, 80), (90, 140, 255)],
            labels=["ahead (level)", "starboard", "down"], show_labels=True))
        c, h = sh.hull()
        self._log_static(f"{lay.WORLD_SUB}/marker", rr.Ellipsoids3D(
            centers=[c], half_sizes=[h], colors=[(255, 200, 80)], fill_mode="solid"))
        for path, series in self.series().items():
            self._log_static(path, rr.SeriesLines(names=[n for n, _c, _w in series],
                                                  colors=[c for _n, c, _w in series],
                                                  widths=[w for _n, _c, w in series]))

    # -------------------------------------------------------------------- rows
    def write(self, periods: list[Period], events: list[Event],
              link: list[LinkSample] = ()) -> None:
        """Send these periods, events and operator-link rows."""
        rr = self.rr
        if periods:
            self._write_periods(periods)
        by_path: dict[str, list[LinkSample]] = {}
        for s in link:
            by_path.setdefault(s.path, []).append(s)
        for path, rows in by_path.items():
            sim = np.array([s.sim_s for s in rows])
            idx = [rr.TimeColumn(lay.TICK, sequence=np.round(sim / self.period_s).astype(
                       np.int64)),
                   rr.TimeColumn(lay.SIM_TIME, duration=_nanos(sim)),
                   rr.TimeColumn(lay.WALL_TIME, timestamp=[s.wall_s for s in rows])]
            M = np.array([s.values for s in rows], dtype=float)
            self._send(path, idx, rr.Scalars.columns(scalars=M.ravel()).partition(
                np.full(len(rows), M.shape[1], dtype=np.int32)), len(rows))
        if events:
            idx = [rr.TimeColumn(lay.TICK, sequence=[e.tick for e in events]),
                   rr.TimeColumn(lay.SIM_TIME, duration=_nanos(np.array([e.sim_s
                                                                          for e in events]))),
                   rr.TimeColumn(lay.WALL_TIME, timestamp=[e.wall_s for e in events])]
            self._send(lay.EVENTS, idx, rr.TextLog.columns(text=[e.text for e in events],
                                                           level=[e.level for e in events]),
                       len(events))

    def _write_periods(self, periods: list[Period]) -> None:
        rr = self.rr
        n = len(periods)
        ticks = np.array([p.tick for p in periods], dtype=np.int64)
        sim = np.array([p.sim_s for p in periods])
        wall = np.array([p.wall_s for p in periods])
        frames: dict[str, tuple[np.ndarray, list[Frame]]] = {}

        def index(sel: np.ndarray | None) -> list:
            t, s, w = (ticks, sim, wall) if sel is None else (ticks[sel], sim[sel], wall[sel])
            return [rr.TimeColumn(lay.TICK, sequence=t),
                    rr.TimeColumn(lay.SIM_TIME, duration=_nanos(s)),
                    rr.TimeColumn(lay.WALL_TIME, timestamp=w)]

        def frame(name: str) -> tuple[np.ndarray, list[Frame]]:
            if name not in frames:
                sel = [i for i, p in enumerate(periods) if name in p.frames]
                frames[name] = (np.array(sel, dtype=np.int64), [periods[i].frames[name]
                                                                for i in sel])
            return frames[name]

        def signal(name: str, sig: str, scale: float = 1.0, raw: bool = False) -> np.ndarray:
            """The signal over all periods (NaN where the frame was missing)."""
            sel, frs = frame(name)
            out = np.full(n, math.nan)
            out[sel] = np.fromiter(((f.raw if raw else f.signals)[sig] for f in frs), float,
                                   len(frs)) * scale
            return out

        def scalars(path: str, *cols: np.ndarray) -> None:
            M = np.column_stack(cols)
            rows = np.flatnonzero(~np.all(np.isnan(M), axis=1))
            if not len(rows):
                return
            k = M.shape[1]
            sel = None if len(rows) == n else rows
            self._send(path, index(sel), rr.Scalars.columns(scalars=M[rows].ravel()).partition(
                np.full(len(rows), k, dtype=np.int32)), len(rows))

        measured = {"psidot": ("SENS_DEPTH", "PsiDot"), "zdot": ("SENS_DEPTH", "DepthRate"),
                    "r": ("SENS_RATES", "R"), "theta": ("SENS_ATTITUDE", "Theta")}
        for name, (fname, sig) in measured.items():
            path, unit, _label = lay.OUTPUTS[name]
            y = signal(fname, sig, unit)
            if name in self.commanded:
                c = np.array([p.commands.get(name, math.nan) for p in periods]) * unit
                scalars(path, c, y, c - y)
            else:
                scalars(path, y)
        for fin, path in lay.FIN_ENTITIES.items():
            cap = fin.capitalize()
            scalars(path, signal("FIN_CMD", cap, RAD_TO_DEG),
                    signal("FIN_STATUS", f"{cap}Angle", RAD_TO_DEG))
        scalars(lay.FIN_LIMITS, *[signal("FIN_STATUS", f"{fin.capitalize()}{sig}", raw=True)
                                  for fin in lay.FIN_ORDER
                                  for sig in ("RateLimited", "PosLimited", "Timeout")])
        scalars(lay.DEPTH, signal("SENS_DEPTH", "Depth"), signal("DIAG_POS_Z", "Z"))
        scalars(lay.SATURATION, *[signal("FW_STATUS", s, raw=True)
                                  for s in ("SatState", "SatRate", "SatPos")])
        scalars(lay.FW_STATE, signal("FW_STATUS", "State", raw=True))
        scalars(lay.FW_FAULTS, signal("FW_STATUS", "Faults", raw=True))
        scalars(lay.FW_STEP_TIME, signal("FW_STATUS", "StepTimeUs", raw=True))
        scalars(lay.FW_ANSWERED, np.array([1.0 if p.answered else 0.0 for p in periods]))
        scalars(lay.BUS_LOAD, np.array([p.load_percent for p in periods]))
        scalars(lay.BUS_FRAMES, np.array([float(p.frames_seen) for p in periods]))
        rej = np.array([[p.rejected.get(r, 0) for r in REASONS] for p in periods], dtype=float)
        scalars(lay.REJECTED, rej.sum(axis=1), *rej.T)
        self._write_3d(n, index, frame, signal)

    def _write_3d(self, n: int, index, frame, signal) -> None:
        rr = self.rr
        att = np.column_stack([signal("DIAG_ATT", s) for s in ("Phi", "Theta", "Psi")])
        has_att = ~np.isnan(att[:, 0])
        q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        q[has_att] = quaternions(att[has_att, 0], att[has_att, 1], att[has_att, 2])
        sel_a = np.flatnonzero(has_att)
        if len(sel_a):  # the attitude view: pitch and roll, heading taken out (the track has it)
            level = quaternions(att[sel_a, 0], att[sel_a, 1], np.zeros(len(sel_a)))
            self._send(lay.BODY, index(sel_a), rr.Transform3D.columns(quaternion=level),
                       len(sel_a))
        sel_f, frs = frame("FIN_STATUS")
        if len(sel_f):
            for fin, (pos, axis, _half) in self.shape.fins().items():
                cap = fin.capitalize()
                ang = np.array([f.signals[f"{cap}Angle"] for f in frs])
                limited = np.array([bool(f.raw[f"{cap}RateLimited"] or f.raw[f"{cap}PosLimited"])
                                    for f in frs])
                colors = np.where(limited[:, None], np.array([230, 40, 40, 255]),
                                  np.array([255, 170, 60, 255])).astype(np.uint8)
                path = f"{lay.BODY}/{fin}_fin"
                self._send(path, index(sel_f), rr.Transform3D.columns(
                    translation=np.tile(pos, (len(sel_f), 1)),
                    quaternion=_axis_quaternions(axis, ang)), len(sel_f))
                self._send(path, index(sel_f), rr.Boxes3D.columns(colors=colors))
        pos = np.column_stack([signal("DIAG_POS_XY", "X"), signal("DIAG_POS_XY", "Y"),
                               signal("DIAG_POS_Z", "Z")])
        sel_p = np.flatnonzero(~np.isnan(pos).any(axis=1))
        if not len(sel_p):
            return
        self._send(lay.WORLD_SUB, index(sel_p), rr.Transform3D.columns(
            translation=pos[sel_p], quaternion=q[sel_p]), len(sel_p))
        # the track so far, once per chunk, at the chunk's last position (thinned when long)
        self._track.append(pos[sel_p])
        track = np.concatenate(self._track)
        if len(track) > self.track_max_points:
            stride = math.ceil(len(track) / self.track_max_points)
            track = np.concatenate([track[:-1:stride], track[-1:]])
        last = sel_p[-1:]
        self._send(lay.WORLD_TRACK, index(last), rr.Points3D.columns(
            positions=track, colors=_depth_colors(track[:, 2]),
            radii=np.full(len(track), -1.5, dtype=np.float32)).partition([len(track)]))
        extent = float(np.ptp(track, axis=0).max()) if len(track) > 1 else 0.0
        k = max(1.0, 0.06 * extent / self.shape.length_m)  # the marker is drawn k times larger
        self._send(f"{lay.WORLD_SUB}/marker", index(last),
                   rr.Transform3D.columns(scale=[[k, k, k]]))
        a = max(extent * 0.15, self.shape.length_m)
        self._send(f"{lay.WORLD}/axes", index(last), rr.Arrows3D.columns(
            vectors=[[a, 0, 0], [0, a, 0], [0, 0, a / 3]], origins=[track[0]] * 3,
            colors=[(230, 80, 80), (80, 200, 80), (90, 140, 255)],
            labels=["north", "east", "depth (down)"]).partition([3]))

    def flush(self, timeout_s: float = 30.0) -> None:
        """Push everything to the sinks (a viewer that does not take it is dropped)."""
        self._each(lambda rec: rec.flush(timeout_sec=timeout_s))

    def close(self) -> None:
        """Flush and close every stream (writes the file's footer)."""
        with contextlib.suppress(Exception):
            self.flush()
        for rec in self.streams:
            with contextlib.suppress(Exception):
                rec.disconnect()
        self.streams = []


# ============================================================================ back end
@dataclass
class TelemetryConfig:
    """Everything the tap's back end needs (picklable: it goes to the worker process)."""

    path: Path
    viewer_url: str | None = None
    scenario: object | None = None
    period_s: float | None = None
    length_m: float = 90.0
    chunk_steps: int = 600
    flush_interval_s: float = 0.5
    recording_id: str = field(default_factory=lambda: str(uuid.uuid4()))
    recording_name: str | None = None
    commanded: tuple[str, ...] = ()  # outputs that set_commands will give (no scenario)


class Backend:
    """The model and the writer together: frames in, rerun out (in whichever process)."""

    def __init__(self, cfg: TelemetryConfig, warn: Callable[[str], None] = _warn) -> None:
        import rerun as rr

        self.cfg = cfg
        self.warnings: list[str] = []
        self._warned: set[str] = set()
        self._warn_out = warn
        self.model = TelemetryModel(period_s=cfg.period_s, scenario=cfg.scenario)
        if cfg.commanded and cfg.scenario is None:
            self.model.commanded = tuple(cfg.commanded)
        scen = cfg.scenario
        bp = lay.blueprint(self.model.commanded,
                           getattr(scen, "duration_s", None) if scen is not None else None,
                           cfg.length_m)
        file_rec = rr.RecordingStream(APPLICATION_ID, recording_id=cfg.recording_id)
        Path(cfg.path).parent.mkdir(parents=True, exist_ok=True)
        file_rec.set_sinks(rr.FileSink(str(cfg.path)), default_blueprint=bp)
        streams = [file_rec]
        if cfg.viewer_url:
            try:
                v = rr.RecordingStream(APPLICATION_ID, recording_id=cfg.recording_id)
                v.connect_grpc(cfg.viewer_url, default_blueprint=bp)
                streams.append(v)
            except Exception as exc:
                self.warn(f"cannot stream to the viewer at {cfg.viewer_url} ({exc}); "
                          f"recording to {cfg.path} only")
        if cfg.recording_name:
            for s in streams:
                s.send_recording_name(cfg.recording_name)
        self.writer = RerunWriter(streams, commanded=self.model.commanded,
                                  length_m=cfg.length_m, warn=self.warn,
                                  period_s=self.model.period_s)
        self._last_write = time.monotonic()

    def warn(self, text: str) -> None:
        """Warn once per kind of trouble (its text up to the first parenthesis)."""
        key = text.split("(")[0]
        if key in self._warned:
            return
        self._warned.add(key)
        self.warnings.append(text)
        self._warn_out(text)

    def feed(self, msg, wall_s: float) -> None:
        """One frame."""
        self.model.feed(msg, wall_s)
        if self.model.finished:
            self._maybe_write()

    def feed_mavlink(self, record: bytes, in_order: bool = True) -> None:
        """One operator-link packet (a tlog record)."""
        self.model.feed_mavlink(record, in_order)

    def feed_packed(self, buf: bytes, link: bytes = b"") -> None:
        """A buffer of packed frames (`pack`) and the link records that came among them
        (`_MREC` + record each: the number of frames before it), in their order."""
        frames = unpack_all(buf)
        done = 0
        i = 0
        while i < len(link):
            before, n, in_order = _MREC.unpack_from(link, i)
            i += _MREC.size
            for rx, wall in itertools.islice(frames, before - done):
                self.model.feed(rx, wall)
            done = max(done, before)
            self.model.feed_mavlink(bytes(link[i:i + n]), bool(in_order))
            i += n
        for rx, wall in frames:
            self.model.feed(rx, wall)
        self._maybe_write()

    def set_commands(self, t: float, values: Mapping[str, float]) -> None:
        self.model.set_commands(t, values)

    def _maybe_write(self) -> None:
        n = self.model.finished
        if n and (n >= self.cfg.chunk_steps
                  or time.monotonic() - self._last_write >= self.cfg.flush_interval_s):
            self.writer.write(*self.model.drain(), self.model.drain_link())
            self._last_write = time.monotonic()

    def close(self) -> dict:
        """The last period, the rest of the rows, the file closed; returns the tap's stats."""
        self.model.finish()
        self.writer.write(*self.model.drain(), self.model.drain_link())
        self.writer.close()
        link = self.model.link
        return {"periods": self.model.periods_total, "rejected": dict(self.model.dec.rejected),
                "link": ({"commanded": sorted(link.schedule), **dict(link.counts)}
                         if link is not None else {}),
                "accepted": dict(self.model.dec.accepted),
                "late_answers": self.model.late_answers, "rows": dict(self.writer.rows_sent),
                "warnings": list(self.warnings)}


_LEN = struct.Struct("<I")


def _send_msg(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_LEN.pack(len(data)) + data)


def _recv_msg(stream):
    head = stream.read(_LEN.size)
    if len(head) < _LEN.size:
        return None
    (n,) = _LEN.unpack(head)
    data = stream.read(n)
    return pickle.loads(data) if len(data) == n else None


def worker_main(inp=None, out=None) -> int:
    """The worker process (`python -m finhil.tools.telemetry.tap --worker`): a pickled
    TelemetryConfig,
    then ("frames", bytes, link bytes) / ("commands", t, dict) messages on stdin until ("stop",)
    or EOF; the stats, pickled, on stdout. Only this process imports rerun."""
    inp = inp or sys.stdin.buffer
    if out is None:  # keep fd 1 for the result; anything printed goes to stderr
        out = os.fdopen(os.dup(1), "wb")
        os.dup2(2, 1)
        with contextlib.suppress(OSError, AttributeError):
            os.nice(10)  # on a busy machine the run comes first; the worker catches up at stop
    cfg = _recv_msg(inp)
    try:
        be = Backend(cfg)
    except Exception as exc:  # the front end raises TelemetryError with this and stops us
        _send_msg(out, {"error": f"{type(exc).__name__}: {exc}"})
        out.flush()
        return 1
    _send_msg(out, {"ready": True})
    out.flush()
    error = None
    while (msg := _recv_msg(inp)) is not None and msg[0] != "stop":
        try:
            if msg[0] == "frames":
                be.feed_packed(*msg[1:])
            elif msg[0] == "commands":
                be.set_commands(msg[1], msg[2])
        except Exception as exc:  # keep draining: the run must not notice
            if error is None:
                error = f"telemetry failed: {type(exc).__name__}: {exc}"
                be.warn(error)
    try:
        stats = be.close()
    except Exception as exc:
        stats = {"error": f"telemetry could not close the recording: {exc}"}
    if error:
        stats["error"] = error
    _send_msg(out, stats)
    out.flush()
    return 0


# ============================================================================ viewers
def rerun_binary() -> str | None:
    """The rerun viewer binary itself (the `rerun` on PATH may be a Python wrapper whose child
    outlives it when the wrapper is stopped)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).with_name("rerun.exe" if sys.platform == "win32" else "rerun")
        if exe.is_file() and os.access(exe, os.X_OK):
            return str(exe)
    return shutil.which("rerun")


def has_display() -> bool:
    """Whether a native window can be opened (Linux: X11 or Wayland)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_open(host: str, port: int, timeout_s: float = 0.3) -> bool:
    """Whether something listens on host:port."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def wait_port(host: str, port: int, timeout_s: float, proc: subprocess.Popen | None = None,
              settle_s: float = 0.0) -> bool:
    """Wait until host:port listens (and `proc`, if given, is still alive `settle_s` later)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc is not None and proc.poll() is not None:
            return False
        if port_open(host, port):
            if settle_s:
                time.sleep(settle_s)
                return proc is None or proc.poll() is None
            return True
        time.sleep(0.05)
    return False


def url_host_port(url: str) -> tuple[str, int]:
    """(host, port) of a rerun gRPC URL such as rerun+http://127.0.0.1:9876/proxy."""
    parts = urlsplit(url)
    return parts.hostname or "127.0.0.1", parts.port or 9876


def stop_process(proc: subprocess.Popen | None, timeout_s: float = 5.0) -> None:
    """Stop a process this module started (terminate, then kill)."""
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout_s)


@dataclass
class WebServer:
    """`rerun --serve-web` on 127.0.0.1 (started by this module): gRPC in, the web viewer out."""

    proc: subprocess.Popen
    grpc_port: int
    web_port: int

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"

    @property
    def viewer_url(self) -> str:
        return f"http://127.0.0.1:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    def stop(self) -> None:
        stop_process(self.proc)


def start_web_server(rrd: Path | None = None, *, grpc_port: int | None = None,
                     web_port: int | None = None, timeout_s: float = 20.0,
                     quiet: bool = True) -> WebServer | None:
    """Start the web viewer server on 127.0.0.1 (serving `rrd`, if given: the viewer binary
    itself, so stopping it stops everything); None if it cannot start."""
    exe = rerun_binary()
    if exe is None:
        return None
    g, w = grpc_port or free_port(), web_port or free_port()
    argv = [exe, "--serve-web", "--bind", "127.0.0.1", "--port", str(g), "--web-viewer-port",
            str(w)]
    if rrd is not None:
        argv.append(str(rrd))
    env = dict(os.environ)
    env.setdefault("RERUN_ANALYTICS", "0")
    out = subprocess.DEVNULL if quiet else None
    proc = subprocess.Popen(argv, stdout=out, stderr=out, stdin=subprocess.DEVNULL, env=env)
    if not (wait_port("127.0.0.1", w, timeout_s, proc) and
            wait_port("127.0.0.1", g, timeout_s, proc)):
        stop_process(proc)
        return None
    return WebServer(proc, g, w)


def spawn_viewer(port: int = 9876, timeout_s: float = 10.0) -> tuple[str | None, str]:
    """Start a native viewer listening on `port` (like `rr.spawn`, with a handle, so a viewer
    that cannot open its window is noticed); (gRPC URL or None, why not)."""
    if not has_display():
        return None, "no display for a local viewer (DISPLAY and WAYLAND_DISPLAY unset)"
    exe = rerun_binary()
    if exe is None:
        return None, "no rerun viewer binary found"
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    if port_open("127.0.0.1", port):
        return url, ""  # a viewer is already there: use it
    proc = subprocess.Popen([exe, "--port", str(port), "--memory-limit", "75%"],
                            stdin=subprocess.DEVNULL, start_new_session=True)
    if not wait_port("127.0.0.1", port, timeout_s, proc, settle_s=1.0):
        stop_process(proc)
        return None, f"the viewer did not start (exit status {proc.returncode})"
    return url, ""


# ============================================================================ the tap
class TelemetryTap(can.Listener):
    """The telemetry tap: a python-can Listener that records every frame of the bus to rerun.

    `path`: the .rrd file (always written); `sink`: save | spawn | connect | serve; `url`: the
    viewer for `connect` (default DEFAULT_CONNECT_URL); `scenario`: the command schedule (else
    call `set_commands`; name its outputs in `commanded` up front); `period_s`: the control
    period (default: the DBC's SYNC cycle time); `length_m`: the boat's length for the 3D drawing;
    `process`: decode and stream in a worker process (the default; see the module docstring);
    `keep_serving`: for `serve`, leave the web viewer up after `stop()` until `hold()` returns.
    Never raises into the bus loop: trouble is a warning (`warnings`), once.
    """

    def __init__(self, path: str | Path, *, sink: str = "save", url: str | None = None,
                 scenario=None, commanded: tuple[str, ...] = (), period_s: float | None = None,
                 length_m: float = 90.0, process: bool = True, chunk_steps: int = 600,
                 flush_interval_s: float = 0.5, recording_name: str | None = None,
                 keep_serving: bool = False, warn: Callable[[str], None] = _warn) -> None:
        if sink not in SINKS:
            raise ValueError(f"telemetry sink must be one of {', '.join(SINKS)}, not {sink!r}")
        self.path = Path(path)
        self.sink = sink
        self.warnings: list[str] = []
        self._warn_out = warn
        self.server: WebServer | None = None
        self.keep_serving = keep_serving
        self.stats: dict = {}
        self._stopped = False
        self._dead = False
        self.viewer_url = self._open_viewer(sink, url)
        self.cfg = TelemetryConfig(self.path, self.viewer_url, scenario, period_s, length_m,
                                   chunk_steps, flush_interval_s, recording_name=recording_name,
                                   commanded=tuple(commanded))
        self._sync_id = database().get_message_by_name("SYNC").frame_id
        self._lock = threading.Lock()  # the bus loop and the link may call from two threads
        self._buf = bytearray()
        self._link = bytearray()  # operator-link records among the frames (`_MREC` + record)
        self._followers: list[TlogFollower] = []
        self._syncs = 0
        self._last_ship = time.monotonic()
        self._proc: subprocess.Popen | None = None
        self._backend: Backend | None = None
        try:
            if process:
                self._start_worker()
            else:
                try:
                    self._backend = Backend(self.cfg, warn=self._warn)
                except Exception as exc:
                    raise TelemetryError(f"{type(exc).__name__}: {exc}") from None
        except TelemetryError as exc:
            if self.server is not None:
                self.server.stop()
            raise TelemetryError(f"the recording {self.path} cannot be written ({exc.reason})"
                                 ) from None
        atexit.register(self._atexit)

    # -------------------------------------------------------------------- sinks
    def _warn(self, text: str) -> None:
        if text not in self.warnings:
            self.warnings.append(text)
            self._warn_out(text)

    def _open_viewer(self, sink: str, url: str | None) -> str | None:
        """The gRPC URL of the viewer to stream to besides the file, or None (warned)."""
        if sink == "save":
            return None
        if sink == "connect":
            url = url or DEFAULT_CONNECT_URL
            host, port = url_host_port(url)
            if not port_open(host, port):
                self._warn(f"no viewer listening at {url}; recording to {self.path} only")
                return None
            return url
        if sink == "spawn":
            got, why = spawn_viewer()
            if got is None:
                self._warn(f"{why}; recording to {self.path} only (open it later with "
                           f"`finhil view {self.path.parent}`)")
            return got
        self.server = start_web_server()
        if self.server is None:
            self._warn(f"the web viewer could not start; recording to {self.path} only")
            return None
        sys.stderr.write(f"finhil telemetry: web viewer at {self.server.viewer_url}\n")
        return self.server.grpc_url

    def _start_worker(self) -> None:
        """The worker: `python -m finhil.tools.telemetry.tap --worker`, fed through a pipe by a
        thread
        (the bus loop never waits for the pipe)."""
        self._proc = subprocess.Popen([sys.executable, "-m", __name__, "--worker"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._queue.put(self.cfg)
        self._feeder = threading.Thread(target=self._feed_worker, name="finhil-telemetry-feed",
                                        daemon=True)
        self._feeder.start()
        answer: list = []
        reader = threading.Thread(target=lambda: answer.append(_recv_msg(self._proc.stdout)),
                                  daemon=True)
        reader.start()
        reader.join(WORKER_START_S)
        got = answer[0] if answer else None
        if isinstance(got, dict) and got.get("ready"):
            return
        self._queue.put(None)
        stop_process(self._proc)
        if reader.is_alive():
            raise TelemetryError(f"the telemetry worker did not start in {WORKER_START_S:g} s")
        if isinstance(got, dict) and "error" in got:
            raise TelemetryError(got["error"])
        raise TelemetryError(f"the telemetry worker exited with status {self._proc.returncode}")

    def _feed_worker(self) -> None:
        stdin = self._proc.stdin
        while True:
            item = self._queue.get()
            if item is None:
                break
            if self._dead:
                continue
            try:
                _send_msg(stdin, item)
                if not isinstance(item, tuple) or item[0] == "stop":
                    stdin.flush()  # the config (the worker answers "ready") and the stop
            except (BrokenPipeError, OSError, ValueError):
                self._dead = True
                self._warn("the telemetry worker is gone; the run goes on without telemetry")
        with contextlib.suppress(OSError, ValueError):
            stdin.close()

    # -------------------------------------------------------------------- listener
    def on_message_received(self, msg: can.Message) -> None:
        """One frame of the bus (sent or received), in bus order."""
        try:
            with self._lock:
                if self._stopped:
                    return
                if self._backend is not None:
                    self._backend.feed(msg, time.time())
                    return
                self._buf += pack(msg, time.time())
                if msg.arbitration_id == self._sync_id:
                    self._syncs += 1
                    if self._syncs >= 64 or len(self._buf) > 65536:
                        now = time.monotonic()
                        if len(self._buf) > 65536 or now - self._last_ship >= (
                                self.cfg.flush_interval_s / 2):
                            self._ship(now)
        except Exception as exc:  # never into the bus loop
            self._warn(f"telemetry dropped a frame ({type(exc).__name__}: {exc})")

    def on_mavlink(self, record: bytes, in_order: bool = True) -> None:
        """One packet of the operator link, in or out, as a tlog record (8-byte big-endian µs
        + the packet): `MavlinkVehicle(monitor=tap.on_mavlink)` hands over every one, in its
        order with the bus frames in cooperative lockstep; in real time (the firmware in its own
        thread may poll before the tap has seen the SYNC) and from a followed tlog
        (`follow_tlog`) they are not: `in_order=False`, and their time is SYSTEM_TIME's."""
        try:
            with self._lock:
                if self._stopped:
                    return
                if self._backend is not None:
                    self._backend.feed_mavlink(bytes(record), in_order)
                    return
                self._link += _MREC.pack(len(self._buf) // _REC.size, len(record), in_order)
                self._link += record
        except Exception as exc:  # never into the link's loop
            self._warn(f"telemetry dropped a link packet ({type(exc).__name__}: {exc})")

    def monitor(self, *, in_order: bool) -> Callable[[bytes], None]:
        """`on_mavlink` for one source of link packets: the vehicle's monitor (in order in
        cooperative lockstep, not in real time) or a followed tlog (never)."""
        return self.on_mavlink if in_order else lambda record: self.on_mavlink(record, False)

    def follow_tlog(self, path: str | Path) -> None:
        """Listen to an operator link in another process through the tlog it appends to."""
        self._followers.append(TlogFollower(path, self.monitor(in_order=False)))

    def _ship(self, now: float) -> None:
        if (self._buf or self._link) and not self._dead:
            self._queue.put(("frames", bytes(self._buf), bytes(self._link)))
        self._buf = bytearray()
        self._link = bytearray()
        self._syncs = 0
        self._last_ship = now

    def set_commands(self, t: float, values: Mapping[str, float]) -> None:
        """Operator commands (SI, by output: psidot, zdot, r, theta) in effect from sim time t
        (the bus does not carry them)."""
        with self._lock:
            if self._stopped:
                return
            if self._backend is not None:
                self._backend.set_commands(t, values)
                return
            self._ship(time.monotonic())  # keep the order: the frames so far, then the command
            if not self._dead:
                self._queue.put(("commands", float(t), dict(values)))

    def on_error(self, exc: Exception) -> None:
        """python-can Listener API: a bus error is a warning here."""
        self._warn(f"bus error seen by the telemetry tap ({exc})")

    def stop(self, timeout_s: float = 300.0) -> dict:
        """Finish the recording (every period seen is written, the file closed); returns the
        tap's counters (periods, rejected, accepted, rows per entity, warnings). Idempotent."""
        if self._stopped:
            return self.stats
        for f in self._followers:
            f.stop()  # what the other process wrote last, before the recording closes
        with self._lock:  # a frame or packet being fed right now finishes first
            self._stopped = True
        if self._backend is not None:
            try:
                with self._lock:
                    self.stats = self._backend.close()
            except Exception as exc:
                self.stats = {"error": f"telemetry could not close the recording: {exc}"}
        elif self._proc is not None:
            with self._lock:
                self._ship(time.monotonic())
            self._queue.put(("stop",))
            self._queue.put(None)
            self._feeder.join(timeout_s)
            try:
                self._proc.wait(timeout_s)
                got = _recv_msg(self._proc.stdout)
                self.stats = got if isinstance(got, dict) else {
                    "error": f"the telemetry worker ended with status {self._proc.returncode} "
                             "and no result"}
            except subprocess.TimeoutExpired:
                stop_process(self._proc)
                self.stats = {"error": f"the telemetry worker did not finish in {timeout_s:g} s"}
            with contextlib.suppress(OSError):
                self._proc.stdout.close()
        for w in self.stats.get("warnings", []):
            if w not in self.warnings:
                self.warnings.append(w)  # the worker printed it already
        if "error" in self.stats:
            self._warn(self.stats["error"])
        if self.server is not None and not self.keep_serving:
            self.server.stop()
        return self.stats

    def hold(self) -> None:
        """For `serve` with keep_serving: keep the web viewer up until Ctrl-C, then stop it."""
        if self.server is None or self.server.proc.poll() is not None:
            return
        sys.stderr.write(f"finhil telemetry: serving the recording at {self.server.viewer_url}"
                         " — Ctrl-C to stop\n")
        try:
            self.server.proc.wait()
        except KeyboardInterrupt:
            pass
        finally:
            self.server.stop()

    def _atexit(self) -> None:
        if not self._stopped:
            with contextlib.suppress(Exception):
                self.stop(timeout_s=30.0)
        if self.server is not None:
            self.server.stop()


class FanOut(can.Listener):
    """Several listeners as one (e.g. the candump `can.Logger` and the telemetry tap): each frame
    goes to every listener in order; `stop` stops them all; `hold` holds the ones that hold."""

    def __init__(self, *listeners) -> None:
        self.listeners = list(listeners)

    def on_message_received(self, msg: can.Message) -> None:
        for lst in self.listeners:
            lst.on_message_received(msg)

    def stop(self) -> None:
        for lst in self.listeners:
            lst.stop()

    def hold(self) -> None:
        for lst in self.listeners:
            if hasattr(lst, "hold"):
                lst.hold()


# ============================================================================ command line
def parse_rerun(values: list[str]) -> SimpleNamespace:
    """`--rerun` words → (mode, url); ValueError with the reason."""
    if not values or values[0] not in RERUN_MODES:
        raise ValueError(f"--rerun must be one of {', '.join(RERUN_MODES)}")
    if len(values) > 2 or (len(values) == 2 and values[0] != "connect"):
        raise ValueError("only `--rerun connect` takes a URL")
    return SimpleNamespace(mode=values[0], url=values[1] if len(values) == 2 else None)


class _RerunAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None) -> None:
        try:
            setattr(namespace, self.dest, parse_rerun(list(values)))
        except ValueError as exc:
            parser.error(str(exc))


def add_rerun_argument(parser: argparse.ArgumentParser) -> None:
    """`--rerun save|spawn|connect [URL]|serve` (default save: DIR/telemetry.rrd)."""
    parser.add_argument("--rerun", nargs="+", metavar="MODE", action=_RerunAction,
                        default=SimpleNamespace(mode="save", url=None),
                        help="telemetry: save (default, DIR/telemetry.rrd), spawn (a local "
                             "viewer), connect [URL] (a running viewer, default "
                             f"{DEFAULT_CONNECT_URL}), serve (the web viewer on 127.0.0.1), "
                             "off (no recording); but for off the file is always written, and "
                             "a recording that cannot be written stops the run before it starts")


def _tested_rerun() -> str:
    """The rerun-sdk range finhil is tested with (its own requirement, read from the install)."""
    import importlib.metadata as md

    with contextlib.suppress(md.PackageNotFoundError, TypeError):
        for req in md.requires("finhil") or []:
            if req.replace("_", "-").startswith("rerun-sdk"):
                return req.split(";")[0].strip()
    return "rerun-sdk (see pyproject.toml)"


def check_recording(path: Path) -> None:
    """Before a run: can finhil write its recording at `path` with the rerun-sdk installed here?
    Raises TelemetryError with the reason (rerun missing, an API this version lacks, a path that
    cannot be written), so that a run that would lose its recording does not start."""
    try:
        import rerun
    except ImportError as exc:
        raise TelemetryError(f"rerun-sdk is not importable ({exc}); finhil needs "
                             f"{_tested_rerun()}") from None
    try:
        lay.blueprint(("psidot", "zdot"), 1.0, 90.0)
    except Exception as exc:
        raise TelemetryError(
            f"rerun-sdk {getattr(rerun, '__version__', '?')} cannot build finhil's recording "
            f"layout ({type(exc).__name__}: {exc}); finhil is tested with {_tested_rerun()}"
        ) from None
    path = Path(path)
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise TelemetryError(f"cannot write {path} ({exc.strerror})") from None
    if not existed:
        path.unlink()


def open_tap(spec, out: Path, *, scenario=None, period_s: float | None = None,
             length_m: float = 90.0, keep_serving: bool = False,
             commanded: tuple[str, ...] = ()) -> TelemetryTap | None:
    """The tap for a run folder from a parsed `--rerun` (mode, url), None for `off`;
    `commanded`: the outputs the operator commands when there is no scenario (the link reports
    their values). Raises TelemetryError when the recording cannot be written."""
    if spec.mode == "off":
        return None
    name = None
    if scenario is not None:
        name = f"{getattr(scenario, 'name', 'run')} ({getattr(scenario, 'controller', '')})"
    return TelemetryTap(Path(out) / DEFAULT_FILE, sink=spec.mode, url=spec.url,
                        scenario=scenario, commanded=commanded, period_s=period_s,
                        length_m=length_m, recording_name=name, keep_serving=keep_serving)


__all__ = [
    "DEFAULT_FILE",
    "RERUN_MODES",
    "SINKS",
    "Backend",
    "Event",
    "FanOut",
    "Period",
    "RerunWriter",
    "TelemetryConfig",
    "TelemetryError",
    "TelemetryModel",
    "TelemetryTap",
    "add_rerun_argument",
    "check_recording",
    "open_tap",
    "parse_rerun",
    "quaternions",
    "rerun_binary",
    "start_web_server",
]


if __name__ == "__main__":
    if sys.argv[1:] == ["--worker"]:
        from finhil.tools.telemetry.tap import (
            worker_main as _main,  # the module's classes, not __main__'s
        )

        sys.exit(_main())
    sys.stderr.write(f"usage: python -m {__spec__.name} --worker (started by TelemetryTap)\n")
    sys.exit(2)
