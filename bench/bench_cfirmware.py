"""Benchmark of the C firmware (issue 19 §5): the M4 image's flash and RAM (arm-none-eabi-size),
instructions and cycles per step on the emulated Cortex-M4, and the lockstep real-time factor
of one scenario with each firmware (python inline, native on an SLCAN line, m4 in qemu), and
the native step's time in a short real-time run.

    python bench/bench_cfirmware.py [--scenario appendix-c] [--image FILE]

A scheduled image (`finhil schedule`'s) runs the same way; give it a scenario that moves the
scheduling variables (its worst step is a blend at a new cell position, or a switch).

Cycles: the M4 firmware reads SysTick (the MPS2's 25 MHz system clock) around each step and
reports the count in FW_PERF.StepCycles. QEMU models no pipeline: under `-icount shift=0`
every instruction takes 1 ns of virtual time, so one SysTick cycle is 40 instructions, and
instructions per step = StepCycles × 40 (each step's count ±40; the mean over thousands of
steps is exact to well under one instruction). A real Cortex-M4 retires about one
instruction per cycle on this integer code (more for the 64-bit multiply-accumulates and
loads); the cycles a real 25 MHz board would take are about the instruction count.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from finhil.firmware_sim.image import load
from finhil.tools.firmware import cfirmware

INSTRUCTIONS_PER_SYSTICK = 1e9 / 2**cfirmware.M4_ICOUNT_SHIFT / cfirmware.M4_SYSCLK_HZ


SHORT = """name = "bench-short"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0, -1.0, 0.0], [3, -1.0, 0.0], [5, -1.5, 0.2], [12, -1.5, 0.2]]
"""


def _run(firmware: str, image: Path, scenario: str, out: Path, extra: tuple = ()) -> dict:
    finhil = Path(sys.executable).with_name("finhil")
    r = subprocess.run([str(finhil), "run", "--firmware", firmware, "--image", str(image),
                        "--scenario", scenario, "--operator", "direct", "--rerun", "off",
                        *extra, "--out", str(out)], capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"finhil run --firmware {firmware} failed: {r.stderr.strip()}")
    return json.loads((out / "summary.json").read_text())


def _step_us(log: Path) -> list[int]:
    """FW_STATUS.StepTimeUs of every step (bytes 6-7)."""
    return [int.from_bytes(bytes.fromhex(ln.split()[2][4:])[6:8], "little")
            for ln in log.read_text().splitlines() if ln.split()[2].startswith("282#")]


def _cycles(log: Path) -> list[int]:
    out = []
    for ln in log.read_text().splitlines():
        cols = ln.split()
        if cols[2].startswith("482#"):
            out.append(int.from_bytes(bytes.fromhex(cols[2][4:])[2:6], "little"))
    return out


def design_image(root: Path, scenario: str = "appendix-c") -> Path:
    """The image `finhil run --scenario SCENARIO` designs and builds, in `root / "design"`."""
    finhil = Path(sys.executable).with_name("finhil")
    r = subprocess.run([str(finhil), "run", "--scenario", scenario, "--operator", "direct",
                        "--rerun", "off", "--out", str(root / "design")], capture_output=True,
                       text=True, check=False)
    if r.returncode != 0:
        raise SystemExit(f"finhil run --scenario {scenario} failed: {r.stderr.strip()}")
    return root / "design" / "fw-image.json"


def measure(scenario: str = "appendix-c", image: Path | None = None, say=print) -> dict:
    """Run the scenario with each firmware and the native one in real time; the M4 image's
    size, its per-step SysTick cycles, the native StepTimeUs and each run's real-time factor,
    with the machine's CPU count and 1-min load average at the start and the end.
    `say(text)` hears each stage."""
    load_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        rtf = {}
        for i, fw in enumerate(("python", "native", "m4"), 1):
            say(f"[{i}/3] finhil run --firmware {fw} --scenario {scenario}")
            if image is None:  # the first run designs and builds the image the others take
                image = design_image(root, scenario)
            s = _run(fw, image, scenario, root / fw)
            rtf[fw] = (s["sim_s"], s["wall_s"], s["realtime_factor"])
        say("[+] finhil run --firmware native --realtime (12 s of a short scenario: the "
            "native step timed on the monotonic clock, FW_STATUS.StepTimeUs)")
        short = root / "short.toml"
        short.write_text(SHORT)
        _run("native", image, str(short), root / "rt", ("--realtime",))
        step_us = _step_us(root / "rt" / "can.log")
        img = load(image)  # read while the run folder that holds it exists
        elf = cfirmware.build(img, "m4")
        sched = img.schedule
        return {"scenario": scenario, "elf": elf.name, "size": cfirmware.size(elf),
                "cycles": _cycles(root / "m4" / "can.log"), "step_us": step_us, "rtf": rtf,
                "budget_us": cfirmware.image_fields(img)["step_budget_us"],
                "mode": None if sched is None else sched.mode,
                "sets": None if sched is None else len(sched.sets),
                "cpus": os.cpu_count(), "load": (load_start, os.getloadavg()[0])}


def worst_step(data: dict) -> tuple[float, float]:
    """The worst step's instructions and its µs on a real M4 at one cycle per instruction."""
    worst = max(data["cycles"]) * INSTRUCTIONS_PER_SYSTICK
    return worst, worst * 1e6 / cfirmware.M4_SYSCLK_HZ


