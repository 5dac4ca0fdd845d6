"""Pass/fail of one campaign case: named metrics read from the run's summary, and the criteria
of the thesis's specification (2.5, 4.1, Chapter 5) that judge them.

Metrics (SI unless the name says otherwise):

- `settling_time_s`: the longest settling time over every command step of both outputs (the
  summary's band: 5 % of the step, at least the output's floor); a step that never settles
  before the next one counts as infinite. Thesis 2.5: 50-60 s at 30 kn.
- `settling_time_s.<output>`: the same per output (0 when the output has no step).
- `steady_error.<output>`: the largest |commanded - measured| once 60 s have passed since the
  last change of either command (`steady_errors`: a step of one output disturbs the other, so
  the summary's per-output `max_abs_error_after_settling` would count that transient); NaN
  when the run ends sooner.
- `integral_error.<output>`: eq. 5-1 over the run.
- `depth_excursion_m`: the largest |z - z0| over the run (for a zero depth-rate command, the
  depth-rate integral error of eq. 5-1).
- `rate_limited_s`, `position_limited_s`: time the plant's fin servos spent at their rate or
  deflection limit, summed over the fins (the thesis designs to stay within 6 and 7 deg/s, 4.1).
- `max_fin_rate_deg_s.<fin>`, `max_fin_deg.<fin>`: the fins' largest rate and angle.
- `firmware_saturation`: the firmware's saturation counters summed (error clamped, state
  saturated, rate and position limited, windup held).
- `failsafe_events`: the firmware's failsafe, lost-operator, fin-not-following, implausible-
  sample and reset events and the operator's re-arms (the summary's list).
- `diverged`: the plant left the model's envelope (a non-finite state or no trim): always a fail.

Faults on purpose (the scenario's `[[faults]]` and the campaign's drawn ones), judged against
their documented reactions by `finhil.tools.campaign.reactions` (its docstring has the table):

- `faults_injected`: the faults the run had.
- `fault_reactions_missing`: faults whose documented reaction did not come within its timeout,
  or that brought a reaction where none is documented (a failsafe for a biased gyro, a
  FIN_NOT_FOLLOWING for a fin that followed).
- `faults_unrecovered`: faults with an end after which the firmware was not back in ACTIVE with
  no fault bit by the end of the fault's window (the next fault's start or the run's end).
- `faults_unjudged`: faults outside the documented table (or at a timeout's edge): not judged.
- `fault_reaction_s`: the slowest documented reaction, from its fault's start (NaN: none).
- `unexplained_failsafes`: failsafe events (failsafe, operator lost, fin not following,
  implausible sample, reset) outside every fault's span (the period before its start, where a
  firmware without SYNC stamps its watchdog's event, to its end + 2 s).

Criteria (the campaign's `[criteria]` table; defaults below) compare them with limits. A
criterion set to `false` is not judged (no `ok.` column): a fault campaign, whose failsafes are
the point, says `failsafe_events = false` and keeps `unexplained_failsafes`, and an arm may
switch off what its question does not ask (settling of a step a fault disturbs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from finhil.tools.session.compare import DEGRADED_M
from finhil.tools.session.scenario import Scenario
from finhil.tools.session.summary import SETTLED_AFTER_S

_DEG = math.pi / 180
# name: (default, unit factor to SI, what it bounds)
CRITERIA: dict[str, tuple[float, float, str]] = {
    "settling_time_s": (60.0, 1.0, "settling_time_s ≤ limit (thesis 2.5: 50-60 s)"),
    "steady_error_psidot_deg_s": (0.05, _DEG, "steady_error.psidot ≤ limit"),
    "steady_error_zdot_m_s": (0.05, 1.0, "steady_error.zdot ≤ limit"),
    "steady_error_r_deg_s": (0.05, _DEG, "steady_error.r ≤ limit"),
    "steady_error_theta_deg": (0.25, _DEG, "steady_error.theta ≤ limit"),
    "depth_excursion_m": (DEGRADED_M, 1.0, "depth_excursion_m ≤ limit (finhil compare's "
                                           "degraded turn)"),
    "rate_limited_s": (0.0, 1.0, "rate_limited_s ≤ limit (fin rates within the servo limits)"),
    "position_limited_s": (0.0, 1.0, "position_limited_s ≤ limit (no fin at its stop)"),
    "firmware_saturation": (0.0, 1.0, "firmware_saturation ≤ limit (no saturation)"),
    "failsafe_events": (0.0, 1.0, "failsafe_events ≤ limit (no failsafe)"),
    "fault_reactions_missing": (0.0, 1.0, "fault_reactions_missing ≤ limit (every fault got "
                                          "its documented reaction in time)"),
    "faults_unrecovered": (0.0, 1.0, "faults_unrecovered ≤ limit (the firmware recovered from "
                                     "every fault)"),
    "unexplained_failsafes": (0.0, 1.0, "unexplained_failsafes ≤ limit (no failsafe that no "
                                        "fault explains)"),
}
OUTPUT_OF = {"steady_error_psidot_deg_s": "psidot", "steady_error_zdot_m_s": "zdot",
             "steady_error_r_deg_s": "r", "steady_error_theta_deg": "theta"}
FINS_JUDGED = ("stern", "rudder")  # the sail planes are locked (thesis 2.3.3 b)


@dataclass(frozen=True)
class Criteria:
    """The limits of one campaign, in SI (None: the criterion is not judged)."""

    limits_si: dict[str, float | None]
    given: dict[str, float | None]  # as the campaign file wrote them (its units)


def criteria_from(table: dict) -> Criteria:
    """Criteria from a campaign's `[criteria]` table (missing names take the defaults; `false`
    switches one off)."""
    given: dict[str, float | None] = {}
    for name, (default, _f, _doc) in CRITERIA.items():
        v = table.get(name, default)
        if v is False:
            given[name] = None
            continue
        if isinstance(v, bool) or not isinstance(v, int | float) or not v >= 0:
            raise ValueError(f"{name} must be a number ≥ 0 or false (not judged), got {v!r}")
        given[name] = float(v)
    return Criteria({n: None if given[n] is None else given[n] * CRITERIA[n][1]
                     for n in CRITERIA}, given)


def steady_errors(t: np.ndarray, outputs: dict[str, np.ndarray],
                  scen: Scenario) -> dict[str, float]:
    """Per output, the largest |commanded - measured| from 60 s after the last change of either
    command to the end (NaN when the run ends before)."""
    last = max((b for _a, b, _c in scen.changes()), default=0.0)
    window = t >= last + SETTLED_AFTER_S
    out = {}
    for ch, name in enumerate(scen.outputs):
        cmd = np.interp(t, scen.t, scen.values[:, ch])
        e = np.abs(cmd - outputs[name])[window]
        out[name] = float(e.max()) if len(e) else math.nan
    return out


def metrics(summary: dict, steady: dict[str, float]) -> dict[str, float]:
    """The named metrics of one run: its summary and `steady_errors` of its records."""
    m: dict[str, float] = {}
    worst = 0.0
    for name, o in summary["outputs"].items():
        steps = [s["settling_time_s"] for s in o["settling"]]
        st = max((math.inf if s is None else s for s in steps), default=0.0)
        m[f"settling_time_s.{name}"] = st
        worst = max(worst, st)
        m[f"steady_error.{name}"] = steady[name]
        m[f"integral_error.{name}"] = o["integral_error"]
    m["settling_time_s"] = worst
    m["depth_excursion_m"] = summary["depth_excursion_m"]["max_abs"]
    fins = summary["fins"]
    m["rate_limited_s"] = sum(v["time_rate_limited_s"] for v in fins.values())
    m["position_limited_s"] = sum(v["time_position_limited_s"] for v in fins.values())
    for f in FINS_JUDGED:
        m[f"max_fin_rate_deg_s.{f}"] = fins[f]["max_rate_deg_s"]
        m[f"max_fin_deg.{f}"] = fins[f]["max_angle_deg"]
    sat = summary["firmware"]["saturation"]
    m["firmware_saturation"] = float(sum(sum(v) if isinstance(v, list) else v
                                         for v in sat.values()))
    m["failsafe_events"] = float(len(summary["firmware"]["failsafe_events"]))
    m["diverged"] = 0.0
    return m


def judge(m: dict[str, float], criteria: Criteria) -> dict[str, bool]:
    """Each criterion's verdict on the metrics (`ok.<criterion>`); a criterion on an output the
    run does not control passes (it has nothing to judge), as does a NaN steady error of a run
    too short to settle; a criterion switched off has no verdict. A diverged case fails every
    judged criterion."""
    judged = {n: lim for n, lim in criteria.limits_si.items() if lim is not None}
    if m.get("diverged"):
        return {f"ok.{n}": False for n in judged}
    out = {}
    for name, lim in judged.items():
        key = f"steady_error.{OUTPUT_OF[name]}" if name in OUTPUT_OF else name
        v = m.get(key, math.nan)
        out[f"ok.{name}"] = bool(math.isnan(v) or v <= lim)
    return out


def failed(verdicts: dict[str, bool]) -> list[str]:
    """The names of the criteria that failed."""
    return [k.removeprefix("ok.") for k, ok in verdicts.items() if not ok]
