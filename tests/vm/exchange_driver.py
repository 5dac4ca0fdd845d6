"""Inside the VM: candump captures vcan0 while two processes run tests/vm/exchange.py; then
writes driver.json. Usage: python tests/vm/exchange_driver.py OUT_DIR PERIODS"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

here = Path(__file__).resolve().parent
out, periods = Path(sys.argv[1]), sys.argv[2]
cap = open(out / "candump.log", "w")  # noqa: SIM115
dump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=cap)
time.sleep(0.5)
node = subprocess.Popen([sys.executable, str(here / "exchange.py"), "node", str(out), periods])
master = subprocess.Popen([sys.executable, str(here / "exchange.py"), "master", str(out),
                           periods])
codes = {"master": master.wait(timeout=600), "node": node.wait(timeout=60)}
time.sleep(0.3)
dump.send_signal(signal.SIGINT)
dump.wait(timeout=10)
cap.close()
(out / "driver.json").write_text(json.dumps(codes))
sys.exit(max(codes.values()))
