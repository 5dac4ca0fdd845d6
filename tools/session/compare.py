"""`finhil compare`: the thesis's Chapter 5 comparison of the two controllers.

Both controllers fly their scenarios (ψ̇–ż: appendix-c; r–θ: table-5-1; both: nominal-small and
turn-2dps, the r–θ controller commanded zero pitch where ψ̇–ż is commanded zero depth rate), and
a sweep of commanded bearing rates (Figs 5-6/5-7): a 5 s ramp from the design point to the
command, held with zero depth rate (zero pitch), 100 s; the integral yaw-rate error
∫(ψ̇_c − ψ̇) dt (eq. 5-1, true heading rate for both) and the depth excursion over the 100 s, both
its peak |z − z0| and its end value z(100 s) − z0 (for a zero depth-rate command the end value
is the depth-rate integral error; the peak is the transient the end value can hide). Every run
is judged by the requirements (`finhil.tools.spec`, the thesis's by default; `--spec` another
set), each row naming its requirement's id. The report answers which controller holds depth
better in a turn (by the peak), by how much, and where each degrades.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path

import numpy as np

from finhil.defaults import PSI_ZDOT, R_THETA
from finhil.firmware_sim.image import ImageError
from finhil.firmware_sim.image import load as load_image
from finhil.plant.dynamics import heading_rate
from finhil.plant.vehicle import KNOT
from finhil.tools.design.controllers import CONTROLLER_OUTPUTS
from finhil.tools.errors import UsageError
from finhil.tools.output import write_atomic
from finhil.tools.session.config import load_config
from finhil.tools.session.run import prepare, run_scenario
from finhil.tools.session.scenario import Scenario
from finhil.tools.session.scenario import load as load_scenario
from finhil.tools.spec.judge import judge_run
from finhil.tools.spec.requirements import RequirementSet, shipped

SWEEP_DEG_S = (-3.0, -2.5, -2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0)
MATCHING = {PSI_ZDOT: ("appendix-c", "nominal-small", "turn-2dps"),
            R_THETA: ("table-5-1", "nominal-small", "turn-2dps")}
SWEEP_S = 100.0
DEGRADED_M = 10.0  # peak |depth excursion| over 100 s an operator would not accept in a turn
SPEED_SWEEP_KN = (10.0, 15.0, 20.0, 25.0, 30.0)  # the speed sweep's straight-ahead speeds
GOAL_RANGE_DEG_S = (-3.0, 1.0)  # issue 20: the commanded rates its goal holds the sweep to
DEPTH_REQUIREMENT = "depth-excursion"  # the requirement whose limit is the goal's depth


def sweep_scenario(psidot_deg_s: float, controller: str, start_deg_s: float) -> Scenario:
    """Ramp over 5 s from the design point's bearing rate to the command, then hold 100 s."""
    t = np.array([0.0, 5.0, SWEEP_S])
    a = np.radians([start_deg_s, psidot_deg_s, psidot_deg_s])
    outs = CONTROLLER_OUTPUTS[controller]
    return Scenario(f"sweep {psidot_deg_s:+.1f} deg/s", "<sweep>", controller, outs, t,
                    np.column_stack([a, np.zeros(3)]))


def compact(rows: list[dict]) -> list[dict]:
    """Verdict rows without their detail: id, value, limit, unit, passed."""
    return [{k: r[k] for k in ("id", "value", "limit", "unit", "passed")} for r in rows]


