"""What a requirement measures: one function per (metric, subject), over plain records of a
linear design (`DesignData`) or a nonlinear run (`RunData`), each returning its details — per
commanded step, per output, per fin — with the limit that applies to each (SI throughout).

Metrics:

- `settling_time_s` (design, run): per commanded step and per output, the time after the step's
  ramp until |commanded − measured| stays within the band (band_fraction × that output's step,
  at least its band_floor: an output not stepped keeps its floor); inf when it never does within
  the step's window (the next command change, or the end).
- `crossover_rad_s` (design): the frequencies where σmax and σmin of T(jω) cross 1.
- `steady_error` (design, run): per output, the error left: on a run the largest |commanded −
  measured| from after_s after each step's ramp to the next change (or the end); on the design
  |r − T(0) r| for each of the analysis's steps (the closed loop's DC gain).
- `robustness_ratio` (design): max over the grid of σmax E_pre / σmin(I + T⁻¹) (eq. 3-2 holds
  where it is ≤ 1).
- `fin_rate_rad_s`, `fin_angle_rad` (design, run): per fin (stern planes, rudder) the peak |rate|
  and |angle| (absolute: trim + deviation); on a run a servo that spent any time at that limit
  fails (it was driven to it: the command asked for more than the servo gives).
- `depth_excursion_m` (run): the peak |z − z0| over the run, the end value beside it; only
  where the run commands no depth rate or pitch (a commanded dive is no excursion).
- `wave_fin_activity` (sea): per fin, the RMS of its rate carried by the waves' encounter band
  (band_low_rad_s…band_high_rad_s, from after_s on: the one-sided periodogram of the detrended,
  Hann-windowed rate), against rate_fraction × the servo's rate limit ("vehicle") or a number;
  the angle's RMS and band power and the rate's whole RMS beside it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from finhil.tools.design.controllers import OUTPUT_UNITS
from finhil.tools.session.wave_metrics import band_power

SUBJECTS = ("design", "run", "sea")
FINS_JUDGED = ("stern", "rudder")  # the sail planes are locked (thesis 2.3.3 b)
#: output → the key of its per-output limits and parameters: the SI unit in the name
OUTPUT_UNIT_SUFFIX = {o: f"{o}_{u.replace('/', '_')}" for o, u in OUTPUT_UNITS.items()}


@dataclass(frozen=True)
class Step:
    """One commanded step: its ramp (start, end, s) and the command's change per output (SI)."""

    start_s: float
    end_s: float
    size: dict[str, float]


@dataclass
class RunData:
    """What a nonlinear run's verdict reads: records at the control period, SI."""

    t: np.ndarray
    outputs: dict[str, np.ndarray]  # the commanded outputs' truth, and "depth"
    commands: dict[str, np.ndarray]  # the commanded outputs' commands at t
    steps: list[Step]
    fins: dict[str, np.ndarray]  # absolute angle, rad
    fin_rate: dict[str, np.ndarray]  # rad/s
    rate_limited: dict[str, np.ndarray]  # bool per period
    position_limited: dict[str, np.ndarray]
    limits: dict[str, tuple[float, float]]  # fin → (rate rad/s, deflection rad) of the vehicle
    period_s: float
    sea: bool = False  # the run met waves (its scenario's [environment] has a sea)


@dataclass
class DesignData:
    """What a linear design's verdict reads: the analysis's figures, SI."""

    crossover: dict[str, float]  # "T σmax", "T σmin" → rad/s
    robustness_ratio: float
    robustness_bands: list[dict]
    traces: dict[str, dict]  # step case → t, y (n×2), fins (n×2 deviations), rates, ref
    dc_error: dict[str, dict[str, float]]  # step case → output → |r − T(0) r|
    outputs: tuple[str, str]
    trim_fins: dict[str, float]  # rad
    limits: dict[str, tuple[float, float]]


