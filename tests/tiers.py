"""The suite's two parts: the fast part (`python -m pytest -m "not slow"`, the first thing
`.ci/run` runs) and the slow part (`-m slow`): the VM tests, and the modules that fly whole
runs, build and run the C firmware natively or on the emulated Cortex-M4, start processes or a
Dask cluster. A module is slow when its tests take 20 s or more together on the 2-core
reference machine (`python -m pytest --durations=0`, December 2026); `tests/conftest.py` marks
their tests `slow` at collection.
"""

from __future__ import annotations

#: folders whose every module is slow (paths relative to tests/)
SLOW_FOLDERS = ("vm/",)
#: modules of the slow part outside those folders (paths relative to tests/)
SLOW_MODULES = (
    "test_figures.py",
    "test_packaging.py",
    "bus/test_bus_compiled.py",
    "firmware_sim/test_mavlink_packets.py",
    "tools/campaign/test_campaign_runs.py",
    "tools/campaign/test_campaign_sea.py",
    "tools/console/test_console_sim.py",
    "tools/console/test_mavproxy.py",
    "tools/design/test_pitch_loop_bench.py",
    "tools/design/test_settling_design.py",
    "tools/firmware/test_cfirmware.py",
    "tools/firmware/test_cfirmware_schedule.py",
    "tools/firmware/test_feedforward_c.py",
    "tools/firmware/test_schedule_reset_c.py",
    "tools/firmware/test_sweep_bit_identity.py",
    "tools/session/test_compare_all.py",
    "tools/session/test_mode_matrix.py",
    "tools/session/test_run.py",
    "tools/session/test_sea_runs.py",
    "tools/session/test_session.py",
    "tools/session/test_stops.py",
    "tools/telemetry/test_fault_events.py",
    "tools/telemetry/test_sea_recording.py",
)


def is_slow(relpath: str) -> bool:
    """Whether the module at `relpath` (relative to tests/, '/'-separated) is in the slow part."""
    return relpath in SLOW_MODULES or relpath.startswith(SLOW_FOLDERS)
