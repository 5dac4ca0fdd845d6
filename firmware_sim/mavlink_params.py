"""The operator link's parameters (the PARAM protocol): each with a MAVLink type, a range and a
unit; the link's own (joystick scaling, envelope, failsafe timeouts) and the fin controller's,
which the command computer forwards as OP_PARAM frames."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.defaults import PSI_ZDOT, R_THETA
from finhil.firmware_sim.app import OP_PARAMS

# own schedules pass unclipped (Appendix C-1: ż 10 ft/s = 3.048 m/s; Table 5-1: θ 5°).
LIM_DEPTH_DEFAULT = {PSI_ZDOT: 3.6, R_THETA: 6.0}  # m/s, deg
LIM_RATE_MAX = 3.0  # deg/s: the bearing-rate envelope's widest (Fig 5-6's largest with margin)
DEPTH_UNIT = {PSI_ZDOT: "m/s", R_THETA: "deg"}
# the fin controller's parameters the link forwards: their ranges are the wire's (OP_PARAM)
FW_RANGE = {name: (lo, hi) for name, lo, hi in OP_PARAMS.values()}


@dataclass
class LinkParams:
    """The operator-side parameters (SI inside; the PARAM protocol shows the units in names)."""

    js_rate_fs_deg_s: float = 3.0  # MANUAL_CONTROL r = ±1000 ↔ ±this bearing rate
    js_depth_fs: float = 3.0  # z = 0/1000 ↔ ±this depth rate (m/s), or pitch (deg) for r-theta
    js_deadzone: float = 0.05  # fraction of full deflection ignored around neutral
    lim_rate_deg_s: float = 3.0  # envelope of the bearing-rate command
    # envelope of the depth-rate (m/s) or pitch (deg) command (the vehicle sets it by its
    # controller)
    lim_depth: float = LIM_DEPTH_DEFAULT[PSI_ZDOT]
    pilot_timeout_s: float = 3.0  # pilot-input failsafe (ArduSub FS_PILOT_TIMEOUT)
    gcs_timeout_s: float = 5.0  # ground-station failsafe (ArduSub FS_GCS_TIMEOUT)

    @property
    def op_timeout_s(self) -> float:
        """The pilot-input timeout under its former name (FS_OP_TMO_S)."""
        return self.pilot_timeout_s


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its MAVLink type, range (inclusive) and unit; `get` reads it in the
    unit, `put` sets it from a checked value."""

    name: str
    ptype: int  # MAV_PARAM_TYPE_REAL32 or _INT32 (C-cast encoding, as ArduPilot)
    lo: float
    hi: float
    unit: str
    get: Callable[[], float]
    put: Callable[[float], None]
    doc: str = ""
    step: float | None = None  # held as a whole number of these (periods, wire counts)

    @property
    def integer(self) -> bool:
        return self.ptype != mav.MAV_PARAM_TYPE_REAL32

    def representable(self, value: float) -> float:
        """What setting `value` (already checked against the range) puts in force: a whole
        number of `step`s, rounded to nearest and moved inward to the nearest one inside the
        range (0.5° of FS_FOLLOW_DEG is 71.5 counts: 72, 0.5035°, not 71, 0.4966°); a REAL32
        value as the float32 PARAM_VALUE carries, inside the range; an integer as it is."""
        if self.step is not None:
            lo_n = math.ceil(self.lo / self.step - 1e-9)  # (0.1 s / 0.1 s is 1.0000000000000002)
            hi_n = math.floor(self.hi / self.step + 1e-9)
            return max(lo_n, min(hi_n, round(value / self.step))) * self.step
        if self.integer:
            return value
        return f32_inside(value, self.lo, self.hi)


