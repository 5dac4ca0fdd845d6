"""The metrics of a HIL run (summary.json): the thesis's integral error (eq. 5-1), settling
per commanded step and per output, depth excursion (peak and end), fin activity, firmware and
bus health, speed. The verdicts by requirement (`requirements`) are `finhil.tools.spec.judge`'s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from finhil.bus.load import measured
from finhil.plant.dynamics import FINS
from finhil.plant.vehicle import KNOT
from finhil.tools.output import json_safe
from finhil.tools.session.config import RunConfig
from finhil.tools.session.scenario import Scenario
from finhil.tools.session.wave_metrics import run_sea_metrics
from finhil.tools.spec.judge import judge_run
from finhil.tools.spec.metrics import step_settling as step_settling_details
from finhil.tools.spec.metrics import steps_of
from finhil.tools.spec.requirements import Requirement, RequirementSet, shipped
from finhil.tools.telemetry import gain_set


def settling_requirement() -> Requirement:
    """The shipped specification's settling requirement (2.5): its band and limit are the
    summary's (a run judged by another file gets that file's in its `requirements`)."""
    return shipped().get("2.5-settling")


def step_settling(t: np.ndarray, outputs: dict, cmds: np.ndarray, scen: Scenario,
                  dt: float) -> list[dict]:
    """Per commanded step and per output: the band and the settling time (None: not within
    its band before the next step), by the shipped 2.5-settling requirement."""
    req = settling_requirement()
    steps = steps_of(scen)
    commands = {o: cmds[:, ch] for ch, o in enumerate(scen.outputs)}
    ys = {o: outputs[o] for o in scen.outputs}
    details = step_settling_details(req, t, commands, ys, steps, float(t[-1] + dt))
    out = []
    for st in steps:
        per = {x.extra["output"]: {"band": x.extra["band"], "settling_time_s": x.value}
               for x in details if x.extra["step_t_s"] == st.start_s}
        out.append({"t_s": st.start_s, "ramp_end_s": st.end_s, "step": st.size,
                    "outputs": per})
    return out


def output_metrics(t: np.ndarray, y: np.ndarray, cmd: np.ndarray, scen: Scenario,
                   settle_s: float) -> dict:
    """Per controlled output: eq. 5-1 over the run and 0-100 s, the residual error from
    `settle_s` after the last command change."""
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.1
    e = cmd - y
    first = t <= 100.0
    last_change = max((b for _a, b, _c in scen.changes()), default=0.0)
    settled = t >= last_change + settle_s
    return {
        "integral_error": float(np.sum(e) * dt),
        "integral_error_0_100s": float(np.sum(e[first]) * dt),
        "integral_abs_error": float(np.sum(np.abs(e)) * dt),
        "max_abs_error_after_settling": float(np.abs(e[settled]).max()) if np.any(settled)
        else None,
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


def run_keys(config: RunConfig, scen: Scenario, plant_node, requirements: RequirementSet | None,
             ) -> dict:
    """The summary's keys about what ran: the vehicle (and the image's, when it was designed
    for another), where the run started, the sea's metrics of a run in waves, the verdicts by
    `requirements` (None: none) and the design point's speed."""
    out: dict = {"vehicle": config.vehicle.name}
    if not config.vehicle_checked:
        out["vehicle_mismatch"] = {"image_designed_for": config.image.vehicle.name,
                                   "vehicle_file": config.vehicle.path}
    out["start_depth_m"] = config.start_depth_m
    if scen.environment is not None and scen.environment.sea is not None:
        out["sea"] = run_sea_metrics(plant_node, config.vehicle)
    if requirements is not None:
        out.update(judge_run(requirements, plant_node, scen, config.vehicle))
    out["design_point"] = {"speed_kn": config.image.design_point.speed_mps / KNOT}
    return out


def summarize(*, scen: Scenario, plant_node, app, outputs: dict, log: Path, wall_s: float,
              rejected: dict, extra: dict | None = None) -> dict:
    rec = plant_node.rec
    t = np.array(rec.t)
    dt = plant_node.period_s
    cmds = np.column_stack([np.interp(t, scen.t, scen.values[:, 0]),
                            np.interp(t, scen.t, scen.values[:, 1])])
    settle_s = settling_requirement().max
    per_output = {name: output_metrics(t, outputs[name], cmds[:, ch], scen, settle_s)
                  for ch, name in enumerate(scen.outputs)}
    depth = outputs["depth"]
    sim_s = float(len(t) * dt)
    c = app.comp.counters if app.comp is not None else None
    m = plant_node.master.stats
    summary = {
        "scenario": scen.name,
        "controller": scen.controller,
        "outputs": per_output,
        "settling": step_settling(t, outputs, cmds, scen, dt),
        "depth_excursion_m": {"peak_abs": float(np.abs(depth - depth[0]).max()),
                              "end": float(depth[-1] - depth[0])},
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
    sched = gain_set.from_log(log, dt)  # a scheduled image's sets (FW_SCHED); single: none
    if sched is not None:
        summary["firmware"]["gain_schedule"] = sched
    if extra:
        summary.update(extra)
    return json_safe(summary)
