"""The time master's one path, with and without faults on purpose at its port: what it sends,
what it takes, what it hands back and how it counts each period (cooperative, on the in-process
lockstep bus: the node answers inside `after_sync`, so no period waits on the wall clock)."""

from __future__ import annotations

import itertools

import can

from finhil.bus.codec import Decoder, Encoder
from finhil.bus.inprocess import LockstepBus
from finhil.bus.lockstep import TimeMaster
from finhil.bus.wire import WIRE
from finhil.plant.faults import Fault, FaultSet
from finhil.plant.port import FaultPort

TICKS = WIRE.modulus("FIN_CMD", "Tick")  # FIN_CMD.Tick wraps here

_CHANNELS = itertools.count()


class _Node:
    """The firmware's role: reads every frame of the period and answers its SYNC with FW_STATUS
    then FIN_CMD(tick), except in `silent` periods; notes the IDs it got per SYNC seen."""

    def __init__(self, bus: can.BusABC, silent: set[int]) -> None:
        self.bus, self.silent = bus, silent
        self.enc, self.dec = Encoder(), Decoder()
        self.got: list[list[int]] = []  # the IDs of each period, as the wire carried them

    def after_sync(self) -> None:
        ids, tick = [], None
        while (msg := self.bus.recv(0)) is not None:
            ids.append(msg.arbitration_id)
            fr = self.dec.decode(msg)
            if fr is not None and fr.name == "SYNC":
                tick = fr.raw["Tick"]
        self.got.append(ids)
        if tick is None or tick in self.silent:
            return
        self.bus.send(self.enc.encode("FW_STATUS", {"State": 2, "Faults": 0, "SatState": 0,
                                                    "SatRate": 0, "SatPos": 0,
                                                    "StepTimeUs": 10}))
        self.bus.send(self.enc.encode("FIN_CMD", {"Tick": tick % TICKS, "Stern": 0.0,
                                                  "Rudder": 0.0, "Sail": 0.0}))


def _run(faults: list[Fault], periods: int, silent: set[int] = frozenset()):
    """Run `periods` periods; (what each returned, the tap's calls, the master, the node)."""
    channel = f"lockstep-master-{next(_CHANNELS)}"
    master_bus, node_bus = LockstepBus(channel), LockstepBus(channel)
    enc = Encoder()
    node = _Node(node_bus, silent)
    taps: list[tuple[int, list[int], bool]] = []
    ids = {m.name: m.frame_id for m in enc.db.messages}
    port = FaultPort(FaultSet(faults), ids) if faults else None
    tick = 0

    def tap(msgs: list[can.Message], sent: bool) -> None:
        taps.append((tick, [m.arbitration_id for m in msgs], sent))

    # answered periods: as long as they take (60 s only ends a broken test); a silent node's
    # period: no wait (nothing will come)
    m = TimeMaster(master_bus, enc, Decoder(accept={"FIN_CMD", "FW_STATUS"}), period_s=0.1,
                   timeout_s=60.0, after_sync=node.after_sync, tap=tap, port=port)
    out = []
    try:
        for tick in range(periods):
            m.timeout_s = 0.0 if tick in silent else 60.0
            out.append([(f.name, f.raw.get("Tick")) for f in m.period(
                tick, [enc.encode("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.0})])])
    finally:
        master_bus.shutdown()
        node_bus.shutdown()
    return out, taps, m, node, ids


def test_without_faults_the_answer_comes_last_and_the_tap_sees_the_wire():
    got, taps, m, node, ids = _run([], 3)
    assert got == [[("FW_STATUS", None), ("FIN_CMD", k)] for k in range(3)]
    sens, sync, status, cmd = ids["SENS_RATES"], ids["SYNC"], ids["FW_STATUS"], ids["FIN_CMD"]
    assert node.got == [[sens, sync]] * 3
    assert taps == [e for k in range(3) for e in (
        (k, [sens, sync], True), (k, [status], False), (k, [cmd], False))]
    assert (m.stats.periods, m.stats.answered, m.stats.missing, m.stats.faulted) == (3, 3, 0, 0)


def test_faults_at_the_port_end_the_period_at_once_and_are_counted():
    """Each fault that takes this period's SYNC or answer ends the wait at once (faulted, and
    missing); a delayed answer comes back at its tick, first; the tap logs what the port put on
    or took from the wire."""
    faults = [Fault("frame.SYNC", "drop", 1, 2), Fault("frame.FIN_CMD", "drop", 2, 3),
              Fault("frame.FIN_CMD", "corrupt", 3, 4), Fault("frame.FIN_CMD", "delay", 4, 5, 2.0),
              Fault("bus", "off", 7, 8)]
    got, taps, m, node, ids = _run(faults, 9, silent={5})
    status, cmd = ("FW_STATUS", None), ("FIN_CMD",)
    assert got == [
        [status, (*cmd, 0)],
        [],  # SYNC dropped: the node never ran a step
        [status],  # the answer dropped
        [status],  # the answer corrupted: rejected by the E2E check
        [status],  # the answer held back two periods
        [],  # the node silent: missing after the (zero) timeout, not faulted
        [(*cmd, 4), status, (*cmd, 6)],  # the held answer first, released at its tick
        [],  # the bus off: nothing sent, no SYNC
        [status, (*cmd, 8)],
    ]
    sens, sync = ids["SENS_RATES"], ids["SYNC"]
    assert node.got == [[sens, sync], [sens], [sens, sync], [sens, sync], [sens, sync],
                        [sens, sync], [sens, sync], [], [sens, sync]]
    sent = {k: i for k, i, s in taps if s}
    assert sent == {k: i for k, i in enumerate(node.got) if i}  # the tap saw the wire
    received = [(k, i) for k, i, s in taps if not s]
    fin = ids["FIN_CMD"]
    assert [k for k, i in received if i == [fin]] == [0, 3, 6, 6, 8]  # corrupted one logged
    assert (m.stats.periods, m.stats.answered, m.stats.late) == (9, 3, 0)
    assert (m.stats.missing, m.stats.faulted) == (6, 5)
    assert m.port.counts == {"dropped": 2, "delayed": 1, "corrupted": 1, "bus_off": 2}
