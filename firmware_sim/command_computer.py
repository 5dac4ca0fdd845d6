"""The vehicle's command computer: the operator's endpoint, and the fin controller's only source
of commands — over CAN, as the DBC defines them (OP_CMD every period, OP_PARAM on a change).

It shares the time master's CAN adapter and runs once per control period, before that period's
SYNC (`period`): it takes what the fin controller answered to the previous SYNC (FW_STATUS,
FIN_CMD, its heartbeat) and the sensor frames of that period, sends the previous period's
MAVLink telemetry (`mavlink_link.MavlinkVehicle.telemetry`), lets the ground station act
(`pre_step`: the scenario player in lockstep), reads the operator's packets (`poll`), runs the
operator failsafes (`failsafes.OperatorFailsafes`: no pilot input, no ground station) and
returns the frames to send with the period's frames before SYNC — so the fin controller takes
the command in the step of the same SYNC, whatever its mode (inline, thread, process, a C
firmware, a board). It is a node on that bus: a period whose SYNC a fault keeps off the wire (the
bus off) it does not run (`plant.node.PlantNode`'s commander), and its MAVLink side waits with it.

Without a MAVLink link (`--operator direct`) the command computer plays a command plan
(`source`: arm at the first period and at the plan's re-arm periods, then its counts), on
the same path: the fin controller sees the same OP_CMD frames either way.

What it knows of the fin controller is what the bus shows (`FinView`): the state and faults of
FW_STATUS, the fin commands of FIN_CMD, a reset from the boot-up heartbeat. Its events (state
changes, faults, its own failsafes) are what the link reports as STATUSTEXT.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import can

from finhil.bus.codec import Encoder, Frame, layouts, unpack
from finhil.bus.wire import WIRE
from finhil.firmware_sim.app import (
    ARM_ARM,
    ARM_DISARM,
    ARM_KEEP,
    MODE_MANUAL,
    OP_PARAMS,
    PILOT_TIMEOUT_S,
    TICK_MODULUS,
    FaultBit,
    Params,
    State,
    follow_tolerance_counts,
    resolve_timeouts,
)
from finhil.firmware_sim.failsafes import Event, OperatorFailsafes
from finhil.firmware_sim.image import Image

GCS_TIMEOUT_S = 5.0  # default ground-station failsafe (ArduSub's FS_GCS_TIMEOUT), any rate
SENSOR_FRAMES = ("SENS_RATES", "SENS_ATTITUDE", "SENS_DEPTH", "SENS_SPEED")
_BOOT_UP = WIRE.choices("HB_FIRMWARE", "NmtState")["BOOT_UP"]  # the firmware's boot-up
PARAM_INDEX = {name: i for i, (name, _lo, _hi) in OP_PARAMS.items()}
CMD_RANGE = (-(1 << 15), (1 << 15) - 1)  # OP_CMD.Cmd0/Cmd1: int16 counts
_STATES = {int(s): s for s in State}  # FW_STATUS.State → the state (unknown: BOOT)
# a command source for runs without an operator link: tick → (arm now, counts or None: no
# new command)
Source = Callable[[int], tuple[bool, tuple[int, int] | None]]


class FinView:
    """The fin controller as the bus shows it: FW_STATUS, FIN_CMD, its boot-up heartbeat."""

    def __init__(self, image: Image | None) -> None:
        self.image = image
        self.heard = False  # a FW_STATUS arrived
        self.state = State.STANDBY if image is not None else State.BOOT
        self.faults = 0 if image is not None else 1 << FaultBit.IMAGE_INVALID
        self.fins: tuple[int, int] | None = None  # the last FIN_CMD's stern, rudder (raw)

    def take(self, tick: int, frames: Iterable[Frame], events: list[Event]) -> None:
        """The answers to SYNC(tick); state changes and faults become events."""
        for fr in frames:
            name = fr.name
            if name == "FIN_CMD":
                self.fins = (fr.raw["Stern"], fr.raw["Rudder"])
            elif name == "HB_FIRMWARE" and fr.raw["NmtState"] == _BOOT_UP and self.heard:
                events.append(Event(tick, "reset", f"{self.state.name} → BOOT: reset"))
                self.state = State.BOOT
            elif name == "FW_STATUS":
                self._status(tick, fr.raw, events)

    def _status(self, tick: int, raw: dict, events: list[Event]) -> None:
        new = _STATES.get(raw["State"], State.BOOT)
        old, faults = self.state, raw["Faults"]
        if not self.heard and self.image is not None:  # the boot the firmware did before
            events.append(Event(tick, "standby", "BOOT → STANDBY: image verified (crc32 "
                                + self.image.raw.get("crc32", "") + ")"))
            old = State.STANDBY
        if new != old:
            events.append(Event(tick, new.name.lower(),
                                f"{old.name} → {new.name}: {self._why(old, new, faults)}"))
        rising = faults & ~self.faults
        falling = self.faults & ~faults
        if rising & (1 << FaultBit.FIN_NOT_FOLLOWING):
            events.append(Event(tick, "fin_not_following", "a fin does not follow its command"))
        if falling & (1 << FaultBit.FIN_NOT_FOLLOWING):
            events.append(Event(tick, "fin_following", "both fins follow their commands again"))
        if rising & (1 << FaultBit.SENSOR_IMPLAUSIBLE):
            events.append(Event(tick, "sensor_implausible",
                                "a measured output jumped: sample refused"))
        self.state, self.faults, self.heard = new, faults, True

    def _why(self, old: State, new: State, faults: int) -> str:
        if new == State.ACTIVE:
            return "re-armed" if old == State.FAILSAFE else "armed"
        if new == State.FAILSAFE:
            return "sensor frames stale" if faults & (1 << FaultBit.SENSOR_STALE) else "failsafe"
        if new == State.STANDBY:
            if old == State.BOOT and self.image is not None:
                return "image verified (crc32 " + self.image.raw.get("crc32", "") + ")"
            return "disarmed"
        return "image invalid" if faults & (1 << FaultBit.IMAGE_INVALID) else "boot"


class CommandComputer:
    """The operator's side of the vehicle; `period(tick, answers, sent)` once per period."""

    def __init__(self, image: Image | None, *, rate_hz: int, params: Params | None = None,
                 source: Source | None = None) -> None:
        self.image = image
        self.rate_hz = rate_hz
        self.controller = image.controller if image is not None else "none"
        # the fin controller's parameters as the command computer set them (OP_PARAM); their
        # defaults are the firmware's own
        self.params = params or Params()
        resolve_timeouts(self.params, rate_hz)
        if self.params.follow_tolerance_counts is None and image is not None:
            self.params.follow_tolerance_counts = follow_tolerance_counts(image)
        self.events: list[Event] = []
        self.op = OperatorFailsafes(self.events)
        self.pilot_timeout = max(1, round(PILOT_TIMEOUT_S * rate_hz))  # FS_PILOT_TIMEOUT
        self.gcs_timeout = max(1, round(GCS_TIMEOUT_S * rate_hz))  # FS_GCS_TIMEOUT
        self.fin = FinView(image)
        self.link = None  # the MAVLink endpoint (mavlink_link.MavlinkVehicle)
        self.pre_step: Callable[[], None] | None = None  # the ground station, in lockstep
        self.source = source
        self.enc = Encoder()
        self._op_cmd = self.enc.encoder("OP_CMD", raw=True)
        self.tick = 0
        self.sent_commands = 0
        self.clamped = 0  # commands beyond what OP_CMD carries (int16 counts)
        self._last_tick: int | None = None
        self._answered: int | None = None  # the last period whose answers were taken
        self._arm = ARM_KEEP
        self._param_out: list[tuple[int, int]] = []
        self._sensors: dict[int, bytes] = {}
        self._lays = layouts()
        self._sensor_ids = {self._lays[n].frame_id: n for n in SENSOR_FRAMES}

    # ------------------------------------------------------------------ what the link asks
    @property
    def state(self) -> State:
        return self.fin.state

    @property
    def faults(self) -> int:
        """FW_STATUS.Faults with the command computer's own holds as OPERATOR_LOST."""
        f = self.fin.faults & ~(1 << FaultBit.OPERATOR_LOST)
        return f | (1 << FaultBit.OPERATOR_LOST) if self.op.holding else f

    @property
    def pilot_lost(self) -> bool:
        return self.op.pilot_lost

    @property
    def gcs_lost(self) -> bool:
        return self.op.gcs_lost

    @property
    def command(self) -> list[int]:
        """The commanded outputs in force (raw counts), as the next OP_CMD carries them."""
        return [0, 0] if self.op.holding else list(self.op.command)

    def arm(self, tick: int) -> bool:
        """ARM: refused where the fin controller cannot arm (no verified image: BOOT)."""
        if self.image is None or self.fin.state == State.BOOT:
            return False
        self._arm = ARM_ARM
        return True

    def disarm(self, tick: int) -> bool:
        if self.image is None or self.fin.state == State.BOOT:
            return False
        self._arm = ARM_DISARM
        return True

    def set_command(self, counts: tuple[int, int], tick: int) -> bool:
        """Fresh pilot input (raw counts); refused while the ground-station failsafe holds."""
        return self.op.set_command(counts, tick)

    def gcs_heartbeat(self, tick: int) -> None:
        self.op.gcs_heartbeat(tick)

    def set_fw_param(self, name: str, value: int) -> None:
        """A fin-controller parameter: kept here and sent as OP_PARAM before the next SYNC."""
        setattr(self.params, name, int(value))
        self._param_out.append((PARAM_INDEX[name], int(value)))

    def fin_commands(self) -> tuple[int, int] | None:
        """The last FIN_CMD's stern and rudder (raw, Q(qout)), None before the first."""
        return self.fin.fins

    def sensor_raw(self) -> dict[str, int]:
        """The last sensor frames' raw values by "MSG.Signal"."""
        out = {}
        for fid, data in self._sensors.items():
            name = self._sensor_ids[fid]
            for sig, v in unpack(self._lays[name], data).items():
                out[f"{name}.{sig}"] = v
        return out

    # ------------------------------------------------------------------ the period
    def period(self, tick: int, answers: Sequence[Frame] = (),
               sent: Sequence[can.Message] = ()) -> list[can.Message]:
        """The frames to send before SYNC(tick): OP_PARAM for any parameter set, then OP_CMD.
        `answers`, `sent`: what the fin controller answered to the previous SYNC and the frames
        sent with it (its telemetry goes out first)."""
        if self._last_tick is not None and self._answered != self._last_tick:
            self.answered(self._last_tick, answers, sent)
        self.tick = self._last_tick = tick
        if self.pre_step is not None:
            self.pre_step()
        if self.link is not None:
            self.link.poll(tick)
        if self.source is not None:
            arm, counts = self.source(tick)
            if arm:
                self.arm(tick)
            if counts is not None:
                self.set_command(counts, tick)
        cmd = self.op.check(tick, self.pilot_timeout, self.gcs_timeout)
        out = [self.enc.encode("OP_PARAM", {"Index": i, "Value": v}, raw=True)
               for i, v in self._param_out]
        self._param_out.clear()
        lo, hi = CMD_RANGE
        c0, c1 = cmd
        if not (lo <= c0 <= hi and lo <= c1 <= hi):
            c0, c1 = min(hi, max(lo, c0)), min(hi, max(lo, c1))
            self.clamped += 1
        out.append(self._op_cmd({
            "Tick": tick % TICK_MODULUS, "Arm": self._arm, "Hold": int(self.op.holding),
            "Mode": MODE_MANUAL, "Cmd0": c0, "Cmd1": c1}))
        self._arm = ARM_KEEP
        self.sent_commands += 1
        return out

    def answered(self, tick: int, answers: Sequence[Frame] = (),
                 sent: Sequence[can.Message] = ()) -> None:
        """What the bus showed of period `tick`, and that period's MAVLink telemetry (also
        called once after the run's last period, or by a caller that steps it period by period:
        then `period` does not take them again)."""
        self._answered = tick
        ids = self._sensor_ids
        for m in sent:
            if m.arbitration_id in ids:
                self._sensors[m.arbitration_id] = bytes(m.data)
        self.fin.take(tick, answers, self.events)
        if self.link is not None:
            self.link.telemetry(tick)

    def close(self) -> None:
        if self.link is not None:
            self.link.close()
