"""Benchmark: the firmware step (issue 5 §6).

(a) Python step time: median over --repeat runs of timeit over --steps steps (target ≤ 30 µs);
(b) C step time from a C timing harness (clock_gettime around --c-steps steps, -O2 and -Os, the
    outputs folded into a checksum that is printed so the loop cannot be optimized away);
(c) the C step's instruction count under `valgrind --tool=callgrind`:
    (Ir(N2) − Ir(N1)) / (N2 − N1), which cancels start-up and table setup; run twice to show it
    is repeatable;
(d) the generated object's size (`size`: text/data/bss) on x86-64 at -O2 and -Os, and for
    Cortex-M4 (arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb) when that compiler is installed.

    python bench/bench_firmware.py [--image IMG.json] [--repeat 5] [--steps 20000]

Without --image the default design is made and built in-process first (~10 s, not timed).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from finhil.firmware_sim.image import Image

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "fw_compensator.h"

#define TABLE 4096 /* a power of two: index with a mask */

int main(int argc, char **argv)
{
    static int32_t e0[TABLE], e1[TABLE];
    fw_state_t s = {{0}, {0}, {0}, 0, {0}, {0}, {0}};
    int32_t out[2];
    long n = argc > 1 ? atol(argv[1]) : 10000000L;
    long timed = argc > 2 ? atol(argv[2]) : 1;
    uint32_t x = 12345u;
    int64_t checksum = 0;
    long k;
    struct timespec t0, t1;
    for (k = 0; k < TABLE; ++k) { /* LCG errors within about ±1.2 emax: some clamping */
        x = x * 1103515245u + 12345u;
        e0[k] = (int32_t)((int64_t)(x >> 1) % (2 * (int64_t)EMAX0 + EMAX0 / 2) - EMAX0 - EMAX0 / 4);
        x = x * 1103515245u + 12345u;
        e1[k] = (int32_t)((int64_t)(x >> 1) % (2 * (int64_t)EMAX1 + EMAX1 / 2) - EMAX1 - EMAX1 / 4);
    }
    fw_reset(&s, 0);
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (k = 0; k < n; ++k) {
        fw_step(&s, e0[k & (TABLE - 1)], e1[k & (TABLE - 1)], out);
        checksum += out[0] ^ out[1];
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    if (timed) {
        double ns = (double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec);
        printf("%.3f %lld\n", n ? ns / (double)n : 0.0, (long long)checksum);
    } else {
        printf("%lld\n", (long long)checksum);
    }
    return 0;
}
"""


def get_image(path: str | None, work: Path) -> Image:
    """The image to benchmark: the given file, or the default design built in-process."""
    from finhil.firmware_sim.image import from_dict, load

    if path:
        return load(path)
    from finhil.plant.vehicle import load as load_vehicle
    from finhil.tools.design.point import DesignRequest, run_design
    from finhil.tools.firmware.toolchain import build

    design = run_design(load_vehicle(None), DesignRequest())
    dpath = work / "design.json"
    dpath.write_text(json.dumps(design.artifact(), indent=1, allow_nan=False) + "\n")
    image, _report, _fid = build(str(dpath), 10)
    return from_dict(image, "<default design, 10 Hz>")


def python_step(img: Image, steps: int, repeat: int) -> tuple[float, float]:
    """Median and min µs per step of Compensator.step over `steps` varying inputs."""
    import numpy as np

    from finhil.firmware_sim.compensator import Compensator

    rng = np.random.default_rng(0)
    em = np.array(img.emax)
    E = (rng.uniform(-0.2, 0.2, (steps, 2)) * em).astype(np.int64).tolist()
    E = [(int(a), int(b)) for a, b in E]
    times = []
    for _ in range(repeat):
        c = Compensator(img)
        step = c.step

        def run(step=step, E=E) -> None:  # defaults bind: no closure lookups in the loop
            for a, b in E:
                step(a, b)

        times.append(timeit.timeit(run, number=1) / steps * 1e6)
    return statistics.median(times), min(times)


def build_harness(img: Image, work: Path, opt: str) -> Path:
    """Generated code + harness, compiled with the project's CFLAGS at `opt`."""
    from finhil.tools.firmware import c_sources, codegen

    c_sources.write(img, work)
    (work / "main.c").write_text(HARNESS.replace("EMAX0", str(img.emax[0]))
                                 .replace("EMAX1", str(img.emax[1])))
    exe = work / f"bench{opt}"
    flags = [f for f in codegen.CFLAGS if f not in ("-O2", "-ffreestanding")]
    subprocess.run(["gcc", *flags, opt, "-o", str(exe), str(work / "main.c"),
                    str(work / codegen.SOURCE)], check=True)
    return exe


def c_step(exe: Path, n: int, repeat: int) -> tuple[float, float, str]:
    """Median and min ns per step from the harness, and its checksum."""
    res = []
    checksum = ""
    for _ in range(repeat):
        ns, checksum = subprocess.run([str(exe), str(n)], check=True, capture_output=True,
                                      text=True).stdout.split()
        res.append(float(ns))
    return statistics.median(res), min(res), checksum


