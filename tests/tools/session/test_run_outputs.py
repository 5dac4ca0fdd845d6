"""What `finhil run` and `finhil sim` say they wrote (issue 13 §2): a recording that cannot be
written stops the run before it starts (exit 2, one line), `--rerun off` runs without one, the
closing lines list exactly the files that exist, and a failed run leaves no empty folder.

The failure that made this issue: a rerun-sdk whose blueprint API had changed (TimePanel lost
`play_state`), so the tap never started, no telemetry.rrd was written and the run still exited 0
claiming it. Here the blueprint is made to raise the same TypeError.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cli_support import run, run_main, short_scenario
from hil_fixtures import shared_image

from finhil.tools.commands._run_folder import RUN_FILES
from finhil.tools.telemetry import blueprint as telemetry_blueprint
from finhil.tools.telemetry.tap import TelemetryError, TelemetryTap, check_recording


@pytest.fixture(scope="module")
def image(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return shared_image(tmp_path_factory)


@pytest.fixture()
def scenario(tmp_path: Path) -> Path:
    return short_scenario(tmp_path)


def wrote(stdout: str) -> list[Path]:
    """The files named on the closing `wrote ...` line."""
    (line,) = [ln for ln in stdout.splitlines() if ln.startswith("wrote ")]
    return [Path(p) for p in line.removeprefix("wrote ").split(", ")]


def one_line_error(code: int, err: str, *needles: str) -> None:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_closing_line_lists_exactly_the_files_that_exist(image: Path, scenario: Path,
                                                          tmp_path: Path, capsys) -> None:
    out = tmp_path / "ok"
    code, stdout, err = run(["run", "--image", str(image), "--scenario", str(scenario),
                             "--out", str(out)], capsys)
    assert code == 0, err
    listed = wrote(stdout)
    present = [out / n for n in RUN_FILES if (out / n).is_file()]
    assert listed == present
    assert out / "telemetry.rrd" in listed and out / "summary.json" in listed
    assert f"finhil view {out}" in stdout
    # the units of every figure are printed (no bare "SI")
    assert "psidot (rad/s): integral error" in stdout and " rad (first 100 s" in stdout
    assert "zdot (m/s): integral error" in stdout and " m (first 100 s" in stdout
    assert "z is down; the run starts at 600 m" in stdout and " SI" not in stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["start_depth_m"] == 600.0 and "telemetry_error" not in summary


def test_rerun_off_runs_without_a_recording(image: Path, scenario: Path, tmp_path: Path,
                                            capsys) -> None:
    out = tmp_path / "off"
    code, stdout, err = run(["run", "--image", str(image), "--scenario", str(scenario),
                             "--out", str(out), "--rerun", "off"], capsys)
    assert code == 0, err
    assert not (out / "telemetry.rrd").exists()
    assert "telemetry.rrd" not in stdout and "finhil view" not in stdout
    assert wrote(stdout) == [out / "summary.json", out / "can.log", out / "mavlink.tlog"]


def test_a_rerun_that_cannot_build_the_layout_stops_the_run(
        image: Path, scenario: Path, tmp_path: Path, capsys,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The fresh-install failure: exit 2 before the run, one line naming rerun-sdk and the tested
    range, and no output folder (nor its parents) left behind."""
    def broken(*_a, **_k):
        raise TypeError("TimePanel.__init__() got an unexpected keyword argument 'play_state'")

    monkeypatch.setattr(telemetry_blueprint, "blueprint", broken)
    out = tmp_path / "new" / "run"
    code, stdout, err = run(["run", "--image", str(image), "--scenario", str(scenario),
                             "--out", str(out)], capsys)
    one_line_error(code, err, "finhil run: error:", "rerun-sdk", "play_state", "--rerun off")
    assert stdout == "" and not (tmp_path / "new").exists()
    # the same request with --rerun off runs
    code, _stdout, err = run(["run", "--image", str(image), "--scenario", str(scenario),
                              "--out", str(out), "--rerun", "off"], capsys)
    assert code == 0, err


def test_a_recording_path_that_cannot_be_written(image: Path, scenario: Path, tmp_path: Path,
                                                 capsys) -> None:
    out = tmp_path / "blocked"
    (out / "telemetry.rrd").mkdir(parents=True)  # a folder where the file should go
    code, stdout, err = run(["run", "--image", str(image), "--scenario", str(scenario),
                             "--out", str(out)], capsys)
    one_line_error(code, err, "cannot write", "telemetry.rrd")
    assert stdout == "" and sorted(p.name for p in out.iterdir()) == ["telemetry.rrd"]
    code, _o, err = run(["sim", "--image", str(image), "--out", str(out)], capsys)
    one_line_error(code, err, "finhil sim: error:", "cannot write", "telemetry.rrd")


