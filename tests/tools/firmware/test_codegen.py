"""`finhil firmware codegen` (issue 5 §4): C99 that compiles warning-free under the project's
strict flags (and -Wconversion), uses nothing but <stdint.h> (no float, no malloc, no libc symbol
in the object), and is bit-identical with the Python step — outputs, states, integrators and
counters at every one of ≥ 100 000 steps of random and scenario-shaped inputs with extremes.
"""

from __future__ import annotations

import csv
import io
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from cli_support import run_main
from image_support import resealed
from provisioned import require_tool
from step_support import tie_cases

from finhil.firmware_sim.compensator import Compensator
from finhil.firmware_sim.image import Image, ImageError, from_dict
from finhil.tools.firmware import c_sources, codegen

GCC = shutil.which("gcc")


@pytest.fixture(autouse=True)
def _gcc() -> None:
    """Every test here compiles the generated C with gcc (provisioned, never installed here)."""
    require_tool("gcc")


INT32_MAX = 2**31 - 1
STRICT = ("-Wconversion", "-Wsign-conversion", "-Wshadow", "-Wstrict-prototypes",
          "-Wmissing-prototypes", "-Wcast-qual")


@pytest.fixture(scope="module")
def csrc(img: Image, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The generated header and source in a folder of their own."""
    d = tmp_path_factory.mktemp("codegen")
    c_sources.write(img, d)
    return d


def compile_object(src: Path, out: Path, flags: tuple[str, ...]) -> subprocess.CompletedProcess:
    """gcc -c of the generated source with the given flags (no check: the caller asserts)."""
    return subprocess.run([GCC, *flags, "-c", str(src / codegen.SOURCE), "-o", str(out)],
                          capture_output=True, text=True)


# ------------------------------------------------------------------------ the source text


def test_compiles_warning_free_with_the_project_cflags_and_conversion_warnings(
        csrc: Path, tmp_path: Path) -> None:
    """gcc with CFLAGS (-std=c99 -Wall -Wextra -Werror -pedantic -ffreestanding) and also
    -Wconversion -Wsign-conversion and more: no diagnostic at all. -Werror makes any warning a
    failure; stderr must be empty besides."""
    assert {"-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic",
            "-ffreestanding"} <= set(codegen.CFLAGS)
    for flags in (codegen.CFLAGS, (*codegen.CFLAGS, *STRICT), (*codegen.CFLAGS, "-Os", *STRICT)):
        r = compile_object(csrc, tmp_path / "fw.o", flags)
        assert r.returncode == 0 and r.stderr == "", r.stderr


def test_header_is_self_contained_c99(csrc: Path, tmp_path: Path) -> None:
    """A translation unit that includes only the header compiles (it brings its own
    <stdint.h>), and the header's prototypes match the source's definitions (the source
    includes it, -Wmissing-prototypes would flag a definition without one)."""
    tu = tmp_path / "only_header.c"
    tu.write_text(f'#include "{codegen.HEADER}"\nint fw_probe(fw_state_t *s);\n'
                  "int fw_probe(fw_state_t *s) { return (int)s->cmd[0]; }\n")
    r = subprocess.run([GCC, *codegen.CFLAGS, "-I", str(csrc), "-c", str(tu), "-o",
                        str(tmp_path / "h.o")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def _strip_comments(c: str) -> str:
    """C text without its /* */ and // comments."""
    return re.sub(r"//[^\n]*", "", re.sub(r"/\*.*?\*/", "", c, flags=re.S))


def test_source_has_no_float_no_malloc_and_includes_only_stdint(csrc: Path) -> None:
    """No float/double type or literal, no allocation, and the only system header is
    <stdint.h> (the source includes just the generated header)."""
    texts = {name: (csrc / name).read_text() for name in (codegen.HEADER, codegen.SOURCE)}
    includes = {name: re.findall(r'^\s*#\s*include\s*([<"][^>"]+[>"])', t, flags=re.M)
                for name, t in texts.items()}
    assert includes == {codegen.HEADER: ["<stdint.h>"], codegen.SOURCE: [f'"{codegen.HEADER}"']}
    for name, t in texts.items():
        assert not re.search(r"float|double|malloc", t), name  # not even in a comment
        code = _strip_comments(t)
        assert not re.search(r"\b(calloc|realloc|free|alloca|printf|memcpy|memset|sizeof)\b",
                             code), name
        # no floating literal (1.0, 1e5, .5f) outside comments
        assert not re.search(r"(?<![\w.])(\d+\.\d*|\.\d+|\d+[eE][+-]?\d+)[fFlL]?\b", code), name
    assert "int64_t" in texts[codegen.SOURCE] and "int32_t" in texts[codegen.SOURCE]


def test_source_carries_the_image_coefficients(img: Image, csrc: Path) -> None:
    """The C code's terms are exactly the image's nonzero integers, row by row (a wrong image
    would not match): the generator writes each row's nonzero products inline."""
    src = (csrc / codegen.SOURCE).read_text()
    blocks = re.findall(r"/\* state (\d+) \*/\n\s*int64_t acc = ([^;]*);\n\s*int64_t be = "
                        r"([^;]*);", src)
    assert [int(b[0]) for b in blocks] == list(range(len(img.A)))
    for i, acc, be in blocks:
        terms = dict((int(j), int(c)) for c, j in re.findall(
            r"\(int64_t\)(-?\d+) \* s->z\[(\d+)\]", acc))
        assert terms == {j: c for j, c in enumerate(img.A[int(i)]) if c}
        eterms = dict((int(j), int(c)) for c, j in re.findall(
            r"\(int64_t\)(-?\d+) \* e\[(\d+)\]", be))
        assert eterms == {k: b for k, b in enumerate(img.B[int(i)]) if b}
    assert f"0x{img.raw['crc32']}u" in (csrc / codegen.HEADER).read_text()


@pytest.mark.parametrize("opt", ["-O0", "-O2", "-O3", "-Os"])
def test_object_has_no_undefined_symbols(csrc: Path, tmp_path: Path, opt: str) -> None:
    """`nm -u` on the object is empty at every optimization level: nothing from libc (not even
    the memcpy/memset a compiler may emit for loops), and it defines fw_step and fw_reset."""
    obj = tmp_path / "fw.o"
    r = compile_object(csrc, obj, (*codegen.CFLAGS, opt))
    assert r.returncode == 0, r.stderr
    undefined = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True, check=True)
    assert undefined.stdout.strip() == ""
    defined = subprocess.run(["nm", "--defined-only", str(obj)], capture_output=True, text=True,
                             check=True).stdout
    assert re.search(r" T fw_step$", defined, re.M) and re.search(r" T fw_reset$", defined, re.M)


