"""A design checked on the nonlinear bench: one scenario run in-process with the image built from
design.json, each commanded step's settling on both outputs (thesis Fig 5-2) and the fins'
peak rates against their limits.

The settling rule is section 2.5's, and its one definition is the requirements package's
(`tools.spec.metrics.step_settling` with the shipped `2.5-settling`: an output has settled once
it stays within 5 % of its own step, never tighter than a floor, until the next step).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

from finhil.plant.dynamics import FINS
from finhil.tools.spec import metrics
from finhil.tools.spec.metrics import Step, steps_of
from finhil.tools.spec.requirements import Requirement, shipped

SETTLING = "2.5-settling"


def settling_requirement() -> Requirement:
    """The shipped section-2.5 settling requirement: its band rule and its limit (s)."""
    return shipped().get(SETTLING)


def step_settling(t: np.ndarray, commands: dict[str, np.ndarray], outputs: dict[str, np.ndarray],
                  steps: list[Step], end_s: float) -> list[dict]:
    """Per step and per output: {"t_s", "output", "band", "settling_time_s"} by the shipped
    `2.5-settling` (an output whose window holds no sample is left out)."""
    details = metrics.step_settling(settling_requirement(), t, commands, outputs, steps, end_s)
    return [{"t_s": d.extra["step_t_s"], "output": d.extra["output"], "band": d.extra["band"],
             "settling_time_s": d.value} for d in details]


def run_check(design_json: Path, scenario: str, controller: str,
              out: Path | None = None) -> dict:
    """Build the image of `design_json`, run `scenario` (for `controller`) in-process and
    return its settling rows, the worst settling, the fins' peak rates and their limits."""
    # deferred: the design check runs a whole session (the session stack) only when asked
    from finhil.tools.session.config import load_config
    from finhil.tools.session.run import prepare, run_scenario
    from finhil.tools.session.scenario import load as load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        where = Path(out) if out is not None else Path(tmp)
        where.mkdir(parents=True, exist_ok=True)
        img = prepare(where, controller, None, str(design_json), None)
        cfg = load_config(img, None, controller=controller)
        scen = load_scenario(scenario).for_controller(controller)
        res = run_scenario(cfg, scen, where)
    rec = res.plant.rec
    t = np.array(rec.t)
    ys = res.plant.outputs()
    cmds = np.array(scen.commands_many(t))
    commands = {o: cmds[:, i] for i, o in enumerate(scen.outputs)}
    outputs = {o: ys[o] for o in scen.outputs}
    dt = float(t[1] - t[0])
    rows = step_settling(t, commands, outputs, steps_of(scen), float(t[-1] + dt))
    rates = np.degrees(np.abs(np.array(rec.fin_rate)).max(axis=0))
    limits = {f: math.degrees(cfg.vehicle.fins[f].rate_limit_rad_s) for f in ("stern", "rudder")}
    peak = {f: float(rates[FINS.index(f)]) for f in ("stern", "rudder")}
    worst = max((r["settling_time_s"] for r in rows), default=0.0)
    limit_s = settling_requirement().max
    return {"scenario": scenario, "controller": controller, "settling": rows,
            "worst_settling_s": worst, "peak_fin_rate_deg_s": peak,
            "fin_rate_limit_deg_s": limits,
            "depth_peak_m": float(np.abs(ys["depth"] - ys["depth"][0]).max()),
            "passed": bool(worst <= limit_s and all(peak[f] <= limits[f] for f in peak))}
