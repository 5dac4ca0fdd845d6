"""Depth, pitch and fin activity at periscope depth over sea state and heading, for both
controllers (issue 32's closing table). A script, not a test.

    python scripts/sea_table.py [--work DIR] [--duration S] [--skip S] [--json] [--workers N]
                                [--sea-states 3,4,5,6] [--headings 0,45,90,135,180]

Each case is `scenarios/periscope-head-seas.toml` (axis at 20 m, straight on heading 0 at the
design speed, zero bearing rate and depth rate, or zero pitch for r-theta) with the sea state's
significant height and modal period (NATO STANAG 4194's table: SS3 0.88 m / 7.5 s, SS4 1.88 m /
8.8 s, SS5 3.25 m / 9.7 s, SS6 5.0 m / 12.4 s) and the waves coming from the heading given
(0 head, 90 beam from starboard, 180 following), the same seed throughout; the run is the
bench's session in lockstep (`run_scenario`), the metrics `tools.session.wave_metrics` over the
run after the first `--skip` seconds. The images are designed and built once into --work.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from finhil.defaults import CONTROLLER_NAMES
from finhil.plant.sea import SEA_STATES
from finhil.tools.session.config import load_config
from finhil.tools.session.run import prepare, run_scenario
from finhil.tools.session.scenario import load
from finhil.tools.session.session import Options
from finhil.tools.session.wave_metrics import wave_metrics

CONTROLLERS = CONTROLLER_NAMES
BASE = "periscope-head-seas"


def _ints(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"a comma-separated list of integers, not {text!r}")\
            from None


def case(work: Path, controller: str, sea_state: int, heading: int, duration: float,
         skip: float) -> dict:
    """One run and its metrics."""
    img = work / "images" / controller
    image = img / "fw-image.json"
    if not image.exists():
        img.mkdir(parents=True, exist_ok=True)
        prepare(img, controller, None, None, None)
    cfg = load_config(image)
    base = load(BASE)
    hs, tp = SEA_STATES[sea_state]
    env = base.environment
    env = dataclasses.replace(env, sea=dataclasses.replace(env.sea, hs_m=hs, tp_s=tp,
                                                           heading_deg=float(heading)))
    keep = base.t <= duration
    scen = dataclasses.replace(base, t=base.t[keep].copy(), values=base.values[keep].copy(),
                               environment=env)
    if scen.t[-1] < duration:
        scen = dataclasses.replace(scen, t=np.append(scen.t, duration),
                                   values=np.vstack([scen.values, scen.values[-1]]))
    scen = scen.for_controller(controller)
    out = work / "runs" / f"{controller}-ss{sea_state}-{heading:03d}"
    out.mkdir(parents=True, exist_ok=True)
    res = run_scenario(cfg, scen, out, Options(operator="direct"))
    rec = res.plant.rec
    x = np.array(rec.state)
    top = max(cfg.vehicle.crossflow.breadth_m) / 2  # the pressure hull's top above the axis
    m = wave_metrics(np.array(rec.t), np.array(rec.fins), np.array(rec.fin_rate), x[:, 10],
                     x[:, 7], skip_s=skip, hull_top_m=top)
    return {"controller": controller, "sea_state": sea_state, "hs_m": hs, "tp_s": tp,
            "heading_deg": heading, **m}


def table(rows: list[dict]) -> str:
    """The rows as a Markdown table."""
    head = ("| controller | SS (Hs m, Tp s) | waves from | depth RMS m | shallowest m | deepest m |"
            " pitch RMS deg | stern RMS deg | stern rate RMS deg/s | stern band power deg² |"
            " rudder RMS deg |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        if r["broached"]:  # past a broach the plant (no free surface) is outside its model
            lines.append(f"| {r['controller']} | {r['sea_state']} ({r['hs_m']:g}, "
                         f"{r['tp_s']:g}) | {r['heading_deg']}° | broached |" + " |" * 7)
            continue
        lines.append(
            f"| {r['controller']} | {r['sea_state']} ({r['hs_m']:g}, {r['tp_s']:g}) | "
            f"{r['heading_deg']}° | {r['depth_rms_m']:.2f} | {r['depth_min_m']:.1f} | "
            f"{r['depth_max_m']:.1f} | {r['pitch_rms_deg']:.3f} | "
            f"{r['stern']['angle_rms_deg']:.3f} | {r['stern']['rate_rms_deg_s']:.3f} | "
            f"{r['stern']['band_power_deg2']:.4f} | {r['rudder']['angle_rms_deg']:.3f} |")
    return "\n".join(lines)


def _progress(cases: list, quiet: bool) -> Callable[[Iterable], Iterable]:
    """tqdm over the runs on a terminal, nothing otherwise."""
    try:
        from tqdm import tqdm
    except ImportError:
        return lambda it: it
    return lambda it: tqdm(it, total=len(cases), disable=quiet, unit="run")


def rows(work: Path, sea_states: list[int], headings: list[int], duration: float = 600.0,
         skip: float = 100.0, workers: int = 1, quiet: bool = True) -> list[dict]:
    """Every controller × sea state × heading's metrics, in that order; the images are
    designed once (first, in this process), the runs spread over `workers` processes."""
    cases = [(c, s, h) for c in CONTROLLERS for s in sea_states for h in headings]
    for c in CONTROLLERS:  # design and build each image once, before the workers share it
        img = work / "images" / c
        if not (img / "fw-image.json").exists():
            img.mkdir(parents=True, exist_ok=True)
            prepare(img, c, None, None, None)
    bar = _progress(cases, quiet)
    if workers <= 1:
        return [case(work, c, s, h, duration, skip) for c, s, h in bar(cases)]
    with ProcessPoolExecutor(workers) as pool:
        futs = [pool.submit(case, work, c, s, h, duration, skip) for c, s, h in cases]
        return [f.result() for f in bar(futs)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", type=Path, default=Path("sea-table"))
    p.add_argument("--duration", type=float, default=600.0)
    p.add_argument("--skip", type=float, default=100.0)
    p.add_argument("--sea-states", type=_ints, default=[3, 4, 5])
    p.add_argument("--headings", type=_ints, default=[0, 45, 90, 135, 180])
    p.add_argument("--json", action="store_true")
    p.add_argument("--workers", type=int, default=1, help="runs in parallel (default 1)")
    a = p.parse_args(argv)
    bad = [s for s in a.sea_states if s not in SEA_STATES]
    if bad or not 0 < a.skip < a.duration or a.workers < 1:
        p.exit(2, f"sea_table: sea states from {sorted(SEA_STATES)}, 0 < --skip < "
                  f"--duration and --workers >= 1\n")
    got = rows(a.work, a.sea_states, a.headings, a.duration, a.skip, a.workers,
               quiet=a.json or not sys.stderr.isatty())
    if a.json:
        json.dump(got, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(table(got))
    return 0


if __name__ == "__main__":
    sys.exit(main())