def callgrind_ir(exe: Path, n: int, work: Path) -> int:
    """Total instructions (Ir) of one harness run of n steps under callgrind."""
    out = work / f"callgrind.{n}.out"
    subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", str(exe),
                    str(n), "0"], check=True, capture_output=True)
    text = out.read_text()
    m = re.search(r"^summary:\s+(\d+)", text, re.M) or re.search(r"^totals:\s+(\d+)", text, re.M)
    if not m:
        raise RuntimeError("no summary in the callgrind output")
    return int(m.group(1))


def sizes(cc: list[str], src: Path, opt: str, work: Path, tag: str) -> tuple[int, int, int]:
    """text, data, bss of the generated object."""
    from finhil.tools.firmware import codegen

    obj = work / f"fw-{tag}{opt}.o"
    flags = [f for f in codegen.CFLAGS if f != "-O2"]
    subprocess.run([*cc, *flags, opt, "-c", str(src), "-o", str(obj)], check=True)
    size_tool = "arm-none-eabi-size" if cc[0].startswith("arm-") else "size"
    line = subprocess.run([size_tool, str(obj)], check=True, capture_output=True,
                          text=True).stdout.splitlines()[1].split()
    return int(line[0]), int(line[1]), int(line[2])


def main() -> None:
    """Run every measurement and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--image", help="image file (default: build the default design)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--steps", type=int, default=20_000, help="Python steps per repeat")
    ap.add_argument("--c-steps", type=int, default=10_000_000, help="C steps per repeat")
    args = ap.parse_args()
    if args.repeat < 5 or args.steps < 20_000:
        sys.exit("use --repeat ≥ 5 and --steps ≥ 20000 (the issue's measurement)")
    from finhil.tools.firmware import codegen

    rows: list[tuple[str, str, str]] = []
    with tempfile.TemporaryDirectory(prefix="bench-fw-") as tmp:
        work = Path(tmp)
        img = get_image(args.image, work)
        nz = sum(1 for M in (img.A, img.B, img.C, img.D) for r in M for v in r if v)
        print(f"image: {img.path}, {len(img.A)} states + 2 integrators, "
              f"{img.raw['compensator']['form']}-{img.update}, {nz} nonzero coefficients, "
              f"crc32 {img.raw['crc32']}")
        med, best = python_step(img, args.steps, args.repeat)
        rows.append(("Python step (Compensator.step)",
                     f"{med:.2f} µs median, {best:.2f} min",
                     f"{args.repeat}×{args.steps} steps; target ≤ 30 µs: "
                     + ("met" if med <= 30 else "NOT met")))
        exes = {}
        for opt in ("-O2", "-Os"):
            exes[opt] = build_harness(img, work / opt.strip("-"), opt)
            med_c, best_c, cs = c_step(exes[opt], args.c_steps, args.repeat)
            rows.append((f"C step, gcc {opt}", f"{med_c:.1f} ns median, {best_c:.1f} min",
                         f"{args.repeat}×{args.c_steps:.0e} steps (checksum {cs})"))
        if shutil.which("valgrind"):
            n1, n2 = 10_000, 110_000
            for opt, exe in exes.items():
                per = []
                for _ in range(2):
                    a, b = callgrind_ir(exe, n1, work), callgrind_ir(exe, n2, work)
                    per.append((b - a) / (n2 - n1))
                rows.append((f"C step instructions, {opt}", f"{per[0]:.2f} Ir/step",
                             f"callgrind (Ir({n2})−Ir({n1}))/{n2 - n1}; second run "
                             f"{per[1]:.2f}" + (" (identical)" if per[0] == per[1] else "")))
        else:
            rows.append(("C step instructions", "n/a", "valgrind not installed"))
        src = work / "O2" / codegen.SOURCE
        for opt in ("-O2", "-Os"):
            t, d, b = sizes(["gcc"], src, opt, work, "x86")
            rows.append((f"object size x86-64 {opt}", f"text {t} data {d} bss {b} B",
                         f"gcc {opt} -c, `size`"))
        if shutil.which("arm-none-eabi-gcc"):
            for opt in ("-O2", "-Os"):
                t, d, b = sizes(["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb"], src, opt,
                                work, "m4")
                rows.append((f"object size Cortex-M4 {opt}", f"text {t} data {d} bss {b} B",
                             "arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -c"))
        else:
            rows.append(("object size Cortex-M4", "not measured",
                         "arm-none-eabi-gcc not installed (apt-get install gcc-arm-none-eabi)"))
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    print(f"{'measurement':<{w0}}  {'result':<{w1}}  how")
    print(f"{'-' * w0}  {'-' * w1}  {'-' * 40}")
    for a, b, c in rows:
        print(f"{a:<{w0}}  {b:<{w1}}  {c}")


if __name__ == "__main__":
    main()
