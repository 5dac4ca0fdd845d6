"""The firmware node: the application on a CAN bus. Frames in, one step per SYNC, frames out.

The same code runs in every mode: `service` processes what has arrived (pumped by the time
master when both nodes share one process, cooperative and deterministic), `run` loops on its own
(a separate OS process, e.g. over socketcan). Its answer to SYNC(k) is FW_STATUS, the heartbeat
once a second, and last FIN_CMD with tick k — the frame the master waits for.

    python -m firmware_sim.node --image fw-image.json --can socketcan:vcan0 [--arm]
"""

from __future__ import annotations

import argparse
import signal
import sys

import can

from finhil.bus.codec import Decoder, Encoder
from finhil.bus.transport import BusError, open_bus
from finhil.firmware_sim.app import FirmwareApp, Params, State
from finhil.firmware_sim.image import ImageError, load

READS = {"SYNC", "SENS_RATES", "SENS_ATTITUDE", "SENS_DEPTH", "SENS_SPEED", "FIN_STATUS"}
NMT = {State.BOOT: 0, State.STANDBY: 127, State.ACTIVE: 5, State.FAILSAFE: 4}


class FirmwareNode:
    """FirmwareApp + codecs + a bus."""

    def __init__(self, app: FirmwareApp, bus: can.BusABC, rate_hz: int = 10,
                 command_source=None, link=None, pre_step=None) -> None:
        self.app = app
        self.bus = bus
        self.enc = Encoder()
        self.dec = Decoder(accept=READS, physical=False)  # raw counts: integer firmware
        self.rate_hz = rate_hz
        self.command_source = command_source  # callable(tick) → (counts, counts) | None
        self.link = link  # the MAVLink endpoint (firmware_sim.mavlink_link.MavlinkVehicle)
        self.pre_step = pre_step  # in one process: run the ground station before the step
        self.tick = 0
        self.syncs = 0
        self._pending: list = []  # frames since the last SYNC: they belong to the next one

    def handle(self, msg: can.Message) -> bool:
        """One received frame; True when it was SYNC and the step ran."""
        fr = self.dec.decode(msg)
        if fr is None:
            return False
        if fr.name != "SYNC":
            self._pending.append(fr)
            return False
        self.tick = fr.raw["Tick"]
        for p in self._pending:
            self.app.on_frame(p, self.tick)
        self._pending.clear()
        self.syncs += 1
        if self.pre_step is not None:
            self.pre_step()
        if self.link is not None:
            self.link.poll(self.tick)
        if self.command_source is not None:
            cmd = self.command_source(self.tick)
            if cmd is not None:
                self.app.set_command(cmd, self.tick)
        out = self.app.on_sync(self.tick)
        self.bus.send(self.enc.encode("FW_STATUS", self.app.status_raw(), raw=True))
        if self.tick % self.rate_hz == 0:
            self.bus.send(self.enc.encode("HB_FIRMWARE", {"NmtState": NMT[self.app.state]},
                                          raw=True))
        if out is not None:
            self.bus.send(self.enc.encode("FIN_CMD", out, raw=True))
        if self.link is not None:
            self.link.telemetry(self.tick)
        return True

    def service(self) -> None:
        """Process every frame already received (the cooperative, in-process mode)."""
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return
            self.handle(msg)

    def run(self, stop=lambda: False, watchdog_s: float = 1.0) -> None:
        """Loop until `stop()` (its own thread or OS process). Without SYNC for `watchdog_s` of
        wall time the application goes to FAILSAFE and the node keeps reporting FW_STATUS and its
        heartbeat once per watchdog period."""
        import time

        # CANopen boot-up: a heartbeat with NMT state 0 tells the time master this node is there
        self.bus.send(self.enc.encode("HB_FIRMWARE", {"NmtState": 0}, raw=True))
        last = time.monotonic()
        reported = last
        while not stop():
            msg = self.bus.recv(timeout=0.1)
            now = time.monotonic()
            if msg is not None and self.handle(msg):
                last = reported = now
            elif now - last > watchdog_s and now - reported > watchdog_s:
                self.app.sync_lost()
                self.bus.send(self.enc.encode("FW_STATUS", self.app.status_raw(), raw=True))
                self.bus.send(self.enc.encode("HB_FIRMWARE", {"NmtState": NMT[self.app.state]},
                                              raw=True))
                reported = now


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="finhil.firmware_sim.node",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--image", required=True)
    ap.add_argument("--can", default="socketcan:vcan0")
    ap.add_argument("--arm", action="store_true", help="arm at the first SYNC")
    ap.add_argument("--scenario", default=None, help="play this scenario's commands (until the "
                    "MAVLink operator link replaces it)")
    ap.add_argument("--controller", default=None)
    ap.add_argument("--mavlink", default=None, metavar="ENDPOINT",
                    help="the operator link, e.g. udpout:127.0.0.1:14550")
    ap.add_argument("--mavlink-key", default=None, metavar="FILE")
    ap.add_argument("--tlog", default=None, metavar="FILE")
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
    app = FirmwareApp(img, Params())
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    node = FirmwareNode(app, bus, img.rate_hz if img else 10)
    if args.mavlink:
        from finhil.firmware_sim.mavlink_link import MavlinkVehicle, load_key

        key = load_key(args.mavlink_key) if args.mavlink_key else None
        node.link = MavlinkVehicle(app, args.mavlink, key=key, tlog=args.tlog,
                                   rate_hz=img.rate_hz if img else 10,
                                   controller=img.raw["controller"] if img else "psi-zdot")
    play = None
    if args.scenario and img is not None:
        from finhil.tools.session.run import command_counts
        from finhil.tools.session.scenario import load as load_scenario

        scen = load_scenario(args.scenario)
        play = command_counts(img, scen.for_controller(args.controller or scen.controller))
    armed = []

    def src(tick):
        if args.arm and not armed:
            app.arm(tick)
            armed.append(1)
        return play(tick) if play is not None else None
    node.command_source = src
    try:
        node.run(stop=lambda: bool(stopping))
    except KeyboardInterrupt:
        pass
    finally:
        if node.link is not None:
            node.link.close()
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
