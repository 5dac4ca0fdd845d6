"""Benchmark of the wire (issue 6 §7): encode + decode cost per frame for every frame type,
frames per second through python-can's virtual bus between two connections, and the same
through SocketCAN where vcan0 exists (inside the VM harness the figure only proves it works).

    python bench/bench_bus.py [--socketcan]
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time

from finhil.bus.codec import Decoder, Encoder, layouts


def _values(name: str) -> dict[str, int]:
    lay = layouts()[name]
    return {s.name: 0 for s in lay.signals if s.name not in (lay.crc, lay.counter)}


def codec_costs(repeat: int = 5, number: int = 4096) -> dict[str, tuple[float, float]]:
    """Best of `repeat` means over `number` frames: encode, and decode of frames whose counters
    advance (so every decode runs to the end: CRC, counter, range checks, physical values)."""
    out = {}
    for name in layouts():
        vals = _values(name)
        enc_t, dec_t = [], []
        for _ in range(repeat):
            enc = Encoder()
            t0 = time.perf_counter()
            msgs = [enc.encode(name, {**vals, "Tick": i % 256} if "Tick" in vals else vals,
                               raw=True) for i in range(number)]
            enc_t.append((time.perf_counter() - t0) / number)
            dec = Decoder(physical=True)
            t0 = time.perf_counter()
            ok = sum(dec.decode(m) is not None for m in msgs)
            dec_t.append((time.perf_counter() - t0) / number)
            assert ok == number or not layouts()[name].counter, (name, ok)
        out[name] = (min(enc_t) * 1e6, min(dec_t) * 1e6)
    return out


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
    costs = codec_costs()
    print(f"{'frame':<15}{'encode µs':>11}{'decode µs':>11}")
    for name, (e, d) in costs.items():
        print(f"{name:<15}{e:11.2f}{d:11.2f}")
    print(f"median over frame types: encode {statistics.median(c[0] for c in costs.values()):.2f}"
          f" µs, decode {statistics.median(c[1] for c in costs.values()):.2f} µs")
    runs = [throughput("virtual:bench-bus") for _ in range(3)]
    print(f"virtual bus, one sender thread to one reader thread: median "
          f"{statistics.median(runs):,.0f} frames/s over 3 runs of 20 000")
    if args.socketcan:
        runs = [throughput("socketcan:vcan0", 5000) for _ in range(3)]
        print(f"socketcan vcan0: median {statistics.median(runs):,.0f} frames/s")


if __name__ == "__main__":
    main()