def test_a_failed_run_leaves_no_empty_folder(tmp_path: Path, capsys) -> None:
    """A bad image: exit 2, and the folder the run would have made is not there."""
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    out = tmp_path / "a" / "b"
    code, _o, err = run(["run", "--image", str(bad), "--out", str(out)], capsys)
    assert code == 2 and "Traceback" not in err
    assert not (tmp_path / "a").exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    code, _o, err = run(["run", "--image", str(bad), "--out", str(kept)], capsys)
    assert code == 2 and kept.is_dir()  # a folder that existed is never removed


def test_the_worker_says_why_it_cannot_start(tmp_path: Path) -> None:
    """After the preflight, the tap's worker opens the file itself and answers ready or the
    reason: a path under a file is refused at the tap's start, not discovered at the end."""
    (tmp_path / "file").write_text("x")
    with pytest.raises(TelemetryError, match="cannot be written"):
        TelemetryTap(tmp_path / "file" / "telemetry.rrd", period_s=0.1)
    with pytest.raises(TelemetryError, match="cannot be written"):
        TelemetryTap(tmp_path / "file" / "telemetry.rrd", period_s=0.1, process=False)
    with pytest.raises(TelemetryError, match="cannot write"):
        check_recording(tmp_path / "file" / "telemetry.rrd")
    check_recording(tmp_path / "telemetry.rrd")  # writable: passes and leaves nothing behind
    assert not (tmp_path / "telemetry.rrd").exists()


def test_a_folder_in_use_by_another_run_is_refused(image: Path, scenario: Path,
                                                   tmp_path: Path) -> None:
    """While one command holds an output folder, a second `finhil run` into it is refused in
    one line and writes nothing; once the first is done the folder can be used, and no lock
    file is left behind."""
    from finhil.tools.output import LOCK_NAME, staged_output

    out = tmp_path / "busy"
    out.mkdir()
    with staged_output(out, ()):
        code, _stdout, err = run_main(["run", "--image", str(image), "--scenario",
                                       str(scenario), "--out", str(out)])
        one_line_error(code, err, "is in use by another finhil command")
        assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]  # nothing written
    assert list(out.iterdir()) == []  # the lock went with its holder
    code, _o, err = run_main(["run", "--image", str(image), "--scenario", str(scenario),
                              "--out", str(out), "--rerun", "off"])
    assert code == 0, err
    assert not (out / LOCK_NAME).exists()


def test_files_are_written_whole_or_not_at_all(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """write_atomic: the new text replaces the old in one rename; a failure before the rename
    leaves the old file as it was and no temporary file."""
    import os

    from finhil.tools import output

    target = tmp_path / "summary.json"
    output.write_atomic(target, "old\n")
    output.write_atomic(target, "new\n")
    assert target.read_text() == "new\n"

    def broken(*_a):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError):
        output.write_atomic(target, "half")
    assert target.read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_a_folder_is_reused_from_scratch_not_half_appended(image: Path, tmp_path: Path) -> None:
    """Two sessions with an outside ground station's endpoint (as `finhil sim`) into one folder:
    the second's mavlink.tlog holds only its own run, as its can.log does."""
    from finhil.tools.session.config import load_config
    from finhil.tools.session.session import Options, Session, free_udp_port

    cfg = load_config(image)
    sizes = []
    for _ in range(2):
        opts = Options(link=f"udpout:127.0.0.1:{free_udp_port()}", record=False)
        Session(cfg, tmp_path, opts).run(30)
        sizes.append(((tmp_path / "mavlink.tlog").stat().st_size,
                      (tmp_path / "can.log").stat().st_size))
    assert sizes[0] == sizes[1]


@pytest.mark.parametrize(("value", "needle"), [("abc", "FINHIL_TAP_START_S='abc'"),
                                               ("-1", "FINHIL_TAP_START_S='-1'"),
                                               ("nan", "FINHIL_TAP_START_S='nan'"),
                                               ("1e-6", "did not start in 1e-06 s")])
def test_the_worker_start_wait(image: Path, scenario: Path, tmp_path: Path, capsys,
                               monkeypatch: pytest.MonkeyPatch, value: str, needle: str) -> None:
    """$FINHIL_TAP_START_S (the tests' slow VM waits longer for the worker): a bad value, or a
    wait no worker can meet (1 µs), is one line and exit 2, and the run leaves no folder."""
    monkeypatch.setenv("FINHIL_TAP_START_S", value)
    out = tmp_path / "wait"
    code, stdout, err = run(["run", "--image", str(image), "--scenario", str(scenario),
                             "--out", str(out)], capsys)
    one_line_error(code, err, needle)
    assert stdout == "" and not out.exists()