# ------------------------------------------------------------------------ bit identity


def scenario_inputs(img: Image, seed: int = 2024) -> np.ndarray:
    """≥ 100 000 error-count pairs: uniform random beyond ±emax, full-int32 random, small
    noise, ramps through the limits, held steps, sinusoids of several amplitudes and periods
    (one channel or both), and a block of exact extremes (0, ±1, ±emax, ±(emax + 1),
    ±(2^31 − 1), −2^31)."""
    rng = np.random.default_rng(seed)
    em = np.array(img.emax, dtype=float)
    parts = [
        rng.uniform(-1.5, 1.5, (30_000, 2)) * em,
        rng.uniform(-(2.0**31) + 1, 2.0**31 - 1, (5_000, 2)),
        rng.normal(0, 0.003, (10_000, 2)) * em,
    ]
    for _ in range(10):  # ramps: −1.2 emax → +1.2 emax and back, 1000 steps each
        n = 1000
        ramp = np.linspace(-1.2, 1.2, n)[:, None] * em * rng.choice([-1, 1], 2)
        parts.append(ramp)
    steps = []
    while sum(len(s) for s in steps) < 20_000:  # held levels (step commands)
        level = rng.uniform(-1.1, 1.1, 2) * em * rng.choice([0, 1], 2, p=[0.3, 0.7])
        steps.append(np.repeat(level[None, :], rng.integers(50, 800), axis=0))
    parts += steps
    t = np.arange(20_000)
    for amp, period in ((0.02, 200.0), (0.3, 57.0), (1.3, 611.0), (0.8, 13.0)):
        s = np.stack([np.sin(2 * np.pi * t[:5000] / period),
                      np.cos(2 * np.pi * t[:5000] / (1.7 * period))], axis=1)
        parts.append(amp * s * em)
    ext = np.array([0, 1, -1, em[0], -em[0], em[0] + 1, -em[0] - 1, INT32_MAX, -INT32_MAX,
                    -(2**31)], dtype=float)
    ext1 = np.array([0, 1, -1, em[1], -em[1], em[1] + 1, -em[1] - 1, INT32_MAX, -INT32_MAX,
                     -(2**31)], dtype=float)
    parts.append(np.stack([rng.choice(ext, 8000), rng.choice(ext1, 8000)], axis=1))
    E = np.clip(np.rint(np.concatenate(parts)), -(2**31), INT32_MAX).astype(np.int64)
    assert len(E) >= 100_000
    return E


