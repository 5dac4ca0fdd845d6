"""The fault criteria on analytic runs: synthetic records and summary entries where the
documented reaction came in time, late, not at all, or where a reaction came that none is
documented for (a false alarm); the fin-following oracle at both sides of its tolerance; the
failsafe events a fault explains and those it does not."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import pytest

from finhil.firmware_sim.app import FOLLOW_TOLERANCE_RAD, Params
from finhil.plant.dynamics import FINS
from finhil.plant.faults import Fault
from finhil.tools.campaign import reactions

P = 0.1  # s, the control period
PSI_ZDOT = {"psidot", "depth_rate"}  # the channels the psi-zdot controller measures


def rec(n: int = 600, gap: dict[int, float] | None = None, timeout_at: int | None = None):
    """A plant record of n periods: fins exactly at their commands, except the stern's `gap`
    (tick → rad); the servos time out from `timeout_at`."""
    j = FINS.index("stern")
    fins, cmd = [], []
    for k in range(n):
        c = [0.01, 0.0, -0.02]
        a = list(c)
        a[j] += (gap or {}).get(k, 0.0)
        fins.append(a)
        cmd.append(c)
    return SimpleNamespace(t=[k * P for k in range(n)], fins=fins, fin_cmd=cmd,
                           rate_limited=[[False] * 3] * n, pos_limited=[[False] * 3] * n,
                           servo_timeout=[[timeout_at is not None and k >= timeout_at] * 3
                                          for k in range(n)])


def entry(f: Fault, states=("ACTIVE",), after=None, bits=(), bit_after=None,
          recovered=True) -> dict:
    return {"target": f.target, "type": f.type, "start_s": round(f.start * P, 6),
            "end_s": None if f.end is None else round(f.end * P, 6),
            "reaction": {"states": list(states), "state_after_s": after or {"ACTIVE": 0.0},
                         "fault_bits": list(bits), "fault_bit_after_s": bit_after or {},
                         "recovered": recovered}}


def judge(f: Fault, e: dict, r=None, events=()) -> dict:
    return reactions.judge([f], [e], r or rec(), PSI_ZDOT, P, list(events))


OFF = Fault("sensor.depth_rate", "off", 100, 130)
TMO = Params().sensor_timeout * P  # FAILSAFE this long after the frame went silent


@pytest.mark.parametrize(("after", "bits", "missing"), [
    ({"ACTIVE": 0.0, "FAILSAFE": TMO}, ["SENSOR_STALE"], 0),  # as documented
    ({"ACTIVE": 0.0, "FAILSAFE": TMO + P}, ["SENSOR_STALE"], 0),  # the period of slack
    ({"ACTIVE": 0.0, "FAILSAFE": TMO + 2 * P}, ["SENSOR_STALE"], 1),  # late
    ({"ACTIVE": 0.0, "FAILSAFE": TMO}, [], 1),  # no SENSOR_STALE
    ({"ACTIVE": 0.0}, ["SENSOR_STALE"], 1),  # no FAILSAFE: the reaction is missing
])
def test_a_silent_sensor_needs_its_failsafe_in_time(after, bits, missing) -> None:
    states = ["ACTIVE", "FAILSAFE", "ACTIVE"] if "FAILSAFE" in after else ["ACTIVE"]
    m = judge(OFF, entry(OFF, states, after, bits))
    assert m["fault_reactions_missing"] == missing and m["faults_injected"] == 1
    if not missing:
        assert m["fault_reaction_s"] == after["FAILSAFE"]


def test_a_short_or_unread_sensor_fault_must_leave_the_firmware_active() -> None:
    """Off for 3 periods (below FS_SENS_TMO): none documented, so a FAILSAFE is a false alarm;
    a channel the controller does not read (r for psi-zdot): none either."""
    short = Fault("sensor.depth_rate", "off", 100, 103)
    assert judge(short, entry(short))["fault_reactions_missing"] == 0
    assert judge(short, entry(short, ["ACTIVE", "FAILSAFE"], {"FAILSAFE": 0.3},
                              ["SENSOR_STALE"]))["fault_reactions_missing"] == 1
    unread = Fault("sensor.r", "off", 100, 200)
    assert judge(unread, entry(unread))["fault_reactions_missing"] == 0
    assert reactions.expected(unread, rec(), PSI_ZDOT, P, 600).reaction == "none"
    bias = Fault("sensor.psidot", "bias", 100, 200, 0.01)
    assert judge(bias, entry(bias, ["ACTIVE", "FAILSAFE"]))["fault_reactions_missing"] == 1


def test_at_a_timeout_s_edge_a_fault_is_not_judged() -> None:
    edge = Fault("sensor.depth_rate", "off", 100, 100 + Params().sensor_timeout + 1)
    m = judge(edge, entry(edge, ["ACTIVE", "FAILSAFE"]))
    assert m["faults_unjudged"] == 1 and m["fault_reactions_missing"] == 0
    sync = Fault("frame.SYNC", "drop", 100, 150)  # outside the documented table
    assert judge(sync, entry(sync, ["FAILSAFE"]))["faults_unjudged"] == 1


def test_a_stuck_fin_must_raise_not_following_only_when_it_did_not_follow() -> None:
    """The stern 4° from its command for 60 periods: FIN_NOT_FOLLOWING documented, due after
    FS_FOLLOW_N + 2 periods; 1° away: no bit documented (a raised one is a false alarm); at the
    tolerance itself: either."""
    n = Params().follow_periods
    f = Fault("fin.stern", "stuck", 100, 300)
    far = rec(gap={k: math.radians(4.0) for k in range(150, 210)})
    exp = reactions.expected(f, far, PSI_ZDOT, P, 600)
    assert exp.reaction == "not_following"
    assert exp.within_s == pytest.approx((150 - 100 + n + 1 + 2) * P)
    bit = {"FIN_NOT_FOLLOWING": (150 - 100 + n) * P}
    assert judge(f, entry(f, bits=["FIN_NOT_FOLLOWING"], bit_after=bit), far)[
        "fault_reactions_missing"] == 0
    assert judge(f, entry(f), far)["fault_reactions_missing"] == 1  # the bit never came
    near = rec(gap={k: math.radians(1.0) for k in range(150, 300)})
    assert judge(f, entry(f), near)["fault_reactions_missing"] == 0
    assert judge(f, entry(f, bits=["FIN_NOT_FOLLOWING"], bit_after=bit), near)[
        "fault_reactions_missing"] == 1  # a false alarm
    edge = rec(gap={k: FOLLOW_TOLERANCE_RAD for k in range(150, 300)})
    for e in (entry(f), entry(f, bits=["FIN_NOT_FOLLOWING"], bit_after=bit)):
        assert judge(f, e, edge)["fault_reactions_missing"] == 0
    # a fin-not-following fault must not fail the loop safe
    assert judge(f, entry(f, ["ACTIVE", "FAILSAFE"], bits=["FIN_NOT_FOLLOWING"],
                          bit_after=bit), far)["fault_reactions_missing"] == 1


def test_lost_fin_commands_time_the_servos_out_and_a_reset_goes_to_standby() -> None:
    drop = Fault("frame.FIN_CMD", "drop", 100, 130)
    assert judge(drop, entry(drop), rec(timeout_at=104))["fault_reactions_missing"] == 0
    assert judge(drop, entry(drop), rec())["fault_reactions_missing"] == 1  # no timeout
    assert judge(drop, entry(drop), rec(timeout_at=120))["fault_reactions_missing"] == 1
    reset = Fault("firmware", "reset", 100, 101)
    ok = entry(reset, ["STANDBY", "ACTIVE"], {"STANDBY": 0.0, "ACTIVE": 2.0})
    assert judge(reset, ok)["fault_reactions_missing"] == 0
    assert judge(reset, entry(reset))["fault_reactions_missing"] == 1  # never in STANDBY


def test_recovery_and_the_failsafes_a_fault_explains() -> None:
    """Not back in ACTIVE without a bit at the window's end: unrecovered. A failsafe event
    inside a fault's span (from the period before its start, where the SYNC watchdog stamps
    it, to 2 s after its end) is the fault's; one elsewhere is unexplained."""
    bus = Fault("bus", "off", 100, 150)
    e = entry(bus, ["ACTIVE", "FAILSAFE", "ACTIVE"], {"ACTIVE": 0.0, "FAILSAFE": 5.1},
              ["SENSOR_STALE"])
    events = [{"t_s": 9.9, "kind": "failsafe"}, {"t_s": 16.9, "kind": "sensor_implausible"},
              {"t_s": 17.5, "kind": "active"}, {"t_s": 40.0, "kind": "operator_lost"}]
    m = judge(bus, e, events=events)
    assert m["fault_reactions_missing"] == 0 and m["unexplained_failsafes"] == 1
    assert m["faults_unrecovered"] == 0
    e["reaction"]["recovered"] = False
    assert judge(bus, e)["faults_unrecovered"] == 1
    assert reactions.judge([], [], rec(), PSI_ZDOT, P, events)["unexplained_failsafes"] == 4 - 1


def test_the_controlled_channels_come_from_the_image(img_path) -> None:
    """The outputs' channels, and the pitch loop's θ when the image has the loop."""
    from finhil.firmware_sim.image import load as load_image

    img = load_image(img_path)
    assert img.pitch_loop is not None
    assert reactions.controlled_channels(img) == PSI_ZDOT | {"theta"}
    assert reactions.controlled_channels(dataclasses.replace(img, pitch_loop=None)) == PSI_ZDOT
