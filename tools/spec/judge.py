"""The judge: requirements × measurements → verdict rows, each naming its requirement's id.

A row: `id`, `value`, `limit` (the bound that applies: a number, or [min, max]), `unit`,
`passed`, and `detail` (per step, per output, per fin: each with its own value and limits).
The row's value is its worst detail's (the furthest beyond, or nearest to, its limit). A
requirement on a subject with no measurement (the sea, before a sea run exists) is skipped,
not failed: it is listed with the reason.
"""

from __future__ import annotations

import math

import numpy as np

from finhil.plant.dynamics import FINS
from finhil.tools.output import json_safe
from finhil.tools.spec.metrics import (
    FINS_JUDGED,
    METRICS,
    NOTHING_TO_MEASURE,
    DesignData,
    Detail,
    RunData,
    steps_of,
)
from finhil.tools.spec.requirements import RequirementSet

_NONE = "no step, or too short"  # why a metric found nothing, unless it says otherwise


def run_data(plant_node, scen, vehicle) -> RunData:
    """A run's records (the plant node's), the scenario it played and the vehicle it flew, as
    the judge reads them."""
    rec = plant_node.rec
    t = np.array(rec.t)
    y = plant_node.outputs()
    cmds = {o: np.interp(t, scen.t, scen.values[:, ch]) for ch, o in enumerate(scen.outputs)}
    fins, rates = np.array(rec.fins), np.array(rec.fin_rate)
    rl, pl = np.array(rec.rate_limited, dtype=bool), np.array(rec.pos_limited, dtype=bool)
    col = {f: FINS.index(f) for f in FINS_JUDGED}
    return RunData(
        t=t, outputs={o: y[o] for o in (*scen.outputs, "depth")}, commands=cmds,
        steps=steps_of(scen), fins={f: fins[:, i] for f, i in col.items()},
        fin_rate={f: rates[:, i] for f, i in col.items()},
        rate_limited={f: rl[:, i] for f, i in col.items()},
        position_limited={f: pl[:, i] for f, i in col.items()},
        limits={f: (vehicle.fins[f].rate_limit_rad_s, vehicle.fins[f].max_deflection_rad)
                for f in FINS_JUDGED},
        period_s=plant_node.period_s,
        sea=getattr(getattr(scen, "environment", None), "sea", None) is not None)


def design_data(d, a) -> DesignData:
    """A design and its analysis (`finhil.tools.design`) as the judge reads them."""
    # deferred: the design stack (python-control), only for a closed-loop verdict
    from finhil.tools.design.analysis import closed_loop

    Acl, Bcl = closed_loop(d)
    C = np.hstack([d.aug.C, np.zeros((2, Acl.shape[0] - d.aug.C.shape[1]))])
    dc = {}
    for case, tr in a.step_traces.items():
        ref = np.asarray(tr["ref"], dtype=float)
        y = C @ np.linalg.solve(Acl, -Bcl @ ref)
        dc[case] = {o: float(abs(ref[i] - y[i])) for i, o in enumerate(d.outputs)}
    ratio = np.asarray(a.epre_sigma_max) / np.maximum(np.asarray(a.inv_return_diff_min), 1e-300)
    trim = d.lin.trim.controls
    return DesignData(
        crossover={"T σmax": a.crossover["T"]["max"], "T σmin": a.crossover["T"]["min"]},
        robustness_ratio=float(ratio.max()), robustness_bands=a.robust_bands,
        traces=a.step_traces, dc_error=dc, outputs=tuple(d.outputs),
        trim_fins={"stern": float(trim[0]), "rudder": float(trim[2])},
        limits={f: (d.vehicle.fins[f].rate_limit_rad_s, d.vehicle.fins[f].max_deflection_rad)
                for f in FINS_JUDGED})


def detail_passed(x: Detail) -> bool:
    """Within its bounds (a value that cannot be had, None or NaN, is not)."""
    if x.passed is not None:
        return x.passed
    v = x.value
    if v is None or math.isnan(v):
        return False
    return (x.min is None or v >= x.min) and (x.max is None or v <= x.max)


def excess(x: Detail) -> float:
    """How far beyond its limit a value is, relative to the limit (≤ 0 within)."""
    v = x.value
    if v is None or math.isnan(v):
        return math.inf
    e = -math.inf
    for lim, sign in ((x.max, 1.0), (x.min, -1.0)):
        if lim is not None:
            e = max(e, sign * (v - lim) / (abs(lim) if lim else 1.0))
    if x.passed is False:
        e = max(e, 0.0)
    return e


