"""Helpers shared by the HIL loop tests (issue 7): one firmware image per session, frames from a
state, and the plant and firmware nodes wired on python-can virtual buses.

Not a conftest: each test module declares its own fixtures and calls these functions. The image
is the test run's one build (`tests/builds.py`).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import can
from builds import shared_image  # noqa: F401  (the run's one image, re-exported)
from cfirmware_support import FIN_CMD, frames

from finhil.bus.codec import Decoder, Encoder, Frame, signal_layout
from finhil.bus.transport import open_bus
from finhil.firmware_sim.app import FirmwareApp, Params
from finhil.firmware_sim.command_computer import CommandComputer
from finhil.firmware_sim.image import Image, seal
from finhil.firmware_sim.node import FirmwareNode
from finhil.plant import trim as trim_mod
from finhil.plant.dynamics import Plant
from finhil.plant.node import NodeConfig, PlantNode, ServoSettings
from finhil.plant.vehicle import Vehicle
from finhil.plant.vehicle import load as load_vehicle

# rad per count of a FIN_STATUS angle and of a FIN_CMD fin command (the DBC)
FIN_STATUS_LSB = signal_layout("FIN_STATUS", "SternAngle").scale
FIN_CMD_LSB = signal_layout("FIN_CMD", "Stern").scale
_CHANNELS = itertools.count()


def forged_controller_image(src: Path, dst: Path, controller: str) -> Path:
    """A copy of `src` that claims another controller, resealed so its CRC is valid: what an
    image of the other controller looks like to the run's controller check (cheaper than a
    second design and build)."""
    raw = json.loads(src.read_text())
    raw["controller"] = controller
    dst.write_text(json.dumps(seal({k: v for k, v in raw.items() if k != "crc32"})))
    return dst


def channel(prefix: str) -> str:
    """A fresh virtual-bus spec, private to one test (no crosstalk between tests)."""
    return f"virtual:{prefix}-{os.getpid()}-{next(_CHANNELS)}"


def design_trim(vehicle: Vehicle, img: Image) -> trim_mod.Trim:
    """The plant's trim at the image's design point (as
    `tools.session.run.simulate` computes it)."""
    dp = img.raw["design_point"]
    return trim_mod.at(Plant(vehicle), dp["speed_mps"], dp["trim_fins_rad"]["rudder_rad"])


def default_vehicle() -> Vehicle:
    """The project's default vehicle (the one the shared image was designed for)."""
    return load_vehicle(None)


def output_counts(img: Image, values: Sequence[float]) -> tuple[int, int]:
    """SI output values → raw counts of the image's output signals (the operator edge)."""
    lsb = [o["lsb"] for o in img.raw["io"]["outputs"]]
    return round(values[0] / lsb[0]), round(values[1] / lsb[1])


class Collector:
    """A python-can listener-like sink for PlantNode's `log`: keeps (message, sent) in order."""

    def __init__(self) -> None:
        self.messages: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.messages.append(msg)

    def decoded(self, name: str) -> list[Frame]:
        """Every logged frame called `name`, decoded by a fresh decoder (E2E counters checked
        only within this frame's own stream)."""
        dec = Decoder(accept={name})
        out = []
        for m in self.messages:
            fr = dec.decode(m)
            if fr is not None:
                out.append(fr)
        return out


def sensor_frames(enc: Encoder, psidot: float, zdot: float, theta: float = 0.0
                  ) -> list[can.Message]:
    """The SENS_DEPTH frame the firmware's outputs come from, and SENS_ATTITUDE with the pitch
    loop's θ (other channels at zero)."""
    return [enc.encode("SENS_DEPTH", {"Depth": 10.0, "DepthRate": zdot, "PsiDot": psidot}),
            enc.encode("SENS_ATTITUDE", {"Phi": 0.0, "Theta": theta, "Psi": 0.0})]


def trim_theta(img) -> float:
    """The θ (rad) at which an image's pitch loop adds nothing: its trim (0 without a loop)."""
    from finhil.bus.codec import signal_layout

    pl = img.pitch_loop
    return 0.0 if pl is None else pl.trim_counts * signal_layout(pl.message, pl.signal).scale


def fin_status_frame(enc: Encoder, stern: float, rudder: float, *, rate_limited: bool = False,
                     pos_limited: bool = False) -> can.Message:
    """A FIN_STATUS frame with the given actual angles (rad) and flags on both fins."""
    v: dict[str, float] = {}
    for fin, ang in (("Stern", stern), ("Rudder", rudder), ("Sail", 0.0)):
        v[f"{fin}Angle"] = ang
        v[f"{fin}RateLimited"] = int(rate_limited)
        v[f"{fin}PosLimited"] = int(pos_limited)
        v[f"{fin}Timeout"] = 0
    return enc.encode("FIN_STATUS", v)


def raw_decoder() -> Decoder:
    """What the firmware node uses: raw counts only."""
    return Decoder(physical=False)


class FirmwareThread:
    """A FirmwareNode running `run(stop, watchdog_s)` in its own thread on its own bus
    connection, and its command computer on `plant` (the time master's adapter: OP_CMD before
    each SYNC): armed at the plant's next period (or after `arm_after` more), then playing
    `command` (tick → counts or None: keep the last)."""

    def __init__(self, img: Image, spec: str, *, plant: PlantNode, watchdog_s: float = 1.0,
                 params: Params | None = None, arm_after: int = 0,
                 command: Callable[[int], tuple[int, int] | None] | None = None) -> None:
        self.bus = open_bus(spec)
        self.app = FirmwareApp(img, params or Params())
        self.first_tick: int | None = None  # the SYNC it was armed at
        self._skip = arm_after
        self._command = command
        self.node = FirmwareNode(self.app, self.bus, img.rate_hz)
        self.cc = CommandComputer(img, rate_hz=img.rate_hz, source=self._source)
        plant.commander = self.cc.period
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self.node.run, args=(self._stop.is_set,),
                                       kwargs={"watchdog_s": watchdog_s}, daemon=True)

    def _source(self, tick: int) -> tuple[bool, tuple[int, int] | None]:
        arm = False
        if self.first_tick is None:
            if self._skip > 0:
                self._skip -= 1
            else:
                self.first_tick = tick
                arm = True
        return arm, self._command(tick) if self._command is not None else None

    def start(self) -> FirmwareThread:
        self.thread.start()
        return self

    def kill(self, timeout_s: float = 10.0) -> None:
        """Stop the node's loop and close its bus connection (the firmware is gone)."""
        self._stop.set()
        self.thread.join(timeout_s)
        assert not self.thread.is_alive(), "the firmware thread did not stop"
        self.bus.shutdown()


@contextlib.contextmanager
def plant_on(spec: str, vehicle: Vehicle, img: Image, *, timeout_s: float,
             servos: ServoSettings | None = None, **others) -> Iterator[PlantNode]:
    """A PlantNode (lockstep time master, stepped by the caller, at the image's period) on its
    own bus connection; `others`: the node's others (`log`, ...)."""
    bus = open_bus(spec)
    config = NodeConfig(period_s=img.period_s, timeout_s=timeout_s,
                        servos=servos or ServoSettings())
    try:
        yield PlantNode(vehicle, bus, design_trim(vehicle, img), config, **others)
    finally:
        bus.shutdown()


def fin_cmd_stream(log: Path) -> list[str]:
    """Every FIN_CMD of a run's can.log as "(timestamp) id#data": the stream the invariance tests
    compare bit for bit between ways of running the same participants."""
    return frames(log, FIN_CMD)
