"""The design report: singular-value plots as the thesis's Figs 4-4 … 4-21 and 5-10/5-11, the
step responses, and report.md with every figure of the analysis; plus the JSON summary.

Plots are drawn with matplotlib's Agg backend (no display needed). Each crossover marker is a
vertical line with gid "crossover:<curve>" at the frequency the analysis computed, so a test can
check that the marker sits where the curve crosses 1.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import json

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from finhil.defaults import PSI_ZDOT, R_THETA
from finhil.plant.vehicle import KNOT, load
from finhil.tools.design.analysis import Analysis, analyse, bands_text
from finhil.tools.design.point import Design, DesignRequest, run_design
from finhil.tools.output import ensure_dir, json_safe, write_atomic
from finhil.tools.spec.judge import design_data, judge, table, unit_text, verdict_line
from finhil.tools.spec.requirements import RequirementSet, shipped

_LABELS = {PSI_ZDOT: ("ψ̇–ż", "ψ̇", "ż"), R_THETA: ("r–θ", "r", "θ")}
#: the thesis's Table 4-1 (1/s), shown beside the design's zeros
TABLE_4_1 = {
    R_THETA: [-0.2907426, complex(-0.1882, -0.3060423), complex(-0.1882, 0.3060423),
                -0.1578456, -0.0379625],
    PSI_ZDOT: [-0.3115217, -0.2387799, complex(-0.181341, -0.3088241),
                 complex(-0.181341, 0.3088241), -0.0379648, 0.7209455],
}


def _sv_axes(ax, w, curves: dict[str, np.ndarray], title: str,
             crossovers: dict[str, float] | None = None, hline: float | None = None) -> None:
    """Singular values in dB against log frequency; each curve's σmax and σmin."""
    styles = ["-", "--", ":", "-."]
    for k, (label, s) in enumerate(curves.items()):
        color = f"C{k}"
        db = 20 * np.log10(np.maximum(s, 1e-300))
        ax.semilogx(w, db[:, 0], styles[0], color=color, label=f"{label} σmax")
        ax.semilogx(w, db[:, -1], styles[1], color=color, label=f"{label} σmin")
    for label, wc in (crossovers or {}).items():
        if math.isfinite(wc):
            ax.axvline(wc, color="k", lw=0.8, ls=":", gid=f"crossover:{label}")
            ax.annotate(f"{label} crossover\n{wc:.3g} rad/s", (wc, 0), xytext=(5, 10),
                        textcoords="offset points", fontsize=7)
    ax.axhline(0.0 if hline is None else 20 * np.log10(hline), color="grey", lw=0.6,
               gid="reference")
    ax.minorticks_off()  # log-axis minor ticks cost a second per figure to lay out
    ax.locator_params(axis="y", nbins=5)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("frequency (rad/s)", fontsize=8)
    ax.set_ylabel("singular values (dB)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=6, loc="lower left")


def figures(d: Design, a: Analysis) -> dict[str, Figure]:
    """All figures of the report, by file stem."""
    name, o1, o2 = _LABELS[d.request.controller]
    w, sv = d.w, a.sv
    figs: dict[str, Figure] = {}

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    _sv_axes(ax[0], w, {"G_OL": sv["open_loop"]},
             f"Unaugmented open-loop plant, {name} (Figs 4-4/4-5)")
    _sv_axes(ax[1], w, {"G_p": sv["augmented"]},
             f"Augmented open-loop plant, {name}, unscaled (Figs 4-6/4-7)")
    figs["fig_open_loop"] = fig

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    _sv_axes(ax[0], w, {"unshaped": sv["fol_unshaped"], "shaped": sv["fol_shaped"]},
             f"Filter open loop G_FOL, shaped and unshaped, {name}, unscaled"
             + (", SI" if d.request.shaping == "si" else ", thesis's units (ż in ft/s)")
             + " (Figs 4-8/4-9)")
    _sv_axes(ax[1], w, {"Sy⁻¹G_p": sv["scaled_plant"]},
             f"Scaled open-loop plant, {name} (Figs 4-10/4-11)")
    figs["fig_shaping_scaling"] = fig

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    _sv_axes(ax[0], w, {"G_FOL": sv["fol_scaled"]},
             f"Shaped and scaled G_FOL, {name} (Figs 4-12/4-13)")
    _sv_axes(ax[1], w, {"G_KF": sv["G_KF"]},
             f"Kalman filter loop G_KF, {name} (Figs 4-14/4-15)",
             {"G_KF": a.crossover["G_KF"]["max"]})
    figs["fig_kalman_filter"] = fig

    fig, ax = plt.subplots(figsize=(7, 4.5))
    _sv_axes(ax, w, {"G_KF": sv["G_KF"], "T": sv["T"]},
             f"Loop-transfer recovery: T(s) against G_KF, {name}, q = {d.q:.3g} "
             "(Figs 4-16/4-17)", {"T": a.crossover["T"]["max"]})
    figs["fig_recovery"] = fig

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    _sv_axes(ax[0], w, {"I + G_KF": sv["I_plus_GKF"]},
             f"Return difference I + G_KF ≥ 1 (3-30), {name} (Figs 4-18/4-20)", hline=1.0)
    _sv_axes(ax[1], w, {"I + G_KF⁻¹": sv["I_plus_GKF_inv"]},
             f"Inverse return difference I + G_KF⁻¹ ≥ 1/2 (3-31), {name} (Figs 4-19/4-21)",
             hline=0.5)
    figs["fig_return_difference"] = fig

    fig, ax = plt.subplots(figsize=(7, 4.5))
    def db(x):
        return 20 * np.log10(np.maximum(x, 1e-300))

    ax.semilogx(w, db(a.epre_sigma_max), label=f"σmax E_pre ({a.off_nominal_rudder_deg:g}° "
                                                 "rudder)")
    ax.semilogx(w, db(a.inv_return_diff_min), "--", label="σmin (I + T⁻¹)")
    if math.isfinite(a.robust_up_to_rad_s) and a.robust_up_to_rad_s > 0:
        ax.axvline(a.robust_up_to_rad_s, color="k", lw=0.8, ls=":", gid="robust_up_to")
    ax.minorticks_off()
    ax.set_title(f"Multiplicative error test (3-2), {name} (Figs 5-10/5-11)", fontsize=9)
    ax.set_xlabel("frequency (rad/s)", fontsize=8)
    ax.set_ylabel("singular values (dB)", fontsize=8)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=7, loc="lower left")
    figs["fig_multiplicative_error"] = fig

    cases = list(a.step_traces)
    fig, ax = plt.subplots(3, len(cases), figsize=(12, 8), squeeze=False)
    unit = {"psidot": ("°/s", math.degrees(1)), "zdot": ("m/s", 1.0), "r": ("°/s",
            math.degrees(1)), "theta": ("°", math.degrees(1))}
    names = d.outputs
    for j, case in enumerate(cases):
        tr = a.step_traces[case]
        for i, n in enumerate(names):
            u, k = unit[n]
            ax[0, j].plot(tr["t"], tr["y"][:, i] * k, label=f"{(o1, o2)[i]} ({u})")
            ax[0, j].axhline(tr["ref"][i] * k, color=f"C{i}", lw=0.5, ls=":")
        ax[0, j].set_title(f"step: {case}", fontsize=9)
        ax[1, j].plot(tr["t"], np.degrees(tr["fins"][:, 0]), label="stern planes (°)")
        ax[1, j].plot(tr["t"], np.degrees(tr["fins"][:, 1]), label="rudder (°)")
        ax[2, j].plot(tr["t"], np.degrees(tr["rates"][:, 0]), label="stern rate (°/s)")
        ax[2, j].plot(tr["t"], np.degrees(tr["rates"][:, 1]), label="rudder rate (°/s)")
        for row in ax[:, j]:
            row.locator_params(nbins=4)  # fewer ticks: tick layout is most of the drawing time
            row.grid(True, lw=0.3)
            row.legend(fontsize=6, loc="lower right")
            row.tick_params(labelsize=7)
        ax[2, j].set_xlabel("time (s)", fontsize=8)
    for row in ax[:2].ravel():
        row.tick_params(labelbottom=False)
    fig.suptitle(f"Linear closed-loop step responses, {name} (deviations from the design point)",
                 fontsize=10)
    figs["fig_steps"] = fig
    for f in figs.values():  # fixed margins: tight_layout costs seconds per figure
        f.subplots_adjust(left=0.08, right=0.98, bottom=0.12, top=0.9, wspace=0.25, hspace=0.35)
    return figs