def _f32(x: float) -> float:
    """x as float32 would carry it (a range edge the wire can hold exactly)."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _f32_next(v: float, up: bool) -> float:
    """The float32 next to the float32 v, upward or downward (by its bit pattern)."""
    bits = struct.unpack("<i", struct.pack("<f", v))[0]
    if v == 0.0:
        return _f32(math.copysign(2.0**-149, 1.0 if up else -1.0))
    bits += 1 if (up == (v > 0)) else -1
    return struct.unpack("<f", struct.pack("<i", bits))[0]


def f32_inside(x: float, lo: float, hi: float) -> float:
    """The float32 nearest x that lies inside [lo, hi]: PARAM_VALUE carries float32, so what
    is stored is what a ground station reads back, never a hair beyond a documented edge."""
    v = _f32(min(max(x, lo), hi))
    if v < lo:
        v = _f32_next(v, up=True)
    elif v > hi:
        v = _f32_next(v, up=False)
    return v


class ParamTable:
    """The PARAM protocol of `mavlink_link.MavlinkVehicle` (a mixin: its counts, connection,
    command computer and `_text`)."""

    def _param_specs(self) -> dict[str, ParamSpec]:
        """Every parameter with its type, range and unit (ArduSub's names where it has one)."""
        a, lp, hz = self.cc.params, self.p, self.rate_hz
        i32, f32 = mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_REAL32
        depth_max = LIM_DEPTH_DEFAULT.get(self.controller, LinkParams.lim_depth)
        depth_unit = DEPTH_UNIT.get(self.controller, "m/s")
        lsb = self._fin_lsb or 1.0

        cc = self.cc
        period_s = 1.0 / hz
        fin_deg = math.degrees(lsb)  # one FIN_STATUS count, in degrees

        def put_pilot(v: float) -> None:
            cc.pilot_timeout = round(v / period_s)
            lp.pilot_timeout_s = cc.pilot_timeout * period_s

        def put_gcs(v: float) -> None:
            cc.gcs_timeout = round(v / period_s)
            lp.gcs_timeout_s = cc.gcs_timeout * period_s

        def put_fw(name: str) -> Callable[[float], None]:
            return lambda v: cc.set_fw_param(name, int(v))

        def put_lp(attr: str) -> Callable[[float], None]:
            return lambda v: setattr(lp, attr, v)

        # a timeout is a whole number of control periods (`step`): it reads back the periods
        # in force, in seconds
        specs = [
            ParamSpec("FS_PILOT_TIMEOUT", f32, 0.1, 3.0, "s", lambda: cc.pilot_timeout * period_s,
                      put_pilot, "no MANUAL_CONTROL, setpoint or RC override: hold",
                      step=period_s),
            ParamSpec("FS_GCS_TIMEOUT", f32, 1.0, 30.0, "s", lambda: cc.gcs_timeout * period_s,
                      put_gcs, "no ground-station heartbeat: hold", step=period_s),
            ParamSpec("FS_SENS_TMO", i32, *FW_RANGE["sensor_timeout"], "periods",
                      lambda: a.sensor_timeout, put_fw("sensor_timeout"),
                      "sensor frames stale: FAILSAFE"),
            ParamSpec("FS_HOLD", i32, *FW_RANGE["failsafe_hold"], "periods",
                      lambda: a.failsafe_hold, put_fw("failsafe_hold"),
                      "FAILSAFE holds the last good fins this long, then trim"),
            ParamSpec("FS_FOLLOW_N", i32, *FW_RANGE["follow_periods"], "periods",
                      lambda: a.follow_periods, put_fw("follow_periods"),
                      "a fin off its command this long: fault"),
            # FIN_STATUS counts on the wire (2^-13 rad each): it reads back the count in force,
            # in degrees
            ParamSpec("FS_FOLLOW_DEG", f32, 0.5, 30.0, "deg",
                      lambda: (a.follow_tolerance_counts or 0) * fin_deg,
                      lambda v: cc.set_fw_param("follow_tolerance_counts", round(v / fin_deg)),
                      "the gap that counts as not following", step=fin_deg),
            ParamSpec("JS_RATE_FS", f32, 0.1, LIM_RATE_MAX, "deg/s",
                      lambda: lp.js_rate_fs_deg_s, put_lp("js_rate_fs_deg_s"),
                      "full joystick/RC yaw deflection"),
            ParamSpec("JS_DEPTH_FS", f32, 0.1, depth_max, depth_unit, lambda: lp.js_depth_fs,
                      put_lp("js_depth_fs"), "full joystick/RC throttle deflection"),
            ParamSpec("JS_DEADZONE", f32, 0.0, 0.5, "fraction", lambda: lp.js_deadzone,
                      put_lp("js_deadzone"), "ignored around neutral"),
            ParamSpec("LIM_RATE", f32, 0.1, LIM_RATE_MAX, "deg/s", lambda: lp.lim_rate_deg_s,
                      put_lp("lim_rate_deg_s"), "bearing-rate envelope (can only be narrowed)"),
            ParamSpec("LIM_DEPTH", f32, 0.1, depth_max, depth_unit, lambda: lp.lim_depth,
                      put_lp("lim_depth"),
                      "depth-rate (pitch for r-theta) envelope (can only be narrowed)"),
            ParamSpec("SYS_FAILURE_EN", i32, 0, 1, "0/1", lambda: int(self.failure_injection),
                      lambda v: setattr(self, "failure_injection", bool(v)),
                      "1: MAV_CMD_INJECT_FAILURE takes effect (a bench; never on a boat)"),
        ]
        return {sp.name: sp for sp in specs}

    def param_specs(self) -> dict[str, ParamSpec]:
        return dict(self._specs)

    def params(self) -> dict[str, float]:
        """Every parameter by its MAVLink name (≤ 16 characters), in the units of the name."""
        return {n: float(sp.get()) for n, sp in self._specs.items()}

    def check_param(self, name: str, value: float,
                    ptype: int | None = None) -> str | None:
        """Why a value cannot be set (a PARAM_REJECTIONS key), or None when it can."""
        sp = self._specs.get(name)
        if sp is None:
            return "param_unknown"
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            return "param_non_finite"
        # its own type, or REAL32: "a number", what MAVProxy and pymavlink send for any
        # parameter of an ArduPilot vehicle (which takes the value by C cast whatever the type)
        if ptype is not None and ptype not in (sp.ptype, mav.MAV_PARAM_TYPE_REAL32):
            return "param_wrong_type"
        if sp.integer and value != math.floor(value):
            return "param_wrong_type"
        if not min(sp.lo, _f32(sp.lo)) <= value <= max(sp.hi, _f32(sp.hi)):
            return "param_out_of_range"
        if name == "SYS_FAILURE_EN" and value and self.injector is None:
            return "param_unavailable"  # no plant in reach: it stays 0, and says why
        return None

    def set_param(self, name: str, value: float, ptype: int | None = None) -> bool:
        """Set one parameter; False (and counted by reason) for an unknown name, a value of the
        wrong type, out of range or not finite."""
        why = self.check_param(name, value, ptype)
        if why is not None:
            self.counts[why] += 1
            return False
        sp = self._specs[name]
        sp.put(sp.representable(float(value)))
        return True

    def _on_param_request_list(self, m) -> None:
        names = list(self._specs)
        for i, n in enumerate(names):
            self._param_value(n, i, len(names))

    def _on_param_request_read(self, m) -> None:
        names = list(self._specs)
        name = m.param_id if m.param_index < 0 else (
            names[m.param_index] if m.param_index < len(names) else "")
        if name in names:
            self._param_value(name, names.index(name), len(names))
        else:
            self.counts["param_unknown"] += 1

    def _on_param_set(self, m) -> None:
        names = list(self._specs)
        why = self.check_param(m.param_id, m.param_value, m.param_type)
        if not self.set_param(m.param_id, m.param_value, m.param_type):
            self.counts["param_rejected"] += 1
            self._text(mav.MAV_SEVERITY_WARNING,
                       f"param {m.param_id} rejected: {self._refusal(m.param_id, why)}")
            if m.param_id not in self._specs:
                return  # nothing to show: the ground station learns from its timeout
        # PARAM_VALUE with the value now in force: the new one, or the unchanged one
        self._param_value(m.param_id, names.index(m.param_id), len(names))

    def _refusal(self, name: str, why: str | None) -> str:
        """A PARAM_SET refusal in words (its STATUSTEXT)."""
        sp = self._specs.get(name)
        if sp is None:
            return "no such parameter"
        return {"param_out_of_range": f"outside {sp.lo:g}...{sp.hi:g} {sp.unit}",
                "param_wrong_type": "it takes " + ("a whole number" if sp.integer
                                                    else "a number"),
                "param_non_finite": "not a finite number",
                "param_unavailable": "no plant in reach of this link to put failures on",
                }.get(why or "", "refused")

    def _param_value(self, name: str, index: int, count: int) -> None:
        sp = self._specs[name]
        self.tx.param_value_send(name.encode(), float(sp.get()), sp.ptype, count, index)
