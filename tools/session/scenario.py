"""Operator scenarios (scenarios/*.toml): piecewise-linear commands in physical units.

A file names its controller and its columns (`t_s` and one per controlled output with its
unit: `psidot_deg_s`, `zdot_m_s`, `r_deg_s`, `theta_deg`), and lists points; between points the
command is a ramp, as in the thesis's tables. `commands(t)` returns SI values.

Optionally, faults on purpose (`[[faults]]`: `t_s`, `target`, `type`, `duration_s`, `value`;
see `plant.faults`) and the times the operator arms again after a failsafe or a reset
(`rearm_s = [...]`: explicit, as an operator would).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from finhil.datafiles.read import read_toml
from finhil.datafiles.shipped import shipped_file
from finhil.defaults import PSI_ZDOT, R_THETA
from finhil.firmware_sim.command_plan import CommandPlan
from finhil.plant.environment import Environment, EnvironmentSpecError, parse_environment
from finhil.plant.faults import Fault, FaultError, parse_faults
from finhil.tools.design.controllers import CONTROLLER_OUTPUTS

if TYPE_CHECKING:
    from finhil.tools.session.config import RunConfig

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "scenarios"  # finhil/scenarios when installed
UNITS = {"psidot_deg_s": ("psidot", math.pi / 180), "zdot_m_s": ("zdot", 1.0),
         "r_deg_s": ("r", math.pi / 180), "theta_deg": ("theta", math.pi / 180)}
# the longest scenario a run takes: six simulated hours (the run's records grow ~160 MB and its
# folder ~50 MB per simulated hour at 10 Hz, measured: a run of 6 h peaks near 1.2 GB)
MAX_DURATION_S = 21_600.0
MIN_DURATION_S = 1.0  # a period at the slowest control rate (1 Hz)
MAX_POINTS = 100_000
MAX_FILE_BYTES = 16 * 2**20  # 100,000 points of three numbers fit in ~4 MB
_CHECK_PERIOD_S = 0.1  # faults are checked at load on the default period, placed on the image's


class ScenarioError(ValueError):
    """A scenario file that cannot be played; the message names the file and the fault."""


@dataclass(frozen=True)
class Scenario:
    """A command schedule: times (s) and SI values per output."""

    name: str
    path: str
    controller: str
    outputs: tuple[str, str]
    t: np.ndarray
    values: np.ndarray  # len(t) × 2, SI
    fault_entries: tuple = ()  # the file's [[faults]] (checked), placed by `faults(period_s)`
    rearm_s: tuple[float, ...] = ()  # the operator arms again at these times
    environment: Environment | None = None  # the file's [environment] (plant.environment)

    def run_config(self, config: RunConfig) -> RunConfig:
        """The run configuration with this scenario's start depth and rudder, where its
        environment names them."""
        env = self.environment
        if env is None:
            return config
        if env.start_depth_m is not None:
            config = dataclasses.replace(config, start_depth_m=env.start_depth_m)
        if env.start_rudder_rad is not None:
            config = dataclasses.replace(config, start_rudder_rad=env.start_rudder_rad)
        return config

    def faults(self, period_s: float) -> list[Fault]:
        """The scheduled faults on a control period's ticks."""
        if not self.fault_entries:
            return []
        return parse_faults(list(self.fault_entries), period_s=period_s,
                            duration_s=self.duration_s, frames=frame_names(),
                            path=self.path)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def commands(self, t: float) -> tuple[float, float]:
        """The commanded outputs at time t (SI), ramps between points, held at the ends."""
        return (float(np.interp(t, self.t, self.values[:, 0])),
                float(np.interp(t, self.t, self.values[:, 1])))

    def commands_many(self, ts) -> list[tuple[float, float]]:
        """`commands(t)` for each t of `ts` at once (the same floats: np.interp per element)."""
        a = np.interp(ts, self.t, self.values[:, 0]).tolist()
        b = np.interp(ts, self.t, self.values[:, 1]).tolist()
        return list(zip(a, b, strict=True))

    def changes(self) -> list[tuple[float, float, int]]:
        """(ramp start, ramp end, channel) for every command change, for settling times."""
        out = []
        for ch in range(2):
            v = self.values[:, ch]
            k = 0
            while k < len(v) - 1:
                if v[k + 1] != v[k]:
                    j = k + 1
                    while j < len(v) - 1 and v[j + 1] != v[j] and np.sign(v[j + 1] - v[j]) == (
                            np.sign(v[k + 1] - v[k])):
                        j += 1
                    out.append((float(self.t[k]), float(self.t[j]), ch))
                    k = j
                else:
                    k += 1
        return sorted(out)

    def for_controller(self, controller: str) -> Scenario:
        """The schedule for another controller, as the thesis compared them: the same
        bearing-rate command as r, and zero depth rate as zero pitch."""
        if controller == self.controller:
            return self
        if self.controller == PSI_ZDOT and controller == R_THETA:
            if np.any(self.values[:, 1] != 0):
                raise ScenarioError(f"{self.path}: commands a depth rate, which has no r-theta "
                                    "equivalent; choose a scenario written for r-theta")
            return Scenario(self.name, self.path, controller, ("r", "theta"), self.t,
                            np.column_stack([self.values[:, 0], np.zeros(len(self.t))]),
                            self.fault_entries, self.rearm_s, self.environment)
        raise ScenarioError(f"{self.path}: written for {self.controller}, cannot be played by "
                            f"the {controller} controller")


