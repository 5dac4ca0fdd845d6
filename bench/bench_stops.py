"""What a stopped `finhil run` loses of its recording (issue 28, item 6): SIGTERM once, SIGTERM
twice 50 ms apart (to the run's whole process group, the command and its telemetry worker, or
with `--to process` to the command only, as `kill PID` does), and SIGKILL of the process group,
at a random moment of a long lockstep run, with each operator (mavlink, direct). The run's
progress is followed on its can.log (the main process writes it in batches, flushed) every
10 ms; after the stop:

- `lost_sim_s`: simulated time between the last period the run reached (the closed can.log
  after a SIGTERM; after a SIGKILL, the newest period can.log showed before the kill) and the
  last period the recording holds (rerun's own reader);
- `lost_wall_s`: how long before the stop the run had reached the recording's last period (by
  the progress followed on can.log; 0 when nothing is lost);
- the exit status and whether stderr holds a traceback.

    python bench/bench_stops.py [--repeat 3] [--to group|process] [--image fw-image.json] [--json]

`FINHIL_BENCH_PYTHONPATH=DIR` runs another checkout's finhil (DIR/finhil → its tree): the
figures before a change.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from finhil.defaults import PSI_ZDOT

LONG = """name = "stops-long"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0.0, -1.0, 0.0], [4.0, -1.0, 0.0], [6.0, -1.2, 0.1], [20000.0, -1.2, 0.1]]
"""
STOPS = ("SIGTERM", "SIGTERM twice", "SIGKILL")
OPERATORS = ("mavlink", "direct")
PERIOD_S = 0.1  # the default image's control period (10 Hz)


def image(tmp: Path) -> Path:
    """The default psi-zdot image, designed and built here."""
    from finhil.tools.session.run import prepare

    return prepare(tmp, PSI_ZDOT, None, None, None)


def last_sync_tick(log: Path) -> int | None:
    """The tick of the newest whole SYNC line of a can.log (SYNC is 0x080, Tick in its data)."""
    try:
        data = log.read_bytes()
    except OSError:
        return None
    for line in reversed(data.split(b"\n")[:-1]):  # the last line may be half written
        parts = line.split()
        if len(parts) >= 3 and parts[2].startswith(b"080#"):
            data = bytes.fromhex(parts[2][4:].decode())
            return int.from_bytes(data[1:5], "little")  # after the CRC byte
    return None


def recorded_tick(rrd: Path) -> int | None:
    """The newest tick of the recording's per-period ψ̇ rows (rerun's reader; a torn tail ends
    the reading where it is torn)."""
    import rerun as rr

    best = None
    try:
        for ch in rr.chunk.RrdReader(rrd).stream():
            if ch.is_static or ch.entity_path != "/heading/psidot_deg_s":
                continue
            ticks = ch.to_record_batch().column("tick").to_pylist()
            if ticks:
                best = max(best or 0, max(ticks))
    except Exception:  # a torn tail: what was read before it counts
        pass
    return best


def one(img: Path, scen: Path, out: Path, operator: str, stop: str, env: dict,
        to: str = "group") -> dict:
    """One run stopped by `stop` at a random moment of its loop; its figures."""
    argv = [sys.executable, "-m", "finhil.tools.cli", "run", "--image", str(img), "--scenario",
            str(scen), "--operator", operator, "--out", str(out)]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env=env)
    log = out / "can.log"
    progress: list[tuple[float, int]] = []  # (wall, newest tick can.log shows)

    def follow() -> None:
        tick = last_sync_tick(log)
        if tick is not None and (not progress or tick > progress[-1][1]):
            progress.append((time.time(), tick))

    try:
        end = time.monotonic() + 180
        while time.monotonic() < end and proc.poll() is None and (
                not progress or progress[-1][1] < 2000):
            follow()
            time.sleep(0.01)
        if proc.poll() is not None:
            raise RuntimeError(f"the run ended before the stop: {proc.stderr.read()}")
        until = time.monotonic() + random.uniform(0.5, 1.5)  # a random moment of the loop
        while time.monotonic() < until:
            follow()
            time.sleep(0.01)
        follow()
        stopped_at = time.time()
        if stop == "SIGKILL":
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            term = os.killpg if to == "group" else os.kill
            term(proc.pid, signal.SIGTERM)
            if stop == "SIGTERM twice":
                time.sleep(0.05)
                term(proc.pid, signal.SIGTERM)
        _o, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    reached = progress[-1][1] if stop == "SIGKILL" else last_sync_tick(log)
    rec = recorded_tick(out / "telemetry.rrd")
    lost = max(0, (reached or 0) - (rec if rec is not None else -1))
    seen = next((w for w, t in progress if rec is not None and t >= rec), stopped_at)
    return {"operator": operator, "stop": stop, "status": proc.returncode,
            "traceback": "Traceback" in err, "reached_tick": reached, "recorded_tick": rec,
            "lost_sim_s": round(lost * PERIOD_S, 1),
            "lost_wall_s": round(max(0.0, stopped_at - seen), 2) if lost else 0.0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--image", type=Path, default=None)
    ap.add_argument("--to", choices=("group", "process"), default="group",
                    help="where SIGTERM goes (SIGKILL: always the process group)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    env = dict(os.environ)
    extra = os.environ.get("FINHIL_BENCH_PYTHONPATH")
    if extra:
        env["PYTHONPATH"] = extra + os.pathsep + env.get("PYTHONPATH", "")
    rows = []
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        img = args.image or image(tmp / "img")
        scen = tmp / "long.toml"
        scen.write_text(LONG)
        for k in range(args.repeat):
            for operator in OPERATORS:
                for stop in STOPS:
                    rows.append(one(img, scen, tmp / f"{operator}-{stop}-{k}".replace(" ", "-"),
                                    operator, stop, env, args.to))
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"SIGTERM to the {args.to}; {args.repeat} runs each")
    print(f"{'operator':8} {'stop':14} {'runs':>4} {'lost sim s (max)':>17} "
          f"{'lost wall s (max)':>18} {'tracebacks':>10} statuses")
    for operator in OPERATORS:
        for stop in STOPS:
            mine = [r for r in rows if r["operator"] == operator and r["stop"] == stop]
            print(f"{operator:8} {stop:14} {len(mine):4} "
                  f"{max(r['lost_sim_s'] for r in mine):17.1f} "
                  f"{max(r['lost_wall_s'] for r in mine):18.2f} "
                  f"{sum(r['traceback'] for r in mine):10} "
                  f"{sorted({r['status'] for r in mine})}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
