"""The gain set in use as the bus shows it: FW_SCHED (bus/finhil.dbc), which a firmware running
a scheduled image sends once per step (`firmware_sim.schedule.ScheduledCompensator.report`).
Its blend weights, and a run's account of the sets from can.log (summary.json's
`firmware.gain_schedule`): the switches and the time in each set (switch), or in each grid
cell (interpolate, named by its lowest corner set)."""

from __future__ import annotations

import itertools
from collections import Counter
from pathlib import Path

from finhil.bus.codec import layouts, unpack

MESSAGE = "FW_SCHED"
MODES = ("switch", "interpolate")


def weights(speed_frac: float, rate_frac: float) -> tuple[float, float, float, float]:
    """The blend's corner weights at the cell fractions (0…1), in FW_SCHED.SpeedFrac's order:
    the set named, the next rate breakpoint's, the next speed breakpoint's, both next."""
    s, r = speed_frac, rate_frac
    return (1 - s) * (1 - r), (1 - s) * r, s * (1 - r), s * r


def from_log(log: Path, period_s: float) -> dict | None:
    """The run's gain schedule from a can.log's FW_SCHED frames (one per step), or None when
    it has none (a single design)."""
    lay = layouts()[MESSAGE]
    prefix = f"{lay.frame_id:03X}#"
    rows = []
    for line in log.read_text().splitlines():
        cols = line.split()
        if len(cols) >= 3 and cols[2].startswith(prefix):
            rows.append(unpack(lay, bytes.fromhex(cols[2][len(prefix):])))
    if not rows:
        return None
    mode = MODES[rows[-1]["Mode"]]
    sets = [r["Set"] for r in rows]
    held = Counter(sets)
    changes = sum(a != b for a, b in itertools.pairwise(sets))
    key = "time_in_set_s" if mode == "switch" else "time_in_cell_s"
    return {"mode": mode, "steps": len(rows),
            "switches" if mode == "switch" else "cell_changes": changes,
            key: {str(k): round(held[k] * period_s, 9) for k in sorted(held)},
            "final_set": sets[-1]}
