"""A HIL session: one run configuration, the participants, one simulated clock.

The participants are the plant (the time master: sensors out, SYNC, FIN_CMD in, one period of
physics), the fin controller (the firmware node, or the C firmware as the device under test),
the vehicle's command computer (`firmware_sim.command_computer`: the MAVLink endpoint, or a
command plan it plays, and the fin controller's commands as OP_CMD frames on the master's
CAN adapter before each SYNC), the ground station (the operator on MAVLink) and the telemetry tap
(a listener on every frame the master sees). How they run is a choice of the session, not a
different wiring:

- `firmware="inline"`: the firmware node runs inside the master's period, between SYNC and the
  answer (cooperative lockstep: deterministic, as fast as the machine allows);
- `firmware="thread"`: the firmware node in its own thread; in lockstep the master waits for its
  answer every period, in real time (`realtime=True`) it takes what arrived by the deadline;
- `firmware="process"`: the firmware node as its own OS process on a bus between processes
  (SocketCAN), lockstep or real time.

The command computer runs in the master's thread in every mode, once per period before SYNC; in
lockstep the ground station's player is pumped by it (deterministic in every firmware mode), in
real time the player runs in its own thread on the wall clock.

In lockstep every timeout and watchdog of the firmware reads the session's `SimClock` (which only
the time master advances): a step takes no simulated time, and a firmware never finds SYNC late.
In real time they read the wall clock. The lockstep master's wait for an answer is bounded in
wall time (`answer_timeout_s`) only to notice a participant that died.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import can

from finhil.bus.transport import BusError, CandumpLog, open_bus
from finhil.firmware_sim.app import Event, FirmwareApp, Params, State
from finhil.firmware_sim.command_computer import CommandComputer
from finhil.firmware_sim.command_plan import CommandPlan
from finhil.firmware_sim.compensator import Counters
from finhil.firmware_sim.node import BOOT_UP_ID, FirmwareNode
from finhil.plant import kernel
from finhil.plant.faults import Fault, FaultSet
from finhil.plant.node import LOG_EPOCH_S, NodeConfig, PlantNode
from finhil.tools.errors import UsageError
from finhil.tools.firmware import cfirmware
from finhil.tools.firmware.cfirmware import open_device_bus
from finhil.tools.firmware.float_reference import FloatEngine
from finhil.tools.processes import stop_process
from finhil.tools.session.config import RunConfig
from finhil.tools.session.fault_report import reactions
from finhil.tools.session.live_faults import LiveFaults
from finhil.tools.session.scenario import Scenario, command_plan, frame_names
from finhil.tools.session.summary import run_keys, summarize
from finhil.tools.spec.requirements import RequirementSet

if TYPE_CHECKING:
    from finhil.firmware_sim.mavlink_pipe import PipeEnd

FIRMWARE_MODES = ("inline", "thread", "process")
# which fin controller runs as the process: the Python firmware, or the C firmware
# (tools/firmware/cfirmware) as a Linux process or on an emulated Cortex-M4
DEVICES = ("python", "native", "m4")
# a firmware the bench does not start (`finhil plant`): a board, or a process started by someone
# else, on the bus `Options.bus` names; it must answer the first SYNC within answer_timeout_s
EXTERNAL = "external"
EXTERNAL_WAIT_S = 10.0
OPERATOR_MODES = ("mavlink", "direct")
# In lockstep nobody watches the operator link at 100× real time: its ATTITUDE/VFR_HUD/servo/
# named-value telemetry and SYSTEM_TIME go at 1 Hz of simulated time (the player, pumped once
# per period, counts the periods between; commanded values still at every change); in real
# time at the link's default 5 Hz, SYSTEM_TIME every period. Each packet costs the ground
# station ~50 µs to parse.
LOCKSTEP_TELEMETRY_EVERY_S = 1.0
# the command computer's failsafe events, in the run's summary with the fin controller's
OPERATOR_EVENTS = ("operator_lost", "operator_regained", "gcs_lost", "gcs_regained")
BOOT_UP_TIMEOUT_S = 180.0  # a firmware process may import for a while before its boot-up frame
# lockstep: this many SYNCs in a row without an answer (each waited out, no fault on purpose
# taking it) and the run is stalled: it stops with an error rather than wait out every period
STALL_PERIODS = 3
_CHANNELS = itertools.count()


class RunStalledError(UsageError):
    """A lockstep run whose firmware stopped answering: the one-line reason."""


class StallWatch:
    """Lockstep: counts the periods in a row whose answer the master waited out (missing, and
    not taken by a fault on purpose); at `periods` of them `check` raises RunStalledError, so a run
    that makes no progress says so instead of waiting out every period in silence."""

    def __init__(self, stats, timeout_s: float, period_s: float,
                 periods: int = STALL_PERIODS) -> None:
        self.stats, self.timeout_s, self.period_s = stats, timeout_s, period_s
        self.periods = periods
        self.streak = 0
        self._timed_out = 0

    def check(self, tick: int) -> None:
        """After period `tick`: raise RunStalledError at the `periods`-th waited-out answer."""
        timed_out = self.stats.missing - self.stats.faulted
        self.streak = self.streak + 1 if timed_out > self._timed_out else 0
        self._timed_out = timed_out
        if self.streak >= self.periods:
            raise RunStalledError(f"the firmware answered none of the last {self.streak} SYNCs "
                             f"(waited {self.timeout_s:g} s for each) at t = "
                             f"{tick * self.period_s:.1f} s: the run is stalled and stops here")


class SimClock:
    """The session's simulated time: the time master advances it one period per step; in
    lockstep the firmware's step timer and watchdog read it."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.tick = 0

    def now_s(self) -> float:
        return self.tick * self.period_s

    def now_ns(self) -> int:
        return round(self.tick * self.period_s * 1e9)


