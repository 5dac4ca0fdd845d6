"""Benchmark of the wire (issue 6 §7, issue 21 §1 and §4): encode + decode cost per frame for
every frame type (the compiled codecs and the generic reference), the per-frame cost of each
layer of the lockstep bus stack against what it replaced (codec, transport, candump log,
telemetry tap front end), frames per second through python-can's virtual bus between two
threads, and the same through SocketCAN where vcan0 exists (inside the VM harness the figure
only proves it works).

    python bench/bench_bus.py [--socketcan]

Each figure is the best of several batches of CPU time of the calling thread (time.thread_time:
a loaded machine deschedules the process, which this does not count).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

import can

from finhil.bus.codec import Decoder, Encoder, layouts

# one control period's traffic (appendix-c, lockstep): what the plant sends, SYNC, the answer
PERIOD = ("SENS_RATES", "SENS_ATTITUDE", "SENS_DEPTH", "SENS_SPEED", "FIN_STATUS", "DIAG_POS_XY",
          "DIAG_POS_Z", "DIAG_VEL", "DIAG_RATES", "DIAG_ATT", "SYNC", "FW_STATUS", "FIN_CMD")


def _values(name: str) -> dict[str, int]:
    lay = layouts()[name]
    return {s.name: 0 for s in lay.signals if s.name not in (lay.crc, lay.counter)}


def _best(fn, number: int, repeat: int = 7) -> float:
    """Best seconds per item of `fn(number)` over `repeat` batches (thread CPU time)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.thread_time()
        fn(number)
        best = min(best, (time.thread_time() - t0) / number)
    return best


def codec_costs(number: int = 4096) -> dict[str, tuple[float, float, float, float]]:
    """Per frame type, µs: compiled encode, reference encode, compiled decode, reference decode
    (decoding frames whose counters advance, so every decode runs to the end: CRC, counter,
    range checks, physical values)."""
    out = {}
    for name in layouts():
        vals = _values(name)
        seq = [{**vals, "Tick": i % 256} if "Tick" in vals else vals for i in range(number)]
        enc = Encoder()
        msgs = [enc.encode(name, v, raw=True) for v in seq]

        def encode(n, f=None, seq=seq, name=name):
            for v in seq[:n]:
                f(name, v, raw=True)

        def decode(n, f=None, msgs=msgs):
            for m in msgs[:n]:
                f(m)

        e_fast = _best(lambda n: encode(n, Encoder().encode), number)
        e_ref = _best(lambda n: encode(n, Encoder().encode_reference), number)
        d_fast = _best(lambda n: decode(n, Decoder().decode), number)
        d_ref = _best(lambda n: decode(n, Decoder().decode_reference), number)
        out[name] = (e_fast * 1e6, e_ref * 1e6, d_fast * 1e6, d_ref * 1e6)
    return out


