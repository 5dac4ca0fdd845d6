"""`finhil run` end to end (issue 7 §3, §5, §7): a short scenario through `tools.cli.main`, the
summary.json contract, an independent eq. 5-1 from the run's CAN log, determinism of two lockstep
runs, the float reference, real-time pacing, and the one-line errors for bad requests.

The independent checks read the run's `can.log` with python-can's candump reader and decode it
with cantools (not `bus.codec`): the plant's diagnostic truth frames give the state at each tick,
from which eqs. 2-13/2-14 and the command schedule (interpolated here from the scenario file's
points) give the error e = command − output of eq. 5-1.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace

import can
import cantools
import numpy as np
import pytest
from cli_support import run_main
from hil_fixtures import FIN_CMD_LSB, forged_controller_image, shared_image

from finhil.bus.codec import DBC_PATH, e2e_crc
from finhil.firmware_sim.app import FirmwareApp
from finhil.firmware_sim.image import load as load_image
from finhil.plant.node import Record
from finhil.tools.session.scenario import load as load_scenario
from finhil.tools.session.summary import summarize

# the short scenario: a bearing-rate step at 5-7 s, a depth-rate step at 150-152 s, then 78 s to
# settle (the summary's "after settling" starts 60 s after the last change). Issue 17: the
# depth-rate step was at 10-12 s, inside the ż disturbance the turn-rate change causes; with the
# Table 4-1 zeros that disturbance (~0.02 m/s, twice the ż band, for −0.3 °/s) decays at
# ~0.02 1/s in the nonlinear plant (measured on this fit and on the first zero fit alike; the
# thesis's own ż takes > 400 s after a 2 °/s turn, Fig 5-4), so ż could not settle within
# 50-60 s of its own step there. Apart, each step is held to the thesis's 50-60 s (2.5).
POINTS = [[0.0, -1.0, 0.0], [5.0, -1.0, 0.0], [7.0, -1.3, 0.0], [150.0, -1.3, 0.0],
          [152.0, -1.3, 0.1], [230.0, -1.3, 0.1]]
DURATION_S = POINTS[-1][0]
PERIOD_S = 0.1
SHORT = f'''# a short test schedule: psidot in deg/s, zdot in m/s
name = "short"
controller = "psi-zdot"
columns = ["t_s", "psidot_deg_s", "zdot_m_s"]
points = {json.dumps(POINTS)}
'''
WALL_CLOCK_KEYS = ("wall_s", "realtime_factor")


cli = run_main  # `finhil ...` in-process: (exit code, stdout, stderr)


@pytest.fixture(scope="module")
def image(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session's psi-zdot image."""
    return shared_image(tmp_path_factory)


