"""docs/turn-feedforward.md: what drives the vertical coupling in a turn on this plant, and what
the turn feedforward (firmware_sim.feedforward) does to it in the nonlinear loop (issue 31).

    python scripts/turn_feedforward.py --work DIR [--images DIR] [--jobs N]

Part 1 (seconds): the held trims (tools.design.feedforward.held_trim) at the design speed over
−3…+1 °/s, and at each the heave and pitch accelerations that roll, sideslip and the turn rate
contribute (each set back to zero, the rest and the fins kept), as the stern angle that would
cancel each. Part 2 (minutes): step-small, nominal-small and step-small-r-theta, and the 30 kn
sweep of `finhil compare`, each with the image as built and with the feedforward variants.
Part 5 (seconds): the `mixed` stern's measured-rate path through eq. 3-2 and the closed-loop
poles (tools.design.feedforward_robustness) at the design point and every node of the table;
`--robustness-only` recomputes just this part and splices it into the existing doc.
`--images DIR`: the base images DIR/<scenario>/fw-image.json (e.g. a golden folder); else each
controller is designed and built here.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from finhil.defaults import PSI_ZDOT, R_THETA

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "turn-feedforward.md"
RATES_DEG_S = (-3.0, -2.0, -1.5, -1.05, -0.5, 0.0, 0.5, 1.0)
SCENARIOS = {"step-small": PSI_ZDOT, "nominal-small": PSI_ZDOT,
             "step-small-r-theta": R_THETA}
VARIANTS = ("command", "mixed", "roll")  # tools.design.feedforward.INPUTS
SWEEP_VARIANTS = ("mixed",)


def coupling_table(plant, speed: float) -> list[str]:
    """Held ψ̇–ż trims and the heave/pitch contributions of roll, sideslip and turn rate."""
    from finhil.tools.design.feedforward import trim_grid

    rows = trim_grid(plant, PSI_ZDOT, [speed], [math.radians(r) for r in RATES_DEG_S])[0]
    out = ["| ψ̇ (°/s) | φ (°) | β (°) | r (°/s) | θ (°) | stern (°) | rudder (°) | "
           "stern to cancel: roll φ | sideslip v | turn rate r, p, q | ż from v sinφ cosθ (m/s) |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for t in rows:
        x = [*t.state, 0.0, 0.0, 0.0, 0.0]
        u = [t.stern_rad, 0.0, t.rudder_rad, t.rps]
        f0 = np.real(plant.f_complex(np.array(x, complex), np.array(u, complex)))
        h = 1e-30
        uc = np.array(u, complex)
        uc[0] += 1j * h
        dq_ds = np.imag(plant.f_complex(np.array(x, complex), uc))[4] / h  # ∂q̇/∂δs
        cancel = []
        for idx in ((6,), (1,), (3, 4, 5)):  # φ; v; p, q, r
            x2 = list(x)
            for i in idx:
                x2[i] = 0.0
            f2 = np.real(plant.f_complex(np.array(x2, complex), np.array(u, complex)))
            cancel.append(math.degrees((f0[4] - f2[4]) / dq_ds))  # Δq̇ as a stern angle
        s = t.state
        out.append(f"| {math.degrees(t.rate_rad_s):+.2f} | {math.degrees(s[6]):+.2f} | "
                   f"{math.degrees(math.atan2(s[1], s[0])):+.2f} | {math.degrees(s[5]):+.3f} | "
                   f"{math.degrees(s[7]):+.3f} | {math.degrees(t.stern_rad):+.3f} | "
                   f"{math.degrees(t.rudder_rad):+.3f} | "
                   + " | ".join(f"{c:+.3f}" for c in cancel)
                   + f" | {s[1] * math.sin(s[6]) * math.cos(s[7]):+.3f} |")
    return out


def _run(job: tuple) -> tuple:
    """One run in a worker: (key, image, scenario or sweep rate, folder) → (key, row)."""
    key, image, what, folder = job[:4]
    from finhil.tools.session.config import load_config

    cfg = load_config(image, None)
    start = math.degrees(cfg.image.design_point.trim_outputs.get("psidot", 0.0))
    if len(job) > 4:  # the speed sweep: compare's start (the design rudder at this speed)
        import dataclasses

        from finhil.plant.dynamics import heading_rate
        from finhil.plant.vehicle import KNOT

        cfg = dataclasses.replace(cfg, start_speed_mps=job[4] * KNOT,
                                  start_rudder_rad=cfg.image.design_point.trim_fins_rad["rudder"])
        start = math.degrees(heading_rate(cfg.start_trim().state))
    if isinstance(what, str):
        from finhil.tools.session.run import run_scenario
        from finhil.tools.session.scenario import load as load_scenario
        from finhil.tools.spec.judge import judge_run
        from finhil.tools.spec.requirements import shipped

        scen = load_scenario(what).for_controller(cfg.controller)
        Path(folder).mkdir(parents=True, exist_ok=True)
        r = run_scenario(cfg, scen, Path(folder))
        s = r.summary
        s.update(judge_run(shipped(), r.plant, scen, cfg.vehicle))
        return key, {"settling": [{k: v["settling_time_s"] for k, v in st["outputs"].items()}
                                  for st in s["settling"]],
                     "depth": s["depth_excursion_m"],
                     "failed": [q["id"] for q in s["requirements"] if q["passed"] is False],
                     "fins": {f: (v["max_angle_deg"], v["max_rate_deg_s"])
                              for f, v in s["fins"].items() if f != "sail"}}
    from finhil.tools.session.compare import sweep_row, sweep_scenario

    row = sweep_row(cfg, sweep_scenario(what, PSI_ZDOT, start), Path(folder), what)
    return key, {"peak": row["depth_excursion_peak_m"], "end": row["depth_excursion_end_m"],
                 "rate": row["max_commanded_rate_deg_s"]}


def images(work: Path, base_dir: str | None) -> dict[tuple[str, str], str]:
    """(scenario, variant) → image path: the base image and its feedforward copies."""
    from finhil.firmware_sim.image import load
    from finhil.plant.vehicle import find
    from finhil.tools.design.feedforward import add_to_image
    from finhil.tools.output import write_atomic
    from finhil.tools.session.run import prepare

    out = {}
    for scen, ctl in SCENARIOS.items():
        base = (Path(base_dir) / scen / "fw-image.json" if base_dir
                else prepare(work / "base" / ctl, ctl, None, None, None))
        img = load(base)
        out[(scen, "none")] = str(base)
        for v in VARIANTS:
            p = work / "images" / f"{scen}-{v}.json"
            if not p.exists():
                p.parent.mkdir(parents=True, exist_ok=True)
                vh = img.vehicle
                new = add_to_image(img.raw, find(vh.name, vh.sha256, vh.path), v)
                write_atomic(p, json.dumps(new, indent=1) + "\n")
            out[(scen, v)] = str(p)
    return out


def _fmt_settle(st: list[dict]) -> str:
    return "; ".join(", ".join(f"{k} {'—' if v is None else f'{v:.0f} s'}" for k, v in s.items())
                     for s in st)


def robustness_section(design_json: Path | None) -> list[str]:
    """Part 5: the measured-rate stern path (δs += k·ψ̇, k the table's slope) through 3-2 and
    the closed-loop poles, the ψ̇–ż design (design.json, else the default design) against the
    plant at each node of the table's grid, without and with the path."""
    from finhil.plant.vehicle import load as load_vehicle
    from finhil.tools.design import feedforward_robustness as fr
    from finhil.tools.design.feedforward import RATES_DEG_S as TABLE_RATES
    from finhil.tools.design.feedforward import SPEEDS_MPS
    from finhil.tools.design.point import FREQ

    v = load_vehicle(None)
    if design_json is not None and design_json.exists():
        art, src = json.loads(design_json.read_text()), "the base image's design.json"
    else:
        from finhil.tools.design.point import DesignRequest, run_design

        art = run_design(v, DesignRequest(controller=PSI_ZDOT)).artifact()
        src = "the default design (what `finhil design` writes)"
    at, nodes = fr.check(art, v, list(SPEEDS_MPS), list(TABLE_RATES))
    tau = v.fins["stern"].time_constant_s
    gm = at.gain_margin
    worst, sign = fr.gain_margins(nodes)
    lo, hi = fr.failing_band(art, at.k, tau)
    e = fr.low_frequency_error(art, at.k, tau)
    sm = fr.summary(nodes)
    broken = ", ".join(f"{u:g} m/s {r:+g} °/s" for u, r in sm["broken"]) or "none"
    mended = ", ".join(f"{u:g} m/s {r:+g} °/s" for u, r in sm["mended"]) or "none"
    return ["## 5. The measured-rate path through the robustness test (eq. 3-2)", "",
            f"The ψ̇–ż compensator of {src} (the one the feedforward images carry) on the plant "
            "linearized at each held trim of the table's grid (`tools/design/"
            "feedforward_robustness.check`), without and with the `mixed` stern's path "
            "δs += k·ψ̇_measured, k the table's local slope (central differences of the "
            "tabulated stern, in ° of stern per °/s = s; the slew limiter inactive in small "
            "signal); the path enters between the command integrator and the servo lag. "
            "3-2 as the bench checks a region: σmax[(G̃ − G)G⁻¹] ≤ σmin[I + T⁻¹] on the design's "
            "grid; the margin is min over ω of their ratio (holds iff ≥ 1). 'stable' is the "
            "linear closed loop (design compensator, node plant); the slowest pole its largest "
            "real part; the path gain margin the factor on k (either sign) at which that loop "
            "goes unstable. The design point row uses the design's own plant, so without the path "
            "E = 0 (margin ∞).", "",
            f"- Design point: k = {at.k:+.3f} s; with the path 3-2 "
            f"{'holds' if at.passes[1] else 'fails'} (margin {at.margin[1]:.3g}, failing over "
            f"{lo:.3g}–{hi:.3g} rad/s); the loop "
            f"{'stays stable' if at.stable[1] else 'goes UNSTABLE'}, slowest pole "
            f"{at.slowest[0]:+.4f} → {at.slowest[1]:+.4f} rad/s; it goes unstable only at "
            f"{gm:+.3g} × k (the path's gain margin). The error is one entry: at "
            f"{FREQ[0]:g} rad/s |E_pre| = [[{e[0, 0]:.3g}, {e[0, 1]:.3g}], [{e[1, 0]:.3g}, "
            f"{e[1, 1]:.3g}]] (scaled ψ̇, ż), the path couples the measured ψ̇ into ż through "
            "the stern; 3-2 bounds an unstructured error, so it is a sufficient test that "
            "this structured one fails by that entry alone.",
            f"- Grid ({sm['nodes']} nodes): stable {sm['stable'][0]} → {sm['stable'][1]}; 3-2 "
            f"holds {sm['passes'][0]} → {sm['passes'][1]}. The path breaks 3-2 (or stability) "
            f"at: {broken}; it mends 3-2 at: {mended}. The smallest factor on the table's k "
            f"that destabilizes a node stable without it: {sign * worst:+.3g} "
            "(path gain margin; — : unstable without the path).", "",
            *fr.table_lines(at, nodes), ""]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", required=True, help="folder for the images and runs")
    ap.add_argument("--images", help="base images: DIR/<scenario>/fw-image.json")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--robustness-only", action="store_true",
                    help="recompute part 5 only and splice it into the existing doc")
    a = ap.parse_args(argv)
    work = Path(a.work)
    design_json = (Path(a.images) / "step-small" / "design" / "design.json" if a.images
                   else work / "base" / PSI_ZDOT / "design" / "design.json")
    if a.robustness_only:
        head = OUT.read_text()
        head = head.split("\n## 5. ")[0].split("\n## Reading")[0].rstrip("\n")
        OUT.write_text(head + "\n\n" + "\n".join(robustness_section(design_json)) + DISCUSSION)
        print(f"wrote {OUT} (part 5)")
        return 0
    from finhil.plant.dynamics import Plant
    from finhil.plant.vehicle import load as load_vehicle

    plant = Plant(load_vehicle(None))
    imgs = images(work, a.images)
    from finhil.firmware_sim.image import load

    speed = load(imgs[("step-small", "none")]).design_point.speed_mps
    jobs = [((s, v), p, s, str(work / "runs" / f"{s}-{v}")) for (s, v), p in imgs.items()]
    from finhil.tools.session.compare import SWEEP_DEG_S

    sweep = [r for r in SWEEP_DEG_S if -3.0 <= r <= 1.0]
    for v in ("none", *SWEEP_VARIANTS):
        jobs += [(("sweep", v, r), imgs[("step-small", v)], r,
                  str(work / "runs" / f"sweep-{v}{r:+.1f}")) for r in sweep]
    from finhil.tools.session.compare import SPEED_SWEEP_KN

    for v in ("none", *SWEEP_VARIANTS):
        jobs += [(("speed", v, sp, r), imgs[("step-small", v)], r,
                  str(work / "runs" / f"speed{sp:g}-{v}{r:+.1f}"), sp)
                 for sp in SPEED_SWEEP_KN if sp != 30.0 for r in sweep]
    res = {}
    with ProcessPoolExecutor(a.jobs) as ex:
        for k, (key, row) in enumerate(ex.map(_run, jobs), 1):
            res[key] = row
            print(f"[{k}/{len(jobs)}] {key}", file=sys.stderr)
    lines = ["# The turn feedforward: what drives depth in a turn, and what a trim feedforward "
             "does (issue 31)", "",
             "Generated by `python scripts/turn_feedforward.py` (do not edit by hand).", "",
             f"## 1. The held trims at the design speed ({speed:.2f} m/s)", "",
             "The trim the ψ̇–ż controller is asked to hold (ψ̇ at the rate, ż = 0, "
             "`tools/design/feedforward.held_trim`), and the pitch acceleration that each "
             "of roll, sideslip and the turn's rates contributes there (set back to zero, the "
             "rest and the fins kept), as the stern angle that cancels it (Δq̇ / ∂q̇/∂δs; "
             "not additive: the terms are nonlinear).", "", *coupling_table(plant, speed), "",
             "## 2. The nonlinear loop: settling on both outputs (s per step; — : not within "
             "the run) and peak |Δz|", "",
             "| scenario | feedforward | settling per step | depth peak / end (m) | "
             "max stern / rudder (°, °/s) | requirements failed |", "|---|---|---|---|---|---|"]
    for scen in SCENARIOS:
        for v in ("none", *VARIANTS):
            r = res[(scen, v)]
            f = r["fins"]
            lines.append(f"| {scen} | {v} | {_fmt_settle(r['settling'])} | "
                         f"{r['depth']['peak_abs']:.2f} / {r['depth']['end']:+.2f} | "
                         f"{f['stern'][0]:.2f}, {f['stern'][1]:.2f} / {f['rudder'][0]:.2f}, "
                         f"{f['rudder'][1]:.2f} | {', '.join(r['failed']) or 'none'} |")
    lines += ["", "## 3. The 30 kn sweep (ψ̇–ż, `finhil compare`'s runs): peak / end |Δz| (m)", "",
              "| ψ̇c (°/s) | " + " | ".join(("none", *SWEEP_VARIANTS)) + " |",
              "|---|" + "---|" * (1 + len(SWEEP_VARIANTS))]
    for r in sweep:
        lines.append(f"| {r:+.1f} | " + " | ".join(
            f"{res[('sweep', v, r)]['peak']:.2f} / {res[('sweep', v, r)]['end']:+.2f}"
            for v in ("none", *SWEEP_VARIANTS)) + " |")
    lines += ["", "## 4. The speed sweep (start in the design rudder at each propeller speed): "
              "worst peak |Δz| over −3…+1 °/s (m), and runs within the goal's 1.5 m", "",
              "| speed (kn) | " + " | ".join(("none", *SWEEP_VARIANTS)) + " |",
              "|---|" + "---|" * (1 + len(SWEEP_VARIANTS))]
    for sp in [s_ for s_ in SPEED_SWEEP_KN if s_ != 30.0] + [30.0]:
        cells = []
        for v in ("none", *SWEEP_VARIANTS):
            pk = [res[("speed", v, sp, r)]["peak"] if sp != 30.0 else res[("sweep", v, r)]["peak"]
                  for r in sweep]
            worst = int(np.argmax(pk))
            cells.append(f"{max(pk):.2f} at {sweep[worst]:+.1f} °/s; "
                         f"{sum(p <= 1.5 for p in pk)} of {len(pk)} ≤ 1.5 m")
        lines.append(f"| {sp:g} | " + " | ".join(cells) + " |")
    lines += ["", *robustness_section(design_json)]
    OUT.write_text("\n".join(lines) + DISCUSSION)
    (work / "results.json").write_text(json.dumps({repr(k): v for k, v in res.items()},
                                                  indent=1))
    print(f"wrote {OUT}")
    return 0


