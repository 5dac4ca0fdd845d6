"""The fin-controller firmware in C: sources generated from the DBC and the image, built as a
Linux process (`native`) or for a Cortex-M4 (`m4`, run in qemu-system-arm), and started as the
device under test.

What is generated (the rest is `c/`, shipped with finhil):

- `fw_dbc.h` / `fw_dbc.c`: every message of `bus/finhil.dbc` as a table (ID, DLC, signals'
  start, length and sign, the E2E CRC and counter signals, `E2EMaxDeltaCounter`, the raw bounds
  of each signal's [min, max]) with an index per message and signal; `fw_can.c` packs, unpacks
  and checks over it (tested bit for bit against cantools, `tests/tools/firmware`);
- `fw_wire.h`: the DBC's wire facts the application acts on (value tables, fault bits, counter
  moduli, the OP_PARAM ranges, the node ID) as #defines (`wire_header`);
- `fw_image.c`: the image as the `fw_image_t` words (coefficients, Q shifts, limits, the
  outputs' DBC signals, the firmware's parameters resolved as `FirmwareApp` resolves them), in
  the `.fw_image` section, sealed with a CRC-32 that the firmware checks at boot.

The firmware takes its commands only from the bus, as the Python one: the command computer's
OP_CMD and OP_PARAM frames (`firmware_sim.command_computer`, in the bench's process).
Builds are cached by the hash of everything that goes into them
(`$FINHIL_FW_CACHE`, default `~/.cache/finhil-fw/<target>-<hash>/`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import socket
import struct
import subprocess
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

from cantools.database.can import Database

from finhil.bus.codec import DBC_PATH, Layout, compile_layout, layouts
from finhil.bus.transport import open_bus
from finhil.firmware_sim.app import Params, _jump_limits, follow_tolerance_counts, resolve_timeouts
from finhil.firmware_sim.fixed_point import round_shift
from finhil.firmware_sim.image import FIN_ORDER, Image
from finhil.firmware_sim.node import READS
from finhil.tools.firmware import codegen_feedforward, codegen_pitch
from finhil.tools.firmware.wire_header import generate_wire

C_DIR = Path(__file__).with_name("c")
TARGETS = ("native", "m4")
SOURCES = {"native": ("fw_app.c", "fw_can.c", "fw_slcan.c", "main_native.c", "fw_feedforward.c"),
           "m4": ("fw_app.c", "fw_can.c", "fw_slcan.c", "main_m4.c", "fw_feedforward.c")}
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic")
M4_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", "-ffreestanding", "-nostdlib",
            "-fno-builtin", "-Os")
IMAGE_MAGIC = 0x49574846
M4_MACHINE = "mps2-an386"
M4_ICOUNT_SHIFT = 0  # one instruction per nanosecond of virtual time
M4_SYSCLK_HZ = 25_000_000  # the MPS2's system clock: SysTick's "processor clock"


class FirmwareBuildError(RuntimeError):
    """A C firmware that cannot be built or started here; the message says why."""


# ------------------------------------------------------------------------------- the DBC
def _c_name(name: str) -> str:
    return name.upper()


def generate_dbc(lays: dict[str, Layout] | None = None) -> dict[str, str]:
    """`fw_dbc.h` and `fw_dbc.c`: every message of the DBC as a table the C codec reads."""
    lays = layouts() if lays is None else lays
    msgs = list(lays.values())
    defs = [f"#define FW_N_MSGS {len(msgs)}",
            f"#define FW_MAX_SIGS {max(len(m.signals) for m in msgs)}"]
    for i, m in enumerate(msgs):
        defs.append(f"#define FW_MSG_{_c_name(m.name)} {i}")
        defs.append(f"#define FW_{_c_name(m.name)}_NSIG {len(m.signals)}")
        for j, s in enumerate(m.signals):
            defs.append(f"#define FW_SIG_{_c_name(m.name)}_{_c_name(s.name)} {j}")
    head = f"""/* fw_dbc.h: generated from {DBC_PATH.name} by finhil.tools.firmware.cfirmware.
 * Do not edit. */