def _cplx(z: np.ndarray) -> list[list[float]]:
    return [[float(v.real), float(v.imag)] for v in z]


def summary(d: Design, a: Analysis) -> dict:
    """The `finhil design --json` summary (keys are a contract)."""
    cl = a.closed_loop_poles
    holds = a.robust_up_to_rad_s
    return json_safe({
        "controller": d.request.controller,
        "mu": d.mu,
        "q": d.q,
        "Sy": np.diag(d.Sy).tolist(),
        "crossover_rad_s": {"G_KF": a.crossover["G_KF"]["mean"], "T": a.crossover["T"]["mean"]},
        "crossover_detail_rad_s": a.crossover,
        "min_sigma_I_plus_GKF": a.min_sigma_I_plus_GKF,
        "min_sigma_I_plus_GKF_inv": a.min_sigma_I_plus_GKF_inv,
        "kalman_filter_equality_max_rel_error": a.kfe_max_error,
        "closed_loop_stable": bool(np.all(cl.real < 0)),
        "max_closed_loop_pole_real": float(cl.real.max()),
        "closed_loop_poles": {"regulator": _cplx(a.regulator_poles),
                              "filter": _cplx(a.filter_poles)},
        "compensator_poles": _cplx(a.compensator_poles),
        "transmission_zeros": {k: _cplx(z) for k, z in a.zeros.items()},
        "non_minimum_phase_zeros": {k: _cplx(z[z.real > 0]) for k, z in a.zeros.items()},
        "robustness_3_2_holds_up_to_rad_s": holds if math.isfinite(holds) else float(d.w[-1]),
        "robustness_3_2_bands": a.robust_bands,
        "robustness_3_2_holds_everywhere": not math.isfinite(holds),
        "shaping": d.request.shaping,
        "integrator_noise": list(d.request.integrator_noise),
        "pitch_gain_rad_per_rad": d.request.pitch_gain,
        "fol_separation": a.separation,
        "off_nominal_rudder_deg": a.off_nominal_rudder_deg,
        "step": a.steps,
    })


