"""The telemetry tap (issue 9): listens passively to the CAN bus and streams to rerun.

`TelemetryTap` is a python-can `Listener`. The plant node's time master hands it every frame of
the bus, sent or received, in bus order (`PlantNode(log=...)`; with a `can.Logger` beside it through
`FanOut`). The tap decodes the frames with its own `bus.codec.Decoder` (so it counts its own
rejections), groups them into control periods and records every period in a rerun recording:

- timelines `tick` (the SYNC tick), `sim_time` (DIAG_POS_Z.SimTimeMs, else tick x period: in
  lockstep the frames' timestamps) and `wall_time` (when the tap saw the period's SYNC);
- commanded against measured ψ̇, ż, r, θ and their errors (command − measured). The commands are
  not on the bus (the firmware gets them over the operator link): give the scenario, or call
  `set_commands(t, {...})` (held from t on). Measured: SENS_DEPTH.PsiDot, SENS_DEPTH.DepthRate,
  SENS_RATES.R, SENS_ATTITUDE.Theta;
- per fin FIN_CMD against the FIN_STATUS angle, with its rate-limit, position-limit and timeout
  flags; FW_STATUS saturation counters, state, faults and step time; bus load over the last
  simulated second (`bus.load.frame_bits`, every frame seen) and the tap's rejection counters;
- text-log events: firmware state changes, fault bits set and cleared, missing or late FIN_CMD
  answers, servo command timeouts, rejected frames, SYNC tick jumps;
- 3D: the boat (hull, fairwater, fins at their actual angles) in its attitude (DIAG_ATT), and its
  track in the earth frame (DIAG_POS_XY/DIAG_POS_Z: x north, y east, z down, drawn with z down and
  coloured by depth);
- the layout (`tools.telemetry_blueprint`).

A period is the traffic of one SYNC: the frames the plant side sends before SYNC(k) (sensors,
FIN_STATUS, truth, heartbeats) and the firmware's answers after it (the DBC says who sends what).
Every period is one row of every per-period entity: nothing is sampled or dropped (`tests/
test_telemetry.py` reads the recording back and counts).

Cost: decoding every frame in Python costs about a fifth of a lockstep run, more than the 15 %
the run may lose. So by default (`process=True`) the tap only packs each frame into a buffer
(~1 µs) and a worker process decodes and streams, in columns (`rr.send_columns`) of up to
`chunk_steps` periods, on the machine's other core. `process=False` does the same work in the
caller's process (deterministic, for tests and small runs).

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
import math
import os
import shutil
import socket
import struct
import subprocess
import sys
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from urllib.parse import urlsplit

import can
import numpy as np

from bus.codec import REASONS, Decoder, Frame, database
from bus.load import frame_bits
from tools import telemetry_blueprint as lay

SINKS = ("save", "spawn", "connect", "serve")
DEFAULT_FILE = "telemetry.rrd"
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
APPLICATION_ID = "finhil"
RAD_TO_DEG = 180.0 / math.pi

# one frame as the tap's front end packs it: sim/bus timestamp, wall time, id, flags, dlc, data
# length, 8 data bytes
_REC = struct.Struct("<ddIBBB8s")
_F_EXT, _F_RTR, _F_ERR, _F_RX, _F_FD, _F_LONG = 1, 2, 4, 8, 16, 32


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
    load_percent: float = 0.0
    frames_seen: int = 0  # from this SYNC to the next, rejected ones too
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
        self.is_error_frame = bool(flags & _F_ERR or flags & _F_LONG)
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
    `tools.scenario.Scenario`) or the schedule given to `set_commands`.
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
        from firmware_sim.app import Fault  # the fault bit numbers (FW_STATUS.Faults)

        self.fault_names = {int(f): f.name.lower().replace("_", " ") for f in Fault}
        self.scenario = scenario
        self.commanded: tuple[str, ...] = tuple(scenario.outputs) if scenario is not None else ()
        self._schedule: list[tuple[float, dict[str, float]]] = []
        self._pending: dict[str, Frame] = {}
        self._cur: Period | None = None
        self._bits = 0
        self._frames = 0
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

    # -------------------------------------------------------------------- input
    def set_commands(self, t: float, values: Mapping[str, float]) -> None:
        """Commands (SI, by output name: psidot, zdot, r, theta) in effect from sim time t on."""
        self._schedule.append((float(t), dict(values)))
        self._schedule.sort(key=lambda e: e[0])
        for name in values:
            if name not in self.commanded and name in lay.OUTPUTS:
                self.commanded = (*self.commanded, name)

    def commands_at(self, t: float) -> dict[str, float]:
        """The commanded outputs at sim time t (SI)."""
        if self.scenario is not None:
            return dict(zip(self.scenario.outputs, self.scenario.commands(t), strict=True))
        out: dict[str, float] = {}
        for t0, vals in self._schedule:
            if t0 > t + 1e-9:
                break
            out.update(vals)
        return out

    def feed(self, msg, wall_s: float) -> None:
        """One frame (a can.Message or anything with its attributes), in bus order."""
        self._frames += 1
        self._bits += frame_bits(min(max(int(msg.dlc), 0), 8), bool(msg.is_extended_id))
        fr = self.dec.decode(msg)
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
        """Close the open period (the end of the run)."""
        if self._cur is not None:
            self._commit(self._cur)
            self._cur = None

    def drain(self) -> tuple[list[Period], list[Event]]:
        """The periods and events finished since the last drain."""
        p, e = self._periods, self._events
        self._periods, self._events = [], []
        return p, e

    # -------------------------------------------------------------------- periods
    def _on_sync(self, fr: Frame, wall_s: float) -> None:
        tick = fr.raw["Tick"]
        if self._cur is not None:
            self._commit(self._cur)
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
        self._bits = self._frames = 0
        p.rejected = dict(self.dec.rejected)
        p.commands = self.commands_at(p.sim_s)
        total = sum(p.rejected.values())
        if total > self._rejected_seen:
            new = ", ".join(f"{r} {n}" for r, n in p.rejected.items() if n)
            self._event(p, "WARN", f"the tap rejected {total - self._rejected_seen} frame(s); "
                        f"so far: {new}")
            self._rejected_seen = total
        fw = p.frames.get("FW_STATUS")
        if fw is not None:
            st = fw.raw["State"]
            if st != self._state:
                old = "none" if self._state is None else self.state_names.get(self._state,
                                                                                str(self._state))
                new_name = self.state_names.get(st, str(st))
                self._event(p, "ERROR" if new_name == "FAILSAFE" else "INFO",
                            f"firmware state {old} → {new_name}")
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

    def _event(self, p: Period, level: str, text: str) -> None:
        self._events.append(Event(p.tick, p.sim_s, p.wall_s, level, text))


# ============================================================================ rerun side
def _quaternions(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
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


class RerunWriter:
    """Periods and events → rerun entities, in columns; one or more recording streams (the file
    first: a viewer stream that fails is dropped with one warning, the file goes on)."""

    def __init__(self, streams: list, *, commanded: tuple[str, ...], length_m: float,
                 warn: Callable[[str], None] = _warn, track_max_points: int = 5000) -> None:
        import rerun as rr

        self.rr = rr
        self.streams = list(streams)
        self.warn = warn
        self.commanded = commanded
        self.shape = lay.BoatShape(length_m)
        self.track_max_points = track_max_points
        self._track: list[np.ndarray] = []
        self._static_done: set[str] = set()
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

    def _send(self, path: str, idx: list, columns) -> None:
        self._each(lambda rec: self.rr.send_columns(path, indexes=idx, columns=columns,
                                                    recording=rec))

    def _series_style(self, path: str, name: str, color: tuple[int, int, int],
                      width: float = 1.5) -> None:
        if path not in self._static_done:
            self._log_static(path, self.rr.SeriesLines(names=name, colors=[color],
                                                       widths=width))
            self._static_done.add(path)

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
                half_sizes=[half], colors=[(255, 170, 60)], fill_mode="solid",
                labels=[fin], show_labels=False))
        a = 0.75 * L
        self._log_static(f"{lay.ATTITUDE}/ned", rr.Arrows3D(
            vectors=[[a, 0, 0], [0, a, 0], [0, 0, a / 2]],
            colors=[(230, 80, 80), (80, 200, 80), (90, 140, 255)],
            labels=["north", "east", "down"], show_labels=True))
        c, h = sh.hull()
        self._log_static(f"{lay.WORLD_SUB}/marker", rr.Ellipsoids3D(
            centers=[c], half_sizes=[h], colors=[(255, 200, 80)], fill_mode="solid"))
        for name, (path, _f, label) in lay.OUTPUTS.items():
            if name in self.commanded:
                self._series_style(f"{path}/commanded", f"{label} commanded", lay.COMMANDED)
                self._series_style(f"{path}/error", f"{label} error", lay.ERROR, 1.0)
            self._series_style(f"{path}/measured", f"{label} measured", lay.MEASURED)
        for fin, path in lay.FIN_ENTITIES.items():
            self._series_style(f"{path}/commanded", f"{fin} commanded (FIN_CMD)", lay.COMMANDED)
            self._series_style(f"{path}/actual", f"{fin} actual (FIN_STATUS)", lay.MEASURED)
        self._series_style(f"{lay.DEPTH}/measured", "depth sensor", lay.MEASURED)
        self._series_style(f"{lay.DEPTH}/truth", "depth truth (DIAG_POS_Z)", lay.TRUTH)

    # -------------------------------------------------------------------- rows
    def write(self, periods: list[Period], events: list[Event]) -> None:
        """Send these periods (every one a row of every entity whose frame it carried)."""
        rr = self.rr
        if periods:
            self._write_periods(periods)
        if events:
            idx = [rr.TimeColumn(lay.TICK, sequence=[e.tick for e in events]),
                   rr.TimeColumn(lay.SIM_TIME, duration=[e.sim_s for e in events]),
                   rr.TimeColumn(lay.WALL_TIME, timestamp=[e.wall_s for e in events])]
            self._send(lay.EVENTS, idx, rr.TextLog.columns(text=[e.text for e in events],
                                                           level=[e.level for e in events]))
            self.rows_sent[lay.EVENTS] = self.rows_sent.get(lay.EVENTS, 0) + len(events)

    def _write_periods(self, periods: list[Period]) -> None:
        rr = self.rr
        ticks = np.array([p.tick for p in periods], dtype=np.int64)
        sim = np.array([p.sim_s for p in periods])
        wall = np.array([p.wall_s for p in periods])
        cache: dict[str, tuple[np.ndarray, list]] = {}

        def index(sel: np.ndarray | None) -> list:
            if sel is None:
                return [rr.TimeColumn(lay.TICK, sequence=ticks),
                        rr.TimeColumn(lay.SIM_TIME, duration=sim),
                        rr.TimeColumn(lay.WALL_TIME, timestamp=wall)]
            return [rr.TimeColumn(lay.TICK, sequence=ticks[sel]),
                    rr.TimeColumn(lay.SIM_TIME, duration=sim[sel]),
                    rr.TimeColumn(lay.WALL_TIME, timestamp=wall[sel])]

        def frame(name: str) -> tuple[np.ndarray, list]:
            if name not in cache:
                sel = [i for i, p in enumerate(periods) if name in p.frames]
                cache[name] = (np.array(sel, dtype=np.int64),
                               [periods[i].frames[name] for i in sel])
            return cache[name]

        def signal(name: str, sig: str, scale: float = 1.0, raw: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
            sel, frs = frame(name)
            vals = np.fromiter(((f.raw if raw else f.signals)[sig] for f in frs), float,
                               len(frs))
            return sel, vals * scale

        def scalars(path: str, sel: np.ndarray | None, vals: np.ndarray) -> None:
            if sel is not None and len(sel) == 0:
                return
            self._send(path, index(sel), rr.Scalars.columns(scalars=vals))
            self.rows_sent[path] = self.rows_sent.get(path, 0) + len(vals)

        # controlled outputs: measured, commanded, error
        measured = {"psidot": ("SENS_DEPTH", "PsiDot"), "zdot": ("SENS_DEPTH", "DepthRate"),
                    "r": ("SENS_RATES", "R"), "theta": ("SENS_ATTITUDE", "Theta")}
        for name, (fname, sig) in measured.items():
            path, unit, _label = lay.OUTPUTS[name]
            sel, y = signal(fname, sig, unit)
            scalars(f"{path}/measured", sel, y)
            if name in self.commanded:
                c = np.array([p.commands.get(name, math.nan) for p in periods]) * unit
                scalars(f"{path}/commanded", None, c)
                scalars(f"{path}/error", sel, c[sel] - y)
        # fins: commanded, actual, flags
        for fin, path in lay.FIN_ENTITIES.items():
            cap = fin.capitalize()
            scalars(f"{path}/commanded", *signal("FIN_CMD", cap, RAD_TO_DEG))
            scalars(f"{path}/actual", *signal("FIN_STATUS", f"{cap}Angle", RAD_TO_DEG))
            for flag, sig in (("rate_limited", "RateLimited"), ("position_limited", "PosLimited"),
                              ("timeout", "Timeout")):
                scalars(f"{lay.FIN_LIMITS}/{fin}/{flag}",
                        *signal("FIN_STATUS", f"{cap}{sig}", raw=True))
        scalars(f"{lay.DEPTH}/measured", *signal("SENS_DEPTH", "Depth"))
        scalars(f"{lay.DEPTH}/truth", *signal("DIAG_POS_Z", "Z"))
        # firmware
        for ent, sig in (("saturation/state", "SatState"), ("saturation/rate", "SatRate"),
                         ("saturation/position", "SatPos"), ("state", "State"),
                         ("faults", "Faults"), ("step_time_us", "StepTimeUs")):
            scalars(f"{lay.FIRMWARE}/{ent}", *signal("FW_STATUS", sig, raw=True))
        scalars(f"{lay.FIRMWARE}/answered", None,
                np.array([1.0 if p.answered else 0.0 for p in periods]))
        # bus
        scalars(f"{lay.BUS}/load_percent", None, np.array([p.load_percent for p in periods]))
        scalars(f"{lay.BUS}/frames", None, np.array([float(p.frames_seen) for p in periods]))
        for reason in REASONS:
            scalars(f"{lay.BUS}/rejected/{reason}", None,
                    np.array([float(p.rejected.get(reason, 0)) for p in periods]))
        scalars(f"{lay.BUS}/rejected/total", None,
                np.array([float(sum(p.rejected.values())) for p in periods]))
        self._write_3d(periods, index, frame, signal)

    def _write_3d(self, periods, index, frame, signal) -> None:
        rr = self.rr
        sel_a, phi = signal("DIAG_ATT", "Phi")
        _, theta = signal("DIAG_ATT", "Theta")
        _, psi = signal("DIAG_ATT", "Psi")
        if len(sel_a):
            q = _quaternions(phi, theta, psi)
            self._send(lay.BODY, index(sel_a), rr.Transform3D.columns(quaternion=q))
            self.rows_sent[lay.BODY] = self.rows_sent.get(lay.BODY, 0) + len(q)
        for fin, (pos, axis, _half) in self.shape.fins().items():
            sel, ang = signal("FIN_STATUS", f"{fin.capitalize()}Angle")
            if not len(sel):
                continue
            path = f"{lay.BODY}/{fin}_fin"
            self._send(path, index(sel), rr.Transform3D.columns(
                translation=np.tile(pos, (len(sel), 1)), quaternion=_axis_quaternions(axis, ang)))
            self.rows_sent[path] = self.rows_sent.get(path, 0) + len(sel)
            flags = [bool(f.raw[f"{fin.capitalize()}RateLimited"] or
                          f.raw[f"{fin.capitalize()}PosLimited"]) for f in frame("FIN_STATUS")[1]]
            colors = np.array([(230, 40, 40, 255) if f else (255, 170, 60, 255) for f in flags],
                              dtype=np.uint8)
            self._send(path, index(sel), rr.Boxes3D.columns(colors=colors))
        # track: positions where both position frames came, attitude where it came too
        sel_xy, frs_xy = frame("DIAG_POS_XY")
        sel_z, frs_z = frame("DIAG_POS_Z")
        both = np.intersect1d(sel_xy, sel_z)
        if not len(both):
            return
        xy = {int(i): f for i, f in zip(sel_xy, frs_xy, strict=True)}
        zz = {int(i): f for i, f in zip(sel_z, frs_z, strict=True)}
        pos = np.array([[xy[i].signals["X"], xy[i].signals["Y"], zz[i].signals["Z"]]
                        for i in both.tolist()])
        att = {int(i): k for k, i in enumerate(sel_a)}
        has_att = np.array([int(i) in att for i in both])
        quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(both), 1))
        if len(sel_a):
            q = _quaternions(phi, theta, psi)
            quat[has_att] = q[[att[int(i)] for i in both[has_att]]]
        self._send(lay.WORLD_SUB, index(both), rr.Transform3D.columns(translation=pos,
                                                                       quaternion=quat))
        self.rows_sent[lay.WORLD_SUB] = self.rows_sent.get(lay.WORLD_SUB, 0) + len(both)
        self._track.append(pos)
        track = np.concatenate(self._track)
        if len(track) > self.track_max_points:  # older history thinned, the last point kept
            stride = math.ceil(len(track) / self.track_max_points)
            track = np.concatenate([track[:-1:stride], track[-1:]])
        last = np.array([both[-1]])
        extent = float(np.ptp(track, axis=0).max()) if len(track) > 1 else 0.0
        self._send(lay.WORLD_TRACK, index(last), rr.Points3D.columns(
            positions=track, colors=_depth_colors(track[:, 2]),
            radii=np.full(len(track), -1.5, dtype=np.float32)).partition([len(track)]))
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


# ============================================================================ configuration
@dataclass
class TelemetryConfig:
    """Everything the tap's back end needs (picklable: it goes to the worker process)."""

    path: Path
    viewer_url: str | None = None
    scenario: object | None = None
    period_s: float | None = None
    length_m: float = 90.0
    chunk_steps: int = 300
    flush_interval_s: float = 0.25
    recording_id: str = field(default_factory=lambda: str(uuid.uuid4()))
    recording_name: str | None = None