def report(data: dict) -> list[str]:
    """The CLI's lines after the runs: size, cycles, the worst step, the native step, RTFs."""
    size, cyc = data["size"], data["cycles"]
    ipc = INSTRUCTIONS_PER_SYSTICK
    lines = [f"M4 image ({data['elf']}, arm-none-eabi-size): text {size['text']} B, data "
             f"{size['data']} B, bss {size['bss']} B -> flash {size['flash']} B, RAM "
             f"{size['ram']} B (the static stack not counted: it is the rest of the RAM)",
             f"M4 step ({len(cyc)} steps of {data['scenario']}): SysTick cycles mean "
             f"{statistics.mean(cyc):.2f}, min {min(cyc)}, max {max(cyc)}; instructions mean "
             f"{statistics.mean(cyc) * ipc:.0f} (x{ipc:g} at -icount "
             f"shift={cfirmware.M4_ICOUNT_SHIFT}), min {min(cyc) * ipc:.0f}, "
             f"max {max(cyc) * ipc:.0f}"]
    budget_us = data["budget_us"]
    worst, worst_us = worst_step(data)
    kind = (f"scheduled ({data['mode']}, {data['sets']} gain sets)"
            if data["mode"] is not None else "single design")
    lines.append(f"M4 worst step against the budget ({kind}): {worst:.0f} instructions = "
                 f"{worst_us:.0f} us on a {cfirmware.M4_SYSCLK_HZ / 1e6:g} MHz M4 at one cycle "
                 f"per instruction, {100 * worst_us / budget_us:.1f} % of the {budget_us} us "
                 "step budget (the image's step_budget_us)")
    step_us = data["step_us"]
    lines.append(f"native step in real time ({len(step_us)} steps, StepTimeUs at 1 us "
                 f"resolution): mean {statistics.mean(step_us):.2f} us, max {max(step_us)} us")
    for fw, (sim, wall, f) in data["rtf"].items():
        lines.append(f"lockstep with the {fw} firmware: {sim:g} s simulated in {wall:.2f} s "
                     f"({f:.0f}x real time)")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="appendix-c")
    ap.add_argument("--image", default=None, help="default: designed and built by the first run")
    args = ap.parse_args()
    data = measure(args.scenario, Path(args.image) if args.image else None,
                   lambda text: print(text, flush=True))
    print("\n".join(report(data)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
