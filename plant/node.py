"""The plant emulator node: the nonlinear submarine, its fin servos and sensors, and the SYNC
time master.

Each control period k: publish the sensor frames of the state at t_k, FIN_STATUS, the
diagnostic truth frames and (once a second) the heartbeat, then SYNC(k); wait for FIN_CMD(k)
(lockstep: bounded by a timeout; real time: by the deadline); hand its commands to the servos;
advance servos and plant over [t_k, t_k + T). A missing answer is counted and the servos keep
their last command until their own command timeout.
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

from finhil.bus.codec import Decoder, Encoder
from finhil.bus.lockstep import TimeMaster
from finhil.bus.wire import WIRE
from finhil.plant.dynamics import FINS, STATE_INDEX, Plant
from finhil.plant.environment import Environment
from finhil.plant.faults import Fault, FaultSet, SensorFaults
from finhil.plant.integrate import rk4_step
from finhil.plant.port import FaultPort
from finhil.plant.sensors import TAU, SensorSuite, truth
from finhil.plant.servo import FinServo
from finhil.plant.trim import Trim
from finhil.plant.vehicle import Vehicle

READS = {"FIN_CMD", "FW_STATUS", "HB_FIRMWARE"}
# where simulated time starts in the logs of a lockstep run (can.log, mavlink.tlog): a real
# epoch (2026-01-01T00:00:00Z), fixed so that two runs write the same logs
LOG_EPOCH_S = 1767225600.0
SERVO_TIMEOUT_S = 0.5  # a servo without FIN_CMD for this long holds, then goes to trim
_U, _V, _W, _P, _Q, _R, _PHI, _THETA, _X, _Y, _Z, _PSI = (STATE_INDEX[n] for n in (
    "u", "v", "w", "p", "q", "r", "phi", "theta", "x", "y", "z", "psi"))
# FIN_STATUS's signals per fin of FINS: angle, rate limited, position limited, timeout
_STATUS_KEYS = tuple(tuple(f"{f.capitalize()}{k}" for k in ("Angle", "RateLimited", "PosLimited",
                                                             "Timeout")) for f in FINS)
_CMD_SIGNALS = tuple(f.capitalize() for f in FINS)  # FIN_CMD's signal per fin of FINS

# NMT reset-node to the fin controller (the DBC's NMT.Command value table, HB_FIRMWARE's node)
_RESET_FIRMWARE = {"Command": WIRE.choices("NMT", "Command")["RESET_NODE"],
                   "NodeId": WIRE.node_id("HB_FIRMWARE")}
_OPERATIONAL = {"NmtState": WIRE.choices("HB_PLANT", "NmtState")["OPERATIONAL"]}  # heartbeats


_TYPECODES = {float: "d", bool: "b", int: "q"}  # array.array codes of a Column


class Column:
    """One field of `Record`: a value (or a row of `width` values) per period, stored flat in
    an `array.array` of C doubles, bytes or 64-bit ints (~8 bytes a value instead of a Python
    object's 24-32 and a list's 56 per row), so that a long run's record is small. Reads as the
    lists it replaces: `len`, `col[k]` (a value or a list), slices (lists), iteration, and
    `np.array(col)` (shape (n,) or (n, width))."""

    def __init__(self, kind: type = float, width: int | None = None) -> None:
        self.kind, self.width = kind, width
        self._data = array(_TYPECODES[kind])

    def append(self, value) -> None:
        if self.width is None:
            self._data.append(value)
        else:
            if len(value) != self.width:
                raise ValueError(f"a row of {self.width} values, not {len(value)}")
            self._data.extend(value)

    def __len__(self) -> int:
        return len(self._data) // (self.width or 1)

    def __getitem__(self, k: int | slice):
        n = len(self)
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(n))]
        if not -n <= k < n:
            raise IndexError("record index out of range")
        k %= n
        if self.width is None:
            return self.kind(self._data[k])
        w = self.width
        return [self.kind(v) for v in self._data[k * w:(k + 1) * w]]

    def __iter__(self):
        return (self[k] for k in range(len(self)))

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        # a copy (astype): a view would pin the array's buffer, which appending may move
        a = np.frombuffer(self._data, dtype=self._data.typecode).astype(
            {float: np.float64, bool: np.bool_, int: np.int64}[self.kind])
        if self.width is not None:
            a = a.reshape(-1, self.width)
        return a if dtype is None else a.astype(dtype)

    def nbytes(self) -> int:
        """Bytes of values held."""
        return len(self._data) * self._data.itemsize


@dataclass
class Record:
    """What one period looked like, for summaries and telemetry (truth and commands): a
    `Column` per field, ~0.2 kB a period."""

    t: Column = field(default_factory=Column)
    state: Column = field(default_factory=lambda: Column(float, len(STATE_INDEX)))
    # per fin of FINS (stern, sail, rudder): actual angle and last command, rad
    fins: Column = field(default_factory=lambda: Column(float, len(FINS)))
    fin_cmd: Column = field(default_factory=lambda: Column(float, len(FINS)))
    fin_rate: Column = field(default_factory=lambda: Column(float, len(FINS)))
    rate_limited: Column = field(default_factory=lambda: Column(bool, len(FINS)))
    pos_limited: Column = field(default_factory=lambda: Column(bool, len(FINS)))
    answered: Column = field(default_factory=lambda: Column(bool))
    fw_state: Column = field(default_factory=lambda: Column(int))
    fw_faults: Column = field(default_factory=lambda: Column(int))  # FW_STATUS.Faults
    servo_timeout: Column = field(default_factory=lambda: Column(bool, len(FINS)))

    def nbytes(self) -> int:
        """Bytes of values the record holds (what a period costs: nbytes / len(t))."""
        return sum(getattr(self, f).nbytes() for f in self.__dataclass_fields__)


@dataclass(frozen=True)
class ServoSettings:
    """How the fin servos meet a silent controller (plant.servo.FinServo): hold the last command
    for `timeout_s` without FIN_CMD, then `behaviour` ("hold-then-trim": to trim after a further
    `hold_s`; or hold where they are)."""

    timeout_s: float = SERVO_TIMEOUT_S
    hold_s: float = 2.0
    behaviour: str = "hold-then-trim"


@dataclass(frozen=True)
class NodeConfig:
    """How a plant node runs: its control period, its clock (`realtime`: pace SYNC by the wall
    clock, else lockstep, each answer waited for up to `timeout_s`), the sensors' noise and its
    seed, the servos, what it keeps (`record`: the per-period `Record`; `keep_latencies`: the
    master's answer latencies) and the channel name its log writes."""

    period_s: float
    realtime: bool = False
    timeout_s: float = 2.0
    sensors_enabled: bool = False
    sensor_seed: int | None = None
    servos: ServoSettings = field(default_factory=ServoSettings)
    record: bool = True
    keep_latencies: bool = False
    log_channel: str = "vcan0"


class PlantNode:
    """Plant + servos + sensors + time master on a bus, run as `config` says. The others it
    works with: `pump` (run the other nodes of this process between SYNC and the answer), `log`
    (a python-can writer of every frame; timestamps: simulated time in lockstep), `faults` and
    `on_fault`, `commander` (another node on this adapter, run on the same SYNC) and the
    `environment` (waves, current; None: calm)."""

    def __init__(self, vehicle: Vehicle, bus: can.BusABC, trim: Trim, config: NodeConfig, *,
                 pump: Callable[[], None] | None = None, log: can.Listener | None = None,
                 faults: FaultSet | None = None,
                 on_fault: Callable[[int, Fault, bool], None] | None = None,
                 commander: Callable[..., list[can.Message]] | None = None,
                 environment: Environment | None = None) -> None:
        self.vehicle = vehicle
        self.config = config
        self.plant = Plant(vehicle, environment=environment)  # waves, current (None: calm)
        self.plant.compiled()  # the compiled kernel loads now, not in the first period
        self.bus = bus
        self.period_s = config.period_s
        self.enc = Encoder()
        # the frames sent every period, each by its own compiled encoder
        self._encode = {name: self.enc.encoder(name) for name in (
            "SENS_RATES", "SENS_ATTITUDE", "SENS_DEPTH", "SENS_SPEED", "FIN_STATUS", "DIAG_POS_XY",
            "DIAG_POS_Z", "DIAG_VEL", "DIAG_RATES", "DIAG_ATT")}
        self.dec = Decoder(accept=READS)
        # faults on purpose (plant.faults): scheduled and live; None: none can happen
        self.faults = faults
        self.on_fault = on_fault  # callable(tick, fault, started: bool), e.g. telemetry events
        # another node on the master's adapter, run on the same SYNC, before it: commander(tick,
        # the answers of the last period it ran, the frames sent with that SYNC) → frames to
        # send before this SYNC (the command computer: firmware_sim.command_computer
        # .CommandComputer.period); a period whose SYNC a fault keeps off the wire it skips
        self.commander = commander
        self.last_answers: list = []
        self.last_sent: list[can.Message] = []
        self.last_commanded: int | None = None  # the last period the commander ran
        self._sync_id = self.enc.db.get_message_by_name("SYNC").frame_id
        self.port = (FaultPort(faults, {m.name: m.frame_id for m in self.enc.db.messages})
                     if faults is not None else None)
        self._sensor_faults = SensorFaults(config.sensor_seed) if faults is not None else None
        self._active: list[Fault] = []
        self.master = TimeMaster(bus, self.enc, self.dec, realtime=config.realtime,
                                 period_s=config.period_s, timeout_s=config.timeout_s,
                                 keep_latencies=config.keep_latencies, after_sync=pump,
                                 tap=self._log_frames if log is not None else None,
                                 port=self.port)
        self.log = log  # a python-can writer (candump format); timestamps: simulated time
        self.realtime = config.realtime
        self.log_channel = config.log_channel
        self.x = [float(v) for v in trim.state]
        self.controls = [float(v) for v in trim.controls]
        sv = config.servos
        self.servos = {f: FinServo(vehicle.fins[f], self.controls[i], self.controls[i],
                                   sv.timeout_s, sv.hold_s, sv.behaviour)
                       for i, f in enumerate(FINS)}
        self._servo_list = [self.servos[f] for f in FINS]  # in the order of FINS
        self.sensors = SensorSuite(vehicle.sensors, config.sensor_seed, config.sensors_enabled)
        self.tick = 0
        self.fw_state = 0
        self.fw_status: dict | None = None  # the last FW_STATUS (raw), as the bus carried it
        self.fw_transitions: list[tuple[int, int, int]] = []
        self.rec = Record() if config.record else None
        self._log_last = 0.0  # the last can.log timestamp: the log never goes backwards

    def _log(self, msg: can.Message, sent: bool) -> None:
        """Log a frame: in lockstep with the simulated time from a fixed real epoch
        (`LOG_EPOCH_S`) as its timestamp, so two runs of the same scenario write the same log and
        tools that read Unix time (can-utils' log2asc) see a real date; in real time with the wall
        clock when the master logs it (a received frame's own stamp can be older than the SYNC
        just logged). Never backwards in either mode; on one fixed channel name
        (`log_channel`)."""
        if self.realtime:
            ts = max(time.time(), self._log_last)
        else:
            ts = LOG_EPOCH_S + self.tick * self.period_s
        self._log_last = ts
        fast = getattr(self.log, "log_frame", None)  # finhil.bus.transport.CandumpLog
        if fast is not None:
            fast(ts, msg, not sent, self.log_channel)
            return
        self.log.on_message_received(can.Message(
            timestamp=ts, arbitration_id=msg.arbitration_id, data=msg.data,
            is_extended_id=msg.is_extended_id, is_rx=not sent, channel=self.log_channel))

    def _log_frames(self, msgs: list[can.Message], sent: bool) -> None:
        """The master's tap: `_log` for the frames it puts on or takes from the wire in one go
        (one timestamp in lockstep)."""
        fast = getattr(self.log, "log_frames", None)  # finhil.bus.transport.CandumpLog
        if fast is None or self.realtime:
            for m in msgs:
                self._log(m, sent)
            return
        ts = self._log_last = LOG_EPOCH_S + self.tick * self.period_s
        fast(ts, msgs, not sent, self.log_channel)

    def _apply_faults(self) -> None:
        """This period's faults: which are active, the fins' servo faults, the events."""
        f = self.faults
        if f is None:
            return
        before = self._active
        self._active = f.active(self.tick)
        if self.on_fault is not None:
            for x in self._active:
                if x not in before:
                    self.on_fault(self.tick, x, True)
            for x in before:
                if x not in self._active:
                    self.on_fault(self.tick, x, False)
        fin_faults = {x.name: (x.type, x.value) for x in self._active if x.kind == "fin"}
        for fin, servo in self.servos.items():
            servo.fault = fin_faults.get(fin)

    def frames(self) -> list[can.Message]:
        """This period's frames, before SYNC."""
        m = self.sensors.measure(self.x)
        silent: set[str] = set()
        out = []
        e = self.enc.encode
        if self._sensor_faults is not None and self._active:
            silent = self._sensor_faults.apply(m, self._active)
            if any(x.target == "firmware" and x.start == self.tick for x in self._active):
                out.append(e("NMT", _RESET_FIRMWARE, raw=True))
        f = self._encode
        if "SENS_RATES" not in silent:
            out.append(f["SENS_RATES"]({"P": m["p"], "Q": m["q"], "R": m["r"]}, True))
        if "SENS_ATTITUDE" not in silent:
            out.append(f["SENS_ATTITUDE"]({"Phi": m["phi"], "Theta": m["theta"],
                                           "Psi": m["psi"] % TAU}, True))
        if "SENS_DEPTH" not in silent:
            out.append(f["SENS_DEPTH"]({"Depth": m["depth"], "DepthRate": m["depth_rate"],
                                        "PsiDot": m["psidot"]}, True))
        if "SENS_SPEED" not in silent:
            out.append(f["SENS_SPEED"]({"U": m["u"], "V": m["v"], "W": m["w"]}, True))
        st = {}
        for s, (angle, rate_limited, pos_limited, timeout) in zip(
                self._servo_list, _STATUS_KEYS, strict=True):
            flags = s.flags
            st[angle] = s.angle
            st[rate_limited] = int(flags.rate_limited)
            st[pos_limited] = int(flags.position_limited)
            st[timeout] = int(flags.timeout)
        out.append(f["FIN_STATUS"](st, True))
        x = self.x
        out += [
            f["DIAG_POS_XY"]({"X": x[_X], "Y": x[_Y]}, True),
            f["DIAG_POS_Z"]({"Z": x[_Z], "SimTimeMs": min(round(self.tick * self.period_s * 1000),
                                                          2**32 - 1)}, True),
            f["DIAG_VEL"]({"U": x[_U], "V": x[_V], "W": x[_W]}, True),
            f["DIAG_RATES"]({"P": x[_P], "Q": x[_Q], "R": x[_R]}, True),
            f["DIAG_ATT"]({"Phi": x[_PHI], "Theta": x[_THETA], "Psi": x[_PSI] % TAU}, True),
        ]
        if self.tick % round(1.0 / self.period_s) == 0:
            out.append(e("HB_PLANT", _OPERATIONAL, raw=True))
            out.append(e("HB_SERVO", _OPERATIONAL, raw=True))
        return out

    def step(self) -> None:
        """One control period."""
        self._apply_faults()
        frames = self.frames()
        commanded = self.commander is not None and (
            self.port is None or self.port.passes(self.tick, self._sync_id))
        sent = frames
        if commanded:
            def last() -> list[can.Message]:  # made when they go out (after a real-time wait)
                nonlocal sent
                extra = self.commander(self.tick, self.last_answers, self.last_sent)
                sent = frames + extra
                return extra
        answers = self.master.period(self.tick, frames, last if commanded else None)
        if commanded:
            self.last_answers, self.last_sent = answers, sent
            self.last_commanded = self.tick
        answered = False
        servos = self._servo_list
        for fr in answers:
            if fr.name == "FIN_CMD":
                answered = True
                sig = fr.signals
                for s, name in zip(servos, _CMD_SIGNALS, strict=True):
                    s.command_received(sig[name])
            elif fr.name == "FW_STATUS":
                if fr.raw["State"] != self.fw_state or self.fw_status is None:
                    self.fw_transitions.append((self.tick, self.fw_state, fr.raw["State"]))
                self.fw_state = fr.raw["State"]
                self.fw_status = fr.raw
        dt = self.period_s
        mean = [s.advance(dt) for s in servos]
        u = [*mean, self.controls[3]]
        if self.rec is not None:
            r = self.rec
            r.t.append(self.tick * dt)
            r.state.append(self.x)
            r.fins.append([s.angle for s in servos])
            r.fin_cmd.append([s.command for s in servos])
            r.fin_rate.append([s.rate for s in servos])
            flags = [s.flags for s in servos]
            r.rate_limited.append([f.rate_limited for f in flags])
            r.pos_limited.append([f.position_limited for f in flags])
            r.answered.append(answered)
            r.fw_state.append(self.fw_state)
            r.fw_faults.append(self.fw_status["Faults"] if self.fw_status else 0)
            r.servo_timeout.append([f.timeout for f in flags])
        self.x = rk4_step(self.plant, self.x, u, self.period_s, self.tick * self.period_s)
        if not all(map(math.isfinite, self.x)):
            raise FloatingPointError(f"plant state is not finite at t = {self.tick * self.period_s}"
                                     " s: the vehicle left the model's envelope")
        self.tick += 1

    def outputs(self) -> dict[str, np.ndarray]:
        """Truth outputs over the recorded run (psidot, zdot, r, theta, depth), SI."""
        X = np.array(self.rec.state)
        vals = [truth(x) for x in X]
        return {"psidot": np.array([v["psidot"] for v in vals]),
                "zdot": np.array([v["depth_rate"] for v in vals]),
                "r": X[:, _R], "theta": X[:, _THETA], "depth": X[:, _Z]}
