"""Telemetry test support: one period's bus traffic as the plant and firmware send it, and a rerun
recording read back into rows."""

from __future__ import annotations

import warnings
from collections import defaultdict
from pathlib import Path

import can

from finhil.bus.codec import Encoder
from finhil.bus.wire import WIRE


def period_traffic(enc: Encoder, tick: int, *, state: int = 2, faults: int = 0,
                   answer: bool = True, fins=(0.01, 0.0, -0.02), limited: bool = False,
                   pos=(0.0, 0.0, 10.0)) -> list[can.Message]:
    """One control period in bus order, as the time master sees it (plant frames, SYNC, the
    firmware's answers), timestamps = simulated time."""
    t = tick * 0.1
    e = enc.encode
    out = [
        e("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.001}),
        e("SENS_ATTITUDE", {"Phi": 0.0, "Theta": 0.02, "Psi": 1.0}),
        e("SENS_DEPTH", {"Depth": pos[2], "DepthRate": 0.05, "PsiDot": 0.002}),
        e("SENS_SPEED", {"U": 2.0, "V": 0.0, "W": 0.0}),
        e("FIN_STATUS", {"SternAngle": fins[0], "SailAngle": fins[1], "RudderAngle": fins[2],
                         "SternRateLimited": int(limited), "SternPosLimited": 0,
                         "SternTimeout": 0, "SailRateLimited": 0, "SailPosLimited": 0,
                         "SailTimeout": 0, "RudderRateLimited": 0, "RudderPosLimited": 0,
                         "RudderTimeout": 0}),
        e("DIAG_POS_XY", {"X": pos[0], "Y": pos[1]}),
        e("DIAG_POS_Z", {"Z": pos[2], "SimTimeMs": round(t * 1000)}),
        e("DIAG_ATT", {"Phi": 0.0, "Theta": 0.02, "Psi": 1.0}),
        e("SYNC", {"Tick": tick}),
        e("FW_STATUS", {"State": state, "Faults": faults, "SatState": 0, "SatRate": 0,
                        "SatPos": 0, "StepTimeUs": 100}, raw=True),
    ]
    if answer:
        out.append(e("FIN_CMD", {"Tick": tick % WIRE.modulus("FIN_CMD", "Tick"),
                                 "Stern": 0.011, "Rudder": -0.021, "Sail": 0.0}))
    for m in out:
        m.timestamp = t
    return out


def read_recording(rrd: Path) -> dict[str, dict[str, list]]:
    """Per entity and component: the rows of the recording, by rerun's own reader
    (`rerun.chunk.RrdReader`): {"tick": [...], "sim_time_ns": [...], component: [...]}."""
    import rerun as rr

    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    with warnings.catch_warnings():  # the worker writes no footer, on purpose (memory)
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        reader = rr.chunk.RrdReader(rrd)
    for ch in reader.stream():
        if ch.is_static:
            continue
        rb = ch.to_record_batch()
        names = rb.schema.names
        comps = [n for n in names if ":" in n]
        for comp in comps:
            rows = out[f"{ch.entity_path}#{comp}"]
            rows["tick"] += rb.column("tick").to_pylist()
            rows["sim_time_ns"] += [int(v.value) if hasattr(v, "value") else int(v)
                                    for v in rb.column("sim_time").cast("int64").to_pylist()]
            rows["values"] += rb.column(comp).to_pylist()
    return out


def by_tick(rows: dict[str, list]) -> dict[int, object]:
    return dict(zip(rows["tick"], rows["values"], strict=True))