def _fmt_z(z: np.ndarray) -> str:
    return ", ".join(f"{v.real:+.4f}{v.imag:+.4f}i" if abs(v.imag) > 1e-12 else f"{v.real:+.4f}"
                     for v in z)


def verdict(d: Design, a: Analysis, reqs: RequirementSet | None = None) -> dict:
    """The design judged by the requirements on "design" (the thesis's by default): the
    summary's `requirements`, `requirements_skipped` and `requirements_spec`."""
    reqs = reqs or shipped()
    rows, skipped = judge(reqs, "design", design_data(d, a))
    return {"requirements": rows, "requirements_skipped": skipped,
            "requirements_spec": {"name": reqs.name, "path": reqs.path}}


def verdict_section(v: dict) -> list[str]:
    """report.md's verdict: one row per requirement (its id), then each one's detail."""
    lines = ["## Verdict by requirement", "",
             f"Judged by `{v['requirements_spec']['name']}` ({v['requirements_spec']['path']}); "
             f"{verdict_line(v['requirements'])}.", "", *table(v["requirements"],
                                                             v["requirements_skipped"]), ""]
    for r in v["requirements"]:
        lines.append(f"- {r['id']}: " + "; ".join(
            f"{x['what']} {'never' if x['value'] is None else format(x['value'], '.4g')}"
            f"{unit_text(x['unit'])}{'' if x['passed'] else ' (fails)'}" for x in r["detail"]))
    return [*lines, ""]


