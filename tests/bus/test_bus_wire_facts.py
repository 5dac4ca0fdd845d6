"""The wire facts the nodes act on (bus.wire, issue 29 §1) are the DBC's: its value tables read
independently from the file's text, its ParamRanges as the firmware's accept/refuse boundary,
the MAVLink parameters' ranges as the wire's; a DBC stating a fact malformed or leaving one out
is refused with a message naming what is wrong."""

from __future__ import annotations

import re

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from finhil.bus.codec import DBC_PATH
from finhil.bus.wire import WIRE, WireError, WireFacts
from finhil.firmware_sim.app import OP_PARAMS, PARAM_FIELDS, AppWire, FirmwareApp, Params

TEXT = DBC_PATH.read_text()


def _val_tables() -> dict[tuple[str, str], dict[str, int]]:
    """Every VAL_ line of the DBC's text, read by a regular expression (not cantools)."""
    ids = {int(i): name for i, name in re.findall(r"^BO_ (\d+) (\w+):", TEXT, re.M)}
    out = {}
    for fid, sig, body in re.findall(r"^VAL_ (\d+) (\w+) (.*?) ;$", TEXT, re.M):
        pairs = re.findall(r'(-?\d+) "([^"]+)"', body)
        out[(ids[int(fid)], sig)] = {name: int(v) for v, name in pairs}
    return out


def test_every_value_table_is_the_files():
    tables = _val_tables()
    assert len(tables) >= 8  # State, Arm, Mode, Index, Command, three NmtState
    for (msg, sig), table in tables.items():
        assert WIRE.choices(msg, sig) == table, (msg, sig)


def test_the_param_ranges_are_the_attributes_text_and_bound_to_parameters():
    text = re.search(r'BA_ "ParamRanges" SG_ 770 Value "([^"]+)";', TEXT).group(1)
    want = {name: (int(lo), int(hi)) for name, lo, hi in re.findall(r"(\w+) (-?\d+)\.\.(-?\d+)",
                                                                    text)}
    index = _val_tables()[("OP_PARAM", "Index")]
    assert {index[n]: (PARAM_FIELDS[n], lo, hi) for n, (lo, hi) in want.items()} == OP_PARAMS


def test_the_links_firmware_parameters_have_the_wires_ranges():
    from finhil.firmware_sim.mavlink_params import FW_RANGE

    assert {name: (lo, hi) for name, lo, hi in OP_PARAMS.values()} == FW_RANGE


@settings(max_examples=200, deadline=None)
@given(index=st.integers(0, 15), value=st.integers(-(2**31), 2**31 - 1),
       near=st.sampled_from(["lo-1", "lo", "hi", "hi+1", "any"]))
def test_the_firmware_takes_a_parameter_exactly_within_its_range(index, value, near):
    """OP_PARAM as the decoder hands it (any 4-bit Index, any int32 Value, the edges often):
    taken iff the Index names a parameter and lo <= Value <= hi."""
    spec = OP_PARAMS.get(index)
    if spec is not None and near != "any":
        lo, hi = spec[1], spec[2]
        value = {"lo-1": lo - 1, "lo": lo, "hi": hi, "hi+1": hi + 1}[near]
    app = FirmwareApp(None, Params())
    app._on_param({"Index": index, "Value": value})
    taken = spec is not None and spec[1] <= value <= spec[2]
    assert app.refused["param_out_of_range"] == (0 if taken else 1)
    if taken:
        assert getattr(app.params, spec[0]) == value


def test_counter_moduli_are_the_signals_widths():
    db = cantools.database.load_file(str(DBC_PATH))
    for m in db.messages:
        for s in m.signals:
            assert WIRE.modulus(m.name, s.name) == 2 ** s.length
    assert AppWire.of(WIRE).tick_modulus == 2 ** db.get_message_by_name(
        "FIN_CMD").get_signal_by_name("Tick").length


def test_the_plants_reset_is_the_dbcs_reset_node_to_the_firmware():
    from finhil.plant.node import _RESET_FIRMWARE

    db = cantools.database.load_file(str(DBC_PATH))
    data = db.encode_message("NMT", _RESET_FIRMWARE)
    got = db.decode_message("NMT", data)
    assert str(got["Command"]) == "RESET_NODE"
    assert got["NodeId"] == db.get_message_by_name("HB_FIRMWARE").frame_id - 0x700


def _facts(text: str, tmp_path) -> WireFacts:
    p = tmp_path / "copy.dbc"
    p.write_text(text)
    return WireFacts(cantools.database.load_file(str(p), strict=True))


RANGES = ("SENSOR_TIMEOUT 1..50, FAILSAFE_HOLD 0..100, FOLLOW_PERIODS 1..1000, "
          "FOLLOW_TOLERANCE 1..32767, COMMAND_TIMEOUT 1..65535")


@pytest.mark.parametrize("ranges, why", [
    (RANGES.replace(", COMMAND_TIMEOUT 1..65535", ""), "no range for COMMAND_TIMEOUT"),
    (RANGES.replace("SENSOR_TIMEOUT", "SENSOR_TMO"), "SENSOR_TMO is no OP_PARAM.Index value"),
    (RANGES.replace("1..50", "50..1"), "SENSOR_TIMEOUT 50..1 is empty"),
    (RANGES.replace("1..50", "1-50"), "'SENSOR_TIMEOUT 1-50' is not NAME lo..hi"),
    (RANGES.replace("1..65535", "1..4294967295"), "beyond the signal's range"),
])
def test_a_malformed_range_is_refused_by_name(ranges, why, tmp_path):
    facts = _facts(TEXT.replace(RANGES, ranges), tmp_path)
    with pytest.raises(WireError, match=re.escape(why)) as err:
        facts.param_ranges()
    assert "\n" not in str(err.value)


def test_missing_facts_are_refused_by_name(tmp_path):
    text = re.sub(r'^BA_ "ParamRanges" .*\n', "", TEXT, flags=re.M)
    text = re.sub(r'(BA_ "FlagBits" SG_ 642 Faults )"[^"]*"', r'\1"A B C D E F G H I J"', text)
    facts = _facts(text, tmp_path)
    with pytest.raises(WireError, match=r"OP_PARAM\.Value: no ParamRanges attribute"):
        facts.param_ranges()
    with pytest.raises(WireError, match=r"FlagBits names 10 bits, the signal has 8 \("):
        facts.flag_bits("FW_STATUS", "Faults")
    with pytest.raises(WireError, match=r"no signal OP_CMD\.Nothing"):
        facts.choices("OP_CMD", "Nothing")
    with pytest.raises(WireError, match=r"OP_CMD\.Cmd0: no value table"):
        facts.choices("OP_CMD", "Cmd0")