@dataclass
class Options:
    """How a session runs (see the module docstring); `bus`: a python-can spec (default: a
    fresh in-process virtual bus); `link`: the operator link's endpoint for an outside ground
    station (`finhil sim`; default: a loopback port to the session's own ground station)."""

    bus: str | None = None
    realtime: bool = False
    firmware: str = "inline"
    operator: str = "mavlink"
    engine: str = "fixed"  # or "float": the float64 reference compensator in the firmware
    sensors: bool = False
    seed: int | None = None
    log_name: str = "can.log"
    link: str | None = None
    link_key_file: str | None = None  # the MAVLink signing key (64 hex characters)
    link_insecure: bool = False  # an endpoint beyond loopback without a signing key
    answer_timeout_s: float | None = None
    record: bool = True
    failure_injection: bool = False  # MAV_CMD_INJECT_FAILURE takes effect (SYS_FAILURE_EN 1)
    device: str = "python"  # the process's firmware (DEVICES); not python: firmware="process"

    def _check_device(self) -> None:
        """The C firmware: its own process, its bus SocketCAN (native) or the SLCAN line the
        bench opens itself."""
        if self.firmware != "process":
            raise UsageError(f"the {self.device} firmware runs as its own process")
        if self.bus is not None and not (self.device == "native"
                                         and self.bus.startswith("socketcan:")):
            raise UsageError(f"the {self.device} firmware's bus is "
                             + ("socketcan:IFACE or, without --can, an SLCAN line on loopback"
                                if self.device == "native" else
                                "its UART as SLCAN, opened by the bench: no --can"))
        if self.engine != "fixed":
            raise UsageError("the float reference runs in-process only")

    def _check_external(self) -> None:
        """A device the bench does not start: its own process on a real bus."""
        if self.bus is None or self.bus.startswith(("virtual", "lockstep")):
            raise UsageError("a device the bench does not start needs a bus it can reach: "
                             "--can socketcan:IFACE, slcan:/dev/ttyACM0 or "
                             "slcan:socket://HOST:PORT")
        if self.firmware != "process" or self.engine != "fixed":
            raise UsageError("a device the bench does not start runs as its own process")

    def check(self) -> None:
        """One-line refusals for combinations that cannot run."""
        if self.firmware not in FIRMWARE_MODES:
            raise UsageError(f"firmware mode must be one of {', '.join(FIRMWARE_MODES)}")
        if self.operator not in OPERATOR_MODES:
            raise UsageError(f"operator must be one of {', '.join(OPERATOR_MODES)}")
        if self.device not in (*DEVICES, EXTERNAL):
            raise UsageError(f"the firmware must be one of {', '.join(DEVICES)}")
        if self.device == EXTERNAL:
            self._check_external()
        elif self.device != "python":
            self._check_device()
        elif self.firmware == "process" and (self.bus is None
                                             or self.bus.startswith(("virtual", "lockstep"))):
            raise UsageError("the firmware as its own process needs a bus between processes "
                             "(the virtual bus lives in one process): add --can socketcan:vcan0")
        if self.firmware == "inline" and self.realtime:
            raise UsageError("a real-time run needs the firmware in its own thread or process")
        if self.engine not in ("fixed", "float"):
            raise UsageError("engine must be 'fixed' or 'float'")
        if self.engine == "float" and self.firmware == "process":
            raise UsageError("the float reference runs in-process only")


