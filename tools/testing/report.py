"""The HIL tests' report: `report.md` under --finhil-out, a section per test with its
measurements, and for each failed one a plot (PNG) of the signals around the time it was taken.
"""

from __future__ import annotations

import re
from pathlib import Path

from finhil.tools.output import write_atomic

PLOT_SIGNALS = ("psidot", "zdot", "depth", "stern_rad", "rudder_rad", "fw_state")
WINDOW_S = 120.0  # the plot's span before the measurement's time (at most)


def plot_around(hil, t_s: float, path: Path) -> Path | None:
    """The recorded signals over the WINDOW_S before `t_s` (one panel each); None when the
    run recorded nothing."""
    # deferred: matplotlib, only when the report is drawn (the Agg backend chosen before pyplot)
    import matplotlib

    matplotlib.use("Agg")
    # deferred: pyplot after the backend is chosen (matplotlib deferred above)
    import matplotlib.pyplot as plt

    if hil._plant is None or hil._plant.rec is None or not hil._plant.rec.t:
        return None
    fig, axes = plt.subplots(len(PLOT_SIGNALS), 1, figsize=(8, 1.6 * len(PLOT_SIGNALS)),
                             sharex=True)
    for ax, name in zip(axes, PLOT_SIGNALS, strict=True):
        t, y = hil.series(name)
        keep = (t >= t_s - WINDOW_S) & (t <= t_s + 1e-9)
        ax.plot(t[keep], y[keep], lw=1)
        ax.axvline(t_s, color="r", lw=0.8)
        ax.set_ylabel(name, fontsize=8)
        ax.grid(True, lw=0.3)
    axes[-1].set_xlabel("simulated time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def write_report(root: Path, entries: list) -> Path:
    """report.md: per test (nodeid, Hil, passed, failure text) its tier, run folder and
    measurements; a plot per failed measurement."""
    root.mkdir(parents=True, exist_ok=True)
    for old in root.glob("*.png"):  # an earlier session's plots: this report's only
        old.unlink()
    lines = ["# HIL test report", ""]
    passed = sum(1 for e in entries if e[2])
    lines += [f"{passed} of {len(entries)} tests passed.", ""]
    for nodeid, hil, ok, text in entries:
        lines += [f"## {nodeid}: {'passed' if ok else 'FAILED'}", "",
                  f"tier `{hil.tier}`, run folder `{hil.out}`", ""]
        if hil.records:
            lines += ["| measurement | value | unit | limit | verdict |", "|---|---|---|---|---|"]
            for m in hil.records:
                v = "none" if m.value is None else (f"{m.value:.6g}" if isinstance(
                    m.value, float) else str(m.value))
                lines.append(f"| {m.name} | {v} | {m.unit} | {m.limit} | "
                             f"{'passed' if m.passed else 'FAILED'} |")
            lines.append("")
        if not ok and text:
            last = [ln for ln in text.splitlines() if ln.startswith("E ")][-3:]
            if last:
                lines += ["```", *last, "```", ""]
        for i, m in enumerate(m for m in hil.records if not m.passed):
            stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{hil.out.name}-{i}-{m.name}")
            png = plot_around(hil, m.t_s, root / f"{stem}.png")
            if png is not None:
                lines += [f"![{m.name} at t = {m.t_s:g} s]({png.name})", ""]
    path = root / "report.md"
    write_atomic(path, "\n".join(lines) + "\n")
    return path
