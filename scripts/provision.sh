#!/usr/bin/env bash
# Provision this machine for the whole test suite: the tools it needs beyond finhil's Python
# dependencies. The test suite itself installs nothing; without these, the tests that need them
# skip (and fail under CI=true). Run once, as root, with the Python environment finhil is
# installed in active (`.ci/run` calls it):
#
#   bash scripts/provision.sh
#
# 1. Debian packages: qemu-system-x86 (the small VM with a vcan-capable kernel, tests/vm),
#    can-utils (candump/cansend, run inside that VM), gcc (the generated C is compiled and run
#    against the Python step; the C firmware as a native process), tmux (the interactive
#    console is driven in a terminal), and the Cortex-M4 firmware's toolchain and emulator:
#    gcc-arm-none-eabi, libnewlib-arm-none-eabi (libgcc's 64-bit helpers) and qemu-system-arm.
# 2. The VM's Debian kernel, its CAN/9p modules and a busybox initramfs, cached under
#    $FINHIL_VM_CACHE (default ~/.cache/finhil-vm) by `python tests/vm/harness.py provision`.
# 3. MAVProxy and pyserial into the active Python environment, at the versions in
#    constraints.txt, without MAVProxy's GUI dependencies (test_mavproxy drives it headless).
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python}"

say() { printf 'provision: %s\n' "$*"; }

need_apt=()
command -v qemu-system-x86_64 >/dev/null || need_apt+=(qemu-system-x86)
command -v candump >/dev/null || need_apt+=(can-utils)
command -v gcc >/dev/null || need_apt+=(gcc)
command -v tmux >/dev/null || need_apt+=(tmux)
command -v arm-none-eabi-gcc >/dev/null || need_apt+=(gcc-arm-none-eabi libnewlib-arm-none-eabi)
command -v qemu-system-arm >/dev/null || need_apt+=(qemu-system-arm)
if ((${#need_apt[@]})); then
    if [[ $(id -u) -ne 0 ]]; then
        say "missing ${need_apt[*]}: run this script as root (it calls apt-get install)" >&2
        exit 2
    fi
    say "apt-get install ${need_apt[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        -o DPkg::Lock::Timeout=600 "${need_apt[@]}" >/dev/null
fi

say "the vcan VM (kernel, modules, initramfs)"
"$PYTHON" tests/vm/harness.py provision >/dev/null

say "MAVProxy and pyserial (versions from constraints.txt, without GUI dependencies)"
"$PYTHON" -m pip install -q --no-deps -c "${FINHIL_CONSTRAINTS:-constraints.txt}" MAVProxy pyserial
say "done"
