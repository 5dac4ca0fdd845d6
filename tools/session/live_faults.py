"""Faults injected live over MAVLink: MAV_CMD_INJECT_FAILURE (420) mapped onto the bench's faults
(`plant.faults`), as PX4 and ArduPilot use it in their simulators.

Units (instance 0: all of the unit): SYSTEM_SERVO (102) → fins (1 stern, 2 sail, 3 rudder);
SENSOR_GYRO (0) → p, q, r, ψ̇; SENSOR_ACCEL (1, the attitude reference) → φ, θ; SENSOR_MAG (2)
→ ψ; SENSOR_BARO (3, the depth gauge is a pressure sensor) → depth, depth rate;
SENSOR_AIRSPEED (8, the speed log) → u, v, w. Types: OK clears; OFF, STUCK; GARBAGE (sensors);
WRONG: a fin jammed at param4 degrees, a sensor biased by param4 (its display unit) or, with
param4 0, noisy with σ param5; SLOW: a fin's rate limit × param4 (default 0.25); DELAYED: the
sensor's frame delayed by param4 periods (default 5). docs/faults.md has the tables.

A firmware reset live: MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (246) with param1 = 1 (reboot the
autopilot), under the same enable. Frame and bus faults have no FAILURE_UNIT: scenario only.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from finhil.plant.faults import CHANNEL_FRAME, Fault, FaultError, FaultSet, make_fault

SERVO, GYRO, ACCEL, MAG, BARO, AIRSPEED = 102, 0, 1, 2, 3, 8
UNIT_TARGETS = {
    SERVO: ("fin.stern", "fin.sail", "fin.rudder"),
    GYRO: ("sensor.p", "sensor.q", "sensor.r", "sensor.psidot"),
    ACCEL: ("sensor.phi", "sensor.theta"),
    MAG: ("sensor.psi",),
    BARO: ("sensor.depth", "sensor.depth_rate"),
    AIRSPEED: ("sensor.u", "sensor.v", "sensor.w"),
}
OK, OFF, STUCK, GARBAGE, WRONG, SLOW, DELAYED = 0, 1, 2, 3, 4, 5, 6


class LiveFaults:
    """The injector the operator link calls: MAVLink numbers in, faults on the plant's
    `FaultSet` from the current period on."""

    def __init__(self, faults: FaultSet, tick: Callable[[], int], frames: tuple[str, ...]
                 ) -> None:
        self.faults = faults
        self.tick = tick  # the current control period (the plant's)
        self.frames = frames

    def targets(self, unit: int, instance: int) -> tuple[str, ...]:
        """The finhil targets of a FAILURE_UNIT instance (0: all of the unit)."""
        names = UNIT_TARGETS.get(unit)
        if names is None:
            raise FaultError(f"failure unit {unit} is not one this vehicle has")
        if instance == 0:
            return names
        if not 1 <= instance <= len(names):
            raise FaultError(f"failure unit {unit} has instances 0…{len(names)}")
        return (names[instance - 1],)

    def inject(self, unit: float, type_: float, instance: float, p4: float = 0.0,
               p5: float = 0.0) -> str:
        """Inject (or clear, FAILURE_TYPE_OK) a failure; returns what was done, for
        STATUSTEXT. FaultError: a unit, type or value this vehicle does not take."""
        for v in (unit, type_, instance):
            if not math.isfinite(v) or v != int(v):
                raise FaultError("failure unit, type and instance must be whole numbers")
        if not (math.isfinite(p4) and math.isfinite(p5)):
            raise FaultError("failure parameters must be finite")
        unit, type_, instance = int(unit), int(type_), int(instance)
        tick = self.tick()
        targets = self.targets(unit, instance)
        if type_ == OK:
            n = sum(self.faults.clear(t, tick) for t in targets)
            return f"failure cleared on {', '.join(targets)} ({n} open)"
        made: list[Fault] = []
        for t in targets:
            made.append(self._fault(t, type_, tick, p4, p5))
        for f in made:
            self.faults.inject(f)
        return "failure injected: " + "; ".join(f.target + " " + f.type for f in made)

    def reset_firmware(self) -> str:
        """The fin controller reset on purpose (NMT reset-node at the next period)."""
        tick = self.tick() + 1
        self.faults.inject(make_fault("firmware", "reset", tick, None, None, frames=self.frames,
                                      where="MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN",
                                      source="mavlink"))
        return "fin controller reset on purpose"

    def _fault(self, target: str, type_: int, tick: int, p4: float, p5: float) -> Fault:
        where = f"MAV_CMD_INJECT_FAILURE on {target}"
        fin = target.startswith("fin.")
        kw = {"frames": self.frames, "where": where, "source": "mavlink"}
        if type_ in (OFF, STUCK):
            return make_fault(target, "off" if type_ == OFF else "stuck", tick, None, None, **kw)
        if type_ == GARBAGE and not fin:
            return make_fault(target, "garbage", tick, None, None, **kw)
        if type_ == WRONG:
            if fin:
                return make_fault(target, "jammed", tick, None, p4, **kw)
            if p4 == 0.0 and p5 > 0.0:
                return make_fault(target, "noise", tick, None, p5, **kw)
            return make_fault(target, "bias", tick, None, p4, **kw)
        if type_ == SLOW and fin:
            return make_fault(target, "slow", tick, None, p4 or 0.25, **kw)
        if type_ == DELAYED and not fin:
            frame = CHANNEL_FRAME[target.split(".", 1)[1]]
            return make_fault(f"frame.{frame}", "delay", tick, None, p4 or 5, **kw)
        raise FaultError(f"failure type {type_} does not apply to {target}")