def resolve(name_or_path: str) -> Path:
    """Map a scenario name (a file in scenarios/) or a path to an existing file."""
    return shipped_file(name_or_path, SCENARIO_DIR, "scenario", ScenarioError)


def _columns(path: Path, data: dict) -> tuple[str, list[str], tuple[str, ...]]:
    """The controller, the columns and the outputs they command, checked against each other."""
    ctl = data.get("controller")
    if not isinstance(ctl, str) or ctl not in CONTROLLER_OUTPUTS:
        raise ScenarioError(f"{path}: controller must be one of {', '.join(CONTROLLER_OUTPUTS)}")
    cols = data.get("columns")
    if not isinstance(cols, list) or len(cols) != 3 or cols[0] != "t_s" or any(
            not isinstance(c, str) or c not in UNITS for c in cols[1:]):
        raise ScenarioError(f"{path}: columns must be ['t_s', <output>_<unit>, <output>_<unit>]"
                            f" with units from {', '.join(UNITS)}")
    outs = tuple(UNITS[c][0] for c in cols[1:])
    if outs != CONTROLLER_OUTPUTS[ctl]:
        raise ScenarioError(f"{path}: the {ctl} controller commands {CONTROLLER_OUTPUTS[ctl]}, "
                            f"the columns give {outs}")
    return ctl, cols, outs


def _points(path: Path, pts) -> np.ndarray:
    """The points as an (n, 3) array of finite numbers, times from 0, increasing, within the
    durations a run may have."""
    if not isinstance(pts, list) or len(pts) < 2:
        raise ScenarioError(f"{path}: points must list at least two [t, a, b] rows")
    if len(pts) > MAX_POINTS:
        raise ScenarioError(f"{path}: {len(pts)} points, at most {MAX_POINTS}")
    for i, row in enumerate(pts):
        if not isinstance(row, list) or len(row) != 3 or any(
                isinstance(v, bool) or not isinstance(v, int | float) for v in row):
            raise ScenarioError(f"{path}: points[{i}] must be three numbers [t, a, b]")
    try:
        arr = np.array(pts, dtype=float)
    except (ValueError, TypeError, OverflowError):
        raise ScenarioError(f"{path}: every point must be three numbers small enough for a "
                            "float") from None
    if arr.ndim != 2 or arr.shape[1] != 3 or not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{path}: every point must be three finite numbers")
    if arr[0, 0] != 0 or np.any(np.diff(arr[:, 0]) <= 0):
        raise ScenarioError(f"{path}: times must start at 0 and increase")
    if arr[-1, 0] < MIN_DURATION_S:
        raise ScenarioError(f"{path}: lasts {arr[-1, 0]:g} s, at least {MIN_DURATION_S:g} s "
                            "(a control period at the slowest rate)")
    if arr[-1, 0] > MAX_DURATION_S:
        raise ScenarioError(f"{path}: lasts {arr[-1, 0]:g} s, at most {MAX_DURATION_S:g} s "
                            "(six simulated hours) in one run")
    return arr


def _rearm(path: Path, rearm, duration: float) -> tuple[float, ...]:
    """`rearm_s`: times within the scenario, sorted."""
    if not isinstance(rearm, list) or any(
            isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v <= duration
            for v in rearm):
        raise ScenarioError(f"{path}: rearm_s must list times within the scenario "
                            f"(0…{duration:g} s)")
    return tuple(sorted(float(v) for v in rearm))


