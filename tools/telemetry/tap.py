"""The telemetry tap (issue 9): listens passively to the CAN bus and the MAVLink operator link and
streams to rerun.

`TelemetryTap` is a python-can `Listener`. The plant node's time master hands it every frame of
the bus, sent or received, in bus order (`PlantNode(log=...)`; beside the candump `can.Logger`
through `FanOut`). The firmware's MAVLink endpoint hands it every packet in and out
(`MavlinkVehicle(monitor=tap.on_mavlink)`), or the tap follows the endpoint's tlog when the
firmware runs in another process (`follow_tlog`); `finhil.tools.telemetry.link` reads those. The tap
decodes the frames with its own `finhil.bus.codec.Decoder` (so it counts its own rejections), groups
them into control periods (`finhil.tools.telemetry.model`) and records every period in a rerun
recording (`finhil.tools.telemetry.writer` says what it holds).

Cost: decoding every frame in Python costs about a fifth of a lockstep run, more than the 10 %
the run may lose. So by default (`process=True`) a worker process
(`python -m finhil.tools.telemetry.worker --worker`, fed through a pipe) decodes and streams, in
columns (`rr.send_columns`) of up to `chunk_steps` periods, on another core. In a session the
tap follows the run's candump log (`finhil.bus.transport.CandumpLog`, `follow_log`): it takes
each batch of log lines the log writes anyway (`on_candump`) and costs the bus loop nothing per
frame; as a plain listener (`on_message_received`) it packs each frame into a buffer (~1 µs,
`finhil.tools.telemetry.frames`). `process=False` does the same work in the caller's process
(deterministic; tests, small runs).

What a kill loses: the worker writes and flushes every batch it gets and says so (`("ack", n)`
on its stdout); the tap hands over a batch and then waits until all but the last LAG_S worth
(`lag_batches`: one candump batch in lockstep) are written, so a run killed with -9 loses at
most those, the batch being handed over and what the log has not batched yet. The worker
ignores SIGINT and SIGTERM: only the front end ends it (through the pipe, or by closing it
however the front end ended), so the recording is closed whenever it can be. Its file has no
footer (rerun's chunk manifest would grow in memory with the run).

Sinks: `save` (the default: DIR/telemetry.rrd only), `spawn` (also a local viewer),
`connect [URL]` (also a running viewer), `serve` (also the web viewer on 127.0.0.1). The file is
always written, by its own recording stream: a viewer that is missing, cannot start (no display)
or goes away gets one warning and the run goes on (`finhil.tools.telemetry.viewers`).

This module is the front end a run talks to: `TelemetryTap`, `FanOut`, and before a run
`check_recording` and `open_tap` (from a parsed `--rerun`: `finhil.tools.telemetry.args`).
"""

from __future__ import annotations

import atexit
import contextlib
import importlib.metadata as md
import math
import os
import pickle
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from types import SimpleNamespace

import can

from finhil.bus.codec import database
from finhil.tools.errors import UsageError
from finhil.tools.processes import stop_process
from finhil.tools.telemetry import blueprint as lay
from finhil.tools.telemetry import worker
from finhil.tools.telemetry.args import SINKS
from finhil.tools.telemetry.frames import _MREC, _REC, pack
from finhil.tools.telemetry.link import TlogFollower
from finhil.tools.telemetry.viewers import (
    DEFAULT_CONNECT_URL,
    WebServer,
    port_open,
    spawn_viewer,
    start_web_server,
    url_host_port,
)
from finhil.tools.telemetry.worker import Backend, TelemetryConfig, _recv_msg, _send_msg
from finhil.tools.telemetry.writer import _warn

DEFAULT_FILE = "telemetry.rrd"
WORKER_START_S = 60.0  # the worker imports rerun and opens the file; it says "ready" or why not
START_ENV = "FINHIL_TAP_START_S"  # a longer wait where imports are slow (the tests' TCG VM)


