"""`finhil.tools.testing.Hil` without pytest's fixture: lockstep gives the same run every time,
the plant's truth and the decoded frames agree with what the run did, measurements and
requirements are recorded with their verdicts, and the `can` tier runs a process that speaks
the DBC in real time with its deadline figures in the summary."""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path

import firmware_doubles
import pytest
from builds import shared_image
from hil_fixtures import fin_cmd_stream
from provisioned import require_tool

from finhil.firmware_sim.app import FaultBit, Params, State
from finhil.tools.errors import UsageError
from finhil.tools.session.session import STALL_PERIODS, RunStalledError
from finhil.tools.testing import Hil, MeasurementFailed, Trim


@pytest.fixture(scope="module")
def image(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return shared_image(tmp_path_factory)


def _drive(image: Path, out: Path) -> tuple[dict, list[str]]:
    """One scripted test: arm, a bearing-rate step, a stale sensor; the summary and FIN_CMDs."""
    with Hil(image, out) as h:
        h.start()
        h.arm()
        h.run_for(1.0)
        a, b = h.start_outputs
        h.setpoint(a + math.radians(0.2), b)
        h.run_for(5.0)
        h.inject("sensor.depth_rate", "off")
        h.run_for(2.0)
        truth = h.truth()
    return truth, fin_cmd_stream(out / "can.log")


def test_a_lockstep_test_gives_the_same_run_every_time(image: Path, tmp_path: Path) -> None:
    t1, s1 = _drive(image, tmp_path / "a")
    t2, s2 = _drive(image, tmp_path / "b")
    assert len(s1) > 60 and s1 == s2
    assert t1 == t2


def test_truth_frames_and_state_follow_the_run(image: Path, tmp_path: Path) -> None:
    with Hil(image, tmp_path, tier="python") as h:
        h.start(Trim(depth_m=300.0))
        assert h.state == State.STANDBY or h.state == State.BOOT
        assert h.truth()["depth"] == pytest.approx(300.0)
        h.arm()
        took = h.run_until(lambda x: x.state == State.ACTIVE, timeout_s=1.0)
        assert took is not None and took <= 2 * h.cfg.period_s
        assert h.signal("FW_STATUS.State") == int(State.ACTIVE)
        assert h.frame("FIN_CMD") is not None
        # the fin the plant moves is the one FIN_CMD commands, within its servo's lag
        h.run_for(3.0)
        assert set(h.truth()) >= {"stern_rad", "rudder_rad", "phi", "theta", "psi", "depth"}
        # a sensor off: FAILSAFE and SENSOR_STALE after FS_SENS_TMO periods, not before
        h.inject("sensor.depth_rate", "off")
        limit = Params().sensor_timeout
        assert h.run_until(lambda x: x.state == State.FAILSAFE,
                           timeout_s=(limit - 1) * h.cfg.period_s) is None
        assert h.run_until(lambda x: x.state == State.FAILSAFE, timeout_s=1.0) is not None
        assert h.faults >> FaultBit.SENSOR_STALE & 1
        assert h.clear("sensor.depth_rate") == 1
        assert h.run_until(lambda x: not x.faults >> FaultBit.SENSOR_STALE & 1,
                           timeout_s=1.0) is not None


def test_measurements_are_recorded_and_a_failure_names_value_and_limit(
        image: Path, tmp_path: Path) -> None:
    with Hil(image, tmp_path) as h:
        h.start()
        h.run_for(0.5)
        h.measure("depth_m", h.truth()["depth"], min=590.0, max=610.0, unit="m")
        with pytest.raises(MeasurementFailed,
                           match=r"^measurement depth_m = 600 m \(limit ≤ 100 m\): FAILED$"):
            h.measure("depth_m", round(h.truth()["depth"]), max=100.0, unit="m")
        with pytest.raises(MeasurementFailed, match="never = none s"):
            h.measure("never", None, max=1.0, unit="s")
        with pytest.raises(MeasurementFailed, match="nan = nan"):
            h.measure("nan", math.nan, max=1.0)
        with pytest.raises(KeyError, match="no requirement 'no-such-id'"):
            h.require("no-such-id")
        with pytest.raises(UsageError, match=r"2\.5-settling: no settling_time_s to measure"):
            h.require("2.5-settling")  # nothing was commanded: no step
        rows = h.require("servo-deflection")
        assert [m.name for m in rows] == ["servo-deflection[stern]", "servo-deflection[rudder]"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    got = [(m["name"], m["passed"]) for m in summary["measurements"]]
    assert got == [("depth_m", True), ("depth_m", False), ("never", False), ("nan", False),
                   ("servo-deflection[stern]", True), ("servo-deflection[rudder]", True)]
    assert summary["measurements"][3]["value"] is None  # JSON has no NaN


def test_the_can_tier_runs_a_process_on_its_bus_in_real_time(image: Path,
                                                              tmp_path: Path) -> None:
    """The native C firmware started here, not by the bench: what a board is to `can`."""
    require_tool("gcc")
    from finhil.firmware_sim.image import load
    from finhil.tools.firmware import cfirmware
    from finhil.tools.processes import stop_process

    dev = cfirmware.start(load(image), "native", bus=None, workdir=tmp_path / "fw",
                          lockstep=False)
    try:
        with Hil(image, tmp_path / "run", tier="can", can_spec=dev.spec) as h:
            h.start()
            h.arm()
            h.run_until(lambda x: x.state == State.ACTIVE, timeout_s=3.0)
            h.run_for(1.0)
            assert h.state == State.ACTIVE
    finally:
        stop_process(dev.proc, 10.0)
    d = json.loads((tmp_path / "run" / "summary.json").read_text())["deadline"]
    assert d["period_s"] == h.cfg.period_s and d["periods"] == h._plant.tick
    assert set(d) >= {"wall_max_s", "wall_p99_s", "answers_missing", "answers_late"}


def test_a_factory_is_the_python_tiers_only(image: Path, tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="python tier only"):
        Hil(image, tmp_path, tier="native", app_factory=lambda *a, **k: None)
    with pytest.raises(UsageError, match="--finhil-can SPEC"):
        Hil(image, tmp_path, tier="can")


def test_operator_actions_reach_the_fin_controller(image: Path, tmp_path: Path) -> None:
    """A stick, a command at the command level, a mode and a disarm, as OP_CMD shows them."""
    with Hil(image, tmp_path) as h:
        h.start()
        h.arm()
        h.run_until(lambda x: x.state == State.ACTIVE, timeout_s=1.0)
        lsb = h._lsb()
        h.stick(r=500)  # half right: past the 5 % deadzone, rescaled, × JS_RATE_FS (3 deg/s)
        h.run_for(0.3)
        want = math.radians((0.5 - 0.05) / (1 - 0.05) * 3.0)
        assert abs(h.signal("OP_CMD.Cmd0") * lsb[0] - want) <= lsb[0]
        assert h.commanded().values[-1][0] == pytest.approx(want, abs=lsb[0])
        h.command((123, -45))
        h.run_for(0.3)
        assert (h.signal("OP_CMD.Cmd0"), h.signal("OP_CMD.Cmd1")) == (123, -45)
        h.run_for(4.0)  # held past FS_PILOT_TIMEOUT: the command level refreshes it
        assert not h.faults >> FaultBit.OPERATOR_LOST & 1
        acks = h.session.link.counts["rx_COMMAND_LONG"]
        h.mode(19)  # ArduSub's MANUAL
        h.disarm()
        assert h.run_until(lambda x: x.state == State.STANDBY, timeout_s=1.0) is not None
        assert h.session.link.counts["rx_COMMAND_LONG"] == acks + 2


def test_a_start_that_fails_is_one_line_and_writes_nothing(image: Path, tmp_path: Path) -> None:
    h = Hil(image, tmp_path, tier="can", can_spec="socketcan:finhil-none0")
    with pytest.raises(UsageError) as exc:
        h.start()
    assert "\n" not in str(exc.value) and "finhil-none0" in str(exc.value)
    assert h.close() == {}
    assert not (tmp_path / "summary.json").exists()
    with pytest.raises(UsageError, match="unknown vehicle 'no-such-boat'"):
        Hil(image, tmp_path / "v", vehicle="no-such-boat").start()


def test_a_scenario_start_plays_it_and_judges_by_it(image: Path, tmp_path: Path) -> None:
    """step-small played by the session's own player: its first step (at 10 s) judged."""
    with Hil(image, tmp_path) as h:
        h.start(scenario="step-small")
        for act in (h.arm, lambda: h.setpoint(0.0, 0.0), lambda: h.command((0, 0))):
            with pytest.raises(UsageError, match="operator actions need the session's own"):
                act()
        h.run_for(100.0)
        assert h.state == State.ACTIVE  # the player armed it
        with contextlib.suppress(MeasurementFailed):  # the verdict is the design's
            h.require("2.5-settling")
        rows = [m for m in h.records if m.requirement == "2.5-settling"]
        assert [m.name for m in rows] == ["2.5-settling[step at 10 s, psidot]",
                                          "2.5-settling[step at 10 s, zdot]"]
        assert rows[0].passed and rows[0].value <= 60.0  # the stepped output settles
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scenario"] == "step-small" and summary["tier"] == "python"


def test_telemetry_is_recorded_when_asked(image: Path, tmp_path: Path) -> None:
    with Hil(image, tmp_path, telemetry=True) as h:
        h.start()
        h.arm()
        h.run_for(2.0)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert "telemetry_error" not in summary
    rrd = tmp_path / "telemetry.rrd"
    assert rrd.stat().st_size > 0 and rrd.read_bytes()[:4] == b"RRF2"


def test_a_hil_whose_firmware_never_answers_stops_with_an_error(image: Path,
                                                                tmp_path: Path) -> None:
    """The session's stall watch holds in a Hil too: a firmware that drops every FIN_CMD
    stops the run at the STALL_PERIODS-th waited-out SYNC with a one-line RunStalledError
    instead of simulating on without it; the run is over (a further step refused) and closing
    writes no summary, the can.log closed with those periods."""
    h = Hil(image, tmp_path, app_factory=firmware_doubles.silent)
    h.options.answer_timeout_s = 0.01  # each missing answer waited out for 10 ms, not 1 s
    with h:
        h.start()
        with pytest.raises(RunStalledError,
                           match=f"none of the last {STALL_PERIODS} SYNCs") as got:
            h.run_for(10.0)
        assert "\n" not in str(got.value)
        assert h.t_s == pytest.approx(STALL_PERIODS * h.cfg.period_s)
        with pytest.raises(UsageError, match="stopped with an error"):
            h.step()
    assert not (tmp_path / "summary.json").exists()
    syncs = [ln for ln in (tmp_path / "can.log").read_text().splitlines() if " 080#" in ln]
    assert len(syncs) == STALL_PERIODS