@dataclass
class Detail:
    """One measured value with the limits that apply to it (None: none on that side)."""

    label: str
    value: float | None
    unit: str
    min: float | None = None
    max: float | None = None
    passed: bool | None = None  # None: the bounds decide
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Metric:
    """A metric: its unit (None when per output), the subjects it measures, its parameters,
    and its functions per subject (none yet for a reserved one)."""

    unit: str | None
    subjects: tuple[str, ...]
    params: tuple[str, ...] = ()
    vehicle_limit: bool = False
    functions: dict[str, Callable] = field(default_factory=dict)

    @property
    def per_output(self) -> bool:
        return self.unit is None

    @property
    def measured(self) -> bool:
        return bool(self.functions)


def steps_of(scen) -> list[Step]:
    """The scenario's command changes as steps: ramps that overlap (both outputs changing
    together) are one step; sizes per output, SI."""
    changes = sorted(scen.changes())
    merged: list[list] = []
    for a, b, ch in changes:
        if merged and (a < merged[-1][1] or a == merged[-1][0]):
            merged[-1][1] = max(merged[-1][1], b)
            merged[-1][2].add(ch)
        else:
            merged.append([a, b, {ch}])
    out = []
    for a, b, chans in merged:
        size = {scen.outputs[ch]: float(np.interp(b, scen.t, scen.values[:, ch])
                                        - np.interp(a, scen.t, scen.values[:, ch]))
                for ch in chans}
        out.append(Step(float(a), float(b), size))
    return out


def _bound(limit, key: str | None = None):
    """A requirement's limit as a number for one detail (a per-output table: its entry)."""
    if isinstance(limit, dict):
        return limit.get(key)
    return limit


def settle(t: np.ndarray, err: np.ndarray, band: float, start: float, stop: float) -> float:
    """Time from `start` after which |err| stays within `band` until `stop` (0: never out;
    inf: still out at the window's last sample)."""
    win = (t >= start) & (t < stop)
    idx = np.nonzero(win)[0]
    if len(idx) == 0:
        return math.nan
    out = idx[np.abs(err[idx]) > band]
    if len(out) == 0:
        return 0.0
    if out[-1] == idx[-1]:
        return math.inf
    return float(t[out[-1] + 1] - start)


def bands(req, step_size: dict[str, float], names) -> dict[str, float]:
    """The settling band of each output for one step."""
    frac, floor = req.params["band_fraction"], req.params["band_floor"]
    return {o: max(frac * abs(step_size.get(o, 0.0)), floor.get(OUTPUT_UNIT_SUFFIX[o], 0.0))
            for o in names}


def step_settling(req, t: np.ndarray, commands: dict[str, np.ndarray],
                  outputs: dict[str, np.ndarray], steps: list[Step], end_s: float) -> list[Detail]:
    """Per commanded step and per output: the settling time (s), each step's window ending at
    the next step (the last at `end_s`)."""
    out = []
    for k, st in enumerate(steps):
        stop = steps[k + 1].start_s if k + 1 < len(steps) else end_s
        band = bands(req, st.size, list(commands))
        for o in commands:
            v = settle(t, commands[o] - outputs[o], band[o], st.end_s, stop)
            if math.isnan(v):
                continue
            out.append(Detail(f"step at {st.start_s:g} s, {o}", v, "s", req.min, req.max,
                              extra={"step_t_s": st.start_s, "output": o,
                                     "step": st.size.get(o, 0.0), "band": band[o],
                                     "band_unit": OUTPUT_UNITS[o],
                                     "window_s": float(stop - st.end_s)}))
    return out


def run_settling(req, run: RunData) -> list[Detail]:
    """Per commanded step and per output: the settling time (s)."""
    return step_settling(req, run.t, run.commands, run.outputs, run.steps,
                         float(run.t[-1] + run.period_s))


