"""The regions picture (thesis Fig 5-12): one envelope per controller, speed through the water ×
bearing rate, each chosen point's robust (eq. 3-2) and performing regions outlined, the cover
shaded and the misses of `finhil compare`'s sweeps marked.

It reads what `finhil schedule` writes (`regions.json`) and, for the misses, what `finhil
compare` writes (`compare.json`'s sweep rows and goal), so the same drawing serves both
commands and `scripts/figures.py`.

Every grid node owns a cell (the box between the midpoints to its neighbours, the switching
box of the scheduled firmware). A region is a set of nodes, drawn as the outline of the union of
their cells, inset so that nested outlines stay apart: dashed for robust, solid for performing,
in the chosen point's colour. The robust outline is drawn within one grid step of its point (the
neighbours the performance test flies, so the whole region lies there; regions.json lists
every node each design is robust for, often far beyond). A region of the point's own cell
alone is that cell's border (no outline of its own). A cell is shaded green when the chosen
point whose box holds it covers it (its region, robust and performing, holds the node), hatched
red when not.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

#: the inset of an outline, in cells: robust outside, performing inside it; neighbouring
#: points (a checkerboard) alternate between two insets so that their outlines never coincide
ROBUST_INSET = (0.04, 0.11)
PERFORMS_INSET = (0.19, 0.27)
#: colours of neighbouring points differ: colour (i_r + 3·i_s) mod 7 of seven (Okabe–Ito)
PALETTE = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#7F7F00")
PX = 40  # mask pixels per cell: the outlines' resolution
COVERED, UNCOVERED = "#e5f5e0", "#fcbba1"
#: switch, interpolate: marker, colour and the offset from the run's command (°/s), so that a
#: run both miss shows both
MISS_STYLE = (("X", "#a50f15", -0.13), ("P", "#3f007d", 0.13))
TITLES = {"psi-zdot": "ψ̇–ż", "r-theta": "r–θ"}


def _edges(values: list[float]) -> np.ndarray:
    """Cell edges of an axis: midpoints between nodes, half a spacing beyond the end nodes."""
    v = np.asarray(values, dtype=float)
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _mask(cells: set[tuple[int, int]], shape: tuple[int, int]) -> np.ndarray:
    """The union of cells (speed index, rate index) at PX pixels per cell, padded by one cell."""
    ns, nr = shape
    m = np.zeros(((ns + 2) * PX, (nr + 2) * PX), dtype=bool)
    for a, b in cells:
        m[(a + 1) * PX:(a + 2) * PX, (b + 1) * PX:(b + 2) * PX] = True
    return m


def outline(ax, cells: set[tuple[int, int]], shape: tuple[int, int], speeds: list[float],
            rates: list[float], inset: float, **style) -> None:
    """The boundary of the union of `cells`, inset by `inset` cells, in data coordinates."""
    from scipy.ndimage import distance_transform_edt

    if not cells:
        return
    depth = distance_transform_edt(_mask(cells, shape)) / PX  # cells to the outside
    ns, nr = shape
    centers = [(np.arange((m + 2) * PX) + 0.5) / PX - 1.5 for m in (ns, nr)]
    es, er = _edges(speeds), _edges(rates)
    # index space (cell a spans a − ½ … a + ½) to data space, piecewise linear per cell
    ys = np.interp(centers[0], np.arange(ns + 1) - 0.5, es, left=np.nan, right=np.nan)
    xs = np.interp(centers[1], np.arange(nr + 1) - 0.5, er, left=np.nan, right=np.nan)
    keep_s, keep_r = ~np.isnan(ys), ~np.isnan(xs)
    ax.contour(xs[keep_r], ys[keep_s], depth[np.ix_(keep_s, keep_r)], levels=[inset], **style)


def draw_envelope(ax, regions: dict, runs: dict[str, list[dict]] | None = None) -> dict:
    """One controller's envelope on `ax`; `runs` maps a scheduled controller's label to its
    sweep rows (with `end_speed_kn` and `miss`), the misses drawn where the run ended.
    Returns the legend's handles by label."""
    import matplotlib.patches as mpatches
    from matplotlib.lines import Line2D

    speeds, rates = regions["grid"]["speeds_kn"], regions["grid"]["rates_deg_s"]
    shape = (len(speeds), len(rates))
    nodes = regions["nodes"]
    nr = shape[1]
    chosen = regions["chosen"]["points"]
    colour = {k: PALETTE[(k % nr + 3 * (k // nr)) % len(PALETTE)] for k in chosen}
    es, er = _edges(speeds), _edges(rates)
    covered = set(regions["chosen"]["covered"])
    for n in nodes:
        a, b = divmod(n["index"], nr)
        box = (er[b], es[a]), er[b + 1] - er[b], es[a + 1] - es[a]
        if n["index"] in covered:
            ax.add_patch(mpatches.Rectangle(*box, facecolor=COVERED, lw=0))
        else:
            ax.add_patch(mpatches.Rectangle(*box, facecolor=UNCOVERED, edgecolor="#cb181d",
                                            hatch="xx", lw=0))
    for e in es:
        ax.axhline(e, color="0.55", lw=0.6)
    for e in er:
        ax.axvline(e, color="0.55", lw=0.6)
    for k in chosen:
        n = nodes[k]
        a, b = divmod(k, nr)
        side = (a + b) % 2
        for ids, inset, ls, lw in ((n["robust"], ROBUST_INSET[side], (0, (3, 2)), 1.0),
                                   (n["performs"], PERFORMS_INSET[side], "solid", 2.2)):
            cells = _near(ids, a, b, nr)
            if cells != {(a, b)}:  # a region of its own cell alone is the cell's border
                outline(ax, cells, shape, speeds, rates, inset, colors=[colour[k]],
                        linestyles=[ls], linewidths=lw, alpha=0.6 if ls != "solid" else 1.0)
    reach = {n["index"]: n["reachable"] for n in nodes}
    for filled in (True, False):
        pts = [nodes[k] for k in chosen if reach[k] is filled]
        ax.scatter([p["rate_deg_s"] for p in pts], [p["speed_kn"] for p in pts], s=80,
                   marker="*", facecolors="k" if filled else "white", edgecolors="k",
                   linewidths=0.8, zorder=4)
    handles = {
        "chosen point": Line2D([], [], marker="*", color="k", ls="", ms=10),
        "chosen point, turn beyond the rudder": Line2D([], [], marker="*", mfc="white",
                                                       mec="k", ls="", ms=10),
        "robust region (3-2), within one step": Line2D([], [], color="0.2", ls="--", lw=1.3),
        "performing region (a cell's border: that cell alone)": Line2D([], [], color="0.2",
                                                                       ls="-", lw=2.2),
        "covered": mpatches.Patch(facecolor=COVERED),
        "not covered": mpatches.Patch(facecolor=UNCOVERED, edgecolor="#cb181d", hatch="xx"),
    }
    for (label, rows), (marker, col, dx) in zip((runs or {}).items(), MISS_STYLE,
                                                strict=False):
        miss = [r for r in rows if r["miss"]]
        ax.scatter([r["psidot_cmd_deg_s"] + dx for r in miss], [r["end_speed_kn"] for r in miss],
                   s=110, marker=marker, color=col, edgecolors="white", linewidths=0.8,
                   zorder=5)
        handles[f"sweep run missing the goal, {label} ({'left' if dx < 0 else 'right'} of "
                f"its command)"] = Line2D(
            [], [], marker=marker, ls="", ms=10, color=col, mec="white")
    ax.set_xlim(er[0], er[-1])
    ax.set_ylim(es[0], es[-1])
    ax.set_xticks(rates)
    ax.set_yticks(speeds)
    ax.set_xlabel("bearing rate (°/s; a run: its command)")
    ax.set_ylabel("speed through the water u (kn; a run: at its end)")
    return handles


def _near(ids: list[int], a: int, b: int, nr: int) -> set[tuple[int, int]]:
    """The cells of `ids` within one grid step of cell (a, b)."""
    return {divmod(g, nr) for g in ids if abs(g // nr - a) <= 1 and abs(g % nr - b) <= 1}


def sweep_runs(res: dict, controller: str) -> dict[str, list[dict]]:
    """From compare.json: the scheduled controllers of one kind, their sweep rows within the
    goal's range with `miss` set (the goal's misses, matched by speed and command)."""
    out = {}
    for mode in ("switch", "interpolate"):
        name = f"{controller}-scheduled-{mode}"
        if name not in res.get("sweep", {}):
            continue
        lo, hi = res.get("goal_range_deg_s", (-math.inf, math.inf))
        missed = {(m["speed_kn"], m["psidot_cmd_deg_s"]) for m in res["goal"][name]["misses"]}
        rows = [{"speed_kn": 30.0, **r} for r in res["sweep"][name]] + res["speed_sweep"][name]
        out[mode] = [{**r, "miss": (r["speed_kn"], r["psidot_cmd_deg_s"]) in missed}
                     for r in rows if lo <= r["psidot_cmd_deg_s"] <= hi and "end_speed_kn" in r]
    return out


def plot_envelopes(regions: list[dict], path: str | Path, res: dict | None = None,
                   note: str = "") -> None:
    """The picture: one envelope per controller's regions.json, side by side, the misses of
    `res` (compare.json) marked when given; one legend under them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(regions)
    fig, axes = plt.subplots(1, n, figsize=(7.2 * n, 6.6), squeeze=False, layout="constrained")
    handles: dict = {}
    for ax, reg in zip(axes.flat, regions, strict=True):
        ctl = reg["controller"]
        runs = sweep_runs(res, ctl) if res else None
        handles.update(draw_envelope(ax, reg, runs))
        c = reg["chosen"]
        title = (f"{TITLES.get(ctl, ctl)}: {len(c['points'])} chosen of {len(reg['nodes'])} "
                 f"nodes, {len(c['uncovered'])} not covered")
        if runs:
            title += "\nsweep runs missing the goal: " + ", ".join(
                f"{m} {sum(r['miss'] for r in rows)} of {len(rows)}" for m, rows in runs.items())
        ax.set_title(title, fontsize=11)
    fig.legend(list(handles.values()), list(handles), loc="outside lower center",
               ncol=3 if n > 1 else 2, fontsize=9, frameon=False)
    if note:
        fig.suptitle(note, fontsize=10)
    fig.savefig(path, dpi=100)
    plt.close(fig)