def sweep_row(cfg, scen: Scenario, d: Path, cmd: float, reqs: RequirementSet | None = None) -> dict:
    """One sweep run: the integral yaw-rate error, the depth excursion's peak and end over the
    100 s, the fins' largest angles and rates (the servos' and the commanded ones), the
    firmware's switches, and the verdict of every requirement on the run."""
    d.mkdir(parents=True, exist_ok=True)
    r = run_scenario(cfg, scen, d)
    s, plant = r.summary, r.plant
    y = plant.outputs()
    t = np.array(plant.rec.t)
    c = np.interp(t, scen.t, scen.values[:, 0])
    yaw_int = float(np.degrees(np.sum(c - y["psidot"]) * plant.period_s))
    cmds = np.array(plant.rec.fin_cmd)
    cmd_rate = np.degrees(np.abs(np.diff(cmds, axis=0)).max(axis=0)) / plant.period_s
    comp = getattr(r.app, "comp", None)
    u_end_kn = float(plant.rec.state[-1][0]) / KNOT
    row = {"psidot_cmd_deg_s": cmd, "integral_yaw_error_deg": yaw_int, "end_speed_kn": u_end_kn,
           "depth_excursion_peak_m": s["depth_excursion_m"]["peak_abs"],
           "depth_excursion_end_m": s["depth_excursion_m"]["end"],
           "max_stern_deg": s["fins"]["stern"]["max_angle_deg"],
           "max_rudder_deg": s["fins"]["rudder"]["max_angle_deg"],
           "max_fin_rate_deg_s": {f: s["fins"][f]["max_rate_deg_s"] for f in ("stern",
                                                                              "rudder")},
           "max_commanded_rate_deg_s": {"stern": float(cmd_rate[0]),
                                        "rudder": float(cmd_rate[2])},
           "failsafe_events": len(s["firmware"]["failsafe_events"]),
           "requirements": compact(judge_run(reqs or shipped(), plant, scen,
                                             cfg.vehicle)["requirements"])}
    if comp is not None and hasattr(comp, "switches"):
        sch = cfg.image.schedule
        row["switches"] = comp.switches
        row["final_set"] = {k: sch.points[comp.active].get(k) for k in ("speed_kn",
                                                                        "rate_deg_s")}
        if sch.mode == "interpolate":
            row.pop("switches")
    return row


def schedule_folders(dirs: list[str] | None) -> dict[str, Path]:
    """Per controller, the `finhil schedule` folder given (`--schedule`, any number): the
    controller is the one its switched image holds; two folders of one controller are refused."""
    # deferred: gain scheduling's design stack (python-control), only for the schedules
    from finhil.tools.design.scheduling import IMAGES

    out: dict[str, Path] = {}
    for d in dirs or []:
        path = Path(d) / IMAGES["switch"]
        if not path.exists():
            raise UsageError(f"{d}: no {IMAGES['switch']} (make it with `finhil schedule "
                             f"--controller psi-zdot|r-theta --out {d}`)")
        try:
            ctl = load_image(path).controller
        except ImageError as e:
            raise UsageError(str(e)) from None
        if ctl in out:
            raise UsageError(f"--schedule: {out[ctl]} and {d} both hold {ctl} schedules")
        out[ctl] = Path(d)
    return out


def scheduled_configs(out: Path, vehicle_name: str | None, schedule_dirs: list[str] | None,
                      single, progress=None) -> tuple[dict, dict[str, str]]:
    """The scheduled controllers of both kinds (`finhil schedule`'s images: given, or made here
    in DIR/schedule-CONTROLLER), each started in the single ψ̇–ż design's trim so that all fly
    the same sweeps; and the schedule folder of each controller."""
    # deferred: gain scheduling's design stack (python-control), only for the schedules
    from finhil.tools.design.scheduling import IMAGES, run_schedule

    given = schedule_folders(schedule_dirs)
    dp = single.image.design_point
    cfgs, folders = {}, {}
    for ctl in MATCHING:
        folder = given.get(ctl) or out / f"schedule-{ctl}"
        if ctl not in given:
            run_schedule(ctl, folder, vehicle_name=vehicle_name, progress=progress)
        # a folder made here is named relative to the compare folder (made under a staging
        # name); a given one absolute (a relative --schedule is not relative to DIR)
        folders[ctl] = str(folder.resolve()) if ctl in given else folder.name
        for mode, name in IMAGES.items():
            path = folder / name
            if not path.exists():
                raise UsageError(f"{folder}: no {name} (make it with `finhil schedule "
                                 f"--controller {ctl} --out {folder}`)")
            cfg = load_config(path, vehicle_name, controller=ctl)
            cfgs[f"{ctl}-scheduled-{mode}"] = dataclasses.replace(
                cfg, start_speed_mps=dp.speed_mps, start_rudder_rad=dp.trim_fins_rad["rudder"])
    return cfgs, folders


_JOBS: list[tuple] = []  # the sweep runs a forked worker reads (set before the pool forks)


def _job(i: int) -> dict:
    _part, _ctl, _extra, cfg, scen, d, cmd, reqs = _JOBS[i]
    return sweep_row(cfg, scen, d, cmd, reqs)