class Backend:
    """The model and the writer together: frames in, rerun out (in whichever process)."""

    def __init__(self, cfg: TelemetryConfig, warn: Callable[[str], None] = _warn) -> None:
        import rerun as rr

        self.cfg = cfg
        self.warnings: list[str] = []
        self._warned: set[str] = set()
        self._warn_out = warn
        self.model = TelemetryModel(period_s=cfg.period_s, scenario=cfg.scenario)
        bp = lay.blueprint(self.model.commanded)
        file_rec = rr.RecordingStream(APPLICATION_ID, recording_id=cfg.recording_id)
        cfg.path.parent.mkdir(parents=True, exist_ok=True)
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
                                  length_m=cfg.length_m, warn=self.warn)
        self._last_flush = time.monotonic()
        self._buffered = 0

    def warn(self, text: str) -> None:
        """Warn once per kind of trouble (its text up to the first parenthesis)."""
        key = text.split("(")[0]
        if key in self._warned:
            return
        self._warned.add(key)
        self.warnings.append(text)
        self._warn_out(text)

    def feed(self, msg, wall_s: float) -> None:
        self.model.feed(msg, wall_s)
        self._maybe_write()

    def feed_packed(self, buf: bytes) -> None:
        for rx, wall in unpack_all(buf):
            self.model.feed(rx, wall)
        self._maybe_write()

    def set_commands(self, t: float, values: Mapping[str, float]) -> None:
        self.model.set_commands(t, values)

    def _maybe_write(self) -> None:
        n = len(self.model._periods)
        if n and (n >= self.cfg.chunk_steps
                  or time.monotonic() - self._last_flush >= self.cfg.flush_interval_s):
            self.writer.write(*self.model.drain())
            self._last_flush = time.monotonic()

    def close(self) -> dict:
        """The last period, the rest of the rows, the file closed; returns the tap's stats."""
        self.model.finish()
        self.writer.write(*self.model.drain())
        self.writer.close()
        return {"periods": self.model.periods_total, "rejected": dict(self.model.dec.rejected),
                "accepted": dict(self.model.dec.accepted), "late_answers":
                self.model.late_answers, "rows": dict(self.writer.rows_sent),
                "warnings": list(self.warnings)}


