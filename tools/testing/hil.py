"""`Hil`: one HIL session a test drives step by step, over any fin-controller tier.

The tiers: `python` (the Python firmware inline, cooperative lockstep), `native` (the generated C
firmware as a process, lockstep over SLCAN), `m4` (the same C on an emulated Cortex-M4, lockstep),
`can` (a firmware the bench does not start, on the bus `can_spec` names, in real time). The
session is `tools.session.session.Session` with its own participants; `Hil` opens it, runs its
periods one at a time (`run_for`, `run_until`: timeouts in simulated seconds, so in lockstep a
test gives the same result every run) and plays the operator: a ground station on the MAVLink
pipe that, like a joystick, repeats its setpoint and heartbeat once a second of vehicle time
(`operator(input=False)` or `heartbeat=False` to test the failsafes). Measurements and
requirements are recorded in `records`; `close()` writes the run folder (`summary.json` with
them, `can.log`, `mavlink.tlog`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from finhil.bus.codec import Decoder, Frame
from finhil.defaults import R_THETA
from finhil.firmware_sim.app import FirmwareApp, State
from finhil.plant.dynamics import STATE_INDEX
from finhil.plant.faults import Fault, make_fault
from finhil.plant.sensors import truth
from finhil.plant.vehicle import VehicleError
from finhil.tools.errors import UsageError
from finhil.tools.output import json_safe, write_atomic
from finhil.tools.session.config import RunConfig, load_config
from finhil.tools.session.scenario import Scenario, frame_names
from finhil.tools.session.scenario import load as load_scenario
from finhil.tools.session.session import EXTERNAL, Options, Session
from finhil.tools.spec.judge import judge, run_data
from finhil.tools.spec.requirements import RequirementSet, load
from finhil.tools.testing.measure import Measurement, MeasurementFailed, limit_text, within
from finhil.tools.testing.tiers import TIERS

# an output's truth (plant.sensors.truth) by the image's output name
_TRUTH_KEY = {"psidot": "psidot", "zdot": "depth_rate", "r": "r", "theta": "theta"}
OPERATOR_EVERY_S = 1.0  # the operator's heartbeat and repeated setpoint, vehicle time
#: an app factory for the python tier: (image, params, step_timer) → a FirmwareApp (a test
#: double of a broken firmware, `--finhil-firmware python:module:factory`)
AppFactory = Callable[..., FirmwareApp]


@dataclass(frozen=True)
class Trim:
    """Where a test starts: speed (m/s; None: the image's design point), the rudder of a
    steady turn (deg; None: the design point's), the depth (m)."""

    speed_mps: float | None = None
    rudder_deg: float | None = None
    depth_m: float = 600.0


def options_for(tier: str, can_spec: str | None) -> Options:
    """The session's options for a tier (faults injectable live in every one)."""
    if tier == "python":
        return Options(firmware="inline", failure_injection=True)
    if tier in ("native", "m4"):
        return Options(firmware="process", device=tier, failure_injection=True)
    if tier == "can":
        if not can_spec:
            raise UsageError("--finhil-firmware can needs --finhil-can SPEC (e.g. socketcan:can0)")
        return Options(firmware="process", device=EXTERNAL, bus=can_spec, realtime=True,
                       failure_injection=True)
    raise UsageError(f"--finhil-firmware must be one of {', '.join(TIERS)} (or "
                     f"python:MODULE:FACTORY), not {tier!r}")


class Hil:
    """A HIL session driven by a test. Use as a context manager or call `close()`."""

    def __init__(self, image: str | Path, out: str | Path, *, tier: str = "python",
                 can_spec: str | None = None, vehicle: str | None = None,
                 app_factory: AppFactory | None = None, telemetry: bool = False) -> None:
        if app_factory is not None and tier != "python":
            raise UsageError("a firmware factory runs in the python tier only")
        self.tier, self.image, self.vehicle = tier, Path(image), vehicle
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.options = options_for(tier, can_spec)
        self.app_factory = app_factory
        self.telemetry = telemetry  # telemetry.rrd in the run folder (the rerun tap)
        self._tap = None
        self.records: list[Measurement] = []
        self.scenario: Scenario | None = None
        self.session: Session | None = None
        self.cfg: RunConfig | None = None
        self._plant = None
        self._input = self._heartbeat = True
        self._held: Callable[[], None] | None = None  # the input held, repeated
        self._stick = False  # the input is a stick: its command is read back
        self._commanded: tuple[float, float] | None = None  # SI, the image's outputs
        self._last_hb_s = self._last_input_s = -math.inf
        self._pending: list[Callable[[], None]] = []
        self.start_outputs: tuple[float, ...] = ()
        self._history: list[tuple[float, ...]] = []
        self._frames: dict[str, Frame] = {}
        self._failed = False  # a period raised (a stall): the run is over, nothing written
        self._deadline: list[float] = []  # real time: each period's wall time, s
        self.closed = False

    # ------------------------------------------------------------------ start and stop
    def start(self, trim: Trim | None = None, *, scenario: str | None = None) -> Hil:
        """Start the session from a trim (speed, turn, depth) or a scenario (its commands
        played by the session's own player, its faults scheduled)."""
        if self.session is not None:
            raise UsageError("this Hil has started already")
        trim = trim or Trim()

        try:
            cfg = load_config(self.image, self.vehicle, any_vehicle=self.vehicle is not None)
        except VehicleError as exc:
            raise UsageError(str(exc)) from None
        self.cfg = replace(
            cfg, start_depth_m=trim.depth_m, start_speed_mps=trim.speed_mps,
            start_rudder_rad=None if trim.rudder_deg is None else math.radians(trim.rudder_deg))
        scen = load_scenario(scenario) if scenario is not None else None
        self.scenario = scen
        if self.telemetry:
            self._tap = _open_tap(self.out, scen, self.cfg)
        s = self.session = Session(self.cfg, self.out, self.options, scenario=scen,
                                   telemetry=self._tap, app_factory=self.app_factory)
        self._plant = s.open()
        if scen is None and s.gcs is not None:  # the operator, in the master's thread
            s.cc.pre_step = self._operator_pump
        now = truth(self._plant.x)
        self.start_outputs = tuple(float(now[_TRUTH_KEY[o]]) for o in self.cfg.outputs)
        self._history = [(0.0, *self.start_outputs)]
        return self

    def close(self) -> dict:
        """Stop every participant, write summary.json (with the measurements); the summary."""
        if self.closed or self.session is None:
            self.closed = True
            if self._tap is not None:
                self._tap.stop()
            return {}
        self.closed = True
        s = self.session
        if self._plant is None or self._failed:  # the start or a period failed: close what
            s.abandon()                          # it opened, write nothing
            if self._tap is not None:
                self._tap.stop()
            return {}
        summary = s.close(scenario=self.commanded()).summary or {}
        if self._tap is not None:
            failed = self._tap.stop().get("error")
            if failed:
                summary["telemetry_error"] = failed
        summary["tier"] = self.tier
        summary["measurements"] = [m.to_dict() for m in self.records]
        if self.options.realtime:
            summary["deadline"] = self.deadline_figures()
        write_atomic(self.out / "summary.json",  # NaN and inf as null: JSON has neither
                     json.dumps(json_safe(summary), indent=1, default=_plain,
                                allow_nan=False) + "\n")
        return summary

    def __enter__(self) -> Hil:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ the clock
    @property
    def t_s(self) -> float:
        """Simulated time (s): the periods run so far."""
        return self._plant.tick * self.cfg.period_s

    def step(self, n: int = 1) -> None:
        """n control periods."""
        if self._plant is None:
            raise UsageError("start() the Hil before running it")
        if self._failed:
            raise UsageError("this Hil's run stopped with an error: start a new one")
        try:
            self.session.step(n, each=self._after_period)
        except BaseException:
            self._failed = True  # the participants may be anywhere: close() writes nothing
            raise

    def _after_period(self, wall_s: float) -> None:
        """What the test reads after each period: its wall time in real time, the answers
        decoded, a stick's command read back."""
        plant = self._plant
        if self.options.realtime:
            self._deadline.append(wall_s)
        if plant.last_commanded is not None:
            for fr in plant.last_answers:
                self._frames[fr.name] = fr
        if self._stick:
            lsb = self._lsb()
            self._note(*(c * q for c, q in zip(self.session.cc.command, lsb, strict=True)))

    def run_for(self, seconds: float) -> None:
        """Run `seconds` of simulated time."""
        self.step(self.cfg.periods(seconds))

    def run_until(self, condition: Callable[[Hil], bool], timeout_s: float) -> float | None:
        """Run until `condition(hil)` holds (checked before each period and after the last);
        the simulated seconds it took, or None when it did not hold within `timeout_s`
        simulated seconds (measure the result: `hil.measure(name, took, max=...)`)."""
        k0 = self._plant.tick
        for _ in range(self.cfg.periods(timeout_s)):
            if condition(self):
                break
            self.step()
        else:
            if not condition(self):
                return None
        return (self._plant.tick - k0) * self.cfg.period_s

    # ------------------------------------------------------------------ the operator
    def _operator_pump(self) -> None:
        """Each period before the command computer polls its link: the actions asked since
        the last period, then the heartbeat and the setpoint once a second (vehicle time)."""
        g = self.session.gcs
        g.drain()
        for act in self._pending:
            act()
        self._pending.clear()
        t = self.t_s
        if self._heartbeat and t - self._last_hb_s >= OPERATOR_EVERY_S - 1e-9:
            g.heartbeat()
            self._last_hb_s = t
        if (self._input and self._held is not None
                and t - self._last_input_s >= OPERATOR_EVERY_S - 1e-9):
            self._held()
            self._last_input_s = t

    def _mav(self, act: Callable[[], None]) -> None:
        if self.session.gcs is None or self.scenario is not None:
            raise UsageError("operator actions need the session's own operator (no scenario)")
        self._pending.append(act)

    def operator(self, *, input: bool = True, heartbeat: bool = True) -> None:
        """Whether the operator keeps sending pilot input and heartbeats (off: the vehicle's
        pilot-input and ground-station failsafes are what a test then watches)."""
        self._input, self._heartbeat = input, heartbeat

    def arm(self) -> None:
        """ARM_DISARM 1 from the ground station (taken at the next period)."""
        self._mav(lambda: self.session.gcs.arm(True))
        # the link zeroes the command at arming: the operator holds where the boat is
        self.setpoint(*(self._commanded or self.start_outputs))

    def disarm(self) -> None:
        self._mav(lambda: self.session.gcs.arm(False))

    def mode(self, custom_mode: int) -> None:
        """DO_SET_MODE with `custom_mode` (the vehicle takes MANUAL only)."""
        # deferred: pymavlink, only for a test that speaks MAVLink
        from pymavlink.dialects.v20 import ardupilotmega as mav

        self._mav(lambda: self.session.gcs.tx.command_long_send(
            1, 1, mav.MAV_CMD_DO_SET_MODE, 0, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            custom_mode, 0, 0, 0, 0, 0))

    def setpoint(self, a: float, b: float) -> None:
        """The commanded outputs (SI, absolute, the image's order: ψ̇ rad/s and ż m/s for
        psi-zdot; `start_outputs` holds the trim) as SET_POSITION_TARGET_LOCAL_NED, repeated
        once a second like a held stick (θ travels as the depth rate it gives, as the
        scenario player sends it)."""
        if self.cfg.controller == R_THETA:
            speed = self.cfg.start_speed_mps or self.cfg.image.design_point.speed_mps
            wire = (a, -speed * math.sin(b))
        else:
            wire = (a, b)
        self._hold(lambda: self.session.gcs.setpoint(*wire))
        self._commanded = (a, b)
        self._note(a, b)

    def _hold(self, act: Callable[[], None], stick: bool = False) -> None:
        """The operator's input from the next period on, repeated once a second."""
        if self.session is not None and (self.session.gcs is None
                                         or self.scenario is not None):
            raise UsageError("operator actions need the session's own operator (no scenario)")
        self._held, self._stick = act, stick
        self._last_input_s = -math.inf

    def stick(self, r: int = 0, z: int = 500) -> None:
        """MANUAL_CONTROL: r axis (−1000…1000) and z axis (0…1000, 500 neutral), held and
        repeated like a setpoint; the command it gives is read back from the command
        computer (for requirements)."""
        self._hold(lambda: self.session.gcs.tx.manual_control_send(1, 0, 0, z, r, 0),
                   stick=True)

    def set_param(self, name: str, value: float) -> None:
        """PARAM_SET of a vehicle parameter (the fin controller's go out as OP_PARAM)."""
        # deferred: pymavlink, only for a test that speaks MAVLink
        from pymavlink.dialects.v20 import ardupilotmega as mav

        self._mav(lambda: self.session.gcs.tx.param_set_send(
            1, 1, name.encode(), float(value), mav.MAV_PARAM_TYPE_REAL32))

    def param(self, name: str) -> float | None:
        """A vehicle parameter as the link holds it."""
        link = self.session.link
        return None if link is None else link.params().get(name)

    def command(self, counts: tuple[int, int]) -> None:
        """The commanded outputs at the command level (no MAVLink): OP_CMD counts from the
        next period, held (the command computer's pilot input refreshed once a second)."""
        s = self.session
        self._hold(lambda: s.cc.set_command(counts, self._plant.tick))
        lsb = self._lsb()
        self._note(counts[0] * lsb[0], counts[1] * lsb[1])

    def _lsb(self) -> list[float]:
        """SI per OP_CMD count of each output (the image's io table)."""
        return [o["lsb"] for o in self.cfg.image.raw["io"]["outputs"]]

    def arm_direct(self) -> bool:
        """OP_CMD.Arm from the command computer (no MAVLink)."""
        return self.session.cc.arm(self._plant.tick)

    def _note(self, a: float, b: float) -> None:
        """The commanded outputs change at the next period (for requirements)."""
        t = (self._plant.tick if self._plant is not None else 0) * self.cfg.period_s
        last = self._history[-1]
        if (a, b) == last[1:]:
            return
        self._history.append((max(t, last[0]), *last[1:]))
        self._history.append((t + self.cfg.period_s, a, b))

    def commanded(self) -> Scenario:
        """The commands this test gave, as a scenario (what the judge and summary read)."""
        if self.scenario is not None:
            return self.scenario
        h = list(self._history)
        end = max(self.t_s, h[-1][0] + self.cfg.period_s)
        h.append((end, *h[-1][1:]))
        arr = np.array(h)
        return Scenario(name="hil", path="<hil>", controller=self.cfg.controller,
                        outputs=self.cfg.outputs, t=arr[:, 0], values=arr[:, 1:])

    # ------------------------------------------------------------------ faults
    def inject(self, target: str, type_: str, value: float | None = None) -> Fault:
        """A fault from the next period on (docs/faults.md: `fin.stern` `jammed` 5,
        `sensor.depth_rate` `off`, `frame.SENS_DEPTH` `corrupt`, `bus` `off`, ...)."""
        tick = self._plant.tick + 1
        f = make_fault(target, type_, tick, None, value, frames=frame_names(),
                       where=f"hil.inject({target!r}, {type_!r})", source="test")
        self.session.faults.inject(f)
        return f

    def clear(self, target: str) -> int:
        """End the faults on `target` from the next period; how many were open."""
        return self.session.faults.clear(target, self._plant.tick + 1)

    # ------------------------------------------------------------------ what is seen
    def frame(self, name: str) -> Frame | None:
        """The last frame `name` decoded: the firmware's answers (FIN_CMD, FW_STATUS,
        HB_FIRMWARE) or what the master sent last period (sensors, OP_CMD, SYNC)."""
        if name in self._frames:
            return self._frames[name]
        for m in reversed(self._plant.last_sent or []):
            fr = Decoder(accept={name}).decode(m)
            if fr is not None:
                return fr
        return None

    def signal(self, path: str) -> float | None:
        """`FRAME.Signal` in physical units (None: not seen yet)."""
        name, _, sig = path.partition(".")
        fr = self.frame(name)
        return None if fr is None else fr.signals.get(sig)

    @property
    def state(self) -> State:
        """The fin controller's state as FW_STATUS last said."""
        st = self._plant.fw_state
        return State(st) if st in iter(State) else State.BOOT

    @property
    def faults(self) -> int:
        """FW_STATUS.Faults as last said."""
        return (self._plant.fw_status or {}).get("Faults", 0)

    def truth(self) -> dict[str, float]:
        """The plant's truth now: depth, attitude, rates, ψ̇, ż (SI) and the fin angles
        (`stern_rad`, `sail_rad`, `rudder_rad`)."""
        x = self._plant.x
        out = dict(truth(x))
        out["depth"] = x[STATE_INDEX["z"]]
        for fin, servo in self._plant.servos.items():
            out[f"{fin}_rad"] = servo.angle
        return out

    def series(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(t, values) of a recorded signal over the run so far: an output (psidot, zdot, r,
        theta, depth), a fin (`stern_rad`…, `stern_cmd_rad`…) or `fw_state`."""
        rec = self._plant.rec
        t = np.array(rec.t)
        fins = ("stern", "sail", "rudder")
        if name.endswith("_cmd_rad") and name[:-8] in fins:
            return t, np.array(rec.fin_cmd)[:, fins.index(name[:-8])]
        if name.endswith("_rad") and name[:-4] in fins:
            return t, np.array(rec.fins)[:, fins.index(name[:-4])]
        if name == "fw_state":
            return t, np.array(rec.fw_state, dtype=float)
        outs = self._plant.outputs()
        if name not in outs:
            raise KeyError(f"no recorded signal {name!r}")
        return t, outs[name]

    # ------------------------------------------------------------------ measurements
    def measure(self, name: str, value: float | int | None, *, min: float | None = None,
                max: float | None = None, equals: object = None, unit: str = "",
                requirement: str | None = None) -> Measurement:
        """Record `value` with its limit; MeasurementFailed (naming it, its value and its
        limit) when beyond it."""
        __tracebackhide__ = True
        if isinstance(value, np.generic):
            value = value.item()
        m = Measurement(name=name, value=value, unit=unit,
                        passed=within(value, min, max, equals),
                        limit=limit_text(min, max, equals), t_s=self.t_s,
                        requirement=requirement)
        self.records.append(m)
        if not m.passed:
            raise MeasurementFailed(f"measurement {m.line()}")
        return m

    def require(self, rid: str, spec: str | None = None) -> list[Measurement]:
        """Judge the run so far by requirement `rid` of the specification (tools/spec; `spec`
        a set's name or file, default the thesis's): one measurement per detail (step,
        output, fin); MeasurementFailed naming each failing one."""
        __tracebackhide__ = True

        reqs = load(spec)
        req = reqs.get(rid)
        one = RequirementSet(name=reqs.name, description=reqs.description, path=reqs.path,
                             requirements=(req,))
        rows, skipped = judge(one, "run", run_data(self._plant, self.commanded(),
                                                   self.cfg.vehicle))
        if not rows:
            why = skipped[0]["why"] if skipped else "not a requirement on a run"
            raise UsageError(f"requirement {rid}: {why}")
        made, failed = [], []
        for d in rows[0]["detail"]:
            lim = d["limit"]
            lo, hi = (lim if isinstance(lim, list) else (None, lim))
            m = Measurement(name=f"{rid}[{d['what']}]", value=d["value"], unit=d["unit"],
                            passed=bool(d["passed"]), limit=limit_text(lo, hi), t_s=self.t_s,
                            requirement=rid)
            self.records.append(m)
            made.append(m)
            if not m.passed:
                failed.append(m)
        if failed:
            raise MeasurementFailed(f"requirement {rid} ({req.title}): "
                                    + "; ".join(m.line() for m in failed))
        return made

    def deadline_figures(self) -> dict:
        """Real time: the periods' wall time against the control period (s)."""
        d = np.array(self._deadline) if self._deadline else np.zeros(1)
        stats = self._plant.master.stats
        return {"period_s": self.cfg.period_s, "periods": len(self._deadline),
                "wall_max_s": float(d.max()), "wall_p99_s": float(np.percentile(d, 99)),
                "answers_missing": stats.missing, "answers_late": stats.late}


def _open_tap(out: Path, scen: Scenario | None, cfg: RunConfig):
    """The rerun tap writing out/telemetry.rrd (UsageError when it cannot be written)."""
    # deferred: the telemetry tap (rerun), only for a recorded test
    from finhil.tools.telemetry.tap import DEFAULT_FILE, TelemetryError, check_recording, open_tap

    try:
        check_recording(out / DEFAULT_FILE)
        return open_tap(SimpleNamespace(mode="save", url=None), out, scenario=scen,
                        period_s=cfg.period_s, length_m=cfg.vehicle.length,
                        commanded=cfg.outputs if scen is None else (),
                        vehicle_path=cfg.vehicle.path)
    except TelemetryError as exc:
        raise UsageError(str(exc)) from None


def _plain(o):
    """JSON for numpy scalars and enums in a summary."""
    if isinstance(o, np.generic):
        return o.item()
    return str(o)