def sweep_rows(jobs: list[tuple], reqs: RequirementSet, workers: int, say) -> list[dict]:
    """Every sweep run's row, in the order of `jobs`: in this process, or over `workers`
    forked processes (each run is independent: its own session, folder and seedless plant)."""
    label = lambda j: f"{j[1]} {j[2].get('speed_kn', 30):g} kn {j[6]:+.1f} deg/s"  # noqa: E731
    if workers <= 1:
        rows = []
        for j in jobs:
            say(label(j))
            rows.append(sweep_row(*j[3:], reqs))
        return rows
    # deferred: the worker pool, only for --workers above 1
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    global _JOBS
    _JOBS = [(*j, reqs) for j in jobs]
    try:
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as ex:
            rows = []
            for j, row in zip(jobs, ex.map(_job, range(len(jobs))), strict=True):
                say(label(j))
                rows.append(row)
    finally:
        _JOBS = []
    return rows


def feedforward_configs(out: Path, single) -> dict:
    """The ψ̇–ż design with the turn feedforward (`tools.design.feedforward`, its default
    source), built here from the single design's image."""
    # deferred: the feedforward's trim design (scipy), only when compare flies it
    from finhil.tools.design.feedforward import add_to_image

    path = out / "feedforward-psi-zdot" / "fw-image.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(add_to_image(single.image.raw, single.vehicle), indent=1)
                 + "\n")
    cfg = dataclasses.replace(single, image=load_image(path), image_path=path)
    return {f"{PSI_ZDOT}-feedforward": cfg}


def run_all(out: Path, vehicle_name: str | None, sweep=SWEEP_DEG_S,
            schedule_dirs: list[str] | None = None, speeds=SPEED_SWEEP_KN, progress=None,
            reqs: RequirementSet | None = None, workers: int = 1) -> dict:
    reqs = reqs or shipped()
    depth_limit = goal_depth_m(reqs)  # refused before any work when the set has none
    say = progress or (lambda _t: None)
    configs = {c: load_config(prepare(out / c, c, vehicle_name, None, None), vehicle_name,
                              controller=c) for c in MATCHING}
    scheduled, folders = scheduled_configs(out, vehicle_name, schedule_dirs,
                                           configs[PSI_ZDOT], say)
    everyone = {**configs, **scheduled, **feedforward_configs(out, configs[PSI_ZDOT])}
    res: dict = {"scenarios": {}, "sweep": {c: [] for c in everyone},
                 "speed_sweep": {c: [] for c in everyone}}
    for ctl, names in MATCHING.items():
        for name in names:
            say(f"{ctl} {name}")
            scen = load_scenario(name).for_controller(ctl)
            d = out / ctl / name
            d.mkdir(parents=True, exist_ok=True)
            r = run_scenario(configs[ctl], scen, d)
            s = r.summary
            s.update(judge_run(reqs, r.plant, scen, configs[ctl].vehicle))
            write_atomic(d / "summary.json", json.dumps(s, indent=1) + "\n")
            res["scenarios"].setdefault(name, {})[ctl] = {
                "depth_excursion_m": s["depth_excursion_m"],
                "requirements": compact(s["requirements"]),
                "outputs": {k: {kk: v[kk] for kk in ("integral_error", "integral_error_0_100s",
                                                     "max_abs_error_after_settling")}
                            for k, v in s["outputs"].items()},
                "max_fin_deg": {f: v["max_angle_deg"] for f, v in s["fins"].items()},
                "max_fin_rate_deg_s": {f: v["max_rate_deg_s"] for f, v in s["fins"].items()},
            }
    # the first controller's design-point bearing rate, for every controller
    start = math.degrees(configs[PSI_ZDOT].image.design_point.trim_outputs.get(
        "psidot", -0.0183))
    jobs: list[tuple] = []  # (part, controller, extra, cfg, scenario, folder, command)
    for ctl, cfg in everyone.items():
        for cmd in sweep:
            jobs.append(("sweep", ctl, {}, cfg, sweep_scenario(cmd, cfg.controller, start),
                         out / ctl / f"sweep{cmd:+.1f}", cmd))
    dp = configs[PSI_ZDOT].image.design_point

    for sp in speeds:
        for ctl, cfg in everyone.items():
            c2 = dataclasses.replace(cfg, start_speed_mps=sp * KNOT,
                                     start_rudder_rad=dp.trim_fins_rad["rudder"])
            start_sp = math.degrees(heading_rate(c2.start_trim().state))
            for cmd in sweep:
                jobs.append(("speed_sweep", ctl, {"speed_kn": sp}, c2,
                             sweep_scenario(cmd, cfg.controller, start_sp),
                             out / ctl / f"speed{sp:g}" / f"sweep{cmd:+.1f}", cmd))
    for (part, ctl, extra, *_rest), row in zip(jobs, sweep_rows(jobs, reqs, workers, say),
                                               strict=True):
        res[part][ctl].append({**extra, **row})
    res["verdict"] = verdict(res)
    img = configs[PSI_ZDOT].image
    res["goal"] = goal(res, everyone[PSI_ZDOT].vehicle,
                       math.degrees(2.0 ** -img.qout) / img.period_s * 1.0001, depth_limit)
    res["depth"] = depth_summary(res)
    res["schedules"] = folders
    res["goal_range_deg_s"] = list(GOAL_RANGE_DEG_S)
    res["requirements"] = requirement_counts(res)
    res["requirements_spec"] = {"name": reqs.name, "path": reqs.path}
    return res