#ifndef FW_DBC_H
#define FW_DBC_H

#include <stdint.h>

typedef struct {{
    uint8_t start, length, is_signed, checked; /* checked: [lo, hi] from the DBC's [min, max] */
    int64_t lo, hi;
}} fw_sig_t;

typedef struct {{
    uint32_t id;
    uint8_t dlc, nsig;
    int8_t crc, counter;     /* signal indices, -1: none */
    uint8_t counter_bits;
    uint8_t firmware_reads;  /* the fin controller takes this frame */
    int64_t max_delta;       /* E2EMaxDeltaCounter */
    const fw_sig_t *sig;
}} fw_msg_t;

{chr(10).join(defs)}

extern const fw_msg_t fw_msgs[FW_N_MSGS];

int fw_msg_index(uint32_t id);
void fw_unpack(const fw_msg_t *msg, const uint8_t *data, int64_t *raw);
void fw_pack(const fw_msg_t *msg, const int64_t *raw, uint8_t *data);
uint8_t fw_e2e_crc(uint32_t id, const uint8_t *data, uint8_t dlc);

#endif
"""
    body = []
    for m in msgs:
        allowed = {n: (lo, hi) for n, lo, hi in m.allowed}
        rows = []
        for s in m.signals:
            lo, hi = allowed.get(s.name, (s.raw_min, s.raw_max))
            rows.append(f"    {{{s.start}, {s.length}, {int(s.signed)}, "
                        f"{int(s.name in allowed)}, {lo}LL, {hi}LL}}, /* {s.name} */")
        body.append(f"static const fw_sig_t sig_{m.name.lower()}[] = {{\n" + "\n".join(rows)
                    + "\n};")
    table = []
    for m in msgs:
        idx = {s.name: j for j, s in enumerate(m.signals)}
        crc = idx[m.crc] if m.crc else -1
        ctr = idx[m.counter] if m.counter else -1
        table.append(f"    {{0x{m.frame_id:03X}u, {m.dlc}, {len(m.signals)}, {crc}, {ctr}, "
                     f"{m.counter_bits}, {int(m.name in READS)}, {m.max_delta}LL, "
                     f"sig_{m.name.lower()}}}, /* {m.name} */")
    src = (f"/* fw_dbc.c: generated from {DBC_PATH.name}. Do not edit. */\n"
           '#include "fw_dbc.h"\n\n'
           + "\n\n".join(body) + "\n\nconst fw_msg_t fw_msgs[FW_N_MSGS] = {\n"
           + "\n".join(table) + "\n};\n")
    return {"fw_dbc.h": head, "fw_dbc.c": src}


# ------------------------------------------------------------------------------- the image
def image_fields(img: Image) -> dict[str, object]:
    """The image as `fw_image_t`'s members in fw_image.h's order (ints, or lists of them),
    without the seal (`crc32`)."""
    lays = layouts()
    names = list(lays)
    params = Params()
    resolve_timeouts(params, img.rate_hz)
    jump = _jump_limits(img)
    fs_idx = {s.name: j for j, s in enumerate(lays["FIN_STATUS"].signals)}
    outs = img.outputs
    s = img.qcmd - img.qout
    sig = img.fin_status_signals
    return {
        "magic": IMAGE_MAGIC, "version": 1, "rate_hz": img.rate_hz,
        "update_delta": int(img.update == "delta"),
        "A": [list(r) for r in img.A], "B": [list(r) for r in img.B],
        "C": [list(r) for r in img.C], "D": [list(r) for r in img.D],
        "qA": list(img.qA), "sB": list(img.sB), "shift_C": list(img.shift_C),
        "sD": list(img.sD), "emax": list(img.emax), "limit": list(img.cmd_limit),
        "slew": list(img.slew), "trim": list(img.trim_cmd), "out_shift": s,
        "out_msg": [names.index(o.message) for o in outs],
        "out_sig": [[g.name for g in lays[o.message].signals].index(o.signal) for o in outs],
        "out_mult": [o.mult for o in outs], "out_eshift": [o.shift for o in outs],
        "out_jump": [jump[f"{o.message}.{o.signal}"] for o in outs],
        "fs_angle": [fs_idx[sig[f]] for f in FIN_ORDER],
        "fs_rate": [fs_idx[f"{f.capitalize()}RateLimited"] for f in FIN_ORDER],
        "fs_pos": [fs_idx[f"{f.capitalize()}PosLimited"] for f in FIN_ORDER],
        "fs_shift": img.fin_status_shift, "sail_counts": img.sail_counts,
        "trim_out": [round_shift(img.trim_cmd[0], s), round_shift(img.trim_cmd[1], s)],
        "sensor_timeout": params.sensor_timeout, "failsafe_hold": params.failsafe_hold,
        # as FirmwareApp._boot resolves it (configuration time, not the step)
        "follow_tolerance": follow_tolerance_counts(img),
        "follow_periods": params.follow_periods, "operator_timeout": params.operator_timeout,
        "step_budget_us": params.step_budget_us, "json_crc32": int(img.raw["crc32"], 16),
    }


def _flat(v) -> list[int]:
    return [x for item in v for x in _flat(item)] if isinstance(v, list) else [v]


def image_words(img: Image) -> list[int]:
    """The image as `fw_image_t`'s 32-bit words, the CRC-32 of the others last."""
    w = [x for v in image_fields(img).values() for x in _flat(v)]
    return [*w, zlib.crc32(words_bytes(w)) & 0xFFFFFFFF]


