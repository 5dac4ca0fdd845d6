"""The DBC as the one source of the wire facts the firmwares act on (issue 29 §1): a copy of
bus/finhil.dbc with one OP_PARAM range and one value table changed, and both the Python firmware
(`AppWire.of` that copy) and the native C firmware (built with `fw_dbc.h`/`fw_wire.h` generated
from it) take, refuse and arm by the copy — the same FW_STATUS and FIN_CMD answers — where the
shipped database's firmware does otherwise."""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest
from cfirmware_support import Script, op_cmd, play_native, play_python, sensor_frames
from provisioned import require_tool

from finhil.bus.codec import DBC_PATH
from finhil.bus.wire import WIRE, WireError, WireFacts
from finhil.firmware_sim.app import AppWire, FaultBit, FirmwareApp, Params, State
from finhil.firmware_sim.image import load

SHIPPED_RANGE = "SENSOR_TIMEOUT 1..50"
COPY_RANGE = "SENSOR_TIMEOUT 3..60"
SHIPPED_ARM = 'VAL_ 514 Arm 0 "KEEP" 1 "ARM" 2 "DISARM" ;'
COPY_ARM = 'VAL_ 514 Arm 0 "KEEP" 1 "DISARM" 2 "ARM" ;'  # the two commands swapped
QUIET = range(4, 16)  # periods without sensor frames: longer than the shipped default timeout


@pytest.fixture(scope="module")
def image(tmp_path_factory) -> Path:
    from builds import shared_image

    return shared_image(tmp_path_factory)


@pytest.fixture(scope="module")
def copy_db(tmp_path_factory) -> cantools.database.can.Database:
    text = DBC_PATH.read_text()
    assert SHIPPED_RANGE in text and SHIPPED_ARM in text
    path = tmp_path_factory.mktemp("dbc") / "copy.dbc"
    path.write_text(text.replace(SHIPPED_RANGE, COPY_RANGE).replace(SHIPPED_ARM, COPY_ARM))
    return cantools.database.load_file(str(path), strict=True)


def _script(img) -> Script:
    """Per period, the frames before SYNC: sensors and FIN_STATUS (none in QUIET), OP_CMD with
    Arm 2 first, then 0; OP_PARAM sensor timeout 2 (within the shipped range, not the copy's)
    and 55 (the reverse) in period 1."""
    sens = sensor_frames(img)
    script = []
    for k in range(18):
        frames = [] if k in QUIET else list(sens)
        if k == 1:
            frames += [("OP_PARAM", {"Index": 0, "Value": 2}),
                       ("OP_PARAM", {"Index": 0, "Value": 55})]
        frames.append(op_cmd(k, arm=2 if k == 0 else 0))
        script.append((frames, False))  # (the frames, no CRC corrupted)
    return script


def _python(img, wire: AppWire, script: Script) -> tuple[FirmwareApp, list]:
    app = FirmwareApp(img, Params(), wire=wire)
    return app, play_python(app, script, "dbc-copy")[1]


def _states(answers) -> list[int]:
    return [raw["State"] for _t, name, raw in answers if name == "FW_STATUS"]


def test_both_firmwares_follow_a_changed_range_and_value_table(image: Path, copy_db,
                                                                tmp_path: Path) -> None:
    require_tool("gcc")
    img = load(image)
    script = _script(img)
    shipped_app, shipped = _python(img, AppWire.of(WIRE), script)
    # the shipped database: Arm 2 disarms (nothing to do in STANDBY), 2 is a sensor timeout
    # and 55 is refused: no arming, no FAILSAFE
    assert set(_states(shipped)) == {State.STANDBY}
    assert shipped_app.params.sensor_timeout == 2
    assert shipped_app.refused["param_out_of_range"] == 1

    app, py = _python(img, AppWire.of(WireFacts(copy_db)), script)
    # the copy: Arm 2 arms, 2 is refused and 55 taken: ACTIVE through the quiet periods
    assert app.params.sensor_timeout == 55 and app.refused["param_out_of_range"] == 1
    assert _states(py) == [State.ACTIVE] * len(script)

    c = play_native(img, script, tmp_path, db=copy_db)
    assert c == py


SHIPPED_STATES = 'VAL_ 642 State 0 "BOOT" 1 "STANDBY" 2 "ACTIVE" 3 "FAILSAFE" ;'
COPY_STATES = 'VAL_ 642 State 0 "BOOT" 1 "STANDBY" 3 "ACTIVE" 2 "FAILSAFE" ;'
SHIPPED_FAULTS = ('"FlagBits" SG_ 642 Faults "SENSOR_STALE FIN_NOT_FOLLOWING OPERATOR_LOST '
                  'DEADLINE_MISS IMAGE_INVALID SENSOR_IMPLAUSIBLE"')
COPY_FAULTS = ('"FlagBits" SG_ 642 Faults "FIN_NOT_FOLLOWING OPERATOR_LOST SENSOR_STALE '
               'DEADLINE_MISS IMAGE_INVALID SENSOR_IMPLAUSIBLE"')


def _renumbered(tmp_path: Path, states: str = COPY_STATES) -> cantools.database.can.Database:
    text = DBC_PATH.read_text()
    assert SHIPPED_STATES in text and SHIPPED_FAULTS in text
    path = tmp_path / "renumbered.dbc"
    path.write_text(text.replace(SHIPPED_STATES, states).replace(SHIPPED_FAULTS, COPY_FAULTS))
    return cantools.database.load_file(str(path), strict=True)


def test_both_firmwares_report_states_and_faults_as_a_copy_numbers_them(
        image: Path, tmp_path: Path) -> None:
    """A copy that swaps ACTIVE's and FAILSAFE's values and moves SENSOR_STALE to bit 2: the
    Python firmware (`AppWire.of` the copy) and the C firmware built from it send the same
    FW_STATUS, which is the shipped firmware's with the states and fault bits renamed."""
    require_tool("gcc")
    img = load(image)
    sens = sensor_frames(img)
    # armed with sensors for 3 periods, then none: ACTIVE, then SENSOR_STALE and FAILSAFE
    script = [([*(sens if k < 3 else []), op_cmd(k, arm=1 if k == 0 else 0)], False)
              for k in range(12)]
    _, shipped = _python(img, AppWire.of(WIRE), script)
    copy = _renumbered(tmp_path)
    wire = AppWire.of(WireFacts(copy))
    _, py = _python(img, wire, script)
    status = [raw for _t, name, raw in shipped if name == "FW_STATUS"]
    assert {State.ACTIVE, State.FAILSAFE} <= {s["State"] for s in status}
    assert any(s["Faults"] >> FaultBit.SENSOR_STALE & 1 for s in status)
    renamed = {s.value: wire.states[s.name] for s in State}
    moved = {f.value: wire.fault_bits[f.name] for f in FaultBit}
    expect = [{**s, "State": renamed[s["State"]],
               "Faults": sum(1 << moved[b] for b in moved if s["Faults"] >> b & 1)}
              for s in status]
    assert [raw for _t, name, raw in py if name == "FW_STATUS"] == expect != status
    assert play_native(img, script, tmp_path, db=copy) == py


def test_a_copy_without_a_state_the_firmware_has_is_refused(tmp_path: Path) -> None:
    copy = _renumbered(tmp_path, 'VAL_ 642 State 0 "BOOT" 1 "STANDBY" 2 "ACTIVE" ;')
    with pytest.raises(WireError, match=r"FW_STATUS\.State has no value for FAILSAFE"):
        AppWire.of(WireFacts(copy))
