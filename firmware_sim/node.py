"""The firmware node: the application on a CAN bus. Frames in, one step per SYNC, frames out.

The same code runs in every mode: `service` processes what has arrived (pumped by the time
master when both nodes share one process, cooperative and deterministic), `run` loops on its own
(a separate OS process, e.g. over socketcan). Its answer to SYNC(k) is FW_STATUS, the heartbeat
once a second, and last FIN_CMD with tick k — the frame the master waits for.

    python -m finhil.firmware_sim.node --image fw-image.json --can socketcan:vcan0 [--lockstep]

Its commands come only from the bus: the command computer's OP_CMD (arm, disarm, the commanded
outputs) and OP_PARAM frames (`firmware_sim.command_computer`), as any fin controller's would.

In real time the node times its steps and watches SYNC on the wall clock; with `--lockstep`
(the session's time master waits for every answer) its only clock is SYNC itself, as in every
lockstep mode: a step takes no simulated time and SYNC is never late.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Callable

import can

from finhil.bus.codec import Decoder, Encoder
from finhil.bus.transport import BusError, accept_only, open_bus
from finhil.bus.wire import WIRE
from finhil.firmware_sim.app import FirmwareApp, Params, State
from finhil.firmware_sim.image import ImageError, load
from finhil.firmware_sim.schedule import ScheduledCompensator

# HB_FIRMWARE: its first heartbeat (NMT state BOOT_UP) says the node is up
BOOT_UP_ID = WIRE.frame_id("HB_FIRMWARE")
READS = {"SYNC", "SENS_RATES", "SENS_ATTITUDE", "SENS_DEPTH", "SENS_SPEED", "FIN_STATUS", "NMT",
         "OP_CMD", "OP_PARAM"}
NODE_ID = WIRE.node_id("HB_FIRMWARE")  # CANopen node ID of the fin controller
NMT_RESET_NODE = WIRE.choices("NMT", "Command")["RESET_NODE"]
SYNC_WATCHDOG_S = 1.0  # no SYNC for this long: FAILSAFE (the time master is gone)
_NMT_STATE = WIRE.choices("HB_FIRMWARE", "NmtState")
NMT_BOOT_UP = _NMT_STATE["BOOT_UP"]
# the application's state → the heartbeat's NMT state (by the DBC's names)
NMT = {state: _NMT_STATE[name] for state, name in (
    (State.BOOT, "BOOT_UP"), (State.STANDBY, "PRE_OPERATIONAL"), (State.ACTIVE, "OPERATIONAL"),
    (State.FAILSAFE, "STOPPED"))}


class FirmwareNode:
    """FirmwareApp + codecs + a bus."""

    def __init__(self, app: FirmwareApp, bus: can.BusABC, rate_hz: int) -> None:
        self.app = app
        self.bus = bus
        self.enc = Encoder()
        self._status_frame = self.enc.encoder("FW_STATUS", raw=True)
        self._cmd_frame = self.enc.encoder("FIN_CMD", raw=True)
        self.dec = Decoder(accept=READS, physical=False)  # raw counts: integer firmware
        # a CAN controller's acceptance filters: only the frames the node reads reach it
        self.filtered = accept_only(bus, [m.frame_id for m in self.enc.db.messages
                                          if m.name in READS])
        self.rate_hz = rate_hz
        self.tick = 0
        self.syncs = 0
        self.resets = 0
        self._pending: list = []  # frames since the last SYNC: they belong to the next one
        self._reset_pending = False
        # the SYNC watchdog when the node is pumped (inline): the session's clock, or None
        self.clock: Callable[[], float] | None = None
        self.watchdog_s = SYNC_WATCHDOG_S
        self._last_sync = self._reported = None

    def handle(self, msg: can.Message) -> bool:
        """One received frame; True when it was SYNC and the step ran."""
        fr = self.dec.decode(msg)
        if fr is None:
            return False
        if fr.name == "NMT":
            if fr.raw["Command"] == NMT_RESET_NODE and fr.raw["NodeId"] in (0, NODE_ID):
                self._reset_pending = True  # the reset happens at the next SYNC's tick
                self._pending.clear()  # what arrived before it is gone with the RAM
            return False
        if fr.name != "SYNC":
            self._pending.append(fr)
            return False
        self.tick = fr.raw["Tick"]
        if self._reset_pending:
            self._reset_pending = False
            self.resets += 1
            self.app.reboot(self.tick)
            self.bus.send(self.enc.encode("HB_FIRMWARE", {"NmtState": NMT_BOOT_UP}, raw=True))
        for p in self._pending:
            self.app.on_frame(p, self.tick)
        self._pending.clear()
        self.syncs += 1
        out = self.app.on_sync(self.tick)
        send = self.bus.send
        send(self._status_frame(self.app.status_raw()))
        if isinstance(self.app.comp, ScheduledCompensator):  # the gain set in use
            send(self.enc.encode("FW_SCHED", self.app.comp.report(), raw=True))
        if self.tick % self.rate_hz == 0:
            send(self.enc.encode("HB_FIRMWARE", {"NmtState": NMT[self.app.state]}, raw=True))
        if out is not None:
            send(self._cmd_frame(out))
        return True

    def service(self) -> None:
        """Process every frame already received (the cooperative, in-process mode); with a
        `clock`, watch SYNC as `run` does (a fault on purpose may take it)."""
        handled = False
        recv, handle = self.bus.recv, self.handle
        while (msg := recv(0.0)) is not None:
            handled = handle(msg) or handled
        if self.clock is not None:
            self._watch(self.clock(), handled)

    def _watch(self, now: float, handled: bool) -> None:
        """The SYNC watchdog: FAILSAFE after `watchdog_s` without SYNC, then FW_STATUS and the
        heartbeat once per watchdog period."""
        if self._last_sync is None or handled:
            self._last_sync = self._reported = now
        elif now - self._last_sync > self.watchdog_s and now - self._reported > self.watchdog_s:
            self.app.sync_lost()
            self.bus.send(self.enc.encode("FW_STATUS", self.app.status_raw(), raw=True))
            self.bus.send(self.enc.encode("HB_FIRMWARE", {"NmtState": NMT[self.app.state]},
                                          raw=True))
            self._reported = now

    def run(self, stop: Callable[[], bool] = lambda: False,
            watchdog_s: float = SYNC_WATCHDOG_S,
            clock: Callable[[], float] = time.monotonic) -> None:
        """Loop until `stop()` (its own thread or OS process). Without SYNC for `watchdog_s` on
        `clock` (the wall clock in real time, the session's simulated clock in lockstep) the
        application goes to FAILSAFE and the node keeps reporting FW_STATUS and its heartbeat
        once per watchdog period."""
        # CANopen boot-up: a heartbeat with NMT state 0 tells the time master this node is there
        self.bus.send(self.enc.encode("HB_FIRMWARE", {"NmtState": NMT_BOOT_UP}, raw=True))
        self.watchdog_s = watchdog_s
        self._watch(clock(), True)
        while not stop():
            msg = self.bus.recv(timeout=0.1)
            self._watch(clock(), msg is not None and self.handle(msg))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="finhil.firmware_sim.node",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--image", required=True)
    ap.add_argument("--can", default="socketcan:vcan0")
    ap.add_argument("--lockstep", action="store_true",
                    help="the time master waits for every answer: SYNC is the only clock")
    args = ap.parse_args(argv)
    try:
        img = load(args.image)
    except ImageError as exc:
        sys.stderr.write(f"firmware: refusing image: {exc}\n")
        img = None
    try:
        bus = open_bus(args.can)
    except BusError as exc:
        sys.stderr.write(f"firmware: {exc}\n")
        return 2
    app = FirmwareApp(img, Params(), step_timer=None if args.lockstep else time.perf_counter_ns)
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    rate_hz = img.rate_hz if img else 1  # without an image: heartbeats once per SYNC
    node = FirmwareNode(app, bus, rate_hz)
    clock = (lambda: node.tick * img.period_s) if args.lockstep and img else time.monotonic
    try:
        node.run(stop=lambda: bool(stopping), clock=clock)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