def markdown(d: Design, a: Analysis, images: list[str], v: dict | None = None) -> str:
    """report.md: the verdict by requirement, every figure of the analysis, the plots."""
    name = _LABELS[d.request.controller][0]
    v = v or verdict(d, a)
    t = d.lin.trim
    s = summary(d, a)
    cross = a.crossover
    sep = a.separation
    lines = [
        f"# {name} LQG/LTR design — {d.vehicle.name}",
        "",
        f"Design point: {t.speed_mps / KNOT:.4g} kn straight ahead sets the propeller "
        f"({t.controls[3]:.4g} rps); steady turn at {math.degrees(t.controls[2]):+.3g}° rudder, "
        f"stern planes {math.degrees(t.controls[0]):+.4g}°, θ = 0, u = {t.state[0]:.4g} m/s, "
        f"r = {math.degrees(t.state[5]):+.4g}°/s, φ = {math.degrees(t.state[6]):+.4g}°.",
        "Design outputs: " + ", ".join(f"{k} = {x:+.5g}" for k, x in d.trim_outputs().items())
        + " (SI).",
        "",
        *verdict_section(v),
        "## Procedure",
        "",
        "| step | value |",
        "|---|---|",
        f"| augmented plant (4-2) | 12 states, actuator lags τ = "
        f"{d.vehicle.fins['stern'].time_constant_s:g} s (stern), "
        f"{d.vehicle.fins['rudder'].time_constant_s:g} s (rudder), integrators on the commands |",
        f"| scaling S_y (3-3), mode `{d.request.scaling}` | Sy⁻¹ = diag("
        + ", ".join(f"{1 / v:.4g}" for v in np.diag(d.Sy)) + ") |",
        f"| shaping `{d.request.shaping}` (L: 4-7, 4-8) | "
        + {"thesis": "L and the separation in the thesis's units (u, v, w, ż in ft/s), L "
                     "re-shaped over the scaled plant: G_FOL' = Sy⁻¹ G_FOL Sy",
           "si": "L and the separation in SI, L re-shaped over the scaled plant: "
                 "G_FOL' = Sy⁻¹ G_FOL Sy",
           "keep-L": "L and the separation in the thesis's units, the unscaled L kept: "
                     "G_FOL' = Sy⁻¹ G_FOL (3-14 literally)"}[d.request.shaping] + " |",
        f"| greatest separation of the shaped, unscaled σ(G_FOL), thesis's units | "
        f"{sep['thesis_units']['ratio']:.4g} ({sep['thesis_units']['db']:.1f} dB) at "
        f"{sep['thesis_units']['at_rad_s']:.3g} rad/s (thesis 4.3: "
        + ("16, 24 dB, at 0.02 rad/s" if d.request.controller == R_THETA else
           "nearly four orders of magnitude") + ") |",
        f"| the same in SI | {sep['si']['ratio']:.4g} ({sep['si']['db']:.1f} dB) at "
        f"{sep['si']['at_rad_s']:.3g} rad/s |",
        f"| after scaling, the design's G_FOL | {sep['scaled_design']['ratio']:.4g} "
        f"({sep['scaled_design']['db']:.1f} dB) at {sep['scaled_design']['at_rad_s']:.3g} "
        "rad/s |",
        f"| μ for ω0 = {d.request.crossover_rad_s:g} rad/s | {d.mu:.5g} |",
        "| fictitious noise on the fin-command integrators (stern, rudder; × L's largest "
        "column) | " + (", ".join(f"{v:g}" for v in d.request.integrator_noise)
                        + (" (none: the thesis's procedure)" if d.Gamma is None else "")) + " |",
        "| the firmware's pitch loop, closed before the procedure: stern += k·(θ − θ_trim), k "
        f"(rad/rad) | {d.request.pitch_gain:g}"
        + (" (none: the thesis's structure)" if not d.request.pitch_gain else
           " (finhil's departure: it moves the slow heave–pitch mode)") + " |",
        f"| q (CARE weight, Q = q CᵀC) | {d.q:.5g} |",
        f"| crossover of G_KF: σmax / σmin / mean | {cross['G_KF']['max']:.4g} / "
        f"{cross['G_KF']['min']:.4g} / {cross['G_KF']['mean']:.4g} rad/s |",
        f"| crossover of T: σmax / σmin / mean | {cross['T']['max']:.4g} / "
        f"{cross['T']['min']:.4g} / {cross['T']['mean']:.4g} rad/s |",
        "",
        "## Transmission zeros of the augmented plant (analog of Table 4-1)",
        "",
        "| output set | finite zeros | non-minimum phase | thesis Table 4-1 |",
        "|---|---|---|---|",
    ]
    for k, z in a.zeros.items():
        nmp = z[z.real > 0]
        lines.append(f"| {_LABELS[k][0]} | {_fmt_z(z)} | {_fmt_z(nmp) if len(nmp) else 'none'} "
                     f"| {_fmt_z(np.array(TABLE_4_1[k]))} |")
    ok1 = a.min_sigma_I_plus_GKF >= 1 - 1e-9
    ok2 = a.min_sigma_I_plus_GKF_inv >= 0.5
    lines += [
        "",
        "## Robustness",
        "",
        "| check | result | holds |",
        "|---|---|---|",
        f"| Kalman filter equality (3-25), max relative error on the grid | "
        f"{a.kfe_max_error:.2e} | {'yes' if a.kfe_max_error < 1e-8 else 'NO'} |",
        f"| min σ(I + G_KF) ≥ 1 (3-30) | {a.min_sigma_I_plus_GKF:.6f} | "
        f"{'yes' if ok1 else 'NO'} |",
        f"| min σ(I + G_KF⁻¹) ≥ 1/2 (3-31) | {a.min_sigma_I_plus_GKF_inv:.6f} | "
        f"{'yes' if ok2 else 'NO'} |",
        f"| σmax E_pre ≤ σmin(I + T⁻¹) (3-2), E_pre at {a.off_nominal_rudder_deg:g}° rudder | "
        + ("holds over the whole grid" if s["robustness_3_2_holds_everywhere"] else
           bands_text(a.robust_bands))
        + " | see plot |",
        "",
        "## Poles",
        "",
        f"- regulator, eig(A − BG) (3-17): {_fmt_z(a.regulator_poles)}",
        f"- filter, eig(A − HC) (3-18): {_fmt_z(a.filter_poles)}",
        f"- closed loop stable: {'yes' if s['closed_loop_stable'] else 'NO'} "
        f"(max real part {s['max_closed_loop_pole_real']:+.4g})",
        f"- compensator, eig(A − BG − HC): {_fmt_z(a.compensator_poles)}",
        "",
        "## Linear closed-loop steps",
        "",
        "Settling here: within 2 % of the stepped output's step (the analysis's); the column "
        "2.5-settling is the requirement's, per output, in its band (the verdict above).",
        "",
        "| step | settling time, 2 % (s) | overshoot (%) | peak stern (°) | peak rudder (°) | "
        "peak stern rate (°/s) | peak rudder rate (°/s) | 2.5-settling (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    settle = next((r for r in v["requirements"] if r["id"] == "2.5-settling"), None)
    for case, st in a.steps.items():
        sett = ", ".join(f"{k} {x:.1f}" for k, x in st["settling_time_s"].items())
        over = ", ".join(f"{k} {x:.2f}" for k, x in st["overshoot_percent"].items())
        spec = "–" if settle is None else ", ".join(
            f"{x['output']} {'never' if x['value'] is None else format(x['value'], '.1f')}"
            f"{'' if x['passed'] else ' (fails)'}"
            for x in settle["detail"] if x.get("case") == case)
        lines.append(
            f"| {case} | {sett} | {over} | {st['peak_fin_deg']['stern']:.3f} | "
            f"{st['peak_fin_deg']['rudder']:.3f} | {st['peak_fin_rate_deg_s']['stern']:.3f} | "
            f"{st['peak_fin_rate_deg_s']['rudder']:.3f} | {spec} |")
    lines += ["", "Step sizes: " + "; ".join(
        f"{case}: " + ", ".join(f"{k} {x:+.4g}" for k, x in st["step"].items())
        for case, st in a.steps.items()) + " (SI).", "", "## Plots", ""]
    lines += [f"![{img}]({img})" for img in images]
    return "\n".join(lines) + "\n"


def write(d: Design, a: Analysis, out: Path, stem: str = "") -> list[str]:
    """Save the PNGs (prefixed by `stem`) into out; returns their file names."""
    names = []
    for key, fig in figures(d, a).items():
        fname = f"{stem}{key}.png"
        fig.savefig(out / fname, dpi=72)
        plt.close(fig)
        names.append(fname)
    return names

def write_design(out: Path, req: DesignRequest, vehicle_name: str | None,
                 reqs: RequirementSet | None = None) -> dict:
    """Design, analyse and write DIR/design.json, DIR/report.md and DIR/*.png; the summary with
    the verdict by requirement (`reqs`, default the thesis's)."""
    ensure_dir(out)
    vehicle = load(vehicle_name)
    d = run_design(vehicle, req)
    a = analyse(d)
    images = write(d, a, out)

    v = verdict(d, a, reqs)
    write_atomic(out / "design.json", json.dumps(d.artifact(), indent=1, allow_nan=False) + "\n")
    write_atomic(out / "report.md", markdown(d, a, images, v))
    return {**summary(d, a), **v}
