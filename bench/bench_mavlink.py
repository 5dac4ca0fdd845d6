"""Benchmark of the operator link (issue 8 §8): command-to-fin latency in real-time mode.

The setup of `finhil sim` in one process: the plant node is the real-time time master (SYNC at
10 Hz by the wall clock) in the main thread with the command computer (its MavlinkVehicle, its
OP_CMD before each SYNC), the firmware node runs its own loop in a thread, both on the in-process
virtual bus; a pymavlink ground station thread
arms the vehicle, then sends SET_POSITION_TARGET_LOCAL_NED setpoints with distinct bearing
rates at random times (gaps uniform in 0.12-0.32 s, so one period never carries two).

Timestamps (time.perf_counter_ns, one clock for all threads):
- sent:      just before the ground station's sendto (loopback delivery takes microseconds);
- received:  when the link has parsed the packet and handed the command to the command
             computer (MavlinkVehicle._command wrapped) — the link reads its socket once per period,
             before the step, so this is also when the packet is taken off the socket;
- fin:       the first FIN_CMD the firmware node puts on the bus (its bus.send wrapped) from a
             step that used the new command: every FIN_CMD after the command was handed over
             and before another replaced it.

Reported, p50 / p99 / max over the samples: received → FIN_CMD (the firmware's own latency:
the rest of the poll, the step, FW_STATUS and FIN_CMD encoding) and sent → FIN_CMD (what an
operator sees: dominated by the wait for the next SYNC, uniform over one period).

With --parts (issue 21 §2), instead: what the lockstep link pays per packet, side by side in
one run — pymavlink's `<msg>_send` against the compiled sender (mavlink_packets) for the
messages a lockstep run sends, pymavlink's parser against the compiled one, and loopback UDP
against the in-process pipe (a datagram there and back, and an empty read); µs per call, the
median of --repeat rounds, and the ratio.

    python bench/bench_mavlink.py [--samples 200] [--seed 1] [--image fw-image.json]
    python bench/bench_mavlink.py --parts [--repeat 5]
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import random
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from finhil.defaults import PSI_ZDOT

os.environ.setdefault("MAVLINK20", "1")


def percentiles(xs_ns: list[int]) -> str:
    """p50 / p99 / max / mean, in µs below 10 ms, else in ms."""
    a = np.array(xs_ns, dtype=float) / 1e3
    unit, scale = ("µs", 1.0) if np.percentile(a, 50) < 1e4 else ("ms", 1e-3)
    p50, p99, mx, mean = (v * scale for v in (np.percentile(a, 50), np.percentile(a, 99),
                                                a.max(), a.mean()))
    return (f"p50 {p50:7.1f} {unit}   p99 {p99:7.1f} {unit}   max {mx:7.1f} {unit}   "
            f"mean {mean:7.1f} {unit}")


def run(img_path: Path, samples: int, seed: int) -> dict:
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from finhil.bus.codec import database
    from finhil.bus.transport import open_bus
    from finhil.firmware_sim.app import FirmwareApp, Params, State
    from finhil.firmware_sim.command_computer import CommandComputer
    from finhil.firmware_sim.image import load as load_image
    from finhil.firmware_sim.mavlink_link import MavlinkVehicle
    from finhil.firmware_sim.node import FirmwareNode
    from finhil.plant.node import NodeConfig, PlantNode
    from finhil.plant.vehicle import load as load_vehicle
    from finhil.tools.console.station import SETPOINT_MASK
    from finhil.tools.session.config import load_config
    from finhil.tools.session.session import free_udp_port

    img = load_image(img_path)
    vehicle = load_vehicle(None)
    fin_id = database().get_message_by_name("FIN_CMD").frame_id
    spec = f"virtual:bench-mavlink-{os.getpid()}"
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                     source_component=190, dialect="ardupilotmega")
    gcs.mav.WIRE_PROTOCOL_VERSION = "2.0"
    app = FirmwareApp(img, Params())
    cc = CommandComputer(img, rate_hz=img.rate_hz)
    link = MavlinkVehicle(cc, f"udpout:127.0.0.1:{port}", rate_hz=img.rate_hz,
                          controller=img.controller)
    fw_bus, plant_bus = open_bus(spec), open_bus(spec)
    node = FirmwareNode(app, fw_bus, img.rate_hz)

    sent: dict[int, int] = {}  # bearing-rate counts → sendto time
    received: dict[int, int] = {}  # → handed to the application
    fin: dict[int, int] = {}  # → first FIN_CMD from a step that used it
    lock = threading.Lock()
    original_command = link._command

    def timed_command(rate: float, depth: float) -> None:
        original_command(rate, depth)
        key = cc.op.command[0]
        if key in sent and key not in received:
            received[key] = time.perf_counter_ns()

    link._command = timed_command
    original_send = fw_bus.send

    def timed_send(msg, timeout=None) -> None:
        original_send(msg, timeout)
        if msg.arbitration_id == fin_id and app.state == State.ACTIVE:
            key = app.op.command[0]
            if key in received and key not in fin:
                fin[key] = time.perf_counter_ns()

    fw_bus.send = timed_send
    lsb = img.outputs[0].lsb
    stop = threading.Event()
    done = threading.Event()

    def operator() -> None:
        gcs.wait_heartbeat(timeout=10)
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        while app.state != State.ACTIVE and not stop.is_set():
            time.sleep(0.01)
        rng = random.Random(seed)
        used: set[int] = set()
        while len(used) < samples and not stop.is_set():
            time.sleep(rng.uniform(0.12, 0.32))
            gcs.recv_match(blocking=False)  # keep the GCS socket drained a little
            while True:
                rate = math.radians(rng.uniform(-2.5, 2.5))
                key = round(rate / lsb)
                if key not in used and key != cc.op.command[0]:
                    break
            used.add(key)
            msg = mav.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mav.MAV_FRAME_LOCAL_NED, SETPOINT_MASK, 0, 0, 0, 0, 0, 0.0, 0, 0, 0, 0,
                rate)
            buf = msg.pack(gcs.mav)
            with lock:
                sent[key] = time.perf_counter_ns()
            gcs.write(buf)
            while gcs.recv_match(blocking=False) is not None:
                pass
        time.sleep(0.5)  # the last one's FIN_CMD
        done.set()

    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)  # as `finhil sim` and `finhil run --realtime` do
    fw_thread = threading.Thread(target=node.run, args=(stop.is_set,), daemon=True)
    op_thread = threading.Thread(target=operator, daemon=True)
    plant = PlantNode(vehicle, plant_bus, load_config(img_path).start_trim(),
                      NodeConfig(period_s=img.period_s, realtime=True, record=False),
                      commander=cc.period)
    fw_thread.start()
    op_thread.start()
    t0 = time.perf_counter()
    try:
        limit = t0 + 30 + samples * 0.5
        while not done.is_set() and time.perf_counter() < limit:
            plant.step()
    finally:
        stop.set()
        fw_thread.join(5)
        op_thread.join(5)
        sys.setswitchinterval(switch)
        link.close()
        gcs.close()
        plant_bus.shutdown()
        fw_bus.shutdown()
    keys = [k for k in sent if k in fin]
    return {"wall_s": time.perf_counter() - t0, "periods": plant.tick, "sent": len(sent),
            "complete": len(keys),
            "received_to_fin": [fin[k] - received[k] for k in keys],
            "sent_to_fin": [fin[k] - sent[k] for k in keys],
            "sent_to_received": [received[k] - sent[k] for k in keys],
            "missing": plant.master.stats.missing, "late": plant.master.stats.late,
            "deadline_misses": app.deadline_misses, "counts": dict(link.counts)}


# what a lockstep run sends (appendix-c: per period 0.5 NAMED_VALUE_FLOAT, 0.15 setpoints,
# per second one of each of the others), with the arguments the link gives them
SENT = {
    "named_value_float": (1234, b"psidot_cmd", 0.0123),
    "set_position_target_local_ned": (0, 1, 1, 1, 0x5C7, 0, 0, 0, 0, 0, 0.1, 0, 0, 0, 0, 0.02),
    "heartbeat": (12, 3, 129, 19, 4),
    "system_time": (1_700_000_000_000_000, 1234),
    "sys_status": (0x2000027, 0x2000027, 0x2000027, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0),
    "attitude": (1234, 0.01, -0.02, 1.5, 0.001, 0.002, -0.003),
    "vfr_hud": (15.4, 15.4, 86, 0, -10.0, 0.01),
    "servo_output_raw": (1234000, 0, 1510, 1490, 1500, 0, 0, 0, 0, 0),
}


def _per_call_us(fn, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n * 1e6


def parts(repeat: int, n: int = 5000) -> list[tuple[str, float, float]]:
    """(what, µs before, µs now) per packet: pymavlink vs compiled, UDP vs the pipe."""
    import socket

    from pymavlink.dialects.v20 import ardupilotmega as mav

    from finhil.firmware_sim.mavlink_packets import Sender, parse_one
    from finhil.firmware_sim.mavlink_pipe import pipe

    class Sink:
        def write(self, buf) -> None:
            pass

    mv = mav.MAVLink(Sink(), 1, 1)
    tx = Sender(mv)
    cases = []
    for name, args in SENT.items():
        cases.append((f"pack {name}", functools.partial(getattr(mv, f"{name}_send"), *args),
                      functools.partial(getattr(tx, f"{name}_send"), *args)))
    packet = mav.MAVLink_set_position_target_local_ned_message(
        *SENT["set_position_target_local_ned"]).pack(mav.MAVLink(Sink(), 255, 190))
    ref, fast = mav.MAVLink(Sink(), 1, 1), mav.MAVLink(Sink(), 1, 1)
    cases.append(("parse set_position_target_local_ned",
                  lambda: ref.parse_buffer(bytearray(packet)), lambda: parse_one(fast, packet)))
    a, b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(
        socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b.bind(("127.0.0.1", 0))
    b.setblocking(False)
    dest = b.getsockname()
    p, q = pipe()

    def udp_empty() -> None:  # as pymavlink's mavudp.recv reads it
        try:  # noqa: SIM105
            b.recvfrom(65535)
        except BlockingIOError:
            pass

    def udp_trip() -> None:
        a.sendto(packet, dest)
        b.recvfrom(65535)

    cases.append(("datagram there and back", udp_trip, lambda: (p.write(packet), q.recv())))
    cases.append(("an empty read", udp_empty, q.recv))
    out = []
    try:
        for what, before, now in cases:
            tb = statistics.median(_per_call_us(before, n) for _ in range(repeat))
            tn = statistics.median(_per_call_us(now, n) for _ in range(repeat))
            out.append((what, tb, tn))
    finally:
        a.close()
        b.close()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--image", default=None, help="a psi-zdot fw-image.json (default: build)")
    ap.add_argument("--parts", action="store_true",
                    help="per-packet costs: pymavlink vs compiled, UDP vs the in-process pipe")
    ap.add_argument("--repeat", type=int, default=5, help="rounds for --parts (median)")
    args = ap.parse_args(argv)
    if args.parts:
        print(f"{'per packet (µs per call, median of ' + str(args.repeat) + ')':42s}"
              f"{'pymavlink/UDP':>14s}{'now':>9s}{'ratio':>8s}")
        for what, before, now in parts(args.repeat):
            print(f"  {what:40s}{before:12.2f}{now:9.2f}{before / now:7.1f}x")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        if args.image:
            img = Path(args.image)
        else:
            from finhil.tools.session.run import prepare

            img = prepare(Path(tmp), PSI_ZDOT, None, None, None)
        r = run(img, args.samples, args.seed)
    print(f"real time, 10 Hz, firmware node in a thread, loopback UDP: {r['complete']} of "
          f"{r['sent']} setpoints reached a FIN_CMD in {r['periods']} periods "
          f"({r['wall_s']:.1f} s wall)")
    print("  packet received by the link -> FIN_CMD on the bus: "
          + percentiles(r["received_to_fin"]))
    print("  ground station sendto       -> FIN_CMD on the bus: " + percentiles(r["sent_to_fin"]))
    print("  ground station sendto       -> link has it       : "
          + percentiles(r["sent_to_received"]))
    print(f"  time master: {r['missing']} missing, {r['late']} late answers; "
          f"{r['deadline_misses']} firmware deadline misses; link counts {r['counts']}")
    return 0 if r["complete"] == r["sent"] else 1


if __name__ == "__main__":
    sys.exit(main())