def free_udp_port() -> int:
    """A free loopback UDP port for a session's operator link."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Result:
    """What a session leaves: its summary, the plant node (records, master stats) and the
    firmware as the bus saw it."""

    summary: dict
    plant: PlantNode
    wall_s: float
    app: object = None
    link_counts: dict = field(default_factory=dict)


class Session:
    """The participants of one run on one bus and one clock. `run(periods)` or, in real time,
    `run(stop=event)`; every participant is stopped and every file closed when it returns.
    The same run in parts, for a caller that drives it period by period: `open()`, `step(n)`
    as often as it likes, `close()` (the Result) or, after an error, `abandon()`. `app_factory`:
    (image, params, step_timer) → the in-process fin controller's app (a test double)."""

    def __init__(self, config: RunConfig, out: Path, options: Options,
                 scenario: Scenario | None = None, telemetry=None,
                 app_factory: Callable[..., FirmwareApp] | None = None,
                 requirements: RequirementSet | None = None) -> None:
        options.check()
        if options.operator == "direct" and scenario is None:
            raise UsageError("a run without an operator link needs a scenario to play")
        if scenario is not None:  # its [environment]'s start depth (plant.environment)
            config = scenario.run_config(config)
        self.cfg, self.out, self.opt, self.scen = config, Path(out), options, scenario
        self.tap = telemetry
        self.clock = SimClock(config.period_s)
        # default: a fresh in-process channel; the lockstep bus where the firmware runs inline
        # (one thread: no queue or copy per frame), python-can's virtual bus for a thread
        kind = "lockstep" if options.firmware == "inline" and not options.realtime else "virtual"
        self.spec = options.bus or f"{kind}:finhil-session-{next(_CHANNELS)}-{id(self):x}"
        self.tlog = self.out / options.log_name.replace("can", "mavlink").replace(".log",
                                                                                  ".tlog")
        self._stack = contextlib.ExitStack()
        self.app: FirmwareApp | None = None
        self.fw_node: FirmwareNode | None = None
        self.link = None
        self.cc: CommandComputer | None = None
        self.gcs = self.player = None
        self.proc: subprocess.Popen | None = None
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        # faults on purpose: the scenario's, and live ones wherever the operator link can
        # reach the plant (SYS_FAILURE_EN may be set to 1 during the run: live_faults.py)
        scheduled = scenario.faults(config.period_s) if scenario is not None else []
        self._faults_planned = bool(scheduled) or options.failure_injection
        self.faults = (FaultSet(scheduled)
                       if self._faults_planned or options.operator == "mavlink" else None)
        self.fault_log: list[tuple[int, Fault, bool]] = []
        self.app_factory = app_factory
        self.requirements = requirements  # the summary's verdicts by them (None: none)
        # the run, once open(): the time master, its log, the stall watch, the loop's wall time
        self.plant: PlantNode | None = None
        self._log: CandumpLog | None = None
        self._device_bus: can.BusABC | None = None
        self._watch: StallWatch | None = None
        self._switch: float | None = None
        self.wall_s = 0.0

    # ------------------------------------------------------------------ participants
    def _lockstep_every(self) -> int:
        return max(1, round(LOCKSTEP_TELEMETRY_EVERY_S / self.cfg.period_s))

    def _link_endpoint(self) -> str | PipeEnd | None:
        """Where the firmware's MAVLink endpoint sends: a `--link` endpoint, loopback UDP to
        the player in real time, in lockstep an in-process pipe to it (None: no link)."""
        if self.opt.operator != "mavlink":
            return None
        if self.opt.link is not None:
            return self.opt.link
        # real time: the player in its own thread, over UDP; lockstep: in this thread
        return self._player_endpoint(udp=self.opt.realtime)

    def _player_endpoint(self, udp: bool) -> str | PipeEnd:
        """The session's own ground station (the scenario player), over loopback UDP or an
        in-process pipe (the same datagrams); the vehicle's end of the link."""
        # deferred: the ground station imports pymavlink, which a run without a link never needs
        from finhil.tools.console.station import GroundStation
        from finhil.tools.session.player import PLAYER_READS

        if not udp:
            # deferred: the pipe speaks MAVLink through pymavlink
            from finhil.firmware_sim.mavlink_pipe import pipe

            vehicle_end, gcs_end = pipe()
            self.gcs = GroundStation(gcs_end, reads=PLAYER_READS)
            self._stack.callback(self.gcs.close)
            return vehicle_end
        port = free_udp_port()
        self.gcs = GroundStation(f"udpin:127.0.0.1:{port}", reads=PLAYER_READS)
        self._stack.callback(self.gcs.close)
        return f"udpout:127.0.0.1:{port}"

    def _tap_monitor(self, in_order: bool):
        return self.tap.monitor(in_order=in_order) if self.tap is not None else None

    def _firmware_in_process(self) -> FirmwareNode:
        """The fin controller in this process (inline or its own thread)."""
        lockstep = not self.opt.realtime
        timer = self.clock.now_ns if lockstep else time.perf_counter_ns
        app = (self.app_factory or FirmwareApp)(self.cfg.image, Params(), step_timer=timer)
        if self.opt.engine == "float":
            app.comp = FloatEngine(self.cfg.image)
        self.app = app
        bus = self._stack.enter_context(_closing_bus(open_bus(self.spec)))
        return FirmwareNode(app, bus, self.cfg.rate_hz)

    def _command_computer(self, endpoint: str | PipeEnd | None) -> CommandComputer:
        """The vehicle's command computer: the MAVLink endpoint (or the scenario's command plan,
        played) and the fin controller's OP_CMD frames, on the master's adapter."""
        lockstep = not self.opt.realtime
        source = None
        if self.opt.operator == "direct":
            source = command_plan(self.cfg, self.scen).player()
        cc = CommandComputer(self.cfg.image, rate_hz=self.cfg.rate_hz, source=source)
        self._stack.callback(cc.close)
        if endpoint is not None:
            # deferred: the link and the ground station import pymavlink, only for a run with one
            from finhil.firmware_sim.mavlink_link import MavlinkVehicle
            from finhil.tools.console.station import signing_key

            every = self._lockstep_every()
            self.link = MavlinkVehicle(
                cc, endpoint, key=signing_key(self.opt.link_key_file), tlog=self.tlog,
                insecure=self.opt.link_insecure, rate_hz=self.cfg.rate_hz,
                controller=self.cfg.controller,
                telemetry_every=every if lockstep else 2,
                system_time_every=every if lockstep else 1,
                # lockstep: the tlog on simulated time from the logs' epoch
                epoch_s=LOG_EPOCH_S if lockstep else None,
                # in lockstep the link's packets come in order with the bus frames (one thread)
                monitor=self._tap_monitor(lockstep),
                failure_injection=self.opt.failure_injection, injector=self._injector())
        self.cc = cc
        return cc

    def _injector(self):
        """Live faults for the operator link (None: no fault set to put them on)."""
        if self.faults is None:
            return None

        return LiveFaults(self.faults, lambda: self.clock.tick, frame_names())

    def _on_fault(self, tick: int, fault: Fault, started: bool) -> None:
        """A fault starts or ends: the log for the summary, an event for the recording."""
        self.fault_log.append((tick, fault, started))
        if self.tap is not None and hasattr(self.tap, "note_event"):
            what = fault.describe(self.cfg.period_s)
            self.tap.note_event(tick * self.cfg.period_s, "WARN" if started else "INFO",
                                f"fault {'on' if started else 'over'}: {what}")

    def _firmware_process(self, plant_bus: can.BusABC) -> None:
        """The fin controller as its own OS process (it speaks only CAN)."""
        argv = [sys.executable, "-m", "finhil.firmware_sim.node", "--image",
                str(self.cfg.image_path), "--can", self.spec]
        if not self.opt.realtime:
            argv.append("--lockstep")
        self.proc = subprocess.Popen(argv)
        self._stack.callback(stop_process, self.proc, 10.0)
        _wait_boot_up(plant_bus, self.proc, BOOT_UP_TIMEOUT_S)

    def _device(self) -> can.BusABC:
        """The C firmware as the device under test (tools/firmware/cfirmware): built, started,
        its boot-up heartbeat awaited; returns the plant's bus to it."""
        tmp = Path(self._stack.enter_context(tempfile.TemporaryDirectory()))
        try:
            dev = cfirmware.start(self.cfg.image, self.opt.device, bus=self.opt.bus, workdir=tmp,
                                  lockstep=not self.opt.realtime, progress=_progress)
        except cfirmware.FirmwareBuildError as exc:
            raise UsageError(str(exc)) from None
        self.proc = dev.proc
        self._stack.callback(stop_process, dev.proc, 10.0)
        self.spec = dev.spec
        bus = self._stack.enter_context(_closing_bus(cfirmware.open_device_bus(dev.spec)))
        _wait_boot_up(bus, dev.proc, BOOT_UP_TIMEOUT_S)
        return bus

    def _external(self) -> can.BusABC:
        """The bus to a device the bench did not start (an SLCAN line without settle time and
        with TCP_NODELAY, as for the C firmware); a bus that cannot be opened is refused."""
        try:
            bus = open_device_bus(self.spec)
        except BusError as exc:
            raise UsageError(str(exc)) from None
        except (OSError, ValueError) as exc:
            raise UsageError(f"cannot open {self.spec}: {exc}") from None
        return self._stack.enter_context(_closing_bus(bus))

    def _ground_station(self) -> None:
        """The operator: the scenario played over MAVLink by the console's player."""
        if self.gcs is None or self.scen is None:
            return
        from finhil.tools.session.player import ScenarioPlayer  # deferred: pymavlink

        self.player = ScenarioPlayer(self.gcs, self.scen, self.cfg.period_s,
                                     self.cfg.image.design_point.speed_mps)

    # ------------------------------------------------------------------ the run
    def run(self, periods: int | None = None, stop: threading.Event | None = None) -> Result:
        """Run `periods` control periods (or until `stop` is set); returns the Result. SIGTERM
        or Ctrl-C meanwhile ends the loop after its period and everything closes as after the
        last one (the recording drained) before the signal goes on (`stops_deferred`)."""
        if periods is None and stop is None:
            raise ValueError("a session runs for a number of periods or until stopped")
        with stops_deferred() as stopping:
            self.open()
            try:
                self.step(periods, stop=lambda: bool(stopping) or (
                    stop is not None and stop.is_set()))
            except BaseException:
                self.abandon()
                raise
            return self.close()

    def open(self) -> PlantNode:
        """Start the run: the bus, every participant and the time master (returned), the logs
        open; then `step` it and `close` it (or `abandon` it). What `run` does, in parts, for
        a caller that drives the periods itself (tools.testing.Hil)."""
        if self.plant is not None or self._log is not None:
            raise UsageError("this session has been opened already")
        # a device the bench does not start: its bus first (a bad spec writes nothing)
        self._device_bus = self._external() if self.opt.device == EXTERNAL else None
        # candump format, in batches (at every SYNC in real time); the tap takes its batches
        self._log = CandumpLog(self.out / self.opt.log_name,
                               followers=(self.tap,) if self.tap else (),
                               max_delay_s=0.0 if self.opt.realtime else 0.25)
        if self.tlog.exists() and self.opt.operator == "mavlink":
            self.tlog.unlink()  # a folder is reused from scratch: the new run's log, not both
        self._switch = sys.getswitchinterval()
        if self.opt.realtime:
            sys.setswitchinterval(1e-4)  # threads hand the GIL over every 0.1 ms, not 5 ms
        try:
            plant = self._start(self._log)
        except BaseException:
            self.abandon()
            raise
        self.plant = plant
        self._watch = (StallWatch(plant.master.stats, plant.master.timeout_s, self.cfg.period_s)
                       if not self.opt.realtime else None)
        return plant

    def step(self, periods: int | None = 1, *, stop: Callable[[], bool] | None = None,
             each: Callable[[float], None] | None = None) -> int:
        """Run `periods` control periods (None: until `stop()` holds, checked before each);
        `each(wall_s)` after every period with its wall time. A lockstep run whose firmware
        stopped answering raises RunStalledError (`StallWatch`); a device the bench did not
        start that misses the first SYNC, UsageError. How many periods ran."""
        plant, watch = self.plant, self._watch
        if plant is None:
            raise UsageError("open() the session before stepping it")
        external = self.opt.device == EXTERNAL
        n = 0
        with lean_collector():
            t0 = time.perf_counter()
            try:
                while (periods is None or n < periods) and not (stop is not None and stop()):
                    t = time.perf_counter() if each is not None else 0.0
                    plant.step()
                    self.clock.tick = plant.tick
                    n += 1
                    if external and plant.tick == 1:
                        self._check_answered(plant)
                    if watch is not None:
                        watch.check(plant.tick - 1)
                    if each is not None:
                        each(time.perf_counter() - t)
            finally:
                self.wall_s += time.perf_counter() - t0
        return n

    def close(self, scenario: Scenario | None = None) -> Result:
        """End the run after its last period: the last period's telemetry, every participant
        stopped, every file closed; the Result (its summary judged against `scenario` when the
        session had none: a test's own commands)."""
        plant = self.plant
        if plant is None:
            raise UsageError("open() the session before closing it")
        try:
            if plant.last_commanded is not None:  # the last period's telemetry
                self.cc.answered(plant.last_commanded, plant.last_answers, plant.last_sent)
            if self.link is not None:
                self.link.release_records()
            self._stop.set()
            for th in self._threads:
                th.join(5)
        finally:
            self.abandon()
        if self.scen is None and scenario is not None:
            self.scen = scenario
        return self._result(plant, self.wall_s)

    def abandon(self) -> None:
        """Close everything the run opened, as it stands, with no result (after an error);
        a second call does nothing."""
        try:
            self._stack.close()
        finally:
            if self._switch is not None:
                sys.setswitchinterval(self._switch)
                self._switch = None
            if self._log is not None:
                self._log.stop()

    def _start(self, log) -> PlantNode:
        """Open the bus, start every participant, and build the time master."""
        kernel.warm_up()  # the plant's compiled kernel loads before anyone listens or times out
        endpoint = self._link_endpoint()
        pump = None
        if self.opt.device == EXTERNAL:  # a firmware the bench does not start
            plant_bus = self._device_bus
        elif self.opt.device != "python":  # the C firmware: started before its bus opens
            plant_bus = self._device()
        else:
            plant_bus = self._stack.enter_context(_closing_bus(open_bus(self.spec)))
            if self.opt.firmware == "process":
                self._firmware_process(plant_bus)
            else:
                self.fw_node = self._firmware_in_process()
        cc = self._command_computer(endpoint)
        self._ground_station()
        node = self.fw_node
        if self.player is not None and not self.opt.realtime:
            cc.pre_step = self.player.pump  # lockstep: the operator acts before each period
        if self.opt.firmware == "inline":
            pump = node.service  # the master runs the firmware between SYNC and the answer
            node.clock = self.clock.now_s  # its SYNC watchdog, on simulated time
        if self.link is not None and self.tap is not None and not self.opt.realtime:
            # the packets read before SYNC(k) belong to period k: to the tap after SYNC
            self.link.defer_poll_records = True
            pump = _after_sync(self.link.release_records, pump)
        # not an `elif` of the above: with the link and the tap in lockstep the firmware thread
        # was never started, and every period waited out its answer (issue 28)
        if self.opt.firmware == "thread":
            clock = self.clock.now_s if not self.opt.realtime else time.monotonic
            self._spawn(lambda: node.run(self._stop.is_set, clock=clock), "firmware")
        if self.player is not None and self.opt.realtime:
            self._spawn(lambda: _play(self.player, self._stop), "ground-station")
        timeout = self.opt.answer_timeout_s or (
            EXTERNAL_WAIT_S if self.opt.device == EXTERNAL
            else 5.0 if self.opt.firmware != "inline" else 1.0)
        spec_channel = self.spec.split(":", 1)[1] if not self.spec.startswith(
            ("virtual", "lockstep")) else "vcan0"
        if self.spec.startswith("slcan:"):
            spec_channel = "slcan0"
        config = NodeConfig(period_s=self.cfg.period_s, realtime=self.opt.realtime,
                            timeout_s=timeout, sensors_enabled=self.opt.sensors,
                            sensor_seed=self.opt.seed, record=self.opt.record,
                            log_channel=spec_channel)
        plant = PlantNode(self.cfg.vehicle, plant_bus, self.cfg.start_trim(), config, pump=pump,
                          log=log, faults=self.faults, on_fault=self._on_fault,
                          commander=cc.period,
                          environment=self.scen.environment if self.scen is not None else None)
        return plant

    def _check_answered(self, plant: PlantNode) -> None:
        """A device the bench did not start must answer the first SYNC (FW_STATUS or FIN_CMD)
        within the answer timeout: else a one-line refusal naming the bus and the wait."""
        if plant.master.stats.answered == 0 and plant.fw_status is None:
            wait = self.opt.answer_timeout_s or EXTERNAL_WAIT_S
            raise UsageError(f"no answer from the device on {self.spec} to the first SYNC "
                             f"within {wait:g} s (is it running, on this bus, at the DBC's "
                             "bitrate?)")

    def _spawn(self, target: Callable[[], None], name: str) -> None:
        th = threading.Thread(target=target, name=f"finhil-{name}", daemon=True)
        th.start()
        self._threads.append(th)

    def _result(self, plant: PlantNode, wall: float) -> Result:
        rejected = dict(plant.dec.rejected)
        if self.fw_node is not None:
            for k, v in self.fw_node.dec.rejected.items():
                rejected[k] = rejected.get(k, 0) + v
        app = self._firmware_seen(plant)
        summary = None
        if self.scen is not None and plant.rec is not None:
            extra = run_keys(self.cfg, self.scen, plant, self.requirements)
            if self.faults is not None and (self._faults_planned or self.faults.faults):
                extra.update({"faults": reactions(self.faults.faults, plant.rec,
                                                  self.cfg.period_s, getattr(app, "events", None)),
                              "fault_port": dict(plant.port.counts),
                              "answers_faulted": plant.master.stats.faulted})
            failed = self.tap.stats.get("error") if self.tap is not None else None
            if failed:  # the recording failed during the run (the tap is stopped by now)
                extra["telemetry_error"] = failed
            summary = summarize(scen=self.scen, plant_node=plant, app=app,
                                outputs=plant.outputs(), log=self.out / self.opt.log_name,
                                wall_s=wall, rejected=rejected, extra=extra)
        counts = dict(self.link.counts) if self.link is not None else {}
        return Result(summary=summary, plant=plant, wall_s=wall, app=app, link_counts=counts)


    def _firmware_seen(self, plant: PlantNode):
        """The fin controller for the summary (the app in this process, else as the bus showed
        it), its events with the command computer's failsafes among them."""
        app = self.app if self.app is not None else app_from_bus(plant)
        if self.cc is None:
            return app
        own = [e for e in self.cc.events if e.kind in OPERATOR_EVENTS]
        events = sorted([*app.events, *own], key=lambda e: e.tick)  # stable: order within one
        return BusView(comp=app.comp, steps=app.steps, deadline_misses=app.deadline_misses,
                       events=events, state=app.state)