def depth_summary(res: dict) -> dict:
    """Per controller, over GOAL_RANGE_DEG_S: the largest peak |Δz| and the largest |end Δz|
    of the 30 kn sweep and of the speed sweep (m), with the runs they are of."""
    lo, hi = GOAL_RANGE_DEG_S
    out = {}
    for ctl in res["sweep"]:
        per = {}
        for part in ("sweep", "speed_sweep"):
            rows = [r for r in res[part][ctl] if lo <= r["psidot_cmd_deg_s"] <= hi]
            if not rows:
                continue
            pk = max(rows, key=lambda r: r["depth_excursion_peak_m"])
            en = max(rows, key=lambda r: abs(r["depth_excursion_end_m"]))
            per[part] = {"runs": len(rows), "peak_max_m": pk["depth_excursion_peak_m"],
                         "peak_at": {k: pk.get(k) for k in ("speed_kn", "psidot_cmd_deg_s")},
                         "end_max_abs_m": abs(en["depth_excursion_end_m"]),
                         "end_at": {k: en.get(k) for k in ("speed_kn", "psidot_cmd_deg_s")}}
        out[ctl] = per
    return out


def goal_depth_m(reqs: RequirementSet) -> float:
    """The goal's depth limit: the requirement set's depth-excursion maximum (m)."""
    try:
        lim = reqs.get(DEPTH_REQUIREMENT).max
    except KeyError:
        raise UsageError(f"{reqs.path}: finhil compare's goal needs a requirement "
                         f"{DEPTH_REQUIREMENT!r} (metric depth_excursion_m, max in m)") from None
    if not isinstance(lim, float):
        raise UsageError(f"{reqs.path}: requirement {DEPTH_REQUIREMENT!r} needs a max in m")
    return lim


def requirement_counts(res: dict) -> dict:
    """Per controller and requirement id: runs judged and passed, over the scenarios, the
    sweep and the speed sweep."""
    out: dict = {}
    for ctl in res["sweep"]:
        runs = [per[ctl]["requirements"] for per in res["scenarios"].values() if ctl in per]
        runs += [r["requirements"] for r in res["sweep"][ctl] + res["speed_sweep"][ctl]]
        counts: dict = {}
        for rows in runs:
            for r in rows:
                c = counts.setdefault(r["id"], {"runs": 0, "passed": 0, "unit": r["unit"]})
                c["runs"] += 1
                c["passed"] += bool(r["passed"])
        out[ctl] = counts
    return out


