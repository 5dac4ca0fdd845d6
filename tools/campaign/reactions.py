"""The documented reaction of each fault on purpose (docs/faults.md, the fin controller's table)
as a check of one run: did every fault get its reaction within its timeout, did the firmware
recover, and did any failsafe come that no fault explains? For the campaign's fault criteria.

What the firmware did is read from the summary's `faults` list (`session.fault_report`: what the
bus showed in each fault's window, from its start to the next fault's); what it should have done
follows from the fault, the controller's measured outputs and the firmware's own parameters
(`firmware_sim.app.Params`, the SYNC watchdog, the servos' command timeout):

- sensor off, frame drop or corrupt, of a frame that carries a controlled output, lasting
  longer than FS_SENS_TMO + 2 periods: FAILSAFE with SENSOR_STALE within FS_SENS_TMO + 1
  periods of the fault's start;
- sensor garbage on a controlled output, as long: SENSOR_IMPLAUSIBLE within FS_SENS_TMO + 1
  periods (FAILSAFE may follow);
- bus off for longer than the SYNC watchdog + 2 periods: FAILSAFE with SENSOR_STALE once the
  bus is back (within its duration + 2 periods);
- frame drop of FIN_CMD for longer than the servos' command timeout + 3 periods: the servos time
  out within that timeout + 2 periods, the firmware stays ACTIVE;
- firmware reset: STANDBY within one period;
- fin off, stuck, jammed or slow (stern or rudder): FIN_NOT_FOLLOWING when the fin was more than
  FS_FOLLOW_DEG + 0.5° from its command for FS_FOLLOW_N + 2 periods in a row while neither rate-
  nor position-limited (the plant's records), within those periods + 2; no such bit when it
  never was FS_FOLLOW_DEG − 0.5° away for FS_FOLLOW_N − 2 periods; ACTIVE throughout;
- none, ACTIVE throughout: sensor stuck, bias, noise; garbage or off of a channel whose frame
  the controller does not read; a sensor frame delayed by at most FS_SENS_TMO periods; any
  fault of the sail planes; the faults above when shorter than their timeout less a period.

A fault between two of these (a duration at a timeout's edge, the fin's gap at the tolerance) and
one outside the table (a delay beyond FS_SENS_TMO, frames the bench's judgement reads: SYNC,
FIN_STATUS, FW_STATUS, the heartbeat; FIN_CMD corrupt or delayed) is not judged: counted in
`faults_unjudged`. A fault with an end must leave the firmware recovered (ACTIVE, no fault bit)
at its window's end; the operator's re-arming after a failsafe or a reset is the scenario's or
the campaign's (`rearm_s`, `rearm_after_s`). Overlapping faults share windows: judge faults that
do not overlap.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from finhil.firmware_sim.app import FOLLOW_TOLERANCE_RAD, Params
from finhil.firmware_sim.image import FIN_ORDER, Image
from finhil.firmware_sim.node import SYNC_WATCHDOG_S
from finhil.plant.dynamics import FINS
from finhil.plant.faults import CHANNEL_FRAME, CHANNEL_SIGNAL, Fault
from finhil.plant.node import SERVO_TIMEOUT_S

FOLLOW_MARGIN_RAD = math.radians(0.5)  # the plant's truth against FIN_STATUS's counts
EXPLAINED_AFTER_S = 2.0  # a failsafe event this long after a fault's end is still the fault's
_FAILSAFE_KINDS = ("failsafe", "operator_lost", "fin_not_following", "sensor_implausible",
                   "reset")
_SENSOR_FRAMES = frozenset(CHANNEL_FRAME.values())


@dataclass(frozen=True)
class Expected:
    """What the firmware should do about one fault: `reaction` (failsafe, implausible,
    servo_timeout, standby, not_following, none; None: not judged) within `within_s` of the
    fault's start; `only_active`: no state but ACTIVE in its window; `no_bit`: a fault bit that
    must not come (a false alarm)."""

    reaction: str | None
    within_s: float = math.inf
    only_active: bool = False
    no_bit: str | None = None


def controlled_channels(image: Image) -> set[str]:
    """The sensor channels the image's firmware measures: its outputs' signals and its pitch
    loop's (watched alike: a stale one fails safe, a jump is refused)."""
    by_signal = {(CHANNEL_FRAME[ch], sig): ch for ch, sig in CHANNEL_SIGNAL.items()}
    return {by_signal[w] for w in image.watched_signals if w in by_signal}


def _runs(flags: Sequence[bool], length: int) -> int | None:
    """The index at which a run of `length` true flags in a row first completes (None)."""
    n = 0
    for k, f in enumerate(flags):
        n = n + 1 if f else 0
        if n >= length:
            return k
    return None


def _fin_expected(f: Fault, rec, hi: int, period_s: float) -> Expected:
    if f.name not in FIN_ORDER:  # the sail planes are locked, not commanded
        return Expected("none", only_active=True)
    n = Params().follow_periods
    j = FINS.index(f.name)
    span = range(f.start, min(f.end if f.end is not None else hi, hi))
    gap = [abs(rec.fin_cmd[k][j] - rec.fins[k][j]) for k in span]
    free = [not (rec.rate_limited[k][j] or rec.pos_limited[k][j]) for k in span]
    must = _runs([g > FOLLOW_TOLERANCE_RAD + FOLLOW_MARGIN_RAD and ok
                  for g, ok in zip(gap, free, strict=True)], n + 2)
    if must is not None:
        return Expected("not_following", (must + 2) * period_s, only_active=True)
    may = _runs([g > FOLLOW_TOLERANCE_RAD - FOLLOW_MARGIN_RAD and ok
                 for g, ok in zip(gap, free, strict=True)], n - 2)
    if may is None:
        return Expected("none", only_active=True, no_bit="FIN_NOT_FOLLOWING")
    return Expected("none", only_active=True)  # at the tolerance: either is documented


