"""Regenerate the figures of README.md and docs/ that the design bench produces, between marker
comments (`<!-- figures:NAME -->` … `<!-- /figures:NAME -->`), so they cannot go stale.

    python scripts/figures.py                 # rewrite every block
    python scripts/figures.py --check         # exit 1 naming each stale block, write nothing
    python scripts/figures.py --only calibration reference-linear   # some blocks only

The nonlinear blocks run the bench: `reference-nonlinear` eight scenarios,
`reference-departures-nonlinear` two; `vertical-limit` closes 2184 loops per controller and
crossover (about a minute in all). `sweep` formats `finhil compare`'s sweeps from
docs/compare-sweep.json and draws docs/schedule-regions.png; `--compare DIR` refreshes that file
from a compare folder first (the compare itself, 324 sweep runs and six scenarios, took 16 min
with --workers 3 on the shared two-core machine, load 10–24).

Measured blocks (slow; the timing ones state the machine's CPU count and its 1-min load average
at the start and the end of their run): `sea-table` (scripts/sea_table.py, 30 runs of 600 s in
a sea over 2 workers: 4 min 17 s on the shared two-core machine, load 4–7), `sea-cost`
(bench/bench_sea.py), `m4-single` (bench/bench_cfirmware.py on appendix-c), `m4-schedule`
(bench/bench_cfirmware.py on both scheduled images through a turn reversal, from a `finhil
schedule --controller psi-zdot` made in a temporary folder) and `schedule-cost`
(bench/bench_schedule.py on that schedule); these four took 7–9 min together. The firmware
blocks need gcc, arm-none-eabi-gcc and qemu-system-arm: without one the script exits 2 naming
it and writes nothing of that block. A re-measurement changes their numbers, so `--check`
calls them stale: it is meant for the other blocks.
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import json
import math
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import tomllib
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

from finhil.defaults import PSI_ZDOT

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
CALIBRATION_DOC = ROOT / "docs" / "calibration.md"
REFERENCE_DOC = ROOT / "docs" / "reference-designs.md"


def _calibration_rows() -> list[dict]:
    from finhil.tools.design.calibrate import Calibration, comparison_rows, load_spec

    cal = Calibration(load_spec(None))
    values = cal.current()
    cal._guess = None
    return comparison_rows(cal, cal.outputs(values))


def _pct(text: str) -> float:
    return abs(float(text.split()[0].rstrip("%")))


def calibration_table() -> str:
    """docs/calibration.md: `finhil calibrate --check`'s table for the shipped vehicle."""
    from finhil.tools.design.calibrate import format_table

    return format_table(_calibration_rows(), markdown=True) + "\n"


def calibration_summary() -> str:
    """README: the calibration's largest errors, per kind of target, as measured."""
    rows = [r for r in _calibration_rows() if r["error"].endswith("%")]

    def worst(prefix: str, accepted_only: bool = True) -> dict:
        pick = [r for r in rows if r["name"].startswith(prefix) and (r["accepted"] or
                                                                     not accepted_only)]
        return max(pick, key=lambda r: _pct(r["error"]))

    e, z, b = worst("eigenvalue"), worst("zero"), worst("B[")
    trim = worst("trim", accepted_only=True)
    u = next(r for r in rows if r["name"] == "trim u")
    return (f"the transmission zeros of Table 4-1 within {_pct(z['error']):.2f} % (worst: "
            f"{z['name']}), the B entries of Table 2-2 within {_pct(b['error']):.2f} % "
            f"({b['name']}), the trim targets within {_pct(trim['error']):.2f} % "
            f"({trim['name']}) and the eigenvalues of Table 2-4 within "
            f"{_pct(e['error']):.2f} % ({e['name']}: {e['ours']} for {e['published']}); the "
            f"trim's u, reported but not fitted, is {u['error']} off "
            f"({u['ours']} for {u['published']} ft/s)\n")


def _linear() -> dict[str, dict[str, dict]]:
    from finhil.tools.design import references as refs

    return {which: {c: refs.linear_row(d) for c, d in refs.designs(which).items()}
            for which in refs.WHICH}


def _s(v: float) -> str:
    return "never" if math.isinf(v) else f"{v:.1f}"


def _step_cells(r: dict) -> list[str]:
    """A linear row's 3-2 verdict, step settling (alone, both) and peak fin rates, as cells."""
    return ["yes" if r["robust_3_2_everywhere"] else "no",
            ", ".join(f"{o} {_s(v)}" for o, v in r["linear_settling_s"].items()),
            ", ".join(f"{o} {_s(v)}" for o, v in r["linear_settling_both_s"].items()),
            " / ".join(f"{r['linear_peak_fin_rate_deg_s'][f]:.2f}" for f in ("stern", "rudder"))]