def goal(res: dict, vehicle, cmd_tolerance_deg_s: float = 0.01,
         depth_m: float = 1.5) -> dict:
    """Issue 20's goal per controller: peak |depth excursion| ≤ `depth_m` (the requirement
    set's depth-excursion limit) at every commanded rate of GOAL_RANGE_DEG_S at 30 kn and across
    the speed sweep, fin rates within the servo limits;
    the misses listed with where they are and what the fins did there. A commanded rate may
    exceed the limit by `cmd_tolerance_deg_s`: one FIN_CMD count per period (the slew limit
    holds on the integrators; rounding them to FIN_CMD's resolution adds up to one count)."""
    lim = {f: math.degrees(vehicle.fins[f].rate_limit_rad_s) for f in ("stern", "rudder")}
    rud = math.degrees(vehicle.fins["rudder"].max_deflection_rad)
    out = {}
    for ctl in res["sweep"]:
        rows = [{"speed_kn": None, **r} for r in res["sweep"][ctl]] + res["speed_sweep"][ctl]
        misses = []
        for r in rows:
            if not GOAL_RANGE_DEG_S[0] <= r["psidot_cmd_deg_s"] <= GOAL_RANGE_DEG_S[1]:
                continue
            why = []
            if r["depth_excursion_peak_m"] > depth_m:
                why.append(f"depth peak {r['depth_excursion_peak_m']:.2f} m (end "
                           f"{r['depth_excursion_end_m']:+.2f} m)")
            for f in ("stern", "rudder"):
                if r["max_fin_rate_deg_s"][f] > lim[f] + 1e-6:
                    why.append(f"{f} rate {r['max_fin_rate_deg_s'][f]:.2f} deg/s")
                if r["max_commanded_rate_deg_s"][f] > lim[f] + cmd_tolerance_deg_s:
                    why.append(f"{f} commanded at {r['max_commanded_rate_deg_s'][f]:.2f} deg/s")
            if why:
                if r["max_rudder_deg"] >= rud - 0.05:
                    why.append("rudder at its limit: the rate is beyond this speed's reach")
                if "final_set" in r:
                    why.append(f"last set {r['final_set']}")
                misses.append({"speed_kn": r["speed_kn"] or 30.0,
                               "psidot_cmd_deg_s": r["psidot_cmd_deg_s"], "why": why})
        out[ctl] = {"met": not misses, "runs": len(rows), "misses": misses,
                    "depth_limit_m": depth_m}
    return out


def verdict(res: dict) -> dict:
    """Which controller holds depth better in a turn (the peak |depth excursion| over the 100
    s), by how much, and where each degrades."""
    pz = {r["psidot_cmd_deg_s"]: r["depth_excursion_peak_m"] for r in res["sweep"][PSI_ZDOT]}
    rt = {r["psidot_cmd_deg_s"]: r["depth_excursion_peak_m"] for r in res["sweep"][R_THETA]}
    common = sorted(set(pz) & set(rt))
    better = [c for c in common if pz[c] < rt[c]]
    ratio = {c: (rt[c] / pz[c] if pz[c] > 0 else math.inf) for c in common}

    def degrades(d: dict) -> list[float]:
        return [c for c in common if d[c] > DEGRADED_M]

    turn = -2.0 if -2.0 in common else common[0]
    return {
        "depth_better_by_psi_zdot_at_deg_s": better,
        "depth_excursion_ratio_r_theta_over_psi_zdot": ratio,
        "at_2_deg_s_turn": {"psi-zdot_m": pz.get(turn), "r-theta_m": rt.get(turn)},
        "degrades_psi_zdot_deg_s": degrades(pz),
        "degrades_r_theta_deg_s": degrades(rt),
        "mean_peak_depth_excursion_m": {PSI_ZDOT: float(np.mean([pz[c] for c in common])),
                                       R_THETA: float(np.mean([rt[c] for c in common]))},
    }


def regions_picture(res: dict, out: Path) -> list[str]:
    """DIR/regions.png: every scheduled controller's envelope with the sweeps' misses marked
    (`tools.design.regions_plot`), from the schedule folders compare flew."""
    # deferred: matplotlib, only when the picture is drawn
    from finhil.tools.design.regions_plot import plot_envelopes

    regions = [json.loads((out / folder / "regions.json").read_text(encoding="utf-8"))
               for folder in res.get("schedules", {}).values()]
    if not regions:
        return []
    plot_envelopes(regions, out / "regions.png", res)
    return ["regions.png"]


