"""The campaign report (DIR/report.md, DIR/report.json, plots in DIR/plots/): per arm the pass
rate with its Wilson 95 % interval, and the same per requirement (its id, its limit and the
distribution of its value in its unit), the failures by criterion, the metrics' distributions,
the worst cases (with the command that reruns each) and the parameters that drive the failures
(Spearman rank correlation of each sampled parameter with failing and with the severity)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from finhil.tools.campaign.criteria import CRITERIA
from finhil.tools.campaign.spec import CampaignSpec
from finhil.tools.output import json_safe, write_atomic
from finhil.tools.spec.judge import unit_text
from finhil.tools.spec.requirements import Requirement

Z95 = 1.959963984540054  # the normal quantile of a two-sided 95 % interval
WORST = 10
MIN_RANKED = 8  # cases a rank correlation needs (three points rank perfectly by chance)
# beside every judged requirement's value (`req.<id>`), the metrics shown and plotted
PLOTTED = ("settling_time_s", "depth_excursion_peak_m", "depth_excursion_end_m",
           "steady_error.psidot_rad_s", "steady_error.zdot_m_s", "steady_error.r_rad_s",
           "steady_error.theta_rad", "fin_rate_rad_s.stern", "fin_rate_rad_s.rudder",
           "fault_reaction_s")
# the metrics each parameter is rank-correlated with (those a row has), beside `req.<id>`
CORRELATED = ("depth_excursion_peak_m", "steady_error.zdot_m_s", "steady_error.theta_rad")


def wilson(passed: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (exact at 0 and n, unlike the normal
    approximation)."""
    if n == 0:
        return (0.0, 1.0)
    p = passed / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    lo = 0.0 if passed == 0 else max(0.0, centre - half)
    hi = 1.0 if passed == n else min(1.0, centre + half)
    return (lo, hi)


def parameter_names(spec: CampaignSpec) -> list[str]:
    """The sampled parameters and fault columns, in the spec's order."""
    return spec.sampled_columns


def severity(row: dict, spec: CampaignSpec) -> float:
    """How far a case is from passing: the largest of 1 + each requirement's relative excess
    over its limit and each bench criterion's metric/limit ratio (a zero limit: 1 + the value
    when it is above zero); above 1 fails; a diverged case is inf."""
    if row.get("diverged"):
        return math.inf
    c = spec.arm(row["arm"]).criteria
    worst = 0.0
    for i in c.ids:
        v = row.get(f"excess.{i}")
        if v is not None and not math.isnan(v):
            worst = max(worst, 1.0 + v)
    for name, lim in c.limits.items():
        v = row.get(name)
        if lim is None or v is None or (isinstance(v, float) and math.isnan(v)):
            continue
        worst = max(worst, v / lim if lim > 0 else (1.0 + v if v > 0 else 0.0))
    return worst


def limit_text(r: Requirement) -> str:
    """A requirement's limit as a person reads it, in its unit."""
    def one(v) -> str:
        if v == "vehicle":
            return "the vehicle's"
        if isinstance(v, dict):
            return ", ".join(f"{k} {x:.4g}" for k, x in v.items())
        return f"{v:.4g}{unit_text(r.unit or '')}"

    if r.min is not None and r.max is not None:
        return f"{one(r.min)} … {one(r.max)}"
    return f"≤ {one(r.max)}" if r.max is not None else f"≥ {one(r.min)}"


def scalar_max(r: Requirement) -> float | None:
    """The limit a histogram of the requirement's value can draw (a number), else None."""
    return r.max if isinstance(r.max, float) else None


def per_requirement(rs: list[dict], reqs) -> dict:
    """Per judged requirement: cases, passed, pass rate with its Wilson 95 % interval, and its
    value's distribution (in its unit)."""
    out = {}
    for r in reqs.requirements:
        judged = [x for x in rs if f"ok.{r.id}" in x]
        n, k = len(judged), sum(bool(x[f"ok.{r.id}"]) for x in judged)
        lo, hi = wilson(k, n)
        v = np.array([x.get(f"req.{r.id}", math.nan) for x in judged], dtype=float)
        fin = v[np.isfinite(v)]
        units = sorted({x[f"unit.{r.id}"] for x in judged if x.get(f"unit.{r.id}")})
        unit = r.unit or (units[0] if len(units) == 1 else
                          "SI per output" + (": " + ", ".join(units) if units else ""))
        out[r.id] = {"title": r.title, "source": r.source, "unit": unit,
                     "limit": limit_text(r), "cases": n, "passed": k,
                     "pass_rate": k / n if n else None, "pass_rate_ci95": [lo, hi],
                     "value_median": float(np.median(fin)) if len(fin) else None,
                     "value_p95": float(np.percentile(fin, 95)) if len(fin) else None,
                     "value_max": float(fin.max()) if len(fin) else None,
                     "never": int((~np.isfinite(v) & ~np.isnan(v)).sum())}
    return out