@pytest.fixture(scope="module")
def short(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The short scenario file."""
    p = tmp_path_factory.mktemp("scen") / "short.toml"
    p.write_text(SHORT)
    return p


def run(image: Path, scenario: Path, out: Path, *extra: str) -> dict:
    """One `finhil run --json`; returns the summary (checking stdout against summary.json)."""
    code, stdout, stderr = cli(["run", "--image", str(image), "--scenario", str(scenario),
                                "--out", str(out), "--json", *extra])
    assert code == 0, stderr
    summary = json.loads(stdout)
    assert json.loads((out / "summary.json").read_text()) == summary
    return summary


@pytest.fixture(scope="module")
def runs(image: Path, short: Path, tmp_path_factory: pytest.TempPathFactory) -> list:
    """Two lockstep runs of the short scenario: [(summary, folder), (summary, folder)]."""
    out = []
    for k in range(2):
        d = tmp_path_factory.mktemp(f"run{k}")
        out.append((run(image, short, d), d))
    return out


def read_log(path: Path) -> list[can.Message]:
    """A candump log through python-can's reader."""
    return list(can.LogReader(str(path)))


def diag_by_tick(msgs: list[can.Message]) -> dict[int, dict[str, float]]:
    """The plant's diagnostic truth frames, decoded by cantools, grouped by SimTimeMs tick."""
    db = cantools.database.load_file(str(DBC_PATH))
    names = {"DIAG_POS_Z", "DIAG_VEL", "DIAG_RATES", "DIAG_ATT"}
    ticks: dict[int, dict[str, float]] = defaultdict(dict)
    pending: dict[str, float] = {}
    for m in msgs:
        try:
            msg = db.get_message_by_frame_id(m.arbitration_id)
        except KeyError:
            continue
        if msg.name not in names:
            continue
        vals = msg.decode(m.data)
        pending.update({f"{msg.name}.{k}": float(v) for k, v in vals.items()})
        if msg.name == "DIAG_ATT":  # the last of a period's diagnostic frames
            k = round(pending["DIAG_POS_Z.SimTimeMs"] / (PERIOD_S * 1000))
            ticks[k] = dict(pending)
            pending = {}
    return dict(ticks)


def outputs_from_diag(d: dict[str, float]) -> tuple[float, float]:
    """ψ̇ (eq. 2-13) and ż (eq. 2-14) from one tick's diagnostic truth."""
    u, v, w = d["DIAG_VEL.U"], d["DIAG_VEL.V"], d["DIAG_VEL.W"]
    q, r = d["DIAG_RATES.Q"], d["DIAG_RATES.R"]
    phi, th = d["DIAG_ATT.Phi"], d["DIAG_ATT.Theta"]
    psidot = (q * math.sin(phi) + r * math.cos(phi)) / math.cos(th)
    zdot = (-u * math.sin(th) + v * math.cos(th) * math.sin(phi)
            + w * math.cos(th) * math.cos(phi))
    return psidot, zdot


# ------------------------------------------------------------------------------ contract


def test_summary_contract_keys(runs: list) -> None:
    """The keys issue 7 §5 makes a contract, with the types a reader relies on."""
    s, _ = runs[0]
    assert set(s["outputs"]) == {"psidot", "zdot"}
    for name, o in s["outputs"].items():
        for k in ("integral_error", "integral_error_0_100s", "max_abs_error_after_settling"):
            assert isinstance(o[k], float), (name, k)
    assert isinstance(s["settling"], list) and s["settling"]
    for st in s["settling"]:  # per commanded step, per output
        assert set(st["outputs"]) == {"psidot", "zdot"} and len(st["step"]) == 1
        for per in st["outputs"].values():
            assert isinstance(per["band"], float) and "settling_time_s" in per
    assert isinstance(s["depth_excursion_m"]["peak_abs"], float)
    assert isinstance(s["depth_excursion_m"]["end"], float)
    for r in s["requirements"]:  # the verdict, by requirement id
        assert {"id", "value", "limit", "unit", "passed", "detail"} <= set(r)
    assert set(s["fins"]) == {"stern", "sail", "rudder"}
    for f in s["fins"].values():
        for k in ("max_angle_deg", "max_rate_deg_s", "time_rate_limited_s",
                  "time_position_limited_s"):
            assert isinstance(f[k], float)
    fw = s["firmware"]
    for k in ("steps", "deadline_misses"):
        assert isinstance(fw[k], int)
    assert isinstance(fw["saturation"], dict) and isinstance(fw["failsafe_events"], list)
    assert isinstance(s["bus"]["load_percent"], float)
    assert set(s["bus"]["rejected"]) >= {"unknown_id", "wrong_dlc", "crc_mismatch",
                                         "counter_repeated", "counter_skipped", "malformed"}
    for k in ("wall_s", "sim_s", "realtime_factor"):
        assert isinstance(s[k], float)


def test_summary_values_are_sane(runs: list) -> None:
    """One step per period, nothing missing or rejected, no failsafe, the bus below 30 %, the
    fins inside their limits, and the loop tracking: each command step settles, and after
    settling the error stays inside the settling band (5 % of the last step, with the floors of
    tools.run_summary: 0.01°/s for ψ̇, 0.01 m/s for ż)."""
    s, _ = runs[0]
    assert s["sim_s"] == pytest.approx(DURATION_S)
    assert s["firmware"]["steps"] == round(DURATION_S / PERIOD_S)
    assert s["firmware"]["deadline_misses"] == 0
    assert s["firmware"]["failsafe_events"] == []
    assert s["firmware"]["final_state"] == "ACTIVE"
    assert 0.0 < s["bus"]["load_percent"] <= 30.0
    assert sum(s["bus"]["rejected"].values()) == 0
    assert s["realtime_factor"] == pytest.approx(s["sim_s"] / s["wall_s"])
    for f, lim in (("stern", 25.0), ("rudder", 30.0)):
        assert 0.0 < s["fins"][f]["max_angle_deg"] < lim
    assert s["fins"]["sail"]["max_angle_deg"] == 0.0
    bands = {"psidot": max(0.05 * math.radians(0.3), math.radians(0.01)), "zdot": 0.01}
    assert [(st["t_s"], list(st["step"])) for st in s["settling"]] == [
        (5.0, ["psidot"]), (150.0, ["zdot"])]
    for st in s["settling"]:  # the stepped output: within 60 s (thesis 2.5)
        (name,) = st["step"]
        assert st["outputs"][name]["settling_time_s"] is not None
        assert st["outputs"][name]["settling_time_s"] <= 60.0, name
    for name, o in s["outputs"].items():
        assert o["max_abs_error_after_settling"] < bands[name], name


def test_integral_error_is_eq_5_1(runs: list, short: Path) -> None:
    """P.I. = ∫ e dt with e = command − output (eq. 5-1) as a sum over the periods, recomputed
    from the CAN log's truth frames (cantools) and the scenario's points (np.interp) — over the
    run and over 0-100 s. Tolerance: the diagnostic frames'
    quantization, bounded per sample (the DBC's LSBs of DIAG_RATES, DIAG_ATT and DIAG_VEL) and
    summed over the samples; the depth excursion from DIAG_POS_Z within 1 mm."""
    s, d = runs[0]
    diag = diag_by_tick(read_log(d / "can.log"))
    n = round(DURATION_S / PERIOD_S)
    assert sorted(diag) == list(range(n))
    pts = np.array(POINTS)
    t = np.arange(n) * PERIOD_S
    y = np.array([outputs_from_diag(diag[k]) for k in range(n)])
    cmd = np.column_stack([np.radians(np.interp(t, pts[:, 0], pts[:, 1])),
                           np.interp(t, pts[:, 0], pts[:, 2])])
    e = cmd - y
    db = cantools.database.load_file(str(DBC_PATH))

    def lsb(message: str, *signals: str) -> float:
        return max(db.get_message_by_name(message).get_signal_by_name(s).scale for s in signals)

    rate_lsb, ang_lsb = lsb("DIAG_RATES", "Q", "R"), lsb("DIAG_ATT", "Phi", "Theta")
    vel_lsb = lsb("DIAG_VEL", "U", "V", "W")
    u = max(diag[k]["DIAG_VEL.U"] for k in range(n))
    per_sample = {"psidot": 1.1 * (rate_lsb + 0.05 * ang_lsb),
                  "zdot": 1.1 * (1.5 * vel_lsb + u * ang_lsb)}
    for ch, name in enumerate(("psidot", "zdot")):
        pi = float(np.sum(e[:, ch]) * PERIOD_S)
        first = t <= 100.0
        pi100 = float(np.sum(e[first, ch]) * PERIOD_S)
        tol = n * PERIOD_S * per_sample[name]
        assert s["outputs"][name]["integral_error"] == pytest.approx(pi, abs=tol), name
        tol100 = np.sum(first) * PERIOD_S * per_sample[name]
        assert s["outputs"][name]["integral_error_0_100s"] == pytest.approx(pi100, abs=tol100)
        # the check has teeth: in 0-100 s the ψ̇ step and its ż disturbance leave errors far
        # above the tolerance (measured 400× and 100×; over the whole run ż's cancel to 10×)
        assert abs(pi100) > 20 * tol100, name
    z = np.array([diag[k]["DIAG_POS_Z.Z"] for k in range(n)])
    assert s["depth_excursion_m"]["peak_abs"] == pytest.approx(np.abs(z - z[0]).max(), abs=1e-3)
    # ż = 0.1 m/s for 78 s: about 7.8 m deeper, less the rise, plus the turn-rate change's ż
    # disturbance before the step (~0.01-0.02 m/s for ~100 s): measured 8.3 m
    assert 6.5 < s["depth_excursion_m"]["peak_abs"] < 10.0


def test_fin_metrics_match_fin_status(runs: list) -> None:
    """max |angle| of each fin against the FIN_STATUS angles in the log (cantools decode):
    within one FIN_STATUS LSB plus one period of motion at the recorded max rate (the summary
    samples the angle after each period, FIN_STATUS before it)."""
    s, d = runs[0]
    db = cantools.database.load_file(str(DBC_PATH))
    fs = db.get_message_by_name("FIN_STATUS")
    angles = defaultdict(list)
    for m in read_log(d / "can.log"):
        if m.arbitration_id == fs.frame_id:
            v = fs.decode(m.data)
            for f in ("Stern", "Rudder", "Sail"):
                angles[f.lower()].append(abs(float(v[f"{f}Angle"])))
    for f in ("stern", "rudder"):
        slack = 2.0**-13 + math.radians(s["fins"][f]["max_rate_deg_s"]) * PERIOD_S
        assert math.radians(s["fins"][f]["max_angle_deg"]) == pytest.approx(max(angles[f]),
                                                                            abs=slack)


def test_can_log_is_candump_that_cantools_decodes(runs: list) -> None:
    """`python -m cantools decode bus/finhil.dbc` reads the log: every line decodes to a
    message of the database (no unknown IDs), and the frame counts per period are the design's:
    11 plant frames and SYNC (+2 heartbeats once a second), the command computer's OP_CMD,
    FW_STATUS, HB_FIRMWARE once a second, and FIN_CMD."""
    s, d = runs[0]
    text = (d / "can.log").read_text()
    proc = subprocess.run([sys.executable, "-m", "cantools", "decode", "-s", str(DBC_PATH)],
                          input=text, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    lines = text.splitlines()
    decoded = proc.stdout.splitlines()
    assert len(decoded) == len(lines)
    assert all(" :: " in ln and "Unknown" not in ln for ln in decoded)
    n = round(DURATION_S / PERIOD_S)
    seconds = round(DURATION_S)
    assert len(lines) == n * (11 + 1 + 1 + 1) + seconds * (2 + 1)
    assert sum(" 202#" in ln for ln in lines) == n  # OP_CMD: one per period
    assert s["bus"]["frames"] == len(lines)


def test_two_lockstep_runs_are_identical(runs: list) -> None:
    """Issue 7 §7: same summary (wall-clock fields aside) and same CAN log (timestamps aside),
    frame by frame, except FW_STATUS.StepTimeUs (measured wall-clock step time) and the CRC
    that covers it — every other FW_STATUS signal equal, and each CRC valid for its frame.

    Also set aside, being wall-clock too: firmware.step_overruns and FW_STATUS's DEADLINE_MISS
    fault bit (a step longer than 5 ms of wall time, which a descheduled process can produce
    on a loaded machine; see the report)."""
    (a, da), (b, db_) = runs

    def strip(s: dict) -> dict:
        s = {k: v for k, v in s.items() if k not in WALL_CLOCK_KEYS}
        s["firmware"] = {k: v for k, v in s["firmware"].items() if k != "step_overruns"}
        return s

    assert strip(a) == strip(b)
    la, lb = read_log(da / "can.log"), read_log(db_ / "can.log")
    assert len(la) == len(lb) > 0
    db = cantools.database.load_file(str(DBC_PATH))
    fw_status = db.get_message_by_name("FW_STATUS")
    step_times = []
    for ma, mb in zip(la, lb, strict=True):
        assert (ma.arbitration_id, ma.is_extended_id, ma.is_rx, ma.channel) == (
            mb.arbitration_id, mb.is_extended_id, mb.is_rx, mb.channel)
        if ma.arbitration_id != fw_status.frame_id:
            assert ma.data == mb.data
            continue
        va, vb = fw_status.decode(ma.data), fw_status.decode(mb.data)
        for m, v in ((ma, va), (mb, vb)):
            assert m.data[0] == e2e_crc(fw_status.frame_id, m.data)
            v["Faults"] = int(v["Faults"]) & ~(1 << 3)
        step_times.append(va["StepTimeUs"])
        for v in (va, vb):
            v.pop("StepTimeUs")
            v.pop("CRC")
        assert va == vb
    assert len(step_times) == round(DURATION_S / PERIOD_S)


def test_float_reference(image: Path, short: Path, tmp_path: Path) -> None:
    """--float-reference: the float64 compensator's run differs from the fixed-point one by at
    most 0.5 % of the command (max and RMS) in each output and each fin command (against the
    fin's largest angle), and the reported percentages are max_diff / max |command|."""
    s = run(image, short, tmp_path, "--float-reference")
    fr = s["float_reference"]
    pts = np.array(POINTS)
    size = {"psidot": math.radians(np.abs(pts[:, 1]).max()), "zdot": np.abs(pts[:, 2]).max()}
    for name in ("psidot", "zdot"):
        o = fr[name]
        assert o["max_diff"] <= 0.005 * size[name], name
        assert o["rms_diff"] <= o["max_diff"]
        assert o["max_diff_percent_of_command"] == pytest.approx(
            100 * o["max_diff"] / size[name], rel=1e-9)
    for f in ("stern", "rudder"):
        c = fr[f"{f}_command"]
        big = s["fins"][f]["max_angle_deg"]
        assert c["max_diff_deg"] <= 0.005 * big, f
        assert c["rms_diff_deg"] <= c["max_diff_deg"]
        # the integer firmware is not bit-identical to float: a few LSB at most
        assert c["max_diff_deg"] <= 4 * math.degrees(FIN_CMD_LSB)
    assert (tmp_path / "can-float.log").is_file()


def test_realtime_short_run(image: Path, tmp_path: Path) -> None:
    """--realtime for 5 s: it completes, and the wall time is at least the simulated time less
    one period (SYNC k is not sent before k periods of wall time, the last one at 4.9 s) — a
    lower bound that follows from the pacing sleep; no upper bound on a shared machine."""
    scen = tmp_path / "five.toml"
    scen.write_text(SHORT.replace(json.dumps(POINTS), "[[0.0, -1.0, 0.0], [5.0, -1.0, 0.0]]"))
    switch = sys.getswitchinterval()
    try:
        s = run(image, scen, tmp_path / "out", "--realtime")
    finally:
        sys.setswitchinterval(switch)  # --realtime lowers it process-wide and leaves it so
    assert s["sim_s"] == pytest.approx(5.0)
    assert s["wall_s"] >= s["sim_s"] - PERIOD_S - 1e-3
    assert s["realtime_factor"] <= s["sim_s"] / (s["sim_s"] - PERIOD_S - 1e-3)
    assert 0 < s["firmware"]["steps"] <= 50


# -------------------------------------------------------------------------- bad requests


def _one_line_error(code: int, out: str, err: str) -> str:
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("finhil run: error:") or lines[0].startswith("finhil run:")
    assert "Traceback" not in err
    return lines[0]


def test_unknown_scenario(tmp_path: Path) -> None:
    """An unknown scenario name: exit 2, one line naming it and the shipped ones."""
    line = _one_line_error(*cli(["run", "--scenario", "no-such-thing", "--out",
                                 str(tmp_path)]))
    assert "no-such-thing" in line and "appendix-c" in line


def test_processes_need_a_bus_between_processes(tmp_path: Path) -> None:
    """--processes on the in-process virtual bus cannot work: exit 2, one line, before any
    build."""
    line = _one_line_error(*cli(["run", "--processes", "--out", str(tmp_path)]))
    assert "socketcan" in line
    assert not (tmp_path / "fw-image.json").exists()


def test_scenario_for_the_wrong_controller(tmp_path: Path) -> None:
    """appendix-c commands depth rates, which the r-theta controller cannot follow."""
    line = _one_line_error(*cli(["run", "--controller", "r-theta", "--scenario", "appendix-c",
                                 "--out", str(tmp_path)]))
    assert "appendix-c" in line and "depth rate" in line
    assert not (tmp_path / "fw-image.json").exists()


def test_image_of_the_other_controller(image: Path, tmp_path: Path) -> None:
    """An image built for psi-zdot given to an r-theta run (and a resealed one claiming r-theta
    given to a psi-zdot run): exit 2, one line naming the image's controller."""
    line = _one_line_error(*cli(["run", "--controller", "r-theta", "--scenario",
                                 "nominal-small", "--image", str(image), "--out",
                                 str(tmp_path / "a")]))
    assert "psi-zdot" in line and str(image) in line
    other = forged_controller_image(image, tmp_path / "rtheta.json", "r-theta")
    line = _one_line_error(*cli(["run", "--image", str(other), "--scenario", "nominal-small",
                                 "--out", str(tmp_path / "b")]))
    assert "r-theta image" in line


def test_the_controller_defaults_to_the_scenarios(image: Path, tmp_path: Path) -> None:
    """Without --controller a scenario written for r-theta asks for the r-theta controller
    (here refused: the image given is psi-zdot's, and the message says which was wanted)."""
    scen = tmp_path / "rt.toml"
    scen.write_text('name = "rt"\ncontroller = "r-theta"\ncolumns = ["t_s", "r_deg_s", '
                    '"theta_deg"]\npoints = [[0.0, -1.0, 0.0], [5.0, -1.0, 1.0]]\n')
    line = _one_line_error(*cli(["run", "--scenario", str(scen), "--image", str(image),
                                 "--out", str(tmp_path / "a")]))
    assert "psi-zdot image, not r-theta" in line


# --------------------------------------------------------------------- summary internals


def test_failsafe_events_include_the_rearm(image: Path, tmp_path: Path) -> None:
    """A firmware that went ACTIVE → FAILSAFE → re-armed: failsafe_events lists the failsafe
    and the re-arm (the summary's own filter names 're-armed')."""
    app = FirmwareApp(load_image(image))
    app.arm(1)
    app.sync_lost()
    app.arm(5)
    rec = Record(t=[0.0, 0.1, 0.2], fins=[[0.0] * 3] * 3, fin_rate=[[0.0] * 3] * 3,
                 rate_limited=[[False] * 3] * 3, pos_limited=[[False] * 3] * 3)
    node = SimpleNamespace(rec=rec, period_s=PERIOD_S,
                           master=SimpleNamespace(stats=SimpleNamespace(missing=0, late=0)))
    log = tmp_path / "empty.log"
    log.write_text("")
    z = np.zeros(3)
    s = summarize(scen=load_scenario("nominal-small"), plant_node=node, app=app,
                  outputs={"psidot": z, "zdot": z, "depth": z}, log=log, wall_s=1.0,
                  rejected={})
    kinds = [e["detail"] for e in s["firmware"]["failsafe_events"]]
    assert any("FAILSAFE" in k and "re-armed" not in k for k in kinds)
    assert any("re-armed" in k for k in kinds), kinds


def test_the_session_assembles_the_summary(runs: list, image: Path, short: Path,
                                           tmp_path: Path) -> None:
    """The summary is the session's: a library run (no command around it) has every key
    `finhil run` writes, the same values, and no verdicts unless the session is given a
    requirement set; `finhil run` adds nothing of its own."""
    from finhil.plant.vehicle import KNOT
    from finhil.tools.session.config import load_config
    from finhil.tools.session.run import run_scenario

    cfg = load_config(image, controller="psi-zdot")
    scen = load_scenario(str(short))
    lib = run_scenario(cfg, scen, tmp_path).summary
    cli_summary = runs[0][0]
    verdicts = {"requirements", "requirements_skipped", "requirements_spec"}
    assert verdicts <= set(cli_summary) and not verdicts & set(lib)
    assert lib["vehicle"] == cfg.vehicle.name and "vehicle_mismatch" not in lib
    assert lib["start_depth_m"] == scen.run_config(cfg).start_depth_m
    assert lib["design_point"]["speed_kn"] == cfg.image.design_point.speed_mps / KNOT
    strip = lambda s: {k: v for k, v in s.items()  # noqa: E731
                       if k not in verdicts and k not in WALL_CLOCK_KEYS}
    assert strip(lib) == strip(cli_summary)