def _worker_main(cfg: TelemetryConfig, inbox, outbox) -> None:
    """The worker process: messages from the tap's front end until ("stop",)."""
    try:
        be = Backend(cfg)
    except Exception as exc:
        outbox.put({"error": f"telemetry could not start: {exc}"})
        while inbox.get()[0] != "stop":  # keep draining so the front end never blocks
            pass
        return
    error = None
    while True:
        msg = inbox.get()
        kind = msg[0]
        try:
            if kind == "frames":
                be.feed_packed(msg[1])
            elif kind == "commands":
                be.set_commands(msg[1], msg[2])
            elif kind == "stop":
                break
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
    outbox.put(stats)


# ============================================================================ viewers
def rerun_binary() -> str | None:
    """The rerun viewer binary itself (the `rerun` on PATH may be a Python wrapper whose child
    outlives it when stopped)."""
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
    """`rerun --serve-web` on 127.0.0.1: a gRPC server (data in) and the web viewer."""

    proc: subprocess.Popen
    grpc_port: int
    web_port: int

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"

    @property
    def viewer_url(self) -> str:
        from urllib.parse import quote

        return f"http://127.0.0.1:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    def stop(self) -> None:
        stop_process(self.proc)


def start_web_server(rrd: Path | None = None, *, grpc_port: int | None = None,
                     web_port: int | None = None, timeout_s: float = 20.0,
                     quiet: bool = True) -> WebServer | None:
    """Start the web viewer server (optionally serving `rrd`); None if it cannot start."""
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
        return None, "no display for a local viewer (DISPLAY/WAYLAND_DISPLAY unset)"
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

    `sink`: save | spawn | connect | serve (see the module docstring); `path`: the .rrd file;
    `url`: the viewer for `connect`; `scenario`: the command schedule (or call `set_commands`);
    `period_s`: the control period (default: the DBC's SYNC cycle time); `length_m`: the boat's
    length for the 3D drawing; `process`: decode and stream in a worker process (default; see
    the module docstring for why). `keep_serving`: for `serve`, leave the web viewer running after
    `stop()` until `hold()` returns. Never raises into the bus loop; problems are warnings.
    """

    def __init__(self, path: str | Path, *, sink: str = "save", url: str | None = None,
                 scenario=None, period_s: float | None = None, length_m: float = 90.0,
                 process: bool = True, chunk_steps: int = 300, flush_interval_s: float = 0.25,
                 recording_name: str | None = None, keep_serving: bool = False,
                 warn: Callable[[str], None] = _warn) -> None:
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
        viewer = self._open_viewer(sink, url)
        self.viewer_url = viewer
        self.cfg = TelemetryConfig(self.path, viewer, scenario, period_s, length_m, chunk_steps,
                                   flush_interval_s, recording_name=recording_name)
        self._sync_id = database().get_message_by_name("SYNC").frame_id
        self._process = process
        self._buf = bytearray()
        self._syncs = 0
        self._last_ship = time.monotonic()
        self._dead = False
        if process:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")  # no fork of a process with rerun's threads
            self._inbox = ctx.Queue()
            self._outbox = ctx.Queue()
            self._proc = ctx.Process(target=_worker_main, args=(self.cfg, self._inbox,
                                                                self._outbox),
                                     name="finhil-telemetry", daemon=True)
            self._proc.start()
            self._backend = None
        else:
            self._backend = Backend(self.cfg, warn=self._warn)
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

    # -------------------------------------------------------------------- listener
    def on_message_received(self, msg: can.Message) -> None:
        """One frame of the bus (sent or received), in bus order."""
        if self._stopped:
            return
        try:
            if self._backend is not None:
                self._backend.feed(msg, time.time())
                return
            self._buf += pack(msg, time.time())
            if msg.arbitration_id == self._sync_id:
                self._syncs += 1
                if self._syncs >= 64 or len(self._buf) > 65536:
                    now = time.monotonic()
                    if len(self._buf) > 65536 or now - self._last_ship >= self.cfg.flush_interval_s:
                        self._ship(now)
        except Exception as exc:  # never into the bus loop
            self._warn(f"telemetry dropped a frame ({type(exc).__name__}: {exc})")

    def _ship(self, now: float) -> None:
        if self._buf and not self._dead:
            if not self._proc.is_alive():
                self._dead = True
                self._warn("the telemetry worker is gone; the run goes on without telemetry")
            else:
                self._inbox.put(("frames", bytes(self._buf)))
        self._buf = bytearray()
        self._syncs = 0
        self._last_ship = now

    def set_commands(self, t: float, values: Mapping[str, float]) -> None:
        """Operator commands (SI, by output: psidot, zdot, r, theta) in effect from sim time t:
        the bus does not carry them."""
        if self._backend is not None:
            self._backend.set_commands(t, values)
            return
        self._ship(time.monotonic())  # keep the order: frames so far, then the command
        if not self._dead:
            self._inbox.put(("commands", float(t), dict(values)))

    def on_error(self, exc: Exception) -> None:
        """python-can Listener API: a bus error is a warning here."""
        self._warn(f"bus error seen by the telemetry tap ({exc})")

    def stop(self, timeout_s: float = 300.0) -> dict:
        """Finish the recording (every period buffered is written, the file closed); returns the
        tap's counters. Idempotent."""
        if self._stopped:
            return self.stats
        self._stopped = True
        if self._backend is not None:
            self.stats = self._backend.close()
        else:
            self._ship(time.monotonic())
            self._inbox.put(("stop",))
            try:
                self.stats = self._outbox.get(timeout=timeout_s)
            except Exception:
                self.stats = {"error": f"the telemetry worker did not finish in {timeout_s:g} s"}
            self._proc.join(10)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(5)
            self._inbox.close()
            self._outbox.close()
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
def _rerun_spec(values: list[str]) -> SimpleNamespace:
    mode = values[0]
    if mode not in SINKS:
        raise argparse.ArgumentTypeError(f"--rerun must be one of {', '.join(SINKS)}")
    if len(values) > 2 or (len(values) == 2 and mode != "connect"):
        raise argparse.ArgumentTypeError("only `--rerun connect` takes a URL")
    return SimpleNamespace(mode=mode, url=values[1] if len(values) == 2 else None)


class _RerunAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None) -> None:
        try:
            setattr(namespace, self.dest, _rerun_spec(list(values)))
        except argparse.ArgumentTypeError as exc:
            parser.error(str(exc))