def c_snapshot(eng: codegen.CEngine) -> tuple:
    """Everything of the C state struct."""
    s = eng.state
    return (tuple(s.z), tuple(s.cmd), tuple(s.error_clamped), s.state_saturated,
            tuple(s.rate_limited), tuple(s.position_limited), tuple(s.windup_held))


def py_snapshot(c: Compensator) -> tuple:
    """The same fields of the Python compensator."""
    k = c.counters
    return (tuple(c.z), tuple(c.cmd), tuple(k.error_clamped), k.state_saturated,
            tuple(k.rate_limited), tuple(k.position_limited), tuple(k.windup_held))


def test_c_is_bit_identical_with_python_over_100k_steps(img: Image, tmp_path: Path) -> None:
    """Every step: outputs, the 12 states, the 2 integrators and all 9 counters equal. Every
    5000 steps both are forced into the same extreme state (states at ±(2^31 − 1) or ±2^29,
    integrators reset to random values within and beyond the limits) so the saturation,
    windup and reset paths are compared too."""
    eng = codegen.CEngine(img, workdir=tmp_path)
    py = Compensator(img)
    rng = np.random.default_rng(7)
    E = scenario_inputs(img).tolist()
    lim = img.cmd_limit
    for k, (a, b) in enumerate(E):
        if k % 5000 == 4999:
            z = [int(v) for v in rng.choice([INT32_MAX, -INT32_MAX, 2**29, -(2**29), 0], 12)]
            cmd = [int(rng.integers(-2 * L, 2 * L)) for L in lim]
            py.reset(cmd=cmd)
            eng.reset(cmd)
            py.z = list(z)
            for j, v in enumerate(z):
                eng.state.z[j] = v
            assert py_snapshot(py) == c_snapshot(eng), f"reset at step {k}"
        out_c = eng.step(a, b)
        out_p = py.step(a, b)
        if out_c != out_p or py_snapshot(py) != c_snapshot(eng):
            pytest.fail(f"step {k}, input {(a, b)}: C {out_c} {c_snapshot(eng)} vs Python "
                        f"{out_p} {py_snapshot(py)}")
    k = py.counters
    # all the limiting paths were exercised (else identity would not cover them)
    assert all(k.error_clamped) and k.state_saturated and all(k.rate_limited)
    assert all(k.position_limited) and all(k.windup_held)


def test_c_matches_python_on_exact_ties(img: Image, tmp_path: Path) -> None:
    """Random inputs almost never land on an exact rounding tie; these set-ups do, for the
    integrator, state and output roundings: C and Python agree on every one (a C rounding
    half down or away from zero would differ here)."""
    eng = codegen.CEngine(img, workdir=tmp_path)
    cases = tie_cases(img)
    assert len(cases) >= 7
    for case in cases:
        py = Compensator(img)
        py.z, py.cmd = list(case["z"]), list(case["cmd"])
        eng.reset(case["cmd"])
        for j, v in enumerate(case["z"]):
            eng.state.z[j] = v
        assert eng.step(*case["e"]) == py.step(*case["e"]), case["what"]
        assert c_snapshot(eng)[:2] == py_snapshot(py)[:2], case["what"]


