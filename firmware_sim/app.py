"""The firmware application: state machine, failsafes and the per-SYNC step (no I/O, no clock).

BOOT → STANDBY (fins at trim, compensator held) → ACTIVE (closed loop) → FAILSAFE.

- Boot: the image is loaded and verified; a bad image keeps the firmware in BOOT with the
  image fault set and no fin commands sent (the servos time out to trim).
- One compensator step per SYNC. The error is e = Sy⁻¹(command − measured) (thesis Fig 5-1),
  computed in integers from the raw sensor counts with the image's multipliers.
- Failsafes, each with a parameter: sensor frames stale for `sensor_timeout` periods → FAILSAFE,
  fins held at the last good command for `failsafe_hold` periods, then trim; FIN_STATUS showing a
  fin more than `follow_tolerance` away from its command for `follow_periods` periods while
  neither rate- nor position-limited → the fin-not-following fault. Operator commands come
  only from the command computer's OP_CMD frames (arm, disarm, the commanded outputs, the mode,
  its failsafes' hold); the firmware keeps its own checks as a second line: no valid OP_CMD for
  `operator_timeout` periods → hold course and depth (commands 0, 0; the pilot timer of
  `failsafes.OperatorFailsafes`), an OP_CMD for another period or in another mode than MANUAL
  refused and counted, commands beyond what the output signals can carry clamped and counted,
  OP_PARAM values beyond a parameter's range refused and counted (`refused`). Bad CRCs and
  counters are the decoder's (bus.codec): counted and never seen here.
- Leaving FAILSAFE takes an explicit re-arm and is bumpless: the integrators restart at the fins'
  actual positions (from FIN_STATUS) and the compensator states at zero.
- A measured output that jumps more than a sixteenth of its signal's range from the last sample
  taken (no boat does in one period: a garbage sample) is refused: the previous sample stays, the
  sample does not count as fresh, and FW_STATUS shows SENSOR_IMPLAUSIBLE for that period; two
  samples in a row that agree with each other are taken (the value really moved), and so is the
  first sample once the outputs were declared stale. Refused for longer than `sensor_timeout`,
  the output is stale and the firmware fails safe. The fin-not-following fault clears once both
  fins follow again for `follow_periods`.
- A reset (`reboot`, the node's answer to an NMT reset-node command) starts over from BOOT: the
  image verified again, STANDBY with the fins at trim, every failsafe timer from now; the events
  and step counts of the run are kept. Arming is again the operator's.

The node (`firmware_sim.node`) feeds decoded frames in and sends what `on_sync` returns.
Everything here is integers: raw CAN counts in, raw counts out. The app reads no clock: the step
timer that measures each step (FW_STATUS.StepTimeUs, the deadline check) is handed in — the wall
clock in real time, the session's simulated clock in lockstep (where a step takes no time).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum

from finhil.bus.codec import Frame, signal_layout
from finhil.bus.wire import WIRE, WireError, WireFacts
from finhil.firmware_sim import pitch_loop
from finhil.firmware_sim.compensator import Compensator
from finhil.firmware_sim.failsafes import Event, OperatorFailsafes
from finhil.firmware_sim.feedforward import Feedforward
from finhil.firmware_sim.fixed_point import round_shift
from finhil.firmware_sim.image import FIN_ORDER, Image
from finhil.firmware_sim.schedule import ScheduledCompensator

# the application's states and fault bits, numbered as the shipped DBC's FW_STATUS.State value
# table and .Faults FlagBits; on the wire, as the run's database numbers them (AppWire)
State = WIRE.enum("State", "FW_STATUS", "State", __name__)
FaultBit = IntEnum("FaultBit", WIRE.flag_bits("FW_STATUS", "Faults"), module=__name__)


@dataclass
class Params:
    """Firmware parameters (the PARAM protocol exposes them); times in control periods."""

    sensor_timeout: int = 5
    failsafe_hold: int = 20
    follow_tolerance_counts: int | None = None  # FIN_STATUS counts; None: FOLLOW_TOLERANCE_RAD
    follow_periods: int = 50
    operator_timeout: int | None = None  # no valid OP_CMD this long: hold; None: PILOT_TIMEOUT_S
    step_budget_us: int = 5000  # a step longer than this is a deadline miss


FOLLOW_MOTION_DIVISOR = 10  # moving toward the command: a tenth of the rate limit or more
FOLLOW_TOLERANCE_RAD = math.radians(3.0)  # default gap between a fin's command and its angle


def follow_tolerance_counts(image: Image) -> int:
    """FOLLOW_TOLERANCE_RAD in the image's FIN_STATUS counts: the follow tolerance a firmware
    takes when none was set (one rule for the Python, the command computer and the C)."""
    return round(FOLLOW_TOLERANCE_RAD / image.fin_status_lsb)


PILOT_TIMEOUT_S = 3.0  # default command timeout (ArduSub's FS_PILOT_TIMEOUT), any rate
# OP_PARAM.Index's names (the DBC's value table) → the parameter each sets
PARAM_FIELDS = {"SENSOR_TIMEOUT": "sensor_timeout", "FAILSAFE_HOLD": "failsafe_hold",
                "FOLLOW_PERIODS": "follow_periods", "FOLLOW_TOLERANCE": "follow_tolerance_counts",
                "COMMAND_TIMEOUT": "operator_timeout"}


@dataclass(frozen=True)
class AppWire:
    """What the application takes from the wire's definition (one database's `WireFacts`):
    the OP_CMD.Arm and .Mode values, the tick's and the saturation counters' moduli,
    OP_PARAM.Index → (parameter, lowest, highest value), and the FW_STATUS.State value and
    .Faults bit of each state and fault the application knows (`State`, `FaultBit`)."""

    arm: int
    disarm: int
    manual: int
    tick_modulus: int
    sat_modulus: int
    params: dict[int, tuple[str, int, int]]
    states: dict[str, int]
    fault_bits: dict[str, int]

    def state_raw(self, state: State) -> int:
        """FW_STATUS.State of a state, as this database numbers it."""
        return self.states[state.name]

    def faults_raw(self, faults: int) -> int:
        """FW_STATUS.Faults of the application's fault bits (`FaultBit`), as this database
        places them."""
        return sum(1 << self.fault_bits[f.name] for f in FaultBit if faults >> f & 1)

    @classmethod
    def of(cls, facts: WireFacts) -> AppWire:
        arm, mode = facts.choices("OP_CMD", "Arm"), facts.choices("OP_CMD", "Mode")
        ranges = facts.param_ranges()
        unbound = sorted({n for n, _lo, _hi in ranges.values()} - set(PARAM_FIELDS))
        if unbound:
            raise WireError(f"OP_PARAM.Index {', '.join(unbound)}: no such firmware parameter")
        states = facts.choices("FW_STATUS", "State")
        faults = facts.flag_bits("FW_STATUS", "Faults")
        for what, named, known in (("State has no value", states, State),
                                   ("Faults has no bit", faults, FaultBit)):
            missing = [k.name for k in known if k.name not in named]
            if missing:
                raise WireError(f"FW_STATUS.{what} for {', '.join(missing)}")
        return cls(arm["ARM"], arm["DISARM"], mode["MANUAL"],
                   facts.modulus("FIN_CMD", "Tick"), facts.modulus("FW_STATUS", "SatState"),
                   {i: (PARAM_FIELDS[n], lo, hi) for i, (n, lo, hi) in ranges.items()},
                   {k.name: states[k.name] for k in State},
                   {k.name: faults[k.name] for k in FaultBit})


APP_WIRE = AppWire.of(WIRE)
OP_PARAMS = APP_WIRE.params  # the shipped database's
_ARM = WIRE.choices("OP_CMD", "Arm")
ARM_KEEP, ARM_ARM, ARM_DISARM = _ARM["KEEP"], _ARM["ARM"], _ARM["DISARM"]  # OP_CMD.Arm
MODE_MANUAL = WIRE.choices("OP_CMD", "Mode")["MANUAL"]  # OP_CMD.Mode
TICK_MODULUS = APP_WIRE.tick_modulus  # FIN_CMD.Tick and OP_CMD.Tick: the tick mod this
_STEP_US_MAX = WIRE.modulus("FW_STATUS", "StepTimeUs") - 1  # a longer step shows this
JUMP_FRACTION = 16  # a measured output jumping more than 1/16 of its signal's range is refused


def resolve_timeouts(params: Params, rate_hz: int) -> None:
    """The command timeout in periods of this rate where it was left to its default
    (seconds, so that a 20 Hz image waits as long as a 10 Hz one)."""
    if params.operator_timeout is None:
        params.operator_timeout = max(1, round(PILOT_TIMEOUT_S * rate_hz))


@dataclass
class FirmwareApp:
    """The fin-controller application around one verified image."""

    image: Image | None
    params: Params = field(default_factory=Params)
    step_timer: Callable[[], int] | None = None  # ns; None: steps are not timed (0 µs)
    wire: AppWire = APP_WIRE  # the wire's definition (another database's: AppWire.of)
    state: State = State.BOOT
    faults: int = 0
    events: list[Event] = field(default_factory=list)
    steps: int = 0
    deadline_misses: int = 0
    last_step_us: int = 0
    # operator input refused by the firmware's own checks, by reason
    refused: Counter = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self._boot(0)

    def reboot(self, tick: int) -> None:
        """A reset: BOOT again, then STANDBY once the image verifies (see the module
        docstring); the run's events and counters stay."""
        self.events.append(Event(tick, "reset", f"{self.state.name} → BOOT: reset"))
        self.state = State.BOOT
        self.faults = 0
        engine = type(self.comp) if self.comp is not None else None
        self._boot(tick)
        if engine is not None and self.comp is not None and not isinstance(self.comp, engine):
            self.comp = engine(self.image)  # the same engine (the float reference stays one)

    def _boot(self, tick: int) -> None:
        self._sensors: dict[str, tuple[int, int]] = {}  # "MSG.Signal" → (raw, tick received)
        self.implausible = getattr(self, "implausible", 0)  # samples refused, since power-on
        self._implausible_now = False
        self._candidate: dict[str, tuple[int, int]] = {}  # a refused sample, its tick
        self._follow_good = 0
        self._status: dict[str, int] = {}
        self._status_tick = -1
        # the commanded outputs (raw counts of their signals) and the command timeout
        self.op = OperatorFailsafes(self.events, "no operator command: holding course and depth",
                                    "operator command again")
        self.op.restart(tick)
        self.held = False  # the command computer's failsafe holds (OP_CMD.Hold)
        self._last_good = None
        self._hold_left = 0
        self._follow_bad = [0, 0]
        self._follow_prev: list[int | None] = [None, None]  # FIN_STATUS angles last period
        self._tick = tick
        # message → signal → ("MSG.Signal", its jump limit or None), made at first use
        self._keys: dict[str, dict[str, tuple[str, int | None]]] = {}
        self._jump: dict[str, int] = {}
        if self.image is None:
            self.faults |= 1 << FaultBit.IMAGE_INVALID
            self.comp = None
            return
        if self.image.schedule is not None:
            self.comp = ScheduledCompensator(self.image)
            self._sched = (self.image.schedule.speed.key, self.image.schedule.rate.key)
        else:
            self.comp = Compensator(self.image)
            self._sched = None
        self._outs = [(f"{o.message}.{o.signal}", o.mult, o.shift) for o in self.image.outputs]
        self._ff = _feedforward(self.image)
        self._pl = self.image.pitch_loop  # the stern's θ feedback (firmware_sim.pitch_loop)
        self._pl_off = 0  # its offset in the last command sent, Q(cmd)
        self._pl_ref = 0  # its applied θ_ref (Q(REFERENCE_FRAC_BITS) θ counts), set when armed
        # the signals whose staleness fails the loop: the outputs', and the pitch loop's
        self._watched = [f"{m}.{g}" for m, g in self.image.watched_signals]
        self._jump = _jump_limits(self.image)
        resolve_timeouts(self.params, self.image.rate_hz)
        if self.params.follow_tolerance_counts is None:  # configuration time, not the step
            self.params.follow_tolerance_counts = follow_tolerance_counts(self.image)
        self._set(State.STANDBY, tick, "image verified (crc32 " + self.image.raw["crc32"] + ")")

    # ------------------------------------------------------------------ inputs
    def on_frame(self, frame: Frame, tick: int) -> None:
        """A decoded frame received before SYNC `tick`."""
        if frame.name == "FIN_STATUS":
            self._status = frame.raw
            self._status_tick = tick
            return
        if frame.name == "OP_CMD":
            if self.comp is not None:
                self._on_command(frame.raw, tick)
            return
        if frame.name == "OP_PARAM":
            self._on_param(frame.raw)
            return
        keys = self._keys.setdefault(frame.name, {})
        sensors = self._sensors
        for sig, v in frame.raw.items():
            kl = keys.get(sig)
            if kl is None:
                key = f"{frame.name}.{sig}"
                kl = keys[sig] = (key, self._jump.get(key))
            key, limit = kl
            if limit is not None:
                last = sensors.get(key)
                cand = self._candidate.pop(key, None)
                stale = self.faults & (1 << FaultBit.SENSOR_STALE)  # nothing to compare with
                if last is not None and not stale and abs(v - last[0]) > limit and not (
                        cand is not None and cand[1] == tick - 1 and abs(v - cand[0]) <= limit):
                    # refused: the previous sample stays and is not fresh; two samples in a row
                    # that agree are taken again (the value really moved)
                    self.implausible += 1
                    self._implausible_now = True
                    self._candidate[key] = (v, tick)
                    continue
            sensors[key] = (v, tick)

    @property
    def pilot_lost(self) -> bool:
        """The command timeout holds (no valid OP_CMD for `operator_timeout` periods)."""
        return self.op.pilot_lost

    def set_command(self, counts: tuple[int, int], tick: int) -> bool:
        """Commanded outputs (raw counts of the output signals): a fresh operator command."""
        return self.op.set_command(counts, tick)

    def _on_command(self, raw: dict, tick: int) -> None:
        """OP_CMD before SYNC `tick`: arm or disarm, then the command (or the hold)."""
        wire = self.wire
        if raw["Tick"] != tick % wire.tick_modulus:
            self.refused["command_stale"] += 1  # for another period: a delayed frame
            return
        if raw["Mode"] != wire.manual:
            self.refused["mode_refused"] += 1
            return
        if raw["Arm"] == wire.arm:
            self.arm(tick)
        elif raw["Arm"] == wire.disarm:
            self.disarm(tick)
        self.held = bool(raw["Hold"])
        self.set_command((0, 0) if self.held else (raw["Cmd0"], raw["Cmd1"]), tick)

    def _on_param(self, raw: dict) -> None:
        """OP_PARAM: a parameter within its range, else refused and counted."""
        spec = self.wire.params.get(raw["Index"])
        if spec is None or not spec[1] <= raw["Value"] <= spec[2]:
            self.refused["param_out_of_range"] += 1
            return
        setattr(self.params, spec[0], int(raw["Value"]))

    def _update_operator_fault(self) -> None:
        if self.op.holding or self.held:
            self.faults |= 1 << FaultBit.OPERATOR_LOST
        else:
            self.faults &= ~(1 << FaultBit.OPERATOR_LOST)

    def arm(self, tick: int) -> bool:
        """STANDBY/FAILSAFE → ACTIVE, bumpless from the fins' actual positions."""
        if self.state == State.BOOT or self.comp is None:
            return False
        if self.state == State.ACTIVE:
            return True
        start = self._actual_fins_counts()
        if self._pl is not None:  # bumpless: the integrator is the fin less the loop's offset
            held = self.held or self.op.holding
            self._pl_ref = pitch_loop.reference(
                self._pl, [0, 0] if held else self.op.command) << pitch_loop.REFERENCE_FRAC_BITS
            self._pl_off = self._pitch_offset()
            start = list(self.image.trim_cmd) if start is None else start  # none known: trim
            start[self._pl.fin] -= self._pl_off
        self.comp.reset(start)
        self._set(State.ACTIVE, tick, "armed" if self.state == State.STANDBY else "re-armed")
        return True

    def sync_lost(self) -> None:
        """No SYNC for the node's watchdog time (the time master is gone): FAILSAFE, fins at the
        last good command (the servos time out on their own without FIN_CMD)."""
        self.faults |= 1 << FaultBit.SENSOR_STALE
        if self.state == State.ACTIVE:
            self._set(State.FAILSAFE, self._tick, "SYNC lost: the time master is silent")
            self._hold_left = self.params.failsafe_hold

    def disarm(self, tick: int) -> bool:
        """ACTIVE → STANDBY (fins back to trim, compensator held)."""
        if self.state in (State.ACTIVE, State.FAILSAFE):
            self._set(State.STANDBY, tick, "disarmed")
            return True
        return self.state == State.STANDBY

    # ------------------------------------------------------------------ the step
    def on_sync(self, tick: int) -> dict | None:
        """One period: returns the raw FIN_CMD signal values to send (None: send none), and
        updates FW_STATUS data (`status_raw`)."""
        t0 = self.step_timer() if self.step_timer is not None else 0
        self._tick = tick
        if self.comp is None:
            return None
        img = self.image
        measured = []
        for key, _mult, _shift in self._outs:
            v = self._sensors.get(key)
            measured.append(v[0] if v is not None else 0)
        received = [v[1] if v is not None else None
                    for v in map(self._sensors.get, self._watched)]
        # stale: an output signal never received, or its latest frame older than the timeout
        stale = None in received or tick - min(received) > self.params.sensor_timeout
        if stale:
            self.faults |= 1 << FaultBit.SENSOR_STALE
        else:
            self.faults &= ~(1 << FaultBit.SENSOR_STALE)
        if self._implausible_now:
            if not self.faults & (1 << FaultBit.SENSOR_IMPLAUSIBLE):
                self.events.append(Event(tick, "sensor_implausible",
                                         "a measured output jumped: sample refused"))
            self.faults |= 1 << FaultBit.SENSOR_IMPLAUSIBLE
            self._implausible_now = False
        else:
            self.faults &= ~(1 << FaultBit.SENSOR_IMPLAUSIBLE)
        if self.state == State.ACTIVE and stale:
            self._set(State.FAILSAFE, tick, "sensor frames stale")
            self._hold_left = self.params.failsafe_hold
        command = self.op.check(tick, self.params.operator_timeout, None)
        if self.held:
            command = [0, 0]
        self._update_operator_fault()
        self._check_following()

        if self.state == State.ACTIVE:
            e = [round_shift((command[k] - measured[k]) * mult, shift)
                 for k, (_key, mult, shift) in enumerate(self._outs)]
            if self._sched is not None:
                self._schedule()
            out = self._active_step(e, command)
            self._last_good = out
        elif self.state == State.FAILSAFE:
            if self._hold_left > 0 and self._last_good is not None:
                self._hold_left -= 1
                out = self._last_good
            else:
                out = self._trim_out()
        else:  # STANDBY: fins at trim, compensator held
            self.comp.reset()
            self._pl_off = 0
            if self._ff is not None:
                self._ff.reset()
            out = self._trim_out()
        self.steps += 1
        self.last_step_us = ((self.step_timer() - t0) // 1000 if self.step_timer is not None
                             else 0)
        if self.last_step_us > self.params.step_budget_us:
            self.deadline_misses += 1
            self.faults |= 1 << FaultBit.DEADLINE_MISS
        return {"Tick": tick % self.wire.tick_modulus, "Stern": out[0], "Rudder": out[1],
                "Sail": img.sail_counts}

    def status_raw(self) -> dict:
        """FW_STATUS raw signal values for the current step."""
        c = self.comp.counters if self.comp is not None else None
        mod = self.wire.sat_modulus
        return {
            "State": self.wire.state_raw(self.state), "Faults": self.wire.faults_raw(self.faults),
            "SatState": (c.state_saturated if c else 0) % mod,
            "SatRate": (sum(c.rate_limited) if c else 0) % mod,
            "SatPos": (sum(c.position_limited) if c else 0) % mod,
            "StepTimeUs": min(self.last_step_us, _STEP_US_MAX),
        }

    # ------------------------------------------------------------------ helpers
    def _schedule(self) -> None:
        """A scheduled image: the gain set from this period's speed log and bearing rate
        (raw counts); a scheduling signal never received keeps the set in use."""
        sp, rt = (self._sensors.get(k) for k in self._sched)
        if sp is not None and rt is not None and hasattr(self.comp, "schedule"):
            self.comp.schedule(sp[0], rt[0])

    def _ff_inputs(self, command: list[int]) -> tuple[int, tuple[int, ...]]:
        """The feedforward's raw inputs: the speed log and per fin the commanded first output or
        its measured signal (a signal never received reads 0: the grid's clamped edge)."""
        ff = self._ff.ff
        get = self._sensors.get
        return get(ff.speed.key, (0, 0))[0], tuple(
            command[0] if src == "command" else get(ax.key, (0, 0))[0]
            for ax, src in zip(ff.axes, ff.source, strict=True))

    def _active_step(self, e: list[int], command: list[int]) -> tuple[int, ...]:
        """An ACTIVE period's fin commands (Q(out)): the compensator, then the pitch loop's
        offset, then the turn feedforward (each only when the image has it)."""
        img = self.image
        out = self.comp.step(e[0], e[1])
        cmd = self.comp.cmd
        if self._pl is not None:  # the pitch loop (firmware_sim.pitch_loop)
            self._pl_ref = pitch_loop.lagged(self._pl_ref, pitch_loop.reference(
                self._pl, command), self._pl.ref_weight)
            self._pl_off = self._pitch_offset()
            cmd = pitch_loop.commands(cmd, self._pl_off, self._pl, img.cmd_limit)
            out = tuple(round_shift(c, img.qcmd - img.qout) for c in cmd)
        if self._ff is not None:  # the turn feedforward (firmware_sim.feedforward)
            out = self._ff.apply(cmd, *self._ff_inputs(command))
        return out

    def _pitch_offset(self) -> int:
        """The pitch loop's offset (Q(cmd)) at the latest θ sample (none yet: 0) and the
        applied θ_ref."""
        v = self._sensors.get(self._pl.key)
        return pitch_loop.offset(self._pl, None if v is None else v[0],
                                 pitch_loop.applied_counts(self._pl_ref),
                                 self.image.cmd_limit[self._pl.fin])

    def _commanded(self, i: int) -> int:
        """Fin i's last command before the feedforward (Q(cmd)): its integrator, plus the pitch
        loop's offset on the loop's fin (what the fin-following check compares)."""
        if self._pl is None:
            return self.comp.cmd[i]
        return pitch_loop.commands(self.comp.cmd, self._pl_off, self._pl, self.image.cmd_limit)[i]

    def _set(self, state: State, tick: int, why: str) -> None:
        if state != self.state:
            self.events.append(Event(tick, state.name.lower(),
                                     f"{self.state.name} → {state.name}: {why}"))
        self.state = state

    def _trim_out(self) -> tuple[int, int]:
        img = self.image
        s = img.qcmd - img.qout
        return round_shift(img.trim_cmd[0], s), round_shift(img.trim_cmd[1], s)

    def _actual_fins_counts(self) -> list[int] | None:
        """The fins' actual positions (FIN_STATUS) in the integrators' Q format, if known."""
        if not self._status:
            return None
        sig, sh = self.image.fin_status_signals, self.image.fin_status_shift
        return [self._status[sig["stern"]] << sh, self._status[sig["rudder"]] << sh]

    def _check_following(self) -> None:
        """A fin far from its command for long, though neither limited nor moving toward it
        (a healthy servo lags a ramping command by its own dynamics): the fault flag."""
        if not self._status or self.comp is None or self.state != State.ACTIVE:
            self._follow_bad = [0, 0]
            self._follow_prev = [None, None]
            return
        img = self.image
        sig, sh = img.fin_status_signals, img.fin_status_shift
        status = self._status
        for i, (fin, rate_limited, pos_limited) in enumerate(_LIMIT_FLAGS):
            angle, prev = status[sig[fin]], self._follow_prev[i]
            self._follow_prev[i] = angle
            if status.get(rate_limited) or status.get(pos_limited):
                self._follow_bad[i] = 0
                continue
            gap = (self._commanded(i) >> sh) - angle
            # moving toward the command by a tenth of the servo's rate limit or more
            moving = prev is not None and (angle - prev) * (1 if gap > 0 else -1) >= max(
                1, (img.slew[i] >> sh) // FOLLOW_MOTION_DIVISOR)
            self._follow_bad[i] = self._follow_bad[i] + 1 if abs(gap) > (
                self.params.follow_tolerance_counts) and not moving else 0
            if self._follow_bad[i] == self.params.follow_periods:
                self.faults |= 1 << FaultBit.FIN_NOT_FOLLOWING
                self.events.append(Event(self._tick, "fin_not_following",
                                         f"{fin} does not follow its command"))
        if self.faults & (1 << FaultBit.FIN_NOT_FOLLOWING):
            self._follow_good = self._follow_good + 1 if self._follow_bad == [0, 0] else 0
            if self._follow_good >= self.params.follow_periods:
                self.faults &= ~(1 << FaultBit.FIN_NOT_FOLLOWING)
                self._follow_good = 0
                self.events.append(Event(self._tick, "fin_following",
                                         "both fins follow their commands again"))


# per fin of FIN_ORDER: its FIN_STATUS flags of a limit acting (rate, position)
_LIMIT_FLAGS = tuple((fin, f"{fin.capitalize()}RateLimited", f"{fin.capitalize()}PosLimited")
                     for fin in FIN_ORDER)


def _feedforward(image: Image):
    """The image's turn feedforward (None: the image has none)."""
    if image.feedforward is None:
        return None
    return Feedforward(image.feedforward, image.cmd_limit, image.qcmd, image.qout)


def _jump_limits(image: Image) -> dict[str, int]:
    """Per measured output and the pitch loop's signal ("MSG.Signal"), the largest change in
    counts one period may show:
    1/JUMP_FRACTION of what its DBC signal can hold (configuration time, not the step)."""
    out = {}
    for msg, name in image.watched_signals:
        sig = signal_layout(msg, name)
        if sig is not None:
            out[f"{msg}.{name}"] = (sig.raw_max - sig.raw_min + 1) // JUMP_FRACTION
    return out