def reference_linear() -> str:
    """docs/reference-designs.md: before (thesis's choices) and after (the defaults), linear."""
    rows = _linear()
    head = ["design", "controller", "μ", "S_y (SI)", "T crossover σmax / σmin (rad/s)",
            "slowest pole (rad/s), τ", "nearest zero of G_FOL", "3-2 everywhere",
            "linear step settling (s)", "both at once (s)", "peak fin rate (°/s) stern / rudder",
            "after a 0.5° stern offset (s)"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for which, per in rows.items():
        for c, r in per.items():
            cells = [which, c, f"{r['mu']:.1f}", ", ".join(f"{x:.4g}" for x in r["Sy"]),
                     f"{r['T_crossover_max_rad_s']:.3f} / {r['T_crossover_min_rad_s']:.3f}",
                     f"{r['slowest_pole_rad_s']:.4f}, {r['slowest_time_constant_s']:.0f} s"
                     + (" (filter)" if r["slowest_is_filter_pole"] else ""),
                     f"{r['nearest_fol_zero_rad_s']:.4f}",
                     *_step_cells(r),
                     ", ".join(f"{o} {_s(v)}" for o, v in r["fin_offset_settling_s"].items())]
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def _departure(kind: tuple | None) -> str:
    if kind is None:
        return "none (L of 4-7/4-8)"
    if kind[0] == "noise":
        return f"noise on v, ε = {kind[1]:g}"
    if kind[0] == "stability":
        return f"FARE of A + {kind[1]:g}I, μ × {kind[2]:g}"
    if isinstance(kind[1], tuple):
        pairs = ", ".join(f"({a:g}, {b:g})" for a, b in zip(kind[1], kind[2], strict=True))
        return f"L shifted along the three slow modes, {pairs}"
    return f"L shifted along v, ({kind[1]:g}, {kind[2]:g})"


def reference_departures() -> str:
    """docs/reference-designs.md: the reference designs with their filter's L departed along the
    slow heave–pitch mode (`references.DEPARTURES`) or its FARE given a prescribed degree of
    stability (`references.STABILITY_DEPARTURES`), linear."""
    from finhil.tools.design import references as refs

    head = ["controller", "departure", "slowest filter pole (rad/s)",
            "slowest closed-loop pole (rad/s)", "μ",
            "σmax/σmin of G_FOL (0.005–0.3 rad/s)", "T crossover σmax / σmin (rad/s)",
            "3-2 everywhere", "linear step settling (s)", "both at once (s)",
            "peak fin rate (°/s) stern / rudder"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c, d in refs.designs(refs.STRUCTURE).items():
        for kind in (None, *refs.DEPARTURES[c], refs.ALL_SLOW_MODES[c],
                     *refs.STABILITY_DEPARTURES):
            r = refs.departure_row(d, kind)
            f = r["slowest_filter_pole"]
            cells = [c, _departure(kind),
                     f"{f.real:.4f}" + (f" ± {abs(f.imag):.4f}j" if abs(f.imag) > 1e-9 else ""),
                     f"{r['slowest_pole_rad_s']:.4f}"
                     + (" (filter)" if r["slowest_is_filter_pole"] else " (regulator)"),
                     f"{r['mu']:.1f}", f"{r['fol_separation']:.2f}",
                     f"{r['T_crossover_max_rad_s']:.3f} / {r['T_crossover_min_rad_s']:.3f}",
                     *_step_cells(r)]
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def pitch_loop() -> str:
    """docs/reference-designs.md: the reference procedure at each pitch-loop gain
    (`references.PITCH_GAINS`), linear."""
    from finhil.tools.design import references as refs

    head = ["controller", "pitch gain k (rad/rad)", "μ", "plant's slowest mode (rad/s)",
            "slowest closed-loop pole (rad/s)", "T crossover σmax / σmin (rad/s)",
            "3-2 everywhere", "linear step settling (s)", "both at once (s)",
            "peak fin rate (°/s) stern / rudder", "after a 0.5° stern offset (s)"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    from finhil.tools.design.lqg_ltr import CONTROLLERS

    for c in CONTROLLERS:
        for k, d in refs.pitch_loop_designs(c).items():
            r = refs.linear_row(d)
            cells = [c, f"{k:g}", f"{r['mu']:.1f}", f"{refs.plant_slowest_mode(d):.4f}",
                     f"{r['slowest_pole_rad_s']:.4f}",
                     f"{r['T_crossover_max_rad_s']:.3f} / {r['T_crossover_min_rad_s']:.3f}",
                     *_step_cells(r),
                     ", ".join(f"{o} {_s(v)}" for o, v in r["fin_offset_settling_s"].items())]
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def pitch_loop_nonlinear() -> str:
    """docs/reference-designs.md: each pitch-loop gain's step scenario on the nonlinear bench,
    in the tables of `reference_nonlinear` (the design column: the gain)."""
    from finhil.tools.design import references as refs

    out, fins = (list(h) for h in _NONLINEAR_HEAD)
    _say("pitch-loop-nonlinear: every gain's step scenario, both controllers")
    with tempfile.TemporaryDirectory() as tmp:
        for (c, k), run in refs.pitch_loop_nonlinear_rows(Path(tmp)).items():
            _run_rows(f"k = {k:g}", c, run, out, fins)
    return "\n".join(out) + "\n\n" + "\n".join(fins) + "\n"


def vertical_limit() -> str:
    """docs/reference-designs.md: the vertical channel alone, closed by the best of a grid of
    two-zero, two-pole compensators at each crossover (`tools/design/vertical_limit.py`)."""
    from finhil.tools.design import references as refs
    from finhil.tools.design import vertical_limit as vl

    head = ["controller", "loop crossover (rad/s)", "stable loops of the grid",
            "least worst of both: step / offset settling (s)", "its zeros / poles (rad/s)",
            "its slowest pole (rad/s)", "fastest offset settling (s), its step (s)"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c, d in refs.designs(refs.STRUCTURE).items():
        for wc in vl.CROSSOVERS_RAD_S:
            _say(f"vertical-limit: {c} at {wc:g} rad/s")
            b = vl.best(d, wc)
            both, off = b["both"], b["offset"]
            cells = [c, f"{wc:g}", str(b["stable"]),
                     f"{_s(both['step_s'])} / {_s(both['offset_s'])}",
                     ", ".join(f"{z:.3g}" for z in both["zeros"]) + " / "
                     + ", ".join(f"{q:.3g}" for q in both["poles"]),
                     f"{both['slowest_pole_rad_s']:.4f}",
                     f"{_s(off['offset_s'])}, {_s(off['step_s'])}"]
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def design_defaults() -> str:
    """README: the default (reference) designs' section-2.5 numbers in one table."""
    rows = _linear()["reference"]
    out = ["| controller | μ | S_y (SI) | T crossover σmax / σmin (rad/s) | slowest pole (rad/s) |",
           "|---|---|---|---|---|"]
    for c, r in rows.items():
        out.append(f"| {c} | {r['mu']:.1f} | {', '.join(f'{x:.4g}' for x in r['Sy'])} | "
                   f"{r['T_crossover_max_rad_s']:.3f} / {r['T_crossover_min_rad_s']:.3f} | "
                   f"{r['slowest_pole_rad_s']:.4f} |")
    return "\n".join(out) + "\n"


def reference_nonlinear() -> str:
    """docs/reference-designs.md: settling per commanded step and output on the nonlinear bench,
    and the fins' peak rates, before and after."""
    from finhil.tools.design import references as refs

    out, fins = (list(h) for h in _NONLINEAR_HEAD)
    with tempfile.TemporaryDirectory() as tmp:
        for which in refs.WHICH:
            for c, runs in refs.nonlinear_rows(which, Path(tmp)).items():
                for run in runs:
                    _run_rows(which, c, run, out, fins)
    return "\n".join(out) + "\n\n" + "\n".join(fins) + "\n"


def _run_rows(which: str, c: str, run: dict, out: list[str], fins: list[str]) -> None:
    """One `verify.run_check` result as rows of the settling table and of the fins' table."""
    for s in run["settling"]:
        out.append(f"| {which} | {c} | {run['scenario']} | {s['t_s']:g} | {s['output']} | "
                   f"{s['band']:.2g} | {_s(s['settling_time_s'])} |")
    pk, lim = run["peak_fin_rate_deg_s"], run["fin_rate_limit_deg_s"]
    fins.append(f"| {which} | {c} | {run['scenario']} | {pk['stern']:.2f} / {pk['rudder']:.2f} "
                f"| {lim['stern']:.0f} / {lim['rudder']:.0f} | {run['depth_peak_m']:.2f} |")


_NONLINEAR_HEAD = (
    ["| design | controller | scenario | step at (s) | output | band (SI) | settling (s) |",
     "|---|---|---|---|---|---|---|"],
    ["| design | controller | scenario | peak rate stern / rudder (°/s) | limits (°/s) "
     "| peak \\|Δz\\| (m) |", "|---|---|---|---|---|---|"])


def reference_departures_nonlinear() -> str:
    """docs/reference-designs.md: the farthest-reaching departure of each controller on the
    nonlinear bench (its step scenario), in the tables of `reference_nonlinear`."""
    from finhil.tools.design import references as refs

    out, fins = (list(h) for h in _NONLINEAR_HEAD)
    with tempfile.TemporaryDirectory() as tmp:
        for (c, kind), run in refs.departure_nonlinear_rows(Path(tmp)).items():
            _run_rows(_departure(kind), c, run, out, fins)
    return "\n".join(out) + "\n\n" + "\n".join(fins) + "\n"


#: `finhil compare`'s sweeps as the README's table and the regions picture read them: the rows
#: (peak, end, the speed at the end), the goal's misses, the per-controller worst figures and the
#: schedules' regions, taken from a compare folder by `--compare DIR` (with the command that
#: made it) so that the check needs no hour of runs
SWEEP_DATA = ROOT / "docs" / "compare-sweep.json"
REGIONS_PNG = ROOT / "docs" / "schedule-regions.png"
ROW_KEYS = ("speed_kn", "psidot_cmd_deg_s", "depth_excursion_peak_m", "depth_excursion_end_m",
            "end_speed_kn")
NODE_KEYS = ("index", "speed_kn", "rate_deg_s", "reachable", "robust", "performs", "region")
COMPARE_DIR: Path | None = None  # set by --compare
WRITE_FILES = True  # False under --check: nothing written, the picture included


def sweep_data(folder: Path) -> dict:
    """The part of a `finhil compare` folder (its compare.json and the regions.json of the
    schedules it flew) that the sweep block and the regions picture show."""
    res = json.loads((folder / "compare.json").read_text(encoding="utf-8"))
    rows = lambda part: {c: [{k: r[k] for k in ROW_KEYS if k in r} for r in v]  # noqa: E731
                         for c, v in res[part].items()}
    regions = []
    for where in res["schedules"].values():
        reg = json.loads((folder / where / "regions.json").read_text(encoding="utf-8"))
        regions.append({"controller": reg["controller"], "grid": reg["grid"],
                        "chosen": reg["chosen"],
                        "nodes": [{k: n[k] for k in NODE_KEYS} for n in reg["nodes"]]})
    return {"command": res.get("command", "finhil compare"), "sweep": rows("sweep"),
            "speed_sweep": rows("speed_sweep"),
            "depth": res["depth"], "goal_range_deg_s": res["goal_range_deg_s"],
            "goal": {c: {"runs": g["runs"], "depth_limit_m": g["depth_limit_m"],
                         "misses": [{k: m[k] for k in ("speed_kn", "psidot_cmd_deg_s")}
                                    for m in g["misses"]]} for c, g in res["goal"].items()},
            "regions": regions}


def regions_picture(data: dict, path: Path) -> None:
    """docs/schedule-regions.png: both controllers' envelopes, the sweeps' misses marked."""
    from finhil.tools.design.regions_plot import plot_envelopes

    plot_envelopes(data["regions"], path, data)


def _portable(command: str) -> str:
    """A recorded command line with each absolute path cut to its last name (the README names
    no folder of the machine that made the figures)."""
    return re.sub(r"(?<![\w.])/(?:[^\s/]+/)*([^\s/]+)", r"\1", command)


def sweep() -> str:
    """README: `finhil compare`'s depth excursion, peak / end, for every controller over the
    30 kn sweep, and each controller's worst peak and end at 30 kn and over 10–30 kn with the
    goal's misses; docs/schedule-regions.png beside it (not under --check)."""
    from finhil.tools.session.compare import depth_tables

    if COMPARE_DIR is not None:
        data = sweep_data(COMPARE_DIR)
        if WRITE_FILES:
            SWEEP_DATA.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    else:
        data = json.loads(SWEEP_DATA.read_text(encoding="utf-8"))
    if WRITE_FILES:
        regions_picture(data, REGIONS_PNG)
    return (f"(`{_portable(data['command'])}`, its compare.json in `docs/compare-sweep.json`; "
            "peak |Δz| / end Δz in m)\n\n" + "\n".join(depth_tables(data)) + "\n")


#: the wall-clock figures of `finhil run`'s first line ("in 1.14 s (525x real time)"): what a
#: run measures of the machine, not of the bench, so the check leaves them aside
_TIMING = re.compile(r"simulated in [0-9.]+ s \([0-9]+x real time\)")


def run_sample() -> str:
    """README: what the README's first command prints, `finhil run --out run`, run from an
    empty folder (its stdout exactly; progress goes to stderr on a terminal only)."""
    with tempfile.TemporaryDirectory() as tmp:
        r = subprocess.run([sys.executable, "-m", "finhil.tools.cli", "run", "--out", "run"],
                           cwd=tmp, capture_output=True, text=True, check=False)
        if r.returncode != 0:
            raise SystemExit(f"figures: finhil run --out run failed: {r.stderr.strip()}")
        end = json.loads((Path(tmp) / "run" / "summary.json").read_text())[
            "depth_excursion_m"]["end"]
    way = "shallower" if end < 0 else "deeper"
    return (f"```\n{r.stdout}```\n\n(Appendix C's schedule turns to port at 0.5–1.5 °/s, dives "
            "at 5 ft/s for a minute and climbs\nat 10 ft/s for three and a half: the boat ends "
            f"{abs(end):.0f} m {way}.)\n")


def timing_aside(text: str) -> str:
    """`text` with `finhil run`'s wall-clock figures masked (the check compares the rest)."""
    return _TIMING.sub("simulated in T s (Nx real time)", text)


# ------------------------------------------------------------------ measured (slow) blocks
def script(rel: str) -> ModuleType:
    """A bench or table script of the repository (bench/…, scripts/…) as a module, known to
    sys.modules by its name (so that its worker processes can find its functions)."""
    path = ROOT / rel
    if path.stem in sys.modules:
        return sys.modules[path.stem]
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = mod
    spec.loader.exec_module(mod)
    return mod


def require(*tools: str) -> None:
    """Exit 2 with one line naming the tools a measured block needs and this machine lacks."""
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        sys.stderr.write(f"figures: cannot measure here, not installed: {', '.join(missing)}\n")
        raise SystemExit(2)


def _say(text: str) -> None:
    """A measured block's progress, on stderr (stdout is the script's answer)."""
    sys.stderr.write(text + "\n")


def machine(data: dict) -> str:
    """The machine a timing figure came from: CPUs and the 1-min load average at the start
    and the end of the run (`data["cpus"]`, `data["load"]`)."""
    start, end = data["load"]
    return (f"{data['cpus']} CPUs at a load average of {start:.1f}→{end:.1f} (1 min, start→end "
            "of the run)")


def para(text: str) -> str:
    """A generated paragraph as the README writes them: lines of at most 100 characters, none
    broken after a number (a figure stays with its unit)."""
    glued = re.sub(r"(?<=\d) ", "\0", text)
    return textwrap.fill(glued, 100, break_long_words=False,
                         break_on_hyphens=False).replace("\0", " ") + "\n"


def _x(ratio: float) -> str:
    return f"{ratio:.1f}×" if ratio < 10 else f"{ratio:.0f}×"


SEA_STATES, SEA_HEADINGS, SEA_WORKERS = [3, 4, 5], [0, 45, 90, 135, 180], 2


def sea_table() -> str:
    """README: `scripts/sea_table.py --sea-states 3,4,5 --headings 0,45,90,135,180`'s table."""
    st = script("scripts/sea_table.py")
    with tempfile.TemporaryDirectory() as tmp:
        rows = st.rows(Path(tmp), SEA_STATES, SEA_HEADINGS, workers=SEA_WORKERS,
                       quiet=not sys.stderr.isatty())
    return st.table(rows) + "\n"


def sea_cost_text(data: dict, n: int = 30) -> str:
    """bench_sea's measurement (`measure`) as the README's sentence for `n` components."""
    steps = data["steps"]
    med, calm = statistics.median(data["sea_s"][n]), statistics.median(data["calm_s"])
    per_term = script("bench/bench_sea.py").per_term_ns(data, n)
    text = (f"an RK4 step with {n} components took {med / steps * 1e3:.2f} ms ({med:.2f} s per "
            f"{steps * data['dt_s']:g} s simulated; {per_term:.0f} ns per RK4 stage, station and "
            f"component) against {calm / steps * 1e6:.1f} µs in calm water (medians of "
            f"{data['repeat']}; {machine(data)}).")
    return para(text)


def sea_cost() -> str:
    """README: bench/bench_sea.py's cost of a step in a 30-component sea against calm water."""
    return sea_cost_text(script("bench/bench_sea.py").measure(components=(30,)), 30)


#: the scenario of the scheduled firmware's figures: test_cfirmware_schedule's turn reversal
#: (−1.05 → −3 → +1 °/s at 30 kn: both rate edges both ways, a speed edge as the boat slows)
REVERSAL = """name = "sched-reversal"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0, -1.05, 0.0], [3, -3.0, 0.0], [21, -3.0, 0.0], [25, 1.0, 0.0], [45, 1.0, 0.0]]
"""
FIRMWARE_TOOLS = ("gcc", "size", "arm-none-eabi-gcc", "arm-none-eabi-size", "qemu-system-arm")


def m4_single_text(d: dict) -> str:
    """bench_cfirmware's measurement of the single design (`measure`) as the README's
    paragraph."""
    ipc, size, cyc = d["ipc"], d["size"], d["cycles"]
    data_note = "no initialized data" if size["data"] == 0 else f"{size['data']:,} B data"
    rtf = {fw: f for fw, (_sim, _wall, f) in d["rtf"].items()}
    pct = 100 * d["worst_us"] / d["budget_us"]
    text = (f"Measured on this machine (`python bench/bench_cfirmware.py`, {d['scenario']}, "
            f"{machine(d)}): the M4 image is {size['flash']:,} B of flash (text; {data_note}) "
            f"and {size['ram']:,} B of static RAM (`arm-none-eabi-size`; the stack is the rest "
            f"of the 1 MiB RAM region); a step costs {min(cyc)}–{max(cyc)} SysTick cycles of "
            f"the 25 MHz clock, {min(cyc) * ipc:,.0f}–{max(cyc) * ipc:,.0f} instructions (QEMU "
            "counts instructions, not pipeline cycles: at `-icount shift=0` one instruction is "
            f"1 ns, {ipc:g} per SysTick cycle, verified by the count doubling at shift=1), "
            f"{d['worst_us']:.0f} µs on a real 25 MHz M4 at one cycle per instruction, "
            f"{pct:.1f} % of the image's {d['budget_us']:,} µs step budget; the native step "
            f"takes {statistics.mean(d['step_us']):.1f} µs on average (real-time run, "
            f"StepTimeUs). Lockstep real-time factor of the {d['rtf']['python'][0]:g} s run: "
            f"Python firmware inline {rtf['python']:.0f}×, native C {rtf['native']:.0f}×, M4 in "
            f"qemu {rtf['m4']:.0f}×.")
    return para(text)


def _firmware_measure(scenario: str, image: Path | None) -> dict:
    """bench_cfirmware.measure with the figures the paragraphs derive (instructions per
    SysTick cycle, the worst step's µs)."""
    cf = script("bench/bench_cfirmware.py")
    d = cf.measure(scenario, image, _say)
    d["ipc"] = cf.INSTRUCTIONS_PER_SYSTICK
    d["worst_instructions"], d["worst_us"] = cf.worst_step(d)
    return d


def m4_single() -> str:
    """README: the single design's C firmware on the M4 (size, step cost) and each firmware's
    lockstep real-time factor, appendix-c."""
    require(*FIRMWARE_TOOLS)
    return m4_single_text(_firmware_measure("appendix-c", None))


_WORK: list[tempfile.TemporaryDirectory] = []


def _work() -> Path:
    """A temporary folder for this process's measured blocks (removed at exit)."""
    if not _WORK:
        _WORK.append(tempfile.TemporaryDirectory(prefix="figures-"))
    return Path(_WORK[0].name)


@functools.cache
def schedule_dir() -> Path:
    """`finhil schedule --controller psi-zdot` on the default grid, made once per process."""
    out = _work() / "schedule"
    _say("finhil schedule --controller psi-zdot (the default grid)")
    r = subprocess.run([str(Path(sys.executable).with_name("finhil")), "schedule",
                        "--controller", PSI_ZDOT, "--out", str(out), "--json"],
                       capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise SystemExit(f"figures: finhil schedule failed: {r.stderr.strip()}")
    return out


@functools.cache
def single_image() -> Path:
    """The single design `finhil run --scenario appendix-c` builds, made once per process."""
    return script("bench/bench_cfirmware.py").design_image(_work() / "single")


def set_words(image: Path) -> tuple[int, int]:
    """A scheduled image's number of gain sets and int32 coefficients per set."""
    from finhil.firmware_sim.image import load

    def words(tree) -> int:
        return sum(words(t) for t in tree) if isinstance(tree, list | tuple) else 1

    sets = load(image).schedule.sets
    return len(sets), words(sets[0])


def m4_schedule_text(runs: dict[str, dict], single: dict, sets: int, words: int,
                     duration_s: float) -> str:
    """bench_cfirmware's measurements of both scheduled images (mode → `measure`) and the
    single design's M4 size as the README's table and the sentences around it."""
    ipc = runs["switch"]["ipc"]
    rows = []
    for mode, d in runs.items():
        cyc = d["cycles"]
        rows.append(f"| {mode} | {d['size']['flash']:,} B | {d['size']['ram']:,} B | "
                    f"{statistics.mean(cyc) * ipc:,.0f}, {max(cyc) * ipc:,.0f} | "
                    f"{d['worst_us']:.0f} µs, {100 * d['worst_us'] / d['budget_us']:.1f} % of "
                    "the budget |")
    blend = runs["interpolate"]["worst_instructions"] - runs["switch"]["worst_instructions"]
    native = {m: statistics.mean(d["step_us"]) for m, d in runs.items()}
    load = {"cpus": runs["switch"]["cpus"],
            "load": (runs["switch"]["load"][0], runs["interpolate"]["load"][1])}
    head = ("Measured with `python bench/bench_cfirmware.py --image DIR/fw-scheduled-MODE.json "
            "--scenario REVERSAL` (`finhil schedule --controller psi-zdot`'s default grid, "
            f"{sets} gain sets; the reversal over {duration_s:g} s; {machine(load)}), against "
            f"the image's {runs['switch']['budget_us']:,} µs step budget:")
    table = (f"| image ({sets} sets) | M4 flash (text) | static RAM | M4 step, instructions "
            "(mean, max) | worst step on a 25 MHz M4 |\n|---|---|---|---|---|\n"
            + "\n".join(rows) + "\n")
    tail = (f"(the single design: {single['flash']:,} B of flash and {single['ram']:,} B of "
            f"RAM; each gain set is {4 * words:,} B.) A switch costs nothing beyond choosing "
            "the region; an interpolating step that finds a new cell position (almost every "
            f"step while the speed changes) blends {words} coefficients, about "
            f"{round(blend, -2):,.0f} instructions more (the worst steps' difference). The "
            f"native step in real time: {native['switch']:.1f} µs (switch), "
            f"{native['interpolate']:.1f} µs (interpolate) on average.")
    return para(head) + "\n" + table + "\n" + para(tail)


def m4_schedule() -> str:
    """README: both scheduled images' C firmware on the M4 through the turn reversal."""
    require(*FIRMWARE_TOOLS)
    from finhil.firmware_sim.image import load
    from finhil.tools.firmware import cfirmware

    folder = schedule_dir()
    scen = _work() / "reversal.toml"
    scen.write_text(REVERSAL, encoding="utf-8")
    runs = {m: _firmware_measure(str(scen), folder / f"fw-scheduled-{m}.json")
            for m in ("switch", "interpolate")}
    single = cfirmware.size(cfirmware.build(load(single_image()), "m4"))
    duration = tomllib.loads(REVERSAL)["points"][-1][0]
    return m4_schedule_text(runs, single, *set_words(folder / "fw-scheduled-switch.json"),
                            duration)


SCHEDULE_REPEAT = 5


def schedule_cost_text(d: dict, words: int) -> str:
    """bench_schedule's measurement (`measure`, with --single) as the README's paragraph."""
    kb = lambda b: f"{b / 1000:.1f} kB"  # noqa: E731
    py, files, obj = d["python_us"], d["files"], d["objects"]
    base = py["single design"]
    sched = [py["switch, inside one region"], py["switch, anywhere (switching often)"],
             py["interpolate, a new cell position each period"]]
    ns = {m: statistics.median(v) for m, v in d["c_ns"].items()}
    sets = files["switch"][1]
    text = ("Image size and step cost (`python bench/bench_schedule.py --schedule DIR --single "
            f"IMG`, {sets} sets, {machine(d)}): image file {kb(files['switch'][0])} (switch) / "
            f"{kb(files['interpolate'][0])} (interpolate) against {kb(files['single'][0])} for "
            f"one design; generated C object {kb(obj['switch']['cortex-m4']['text'])} (switch) "
            f"/ {kb(obj['interpolate']['cortex-m4']['text'])} (interpolate) of Cortex-M4 text "
            f"against {kb(obj['single']['cortex-m4']['text'])} (the tables: {sets} × {words} "
            f"int32 coefficients); the generated C's schedule + step {ns['switch']:.0f} ns "
            f"(switch) / {ns['interpolate']:.0f} ns (interpolate, a new cell position every "
            f"period) natively (median of {len(d['c_ns']['switch'])} runs); the Python step "
            f"{base:.0f} µs single, {sched[0]:.0f} µs scheduled inside one region, "
            f"{sched[1]:.0f} µs switching every period, {sched[2]:.0f} µs blending a new cell "
            f"position every period ({', '.join(_x(v / base) for v in sched)} the single "
            "design).")
    return para(text)


def schedule_cost() -> str:
    """README: bench/bench_schedule.py's image size and step cost, scheduled against single."""
    require("gcc", "size", "arm-none-eabi-gcc", "arm-none-eabi-size")
    folder = schedule_dir()
    d = script("bench/bench_schedule.py").measure(folder, single_image(),
                                                  repeat=SCHEDULE_REPEAT)
    return schedule_cost_text(d, set_words(folder / "fw-scheduled-switch.json")[1])


#: blocks compared with something left aside (the rest must be identical)
NORMALIZE: dict[str, Callable[[str], str]] = {"run-sample": timing_aside}

#: block name → (file, generator)
BLOCKS: dict[str, tuple[Path, Callable[[], str]]] = {
    "run-sample": (README, run_sample),
    "calibration": (CALIBRATION_DOC, calibration_table),
    "calibration-summary": (README, calibration_summary),
    "design-defaults": (README, design_defaults),
    "reference-linear": (REFERENCE_DOC, reference_linear),
    "reference-nonlinear": (REFERENCE_DOC, reference_nonlinear),
    "reference-departures": (REFERENCE_DOC, reference_departures),
    "reference-departures-nonlinear": (REFERENCE_DOC, reference_departures_nonlinear),
    "vertical-limit": (REFERENCE_DOC, vertical_limit),
    "pitch-loop": (REFERENCE_DOC, pitch_loop),
    "pitch-loop-nonlinear": (REFERENCE_DOC, pitch_loop_nonlinear),
    "sweep": (README, sweep),
    "sea-table": (README, sea_table),
    "sea-cost": (README, sea_cost),
    "m4-single": (README, m4_single),
    "m4-schedule": (README, m4_schedule),
    "schedule-cost": (README, schedule_cost),
}
#: the measured blocks: regenerated by the script, never checked by the tests (minutes each)
SLOW = ("reference-nonlinear", "reference-departures-nonlinear", "vertical-limit",
        "pitch-loop-nonlinear", "sea-table",
        "sea-cost", "m4-single", "m4-schedule", "schedule-cost")


def pattern(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- figures:{re.escape(name)} -->\n)(.*?)(<!-- /figures:"
                      rf"{re.escape(name)} -->)", re.DOTALL)


def current(text: str, name: str) -> str | None:
    """The block's present content in `text`, None if its markers are missing."""
    m = pattern(name).search(text)
    return None if m is None else m.group(2)


def replace(text: str, name: str, body: str) -> str:
    return pattern(name).sub(lambda m: m.group(1) + body + m.group(3), text, count=1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare only; exit 1 if stale")
    ap.add_argument("--compare", type=Path, metavar="DIR",
                    help="a `finhil compare` folder: refresh docs/compare-sweep.json from it")
    ap.add_argument("--only", nargs="+", choices=sorted(BLOCKS), metavar="BLOCK",
                    help=f"these blocks only ({', '.join(BLOCKS)}; measured, minutes each: "
                         f"{', '.join(SLOW)})")
    args = ap.parse_args(argv)
    global COMPARE_DIR, WRITE_FILES
    COMPARE_DIR, WRITE_FILES = args.compare, not args.check
    stale, missing = [], []
    for name in args.only or list(BLOCKS):
        path, gen = BLOCKS[name]
        if current(path.read_text(encoding="utf-8"), name) is None:
            missing.append(f"{name} ({path.relative_to(ROOT)})")
            continue
        body = gen()
        text = path.read_text(encoding="utf-8")  # read again: generating may take minutes
        have = current(text, name)
        same = NORMALIZE.get(name, lambda t: t)
        if same(have) != same(body):
            stale.append(f"{name} ({path.relative_to(ROOT)})")
            if not args.check:
                path.write_text(replace(text, name, body), encoding="utf-8")
    if missing:
        sys.stderr.write(f"no markers for: {', '.join(missing)}\n")
        return 2
    if args.check and stale:
        sys.stderr.write(f"stale: {', '.join(stale)} — run python scripts/figures.py\n")
        return 1
    sys.stdout.write(f"{'stale' if args.check else 'rewrote'}: {', '.join(stale) or 'none'}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
