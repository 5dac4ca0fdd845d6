"""The turn feedforward of the integer firmware (issue 31): fin offsets added to the
compensator's fin commands, read from a table over the speed log and the bearing rate.

A two-degree-of-freedom structure: the table (`tools.design.feedforward`) holds, per grid node
(measured speed × bearing rate, raw counts), each fin's held-trim angle minus the design point's,
in the integrators' Q(cmd). Each period the offset target is the bilinear lookup at the speed
log (SENS_SPEED.U) and the bearing rate — the operator's command (`source = "command"`, no new
feedback loop) or the rate gyro (`"measured"`) — using the schedule's integer kernels
(`schedule_axis.fraction` and `blend`: one rounding rule, round half up); the applied offset
moves toward it by at most the fin's slew over `slew_fraction` per period (the jump of a step
command spread at a fraction of the servo rate). The fin command sent is the integrator plus the
offset, held within the fin limit and rounded to Q(out); the integrators then carry only what
the trim does not know. An image without the block runs exactly as before.

Bounds: |offset| ≤ the fin limit (checked on load), so cmd + offset fits in 2^32 (int64 in C).
"""

from __future__ import annotations

from dataclasses import dataclass

from finhil.firmware_sim.fixed_point import round_shift
from finhil.firmware_sim.schedule_axis import Axis, blend, fraction

SOURCES = ("command", "measured")


@dataclass(frozen=True)
class FeedforwardTable:
    """The image's feedforward block, checked: the speed axis, per fin of FIN_ORDER its second
    axis (a DBC signal), whether it reads the operator's command (else the measured signal),
    its offsets at the grid nodes (speed-major, Q(cmd) counts), and the per-period slew."""

    speed: Axis
    axes: tuple[Axis, ...]
    source: tuple[str, ...]
    table: tuple[tuple[int, ...], ...]
    slew: tuple[int, ...]


def lookup(ff: FeedforwardTable, fin: int, speed: int, v: int) -> int:
    """A fin's offset target at the raw speed and second-axis counts: the bilinear blend of
    its cell's four nodes (clamped to the grid)."""
    ax = ff.axes[fin]
    i_s, fs = fraction(ff.speed, speed)
    i_r, fr = fraction(ax, v)
    nr = len(ax.breaks)
    j_s = min(i_s + 1, len(ff.speed.breaks) - 1)
    j_r = min(i_r + 1, nr - 1)
    t = ff.table[fin]
    return blend(t[i_s * nr + i_r], t[i_s * nr + j_r], t[j_s * nr + i_r], t[j_s * nr + j_r],
                 fs, fr)


class Feedforward:
    """The applied offsets of one run (zero at boot and in STANDBY; slewed toward the table)."""

    def __init__(self, ff: FeedforwardTable, cmd_limit: tuple[int, ...], qcmd: int,
                 qout: int) -> None:
        self.ff = ff
        self.lim = cmd_limit
        self.shift = qcmd - qout
        self.offset = [0] * len(ff.table)

    def reset(self) -> None:
        """No offset (STANDBY, a re-arm: the offsets build up again at their slew)."""
        self.offset = [0] * len(self.offset)

    def apply(self, cmd: list[int], speed: int, inputs: tuple[int, ...]) -> tuple[int, ...]:
        """This period's fin commands, Q(out): integrator plus slewed offset, limited; fin i's
        table is read at the speed and inputs[i] (raw counts of its axis)."""
        out = []
        for i, c in enumerate(cmd):
            target = lookup(self.ff, i, speed, inputs[i])
            d = target - self.offset[i]
            s = self.ff.slew[i]
            self.offset[i] += s if d > s else -s if d < -s else d
            v = c + self.offset[i]
            lim = self.lim[i]
            v = lim if v > lim else -lim if v < -lim else v
            out.append(round_shift(v, self.shift))
        return tuple(out)