def plot(res: dict, out: Path) -> list[str]:
    # deferred: matplotlib, only when a figure is drawn (the Agg backend chosen before pyplot)
    import matplotlib

    matplotlib.use("Agg")
    # deferred: pyplot after the backend is chosen (matplotlib deferred above)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    styles = itertools.cycle(("o-", "s--", "^-", "v-.", "D-", "P--", "X-."))
    for ctl, style in zip(res["sweep"], styles, strict=False):
        rows = res["sweep"][ctl]
        x = [r["psidot_cmd_deg_s"] for r in rows]
        ax[0].plot(x, [r["integral_yaw_error_deg"] for r in rows], style, label=ctl)
        line, = ax[1].plot(x, [r["depth_excursion_end_m"] for r in rows], style,
                           label=f"{ctl}: end")
        ax[1].plot(x, [r["depth_excursion_peak_m"] for r in rows], style[0] + ":",
                   color=line.get_color(), alpha=0.6, label=f"{ctl}: peak |Δz|")
    ax[0].set_title("Integral yaw-rate error after 100 s (Fig 5-6)", fontsize=9)
    ax[0].set_ylabel("∫(ψ̇c − ψ̇) dt (deg)")
    ax[1].set_title("Depth excursion over 100 s: end (Fig 5-7) and peak", fontsize=9)
    ax[1].set_ylabel("z − z(0) (m, + down); peak |Δz| (m)")
    for a in ax:
        a.set_xlabel("commanded bearing rate ψ̇c (deg/s)")
        a.grid(True, lw=0.3)
        a.legend(fontsize=8)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.13, top=0.9, wspace=0.3)
    fig.savefig(out / "compare_sweep.png", dpi=80)
    plt.close(fig)
    return ["compare_sweep.png"]


def _depth(r: dict) -> str:
    """A sweep row's depth excursion: peak |Δz| / end Δz (m)."""
    return f"{r['depth_excursion_peak_m']:.2f} / {r['depth_excursion_end_m']:+.2f}"


def markdown(res: dict, images: list[str]) -> str:
    v = res["verdict"]
    lines = ["# ψ̇–ż against r–θ (thesis Chapter 5)", "",
             "## Sweep of commanded bearing rate (100 s, zero depth rate / zero pitch)", "",
             "Depth: the peak |z − z0| over the 100 s / the end value z(100 s) − z0 (m, + down).",
             "", "| ψ̇c (°/s) | ψ̇–ż ∫yaw err (°) | r–θ ∫yaw err (°) | ψ̇–ż depth peak / end (m)"
             " | r–θ depth peak / end (m) |", "|---|---|---|---|---|"]
    for a, b in zip(res["sweep"][PSI_ZDOT], res["sweep"][R_THETA], strict=True):
        lines.append(f"| {a['psidot_cmd_deg_s']:+.1f} | {a['integral_yaw_error_deg']:+.2f} | "
                     f"{b['integral_yaw_error_deg']:+.2f} | {_depth(a)} | {_depth(b)} |")
    t = v["at_2_deg_s_turn"]
    lines += ["", "## Answer", "",
              f"- Depth in a turn: ψ̇–ż holds depth better (peak |Δz|) at "
              f"{len(v['depth_better_by_psi_zdot_at_deg_s'])} of {len(res['sweep'][PSI_ZDOT])}"
              f" commanded rates; mean peak |depth excursion| over 100 s "
              f"{v['mean_peak_depth_excursion_m'][PSI_ZDOT]:.2f} m (ψ̇–ż) against "
              f"{v['mean_peak_depth_excursion_m'][R_THETA]:.2f} m (r–θ).",
              f"- In the 2 °/s turn: peak {t['psi-zdot_m']:.2f} m (ψ̇–ż) against "
              f"{t['r-theta_m']:.2f} m (r–θ).",
              f"- Degradation (peak |depth excursion| over 100 s above {DEGRADED_M:g} m): ψ̇–ż "
              f"at {v['degrades_psi_zdot_deg_s'] or 'none'} °/s, r–θ at "
              f"{v['degrades_r_theta_deg_s'] or 'none'} °/s.", "",
              "## Scenarios", "", "| scenario | controller | depth peak / end (m) | "
              "integral errors (SI) | max stern / rudder (°) | requirements failed |",
              "|---|---|---|---|---|---|"]
    for name, per in res["scenarios"].items():
        for ctl, s in per.items():
            ie = ", ".join(f"{k} {o['integral_error']:+.4g}" for k, o in s["outputs"].items())
            dep = s["depth_excursion_m"]
            bad = ", ".join(r["id"] for r in s["requirements"] if not r["passed"]) or "none"
            lines.append(f"| {name} | {ctl} | {dep['peak_abs']:.2f} / {dep['end']:+.2f} | {ie} |"
                         f" {s['max_fin_deg']['stern']:.2f} / {s['max_fin_deg']['rudder']:.2f} |"
                         f" {bad} |")
    lines += sweep_tables(res)
    lines += requirement_table(res)
    lines += ["", *[f"![{i}]({i})" for i in images]]
    return "\n".join(lines) + "\n"