def spearman(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Spearman's rank correlation and its p-value (NaN when either side is constant or fewer
    than MIN_RANKED cases have both: a fault's time is there only where it was injected)."""
    # deferred: scipy.stats, only for the sensitivity table
    from scipy.stats import spearmanr

    ok = np.isfinite(x) & ~np.isnan(y)
    if ok.sum() < MIN_RANKED or np.ptp(x[ok]) == 0 or np.ptp(np.where(np.isinf(y[ok]), 1e300,
                                                             y[ok])) == 0:
        return (math.nan, math.nan)
    res = spearmanr(x[ok], y[ok])
    return (float(res.statistic), float(res.pvalue))


def analyse(spec: CampaignSpec, rows: list[dict]) -> dict:
    """Every figure of the report, per arm."""
    params = parameter_names(spec)
    out: dict = {"campaign": spec.name, "seed": spec.seed, "cases_per_arm": spec.cases,
                 "arms": {}}
    for arm in spec.arms:
        rs = [r for r in rows if r["arm"] == arm.name]
        n = len(rs)
        passed = sum(r["verdict"] == "pass" for r in rs)
        lo, hi = wilson(passed, n)
        sev = np.array([severity(r, spec) for r in rs])
        fail = np.array([r["verdict"] != "pass" for r in rs], dtype=float)
        sens = []
        correlated = [m for m in (*(f"req.{i}" for i in arm.criteria.ids), *CORRELATED)
                      if rs and m in rs[0]]
        for p in params:
            x = np.array([r.get(p, math.nan) for r in rs], dtype=float)
            rho_f, p_f = spearman(x, fail)
            rho_s, p_s = spearman(x, np.minimum(sev, 1e6))
            per_metric = {}
            for m in correlated:
                y = np.array([r.get(m, math.nan) for r in rs], dtype=float)
                per_metric[m] = dict(zip(("rho", "p"), spearman(x, np.minimum(y, 1e6)),
                                         strict=True))
            sens.append({"parameter": p, "rho_fail": rho_f, "p_fail": p_f,
                         "rho_severity": rho_s, "p_severity": p_s, "metrics": per_metric})
        sens.sort(key=lambda s: -abs(s["rho_fail"]) if not math.isnan(s["rho_fail"]) else (
            -abs(s["rho_severity"]) if not math.isnan(s["rho_severity"]) else 0.0))
        order = np.argsort(-sev, kind="stable")[:WORST]
        worst = [{"case": rs[i]["case"], "verdict": rs[i]["verdict"],
                  "failed": rs[i]["failed"], "severity": float(sev[i]),
                  "faults": rs[i].get("injected_faults", ""),
                  "params": {p: rs[i].get(p) for p in params}} for i in order]
        by_criterion = {c: sum(not r.get(f"ok.{c}", True) for r in rs)
                        for c in arm.criteria.names}
        metric_stats = {}
        for m in (*(f"req.{i}" for i in arm.criteria.ids), *PLOTTED):
            v = np.array([r.get(m, math.nan) for r in rs], dtype=float)
            v = v[~np.isnan(v)]
            if len(v):
                fin = v[np.isfinite(v)]
                metric_stats[m] = {"n": len(v), "infinite": int((~np.isfinite(v)).sum()),
                                   "p5": float(np.percentile(fin, 5)) if len(fin) else None,
                                   "median": float(np.median(fin)) if len(fin) else None,
                                   "p95": float(np.percentile(fin, 95)) if len(fin) else None,
                                   "max": float(fin.max()) if len(fin) else None}
        by_fault = {}
        for c in (spec.faults.candidates if spec.faults else ()):
            hit = [r for r in rs if r.get(f"fault.{c.name}") == 1.0]
            depth = np.array([r["depth_excursion_peak_m"] for r in hit], dtype=float)
            react = np.array([r["fault_reaction_s"] for r in hit], dtype=float)
            depth, react = depth[np.isfinite(depth)], react[np.isfinite(react)]
            by_fault[c.name] = {
                "target": c.target, "type": c.type, "cases": len(hit),
                "passed": sum(r["verdict"] == "pass" for r in hit),
                "reactions_missing": int(sum(r["fault_reactions_missing"] or 0 for r in hit)),
                "unrecovered": int(sum(r["faults_unrecovered"] or 0 for r in hit)),
                "depth_excursion_median_m": float(np.median(depth)) if len(depth) else None,
                "depth_excursion_max_m": float(depth.max()) if len(depth) else None,
                "reaction_s_max": float(react.max()) if len(react) else None}
        out["arms"][arm.name] = {
            "controller": rs[0]["controller"] if rs else arm.controller,
            "scenario": rs[0]["scenario"] if rs else arm.scenario,
            "cases": n, "passed": passed, "pass_rate": passed / n if n else None,
            "pass_rate_ci95": [lo, hi], "failures_by_criterion": by_criterion,
            "requirements": per_requirement(rs, arm.criteria.requirements),
            "requirements_spec": {"name": arm.criteria.requirements.name,
                                  "path": arm.criteria.requirements.path},
            "diverged": int(sum(bool(r.get("diverged")) for r in rs)),
            "criteria": arm.criteria.given, "sensitivity": sens, "worst": worst,
            "metrics": metric_stats, "by_fault": by_fault,
            "wall_s_per_case": float(np.mean([r["wall_s"] for r in rs])) if rs else None}
    return json_safe(out)


def plots(spec: CampaignSpec, rows: list[dict], res: dict, folder: Path) -> list[Path]:
    """One histogram per metric (the arms overlaid, the limit drawn) and one bar chart of the
    failure correlations per arm; PNG files in `folder`."""
    # deferred: matplotlib, only when a figure is drawn (the Agg backend chosen before pyplot)
    import matplotlib

    matplotlib.use("Agg")
    # deferred: pyplot after the backend is chosen (matplotlib deferred above)
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    ids = list(dict.fromkeys(i for a in spec.arms for i in a.criteria.ids))
    for m in (*(f"req.{i}" for i in ids), *PLOTTED):
        series = {a.name: np.array([r.get(m, math.nan) for r in rows if r["arm"] == a.name],
                                   dtype=float) for a in spec.arms}
        series = {k: v[np.isfinite(v)] for k, v in series.items()}
        if not any(len(v) for v in series.values()):
            continue
        fig, ax = plt.subplots(figsize=(6, 3.5))
        for name, v in series.items():
            if len(v):
                ax.hist(v, bins=30, alpha=0.6, label=name)
        unit = ""
        if m.startswith("req."):
            r = next(a.criteria.requirements.get(m[4:]) for a in spec.arms
                     if m[4:] in a.criteria.ids)
            unit = f" ({r.unit or 'SI'})"
            if scalar_max(r) is not None:
                ax.axvline(scalar_max(r), color="k", ls="--", lw=0.8, label=f"{r.id} limit")
        ax.set_xlabel(m + unit)
        ax.set_ylabel("cases")
        ax.legend(fontsize=7)
        fig.tight_layout()
        p = folder / f"metric-{m.replace('.', '-')}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    for name, a in res["arms"].items():
        sens = [s for s in a["sensitivity"] if s["rho_severity"] is not None]
        if not sens:
            continue
        fig, ax = plt.subplots(figsize=(6, 0.3 * len(sens) + 1.2))
        labels = [s["parameter"] for s in sens][::-1]
        ax.barh(labels, [s["rho_severity"] for s in sens][::-1])
        ax.set_xlabel("Spearman ρ with severity (metric / limit)")
        ax.set_xlim(-1, 1)
        ax.set_title(name, fontsize=9)
        fig.tight_layout()
        p = folder / f"sensitivity-{name.replace('/', '--')}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    return written


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _rho(rho, p) -> str:
    if rho is None:
        return "–"
    return f"{rho:+.2f}" + ("*" if p is not None and p < 0.05 else "")


def requirement_lines(res: dict) -> list[str]:
    """The pass rate of every requirement per arm, with its Wilson 95 % interval, its limit
    and its value (median / 95th percentile / max, in its unit)."""
    arms = res["arms"]
    ids = list(dict.fromkeys(i for a in arms.values() for i in a["requirements"]))
    if not ids:
        return []
    spec = next(iter(arms.values()))["requirements_spec"]
    lines = ["", f"## Per requirement (`{spec['name']}`)", "",
             "| requirement | limit | arm | passed | pass rate (95 % Wilson) | value median / "
             "p95 / max |", "|---|---|---|---|---|---|"]
    for i in ids:
        for name, a in arms.items():
            q = a["requirements"].get(i)
            if q is None:
                continue
            rate = "–" if q["pass_rate"] is None else (
                f"{100 * q['pass_rate']:.1f} % ({100 * q['pass_rate_ci95'][0]:.1f} – "
                f"{100 * q['pass_rate_ci95'][1]:.1f} %)")
            u = unit_text(q["unit"]) if "per output" not in q["unit"] else f" ({q['unit']})"
            never = f", {q['never']} never" if q["never"] else ""
            lines.append(f"| {i} | {q['limit']} | {name} | {q['passed']} of {q['cases']} | "
                         f"{rate} | {_fmt(q['value_median'])} / {_fmt(q['value_p95'])} / "
                         f"{_fmt(q['value_max'])}{u}{never} |")
    return lines


def _answer_lines(res: dict) -> list[str]:
    """The answer per arm: its pass rate, failures, and what drives them."""
    lines: list[str] = []
    lines += ["", "## Answer", ""]
    for name, a in res["arms"].items():
        if a["pass_rate"] is None:
            continue
        top = [s for s in a["sensitivity"] if s["p_severity"] is not None
               and s["p_severity"] < 0.05][:3]
        drivers = ", ".join(f"`{s['parameter']}` (ρ = {s['rho_severity']:+.2f})"
                            for s in top) or "no parameter significantly (p < 0.05)"
        fails = ", ".join(f"{c} {k}" for c, k in a["failures_by_criterion"].items() if k)
        per = []
        for m in (*(f"req.{i}" for i in a["requirements"]), *CORRELATED):
            ranked = sorted((s for s in a["sensitivity"] if m in s["metrics"]
                             and s["metrics"][m]["p"] is not None
                             and s["metrics"][m]["p"] < 0.05),
                            key=lambda s, m=m: -abs(s["metrics"][m]["rho"]))[:2]
            if any(m in s["metrics"] for s in a["sensitivity"]):
                per.append(f"{m}: " + (", ".join(
                    f"`{s['parameter']}` ({s['metrics'][m]['rho']:+.2f})" for s in ranked)
                    or "none significant"))
        lines.append(f"- **{name}**: {100 * a['pass_rate']:.1f} % of {a['cases']} cases pass "
                     f"(95 % interval {100 * a['pass_rate_ci95'][0]:.1f} – "
                     f"{100 * a['pass_rate_ci95'][1]:.1f} %); failures by criterion: "
                     f"{fails or 'none'}; what drives the severity: {drivers}; per metric "
                     f"(Spearman ρ, p < 0.05): {'; '.join(per)}.")
    return lines


def _criteria_lines(res: dict) -> list[str]:
    """The bench's own criteria per arm."""
    lines: list[str] = []
    lines += ["", "## The bench's own criteria (beyond the specification)", "",
              "| criterion | " + " | ".join(res["arms"]) + " |",
              "|---|" + "---|" * len(res["arms"])]
    for c, (_d, doc) in CRITERIA.items():
        lines.append(f"| {c}: {doc} | " + " | ".join(
            "not judged" if a["criteria"].get(c) is None else
            f"{a['criteria'][c]:g} (failed {a['failures_by_criterion'].get(c, 0)})"
            for a in res["arms"].values()) + " |")
    return lines


def _fault_lines(res: dict) -> list[str]:
    """Per arm and fault drawn: passed, reactions missing, unrecovered, excursion."""
    lines: list[str] = []
    if any(a["by_fault"] for a in res["arms"].values()):
        lines += ["", "## By fault", "", "Cases that drew each fault: passed, documented "
                  "reactions missing, faults not recovered from, the depth excursion (median, "
                  "max) and the slowest documented reaction.", "",
                  "| arm | fault | cases | passed | reactions missing | unrecovered | depth "
                  "excursion median / max (m) | slowest reaction (s) |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, a in res["arms"].items():
            for f, b in a["by_fault"].items():
                lines.append(f"| {name} | {f} ({b['target']} {b['type']}) | {b['cases']} | "
                             f"{b['passed']} | {b['reactions_missing']} | {b['unrecovered']} |"
                             f" {_fmt(b['depth_excursion_median_m'])} / "
                             f"{_fmt(b['depth_excursion_max_m'])} | "
                             f"{_fmt(b['reaction_s_max'])} |")
    return lines


def _metric_lines(res: dict) -> list[str]:
    """The distribution of each metric per arm."""
    lines: list[str] = []
    lines += ["", "## Metrics (5th percentile / median / 95th percentile / max; SI, the unit in "
              "the name, a requirement's value `req.<id>` in its unit)", "",
              "| metric | " + " | ".join(res["arms"]) + " |",
              "|---|" + "---|" * len(res["arms"])]
    reqs = list(dict.fromkeys(i for a in res["arms"].values() for i in a["requirements"]))
    for m in (*(f"req.{i}" for i in reqs), *PLOTTED):
        cells = []
        for a in res["arms"].values():
            s = a["metrics"].get(m)
            cells.append("–" if s is None else
                         f"{_fmt(s['p5'])} / {_fmt(s['median'])} / {_fmt(s['p95'])} / "
                         f"{_fmt(s['max'])}" + (f" ({s['infinite']} never settled)"
                                                 if s["infinite"] else ""))
        if any(c != "–" for c in cells):
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return lines


def _sensitivity_lines(res: dict) -> list[str]:
    """Per arm: the Spearman correlation of each sampled parameter."""
    lines: list[str] = []
    lines += ["", "## Sensitivity: Spearman rank correlation", "",
              "Of each sampled parameter with failing, with the severity (the largest metric / "
              "limit over the criteria; above 1 fails) and with each metric; * marks p < 0.05. "
              "A metric no single parameter explains depends on several together or "
              "non-monotonically.", ""]
    for name, a in res["arms"].items():
        ms = list(a["sensitivity"][0]["metrics"]) if a["sensitivity"] else []
        lines += [f"### {name}", "", "| parameter | ρ fail | ρ severity | " + " | ".join(
            f"ρ {m}" for m in ms) + " |", "|---|---|---|" + "---|" * len(ms)]
        for s in a["sensitivity"]:
            cells = [_rho(s["rho_fail"], s["p_fail"]), _rho(s["rho_severity"], s["p_severity"])]
            cells += [_rho(s["metrics"][m]["rho"], s["metrics"][m]["p"]) for m in ms]
            lines.append(f"| {s['parameter']} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _worst_lines(res: dict, out: Path) -> list[str]:
    """Per arm: the worst cases, each with the command that reruns it."""
    lines: list[str] = []
    lines += ["## Worst cases", ""]
    for name, a in res["arms"].items():
        faults = any(w["faults"] for w in a["worst"])
        lines += [f"### {name}", "", "| case | verdict | failed | severity | "
                  + ("faults | " if faults else "") + "rerun |",
                  "|---|---|---|---|" + ("---|" if faults else "") + "---|"]
        for w in a["worst"]:
            lines.append(f"| {w['case']} | {w['verdict']} | {w['failed'] or '–'} | "
                         f"{_fmt(w['severity'])} | " + (f"{w['faults'] or '–'} | " if faults
                                                         else "")
                         + f"`finhil run --campaign {out} --case {w['case']} --out "
                         f"case-{w['case']}` |")
        lines.append("")
    return lines


def markdown(spec: CampaignSpec, res: dict, images: list[Path], out: Path) -> str:
    """The report's text."""
    lines = [f"# Campaign `{spec.name}`", "", spec.description.strip(), "",
             f"Seed {spec.seed}; {spec.cases} plant samples per arm; every arm flies every "
             "sample (paired). Pass: every criterion holds (see "
             "`finhil.tools.campaign.criteria`).", "",
             "## Pass rates", "",
             "| arm | controller | scenario | cases | passed | pass rate | 95 % interval "
             "(Wilson) | diverged |", "|---|---|---|---|---|---|---|---|"]
    for name, a in res["arms"].items():
        rate = a["pass_rate"]
        lo, hi = a["pass_rate_ci95"]
        lines.append(f"| {name} | {a['controller']} | {a['scenario']} | {a['cases']} | "
                     f"{a['passed']} | {100 * rate:.1f} % | {100 * lo:.1f} – {100 * hi:.1f} % |"
                     f" {a['diverged']} |" if rate is not None else f"| {name} | – |")
    lines += requirement_lines(res)
    lines += _answer_lines(res)
    lines += _criteria_lines(res)
    lines += _fault_lines(res)
    lines += _metric_lines(res)
    lines += _sensitivity_lines(res)
    lines += _worst_lines(res, out)
    if images:
        lines += ["## Plots", ""] + [f"![{p.stem}]({p.relative_to(out)})" for p in images]
    return "\n".join(lines) + "\n"


def write_report(spec: CampaignSpec, rows: list[dict], out: Path) -> list[Path]:
    """DIR/report.json, DIR/report.md and DIR/plots/*.png."""
    out = Path(out)
    res = analyse(spec, rows)
    images = plots(spec, rows, res, out / "plots")
    write_atomic(out / "report.json", json.dumps(res, indent=1, allow_nan=False) + "\n")
    write_atomic(out / "report.md", markdown(spec, res, images, out))
    return [out / "report.md", out / "report.json", *images]
