"""Faults on purpose: what can break, when, and for how long (the bench's side of a fault).

A fault has a target and a type (docs/faults.md has the table, with the firmware's reactions):
`fin.<fin>` off, stuck, slow (value: rate-limit factor), jammed (value: angle, deg);
`sensor.<channel>` off (its frame goes silent), stuck, garbage, bias and noise (value in the
channel's display unit: deg, deg/s, m, m/s); `frame.<NAME>` drop, delay (value: periods),
corrupt; `bus` off; `firmware` reset (an NMT reset-node command).

It starts at `t_s` (simulated) and lasts `duration_s`, or until a later `clear` of the same
target, or to the end of the run. The plant node applies the active faults every period; the
operator link can add and clear faults live (MAV_CMD_INJECT_FAILURE, when enabled).
Everything here is data and validation; the effects live where they act (servo, sensors, the
time master's port, the firmware node).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from finhil.plant.sensors import CHANNELS
from finhil.plant.vehicle import FIN_NAMES

FIN_TYPES = ("off", "stuck", "slow", "jammed")
SENSOR_TYPES = ("off", "stuck", "garbage", "bias", "noise")
FRAME_TYPES = ("drop", "delay", "corrupt")
MAX_DELAY_PERIODS = 1000
MAX_JAM_DEG = 90.0
# a channel's display unit → SI factor (what `value` is given in, for bias and noise)
CHANNEL_UNITS = {"p": ("deg/s", math.pi / 180), "q": ("deg/s", math.pi / 180),
                 "r": ("deg/s", math.pi / 180), "psidot": ("deg/s", math.pi / 180),
                 "phi": ("deg", math.pi / 180), "theta": ("deg", math.pi / 180),
                 "psi": ("deg", math.pi / 180), "depth": ("m", 1.0), "depth_rate": ("m/s", 1.0),
                 "u": ("m/s", 1.0), "v": ("m/s", 1.0), "w": ("m/s", 1.0)}
# the frame that carries each channel (a sensor that goes off silences its frame)
CHANNEL_FRAME = {"p": "SENS_RATES", "q": "SENS_RATES", "r": "SENS_RATES",
                 "phi": "SENS_ATTITUDE", "theta": "SENS_ATTITUDE", "psi": "SENS_ATTITUDE",
                 "depth": "SENS_DEPTH", "depth_rate": "SENS_DEPTH", "psidot": "SENS_DEPTH",
                 "u": "SENS_SPEED", "v": "SENS_SPEED", "w": "SENS_SPEED"}
MAX_BIAS = {"deg/s": 30.0, "deg": 180.0, "m": 1000.0, "m/s": 30.0}  # |value| in display units


class FaultError(ValueError):
    """A fault that cannot be scheduled; the message names what is wrong."""


@dataclass(frozen=True)
class Fault:
    """One fault: target and type, from tick `start` to tick `end` (exclusive; None: until
    cleared or the end), and its value in SI (angle rad, factor, bias/σ SI, periods)."""

    target: str
    type: str
    start: int
    end: int | None = None
    value: float = 0.0
    source: str = "scenario"  # or "mavlink"

    @property
    def kind(self) -> str:
        """`fin`, `sensor`, `frame`, `bus` or `firmware`."""
        return self.target.split(".", 1)[0]

    @property
    def name(self) -> str:
        """The part after the dot: the fin, channel or frame."""
        return self.target.split(".", 1)[1] if "." in self.target else ""

    def active(self, tick: int) -> bool:
        return self.start <= tick and (self.end is None or tick < self.end)

    def describe(self, period_s: float) -> str:
        """One line for events and the summary."""
        v = ""
        if self.type == "slow":
            v = f" ×{self.value:g}"
        elif self.type == "jammed":
            v = f" at {math.degrees(self.value):g}°"
        elif self.type in ("bias", "noise"):
            unit, k = CHANNEL_UNITS[self.name]
            v = (f" {self.value / k:+g} {unit}" if self.type == "bias"
                 else f" σ {self.value / k:g} {unit}")
        elif self.type == "delay":
            v = f" by {int(self.value)} periods"
        until = ("" if self.end is None or self.type == "reset"
                 else f" until t = {self.end * period_s:g} s")
        return f"{self.target} {self.type}{v}{until}"


def _number(where: str, key: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise FaultError(f"{where}: {key} must be a number")
    try:
        f = float(v)
    except OverflowError:
        raise FaultError(f"{where}: {key} is too large") from None
    if not math.isfinite(f):
        raise FaultError(f"{where}: {key} must be finite")
    return f


def _fin_value(name: str, type_: str, value: float | None, where: str) -> float:
    """A fin fault's value in SI (slow: the rate-limit factor; jammed: the angle, rad)."""
    v = 0.0 if value is None else value
    if name not in FIN_NAMES:
        raise FaultError(f"{where}: unknown fin {name!r} (fins: {', '.join(FIN_NAMES)})")
    if type_ not in FIN_TYPES:
        raise FaultError(f"{where}: a fin fault is one of {', '.join(FIN_TYPES)}")
    if type_ == "slow":
        if value is None or not 0 < v <= 1:
            raise FaultError(f"{where}: a slow fin needs value = its rate-limit factor in "
                             "(0, 1]")
    elif type_ == "jammed":
        if value is None or abs(v) > MAX_JAM_DEG:
            raise FaultError(f"{where}: a jammed fin needs value = its angle in degrees "
                             f"(|value| ≤ {MAX_JAM_DEG:g})")
        v = math.radians(v)
    return v


