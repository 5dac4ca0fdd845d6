"""Benchmark: image size and step cost with gain scheduling (issue 20), side by side with the
single design.

(a) the image file's size (JSON bytes) and the generated C object's size (`size`, -O2, x86-64;
    and Cortex-M4 when arm-none-eabi-gcc is installed): single design, switch, interpolate;
(b) the Python step per period: single `Compensator.step`; scheduled `schedule` + `step` with
    the measurement moving every period (switch: inside one region, and crossing edges;
    interpolate: a new cell position every period, the worst case: 196 blends);
(c) the generated C's step per period from a timing harness (clock_gettime around --c-steps
    periods of schedule + step), single design for reference.

    python bench/bench_schedule.py --schedule DIR   # a `finhil schedule` output folder

Ratios are printed against the single design measured in the same process.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import statistics
import subprocess
import tempfile
import timeit
from pathlib import Path

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "fw_sched_compensator.h"

int main(int argc, char **argv)
{
    static fw_state_t s;
    int32_t out[2];
    long n = atol(argv[1]);
    int32_t s0 = atoi(argv[2]), s1 = atoi(argv[3]), r0 = atoi(argv[4]), r1 = atoi(argv[5]);
    uint32_t x = 12345u;
    int64_t checksum = 0;
    long k;
    struct timespec t0, t1;
    fw_init(&s);
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (k = 0; k < n; ++k) {
        x = x * 1103515245u + 12345u;
        fw_schedule(&s, s0 + (int32_t)((x >> 8) % (uint32_t)(s1 - s0 + 1)),
                    r0 + (int32_t)((x >> 4) % (uint32_t)(r1 - r0 + 1)));
        fw_step(&s, (int32_t)(x >> 20) - 2048, (int32_t)(x & 4095u) - 2048, out);
        checksum += out[0] ^ out[1];
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%.3f %lld\n", ((double)(t1.tv_sec - t0.tv_sec) * 1e9
                          + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)n, (long long)checksum);
    return 0;
}
"""


def python_cost(comp, inputs, scheduled: bool, repeat: int) -> float:
    """Median µs per period over `inputs` (speed, rate, e0, e1)."""
    times = []
    for _ in range(repeat):
        comp.reset()
        if scheduled:
            def run(c=comp, inputs=inputs) -> None:
                for s, r, a, b in inputs:
                    c.schedule(s, r)
                    c.step(a, b)
        else:
            def run(c=comp, inputs=inputs) -> None:
                for _s, _r, a, b in inputs:
                    c.step(a, b)
        times.append(timeit.timeit(run, number=1) / len(inputs) * 1e6)
    return statistics.median(times)


def c_size(src: Path, cc: str, flags: list[str]) -> dict:
    obj = src.with_suffix(".o")
    subprocess.run([cc, *flags, "-c", str(src), "-o", str(obj)], check=True)
    tool = "arm-none-eabi-size" if cc.startswith("arm-") else "size"
    line = subprocess.run([tool, str(obj)], capture_output=True, text=True,
                          check=True).stdout.splitlines()[1].split()
    return {"text": int(line[0]), "data": int(line[1]), "bss": int(line[2])}


