"""The telemetry tap (issue 9): periods and events from bus traffic, the recording read back with
rerun's own tools (lossless against the control steps, values against the plant's record), the
sinks and their failures, `finhil view`, and the web viewer in headless Chromium.

A HIL run gets its tap through `simulate(telemetry=tap)`: beside the candump log on the bus
(`FanOut`) and as the monitor of the firmware's MAVLink endpoint — what `finhil run --rerun ...`
does. No timing assertions; every wait is a bounded poll.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import urllib.request
from pathlib import Path

import can
import numpy as np
import pytest
from recording_support import by_tick, period_traffic, read_recording

os.environ.setdefault("RERUN_ANALYTICS", "0")

from finhil.bus.codec import REASONS, Encoder
from finhil.bus.load import frame_bits
from finhil.bus.wire import WIRE
from finhil.tools.telemetry import blueprint as lay
from finhil.tools.telemetry.args import parse_rerun
from finhil.tools.telemetry.model import TelemetryModel
from finhil.tools.telemetry.tap import TelemetryTap
from finhil.tools.telemetry.viewers import rerun_binary
from finhil.tools.telemetry.writer import quaternions

ROOT = Path(__file__).resolve().parents[3]  # the repository
# 200 s, 2000 control periods, with ramps on both axes (the link's command reports must line up
# with the bus periods at every change, not just on a constant command)
RAMPS = """name = "telemetry-ramps"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = [[0.0, -1.0, 0.0], [40.0, -1.0, 0.0], [45.0, -1.5, 0.5], [100.0, -1.5, 0.5],
          [103.0, -0.5, -0.3], [200.0, -0.5, -0.3]]
