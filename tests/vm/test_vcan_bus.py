"""Real SocketCAN (issue 6 §6): two OS processes exchange every frame type over vcan0 through
finhil's codecs with SYNC lockstep; candump captures the traffic; `cantools decode` with our DBC
reads the capture back."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from finhil.bus.codec import DBC_PATH, database

pytestmark = pytest.mark.vcan

HERE = Path(__file__).resolve().parent
PERIODS = 20


def test_every_frame_type_in_lockstep_over_vcan0(vcan_runner, tmp_path):
    res = vcan_runner([sys.executable, str(HERE / "exchange_driver.py"), str(tmp_path),
                       str(PERIODS)], 600.0, tmp_path)
    assert res.ok, res.describe()
    master = json.loads((tmp_path / "master.json").read_text())
    node = json.loads((tmp_path / "node.json").read_text())
    # lockstep: every SYNC answered, nothing missing or late, nothing rejected
    assert master["answered"] == PERIODS and master["missing"] == 0 and master["late"] == 0
    assert master["received"] == {"FIN_CMD": PERIODS, "FW_STATUS": PERIODS,
                                  "HB_FIRMWARE": PERIODS}
    assert not master["mismatches"] and sum(master["rejected"].values()) == 0
    # the node got every frame type of the plant's role, every period, with the right values
    from tests.vm.exchange import MASTER_SENDS

    assert node["received"] == {**{n: PERIODS for n in MASTER_SENDS}, "SYNC": PERIODS}
    assert not node["mismatches"] and sum(node["rejected"].values()) == 0
    # candump saw all of it, and cantools decodes the capture with our DBC
    lines = (tmp_path / "candump.log").read_text().strip().splitlines()
    per_period = len(MASTER_SENDS) + 1 + 3
    assert len(lines) == PERIODS * per_period, f"{len(lines)} frames captured"
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", str(DBC_PATH)],
                         input="\n".join(lines) + "\n", capture_output=True, text=True,
                         check=True)
    from tests.vm.exchange import NODE_SENDS

    exchanged = {*MASTER_SENDS, "SYNC", *NODE_SENDS}  # NMT goes only with a firmware reset
    assert exchanged <= {m.name for m in database().messages}
    for name in sorted(exchanged):
        assert f"{name}(" in out.stdout, f"{name} not decoded from the candump capture"