def words_bytes(words: list[int]) -> bytes:
    """int32/uint32 words as little-endian bytes (what the CRC covers)."""
    return b"".join(struct.pack("<I", v & 0xFFFFFFFF) for v in words)


def schedule_fields(img: Image) -> dict[str, object] | None:
    """A scheduled image's gain sets and axes as `fw_sched_image_t`'s members (fw_sched.h's
    order, every member 32-bit), without the seal; None for a single design. Each axis: its
    DBC message and signal index, the measured output it is (-1: a signal of its own), the
    breakpoints, region edges and reciprocals (⌊2^32/d⌋ can need 33 bits: low and high words)
    padded to the axis's length."""
    sch = img.schedule
    if sch is None:
        return None
    lays = layouts()
    names = list(lays)
    outs = [f"{o.message}.{o.signal}" for o in img.outputs]
    f: dict[str, object] = {"interpolate": int(sch.mode == "interpolate"),
                            "default_set": sch.default_set}
    axes = (sch.speed, sch.rate)
    f["axis_msg"] = [names.index(a.message) for a in axes]
    f["axis_sig"] = [[g.name for g in lays[a.message].signals].index(a.signal) for a in axes]
    f["axis_out"] = [outs.index(a.key) if a.key in outs else -1 for a in axes]
    f["hyst"] = [a.hysteresis for a in axes]
    for name, a in zip(("speed", "rate"), axes, strict=True):
        pad = [0] * (len(a.breaks) - len(a.recip))
        f[f"{name}_breaks"] = list(a.breaks)
        f[f"{name}_edges"] = [*a.edges, *pad]
        f[f"{name}_recip_lo"] = [r & 0xFFFFFFFF for r in a.recip] + pad
        f[f"{name}_recip_hi"] = [r >> 32 for r in a.recip] + pad
    for m, key in enumerate("ABCD"):
        f[key] = [[list(r) for r in s[m]] for s in sch.sets]
    return f


def schedule_words(img: Image) -> list[int]:
    """The schedule section's 32-bit words, its CRC-32 last (empty for a single design)."""
    f = schedule_fields(img)
    if f is None:
        return []
    w = [x for v in f.values() for x in _flat(v)]
    return [*w, zlib.crc32(words_bytes(w)) & 0xFFFFFFFF]