"""
DEG = 180.0 / math.pi


# ------------------------------------------------------------------------------ helpers


# ------------------------------------------------------------------------------ the core
def test_periods_follow_sync_and_the_senders() -> None:
    """Plant frames before SYNC(k) and the firmware's answers after it make period k; sim time
    comes from DIAG_POS_Z.SimTimeMs."""
    enc = Encoder()
    m = TelemetryModel()
    for k in range(3):
        for msg in period_traffic(enc, k):
            m.feed(msg, 1000.0 + k)
    m.finish()
    periods, events = m.drain()
    assert [p.tick for p in periods] == [0, 1, 2]
    assert [p.sim_s for p in periods] == pytest.approx([0.0, 0.1, 0.2])
    assert all(p.answered for p in periods)
    assert {"SENS_DEPTH", "FIN_STATUS", "DIAG_ATT", "SYNC", "FW_STATUS", "FIN_CMD"} <= set(
        periods[1].frames)
    assert periods[1].wall_s == 1001.0
    assert any("firmware state none → ACTIVE" in e.text for e in events)


def test_events_state_faults_missing_answers_rejections() -> None:
    enc = Encoder()
    m = TelemetryModel()
    traffic = []
    traffic += period_traffic(enc, 0, state=2)
    traffic += period_traffic(enc, 1, state=2, faults=1 << 2)  # operator command lost
    traffic += period_traffic(enc, 2, state=3, faults=1 << 2, answer=False)  # FAILSAFE
    traffic += period_traffic(enc, 3, state=3, faults=0)
    bad = enc.encode("SENS_RATES", {"P": 0.0, "Q": 0.0, "R": 0.0})
    data = bytearray(bad.data)
    data[0] ^= 0xFF  # CRC broken
    traffic.append(can.Message(arbitration_id=bad.arbitration_id, data=bytes(data),
                               is_extended_id=False))
    traffic += period_traffic(enc, 4, state=3)
    for msg in traffic:
        m.feed(msg, 0.0)
    m.finish()
    periods, events = m.drain()
    text = [(e.tick, e.level, e.text) for e in events]
    assert (1, "WARN", "fault set: operator lost") in text
    assert (2, "ERROR", "firmware state ACTIVE → FAILSAFE") in text
    assert (2, "WARN", "no FIN_CMD answer to SYNC 2") in text
    assert any(t == 3 and "resumed" in s for t, _l, s in text)
    assert (3, "INFO", "fault cleared: operator lost") in text
    # the broken frame, and the next SENS_RATES: its alive counter skips the lost one
    assert any(lvl == "WARN" and "rejected 2 frame" in s and "crc_mismatch 1" in s
               and "counter_skipped 1" in s for _t, lvl, s in text)
    assert [p.answered for p in periods] == [True, True, False, True, True]
    assert periods[-1].rejected["crc_mismatch"] == 1
    assert periods[-1].rejected["counter_skipped"] == 1


def test_bus_load_is_frame_bits_over_the_last_second() -> None:
    enc = Encoder()
    m = TelemetryModel()
    traffic = [period_traffic(enc, k) for k in range(25)]
    for frames in traffic:
        for msg in frames:
            m.feed(msg, 0.0)
    m.finish()
    periods, _ = m.drain()
    bits = sum(frame_bits(len(msg.data), msg.is_extended_id) for msg in traffic[0])
    assert periods[-1].load_percent == pytest.approx(100.0 * bits / 0.1 / 500_000)
    assert periods[-1].frames_seen == len(traffic[0])


def test_set_commands_hold_from_their_time() -> None:
    m = TelemetryModel()
    m.set_commands(0.0, {"psidot": 0.01, "zdot": 0.0})
    m.set_commands(5.0, {"zdot": 0.2})
    assert m.commanded == ("psidot", "zdot")
    assert m.commands_at(4.99) == {"psidot": 0.01, "zdot": 0.0}
    assert m.commands_at(5.0) == {"psidot": 0.01, "zdot": 0.2}


def test_quaternion_of_heading_and_pitch() -> None:
    """ψ = 90°: body x (forward) points east; θ = 90°: body x points up (−z, NED)."""
    def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
        x, y, z, w = q
        u = np.array([x, y, z])
        return v + 2 * np.cross(u, np.cross(u, v) + w * v)

    q = quaternions(np.array([0.0]), np.array([0.0]), np.array([math.pi / 2]))[0]
    assert rotate(q, np.array([1.0, 0, 0])) == pytest.approx([0, 1, 0], abs=1e-12)
    q = quaternions(np.array([0.0]), np.array([math.pi / 2]), np.array([0.0]))[0]
    assert rotate(q, np.array([1.0, 0, 0])) == pytest.approx([0, 0, -1], abs=1e-12)


def test_tap_never_raises_on_garbage(tmp_path: Path) -> None:
    warnings: list[str] = []
    tap = TelemetryTap(tmp_path / "t.rrd", process=False, warn=warnings.append)
    std = {"is_extended_id": False}
    tap.on_message_received(can.Message(arbitration_id=0x7FF, data=b"\x00" * 8, **std))
    tap.on_message_received(can.Message(arbitration_id=WIRE.frame_id("SENS_RATES"),
                                        is_error_frame=True, **std))
    tap.on_message_received(can.Message(arbitration_id=WIRE.frame_id("SYNC"),  # short: 2 bytes
                                        data=b"\x01\x02", **std))
    for msg in period_traffic(Encoder(), 0):
        tap.on_message_received(msg)
    stats = tap.stop()
    assert stats["periods"] == 1
    assert stats["rejected"]["unknown_id"] == 1 and stats["rejected"]["malformed"] == 1
    assert stats["rejected"]["wrong_dlc"] == 1
    assert tap.stop() is stats  # idempotent


# ------------------------------------------------------------------------------ a HIL run
@pytest.fixture(scope="module")
def image(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session's psi-zdot image of the default vehicle (built once per test run)."""
    from hil_fixtures import shared_image

    return shared_image(tmp_path_factory)