def load(name_or_path: str) -> Scenario:
    """Read and validate a scenario."""
    path = resolve(name_or_path)
    data, _raw = read_toml(path, "scenario", ScenarioError, max_bytes=MAX_FILE_BYTES)
    unknown = set(data) - {"name", "controller", "source", "columns", "points", "description",
                           "faults", "rearm_s", "environment"}
    if unknown:
        raise ScenarioError(f"{path}: unknown key(s) {', '.join(sorted(unknown))}")
    ctl, cols, outs = _columns(path, data)
    arr = _points(path, data.get("points"))
    scale = np.array([UNITS[c][1] for c in cols[1:]])
    duration = float(arr[-1, 0])
    faults = data.get("faults", [])
    try:
        parse_faults(faults, period_s=_CHECK_PERIOD_S, duration_s=duration,
                     frames=frame_names(), path=str(path))
    except FaultError as exc:
        raise ScenarioError(str(exc)) from None
    rearm = _rearm(path, data.get("rearm_s", []), duration)
    try:
        env = parse_environment(data["environment"], str(path)) if "environment" in data else None
    except EnvironmentSpecError as exc:
        raise ScenarioError(str(exc)) from None
    return Scenario(str(data.get("name", path.stem)), str(path), ctl, outs, arr[:, 0],
                    arr[:, 1:] * scale, tuple(faults), rearm, env)


def envelope(controller: str) -> tuple[float, float]:
    """The command envelope the firmware's operator link holds (SI): |bearing rate|, and
    |depth rate| (ψ̇–ż) or |pitch| (r–θ) — one definition, the link's defaults."""
    # deferred: mavlink_link imports pymavlink, only for a scenario's limits check
    from finhil.firmware_sim.mavlink_link import LIM_DEPTH_DEFAULT, LIM_RATE_MAX

    depth = LIM_DEPTH_DEFAULT[controller]
    return (math.radians(LIM_RATE_MAX),
            depth if controller == PSI_ZDOT else math.radians(depth))


def within_envelope(scen: Scenario) -> tuple[Scenario, list[str]]:
    """The scenario as the firmware takes it — each command clamped to the envelope, with the
    points where a ramp crosses a limit added so the ramps stay exact — and one warning per
    channel it changed (empty: the scenario was inside)."""
    lims = envelope(scen.controller)
    t = list(map(float, scen.t))
    v = scen.values
    cuts = set()
    for ch, lim in enumerate(lims):
        for k in range(len(t) - 1):
            a, b = v[k, ch], v[k + 1, ch]
            for edge in (lim, -lim):
                if (a - edge) * (b - edge) < 0:
                    cuts.add(t[k] + (edge - a) / (b - a) * (t[k + 1] - t[k]))
    if not cuts and np.all(np.abs(v) <= np.array(lims)):
        return scen, []
    tt = np.array(sorted(set(t) | cuts))
    vals = np.column_stack([np.clip(np.interp(tt, scen.t, v[:, ch]), -lim, lim)
                            for ch, lim in enumerate(lims)])
    warnings = []
    for ch, lim in enumerate(lims):
        peak = float(np.abs(v[:, ch]).max())
        if peak > lim:
            name = scen.outputs[ch]
            unit, k = ("m/s", 1.0) if name == "zdot" else (
                ("deg", 180 / math.pi) if name == "theta" else ("deg/s", 180 / math.pi))
            warnings.append(f"{scen.path}: commands {name} up to {peak * k:.3g} {unit}, beyond "
                            f"the firmware's envelope ±{lim * k:.3g} {unit}: it takes the "
                            "command clamped, and the summary scores against what it took")
    return (Scenario(scen.name, scen.path, scen.controller, scen.outputs, tt, vals,
                     scen.fault_entries, scen.rearm_s, scen.environment), warnings)


def frame_names() -> tuple[str, ...]:
    # deferred: bus.codec parses the DBC with cantools
    from finhil.bus.codec import layouts

    return tuple(layouts())


def command_plan(config, scen: Scenario) -> CommandPlan:
    """The scenario as the firmware takes it without an operator link: per control period the
    commanded outputs in their signals' raw counts (SI → counts: the edge where floats become the
    firmware's integers). `config`: the run configuration (the image's period and LSBs)."""
    img = config.image
    if tuple(scen.outputs) != img.output_names:
        raise ScenarioError(f"{scen.path}: commands {scen.outputs}, the image controls "
                            f"{img.output_names}")
    n = round(scen.duration_s / img.period_s) + 1
    t = np.arange(n) * img.period_s
    cols = [np.rint(np.interp(t, scen.t, scen.values[:, k]) / o.lsb).astype(int).tolist()
            for k, o in enumerate(img.outputs)]
    rearm = tuple(sorted({round(v / img.period_s) for v in scen.rearm_s}))
    return CommandPlan(tuple(zip(cols[0], cols[1], strict=True)), rearm)