# ---------------------------------------------------------------------------------- helpers
@contextlib.contextmanager
def lean_collector():
    """Python's cyclic garbage collector for a run's loop, which makes many short-lived objects
    and few cycles: what exists before it (imports, the design, the participants) is frozen out
    of the collector's scans, and the youngest generation is collected every 50 000 allocations
    instead of 700 (a quarter of a lockstep run's time, measured). Restored after."""
    threshold = gc.get_threshold()
    gc.freeze()
    gc.set_threshold(50_000, 20, 100)
    try:
        yield
    finally:
        gc.set_threshold(*threshold)
        gc.unfreeze()


STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


@contextlib.contextmanager
def stops_deferred():
    """While a session runs (in the main thread): SIGTERM and a first Ctrl-C are noted (the
    list yielded), the loop ends after its period and the session closes as after its last one
    — can.log written, the recording drained by its worker — and then the signal goes to the
    handler there was before (the command's: one line, exit 143 or 130). Another SIGTERM while
    it closes is noted and ignored; a second Ctrl-C interrupts at once."""
    got: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return
    previous = {s: signal.getsignal(s) for s in STOP_SIGNALS}

    def noted(signum: int, _frame) -> None:
        if signum == signal.SIGINT and signal.SIGINT in got:
            raise KeyboardInterrupt
        got.append(signum)

    for s in STOP_SIGNALS:
        signal.signal(s, noted)
    try:
        yield got
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if got:  # closed: now the signal does what it did before
        handler = previous[got[0]]
        if callable(handler):
            handler(got[0], None)
        elif handler == signal.SIG_DFL:
            os.kill(os.getpid(), got[0])