def generate_schedule_header(img: Image) -> str:
    """`fw_sched.h`: FW_SCHED_NSETS (0: a single design, the app's scheduled path compiled
    out) and, for a scheduled image, the section's layout (its sizes are the image's)."""
    sch = img.schedule
    head = ("/* fw_sched.h: the image's gain schedule, generated by finhil.tools.firmware."
            "cfirmware. Do not edit. */\n#ifndef FW_SCHED_H\n#define FW_SCHED_H\n\n"
            "#include <stdint.h>\n\n#include \"fw_image.h\"\n\n")
    if sch is None:
        return head + "#define FW_SCHED_NSETS 0\n\n#endif\n"
    ns, nr = len(sch.speed.breaks), len(sch.rate.breaks)
    return head + f"""#define FW_SCHED_NSETS {len(sch.sets)}
#define FW_SCHED_NS {ns}
#define FW_SCHED_NR {nr}

/* the gain sets of one compensator over speed x bearing rate (firmware_sim/schedule.py), in
 * the .fw_image section after the image, sealed with its own CRC-32 */
typedef struct {{
    int32_t interpolate, default_set;
    int32_t axis_msg[2], axis_sig[2], axis_out[2], hyst[2]; /* speed, rate */
    int32_t speed_breaks[FW_SCHED_NS], speed_edges[FW_SCHED_NS];
    uint32_t speed_recip_lo[FW_SCHED_NS], speed_recip_hi[FW_SCHED_NS];
    int32_t rate_breaks[FW_SCHED_NR], rate_edges[FW_SCHED_NR];
    uint32_t rate_recip_lo[FW_SCHED_NR], rate_recip_hi[FW_SCHED_NR];
    int32_t A[FW_SCHED_NSETS][FW_N_STATES][FW_N_STATES], B[FW_SCHED_NSETS][FW_N_STATES][2];
    int32_t C[FW_SCHED_NSETS][2][FW_N_STATES], D[FW_SCHED_NSETS][2][2];
    uint32_t crc32;
}} fw_sched_image_t;

extern const fw_sched_image_t fw_sched_image;

#endif
"""


def _sealed(name: str, type_name: str, fields: dict, crc: int) -> str:
    """A const struct in the `.fw_image` section, its members then its seal."""
    body = ",\n    ".join(f".{k} = {_c_init(v)}" for k, v in fields.items())
    return ('__attribute__((section(".fw_image"), used, aligned(4)))\n'
            f"const {type_name} {name} = {{\n    " + body
            + f",\n    .crc32 = 0x{crc:08x}u\n}};\n")


def _c_init(v) -> str:
    if isinstance(v, list):
        return "{" + ", ".join(_c_init(x) for x in v) + "}"
    return f"{v}"


def generate_image(img: Image, corrupt: bool = False) -> str:
    """`fw_image.c`: the image in the `.fw_image` section, sealed (`corrupt`: one coefficient
    changed after sealing, for the boot check's test)."""
    fields = image_fields(img)
    crc = image_words(img)[-1]
    if corrupt:
        fields["A"][1][1] += 1  # the CRC no longer holds
    fields["json_crc32"] = f"0x{fields['json_crc32']:08x}u"
    text = (f"/* fw_image.c: image crc32 {img.raw['crc32']} ({img.controller}, {img.rate_hz} Hz) "
            "as fw_image_t, sealed. Generated by finhil.tools.firmware.cfirmware. */\n"
            '#include "fw_image.h"\n\n' + _sealed("fw_image", "fw_image_t", fields, crc))
    sched = schedule_fields(img)
    if sched is None:
        return text
    return (text + '\n#include "fw_sched.h"\n\n'
            + _sealed("fw_sched_image", "fw_sched_image_t", sched, schedule_words(img)[-1]))


# ------------------------------------------------------------------------------- building
def _tool(target: str, name: str) -> str | None:
    return shutil.which(("arm-none-eabi-" if target == "m4" else "") + name)