def design_settling(req, d: DesignData) -> list[Detail]:
    """Per linear step case and per output: the settling time (s)."""
    out = []
    for case, tr in d.traces.items():
        size = dict(zip(d.outputs, tr["ref"], strict=True))
        band = bands(req, size, d.outputs)
        t = tr["t"]
        for i, o in enumerate(d.outputs):
            v = settle(t, tr["ref"][i] - tr["y"][:, i], band[o], 0.0, t[-1] + 1.0)
            out.append(Detail(f"step {case}, {o}", v, "s", req.min, req.max,
                              extra={"case": case, "output": o, "step": float(tr["ref"][i]),
                                     "band": band[o], "band_unit": OUTPUT_UNITS[o]}))
    return out


def design_crossover(req, d: DesignData) -> list[Detail]:
    return [Detail(k, v, "rad/s", req.min, req.max) for k, v in d.crossover.items()]


def run_steady(req, run: RunData) -> list[Detail]:
    """Per step and output: the largest error from after_s past the ramp to the next change."""
    out = []
    after = req.params.get("after_s", 60.0)
    for k, st in enumerate(run.steps):
        stop = run.steps[k + 1].start_s if k + 1 < len(run.steps) else run.t[-1] + run.period_s
        win = (run.t >= st.end_s + after) & (run.t < stop)
        if not np.any(win):
            continue
        for o in run.commands:
            key = OUTPUT_UNIT_SUFFIX[o]
            lo, hi = _bound(req.min, key), _bound(req.max, key)
            if lo is None and hi is None:
                continue
            e = float(np.abs(run.commands[o] - run.outputs[o])[win].max())
            out.append(Detail(f"step at {st.start_s:g} s, {o}", e, OUTPUT_UNITS[o], lo, hi,
                              extra={"step_t_s": st.start_s, "output": o,
                                     "from_s": st.end_s + after, "to_s": float(stop)}))
    return out


def design_steady(req, d: DesignData) -> list[Detail]:
    out = []
    for case, errs in d.dc_error.items():
        for o, e in errs.items():
            key = OUTPUT_UNIT_SUFFIX[o]
            lo, hi = _bound(req.min, key), _bound(req.max, key)
            if lo is None and hi is None:
                continue
            out.append(Detail(f"step {case}, {o}", e, OUTPUT_UNITS[o], lo, hi,
                              extra={"case": case, "output": o}))
    return out


def design_robustness(req, d: DesignData) -> list[Detail]:
    return [Detail("max σmax E_pre / σmin(I + T⁻¹)", d.robustness_ratio, "1", req.min, req.max,
                   extra={"bands": d.robustness_bands})]


def _vehicle(limit, fin_limit: float) -> float | None:
    return fin_limit if limit == "vehicle" else limit


def _fins(req, peak: dict[str, float], limits: dict, which: int, unit: str,
          at_limit: dict[str, float] | None = None) -> list[Detail]:
    out = []
    for f in FINS_JUDGED:
        lim = limits[f][which]
        d = Detail(f, peak[f], unit, _vehicle(req.min, lim), _vehicle(req.max, lim))
        if at_limit is not None:
            d.extra["time_at_limit_s"] = at_limit[f]
            if at_limit[f] > 0:
                d.passed = False  # driven to the limit: it asked for more than the servo gives
        out.append(d)
    return out


def run_fin_rate(req, run: RunData) -> list[Detail]:
    peak = {f: float(np.abs(run.fin_rate[f]).max()) for f in FINS_JUDGED}
    at = {f: float(run.rate_limited[f].sum() * run.period_s) for f in FINS_JUDGED}
    return _fins(req, peak, run.limits, 0, "rad/s", at)


def run_fin_angle(req, run: RunData) -> list[Detail]:
    peak = {f: float(np.abs(run.fins[f]).max()) for f in FINS_JUDGED}
    at = {f: float(run.position_limited[f].sum() * run.period_s) for f in FINS_JUDGED}
    return _fins(req, peak, run.limits, 1, "rad", at)


