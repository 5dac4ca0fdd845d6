"""The tap's back end and the worker process that runs it: `TelemetryConfig` (everything the back
end needs, picklable), `Backend` (the model and the writer together: frames in, rerun out, in
whichever process), the pipe between the front end and the worker (length-prefixed pickles:
`_send_msg`, `_recv_msg`) and `worker_main`, the worker's loop, with its entry point
`python -m finhil.tools.telemetry.worker --worker` (started by `TelemetryTap`). It is a module of
its own so that the worker imports only what it runs: not the front end, not the viewers.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import os
import pickle
import signal
import struct
import sys
import time
import uuid
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from finhil.plant.dynamics import Plant
from finhil.plant.vehicle import load
from finhil.tools.telemetry import blueprint as lay
from finhil.tools.telemetry.frames import _MREC, parse_candump, unpack_all
from finhil.tools.telemetry.model import TelemetryModel
from finhil.tools.telemetry.writer import RerunWriter, _warn

APPLICATION_ID = "finhil"


@dataclass
class TelemetryConfig:
    """Everything the tap's back end needs (picklable: it goes to the worker process)."""

    path: Path
    viewer_url: str | None = None
    scenario: object | None = None
    period_s: float | None = None
    length_m: float = lay.DRAWING_LENGTH_M
    chunk_steps: int = 600
    flush_interval_s: float = 0.25
    recording_id: str = field(default_factory=lambda: str(uuid.uuid4()))
    recording_name: str | None = None
    commanded: tuple[str, ...] = ()  # outputs that set_commands will give (no scenario)
    vehicle_path: str | None = None  # the run's vehicle file: the wave loads of a sea run
    # rerun's footer: a manifest of every chunk, kept in memory until the file closes (it grows
    # with the run, ~1 kB a period measured); the worker writes none (TelemetryTap)
    write_footer: bool = True


def sea_loads_of(scenario, vehicle_path: str | None):
    """The plant's wave loads for the scenario's sea on the run's vehicle (`SeaTables`: the
    same components and hull strips the plant integrates), or None (calm, or no vehicle)."""
    env = getattr(scenario, "environment", None)
    if env is None or env.sea is None or vehicle_path is None:
        return None

    return Plant(load(vehicle_path), environment=env).sea


def sea_of(scenario):
    """The scenario's sea realized (`Environment.wave_field`: the plant's, from the same seed),
    or None (no scenario, no `[environment]`, or calm water)."""
    env = getattr(scenario, "environment", None)
    return env.wave_field() if env is not None and env.sea is not None else None