def compiler(target: str) -> str:
    """The compiler for a target, or a FirmwareBuildError naming the provisioning script."""
    cc = _tool(target, "gcc")
    if cc is None:
        pkg = "gcc-arm-none-eabi libnewlib-arm-none-eabi" if target == "m4" else "gcc"
        raise FirmwareBuildError(f"no {'arm-none-eabi-gcc' if target == 'm4' else 'gcc'} on "
                                 f"PATH: install {pkg} (bash scripts/provision.sh)")
    return cc


def cache_root() -> Path:
    """Where builds are kept (`$FINHIL_FW_CACHE`, default ~/.cache/finhil-fw)."""
    env = os.environ.get("FINHIL_FW_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "finhil-fw"


def sources(img: Image, target: str, corrupt: bool = False,
            db: Database | None = None) -> dict[str, str]:
    """Every source file of a build, by name (`db`: another CAN database than the shipped)."""
    files = {p.name: p.read_text() for p in sorted(C_DIR.iterdir())
             if p.suffix in (".c", ".h", ".ld")}
    files.update(generate_dbc(None if db is None else {m.name: compile_layout(m)
                                                       for m in db.messages}))
    files.update(generate_wire(db))
    files["fw_image.c"] = generate_image(img, corrupt=corrupt)
    files["fw_sched.h"] = generate_schedule_header(img)
    files[codegen_feedforward.SOURCE] = codegen_feedforward.generate(img)
    files[codegen_pitch.SOURCE] = codegen_pitch.generate(img, _jump_limits(img))
    return files


def units(target: str) -> tuple[str, ...]:
    """The C files a build compiles, shipped and generated (the headers are included)."""
    return (*SOURCES[target], "fw_dbc.c", "fw_image.c", codegen_feedforward.SOURCE,
            codegen_pitch.SOURCE)


def build(img: Image, target: str, *, corrupt: bool = False, cache: Path | None = None,
          progress=None, db: Database | None = None) -> Path:
    """The firmware binary for `target` (built once per content, then cached): the native
    executable or the M4's ELF. `progress(text)` hears what is being done; `db`: built over
    another CAN database than the shipped one (a test's copy)."""
    if target not in TARGETS:
        raise FirmwareBuildError(f"target must be one of {', '.join(TARGETS)}")
    cc = compiler(target)
    files = sources(img, target, corrupt, db)
    flags = CFLAGS + (M4_FLAGS if target == "m4" else ())
    h = hashlib.sha256(repr((target, cc, flags, sorted(files.items()))).encode()).hexdigest()
    out = (cache or cache_root()) / f"{target}-{h[:16]}"
    binary = out / ("fw-m4.elf" if target == "m4" else "fw-native")
    if binary.exists():
        return binary
    tmp = out.with_name(out.name + f".tmp{os.getpid()}")
    tmp.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (tmp / name).write_text(text)
    srcs = [str(tmp / n) for n in units(target)]
    argv = [cc, *flags, "-I", str(tmp), "-o", str(tmp / binary.name), *srcs]
    if target == "m4":
        argv += ["-T", str(tmp / "m4.ld"), "-Wl,--gc-sections", "-lgcc"]
    if progress is not None:
        progress(f"building the {target} firmware ({Path(cc).name}, {len(srcs)} sources)")
    r = subprocess.run(argv, capture_output=True, text=True)
    if r.returncode != 0:
        shutil.rmtree(tmp, ignore_errors=True)
        raise FirmwareBuildError(f"the {target} firmware does not build: "
                                 f"{(r.stderr or r.stdout).strip().splitlines()[0]}")
    try:
        tmp.rename(out)
    except OSError:  # another build of the same content won
        shutil.rmtree(tmp, ignore_errors=True)
    return binary


def size(elf: Path) -> dict[str, int]:
    """arm-none-eabi-size's text, data and bss of an M4 image (flash = text + data, RAM =
    data + bss)."""
    tool = _tool("m4", "size")
    if tool is None:
        raise FirmwareBuildError("no arm-none-eabi-size: install binutils-arm-none-eabi")
    line = subprocess.run([tool, str(elf)], capture_output=True, text=True,
                          check=True).stdout.splitlines()[1].split()
    text, data, bss = (int(v) for v in line[:3])
    return {"text": text, "data": data, "bss": bss, "flash": text + data, "ram": data + bss}


# ------------------------------------------------------------------------------- starting
def free_tcp_port() -> int:
    """A free loopback TCP port."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Device:
    """A started C firmware: its process and the python-can spec the plant opens to reach it."""

    proc: subprocess.Popen
    spec: str
    target: str


def wait_listening(port: int, proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Wait until something listens on 127.0.0.1:port (without connecting to it)."""
    end = time.monotonic() + timeout_s
    hexport = f":{port:04X}"
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise FirmwareBuildError(f"the firmware exited with status {proc.returncode} before "
                                     "it listened")
        try:
            for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
                cols = line.split()
                if cols[1].endswith(hexport) and cols[3] == "0A":  # LISTEN
                    return
        except OSError:
            time.sleep(0.2)
            return
        time.sleep(0.02)
    raise FirmwareBuildError(f"nothing listens on 127.0.0.1:{port} after {timeout_s:g} s")


def start(img: Image, target: str, *, bus: str | None, workdir: Path, lockstep: bool = True,
          corrupt: bool = False,
          progress=None, db: Database | None = None) -> Device:
    """Build (if needed) and start the C firmware. `bus`: `socketcan:IFACE` for the native
    process on SocketCAN; otherwise it speaks SLCAN on a loopback TCP port (native: its own
    listening socket; m4: QEMU's UART chardev) and `Device.spec` is python-can's slcan spec."""
    binary = build(img, target, corrupt=corrupt, progress=progress, db=db)
    workdir.mkdir(parents=True, exist_ok=True)
    if target == "native":
        argv = [str(binary)]
        if bus is not None and bus.startswith("socketcan:"):
            argv += ["--socketcan", bus.split(":", 1)[1]]
            spec = bus
            port = None
        else:
            port = free_tcp_port()
            argv += ["--slcan-listen", str(port)]
            spec = f"slcan:socket://127.0.0.1:{port}"
        if lockstep:
            argv.append("--lockstep")
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL)
        if port is not None:
            wait_listening(port, proc)
        return Device(proc, spec, target)
    qemu = shutil.which("qemu-system-arm")
    if qemu is None:
        raise FirmwareBuildError("no qemu-system-arm on PATH: install qemu-system-arm "
                                 "(bash scripts/provision.sh)")
    port = free_tcp_port()
    if progress is not None:
        progress(f"booting the m4 firmware in qemu-system-arm ({M4_MACHINE})")
    argv = [qemu, "-M", M4_MACHINE, "-nographic", "-monitor", "none", "-kernel", str(binary),
            "-icount", f"shift={M4_ICOUNT_SHIFT}",
            "-serial", f"tcp:127.0.0.1:{port},server=on,wait=off,nodelay=on"]
    with open(workdir / "qemu.log", "wb") as log:  # QEMU's own messages, kept out of the run's
        proc = subprocess.Popen(argv, stdout=log, stderr=log, stdin=subprocess.DEVNULL)
    wait_listening(port, proc)
    return Device(proc, f"slcan:socket://127.0.0.1:{port}", target)


def open_device_bus(spec: str):
    """The plant's python-can bus to a started device (slcan specs: no settle time)."""
    if spec.startswith("slcan:"):
        bus = open_bus(spec, bitrate=500000, sleep_after_open=0.0)
        sock = getattr(bus.serialPortOrig, "_socket", None)  # pyserial's socket:// port
        if sock is not None:  # each SLCAN line is its own write: no Nagle delay (40 ms)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return bus
    return open_bus(spec)