def test_c_reset_to_trim_matches_python(img: Image, tmp_path: Path) -> None:
    """fw_reset(s, NULL) starts at the trim, like Compensator(); the first zero-error output is
    the trim in both."""
    eng = codegen.CEngine(img, workdir=tmp_path)
    py = Compensator(img)
    assert eng.cmd == list(img.trim_cmd) == py.cmd and eng.z == [0] * 12
    assert eng.step(0, 0) == py.step(0, 0)


def _run(argv: list[str]) -> int:
    """finhil in-process with its output swallowed: the exit status."""
    return run_main(argv)[0]


def test_replay_engines_c_and_python_write_identical_csv(built: Path, img: Image,
                                                         tmp_path: Path) -> None:
    """`finhil firmware replay --engine c` and `--engine python` write byte-identical CSVs on
    scenario inputs with extremes, and the CSV is the step's contract: one row per input,
    step index, the two commands, the 12 states and the 2 integrators, all integers."""
    # 2500+ rows of every family; −2^31 left out: replay refuses it (see test_firmware_cli)
    E = np.maximum(scenario_inputs(img, seed=5)[::40], -INT32_MAX)
    inp = tmp_path / "in.csv"
    with open(inp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["e_psidot", "e_zdot"])
        w.writerows(E.tolist())
    outs = {}
    for engine in ("python", "c"):
        out = tmp_path / f"out-{engine}.csv"
        assert _run(["firmware", "replay", str(built / "img.json"), "--inputs", str(inp),
                     "--engine", engine, "--out", str(out)]) == 0
        outs[engine] = out.read_bytes()
    assert outs["c"] == outs["python"]
    rows = list(csv.reader(io.StringIO(outs["c"].decode())))
    assert rows[0] == ["step", "cmd_stern", "cmd_rudder", *(f"z{i}" for i in range(12)),
                       "int_stern", "int_rudder"]
    assert len(rows) == len(E) + 1
    py = Compensator(img)
    for k, (row, (a, b)) in enumerate(zip(rows[1:], E.tolist(), strict=True)):
        out = py.step(a, b)
        assert [int(v) for v in row] == [k, *out, *py.z, *py.cmd]


# ------------------------------------------------------------------------ known defects


def test_zero_output_shift_is_refused_and_the_smallest_is_well_defined_in_c(
        img: Image, tmp_path: Path) -> None:
    """An image without guard bits (q.out = q.cmd) would make the C's round_shift shift by
    1 << -1 (undefined behaviour): it is refused on load, naming the rule. The smallest shift
    an image may have (q.out = q.cmd - 1) compiles free of undefined behaviour (UBSan, abort on
    the first report) and equals Python on a step near the error limits."""
    with pytest.raises(ImageError, match="rounding shift below 1"):
        from_dict(resealed(img.raw, lambda r: r["q"].__setitem__("out", r["q"]["cmd"])))
    edge = from_dict(resealed(img.raw, lambda r: r["q"].__setitem__("out", r["q"]["cmd"] - 1)))
    assert edge.qcmd - edge.qout == 1
    c_sources.write(edge, tmp_path)
    e0, e1 = edge.emax[0], -edge.emax[1]
    (tmp_path / "main.c").write_text(
        '#include <stdio.h>\n#include "fw_compensator.h"\n'
        "int main(void) { fw_state_t s = {{0}, {0}, {0}, 0, {0}, {0}, {0}}; int32_t out[2];\n"
        f"  fw_reset(&s, 0); fw_step(&s, {e0}, {e1}, out);\n"
        '  printf("%ld %ld\\n", (long)out[0], (long)out[1]); return 0; }\n')
    exe = tmp_path / "ubsan"
    subprocess.run([GCC, "-std=c99", "-O1", "-fsanitize=undefined",
                    "-fno-sanitize-recover=all", str(tmp_path / "main.c"),
                    str(tmp_path / codegen.SOURCE), "-o", str(exe)], check=True,
                   capture_output=True)
    r = subprocess.run([str(exe)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert [int(v) for v in r.stdout.split()] == list(Compensator(edge).step(e0, e1))
