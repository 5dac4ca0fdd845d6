"""Golden outputs for refactors that must keep behaviour: every shipped scenario's summary.json,
can.log and mavlink.tlog from `finhil run` in the default mode, taken before and compared after.

    python scripts/golden.py take DIR            # runs every scenario in scenarios/ into DIR/NAME
    python scripts/golden.py compare BEFORE AFTER
    python scripts/golden.py fin-cmd BEFORE AFTER   # only the FIN_CMD streams, bit for bit

`compare` ignores only what a run measures on the wall clock: the summary's wall_s and
realtime_factor, and FW_STATUS.StepTimeUs (with the frame's CRC, which covers it) in can.log.
Everything else — every other frame byte for byte, with its timestamp, every other summary
value exactly, and the tlog (lockstep: simulated time from a fixed epoch) byte for byte — must be
identical. Exit status 0 when identical, 1 with the differences.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from finhil.bus.codec import signal_layout
from finhil.bus.wire import WIRE

REPO = Path(__file__).resolve().parents[1]
WALL_CLOCK_KEYS = {"wall_s", "realtime_factor"}
FW_STATUS_ID = WIRE.frame_id("FW_STATUS")
FIN_CMD_ID = WIRE.frame_id("FIN_CMD")


def _bytes_of(message: str, signals: tuple[str, ...]) -> frozenset[int]:
    """The payload bytes that hold any bit of a message's `signals` (bus/finhil.dbc)."""
    out: set[int] = set()
    for name in signals:
        sig = signal_layout(message, name)
        out.update(range(sig.start // 8, (sig.start + sig.length - 1) // 8 + 1))
    return frozenset(out)


# FW_STATUS's bytes a run measures on the wall clock: the step time and the CRC over it
MEASURED_BYTES = _bytes_of("FW_STATUS", ("CRC", "StepTimeUs"))


def scenarios() -> list[str]:
    return sorted(p.stem for p in (REPO / "scenarios").glob("*.toml"))


def take(dest: Path) -> int:
    finhil = Path(sys.executable).with_name("finhil")
    for i, name in enumerate(scenarios(), 1):
        print(f"[{i}/{len(scenarios())}] finhil run --scenario {name}", flush=True)
        r = subprocess.run([str(finhil), "run", "--scenario", name, "--out", str(dest / name)],
                           capture_output=True, text=True)
        if r.returncode != 0:
            sys.stderr.write(r.stderr)
            return r.returncode
    print(f"golden outputs in {dest}")
    return 0


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in WALL_CLOCK_KEYS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def _diff(a, b, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{path}/{k}: only in {'after' if k in b else 'before'}")
            else:
                out += _diff(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _diff(x, y,
                                                                                   f"{path}[{i}]")]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def _frames(log: Path) -> list[str]:
    """can.log lines with FW_STATUS's measured step time and CRC blanked."""
    lines = []
    for line in log.read_text().splitlines():
        stamp, channel, frame, *rest = line.split()
        can_id, data = frame.split("#")
        if int(can_id, 16) == FW_STATUS_ID:
            data = "".join("--" if i in MEASURED_BYTES else data[2 * i:2 * i + 2]
                           for i in range(len(data) // 2))
        lines.append(" ".join([stamp, channel, f"{can_id}#{data}", *rest]))
    return lines


def _first_difference(a: Sequence, b: Sequence) -> int:
    """The index of the first element where two sequences differ (or the shorter's length)."""
    return next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y),
                min(len(a), len(b)))


def compare(before: Path, after: Path) -> int:
    problems = []
    names = sorted(d.name for d in before.iterdir() if (d / "summary.json").is_file())
    for name in names:
        a, b = before / name, after / name
        if not (b / "summary.json").is_file():
            problems.append(f"{name}: in {before} but not in {after}")
            continue
        sa = _strip(json.loads((a / "summary.json").read_text()))
        sb = _strip(json.loads((b / "summary.json").read_text()))
        diffs = [f"{name} summary.json{d}" for d in _diff(sa, sb)]
        problems += diffs
        fa, fb = _frames(a / "can.log"), _frames(b / "can.log")
        if fa != fb:
            first = _first_difference(fa, fb)
            problems.append(f"{name} can.log: {len(fa)} vs {len(fb)} frames, first difference "
                            f"at line {first + 1}: {fa[first:first + 1]} vs {fb[first:first + 1]}")
            continue
        ta, tb = (a / "mavlink.tlog").read_bytes(), (b / "mavlink.tlog").read_bytes()
        if ta != tb:
            first = _first_difference(ta, tb)
            problems.append(f"{name} mavlink.tlog: {len(ta)} vs {len(tb)} bytes, first "
                            f"difference at byte {first}")
            continue
        if not diffs:
                print(f"{name}: summary.json, can.log ({len(fa)} frames) and mavlink.tlog "
                  f"({len(ta)} bytes) identical")
    for p in problems[:50]:
        print(p)
    return 1 if problems else 0


def fin_cmd(before: Path, after: Path) -> int:
    """Every scenario's FIN_CMD stream (timestamp and frame) before and after, bit for bit: what
    a change of the bus's other traffic must keep."""
    problems = []
    for a in sorted(d for d in before.iterdir() if (d / "can.log").is_file()):
        b = after / a.name / "can.log"
        if not b.is_file():
            problems.append(f"{a.name}: no can.log in {after}")
            continue
        fa, fb = ([ln for ln in _frames(log) if int(ln.split()[2].split("#")[0], 16)
                   == FIN_CMD_ID] for log in (a / "can.log", b))
        if fa != fb:
            first = _first_difference(fa, fb)
            problems.append(f"{a.name}: FIN_CMD {len(fa)} vs {len(fb)} frames, first "
                            f"difference at {first}: {fa[first:first + 1]} vs "
                            f"{fb[first:first + 1]}")
        else:
            print(f"{a.name}: {len(fa)} FIN_CMD frames identical")
    for p in problems:
        print(p)
    return 1 if problems else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("take").add_argument("dest", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    f = sub.add_parser("fin-cmd")
    f.add_argument("before", type=Path)
    f.add_argument("after", type=Path)
    args = ap.parse_args()
    if args.cmd == "take":
        return take(args.dest)
    return (compare if args.cmd == "compare" else fin_cmd)(args.before, args.after)


if __name__ == "__main__":
    sys.exit(main())
