"""The pitch loop on the bench (issue 27): the reference designs meet 2.5-settling on the
nonlinear runs where the same procedure without the loop does not, and the C firmware runs the
loop bit for bit as the Python one — the θ sample followed, refused when it jumps, stale when it
stops — for the controller that reads θ only for the loop (ψ̇–ż) and the one whose output it is
(r–θ)."""

from __future__ import annotations

import json

import pytest
from builds import shared_image_of
from cfirmware_support import op_cmd, play_native, play_python, sensor_frames
from provisioned import require_tool

from finhil.bus.codec import signal_layout
from finhil.defaults import PSI_ZDOT, R_THETA
from finhil.firmware_sim.app import FaultBit, FirmwareApp, Params, State
from finhil.firmware_sim.image import load
from finhil.tools.design import point as ds
from finhil.tools.design.verify import run_check

CASES = [(PSI_ZDOT, "step-small"), (PSI_ZDOT, "nominal-small"),
         (R_THETA, "step-small-r-theta"), (R_THETA, "nominal-small")]


@pytest.mark.parametrize(("controller", "scenario"), CASES)
def test_the_reference_designs_settle_every_step_on_the_bench(designs, tmp_path,
                                                              controller: str,
                                                              scenario: str) -> None:
    """2.5-settling, servo-rate and the rest of the run's requirements on the nonlinear bench,
    both controllers, with the design `finhil design` writes (the pitch loop at PITCH_GAIN)."""
    d = designs[controller]
    assert d.request.pitch_gain == ds.PITCH_GAIN
    path = tmp_path / "design.json"
    path.write_text(json.dumps(d.artifact(), allow_nan=False))
    r = run_check(path, scenario, controller, tmp_path / "run")
    assert all(row["settling_time_s"] <= 60.0 for row in r["settling"]), r["settling"]
    if scenario != "nominal-small":
        assert len(r["settling"]) == 2 * (4 if controller == R_THETA else 2)
    assert r["passed"]


def test_without_the_loop_the_unstepped_output_misses_60_s(structure_designs, tmp_path) -> None:
    """The failure the loop removes: the same procedure on the thesis's structure leaves ż
    outside its floor for more than 60 s after step-small's first bearing-rate step."""
    path = tmp_path / "design.json"
    path.write_text(json.dumps(structure_designs[PSI_ZDOT].artifact(), allow_nan=False))
    r = run_check(path, "step-small", PSI_ZDOT, tmp_path / "run")
    zdot = [row["settling_time_s"] for row in r["settling"] if row["output"] == "zdot"]
    assert max(zdot) > 60.0 and not r["passed"]


def _theta_script(img, theta_trim: int) -> list:
    """Frames per period: arm at 1; θ at its trim, then a ramp within the jump limit, a jump
    past it (refused, taken again when the next sample agrees), then SENS_ATTITUDE silent."""
    jump = (signal_layout("SENS_ATTITUDE", "Theta").raw_max
            - signal_layout("SENS_ATTITUDE", "Theta").raw_min + 1) // 16
    script = []
    for tick in range(60):
        if tick < 10:
            theta = theta_trim
        elif tick < 30:
            theta = theta_trim + 40 * (tick - 10)
        elif tick < 33:
            theta = theta_trim + 800 + jump + 500  # refused once, then taken (they agree)
        else:
            theta = theta_trim + 800
        frames = sensor_frames(img, SENS_ATTITUDE={"Theta": theta})
        if tick >= 45:
            frames = [f for f in frames if f[0] != "SENS_ATTITUDE"]
        script.append(([*frames, op_cmd(tick, arm=int(tick == 1), c=(0, 0))], False))
    return script


@pytest.mark.parametrize("controller", [PSI_ZDOT, R_THETA])
def test_the_c_firmware_runs_the_pitch_loop_as_the_python_one(controller: str, tmp_path,
                                                               tmp_path_factory) -> None:
    """The same frame script to the Python node and the native C process: the same FIN_CMD and
    FW_STATUS every period; the stern follows θ, the jump is refused (SENSOR_IMPLAUSIBLE once),
    and θ's silence ends in FAILSAFE with SENSOR_STALE."""
    require_tool("gcc")
    img = load(shared_image_of(tmp_path_factory, controller))
    pl = img.pitch_loop
    assert pl is not None
    script = _theta_script(img, pl.trim_counts)
    app = FirmwareApp(img, Params())
    _node, py = play_python(app, script, f"pitch-{controller}")
    cmds = {t: raw for t, name, raw in py if name == "FIN_CMD"}
    status = {t: raw for t, name, raw in py if name == "FW_STATUS"}
    assert cmds[29]["Stern"] - cmds[9]["Stern"] > 0  # θ up: the stern command rises
    assert any(status[t]["Faults"] & (1 << FaultBit.SENSOR_IMPLAUSIBLE)
               for t in range(30, 34) if t in status)
    wire = app.wire
    assert [status[t]["State"] for t in (20, 40) if t in status] == [
        wire.state_raw(State.ACTIVE)] * len([t for t in (20, 40) if t in status])
    last = status[max(status)]
    assert last["Faults"] & (1 << FaultBit.SENSOR_STALE)
    assert last["State"] == wire.state_raw(State.FAILSAFE) and app.state == State.FAILSAFE
    c = play_native(img, script, tmp_path)
    assert c == py
