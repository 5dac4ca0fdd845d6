"""The turn feedforward of the integer firmware (issue 31): fin offsets added to the
compensator's fin commands, read from a table over the speed log and the bearing rate.

A two-degree-of-freedom structure: the table (`tools.design.feedforward`) holds, per grid node
(measured speed × bearing rate, raw counts), each fin's held-trim angle minus the design point's,
in the integrators' Q(cmd). Each period the offset target is the bilinear lookup at the speed
log (SENS_SPEED.U) and the bearing rate — the operator's command (`source = "command"`, no new
feedback loop) or the rate gyro (`"measured"`) — using the schedule's integer kernels
(`schedule.fraction`, `schedule.blend`: one rounding rule, round half up); the applied offset
moves toward it by at most the fin's slew over `slew_fraction` per period (the jump of a step
command spread at a fraction of the servo rate). The fin command sent is the integrator plus the
offset, held within the fin limit and rounded to Q(out); the integrators then carry only what
the trim does not know. An image without the block runs exactly as before.

Bounds: |offset| ≤ the fin limit (checked on load), so cmd + offset fits in 2^32 (int64 in C).
"""

from __future__ import annotations

from dataclasses import dataclass

from finhil.firmware_sim.fixed_point import round_shift
from finhil.firmware_sim.schedule import Axis, blend, fraction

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


def from_block(node, img, path: str, error: type[Exception]) -> FeedforwardTable:
    """The image's `feedforward` block checked against the image (`firmware_sim.image` calls
    this): axes on DBC signals with their reciprocals, a commanded axis only on the first
    output's signal, one offset per node and fin within the fin's limit, a slew fraction;
    `error` is raised with the reason."""
    from finhil.firmware_sim.image import FIN_ORDER, _axis, _int_vector

    if not isinstance(node, dict):
        raise error(f"{path}: feedforward must be an object")
    unknown = set(node) - {"speed", *FIN_ORDER, "slew_fraction", "note"}
    if unknown:
        raise error(f"{path}: feedforward has unknown key(s) {', '.join(sorted(unknown))}")
    speed = _axis(node.get("speed"), "speed", img, path, "feedforward")
    first = img.outputs[0]
    axes, sources, tables = [], [], []
    for f, lim in zip(FIN_ORDER, img.cmd_limit, strict=True):
        fn = node.get(f)
        if not isinstance(fn, dict):
            raise error(f"{path}: feedforward.{f} must be an object")
        ax = _axis(fn.get("axis"), f"{f}.axis", img, path, "feedforward")
        src = fn.get("source")
        if src not in SOURCES:
            raise error(f"{path}: feedforward.{f}.source must be one of {', '.join(SOURCES)}")
        if src == "command" and (ax.message, ax.signal) != (first.message, first.signal):
            raise error(f"{path}: feedforward.{f} reads the command: its axis must be the "
                        f"first output's signal {first.message}.{first.signal}")
        n = len(speed.breaks) * len(ax.breaks)
        tables.append(_int_vector(fn.get("counts"), n, f"feedforward.{f}.counts", path, -lim,
                                  lim))
        axes.append(ax)
        sources.append(src)
    frac = _int_vector([node.get("slew_fraction")], 1, "feedforward.slew_fraction", path, 1,
                       1024)[0]
    return FeedforwardTable(speed, tuple(axes), tuple(sources), tuple(tables),
                            tuple(max(1, s // frac) for s in img.slew))