DISCUSSION = """
## Reading

The variants (`python -m finhil.tools.design.feedforward IMAGE --out NEW --source S`): `command`
reads both fins' offsets at the operator's bearing-rate command (a pure feedforward: the loop is
unchanged); `mixed` (the default) reads the stern at the measured bearing rate and the rudder at
the command; `roll` reads the stern at the measured roll SENS_ATTITUDE.Phi (the trim's stern
against its roll) and the rudder at the command. Each offset moves toward its table value at
half the servo rate.

- What drives it (part 1): on this plant roll puts no pitch moment of its own (neutral
  buoyancy, centres of gravity and buoyancy on one vertical: the roll column is zero); the
  pitch coupling is the turn's rates (the r², p·r, q·r and Munk terms), partly cancelled by the
  sideslip's; roll enters the depth rate kinematically, as v sinφ cosθ. So the stern a turn
  needs follows the turn rate the boat actually has, not its roll and not the command.
- The numbers agree (parts 2–4): the stern read at the measured bearing rate (`mixed`) cuts
  the depth excursion where the others do not; read at the command it comes too early (the
  boat's rate lags it), read at the roll too late and too far (the roll overshoots).
- What it cannot do: a static offset moves no closed-loop pole. The ż of every step decays
  with the slowest mode of the loop (issue 27: −0.0146 rad/s, 68 s, a Kalman-filter pole at the
  G_FOL zero); to be inside the 0.01 m/s band 60 s after a step, the ż left at the end of the
  step's ramp must be below 0.01·e^(0.0146·60) ≈ 0.024 m/s, and the transient of a
  0.45–1 °/s step leaves more than that with any of these offsets. The first step of
  step-small also starts from the design trim's own ż (the θ = 0 trim sinks at 0.046 m/s).
- The `mixed` stern is a feedback of the measured bearing rate (part 5): in small signal a
  gain k = the table's slope between the command integrator and the servo. It keeps every
  node's linear loop as stable as it was and barely moves the slowest pole, but it takes the
  sufficient test of eq. 3-2 away at the design point itself and at most nodes where the
  design passed it: the robustness the design's μ and q certify does not cover the `mixed`
  loop. The `command` source adds no loop (3-2 as without the feedforward).
"""


if __name__ == "__main__":
    raise SystemExit(main())