def measure(folder: Path, single_path: Path | None = None, steps: int = 5000, repeat: int = 5,
            c_steps: int = 200_000) -> dict:
    """(a)–(c) for a `finhil schedule` folder, against `single_path` (None: the scheduled
    image's default set alone), with the machine's CPU count and 1-min load average at the
    start and the end. Sizes in bytes, Python steps in µs, C steps in ns (every repeat)."""
    import dataclasses

    from finhil.firmware_sim.compensator import Compensator
    from finhil.firmware_sim.image import load
    from finhil.firmware_sim.schedule import ScheduledCompensator
    from finhil.tools.firmware import c_sources, codegen, codegen_schedule

    load_start = os.getloadavg()[0]
    imgs = {m: load(folder / f"fw-scheduled-{m}.json") for m in ("switch", "interpolate")}
    single = (load(single_path) if single_path
              else dataclasses.replace(imgs["switch"], schedule=None))
    rnd = random.Random(0)
    sch = imgs["interpolate"].schedule
    sp, rt = sch.speed.breaks, sch.rate.breaks
    em = single.emax
    e = [(rnd.randint(-em[0] // 5, em[0] // 5), rnd.randint(-em[1] // 5, em[1] // 5))
         for _ in range(steps)]
    inside = [(sp[-1] + rnd.randint(-50, 50), rt[len(rt) // 2] + rnd.randint(-50, 50), *x)
              for x in e]
    wander = [(rnd.randint(sp[0], sp[-1]), rnd.randint(rt[0], rt[-1]), *x) for x in e]
    py = {"single design": python_cost(Compensator(single), inside, False, repeat),
          "switch, inside one region": python_cost(ScheduledCompensator(imgs["switch"]),
                                                   inside, True, repeat),
          "switch, anywhere (switching often)":
              python_cost(ScheduledCompensator(imgs["switch"]), wander, True, repeat)}
    c = ScheduledCompensator(imgs["interpolate"])
    c._cache.clear()
    py["interpolate, a new cell position each period"] = python_cost(c, wander, True, 1)
    files = {m: (Path(img.path).stat().st_size, len(img.schedule.sets)) for m, img in imgs.items()}
    if single_path:
        files = {"single": (Path(single.path).stat().st_size, 1), **files}
    cc = shutil.which("gcc")
    arm = shutil.which("arm-none-eabi-gcc")
    objs, c_ns = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        c_sources.write(single, t / "single")
        for m, img in imgs.items():
            c_sources.write(img, t / m)
        flags = list(codegen.CFLAGS)
        for name, src in [("single", t / "single" / codegen.SOURCE),
                          *[(m, t / m / codegen_schedule.SOURCE) for m in imgs]]:
            objs[name] = {"x86-64": c_size(src, cc, flags)}
            if arm:
                objs[name]["cortex-m4"] = c_size(src, arm,
                                                 [*flags, "-mcpu=cortex-m4", "-mthumb"])
        for m in imgs:
            exe = t / f"bench_{m}"
            (t / m / "h.c").write_text(HARNESS)
            subprocess.run([cc, "-O2", "-I", str(t / m), "-o", str(exe), str(t / m / "h.c"),
                            str(t / m / codegen_schedule.SOURCE)], check=True)
            c_ns[m] = [float(subprocess.run([str(exe), str(c_steps), str(sp[0]), str(sp[-1]),
                                             str(rt[0]), str(rt[-1])], capture_output=True,
                                            text=True, check=True).stdout.split()[0])
                       for _ in range(repeat)]
    return {"python_us": py, "files": files, "objects": objs, "c_ns": c_ns,
            "cpus": os.cpu_count(), "load": (load_start, os.getloadavg()[0])}


def report(data: dict) -> list[str]:
    """The CLI's lines: the Python steps with their ratios, the file and object sizes, the
    generated C's step."""
    py = data["python_us"]
    base = py["single design"]
    lines = ["Python step per period (µs, median):"]
    lines += [f"  {name:48s} {us:8.1f}  ({us / base:.1f}× single)" for name, us in py.items()]
    lines.append("image file (JSON bytes):")
    lines += [f"  {m:12s} {size:>9,d}  {n} set" + ("s" if m != "single" else "")
              for m, (size, n) in data["files"].items()]
    lines.append("generated C object size (bytes: text / data / bss):")
    for name, o in data["objects"].items():
        line = f"  {name:12s} x86-64 {o['x86-64']}"
        if "cortex-m4" in o:
            line += f"  cortex-m4 {o['cortex-m4']}"
        lines.append(line)
    lines.append("generated C step per period (ns, schedule + step, random inputs):")
    lines += [f"  {m:12s} {statistics.median(got):8.1f}" for m, got in data["c_ns"].items()]
    lines.append(json.dumps({"note": "measured on a shared 2-core machine: ratios, not "
                                     "absolutes"}))
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--schedule", required=True, metavar="DIR")
    ap.add_argument("--single", default=None, metavar="IMG.json",
                    help="the single-design image to compare with (default: the scheduled "
                         "image's default set alone, in the same realization)")
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--c-steps", type=int, default=200_000)
    args = ap.parse_args()
    data = measure(Path(args.schedule), Path(args.single) if args.single else None,
                   args.steps, args.repeat, args.c_steps)
    print("\n".join(report(data)))


if __name__ == "__main__":
    main()
