"""The ground station's cheap paths (issue 21 §2): a player reads only the packets it uses
(stepped over by their MAVLink 2 headers), and looks its commands up for a run of periods at
once — the same floats as one interpolation per period."""

from __future__ import annotations

import math
import os
import random

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from mavlink_support import encoder
from pymavlink.dialects.v20 import ardupilotmega as mav

from finhil.tools.console.station import _packets_of
from finhil.tools.session.player import PLAYER_READS, ScenarioPlayer
from finhil.tools.session.scenario import load

SHIPPED = ("appendix-c", "nominal-small", "table-5-1", "turn-2dps")


def _link(key: bytes | None = None) -> mav.MAVLink:
    return encoder(1, 1, key, timestamp=1)


@pytest.mark.parametrize("key", [None, bytes(range(32))], ids=["unsigned", "signed"])
def test_only_the_packets_asked_for_are_kept(key):
    m = _link(key)
    packets = [bytes(mav.MAVLink_system_time_message(5, 100).pack(m)),
               bytes(mav.MAVLink_named_value_float_message(100, b"psidot", 0.1).pack(m)),
               bytes(mav.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3).pack(m)),
               bytes(mav.MAVLink_attitude_message(100, 0, 0, 0, 0, 0, 0).pack(m))]
    ids = frozenset({mav.MAVLINK_MSG_ID_SYSTEM_TIME, mav.MAVLINK_MSG_ID_HEARTBEAT})
    assert _packets_of(b"".join(packets), ids) == packets[0] + packets[2]
    assert _packets_of(packets[1], ids) == b""
    assert _packets_of(packets[0], ids) == packets[0]
    cut = b"".join(packets)[:-3]  # a cut packet: the parser's business, all of it
    assert _packets_of(cut, ids) == cut
    assert _packets_of(b"\xfe\x09garbage", ids) == b"\xfe\x09garbage"


def test_the_player_reads_what_it_uses():
    assert {"SYSTEM_TIME", "HEARTBEAT", "STATUSTEXT"} <= set(PLAYER_READS)
    for name in PLAYER_READS:
        assert hasattr(mav, f"MAVLINK_MSG_ID_{name}")


@pytest.mark.parametrize("name", SHIPPED)
def test_commands_looked_up_ahead_are_the_interpolation(name):
    scen = load(name)
    rng = random.Random(7)
    ts = [k * 0.1 for k in range(0, round(scen.duration_s * 10) + 20)] + [
        rng.uniform(-5, scen.duration_s + 5) for _ in range(500)]
    assert scen.commands_many(ts) == [scen.commands(t) for t in ts]
    assert scen.commands_many(np.array(ts[:5])) == [scen.commands(t) for t in ts[:5]]


class _Clock:  # a ground station as far as the player reads it
    def __init__(self):
        self.vehicle_time_ms = None
        self.sent = []

    def drain(self):
        pass

    def heartbeat(self):
        pass

    def arm(self, arm=True):
        pass

    def setpoint(self, a, b):
        self.sent.append((a, b))


@pytest.mark.parametrize("name", SHIPPED)
def test_the_player_sends_what_it_sent_before(name):
    """Pumped as a lockstep run pumps it, SYSTEM_TIME every tenth period: the setpoints are the
    ones scen.commands gives at each period's time."""
    scen = load(name)
    g = _Clock()
    player = ScenarioPlayer(g, scen, 0.1, 15.4)
    want = []
    last, last_s = None, -1e9
    seen, since = None, 0
    for k in range(round(scen.duration_s * 10)):
        if k % 10 == 1:
            g.vehicle_time_ms = (k - 1) * 100
        player.pump()
        if g.vehicle_time_ms != seen:
            seen, since = g.vehicle_time_ms, 0
        else:
            since += 1
        t = 0.0 if seen is None else seen / 1000.0 + (1 + since) * 0.1
        a, b = scen.commands(t)
        if scen.controller == "r-theta":
            b = -15.4 * math.sin(b)
        if (a, b) != last or t - last_s >= 1.0 - 1e-9:
            want.append((a, float(b)))
            last, last_s = (a, b), t
    assert g.sent == want
