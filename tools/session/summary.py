"""The metrics of a HIL run (summary.json): the thesis's integral error (eq. 5-1), settling,
depth excursion, fin activity, firmware and bus health, speed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from finhil.bus.load import measured
from finhil.plant.dynamics import FINS
from finhil.tools.output import json_safe
from finhil.tools.session.scenario import Scenario

SETTLED_AFTER_S = 60.0  # thesis 2.5: settled within 50-60 s of a command change
BAND_FLOOR = {"psidot": math.radians(0.01), "r": math.radians(0.01), "zdot": 0.01,
              "theta": math.radians(0.05)}
BAND_FRACTION = 0.05


def output_metrics(t: np.ndarray, y: np.ndarray, cmd: np.ndarray, scen: Scenario,
                   ch: int, name: str) -> dict:
    """Per controlled output: eq. 5-1 over the run and 0-100 s, settling, residual error."""
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.1
    e = cmd - y
    first = t <= 100.0
    changes = [(a, b) for a, b, c in scen.changes() if c == ch]
    last_change = max((b for _a, b in changes), default=0.0)
    settled = t >= last_change + SETTLED_AFTER_S
    steps = []
    for i, (a, b) in enumerate(changes):
        nxt = changes[i + 1][0] if i + 1 < len(changes) else t[-1] + dt
        size = abs(np.interp(b, scen.t, scen.values[:, ch]) - np.interp(a, scen.t,
                                                                     scen.values[:, ch]))
        band = max(BAND_FRACTION * size, BAND_FLOOR[name])
        win = (t >= b) & (t < nxt)
        out = np.nonzero(win & (np.abs(e) > band))[0]
        if not np.any(win):
            st = None
        elif len(out) == 0:
            st = 0.0
        elif out[-1] + 1 < len(t) and t[out[-1] + 1] < nxt:
            st = float(t[out[-1] + 1] - b)
        else:
            st = None  # not settled before the next change
        steps.append({"t_s": a, "size": size, "band": band, "settling_time_s": st})
    return {
        "integral_error": float(np.sum(e) * dt),
        "integral_error_0_100s": float(np.sum(e[first]) * dt),
        "integral_abs_error": float(np.sum(np.abs(e)) * dt),
        "max_abs_error_after_settling": float(np.abs(e[settled]).max()) if np.any(settled)
        else None,
        "settling": steps,
    }


def fin_metrics(rec, dt: float) -> dict:
    fins = np.array(rec.fins)
    rates = np.array(rec.fin_rate)
    rl = np.array(rec.rate_limited)
    pl = np.array(rec.pos_limited)
    out = {}
    for i, f in enumerate(FINS):
        out[f] = {"max_angle_deg": float(np.degrees(np.abs(fins[:, i]).max())),
                  "max_rate_deg_s": float(np.degrees(np.abs(rates[:, i]).max())),
                  "time_rate_limited_s": float(rl[:, i].sum() * dt),
                  "time_position_limited_s": float(pl[:, i].sum() * dt)}
    return out


def bus_metrics(log: Path, sim_s: float, rejected: dict) -> dict:
    frames = []
    for line in log.read_text().splitlines():
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2]:
            continue
        arb, data = parts[2].split("#", 1)
        frames.append((len(data) // 2, len(arb) > 3))
    load = measured(frames, sim_s) if sim_s > 0 else {"load_percent": 0.0, "frames": 0}
    return {"load_percent": load["load_percent"], "frames": load["frames"],
            "bitrate": 500_000, "rejected": rejected}


def summarize(*, scen: Scenario, plant_node, app, outputs: dict, log: Path, wall_s: float,
              rejected: dict, extra: dict | None = None) -> dict:
    rec = plant_node.rec
    t = np.array(rec.t)
    dt = plant_node.period_s
    cmds = np.column_stack([np.interp(t, scen.t, scen.values[:, 0]),
                            np.interp(t, scen.t, scen.values[:, 1])])
    per_output = {}
    for ch, name in enumerate(scen.outputs):
        per_output[name] = output_metrics(t, outputs[name], cmds[:, ch], scen, ch, name)
    depth = outputs["depth"]
    sim_s = float(len(t) * dt)
    c = app.comp.counters if app.comp is not None else None
    m = plant_node.master.stats
    summary = {
        "scenario": scen.name,
        "controller": scen.controller,
        "outputs": per_output,
        "depth_excursion_m": {"max_abs": float(np.abs(depth - depth[0]).max()),
                              "final": float(depth[-1] - depth[0])},
        "fins": fin_metrics(rec, dt),
        "firmware": {
            "steps": app.steps,
            # answers missing or late at the master, less those a fault on purpose took
            "deadline_misses": m.missing - getattr(m, "faulted", 0) + m.late,
            "answers_missing": m.missing, "answers_late": m.late,
            "step_overruns": app.deadline_misses,  # steps longer than the firmware's budget
            "saturation": {"error_clamped": list(c.error_clamped) if c else [],
                           "state_saturated": c.state_saturated if c else 0,
                           "rate_limited": list(c.rate_limited) if c else [],
                           "position_limited": list(c.position_limited) if c else [],
                           "windup_held": list(c.windup_held) if c else []},
            "failsafe_events": [{"t_s": ev.tick * dt, "kind": ev.kind, "detail": ev.detail}
                                for ev in app.events
                                if ev.kind in ("failsafe", "operator_lost",
                                               "fin_not_following", "reset",
                                               "sensor_implausible")
                                or (ev.kind == "active" and ev.detail.endswith("re-armed"))],
            "events": [{"t_s": ev.tick * dt, "kind": ev.kind, "detail": ev.detail}
                       for ev in app.events],
            "final_state": app.state.name,
        },
        "bus": bus_metrics(log, sim_s, rejected),
        "wall_s": wall_s,
        "sim_s": sim_s,
        "realtime_factor": sim_s / wall_s if wall_s > 0 else None,
    }
    if extra:
        summary.update(extra)
    return json_safe(summary)
