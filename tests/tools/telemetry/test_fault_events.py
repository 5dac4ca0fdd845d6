"""Faults on purpose in the recording: an event when each starts and when it is over, at its
simulated time, with the firmware's own reaction beside it."""

from __future__ import annotations

from pathlib import Path

from cli_support import run_main
from recording_support import read_recording

SCEN = '''name = "two-faults"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0, -1.05, 0], [30, -1.05, 0]]
rearm_s = [20.0]

[[faults]]
t_s = 5.0
target = "sensor.depth_rate"
type = "off"
duration_s = 3.0

[[faults]]
t_s = 12.0
target = "fin.rudder"
type = "stuck"
'''


def test_faults_are_events_of_the_recording(img_path: Path, tmp_path: Path) -> None:
    scen = tmp_path / "two.toml"
    scen.write_text(SCEN)
    out = tmp_path / "run"
    code, _o, err = run_main(["run", "--image", str(img_path), "--scenario", str(scen),
                              "--out", str(out), "--operator", "direct"])
    assert code == 0, err
    rec = read_recording(out / "telemetry.rrd")["/events#TextLog:text"]
    at = {str(v[0] if isinstance(v, list) else v): t for v, t in zip(rec["values"],
                                                                    rec["sim_time_ns"],
                                                                    strict=True)}
    on = {k: v for k, v in at.items() if k.startswith("fault on:")}
    over = {k: v for k, v in at.items() if k.startswith("fault over:")}
    assert on == {"fault on: sensor.depth_rate off until t = 8 s": 5_000_000_000,
                  "fault on: fin.rudder stuck": 12_000_000_000}
    assert over == {"fault over: sensor.depth_rate off until t = 8 s": 8_000_000_000}
    # the firmware's reaction, from FW_STATUS, in the same log
    assert any("FAILSAFE" in k and 5e9 < v < 6e9 for k, v in at.items())