def _frame_expected(f: Fault, frames: set[str], period_s: float,
                    timed: Callable[..., Expected], tmo: int) -> Expected:
    """`expected` of a frame fault; `frames`: the sensor frames the controller reads, `timed`:
    the reaction if the fault lasts past its timeout, `tmo`: the sensor timeout (periods)."""
    if f.name == "FIN_CMD" and f.type == "drop":
        servo = round(SERVO_TIMEOUT_S / period_s)
        return timed("servo_timeout", servo + 2, only_active=True)
    if f.name not in _SENSOR_FRAMES:
        return Expected(None)
    if f.name in frames and f.type in ("drop", "corrupt"):
        return timed("failsafe", tmo)
    if f.type == "delay":
        if f.name in frames and f.value > Params().sensor_timeout:
            return Expected(None)
        return Expected("none", only_active=True)
    return Expected("none", only_active=True)  # a sensor frame the controller does not read


def expected(f: Fault, rec, controlled: set[str], period_s: float, hi: int) -> Expected:
    """The documented reaction to fault `f` (the module's table); `hi`: its window's end tick."""
    tmo = Params().sensor_timeout + 1  # periods
    dur = math.inf if f.end is None else (f.end - f.start)  # periods
    frames = {CHANNEL_FRAME[ch] for ch in controlled}

    def timed(reaction: str, periods: int, **kw) -> Expected:
        if dur > periods + 1:
            return Expected(reaction, periods * period_s, **kw)
        if dur < periods - 1:
            return Expected("none", only_active=True)
        return Expected(None)

    if f.kind == "fin":
        return _fin_expected(f, rec, hi, period_s)
    if f.kind == "sensor":
        if f.type == "off" and CHANNEL_FRAME[f.name] in frames:
            return timed("failsafe", tmo)
        if f.type == "garbage" and f.name in controlled:
            return timed("implausible", tmo)
        return Expected("none", only_active=True)
    if f.kind == "frame":
        return _frame_expected(f, frames, period_s, timed, tmo)
    if f.kind == "bus":
        watchdog = round(SYNC_WATCHDOG_S / period_s)
        e = timed("failsafe", watchdog + 1)
        return Expected("failsafe", (dur + 2) * period_s) if e.reaction == "failsafe" else e
    if f.kind == "firmware":
        return Expected("standby", period_s)
    return Expected(None)


def latency(exp: Expected, entry: dict, rec, start: int, hi: int, period_s: float) -> float | None:
    """When the documented reaction came (s from the fault's start; None: it did not)."""
    r = entry["reaction"]
    if exp.reaction == "failsafe":
        return (r["state_after_s"].get("FAILSAFE") if "SENSOR_STALE" in r["fault_bits"]
                else None)
    if exp.reaction == "implausible":
        return r["fault_bit_after_s"].get("SENSOR_IMPLAUSIBLE")
    if exp.reaction == "not_following":
        return r["fault_bit_after_s"].get("FIN_NOT_FOLLOWING")
    if exp.reaction == "standby":
        return r["state_after_s"].get("STANDBY")
    if exp.reaction == "servo_timeout":
        k = next((k for k in range(start, hi) if any(rec.servo_timeout[k])), None)
        return None if k is None else round((k - start) * period_s, 6)
    return 0.0


def judge(faults: Iterable[Fault], entries: list[dict], rec, controlled: set[str],
          period_s: float, failsafe_events: list[dict]) -> dict[str, float]:
    """The fault metrics of one run (see `finhil.tools.campaign.criteria`)."""
    faults = sorted(faults, key=lambda f: (f.start, f.target))
    n = len(rec.t)
    by_key = {(e["target"], e["type"], round(e["start_s"] / period_s)): e for e in entries}
    missing = unrecovered = unjudged = 0
    slowest = math.nan
    spans = []
    for i, f in enumerate(faults):
        entry = by_key.get((f.target, f.type, f.start))
        if entry is None:  # it starts after the run's end
            continue
        hi = min(next((g.start for g in faults[i + 1:] if g.start > f.start), n), n)
        end = n if f.end is None else f.end
        # from the period before: a firmware without SYNC stamps its event with the last tick
        spans.append(((f.start - 1) * period_s, end * period_s + EXPLAINED_AFTER_S))
        exp = expected(f, rec, controlled, period_s, hi)
        if exp.reaction is None:
            unjudged += 1
            continue
        r = entry["reaction"]
        ok = not (exp.only_active and r["states"] != ["ACTIVE"])
        ok = ok and not (exp.no_bit is not None and exp.no_bit in r["fault_bits"])
        t = latency(exp, entry, rec, f.start, hi, period_s)
        ok = ok and t is not None and t <= exp.within_s + 1e-9
        if exp.reaction != "none" and t is not None:
            slowest = t if math.isnan(slowest) else max(slowest, t)
        missing += not ok
        if f.end is not None and not r["recovered"]:
            unrecovered += 1
    unexplained = sum(1 for e in failsafe_events if e["kind"] in _FAILSAFE_KINDS
                      and not any(a <= e["t_s"] <= b for a, b in spans))
    return {"faults_injected": float(len(entries)), "fault_reactions_missing": float(missing),
            "faults_unrecovered": float(unrecovered), "faults_unjudged": float(unjudged),
            "fault_reaction_s": slowest, "unexplained_failsafes": float(unexplained)}


FAULT_METRICS = ("faults_injected", "fault_reactions_missing", "faults_unrecovered",
                 "faults_unjudged", "fault_reaction_s", "unexplained_failsafes")
