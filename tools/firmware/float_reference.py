"""A float64 copy of the firmware's discrete compensator, for fidelity comparisons.

Same realization, same order of operations and the same limiting logic as
`finhil.firmware_sim.compensator.Compensator`, in floating point and SI units (errors in the scaled
output units, fin commands in rad). It is the reference the fixed-point step is measured against.
"""

from __future__ import annotations

import numpy as np

from finhil.firmware_sim.compensator import Counters
from finhil.firmware_sim.image import FIN_ORDER, Image


class FloatCompensator:
    """float64 compensator + integrators with anti-windup and slew limits."""

    def __init__(self, image: Image, anti_windup: bool = True) -> None:
        ref = image.raw["float_reference"]
        self.Phi, self.Gamma, self.C, self.D = (np.array(ref[k], dtype=float)
                                                for k in ("Phi", "Gamma", "C", "D"))
        fins = image.raw["fins"]
        self.limit = np.array([fins[f]["max_deflection_rad"] for f in FIN_ORDER])
        self.slew = np.array([fins[f]["rate_limit_rad_s"] for f in FIN_ORDER]) / image.rate_hz
        self.trim = np.array([image.raw["design_point"]["trim_fins_rad"][f"{f}_rad"]
                              for f in FIN_ORDER])
        self.emax = np.array(image.emax, dtype=float) * 2.0 ** -image.qe
        self.anti_windup = anti_windup
        self.reset()

    def reset(self, cmd: np.ndarray | None = None) -> None:
        self.z = np.zeros(len(self.Phi))
        self.cmd = np.clip(self.trim.copy() if cmd is None else np.array(cmd, float),
                           -self.limit, self.limit)

    def step(self, e: np.ndarray) -> np.ndarray:
        """One period: scaled error in, absolute fin commands (rad) out."""
        e = np.clip(np.asarray(e, dtype=float), -self.emax, self.emax)
        delta = self.C @ self.z + self.D @ e
        if self.anti_windup:
            delta = np.clip(delta, -self.slew, self.slew)
            hold = ((delta > 0) & (self.cmd >= self.limit)) | ((delta < 0) &
                                                                (self.cmd <= -self.limit))
            delta[hold] = 0.0
            self.cmd = np.clip(self.cmd + delta, -self.limit, self.limit)
        else:
            self.cmd = self.cmd + delta
        self.z = self.Phi @ self.z + self.Gamma @ e
        return np.clip(self.cmd, -self.limit, self.limit)


class FloatEngine:
    """The float reference behind the firmware's engine interface (`Compensator`'s): error
    counts in, FIN_CMD counts out, so the same application and node can run it."""

    def __init__(self, image: Image) -> None:
        self.image = image
        self.f = FloatCompensator(image)
        self.counters = Counters()
        self._eq = 2.0 ** -image.qe
        self._out = 2.0 ** image.qout

    @property
    def cmd(self) -> list[int]:
        return [round(v * 2.0 ** self.image.qcmd) for v in self.f.cmd]

    def reset(self, cmd: list[int] | None = None) -> None:
        self.f.reset(None if cmd is None else np.array(cmd, float) * 2.0 ** -self.image.qcmd)

    def step(self, e0: int, e1: int) -> tuple[int, int]:
        out = self.f.step(np.array([e0 * self._eq, e1 * self._eq]))
        return round(float(out[0]) * self._out), round(float(out[1]) * self._out)