def _sensor_value(name: str, type_: str, value: float | None, where: str) -> float:
    """A sensor fault's value in SI (bias and noise: from the channel's display unit)."""
    v = 0.0 if value is None else value
    if name not in CHANNELS:
        raise FaultError(f"{where}: unknown sensor channel {name!r} (channels: "
                         f"{', '.join(CHANNELS)})")
    if type_ not in SENSOR_TYPES:
        raise FaultError(f"{where}: a sensor fault is one of {', '.join(SENSOR_TYPES)}")
    unit, k = CHANNEL_UNITS[name]
    if type_ in ("bias", "noise"):
        if value is None or abs(v) > MAX_BIAS[unit] or (type_ == "noise" and v <= 0):
            raise FaultError(f"{where}: {type_} on {name} needs value in {unit}, "
                             f"{'0 < value' if type_ == 'noise' else '|value|'} ≤ "
                             f"{MAX_BIAS[unit]:g}")
        v *= k
    return v


def _frame_value(name: str, type_: str, value: float | None, frames: Iterable[str],
                 where: str) -> float:
    """A frame fault's value (delay: whole periods)."""
    v = 0.0 if value is None else value
    if name not in set(frames):
        raise FaultError(f"{where}: unknown frame {name!r} (the DBC's frames: "
                         f"{', '.join(sorted(frames))})")
    if type_ not in FRAME_TYPES:
        raise FaultError(f"{where}: a frame fault is one of {', '.join(FRAME_TYPES)}")
    if type_ == "delay" and (value is None or v != int(v) or not 1 <= v <= MAX_DELAY_PERIODS):
        raise FaultError(f"{where}: a delay needs value = whole periods, 1…"
                         f"{MAX_DELAY_PERIODS}")
    return v


def make_fault(target: str, type_: str, start: int, end: int | None, value: float | None,
               *, frames: Iterable[str], where: str, source: str = "scenario") -> Fault:
    """A checked fault (value in the file's units, converted to SI here)."""
    kind, _, name = target.partition(".")
    v = 0.0 if value is None else value
    if kind == "fin":
        v = _fin_value(name, type_, value, where)
    elif kind == "sensor":
        v = _sensor_value(name, type_, value, where)
    elif kind == "frame":
        v = _frame_value(name, type_, value, frames, where)
    elif target == "bus":
        if type_ != "off":
            raise FaultError(f"{where}: a bus fault is 'off'")
    elif target == "firmware":
        if type_ != "reset":
            raise FaultError(f"{where}: a firmware fault is 'reset'")
        end = start + 1
    else:
        raise FaultError(f"{where}: unknown target {target!r} (fin.<fin>, sensor.<channel>, "
                         "frame.<NAME>, bus, firmware)")
    return Fault(target, type_, start, end, v, source)


