"""What the firmware did about each fault on purpose, as the bus showed it (FW_STATUS, FIN_CMD,
FIN_STATUS), for the run summary: any firmware behind the DBC is judged the same way.

A fault's window runs from its start to the start of the next fault (or the end of the run):
the reaction is the sequence of firmware states in it, the fault bits FW_STATUS raised, the
periods without a FIN_CMD, the servos' command timeouts, and whether the firmware was back in
ACTIVE with no fault bit at the window's end (recovered).
"""

from __future__ import annotations

from finhil.firmware_sim.app import FaultBit, State
from finhil.plant.dynamics import FINS
from finhil.plant.faults import Fault

_STATE_NAMES = {int(s): s.name for s in State}


def _bits(value: int) -> list[str]:
    return [b.name for b in FaultBit if value & (1 << b)]


def reactions(faults: list[Fault], rec, period_s: float, events: list | None = None) -> list[dict]:
    """One entry per fault (in start order): what it was and what the firmware did."""
    n = len(rec.t)
    ordered = sorted(faults, key=lambda f: (f.start, f.target))
    out = []
    for i, f in enumerate(ordered):
        if f.start >= n:
            continue
        nxt = next((g.start for g in ordered[i + 1:] if g.start > f.start), n)
        lo, hi = f.start, min(nxt, n)
        states: list[str] = []
        first_s: dict[str, float] = {}
        bits = 0
        for k in range(lo, hi):
            name = _STATE_NAMES.get(rec.fw_state[k], str(rec.fw_state[k]))
            if not states or states[-1] != name:
                states.append(name)
                first_s.setdefault(name, round((k - lo) * period_s, 6))
            bits |= rec.fw_faults[k]
        raised = {}
        for b in FaultBit:
            for k in range(lo, hi):
                if rec.fw_faults[k] & (1 << b):
                    raised[b.name] = round((k - lo) * period_s, 6)
                    break
        timeouts = sorted({FINS[j] for k in range(lo, hi) for j in range(len(FINS))
                           if rec.servo_timeout[k][j]})
        last = hi - 1
        entry = {
            "target": f.target, "type": f.type, "source": f.source,
            "start_s": round(f.start * period_s, 6),
            "end_s": None if f.end is None else round(f.end * period_s, 6),
            "what": f.describe(period_s),
            "reaction": {
                "states": states,
                "state_after_s": first_s,
                "fault_bits": _bits(bits),
                "fault_bit_after_s": raised,
                "periods_without_fin_cmd": sum(1 for k in range(lo, hi) if not rec.answered[k]),
                "servo_timeouts": timeouts,
                "recovered": rec.fw_state[last] == State.ACTIVE and rec.fw_faults[last] == 0,
            },
        }
        if events is not None:
            entry["reaction"]["firmware_events"] = [
                e.kind for e in events if lo <= e.tick < hi]
        out.append(entry)
    return out