@contextlib.contextmanager
def _closing_bus(bus: can.BusABC):
    try:
        yield bus
    finally:
        bus.shutdown()


def _progress(text: str) -> None:
    """A long step (a firmware build) said on the terminal."""
    if sys.stderr.isatty():
        sys.stderr.write(f"finhil: {text}\n")


def _after_sync(first: Callable[[], None], then: Callable[[], None] | None) -> Callable[[], None]:
    """One call for the master's after-SYNC hook: `first`, then `then` (if any)."""
    if then is None:
        return first

    def both() -> None:
        first()
        then()
    return both


def _play(player, stop: threading.Event) -> None:
    """The ground station's own loop (real time or a firmware process): a step of the player
    whenever the vehicle's simulated time advances."""
    last = None
    while not stop.is_set():
        player.gcs.drain()
        if player.gcs.vehicle_time_ms != last or last is None:
            last = player.gcs.vehicle_time_ms
            player.pump()
        time.sleep(0.002)


def _wait_boot_up(bus: can.BusABC, proc: subprocess.Popen, timeout_s: float) -> None:
    """Wait for the firmware process's CANopen boot-up heartbeat."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise UsageError(f"the firmware process exited with status {proc.returncode} "
                             "before it came up")
        msg = bus.recv(timeout=0.5)
        if msg is not None and msg.arbitration_id == BOOT_UP_ID and not msg.is_extended_id:
            return
    raise UsageError(f"no boot-up heartbeat from the firmware process within {timeout_s:g} s")


@dataclass
class BusView:
    """The firmware as the bus shows it (another process): answered periods, the saturation
    counters (mod 256) and state changes from FW_STATUS — what the summary reads of an app."""

    comp: object
    steps: int
    deadline_misses: int
    events: list
    state: State


def app_from_bus(plant: PlantNode) -> BusView:
    st = plant.fw_status or {}
    c = Counters(state_saturated=st.get("SatState", 0), rate_limited=[st.get("SatRate", 0), 0],
                 position_limited=[st.get("SatPos", 0), 0])
    names = {int(v): v.name.lower() for v in State}
    events = [Event(t, names.get(new, str(new)), f"{names.get(old, old)} → {names.get(new, new)}"
                    " (FW_STATUS)") for t, old, new in plant.fw_transitions]

    class _Comp:
        counters = c
    return BusView(comp=_Comp(), steps=plant.master.stats.answered, deadline_misses=0,
                   events=events,
                   state=State(plant.fw_state) if plant.fw_state in names else State.BOOT)


__all__ = ["DEVICES", "EXTERNAL", "FIRMWARE_MODES", "OPERATOR_MODES", "BusView", "CommandPlan",
           "Options", "Result", "RunStalledError", "Session", "SimClock", "StallWatch",
           "app_from_bus", "free_udp_port"]