def design_fin_rate(req, d: DesignData) -> list[Detail]:
    peak = {f: max(float(np.abs(tr["rates"][:, i]).max()) for tr in d.traces.values())
            for i, f in enumerate(FINS_JUDGED)}
    return _fins(req, peak, d.limits, 0, "rad/s")


def design_fin_angle(req, d: DesignData) -> list[Detail]:
    peak = {f: max(float(np.abs(d.trim_fins[f] + tr["fins"][:, i]).max())
                   for tr in d.traces.values()) for i, f in enumerate(FINS_JUDGED)}
    return _fins(req, peak, d.limits, 1, "rad")


#: the depth axis of each controller's outputs: a run that commands it changes depth on purpose
DEPTH_AXIS = ("zdot", "theta")
#: why a metric may find nothing to measure in a run (the skipped requirement's reason)
NOTHING_TO_MEASURE = {"depth_excursion_m": "the run commands a depth rate or pitch: its depth "
                                           "changes on purpose",
                      "wave_fin_activity": "no sea, or shorter than its after_s"}


def run_depth(req, run: RunData) -> list[Detail]:
    """Held depth: judged only where the run commands no depth rate or pitch (a dive that was
    commanded is not an excursion)."""
    if any(np.any(run.commands[o] != 0) for o in DEPTH_AXIS if o in run.commands):
        return []
    dz = run.outputs["depth"] - run.outputs["depth"][0]
    return [Detail("peak |z − z0|", float(np.abs(dz).max()), "m", req.min, req.max,
                   extra={"end_m": float(dz[-1])})]


def sea_fin_activity(req, run: RunData) -> list[Detail]:
    """Thesis 2.5's waves: how much each fin's rate answers the encounter band (rad/s RMS)."""
    p = req.params
    keep = run.t >= run.t[0] + p["after_s"]
    if not run.sea or np.count_nonzero(keep) < 2:
        return []
    band = (p["band_low_rad_s"], p["band_high_rad_s"])
    out = []
    for f in FINS_JUDGED:
        rate, angle = run.fin_rate[f][keep], run.fins[f][keep]
        lim = run.limits[f][0] * p["rate_fraction"]
        value = math.sqrt(band_power(rate, run.period_s, band))
        out.append(Detail(f, value, "rad/s", _vehicle(req.min, lim), _vehicle(req.max, lim),
                          extra={"rate_rms_rad_s": float(np.sqrt(np.mean(rate ** 2))),
                                 "angle_rms_rad": float(np.std(angle)),
                                 "angle_band_power_rad2": band_power(angle, run.period_s,
                                                                     band)}))
    return out


METRICS: dict[str, Metric] = {
    "settling_time_s": Metric("s", ("design", "run"), ("band_fraction", "band_floor"),
                              functions={"design": design_settling, "run": run_settling}),
    "crossover_rad_s": Metric("rad/s", ("design",), functions={"design": design_crossover}),
    "steady_error": Metric(None, ("design", "run"), ("after_s",),
                           functions={"design": design_steady, "run": run_steady}),
    "robustness_ratio": Metric("1", ("design",), functions={"design": design_robustness}),
    "fin_rate_rad_s": Metric("rad/s", ("design", "run"), vehicle_limit=True,
                             functions={"design": design_fin_rate, "run": run_fin_rate}),
    "fin_angle_rad": Metric("rad", ("design", "run"), vehicle_limit=True,
                            functions={"design": design_fin_angle, "run": run_fin_angle}),
    "depth_excursion_m": Metric("m", ("run",), functions={"run": run_depth}),
    "wave_fin_activity": Metric("rad/s", ("sea",),
                                ("after_s", "rate_fraction", "band_low_rad_s", "band_high_rad_s"),
                                vehicle_limit=True, functions={"sea": sea_fin_activity}),
}
