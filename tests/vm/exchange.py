"""Two OS processes exchanging every frame type over a real bus through finhil's codecs, with
SYNC lockstep between them (issue 6 §6). Run by `exchange_driver.py` inside the VM (or on a host
with vcan0).

    python tests/vm/exchange.py master|node OUT_DIR PERIODS [SPEC]

The master (the plant's role) sends one of each of its frames every period with values derived
from the tick, then SYNC(tick), and waits for FIN_CMD(tick); the node (the firmware's role)
checks every decoded value against the same derivation and answers FW_STATUS, HB_FIRMWARE and
FIN_CMD. Each writes OUT_DIR/<role>.json.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from finhil.bus.codec import Decoder, Encoder, layouts
from finhil.bus.lockstep import TimeMaster
from finhil.bus.transport import open_bus
from finhil.bus.wire import WIRE

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/: run as a script, too
from wire_support import Follower

MASTER_SENDS = ("SENS_RATES", "SENS_ATTITUDE", "SENS_DEPTH", "SENS_SPEED", "FIN_STATUS",
                "DIAG_POS_XY", "DIAG_POS_Z", "DIAG_VEL", "DIAG_RATES", "DIAG_ATT", "HB_PLANT",
                "HB_SERVO")
NODE_SENDS = ("FW_STATUS", "HB_FIRMWARE", "FIN_CMD")


def raw_values(name: str, tick: int) -> dict[str, int]:
    """Deterministic raw values for a frame at a tick, spread over each signal's range."""
    lay = layouts()[name]
    out = {}
    for i, s in enumerate(lay.signals):
        if s.name in (lay.crc, lay.counter):
            continue
        allowed = dict((n, (a, b)) for n, a, b in lay.allowed)
        a, b = allowed.get(s.name, (s.raw_min, s.raw_max))
        out[s.name] = a + ((tick * 7919 + i * 104729) % (b - a + 1))
    if name == "FIN_CMD":
        out["Tick"] = tick % WIRE.modulus("FIN_CMD", "Tick")
    return out


def master(out: Path, periods: int, spec: str) -> None:
    bus = open_bus(spec)
    enc = Encoder()
    dec = Decoder(accept={"FIN_CMD", "FW_STATUS", "HB_FIRMWARE"})
    m = TimeMaster(bus, enc, dec, period_s=0.1, timeout_s=20.0)
    got: dict[str, int] = {}
    bad = []
    ready = out / "node.ready"  # the node's bus is open: its first SYNC cannot be missed
    end = time.monotonic() + 120
    while not ready.exists() and time.monotonic() < end:
        time.sleep(0.05)
    for k in range(periods):
        frames = [enc.encode(n, raw_values(n, k), raw=True) for n in MASTER_SENDS]
        for fr in m.period(k, frames):
            got[fr.name] = got.get(fr.name, 0) + 1
            if fr.name == "FIN_CMD" and fr.raw != {**fr.raw, **raw_values("FIN_CMD", k)}:
                bad.append((k, fr.name))
    bus.shutdown()
    (out / "master.json").write_text(json.dumps({
        "received": got, "mismatches": bad, "answered": m.stats.answered,
        "missing": m.stats.missing, "late": m.stats.late, "rejected": dict(dec.rejected)}))


def node(out: Path, periods: int, spec: str) -> None:
    bus = open_bus(spec)
    enc = Encoder()
    dec = Decoder()
    f = Follower(bus, dec)
    (out / "node.ready").write_text("")
    got: dict[str, int] = {}
    bad = []
    syncs = 0
    deadline = time.monotonic() + 300
    while syncs < periods and time.monotonic() < deadline:
        tick, frames = f.wait_sync(30.0)
        if tick is None:
            break
        syncs += 1
        got["SYNC"] = got.get("SYNC", 0) + 1
        for fr in frames:
            got[fr.name] = got.get(fr.name, 0) + 1
            want = raw_values(fr.name, tick)
            if any(fr.raw[s] != v for s, v in want.items()):
                bad.append((tick, fr.name))
        for n in NODE_SENDS:
            bus.send(enc.encode(n, raw_values(n, tick), raw=True))
    bus.shutdown()
    (out / "node.json").write_text(json.dumps({"received": got, "mismatches": bad,
                                               "rejected": dict(dec.rejected)}))


if __name__ == "__main__":
    role, out, n = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
    spec = sys.argv[4] if len(sys.argv) > 4 else "socketcan:vcan0"
    (master if role == "master" else node)(out, n, spec)
