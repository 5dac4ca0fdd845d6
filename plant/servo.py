"""Fin servos as the truth model: second order, rate limited, deflection limited, and a
command-timeout behaviour (thesis 4.1: ωd 1.37 rad/s stern planes, 1.09 rad/s rudder, ζ = 0.9;
rate limits 6 and 7 °/s; all from the vehicle file).

    δ̈ = ωn² (δc − δ) − 2 ζ ωn δ̇,  |δ̇| ≤ rate limit,  |δ| ≤ deflection limit

integrated by semi-implicit Euler on sub-steps of a twentieth of a 0.1 s period (ωn·h ≈ 0.007;
the step response's error against the exact solution is below 0.5 % of the step — tested). At
the deflection limit the rate toward the limit is zeroed.

Faults on purpose (`plant.faults`, set by the plant node as `fault = (type, value)`): `off` —
unpowered, the fin trails to 0 in the flow and takes no command; `stuck` — it stays where it is;
`slow` — the rate limit times `value`; `jammed` — it drives to `value` (rad) and stays. The
position sensor lives on: FIN_STATUS reports the angle as it is.
"""

from __future__ import annotations

from dataclasses import dataclass

from finhil.plant import kernel
from finhil.plant.vehicle import Fin

TIMEOUT_BEHAVIOURS = ("hold-then-trim", "hold-then-centre", "hold")


@dataclass
class ServoFlags:
    """What FIN_STATUS reports for one fin over the last period."""

    rate_limited: bool = False
    position_limited: bool = False
    timeout: bool = False


class FinServo:
    """One fin: commanded angle in, actual angle out, with the limits of the vehicle file."""

    def __init__(self, fin: Fin, angle: float, trim: float, timeout_s: float = 0.5,
                 hold_s: float = 2.0, behaviour: str = "hold-then-trim") -> None:
        if behaviour not in TIMEOUT_BEHAVIOURS:
            raise ValueError(f"unknown timeout behaviour {behaviour!r} "
                             f"(known: {', '.join(TIMEOUT_BEHAVIOURS)})")
        self.fin = fin
        self.angle = angle
        self.rate = 0.0
        self.command = angle
        self.trim = trim
        self.timeout_s = timeout_s
        self.hold_s = hold_s
        self.behaviour = behaviour
        self.since_command = 0.0
        self.flags = ServoFlags()
        self.fault: tuple[str, float] | None = None  # (type, value) of an injected fault

    def command_received(self, angle: float) -> None:
        """A valid FIN_CMD arrived: follow it (clamped to the deflection limit)."""
        lim = self.fin.max_deflection_rad
        self.command = min(max(angle, -lim), lim)
        self.since_command = 0.0

    def advance(self, dt: float, substeps: int = 20) -> float:
        """Move for dt seconds; returns the mean angle over the interval (for the plant)."""
        self.since_command += dt
        timed_out = self.since_command > self.timeout_s
        target = self.command
        if timed_out and self.behaviour != "hold" and self.since_command > self.timeout_s + (
                self.hold_s):
            target = self.trim if self.behaviour == "hold-then-trim" else 0.0
        wn, z = self.fin.natural_frequency_rad_s, self.fin.damping_ratio
        rmax, lim = self.fin.rate_limit_rad_s, self.fin.max_deflection_rad
        h = dt / substeps
        if self.fault is not None:
            kind, value = self.fault
            if kind == "stuck":
                self.rate = 0.0
                self.flags = ServoFlags(timeout=timed_out)
                return self.angle
            if kind == "off":
                target = 0.0
            elif kind == "jammed":
                target = min(max(value, -lim), lim)
            elif kind == "slow":
                rmax *= value
        a, r, total, rate_limited, pos_limited = _substeps()(self.angle, self.rate, target, wn,
                                                             z, rmax, lim, h, substeps)
        flags = ServoFlags(rate_limited, pos_limited, timed_out)
        self.angle, self.rate = a, r
        self.flags = flags
        return total / substeps


def substeps_reference(a: float, r: float, target: float, wn: float, z: float, rmax: float,
                       lim: float, h: float, substeps: int) -> tuple[float, float, float, bool,
                                                                    bool]:
    """The servo's sub-steps (the reference; `finhil.plant.kernel` compiles the same): angle,
    rate, the sum of the angles, and whether the rate and the position limits acted."""
    total = 0.0
    rate_limited = pos_limited = False
    for _ in range(substeps):
        r += h * (wn * wn * (target - a) - 2.0 * z * wn * r)
        if r > rmax:
            r, rate_limited = rmax, True
        elif r < -rmax:
            r, rate_limited = -rmax, True
        a += h * r
        if a >= lim:
            a, r, pos_limited = lim, min(r, 0.0), True
        elif a <= -lim:
            a, r, pos_limited = -lim, max(r, 0.0), True
        total += a
    return a, r, total, rate_limited, pos_limited


_SUBSTEPS = []


def _substeps():
    """The sub-step function in use: the compiled kernel's, else the reference."""
    if not _SUBSTEPS:
        nb = kernel.compiled()
        _SUBSTEPS.append(nb.servo if nb is not None else substeps_reference)
    return _SUBSTEPS[0]