def _encode_cost(f, values: dict, n_frames: int) -> float:
    """Seconds per frame of encoder `f` over the period's traffic."""
    def run(n):
        for _ in range(n // len(PERIOD)):
            for name in PERIOD:
                f(name, values[name], raw=True)
    return _best(run, n_frames)


def _transport_cost(spec: str, msgs: list, n_frames: int) -> float:
    """Seconds per frame of one send and one receive on the bus `spec`, in the same thread."""
    from finhil.bus.transport import open_bus

    tx, rx = open_bus(spec), open_bus(spec)

    def run(n):
        for _ in range(n // len(msgs)):
            for m in msgs:
                tx.send(m)
            while rx.recv(0.0) is not None:
                pass
    try:
        return _best(run, n_frames)
    finally:
        tx.shutdown()
        rx.shutdown()


def _decode_cost(attr: str, stream: list, n_frames: int) -> float:
    """Seconds per frame of a fresh decoder's method `attr` over `stream`."""
    def run(n):
        f = getattr(Decoder(), attr)
        for m in stream[:n]:
            f(m)
    return _best(run, n_frames)


def _log_costs(d: Path, msgs: list, n_frames: int) -> tuple[float, float]:
    """Seconds per frame of the candump log: CandumpLog.log_frames / can.Logger with a
    can.Message built per frame."""
    from finhil.bus.transport import CandumpLog

    def candump(n):
        log = CandumpLog(d / "a.log")
        for k in range(n // len(msgs)):
            log.log_frames(1767225600.0 + 0.1 * k, msgs, False, "vcan0")
        log.stop()

    def logger(n):
        log = can.Logger(str(d / "b.log"))
        for k in range(n // len(msgs)):
            ts = 1767225600.0 + 0.1 * k
            for m in msgs:
                log.on_message_received(can.Message(
                    timestamp=ts, arbitration_id=m.arbitration_id, data=m.data,
                    is_extended_id=m.is_extended_id, is_rx=False, channel="vcan0"))
        log.stop()

    return _best(candump, n_frames), _best(logger, n_frames)


def layer_costs(periods: int = 300) -> dict[str, tuple[float, float]]:
    """Per frame of a period's traffic (PERIOD), µs, each layer now and what it replaced:
    encode (compiled / reference), transport (the lockstep bus / python-can's virtual bus: one
    send and one receive in the same thread), decode (compiled / reference), the candump log
    (CandumpLog.log_frames / a can.Message built per frame for can.Logger) and the telemetry
    tap's front end (its share of the log's batches / one packed record per frame)."""
    enc = Encoder()
    values = {n: _values(n) for n in PERIOD}
    n_frames = periods * len(PERIOD)
    out = {}
    out["encode"] = (_encode_cost(Encoder().encode, values, n_frames) * 1e6,
                     _encode_cost(Encoder().encode_reference, values, n_frames) * 1e6)
    msgs = [enc.encode(name, values[name], raw=True) for name in PERIOD]
    out["transport"] = (_transport_cost("lockstep:bench-bus", msgs, n_frames) * 1e6,
                        _transport_cost("virtual:bench-bus", msgs, n_frames) * 1e6)
    stream = []
    for _ in range(periods):
        stream += [enc.encode(name, values[name], raw=True) for name in PERIOD]
    out["decode"] = (_decode_cost("decode", stream, n_frames) * 1e6,
                     _decode_cost("decode_reference", stream, n_frames) * 1e6)
    with tempfile.TemporaryDirectory() as d:
        fast, ref = _log_costs(Path(d), msgs, n_frames)
        out["candump log"] = (fast * 1e6, ref * 1e6)
        out["tap front end"] = tap_costs(Path(d), msgs, periods)
    return out


def tap_costs(d: Path, msgs: list, periods: int) -> tuple[float, float]:
    """The telemetry tap's front end per frame, µs of this process's CPU time (its feeder
    thread included; the worker process not): following a candump log (its batches: the log's
    own cost taken off) / as a listener handed every frame (one packed record each)."""
    from finhil.bus.transport import CandumpLog
    from finhil.tools.telemetry.tap import TelemetryTap

    n = periods * len(msgs)

    def drained(tap):
        while not tap._queue.empty():
            time.sleep(0.001)

    def run(follow: bool, with_tap: bool) -> float:
        tap = TelemetryTap(d / "t.rrd") if with_tap else None
        try:
            log = CandumpLog(d / "t.log", followers=[tap] if follow and tap else [])
            t0 = time.process_time()
            for k in range(periods):
                ts = 1767225600.0 + 0.1 * k
                if follow:
                    log.log_frames(ts, msgs, False, "vcan0")
                else:
                    for m in msgs:
                        tap.on_message_received(can.Message(
                            timestamp=ts, arbitration_id=m.arbitration_id, data=m.data,
                            is_extended_id=m.is_extended_id, is_rx=False, channel="vcan0"))
            log.write_batch()
            if tap is not None:
                with tap._lock:
                    tap._ship(time.monotonic())
                drained(tap)
            return (time.process_time() - t0) / n
        finally:
            log.followers = []
            log.stop()
            if tap is not None:
                tap.stop()

    alone = min(run(True, False) for _ in range(3))
    following = min(run(True, True) for _ in range(3)) - alone
    per_frame = min(run(False, True) for _ in range(3))
    return max(0.0, following) * 1e6, per_frame * 1e6


def throughput(spec: str, n: int = 20000) -> float:
    from finhil.bus.transport import open_bus

    tx, rx = open_bus(spec), open_bus(spec)
    msg = Encoder().encode("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.0})
    got = 0
    done = threading.Event()

    def reader():
        nonlocal got
        while got < n:
            if rx.recv(timeout=2.0) is None:
                break
            got += 1
        done.set()

    th = threading.Thread(target=reader)
    th.start()
    t0 = time.perf_counter()
    for _ in range(n):
        tx.send(msg)
    done.wait(30)
    dt = time.perf_counter() - t0
    th.join()
    tx.shutdown()
    rx.shutdown()
    return got / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--socketcan", action="store_true", help="also measure socketcan:vcan0")
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores); "
          "µs of thread CPU time, best of 7 batches")
    costs = codec_costs()
    print(f"{'frame':<15}{'encode µs':>11}{'(reference)':>13}{'decode µs':>11}{'(reference)':>13}")
    for name, (e, er, d, dr) in costs.items():
        print(f"{name:<15}{e:11.2f}{er:13.2f}{d:11.2f}{dr:13.2f}")
    med = [statistics.median(c[i] for c in costs.values()) for i in range(4)]
    print(f"median over frame types: encode {med[0]:.2f} µs ({med[1]:.2f} reference), "
          f"decode {med[2]:.2f} µs ({med[3]:.2f} reference)")
    layers = layer_costs()
    print(f"\nper frame of a lockstep period's traffic ({len(PERIOD)} frames), by layer:")
    print(f"{'layer':<15}{'now µs':>9}{'before µs':>11}{'ratio':>8}   before = what it replaced")
    replaced = {"encode": "the generic encoder (reference)",
                "transport": "python-can virtual bus (queue + deep copy)",
                "decode": "the generic decoder (reference)",
                "candump log": "can.Message per frame into can.Logger",
                "tap front end": "a can.Message per frame, packed (feeder thread incl.)"}
    total_now = total_before = 0.0
    for name, (now, before) in layers.items():
        total_now += now
        total_before += before
        ratio = before / now if now > 0.005 else float("inf")
        print(f"{name:<15}{now:9.2f}{before:11.2f}{ratio:8.1f}   {replaced[name]}")
    print(f"{'all layers':<15}{total_now:9.2f}{total_before:11.2f}"
          f"{total_before / total_now:8.1f}")
    runs = [throughput("virtual:bench-bus") for _ in range(3)]
    print(f"\nvirtual bus, one sender thread to one reader thread: median "
          f"{statistics.median(runs):,.0f} frames/s over 3 runs of 20 000")
    runs = [throughput("lockstep:bench-bus") for _ in range(3)]
    print(f"lockstep bus, the same two threads: median {statistics.median(runs):,.0f} frames/s")
    if args.socketcan:
        runs = [throughput("socketcan:vcan0", 5000) for _ in range(3)]
        print(f"socketcan vcan0: median {statistics.median(runs):,.0f} frames/s")


if __name__ == "__main__":
    main()