def add_rerun_argument(parser: argparse.ArgumentParser) -> None:
    """`--rerun save|spawn|connect [URL]|serve` (default save: DIR/telemetry.rrd)."""
    parser.add_argument("--rerun", nargs="+", metavar="MODE", action=_RerunAction,
                        default=SimpleNamespace(mode="save", url=None),
                        help="telemetry: save (default, DIR/telemetry.rrd), spawn (a local "
                             "viewer), connect [URL] (a running viewer, default "
                             f"{DEFAULT_CONNECT_URL}), serve (the web viewer on 127.0.0.1); "
                             "the file is always written")


def open_tap(spec, out: Path, *, scenario=None, period_s: float | None = None,
             length_m: float = 90.0, keep_serving: bool = False) -> TelemetryTap:
    """The tap for a run folder from a parsed `--rerun` (mode, url)."""
    name = None
    if scenario is not None:
        name = f"{getattr(scenario, 'name', 'run')} ({getattr(scenario, 'controller', '')})"
    return TelemetryTap(Path(out) / DEFAULT_FILE, sink=spec.mode, url=spec.url,
                        scenario=scenario, period_s=period_s, length_m=length_m,
                        recording_name=name, keep_serving=keep_serving)


__all__ = ["DEFAULT_FILE", "SINKS", "Backend", "Event", "FanOut", "Period", "RerunWriter",
           "TelemetryConfig", "TelemetryModel", "TelemetryTap", "add_rerun_argument",
           "open_tap", "rerun_binary", "start_web_server"]