def requirement_table(res: dict) -> list[str]:
    """Runs that pass each requirement, per controller (scenarios, sweep and speed sweep)."""
    counts = res.get("requirements")
    if not counts:
        return []
    ctls = list(counts)
    ids = list(dict.fromkeys(i for c in ctls for i in counts[c]))
    spec = res.get("requirements_spec", {}).get("name", "?")
    lines = ["", f"## Requirements (`{spec}`): runs passed of runs judged", "",
             "| requirement | " + " | ".join(ctls) + " |", "|---|" + "---|" * len(ctls)]
    for i in ids:
        lines.append(f"| {i} | " + " | ".join(
            f"{counts[c][i]['passed']} / {counts[c][i]['runs']}" if i in counts[c] else "–"
            for c in ctls) + " |")
    return lines


def depth_tables(res: dict) -> list[str]:
    """The depth excursion (peak / end) of every controller per commanded rate at 30 kn, and
    per controller its worst peak and end over the goal's range, at 30 kn and over the speed
    sweep, with the goal's misses (the README's table is this one)."""
    ctls = list(res["sweep"])
    lines = ["| ψ̇c (°/s) | " + " | ".join(ctls) + " |", "|---|" + "---|" * len(ctls)]
    for k, r in enumerate(res["sweep"][ctls[0]]):
        lines.append(f"| {r['psidot_cmd_deg_s']:+.1f} | " + " | ".join(
            _depth(res["sweep"][c][k]) for c in ctls) + " |")
    if "depth" not in res:
        return lines
    lo, hi = GOAL_RANGE_DEG_S
    lines += ["", f"| controller | 30 kn, {lo:+g}…{hi:+g} °/s: worst peak \\|Δz\\| / worst "
              "\\|end Δz\\| (m) | speed sweep: worst peak / worst \\|end\\| (m) | goal: runs "
              "missed |", "|---|---|---|---|"]
    for c in ctls:
        d = res["depth"][c]
        cells = [f"{d[p]['peak_max_m']:.2f} / {d[p]['end_max_abs_m']:.2f}" if p in d else "–"
                 for p in ("sweep", "speed_sweep")]
        g = res.get("goal", {}).get(c)
        miss = f"{len(g['misses'])} of {g['runs']}" if g else "–"
        lines.append(f"| {c} | {cells[0]} | {cells[1]} | {miss} |")
    return lines


def sweep_tables(res: dict) -> list[str]:
    """The depth excursion (peak / end) of every controller per commanded rate, at 30 kn and
    per speed of the speed sweep, and issue 20's goal per controller."""
    ctls = list(res["sweep"])
    head = "| ψ̇c (°/s) | " + " | ".join(ctls) + " |"
    sep = "|---|" + "---|" * len(ctls)
    lines = ["", "## Depth excursion over 100 s, peak |Δz| / end Δz (m), every controller, "
             "30 kn", "", *depth_tables(res)]
    speeds = sorted({r["speed_kn"] for r in res.get("speed_sweep", {}).get(ctls[0], [])})
    for sp in speeds:
        lines += ["", f"### {sp:g} kn (propeller; start at the design rudder)", "", head, sep]
        per = {c: [r for r in res["speed_sweep"][c] if r["speed_kn"] == sp] for c in ctls}
        for k, r in enumerate(per[ctls[0]]):
            lines.append(f"| {r['psidot_cmd_deg_s']:+.1f} | " + " | ".join(
                _depth(per[c][k]) for c in ctls) + " |")
    if "goal" in res:
        lim = next(iter(res["goal"].values()))["depth_limit_m"] if res["goal"] else math.nan
        lines += ["", f"## Goal: peak |depth| ≤ {lim:g} m (requirement {DEPTH_REQUIREMENT}) for "
                  f"{GOAL_RANGE_DEG_S[0]:+g}…{GOAL_RANGE_DEG_S[1]:+g} °/s at 30 kn and over the "
                  "speed sweep, fin rates within limits", ""]
        for c, g in res["goal"].items():
            lines.append(f"- {c}: {'met' if g['met'] else 'not met'} ({len(g['misses'])} of "
                         f"{g['runs']} runs miss)")
    return lines
