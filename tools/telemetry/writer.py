"""The rerun side of the telemetry tap: `RerunWriter` turns the model's periods, events and
operator-link rows into rerun entities, sent in columns (`rr.send_columns`) to the file's
recording stream and to a viewer's, if any; with the numeric helpers it needs (attitude
quaternions, depth colours, exact nanoseconds) and `_warn`, the tap's one warning line on stderr
(here, the lowest module that warns). It imports rerun only when a writer is made, in the back
end. What the recording holds:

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
  flags; FW_STATUS saturation counters, state, faults and step time; a scheduled image's gain
  set in use and, interpolating, its blend weights (FW_SCHED); bus load over the last
  simulated second (`bus.load.frame_bits` of every frame seen) and the tap's rejection counters;
- text-log events: firmware state changes, fault bits set and cleared, missing or late FIN_CMD
  answers, servo command timeouts, rejected frames, SYNC tick jumps;
- in a sea (a scenario with an `[environment]` sea): the wave elevation at the boat
  (`sea/elevation_m`, m, up +), the scenario's sea realized from its seed (the plant's
  `WaveField`) evaluated at each period's recorded truth (DIAG_POS_XY, sim_time); and, given the
  run's vehicle file, the waves' heave force and pitch moment (`sea/heave_force_n`,
  `sea/pitch_moment_nm`): the plant's `SeaTables.loads` at the state the DIAG frames carry;
- 3D: the track in the earth frame (DIAG_POS_XY/DIAG_POS_Z: x north, y east, z down; drawn
  with z down, coloured by depth) with the boat at its position in its attitude (DIAG_ATT);
  and the boat (hull, fairwater, fins at their actual angles, red while rate- or
  position-limited) pitched and rolled, its heading taken out, seen from port;
- the layout (`finhil.tools.telemetry.blueprint`).
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable

import numpy as np

from finhil.bus.codec import REASONS, Frame
from finhil.firmware_sim.image import OUTPUT_SIGNALS
from finhil.tools.telemetry import blueprint as lay
from finhil.tools.telemetry.gain_set import weights
from finhil.tools.telemetry.link import SERIES as LINK_SERIES
from finhil.tools.telemetry.link import LinkSample
from finhil.tools.telemetry.model import Event, Period
from finhil.tools.telemetry.track import Track

RAD_TO_DEG = 180.0 / math.pi


def _warn(text: str) -> None:
    sys.stderr.write(f"finhil telemetry: warning: {text}\n")
    sys.stderr.flush()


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


#: the plant's state (u v w p q r φ θ x y z ψ, plant.dynamics) as the diagnostic frames carry it
TRUTH_STATE = (("DIAG_VEL", "U"), ("DIAG_VEL", "V"), ("DIAG_VEL", "W"), ("DIAG_RATES", "P"),
               ("DIAG_RATES", "Q"), ("DIAG_RATES", "R"), ("DIAG_ATT", "Phi"),
               ("DIAG_ATT", "Theta"), ("DIAG_POS_XY", "X"), ("DIAG_POS_XY", "Y"),
               ("DIAG_POS_Z", "Z"), ("DIAG_ATT", "Psi"))

class RerunWriter:
    """Periods and events → rerun entities, in columns; one or more recording streams (the file
    first: a viewer stream that fails is dropped with one warning, the file goes on).

    A plotted entity carries all its series in one row per period (`series()`: e.g. commanded,
    measured, error), NaN where a frame of the period was missing; a row is written for every
    period that carried any of them."""

    def __init__(self, streams: list, *, commanded: tuple[str, ...], length_m: float,
                 warn: Callable[[str], None] = _warn, track_max_points: int = 5000,
                 period_s: float, sea=None, sea_loads=None) -> None:
        # deferred: rerun, a heavy optional dependency, only when a recording is made
        import rerun as rr

        self.rr = rr
        self.period_s = period_s
        self.sea = sea  # the run's WaveField (finhil.plant.sea), None in calm water
        self.sea_loads = sea_loads  # the plant's SeaTables for that sea (None: not recorded)
        self.streams = list(streams)
        self.warn = warn
        self.commanded = commanded
        self.shape = lay.BoatShape(length_m)
        self.track = Track(track_max_points)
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
        if self.sea is not None:
            out[lay.SEA_ELEVATION] = [("wave elevation at the boat", (90, 140, 255), 1.5)]
        if self.sea_loads is not None:
            out[lay.SEA_HEAVE] = [("wave heave force", (90, 140, 255), 1.5)]
            out[lay.SEA_PITCH] = [("wave pitch moment", (90, 140, 255), 1.5)]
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

        for name, (fname, sig) in OUTPUT_SIGNALS.items():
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
        if self.sea is not None:  # NaN where the period carried no position: no row
            x, y = signal("DIAG_POS_XY", "X"), signal("DIAG_POS_XY", "Y")
            ok = ~(np.isnan(x) | np.isnan(y))
            zeta = np.full(n, math.nan)
            zeta[ok] = self.sea.elevation(sim[ok], x[ok, None], y[ok, None])
            scalars(lay.SEA_ELEVATION, zeta)
        if self.sea_loads is not None:  # the loads at the recorded truth (the DIAG frames)
            state = np.column_stack([signal(f, s) for f, s in TRUTH_STATE])
            ok = np.flatnonzero(~np.isnan(state).any(axis=1))
            zm = np.full((n, 2), math.nan)
            for i in ok:
                f = self.sea_loads.loads(float(sim[i]), state[i].tolist())
                zm[i] = (f[2], f[4])
            scalars(lay.SEA_HEAVE, zm[:, 0])
            scalars(lay.SEA_PITCH, zm[:, 1])
        scalars(lay.SATURATION, *[signal("FW_STATUS", s, raw=True)
                                  for s in ("SatState", "SatRate", "SatPos")])
        scalars(lay.FW_STATE, signal("FW_STATUS", "State", raw=True))
        scalars(lay.FW_FAULTS, signal("FW_STATUS", "Faults", raw=True))
        scalars(lay.FW_STEP_TIME, signal("FW_STATUS", "StepTimeUs", raw=True))
        scalars(lay.FW_GAIN_SET, signal("FW_SCHED", "Set", raw=True))  # none: a single design
        interp = signal("FW_SCHED", "Mode", raw=True) == 1
        fs = np.where(interp, signal("FW_SCHED", "SpeedFrac"), math.nan)
        scalars(lay.FW_BLEND, *weights(fs, np.where(interp, signal("FW_SCHED", "RateFrac"),
                                                    math.nan)))
        scalars(lay.FW_ANSWERED, np.array([1.0 if p.answered else 0.0 for p in periods]))
        scalars(lay.BUS_LOAD, np.array([p.load_percent for p in periods]))
        scalars(lay.BUS_FRAMES, np.array([float(p.frames_seen) for p in periods]))
        rej = np.array([[p.rejected.get(r, 0) for r in REASONS] for p in periods], dtype=float)
        scalars(lay.REJECTED, rej.sum(axis=1), *rej.T)
        self._write_3d(n, index, frame, signal, ticks)

    def _write_3d(self, n: int, index, frame, signal, ticks: np.ndarray) -> None:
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
        # the track so far (bounded: `Track`), at the ticks it is due
        for tick, track in self.track.add(ticks[sel_p], pos[sel_p]):
            self._draw_track(tick, track, index(np.flatnonzero(ticks == tick)))

    def _draw_track(self, tick: int, track: np.ndarray, at: list) -> None:
        """The track up to `tick`, the boat's marker scaled to it and the compass axes."""
        rr = self.rr
        self._send(lay.WORLD_TRACK, at, rr.Points3D.columns(
            positions=track, colors=_depth_colors(track[:, 2]),
            radii=np.full(len(track), -1.5, dtype=np.float32)).partition([len(track)]))
        extent = float(np.ptp(track, axis=0).max()) if len(track) > 1 else 0.0
        k = max(1.0, 0.06 * extent / self.shape.length_m)  # the marker is drawn k times larger
        self._send(f"{lay.WORLD_SUB}/marker", at, rr.Transform3D.columns(scale=[[k, k, k]]))
        a = max(extent * 0.15, self.shape.length_m)
        self._send(f"{lay.WORLD}/axes", at, rr.Arrows3D.columns(
            vectors=[[a, 0, 0], [0, a, 0], [0, 0, a / 3]], origins=[track[0]] * 3,
            colors=[(230, 80, 80), (80, 200, 80), (90, 140, 255)],
            labels=["north", "east", "depth (down)"]).partition([3]))

    def flush(self, timeout_s: float = 30.0) -> None:
        """Push everything to the sinks (a viewer that does not take it is dropped)."""
        self._each(lambda rec: rec.flush(timeout_sec=timeout_s))

    def close(self) -> None:
        """The track's last drawing, then flush and close every stream (writes the file's
        footer)."""
        last = self.track.final()
        if last is not None and self.streams:
            rr = self.rr
            tick, track = last
            sim = np.array([tick * self.period_s])
            try:
                self._draw_track(tick, track, [rr.TimeColumn(lay.TICK, sequence=[tick]),
                                               rr.TimeColumn(lay.SIM_TIME, duration=_nanos(sim))])
            except Exception as exc:  # the file still closes
                self.warn(f"the track's last drawing failed ({exc})")
        with contextlib.suppress(Exception):
            self.flush()
        for rec in self.streams:
            with contextlib.suppress(Exception):
                rec.disconnect()
        self.streams = []
