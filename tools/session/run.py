"""`finhil run`'s library side: the image a run folder runs (designed and built here unless
given), one scenario through a `Session`, and the fixed-point run compared with the float one.

The wiring itself — participants, modes, the clock — is `tools.session.session`; this module only
puts a run folder around it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from finhil.plant.dynamics import FINS
from finhil.plant.node import PlantNode
from finhil.tools.errors import UsageError
from finhil.tools.firmware.build import DEFAULT_RATE_HZ
from finhil.tools.firmware.toolchain import build
from finhil.tools.output import Progress, write_atomic
from finhil.tools.session.config import RunConfig
from finhil.tools.session.scenario import Scenario
from finhil.tools.session.session import Options, Result, Session
from finhil.tools.spec.requirements import RequirementSet


def prepare(out: Path, controller: str, vehicle: str | None, design: str | None,
            image: str | None, rate_hz: int = DEFAULT_RATE_HZ,
            progress: Callable[[str], None] | None = None, choices: str = "reference") -> Path:
    """The image to run: given, built from a given design, or designed (for `vehicle`, a name
    or a path, with the named choice set: `choice_sets.CHOICE_SETS`) and built here at
    `rate_hz` into `out`; `progress` hears each long step."""
    if image:
        return Path(image)
    say = progress or (lambda _text: None)

    if design is None:
        # deferred: the design stack (python-control, scipy), only for a run that designs
        from finhil.tools.design.point import DesignRequest, choices_for
        from finhil.tools.design.report import write_design

        say(f"designing the {controller} controller (LQG/LTR, robustness analysis, plots)")
        write_design(out / "design", DesignRequest(controller=controller,
                                                   **choices_for(choices, controller)), vehicle)
        design = str(out / "design" / "design.json")
    say(f"building the firmware image at {rate_hz} Hz (realizations compared, quantized, "
        "fidelity checked)")
    image_dict, report, fidelity = build(design, rate_hz, vehicle)
    path = out / "fw-image.json"
    write_atomic(path, json.dumps(image_dict, indent=1) + "\n")
    write_atomic(out / "fw-image.report.json", json.dumps(
        {"build": report, "fidelity": fidelity}, indent=1, default=str) + "\n")
    return path


def run_scenario(config: RunConfig, scen: Scenario, out: Path, options: Options | None = None,
                 telemetry=None, progress: Progress | None = None,
                 requirements: RequirementSet | None = None,
                 float_reference: bool = False) -> Result:
    """Play `scen` once through a session (default options: in-process, cooperative lockstep,
    the scenario over MAVLink); the Result carries the summary, judged by `requirements` when
    given. `progress`: a bar of the simulated time on a terminal. `float_reference`: then the
    same run with the float64 compensator (can-float.log), compared in the summary's
    `float_reference`."""
    if tuple(scen.outputs) != config.outputs:
        raise UsageError(f"{scen.path}: commands {scen.outputs}, the image controls "
                         f"{config.outputs}")
    options = options or Options()
    session = Session(config, out, options, scenario=scen, telemetry=telemetry,
                      requirements=requirements)
    periods = config.periods(scen.duration_s)
    if progress is None:
        res = session.run(periods)
    else:
        with progress.watch(periods * config.period_s,
                            lambda: session.clock.tick * config.period_s, "s simulated",
                            scen.name):
            res = session.run(periods)
    if float_reference:
        flt = run_scenario(config, scen, out, float_options(options))
        res.summary["float_reference"] = float_comparison(res.plant, flt.plant, scen)
    return res


def float_options(options: Options) -> Options:
    """The float reference's session beside a run with `options`: in-process, the same operator,
    its own log; on the run's bus unless that is an in-process one (then a fresh one)."""
    bus = options.bus
    return Options(bus=None if bus is None or bus.startswith("virtual") else bus,
                   operator=options.operator, engine="float", log_name="can-float.log")


def float_comparison(fixed: PlantNode, flt: PlantNode, scen) -> dict:
    """Max and RMS difference of each fin command and output, fixed-point against float, and
    relative to the largest command of each output."""
    a, b = fixed.outputs(), flt.outputs()
    ca, cb = np.array(fixed.rec.fin_cmd), np.array(flt.rec.fin_cmd)
    out = {}
    for ch, name in enumerate(scen.outputs):
        d = a[name] - b[name]
        size = max(float(np.abs(scen.values[:, ch]).max()), 1e-9)
        out[name] = {"max_diff": float(np.abs(d).max()), "rms_diff": float(np.sqrt(np.mean(d**2))),
                     "max_diff_percent_of_command": float(np.abs(d).max() / size * 100)}
    for i, fin in enumerate(FINS):
        d = ca[:, i] - cb[:, i]
        out[f"{fin}_command"] = {"max_diff_deg": float(np.degrees(np.abs(d).max())),
                                 "rms_diff_deg": float(np.degrees(np.sqrt(np.mean(d**2))))}
    return out



