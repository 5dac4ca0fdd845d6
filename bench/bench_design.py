"""Benchmark: both LQG/LTR designs (ψ̇–ż and r–θ) with their full reports (issue 4: ≤ 5 s).

Prints, for N repetitions, the wall time of (a) both designs + analysis + plots + report written
in one process after imports (the work itself), and (b) the two `finhil design` commands run as
two concurrent OS processes (wall clock of the pair, imports included). Medians and minima.

    python bench/bench_design.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from finhil.defaults import CONTROLLER_NAMES


def in_process(out: Path) -> float:
    from finhil.tools.design import point as design_mod
    from finhil.tools.design.point import DesignRequest
    from finhil.tools.design.report import write_design

    design_mod._LINEARIZATIONS.clear()  # no cache carried between repetitions
    t0 = time.perf_counter()
    for ctl in CONTROLLER_NAMES:
        write_design(out / ctl, DesignRequest(controller=ctl), None)
    return time.perf_counter() - t0


def two_processes(out: Path) -> float:
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-m", "finhil.tools.cli", "design",
                               "--controller", ctl, "--out", str(out / f"cli-{ctl}")],
                              stdout=subprocess.DEVNULL)
             for ctl in CONTROLLER_NAMES]
    codes = [p.wait() for p in procs]
    if any(codes):
        raise SystemExit(f"finhil design failed: exit codes {codes}")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    t_import = time.perf_counter()
    import finhil.tools.commands.design  # noqa: F401  (imports counted separately)
    t_import = time.perf_counter() - t_import
    a, b = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            a.append(in_process(Path(tmp) / f"r{i}"))
            b.append(two_processes(Path(tmp) / f"p{i}"))
    print(f"imports (numpy, scipy, control, matplotlib, finhil): {t_import:.2f} s (once)")
    print(f"both designs + reports, one process after imports: median {statistics.median(a):.2f}"
          f" s, min {min(a):.2f} s over {len(a)} runs")
    print(f"both `finhil design` commands as two concurrent processes (wall, with imports): "
          f"median {statistics.median(b):.2f} s, min {min(b):.2f} s")
    print("target: <= 5 s for both designs with their full reports")


if __name__ == "__main__":
    main()