def _limit(x: Detail):
    if x.min is not None and x.max is not None:
        return [x.min, x.max]
    return x.max if x.max is not None else x.min


def judge(reqs: RequirementSet, subject: str, data) -> tuple[list[dict], list[dict]]:
    """Verdict rows of every requirement on `subject` ("design": DesignData, "run": RunData),
    and the requirements skipped there (with why): (rows, skipped). JSON-ready."""
    rows, skipped = [], []
    for r in reqs.requirements:
        fn = METRICS[r.metric].functions.get(subject)
        if subject not in r.on:
            continue
        if fn is None:
            skipped.append({"id": r.id, "why": f"nothing measures {r.metric} on a {subject} "
                                               "yet"})
            continue
        details = fn(r, data)
        if not details:
            skipped.append({"id": r.id, "why": f"no {r.metric} to measure in this {subject} "
                                               f"({NOTHING_TO_MEASURE.get(r.metric, _NONE)})"})
            continue
        worst = max(details, key=excess)
        rows.append({
            "id": r.id, "title": r.title, "value": worst.value, "limit": _limit(worst),
            "unit": worst.unit, "passed": all(detail_passed(x) for x in details),
            "worst": worst.label, "excess": excess(worst),
            "detail": [{"what": x.label, "value": x.value, "limit": _limit(x), "unit": x.unit,
                        "passed": detail_passed(x), **x.extra} for x in details]})
    return json_safe(rows), skipped


def unit_text(unit: str) -> str:
    """A unit after a number: nothing for a ratio ("1")."""
    return "" if unit == "1" else f" {unit}"


def _value(v, unit: str) -> str:
    if v is None:
        return "never (not within its band)"
    return f"{v:.4g}{unit_text(unit)}"


def _bound_text(limit, unit: str) -> str:
    if isinstance(limit, list):
        return f"in {limit[0]:.4g}–{limit[1]:.4g}{unit_text(unit)}"
    return "limit –" if limit is None else f"limit {limit:.4g}{unit_text(unit)}"


def verdict_line(rows: list[dict]) -> str:
    """One line: how many passed, and each failure with its worst detail."""
    bad = [r for r in rows if not r["passed"]]
    text = f"requirements: {len(rows) - len(bad)} of {len(rows)} passed"
    if bad:
        text += " (" + "; ".join(f"{r['id']} failed: {r['worst']} {_value(r['value'], r['unit'])}"
                                 f", {_bound_text(r['limit'], r['unit'])}" for r in bad) + ")"
    return text


def table(rows: list[dict], skipped: list[dict] = ()) -> list[str]:
    """The verdict as a markdown table (and the skipped requirements under it)."""
    lines = ["| requirement | value | limit | unit | passed | worst of |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lim = r["limit"]
        lim_s = (f"{lim[0]:.4g} – {lim[1]:.4g}" if isinstance(lim, list) else
                 "–" if lim is None else f"≤ {lim:.4g}")
        val = "never settles" if r["value"] is None else f"{r['value']:.4g}"
        lines.append(f"| {r['id']} | {val} | {lim_s} | {r['unit']} | "
                     f"{'yes' if r['passed'] else 'NO'} | {r['worst']} |")
    for s in skipped:
        lines.append(f"| {s['id']} | – | – | – | not judged | {s['why']} |")
    return lines


def judge_run(reqs: RequirementSet, plant_node, scen, vehicle) -> dict:
    """The summary's verdict keys of a run: `requirements` (rows), `requirements_skipped`,
    and the set judged by (`requirements_spec`: its name and file)."""
    data = run_data(plant_node, scen, vehicle)
    rows, skipped = judge(reqs, "run", data)
    if data.sea:
        sea_rows, sea_skipped = judge(reqs, "sea", data)
        rows, skipped = rows + sea_rows, skipped + sea_skipped
    else:
        skipped += [{"id": r.id, "why": "no sea in this run (its scenario has no waves)"}
                    for r in reqs.requirements if "sea" in r.on and "run" not in r.on]
    return {"requirements": rows, "requirements_skipped": skipped,
            "requirements_spec": {"name": reqs.name, "path": reqs.path}}