def worker_start_s() -> float:
    """How long to wait for the worker's answer: WORKER_START_S, or $FINHIL_TAP_START_S."""
    text = os.environ.get(START_ENV)
    if text is None:
        return WORKER_START_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0 < value <= 86_400):
        raise TelemetryError(f"{START_ENV}={text!r}: must be a number of seconds in (0, 86400]")
    return value
# how far the recording on disk may lag the bus traffic the tap was handed, in wall time of the
# run's loop: the tap hands the worker one batch of traffic at a time (a candump batch, at
# most 0.25 s of the loop) and `lag_batches` of them may wait for the worker's word that they
# are written and flushed (`("ack", n)`); the next one waits for that word, so a kill loses
# at most those batches and the one being handed over, whatever the machine's load
LAG_S = 0.25


class TelemetryError(UsageError):
    """The recording asked for cannot be written: the one-line reason (a run stops before it
    starts, exit status 2), with the way out."""

    def __init__(self, reason: str) -> None:
        super().__init__(f"{reason}; `--rerun off` runs without a recording")
        self.reason = reason


class TelemetryTap(can.Listener):
    """The telemetry tap: a python-can Listener that records every frame of the bus to rerun.

    `path`: the .rrd file (always written); `sink`: save | spawn | connect | serve; `url`: the
    viewer for `connect` (default DEFAULT_CONNECT_URL); `scenario`: the command schedule (else
    call `set_commands`; name its outputs in `commanded` up front); `period_s`: the control
    period (default: the DBC's SYNC cycle time); `length_m`: the boat's length for the 3D drawing;
    `process`: decode and stream in a worker process (the default; see the module docstring);
    `keep_serving`: for `serve`, leave the web viewer up after `stop()` until `hold()` returns.
    Never raises into the bus loop: trouble is a warning (`warnings`), once.
    """

    def __init__(self, path: str | Path, *, sink: str = "save", url: str | None = None,
                 scenario=None, commanded: tuple[str, ...] = (), period_s: float | None = None,
                 length_m: float = lay.DRAWING_LENGTH_M, process: bool = True,
                 chunk_steps: int = 600, flush_interval_s: float = 0.25,
                 recording_name: str | None = None, keep_serving: bool = False,
                 vehicle_path: str | None = None,
                 warn: Callable[[str], None] = _warn) -> None:
        if sink not in SINKS:
            raise ValueError(f"telemetry sink must be one of {', '.join(SINKS)}, not {sink!r}")
        self.path = Path(path)
        self.sink = sink
        self.warnings: list[str] = []
        self._warn_out = warn
        self.server: WebServer | None = None
        self.keep_serving = keep_serving
        self.stats: dict = {}
        self._stopped = False
        self._dead = False
        self.viewer_url = self._open_viewer(sink, url)
        self.cfg = TelemetryConfig(self.path, self.viewer_url, scenario, period_s, length_m,
                                   chunk_steps, flush_interval_s, recording_name=recording_name,
                                   commanded=tuple(commanded), vehicle_path=vehicle_path)
        self._sync_id = database().get_message_by_name("SYNC").frame_id
        self._lock = threading.Lock()  # the bus loop and the link may call from two threads
        self._buf = bytearray()
        self._link = bytearray()  # operator-link records among the frames (`_MREC` + record)
        self._followers: list[TlogFollower] = []
        self._log = None  # the candump log this tap follows (`follow_log`), if any
        self._log_base = 0  # frames of that log already taken
        self._syncs = 0
        self._last_ship = time.monotonic()
        self._proc: subprocess.Popen | None = None
        self._backend: Backend | None = None
        self._handed = 0  # batches of traffic handed to the worker
        self._acked = 0  # of them, written and flushed to the file (the worker's word)
        self._result: dict | None = None  # the worker's last word: its stats
        self._room = threading.Condition()
        try:
            if process:
                self._start_worker()
            else:
                try:
                    self._backend = Backend(self.cfg, warn=self._warn)
                except Exception as exc:
                    raise TelemetryError(f"{type(exc).__name__}: {exc}") from None
        except TelemetryError as exc:
            if self.server is not None:
                self.server.stop()
            raise TelemetryError(f"the recording {self.path} cannot be written ({exc.reason})"
                                 ) from None
        atexit.register(self._atexit)

    # -------------------------------------------------------------------- sinks
    def _warn(self, text: str) -> None:
        if text not in self.warnings:
            self.warnings.append(text)
            self._warn_out(text)

    def _open_viewer(self, sink: str, url: str | None) -> str | None:
        """The gRPC URL of the viewer to stream to besides the file, or None (warned)."""
        if sink == "save":
            return None
        if sink == "connect":
            url = url or DEFAULT_CONNECT_URL
            host, port = url_host_port(url)
            if not port_open(host, port):
                self._warn(f"no viewer listening at {url}; recording to {self.path} only")
                return None
            return url
        if sink == "spawn":
            got, why = spawn_viewer()
            if got is None:
                self._warn(f"{why}; recording to {self.path} only (open it later with "
                           f"`finhil view {self.path.parent}`)")
            return got
        self.server = start_web_server()
        if self.server is None:
            self._warn(f"the web viewer could not start; recording to {self.path} only")
            return None
        sys.stderr.write(f"finhil telemetry: web viewer at {self.server.viewer_url}\n")
        return self.server.grpc_url

    def _start_worker(self) -> None:
        """The worker: `python -m finhil.tools.telemetry.worker --worker`, fed through a pipe by
        a thread (the bus loop never waits for the pipe)."""
        wait_s = worker_start_s()
        self.cfg.write_footer = False  # flat memory however long the run (see the worker)
        self._proc = subprocess.Popen([sys.executable, "-m", worker.__name__, "--worker"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      env=worker.quiet_env(os.environ))
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._queue.put(self.cfg)
        self._feeder = threading.Thread(target=self._feed_worker, name="finhil-telemetry-feed",
                                        daemon=True)
        self._feeder.start()
        answer: list = []
        reader = threading.Thread(target=lambda: answer.append(_recv_msg(self._proc.stdout)),
                                  daemon=True)
        reader.start()
        reader.join(wait_s)
        waited_out = reader.is_alive()  # before the stop below ends the reader with EOF
        got = answer[0] if answer else None
        if isinstance(got, dict) and got.get("ready"):
            self._reader = threading.Thread(target=self._hear_worker, daemon=True,
                                            name="finhil-telemetry-acks")
            self._reader.start()
            return
        self._queue.put(None)
        stop_process(self._proc)
        if waited_out:
            raise TelemetryError(f"the telemetry worker did not start in {wait_s:g} s "
                                 f"(${START_ENV} waits longer)")
        if isinstance(got, dict) and "error" in got:
            raise TelemetryError(got["error"])
        raise TelemetryError(f"the telemetry worker exited with status {self._proc.returncode}")

    def _feed_worker(self) -> None:
        stdin = self._proc.stdin
        while True:
            item = self._queue.get()
            if item is None:
                break
            if self._dead:
                continue
            try:
                _send_msg(stdin, item)
                stdin.flush()  # the batch is the worker's now (a batch is ~0.25 s of the loop)
            except (BrokenPipeError, OSError, ValueError):
                self._gone()
        with contextlib.suppress(OSError, ValueError):
            stdin.close()

    def _hear_worker(self) -> None:
        """The worker's words after "ready": ("ack", n) each time the first n batches are
        written and flushed, then its stats; EOF without them: it is gone."""
        stdout = self._proc.stdout
        while True:
            try:
                got = _recv_msg(stdout)
            except (OSError, ValueError, EOFError, pickle.UnpicklingError):
                got = None
            if isinstance(got, tuple) and got and got[0] == "ack":
                with self._room:
                    self._acked = max(self._acked, int(got[1]))
                    self._room.notify_all()
                continue
            if isinstance(got, dict):
                self._result = got
            break
        if self._result is None and not self._stopped:
            self._gone()
        with self._room:
            self._room.notify_all()

    def _gone(self) -> None:
        if not self._dead:
            self._dead = True
            self._warn("the telemetry worker is gone; the run goes on without telemetry")
        with self._room:
            self._room.notify_all()

    def lag_batches(self) -> int:
        """Batches handed over that may wait for the worker's word: LAG_S of the loop (a
        lockstep run's candump batches are 0.25 s each: one; a real-time run's, one a period)."""
        every = self._log.max_delay_s if self._log is not None else self.cfg.flush_interval_s / 2
        return max(1, round(LAG_S / max(every, self.cfg.period_s or 0.0, 1e-3)))

    def _put(self, item: tuple) -> None:
        """Hand a batch of traffic to the worker, then wait until every batch but the last
        `lag_batches()` is written and flushed (so a kill loses at most those and this one)."""
        self._queue.put(item)
        with self._room:
            self._handed += 1
            want = self._handed - self.lag_batches()
            while (self._acked < want and not self._dead and self._reader.is_alive()):
                self._room.wait(1.0)

    def written(self) -> int:
        """Batches of traffic the worker has written and flushed to the file so far."""
        return self._acked

    # -------------------------------------------------------------------- listener
    def on_message_received(self, msg: can.Message) -> None:
        """One frame of the bus (sent or received), in bus order."""
        try:
            with self._lock:
                if self._stopped:
                    return
                if self._backend is not None:
                    self._backend.feed(msg, time.time())
                    return
                self._buf += pack(msg, time.time())
                if msg.arbitration_id == self._sync_id:
                    # to the worker every half flush interval of wall time (a lockstep run's
                    # thousand periods a second or a real-time run's ten alike), or 64 KiB
                    now = time.monotonic()
                    if len(self._buf) > 65536 or now - self._last_ship >= (
                            self.cfg.flush_interval_s / 2):
                        self._ship(now)
        except Exception as exc:  # never into the bus loop
            self._warn(f"telemetry dropped a frame ({type(exc).__name__}: {exc})")

    def on_mavlink(self, record: bytes, in_order: bool = True) -> None:
        """One packet of the operator link, in or out, as a tlog record (8-byte big-endian µs
        + the packet): `MavlinkVehicle(monitor=tap.on_mavlink)` hands over every one, in its
        order with the bus frames in cooperative lockstep; in real time (the firmware in its own
        thread may poll before the tap has seen the SYNC) and from a followed tlog
        (`follow_tlog`) they are not: `in_order=False`, and their time is SYSTEM_TIME's."""
        try:
            with self._lock:
                if self._stopped:
                    return
                if self._log is not None:  # its place among the log's frames
                    self._link += _MREC.pack(self._log.frames - self._log_base, len(record),
                                             in_order)
                    self._link += record
                    return
                if self._backend is not None:
                    self._backend.feed_mavlink(bytes(record), in_order)
                    return
                self._link += _MREC.pack(len(self._buf) // _REC.size, len(record), in_order)
                self._link += record
        except Exception as exc:  # never into the link's loop
            self._warn(f"telemetry dropped a link packet ({type(exc).__name__}: {exc})")

    def follow_log(self, log) -> None:
        """Take the frames from a candump log's batches (`finhil.bus.transport.CandumpLog`
        calls this for its followers) instead of one call per frame."""
        self._log = log
        self._log_base = log.frames

    def on_candump(self, text: str, frames: int) -> None:
        """A batch of the followed log: `frames` candump lines, in bus order, with the
        operator-link packets that came among them."""
        try:
            with self._lock:
                if self._stopped:
                    return
                link, self._link = bytes(self._link), bytearray()
                self._log_base += frames
                if self._backend is not None:
                    self._backend.feed_candump(text, time.time(), link)
                    return
                item = ("candump", text, time.time(), link)
            if not self._dead:
                self._put(item)  # outside the lock: it may wait for the worker
        except Exception as exc:  # never into the bus loop
            self._warn(f"telemetry dropped frames ({type(exc).__name__}: {exc})")

    def monitor(self, *, in_order: bool) -> Callable[[bytes], None]:
        """`on_mavlink` for one source of link packets: the vehicle's monitor (in order in
        cooperative lockstep, not in real time) or a followed tlog (never)."""
        return self.on_mavlink if in_order else lambda record: self.on_mavlink(record, False)

    def follow_tlog(self, path: str | Path) -> None:
        """Listen to an operator link in another process through the tlog it appends to."""
        self._followers.append(TlogFollower(path, self.monitor(in_order=False)))

    def _ship(self, now: float) -> None:
        if (self._buf or self._link) and not self._dead:
            self._put(("frames", bytes(self._buf), bytes(self._link)))
        self._buf = bytearray()
        self._link = bytearray()
        self._syncs = 0
        self._last_ship = now

    def set_commands(self, t: float, values: Mapping[str, float]) -> None:
        """Operator commands (SI, by output: psidot, zdot, r, theta) in effect from sim time t
        (the bus does not carry them)."""
        if self._log is not None and not self._stopped:
            self._log.write_batch()  # the followed log hands its waiting frames over first
        with self._lock:
            if self._stopped:
                return
            if self._backend is not None:
                self._backend.set_commands(t, values)
                return
            self._ship(time.monotonic())  # keep the order: the frames so far, then the command
            if not self._dead:
                self._queue.put(("commands", float(t), dict(values)))

    def note_event(self, t: float, level: str, text: str) -> None:
        """An event at sim time t that the bus does not carry (a fault on purpose), for the
        recording's event log (level: INFO, WARN, ERROR)."""
        if self._log is not None and not self._stopped:
            self._log.write_batch()  # the followed log hands its waiting frames over first
        with self._lock:
            if self._stopped:
                return
            if self._backend is not None:
                self._backend.add_event(t, level, text, time.time())
                return
            self._ship(time.monotonic())
            if not self._dead:
                self._queue.put(("event", float(t), str(level), str(text), time.time()))

    def on_error(self, exc: Exception) -> None:
        """python-can Listener API: a bus error is a warning here."""
        self._warn(f"bus error seen by the telemetry tap ({exc})")

    def stop(self, timeout_s: float = 300.0) -> dict:
        """Finish the recording (every period seen is written, the file closed); returns the
        tap's counters (periods, rejected, accepted, rows per entity, warnings). Idempotent."""
        if self._stopped:
            return self.stats
        for f in self._followers:
            f.stop()  # what the other process wrote last, before the recording closes
        with self._lock:  # a frame or packet being fed right now finishes first
            self._stopped = True
        if self._backend is not None:
            try:
                with self._lock:
                    self.stats = self._backend.close()
            except Exception as exc:
                self.stats = {"error": f"telemetry could not close the recording: {exc}"}
        elif self._proc is not None:
            with self._lock:
                self._ship(time.monotonic())
            self._queue.put(("stop",))
            self._queue.put(None)
            self._feeder.join(timeout_s)
            try:
                self._proc.wait(timeout_s)
                self._reader.join(timeout_s)
                got = self._result
                self.stats = got if isinstance(got, dict) else {
                    "error": f"the telemetry worker ended with status {self._proc.returncode} "
                             "and no result"}
            except subprocess.TimeoutExpired:
                stop_process(self._proc)
                self.stats = {"error": f"the telemetry worker did not finish in {timeout_s:g} s"}
            with contextlib.suppress(OSError):
                self._proc.stdout.close()
        for w in self.stats.get("warnings", []):
            if w not in self.warnings:
                self.warnings.append(w)  # the worker printed it already
        if "error" in self.stats:
            self._warn(self.stats["error"])
        if self.server is not None and not self.keep_serving:
            self.server.stop()
        return self.stats

    def hold(self) -> None:
        """For `serve` with keep_serving: keep the web viewer up until Ctrl-C, then stop it."""
        if self.server is None or self.server.proc.poll() is not None:
            return
        sys.stderr.write(f"finhil telemetry: serving the recording at {self.server.viewer_url}"
                         " — Ctrl-C to stop\n")
        try:
            self.server.proc.wait()
        except KeyboardInterrupt:
            pass
        finally:
            self.server.stop()

    def _atexit(self) -> None:
        if not self._stopped:
            with contextlib.suppress(Exception):
                self.stop(timeout_s=30.0)
        if self.server is not None:
            self.server.stop()


class FanOut(can.Listener):
    """Several listeners as one (e.g. the candump `can.Logger` and the telemetry tap): each frame
    goes to every listener in order; `stop` stops them all; `hold` holds the ones that hold."""

    def __init__(self, *listeners) -> None:
        self.listeners = list(listeners)

    def on_message_received(self, msg: can.Message) -> None:
        for lst in self.listeners:
            lst.on_message_received(msg)

    def stop(self) -> None:
        for lst in self.listeners:
            lst.stop()

    def hold(self) -> None:
        for lst in self.listeners:
            if hasattr(lst, "hold"):
                lst.hold()


def _tested_rerun() -> str:
    """The rerun-sdk range finhil is tested with (its own requirement, read from the install)."""
    with contextlib.suppress(md.PackageNotFoundError, TypeError):
        for req in md.requires("finhil") or []:
            if req.replace("_", "-").startswith("rerun-sdk"):
                return req.split(";")[0].strip()
    return "rerun-sdk (see pyproject.toml)"


def check_recording(path: Path) -> None:
    """Before a run: can finhil write its recording at `path` with the rerun-sdk installed here?
    Raises TelemetryError with the reason (rerun missing, an API this version lacks, a path that
    cannot be written), so that a run that would lose its recording does not start."""
    try:
        # deferred: rerun, a heavy optional dependency, only when a recording is made
        import rerun
    except ImportError as exc:
        raise TelemetryError(f"rerun-sdk is not importable ({exc}); finhil needs "
                             f"{_tested_rerun()}") from None
    try:
        lay.blueprint(("psidot", "zdot"), 1.0)
    except Exception as exc:
        raise TelemetryError(
            f"rerun-sdk {getattr(rerun, '__version__', '?')} cannot build finhil's recording "
            f"layout ({type(exc).__name__}: {exc}); finhil is tested with {_tested_rerun()}"
        ) from None
    path = Path(path)
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise TelemetryError(f"cannot write {path} ({exc.strerror})") from None
    if not existed:
        path.unlink()


def open_tap(spec: SimpleNamespace, out: Path, *, scenario=None, period_s: float | None = None,
             length_m: float = lay.DRAWING_LENGTH_M, keep_serving: bool = False,
             commanded: tuple[str, ...] = (),
             vehicle_path: str | None = None) -> TelemetryTap | None:
    """The tap for a run folder from a parsed `--rerun` (mode, url), None for `off`;
    `commanded`: the outputs the operator commands when there is no scenario (the link reports
    their values); `vehicle_path`: the run's vehicle file (a run in waves records the wave
    loads on it). Raises TelemetryError when the recording cannot be written."""
    if spec.mode == "off":
        return None
    name = None
    if scenario is not None:
        name = f"{getattr(scenario, 'name', 'run')} ({getattr(scenario, 'controller', '')})"
    return TelemetryTap(Path(out) / DEFAULT_FILE, sink=spec.mode, url=spec.url,
                        scenario=scenario, commanded=commanded, period_s=period_s,
                        length_m=length_m, recording_name=name, keep_serving=keep_serving,
                        vehicle_path=vehicle_path)


__all__ = ["DEFAULT_FILE", "FanOut", "TelemetryError", "TelemetryTap", "check_recording",
           "open_tap"]