class Backend:
    """The model and the writer together: frames in, rerun out (in whichever process)."""

    def __init__(self, cfg: TelemetryConfig, warn: Callable[[str], None] = _warn) -> None:
        # deferred: rerun, a heavy optional dependency (the worker process's own)
        import rerun as rr

        self.cfg = cfg
        self.warnings: list[str] = []
        self._warned: set[str] = set()
        self._warn_out = warn
        self.model = TelemetryModel(period_s=cfg.period_s, scenario=cfg.scenario)
        if cfg.commanded and cfg.scenario is None:
            self.model.commanded = tuple(cfg.commanded)
        scen = cfg.scenario
        sea = sea_of(scen)
        bp = lay.blueprint(self.model.commanded,
                           getattr(scen, "duration_s", None) if scen is not None else None,
                           cfg.length_m, sea=sea is not None)
        file_rec = rr.RecordingStream(APPLICATION_ID, recording_id=cfg.recording_id)
        Path(cfg.path).parent.mkdir(parents=True, exist_ok=True)
        # without the footer (`write_footer`) the file is as valid, read by a scan; `rerun rrd
        # optimize` adds one afterwards
        file_rec.set_sinks(rr.FileSink(str(cfg.path), write_footer=cfg.write_footer),
                           default_blueprint=bp)
        streams = [file_rec]
        if cfg.viewer_url:
            try:
                v = rr.RecordingStream(APPLICATION_ID, recording_id=cfg.recording_id)
                v.connect_grpc(cfg.viewer_url, default_blueprint=bp)
                streams.append(v)
            except Exception as exc:
                self.warn(f"cannot stream to the viewer at {cfg.viewer_url} ({exc}); "
                          f"recording to {cfg.path} only")
        if cfg.recording_name:
            for s in streams:
                s.send_recording_name(cfg.recording_name)
        self.writer = RerunWriter(streams, commanded=self.model.commanded,
                                  length_m=cfg.length_m, warn=self.warn,
                                  period_s=self.model.period_s, sea=sea,
                                  sea_loads=sea_loads_of(scen, cfg.vehicle_path))
        self._last_write = time.monotonic()

    def warn(self, text: str) -> None:
        """Warn once per kind of trouble (its text up to the first parenthesis)."""
        key = text.split("(")[0]
        if key in self._warned:
            return
        self._warned.add(key)
        self.warnings.append(text)
        self._warn_out(text)

    def feed(self, msg, wall_s: float) -> None:
        """One frame."""
        self.model.feed(msg, wall_s)
        if self.model.finished:
            self._maybe_write()

    def feed_mavlink(self, record: bytes, in_order: bool = True) -> None:
        """One operator-link packet (a tlog record)."""
        self.model.feed_mavlink(record, in_order)

    def feed_packed(self, buf: bytes, link: bytes = b"") -> None:
        """A buffer of packed frames (`pack`) and the link records that came among them
        (`_MREC` + record each: the number of frames before it), in their order."""
        self._feed_interleaved(unpack_all(buf), link)

    def feed_candump(self, text: str, wall_s: float, link: bytes = b"") -> None:
        """A batch of candump lines (`finhil.bus.transport.CandumpLog`), all seen at `wall_s`,
        and the link records that came among them (`_MREC` + record each: the number of the
        batch's frames before it), in their order."""
        self._feed_interleaved(((rx, wall_s) for rx in parse_candump(text)), link)

    def _feed_interleaved(self, frames: Iterable, link: bytes) -> None:
        """Frames (rx, wall) and link records (`_MREC` + record each) in their order."""
        frames = iter(frames)
        done = 0
        i = 0
        while i < len(link):
            before, n, in_order = _MREC.unpack_from(link, i)
            i += _MREC.size
            for rx, wall in itertools.islice(frames, before - done):
                self.model.feed(rx, wall)
            done = max(done, before)
            self.model.feed_mavlink(bytes(link[i:i + n]), bool(in_order))
            i += n
        for rx, wall in frames:
            self.model.feed(rx, wall)
        self._maybe_write()

    def set_commands(self, t: float, values: Mapping[str, float]) -> None:
        self.model.set_commands(t, values)

    def add_event(self, t: float, level: str, text: str, wall_s: float = 0.0) -> None:
        self.model.add_event(t, level, text, wall_s)

    def _maybe_write(self) -> None:
        n = self.model.finished
        if n and (n >= self.cfg.chunk_steps
                  or time.monotonic() - self._last_write >= self.cfg.flush_interval_s):
            self.writer.write(*self.model.drain(), self.model.drain_link())
            # on disk, not in rerun's buffers (in-process; the worker syncs every batch)
            self.writer.flush()
            self._last_write = time.monotonic()

    def sync(self) -> None:
        """Every period finished so far written and flushed to the file now (the worker, after
        each batch of traffic, before it says so to the front end)."""
        self.writer.write(*self.model.drain(), self.model.drain_link())
        self.writer.flush()
        self._last_write = time.monotonic()

    def close(self) -> dict:
        """The last period, the rest of the rows, the file closed; returns the tap's stats."""
        self.model.finish()
        self.writer.write(*self.model.drain(), self.model.drain_link())
        self.writer.close()
        link = self.model.link
        return {"periods": self.model.periods_total, "rejected": dict(self.model.dec.rejected),
                "link": ({"commanded": sorted(link.schedule), **dict(link.counts)}
                         if link is not None else {}),
                "accepted": dict(self.model.dec.accepted),
                "late_answers": self.model.late_answers, "rows": dict(self.writer.rows_sent),
                "warnings": list(self.warnings)}


# rerun warns on stderr of every file without a footer, which the worker writes on purpose
QUIET_FOOTER = "re_log_encoding::rrd::file_sink=error"