@pytest.fixture(scope="module")
def hil_run(image: Path, tmp_path_factory: pytest.TempPathFactory):
    """A 200 s scenario with ramps in lockstep with the tap (worker process, sink save) beside
    the candump log: (run folder, summary, plant node, tap, scenario)."""
    from finhil.tools.session.config import load_config
    from finhil.tools.session.run import run_scenario
    from finhil.tools.session.scenario import load

    out = tmp_path_factory.mktemp("telemetry-run")
    (out / "ramps.toml").write_text(RAMPS)
    scen = load(str(out / "ramps.toml"))
    cfg = load_config(image)
    tap = TelemetryTap(out / "telemetry.rrd", scenario=scen, length_m=cfg.vehicle.length)
    res = run_scenario(cfg, scen, out, telemetry=tap)
    return out, res.summary, res.plant, tap, scen


@pytest.fixture(scope="module")
def recording(hil_run) -> dict[str, dict[str, list]]:
    return read_recording(hil_run[0] / "telemetry.rrd")


def test_run_is_recorded_and_verified(hil_run) -> None:
    out, summary, plant, tap, _ = hil_run
    assert tap.warnings == [] and "error" not in tap.stats
    assert (out / "can.log").stat().st_size > 0  # the candump log beside it, unchanged
    # the worker writes no footer (its chunk manifest would grow with the run in memory)
    res = subprocess.run([rerun_binary(), "rrd", "verify", "--check-footers", "false",
                          str(out / "telemetry.rrd")], capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    assert tap.stats["periods"] == len(plant.rec.t) == summary["firmware"]["steps"]


PER_PERIOD = {
    "heading/psidot_deg_s": "Scalars:scalars", "heading/r_deg_s": "Scalars:scalars",
    "depth/zdot_m_s": "Scalars:scalars", "depth/theta_deg": "Scalars:scalars",
    "heading/rudder_deg": "Scalars:scalars", "depth/stern_deg": "Scalars:scalars",
    "fins/sail_deg": "Scalars:scalars", "depth/depth_m": "Scalars:scalars",
    "fins/limit_flags": "Scalars:scalars", "firmware/saturation": "Scalars:scalars",
    "firmware/state": "Scalars:scalars", "firmware/faults": "Scalars:scalars",
    "firmware/step_time_us": "Scalars:scalars", "firmware/answered": "Scalars:scalars",
    "bus/load_percent": "Scalars:scalars", "bus/frames": "Scalars:scalars",
    "bus/rejected": "Scalars:scalars", "attitude/body": "Transform3D:quaternion",
    "attitude/body/stern_fin": "Transform3D:quaternion",
    "attitude/body/rudder_fin": "Transform3D:quaternion",
    "attitude/body/sail_fin": "Transform3D:quaternion",
    "world/sub": "Transform3D:translation",
}


def test_every_control_step_is_in_the_recording(hil_run, recording) -> None:
    """Lossless: every per-period entity has exactly one row per control step, no gaps, and
    sim_time = tick x 0.1 s."""
    n = len(hil_run[2].rec.t)
    assert n == 2000
    for ent, comp in PER_PERIOD.items():
        rows = recording[f"/{ent}#{comp}"]
        assert sorted(rows["tick"]) == list(range(n)), ent
        assert sorted(rows["sim_time_ns"]) == [k * 100_000_000 for k in range(n)], ent
    assert set(hil_run[3].stats["rows"]) >= set(PER_PERIOD)


def test_recorded_values_match_the_plant(hil_run, recording) -> None:
    """Content: measurements and fins against the plant's own record
    (within one LSB of their frames), errors = commanded − measured, the 3D track = truth."""
    _, _, plant, _, _ = hil_run
    rec = plant.rec
    truth = plant.outputs()
    psidot = by_tick(recording["/heading/psidot_deg_s#Scalars:scalars"])
    for k in (0, 1, 500, 1999):
        c, y, e = psidot[k]
        assert y == pytest.approx(truth["psidot"][k] * DEG, abs=2.0**-17 * DEG)
        assert e == pytest.approx(c - y, abs=1e-12)
    zdot = by_tick(recording["/depth/zdot_m_s#Scalars:scalars"])
    assert zdot[700][1] == pytest.approx(truth["zdot"][700], abs=2.0**-12)
    rudder = by_tick(recording["/heading/rudder_deg#Scalars:scalars"])
    stern = by_tick(recording["/depth/stern_deg#Scalars:scalars"])
    for k in (1, 10, 1500):
        # FIN_CMD(k) = the command of step k; FIN_STATUS(k) = the angle after step k - 1
        assert rudder[k][0] == pytest.approx(rec.fin_cmd[k][2] * DEG, abs=2.0**-15 * DEG)
        assert stern[k][0] == pytest.approx(rec.fin_cmd[k][0] * DEG, abs=2.0**-15 * DEG)
        assert rudder[k][1] == pytest.approx(rec.fins[k - 1][2] * DEG, abs=2.0**-13 * DEG)
    sub = by_tick(recording["/world/sub#Transform3D:translation"])
    for k in (0, 999):
        assert sub[k][0] == pytest.approx(rec.state[k][8:11], abs=1e-3)
    state = by_tick(recording["/firmware/state#Scalars:scalars"])
    assert set(v[0] for v in state.values()) == {2.0}  # ACTIVE throughout
    rejected = by_tick(recording["/bus/rejected#Scalars:scalars"])
    assert len(rejected[1999]) == 1 + len(REASONS) and rejected[1999][0] == 0.0
    load = by_tick(recording["/bus/load_percent#Scalars:scalars"])
    assert 1.0 < load[1999][0] < 10.0  # the DBC's budget is 3.5 %
    events = recording["/events#TextLog:text"]["values"]
    assert any("firmware state none → ACTIVE" in str(e) for e in events)


def test_commanded_values_come_from_the_link(hil_run, recording) -> None:
    """The commanded series are what the firmware reported over MAVLink (NAMED_VALUE_FLOAT
    `*_cmd`, float32), at every control step equal to the scenario the ground station played:
    the link's reports line up with the bus periods in time."""
    _, _, _, tap, scen = hil_run
    assert tap.stats["link"]["commanded"] == ["psidot", "zdot"]
    psidot = by_tick(recording["/heading/psidot_deg_s#Scalars:scalars"])
    zdot = by_tick(recording["/depth/zdot_m_s#Scalars:scalars"])
    changes = 0
    for k in range(len(psidot)):
        rate, depth = scen.commands(k * 0.1)
        assert psidot[k][0] == pytest.approx(rate * DEG, rel=2.0**-23), k
        assert psidot[k][0] != rate * DEG  # float32 from the link, not the scenario's float
        assert zdot[k][0] == pytest.approx(depth, rel=2.0**-23, abs=1e-12), k
        changes += k > 0 and scen.commands(k * 0.1) != scen.commands((k - 1) * 0.1)
    assert changes == 80  # the ramps (5 s + 3 s): a report a period early or late would not match


def test_the_operator_link_is_recorded(hil_run, recording) -> None:
    """The link's own rows and events: one packet-count row per vehicle second (SYS_STATUS)
    with no rejections, the ground station's setpoints at the steps that took them, equal to
    the scenario (as the tlog has them), and the operator's arm command with its answer."""
    from finhil.tools.telemetry.link import STAMP, split_records

    out, _, plant, tap, scen = hil_run
    n = len(plant.rec.t)
    packets = recording["/link/packets#Scalars:scalars"]
    assert sorted(packets["tick"]) == list(range(0, n, 10))  # SYS_STATUS at 1 Hz
    assert all(v[2] == 0.0 and v[3] == 0.0 for v in packets["values"])  # nothing rejected
    # every packet of the tlog was seen by the tap, each way
    records, rest, skipped = split_records((out / "mavlink.tlog").read_bytes())
    assert rest == b"" and skipped == 0
    link = tap.stats["link"]
    assert link["from_vehicle"] + link["from_gcs"] == len(records)
    assert link.get("undecodable", 0) == 0
    up = sum(v[0] for v in packets["values"])
    down = sum(v[1] for v in packets["values"])
    assert up <= link["from_vehicle"] and down <= link["from_gcs"]  # the last second's wait
    assert link["from_gcs"] - down < 15 and link["from_vehicle"] - up < 40
    sp = recording["/link/setpoint#Scalars:scalars"]
    assert len(sp["values"]) >= 1
    for tick, (rate_deg, vz) in zip(sp["tick"], sp["values"], strict=True):
        rate, depth = scen.commands(tick * 0.1)
        assert rate_deg == pytest.approx(rate * DEG, rel=2.0**-23)
        assert vz == pytest.approx(depth, rel=2.0**-23, abs=1e-12)
    assert STAMP.unpack_from(records[0])[0] > 0
    events = [str(e) for e in recording["/events#TextLog:text"]["values"]]
    assert any("operator link: ground station (system 255) heard" in e for e in events)
    assert any("operator commands COMPONENT_ARM_DISARM (arm)" in e for e in events)
    assert any("vehicle answers COMPONENT_ARM_DISARM: ACCEPTED" in e for e in events)
    assert any("vehicle says: STANDBY -> ACTIVE" in e for e in events)


# ------------------------------------------------------------------------------ sinks
def _short_run(tap: TelemetryTap, periods: int = 30) -> dict:
    enc = Encoder()
    for k in range(periods):
        for msg in period_traffic(enc, k, pos=(k * 2.0, k * 0.5, 10 + 0.1 * k)):
            tap.on_message_received(msg)
    return tap.stop()


def _verify(path: Path) -> None:
    res = subprocess.run([rerun_binary(), "rrd", "verify", str(path)], capture_output=True,
                         text=True, check=False)
    assert res.returncode == 0, res.stderr[-2000:]


def test_connect_without_viewer_warns_once_and_records(tmp_path: Path) -> None:
    from finhil.tools.telemetry.viewers import free_port

    warnings: list[str] = []
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"  # nobody listens there
    tap = TelemetryTap(tmp_path / "t.rrd", sink="connect", url=url, process=False,
                       warn=warnings.append)
    stats = _short_run(tap)
    assert len(warnings) == 1 and "no viewer listening" in warnings[0]
    assert stats["periods"] == 30
    _verify(tmp_path / "t.rrd")


def test_spawn_without_display_warns_once_and_records(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    warnings: list[str] = []
    tap = TelemetryTap(tmp_path / "t.rrd", sink="spawn", process=False, warn=warnings.append)
    stats = _short_run(tap)
    assert len(warnings) == 1 and "no display" in warnings[0]
    assert stats["periods"] == 30
    _verify(tmp_path / "t.rrd")


def test_serve_streams_to_the_web_viewer_and_the_file(tmp_path: Path) -> None:
    warnings: list[str] = []
    tap = TelemetryTap(tmp_path / "t.rrd", sink="serve", process=False, warn=warnings.append)
    assert warnings == [] and tap.server is not None
    with urllib.request.urlopen(f"http://127.0.0.1:{tap.server.web_port}/", timeout=10) as r:
        assert r.status == 200 and b"<html" in r.read(4096).lower()
    assert tap.viewer_url == tap.server.grpc_url
    stats = _short_run(tap)
    assert stats["warnings"] == [] and stats["periods"] == 30
    assert tap.server.proc.poll() is not None  # stopped with the tap (keep_serving=False)
    _verify(tmp_path / "t.rrd")


def test_a_dead_worker_does_not_stop_the_run(tmp_path: Path) -> None:
    warnings: list[str] = []
    tap = TelemetryTap(tmp_path / "t.rrd", warn=warnings.append, flush_interval_s=0.0)
    tap._proc.kill()  # the worker this tap started
    tap._proc.wait(10)
    enc = Encoder()
    for k in range(200):
        for msg in period_traffic(enc, k):
            tap.on_message_received(msg)
    tap.set_commands(1.0, {"psidot": 0.0})
    stats = tap.stop(timeout_s=30)
    assert "error" in stats
    assert warnings  # said so; nothing raised


def test_parse_rerun_argument() -> None:
    assert vars(parse_rerun(["save"])) == {"mode": "save", "url": None}
    assert vars(parse_rerun(["connect", "rerun+http://127.0.0.1:1/proxy"]))["url"].endswith(
        "/proxy")
    for bad in (["show"], ["save", "x"], ["connect", "a", "b"], []):
        with pytest.raises(ValueError):
            parse_rerun(bad)


def test_blueprint_names_every_plotted_entity() -> None:
    """Every plotted entity of the writer has a view in the blueprint (by origin)."""
    import rerun.blueprint as rrb

    from finhil.tools.telemetry.writer import RerunWriter

    def views(node) -> list:
        if isinstance(node, rrb.View):
            return [node]
        return [v for c in node.contents for v in views(c)]

    from finhil.tools.session.scenario import load

    sea = load("periscope-head-seas").environment.wave_field()
    for field in (None, sea):  # calm water, and a run in waves (its elevation plotted too)
        found = {str(v.origin).strip("/"): type(v).__name__
                 for v in views(lay.blueprint(("psidot", "zdot"), 200.0, sea=field is not None)
                                .root_container)}
        writer = RerunWriter.__new__(RerunWriter)  # only its table of series
        writer.commanded, writer.sea = ("psidot", "zdot"), field
        writer.sea_loads = field  # a run in waves records the loads too (any non-None)
        plotted = set(writer.series()) - {lay.FW_FAULTS, lay.FW_STEP_TIME, lay.FW_ANSWERED,
                                          lay.BUS_FRAMES}  # recorded, not laid out
        assert {p: "TimeSeriesView" for p in plotted}.items() <= found.items()
        assert (lay.SEA_ELEVATION in found) == (field is not None)
        assert (lay.SEA_HEAVE in found) == (lay.SEA_PITCH in found) == (field is not None)
    assert found[lay.WORLD] == found[lay.ATTITUDE] == "Spatial3DView"
    assert found[lay.EVENTS] == "TextLogView"


# ------------------------------------------------------------------------------ finhil view
def test_view_command_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                             capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    from finhil.tools.commands.view import register

    parser = argparse.ArgumentParser(prog="finhil")
    register(parser.add_subparsers(dest="command"))
    from finhil.tools.errors import UsageError

    args = parser.parse_args(["view", str(tmp_path)])
    with pytest.raises(UsageError, match=r"has no telemetry\.rrd"):
        args.func(args)
    (tmp_path / "telemetry.rrd").write_bytes(b"")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(UsageError, match="--web"):
        args.func(args)


# ------------------------------------------------------------------------------ in a browser
@pytest.mark.skipif(os.environ.get("FINHIL_BROWSER_TEST") != "1",
                    reason="opt-in (FINHIL_BROWSER_TEST=1): how long the web viewer takes to "
                           "load a recording under software rendering depends on machine load, "
                           "which a test must not; the documented script "
                           "scripts/screenshot_viewer.py made docs/screenshot.png")
def test_web_viewer_renders_the_recording_in_chromium(hil_run, tmp_path: Path) -> None:
    """The web viewer, served for the finished run, shows its plots in headless Chromium: the
    screenshot has the colours of the commanded and measured series."""
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import screenshot_viewer as shot
    finally:
        sys.path.pop(0)
    exe = shot.find_chromium()
    if exe is None:
        pytest.skip("no Chromium on this machine (apt-get install -y chromium)")
    out = shot.screenshot(hil_run[0] / "telemetry.rrd", tmp_path / "shot.png", chromium=exe,
                          wait_s=10.0, tries=3)
    assert shot.shows_recording(out.read_bytes()), shot.series_pixels(out.read_bytes())


def test_no_process_left_behind(hil_run) -> None:
    """The worker of the run has exited."""
    tap = hil_run[3]
    assert tap._proc is not None and tap._proc.poll() is not None