def parse_faults(entries: object, *, period_s: float, duration_s: float, frames: Iterable[str],
                 path: str) -> list[Fault]:
    """The `[[faults]]` of a scenario file: each with `t_s`, `target`, `type`, and optionally
    `duration_s` and `value`; `type = "clear"` ends the target's open fault."""
    if not isinstance(entries, list):
        raise FaultError(f"{path}: faults must be a list of tables ([[faults]])")
    frames = tuple(frames)
    out: list[Fault] = []
    for i, e in enumerate(entries):
        where = f"{path}: faults[{i}]"
        if not isinstance(e, Mapping):
            raise FaultError(f"{where}: must be a table")
        unknown = set(e) - {"t_s", "target", "type", "duration_s", "value"}
        if unknown:
            raise FaultError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
        for key in ("t_s", "target", "type"):
            if key not in e:
                raise FaultError(f"{where}: {key} is missing")
        if not isinstance(e["target"], str) or not isinstance(e["type"], str):
            raise FaultError(f"{where}: target and type must be strings")
        t = _number(where, "t_s", e["t_s"])
        if not 0 <= t <= duration_s:
            raise FaultError(f"{where}: t_s must lie within the scenario (0…{duration_s:g} s)")
        start = round(t / period_s)
        if e["type"] == "clear":
            open_ = [k for k, f in enumerate(out) if f.target == e["target"] and (
                f.end is None or f.end > start) and f.start <= start]
            if not open_:
                raise FaultError(f"{where}: nothing to clear on {e['target']} at "
                                 f"t = {t:g} s")
            for k in open_:
                f = out[k]
                out[k] = Fault(f.target, f.type, f.start, start, f.value, f.source)
            continue
        end = None
        if "duration_s" in e:
            d = _number(where, "duration_s", e["duration_s"])
            if d <= 0 or t + d > duration_s + period_s / 2:
                raise FaultError(f"{where}: duration_s must be > 0 and end within the scenario")
            end = start + max(1, round(d / period_s))
        value = _number(where, "value", e["value"]) if "value" in e else None
        out.append(make_fault(e["target"], e["type"], start, end, value, frames=frames,
                              where=where))
    return out


@dataclass
class FaultSet:
    """The faults of one run: scheduled ones and those injected live; the plant node asks it
    which are active each period. Live changes are thread-safe enough for one writer (the link)
    and one reader (the plant): a list replaced, never mutated in place."""

    faults: list[Fault] = field(default_factory=list)

    def active(self, tick: int) -> list[Fault]:
        return [f for f in self.faults if f.active(tick)]

    def starting(self, tick: int) -> list[Fault]:
        return [f for f in self.faults if f.start == tick]

    def ending(self, tick: int) -> list[Fault]:
        return [f for f in self.faults if f.end == tick]

    def inject(self, fault: Fault) -> None:
        """A fault from now on (live)."""
        self.faults = [*self.faults, fault]

    def clear(self, target_prefix: str, tick: int) -> int:
        """End every open fault whose target starts with `target_prefix` at `tick`; returns how
        many were open."""
        n = 0
        new = []
        for f in self.faults:
            if f.target.startswith(target_prefix) and f.active(tick):
                f = Fault(f.target, f.type, f.start, tick, f.value, f.source)
                n += 1
            new.append(f)
        self.faults = new
        return n


CHANNEL_SIGNAL = {"p": "P", "q": "Q", "r": "R", "phi": "Phi", "theta": "Theta", "psi": "Psi",
                  "depth": "Depth", "depth_rate": "DepthRate", "psidot": "PsiDot", "u": "U",
                  "v": "V", "w": "W"}


class SensorFaults:
    """Sensor faults applied to one period's measured values (seeded: a run repeats)."""

    def __init__(self, seed: int | None = None) -> None:
        # deferred: bus.codec parses the DBC with cantools, only for frame faults
        from finhil.bus.codec import signal_layout

        self.rng = np.random.default_rng(0 if seed is None else seed)
        self.ranges = {}
        for ch, sig in CHANNEL_SIGNAL.items():
            s = signal_layout(CHANNEL_FRAME[ch], sig)
            self.ranges[ch] = (s.phys_min, s.phys_max)
        self._stuck: dict[tuple[str, int], float] = {}

    def apply(self, values: dict[str, float], active: list[Fault]) -> set[str]:
        """Change `values` in place for the active sensor faults; returns the frames to
        silence (a sensor that is off)."""
        silent: set[str] = set()
        for f in active:
            if f.kind != "sensor":
                continue
            ch = f.name
            if f.type == "off":
                silent.add(CHANNEL_FRAME[ch])
            elif f.type == "stuck":
                values[ch] = self._stuck.setdefault((f.target, f.start), values[ch])
            elif f.type == "garbage":
                lo, hi = self.ranges[ch]
                values[ch] = float(self.rng.uniform(lo, hi))
            elif f.type == "bias":
                values[ch] += f.value
            elif f.type == "noise":
                values[ch] += float(self.rng.normal(0.0, f.value))
        return silent