def quiet_env(env: Mapping[str, str]) -> dict[str, str]:
    """The worker's environment: `env` with rerun's warning about the missing footer off."""
    out = dict(env)
    out["RUST_LOG"] = f"{env.get('RUST_LOG') or 'warn'},{QUIET_FOOTER}"
    return out


_LEN = struct.Struct("<I")


def _send_msg(stream: BinaryIO, obj: object) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_LEN.pack(len(data)) + data)


def _recv_msg(stream: BinaryIO) -> object:
    head = stream.read(_LEN.size)
    if len(head) < _LEN.size:
        return None
    (n,) = _LEN.unpack(head)
    data = stream.read(n)
    return pickle.loads(data) if len(data) == n else None


def worker_main(inp: BinaryIO | None = None, out: BinaryIO | None = None) -> int:
    """The worker process (`python -m finhil.tools.telemetry.worker --worker`): a pickled
    TelemetryConfig, then ("frames", bytes, link bytes) / ("candump", text, wall, link bytes) /
    ("commands", t, dict) messages on stdin
    until ("stop",) or EOF; the stats, pickled, on stdout. Only this process imports rerun."""
    inp = inp or sys.stdin.buffer
    if out is None:  # the worker process itself (not a test calling it in-process)
        # Ctrl-C and a SIGTERM to the process group reach it too: only the front end stops it,
        # through the pipe (or by closing it, however it ended), so the recording is always
        # closed, never cut by a signal (SIGKILL aside: what it acknowledged is on disk)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if out is None:  # keep fd 1 for the result; anything printed goes to stderr
        out = os.fdopen(os.dup(1), "wb")
        os.dup2(2, 1)
        with contextlib.suppress(OSError, AttributeError):
            os.nice(10)  # on a busy machine the run comes first; the worker catches up at stop
    cfg = _recv_msg(inp)
    try:
        be = Backend(cfg)
    except Exception as exc:  # the front end raises TelemetryError with this and stops us
        _send_msg(out, {"error": f"{type(exc).__name__}: {exc}"})
        out.flush()
        return 1
    # the collector as a session's loop has it (finhil.tools.session.session.lean_collector):
    # what the set-up made frozen out of its scans, the youngest generation collected less often
    gc.freeze()
    gc.set_threshold(50_000, 20, 100)
    _send_msg(out, {"ready": True})
    out.flush()
    error = None
    batches = 0  # of traffic, written and flushed: the front end waits for this word
    heard = True  # the front end is there to hear it
    while (msg := _recv_msg(inp)) is not None and msg[0] != "stop":
        try:
            if msg[0] == "candump":
                be.feed_candump(*msg[1:])
            elif msg[0] == "frames":
                be.feed_packed(*msg[1:])
            elif msg[0] == "commands":
                be.set_commands(msg[1], msg[2])
            elif msg[0] == "event":
                be.add_event(*msg[1:5])
            if msg[0] in ("candump", "frames"):
                be.sync()
        except Exception as exc:  # keep draining: the run must not notice
            if error is None:
                error = f"telemetry failed: {type(exc).__name__}: {exc}"
                be.warn(error)
        if msg[0] in ("candump", "frames"):
            batches += 1
            heard = heard and _say(out, ("ack", batches))
    try:
        stats = be.close()
    except Exception as exc:
        stats = {"error": f"telemetry could not close the recording: {exc}"}
    if error:
        stats["error"] = error
    _say(out, stats)
    return 0


def _say(out: BinaryIO, obj: object) -> bool:
    """A word to the front end; False when it is gone (killed: the recording still closes)."""
    try:
        _send_msg(out, obj)
        out.flush()
    except (BrokenPipeError, OSError, ValueError):
        return False
    return True


if __name__ == "__main__":
    if sys.argv[1:] == ["--worker"]:
        from finhil.tools.telemetry.worker import (
            worker_main as _main,  # the module's classes, not __main__'s
        )

        sys.exit(_main())
    sys.stderr.write(f"usage: python -m {__spec__.name} --worker (started by TelemetryTap)\n")
    sys.exit(2)
