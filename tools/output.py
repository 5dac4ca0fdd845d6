"""Printing helpers shared by the commands: strict JSON (never NaN) and matrix tables."""

from __future__ import annotations

import contextlib
import fcntl
import fnmatch
import json
import os
import secrets
import shutil
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from finhil.tools.errors import UsageError


def emit_json(obj: object) -> None:
    """Write obj as JSON on stdout; a non-finite number is a bug we refuse to print."""
    try:
        text = json.dumps(obj, indent=2, allow_nan=False)
    except ValueError as exc:
        raise UsageError(f"result contains a non-finite number ({exc})") from None
    sys.stdout.write(text + "\n")


def json_safe(x):
    """JSON-ready copy: non-finite floats become None (JSON has no inf or NaN), numpy scalars
    become Python numbers, containers are copied."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def ensure_dir(path) -> None:
    """Create an output folder (and parents), or a one-line UsageError saying why not."""
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create the output folder {path}: {exc.strerror}") from None


LOCK_NAME = ".finhil.lock"  # held by the command writing into a folder, removed when it ends
STAGING = ".finhil-staging-"  # a staged run beside its folder: .<folder>.finhil-staging-<hex>


def _new_file(path: Path) -> Path:
    """A new empty file beside `path` with a name of its own, created with the umask's mode (a
    temporary from tempfile.mkstemp is 0600, and os.replace keeps that mode on the result)."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            return tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {path}")  # pragma: no cover


def check_file_target(path: str | Path) -> None:
    """Before the work: a file output whose folder is missing, or that is a folder itself, is
    a one-line UsageError (not discovered after the work, nor a half-written file)."""
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"cannot write {p}: it is a folder")
    if not Path(os.path.abspath(p)).parent.is_dir():
        raise UsageError(f"cannot write {p}: no folder {p.parent}")


@contextlib.contextmanager
def staged_files(*targets: str | Path) -> Iterator[list[Path]]:
    """Temporary files beside `targets` (same folder, so the same filesystem), renamed over
    them together when the block ends, removed when it fails: the files appear whole, all of
    them or none. A folder that cannot hold them is a one-line UsageError."""
    paths = [Path(t) for t in targets]
    temps: list[Path] = []
    try:
        for t in paths:
            try:
                temps.append(_new_file(t))
            except OSError as exc:
                raise UsageError(f"cannot write {t}: {exc.strerror}") from None
        yield temps
        for tmp, t in zip(temps, paths, strict=True):
            os.replace(tmp, t)
    finally:
        for tmp in temps:
            with contextlib.suppress(OSError):
                tmp.unlink()


def write_atomic(path: str | Path, text: str) -> None:
    """Write a file whole or not at all: to a temporary name beside it, then renamed over it
    (a reader or a crash never sees half a summary, image or design); its mode follows the
    umask, as every other output's does."""
    with staged_files(path) as (tmp,), open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())


class Staged:
    """A command's output folder while the command runs: `path` is where it writes — a staging
    folder beside the target until `commit()`, the target itself after. See `staged_output`."""

    def __init__(self, target: Path, owned: Sequence[str], staging: Path | None) -> None:
        self.target = target
        self.owned = tuple(owned)
        self.staging = staging
        self.committed = staging is None
        self.kept = staging is None  # a folder written in place is never cleared
        self.created_target = not target.exists()
        self.path = target if staging is None else staging

    def final(self, path: str | Path) -> Path:
        """Where a path written under the staging folder is once committed (others unchanged)."""
        path = Path(path)
        if self.staging is not None and path.is_relative_to(self.staging):
            return self.target / path.relative_to(self.staging)
        return path

    def commit(self) -> None:
        """Put what is staged into the target: the target's own names (the files this command
        writes) cleared first, then every staged entry renamed in; from here on the command
        writes into the target itself (a recording that a signal must not take away)."""
        if self.committed:
            return
        assert self.staging is not None
        if self.created_target:
            try:  # the lock file moves with it, still held
                os.rename(self.staging, self.target)
            except OSError as exc:
                raise UsageError(f"cannot make {self.target}: {exc.strerror} (another command "
                                 "made it meanwhile?)") from None
        else:
            for entry in owned_entries(self.target, self.owned):
                _remove(entry)
            for entry in self.staging.iterdir():
                if entry.name != LOCK_NAME:
                    os.replace(entry, self.target / entry.name)
            shutil.rmtree(self.staging, ignore_errors=True)
        self.committed = True
        self.path = self.target

    def keep(self) -> None:
        """From here on a failure leaves what the target holds (kept work, e.g. a campaign's
        finished cases, which --resume continues)."""
        self.commit()
        self.kept = True

    def _abandon(self, stopped: bool) -> None:
        """A failure: remove what this command made. A stop (Ctrl-C, SIGTERM) after the commit
        keeps what was recorded; before it, nothing was."""
        if not self.committed:
            assert self.staging is not None
            shutil.rmtree(self.staging, ignore_errors=True)
            return
        if stopped or self.kept:
            return
        for entry in owned_entries(self.target, self.owned):  # this run's: cleared at commit
            _remove(entry)


def owned_entries(folder: Path, owned: Sequence[str]) -> list[Path]:
    """The entries of `folder` that a command owns: named in `owned` (names or fnmatch
    patterns such as "fig_*.png"; a trailing "/" marks a folder)."""
    pats = [n.rstrip("/") for n in owned]
    return [e for e in sorted(folder.iterdir()) if e.name not in (LOCK_NAME,)
            and any(fnmatch.fnmatchcase(e.name, p) for p in pats)]


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def _check_target(target: Path, owned: Sequence[str]) -> None:
    """A target that is a file, or holds a file where the command writes a folder (or a folder
    where it writes a file), is refused before anything is made."""
    if target.exists() and not target.is_dir():
        raise UsageError(f"cannot write into {target}: it is a file, not a folder")
    for name in owned:
        p = target / name.rstrip("/")
        if name.endswith("/") and p.exists() and not p.is_dir():
            raise UsageError(f"cannot write {p}: a file is in the way of the folder")
        if not name.endswith("/") and p.is_dir():
            raise UsageError(f"cannot write {p}: a folder is in the way")


def _lock(folder: Path, shown: Path):
    try:
        lock = open(folder / LOCK_NAME, "a+")  # noqa: SIM115 — closed by _release
    except OSError as exc:
        raise UsageError(f"cannot write into {shown}: {exc.strerror}") from None
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        lock.close()
        raise UsageError(f"{shown} is in use by another finhil command; wait for it or choose "
                         "another --out") from None
    return lock


def _staging_folder(target: Path) -> Path:
    """A new folder beside the target (same filesystem: committed by rename), mode by umask."""
    parent = Path(os.path.abspath(target)).parent
    for _ in range(100):
        p = parent / f".{Path(os.path.abspath(target)).name}{STAGING}{secrets.token_hex(6)}"
        try:
            p.mkdir(0o777)
            return p
        except FileExistsError:
            continue
        except OSError as exc:
            raise UsageError(f"cannot create the output folder {target}: {exc.strerror}") from None
    raise FileExistsError(f"no free staging name beside {target}")  # pragma: no cover


@contextlib.contextmanager
def staged_output(path: str | Path, owned: Sequence[str], *,
                  in_place: bool = False) -> Iterator[Staged]:
    """A command's output folder, made only if the command succeeds (issue 28 §3).

    The command writes into `Staged.path`: a staging folder beside the target, on the same
    filesystem, renamed into place by `commit()` — at the end, or earlier where the command
    starts recording live (`finhil run` commits once its image and configuration are valid,
    before the session starts, so that a signal keeps what was recorded). `owned` names the
    entries the command writes (a trailing "/" for a folder it owns whole): a reused folder is
    cleared of exactly those at the commit and its other files are left alone, so the folder
    then holds this run's files and no earlier run's. A failure (an Exception) removes what this
    run made — the staging folder before the commit, the owned entries after it — and the
    folders it created; a stop (KeyboardInterrupt: Ctrl-C, and SIGTERM as `finhil` raises it)
    after the commit keeps them. The target is locked while the command runs (a second finhil
    command writing into it is refused in one line). `in_place`: no staging, the target is
    written as it is (a campaign resumed: its folder is the campaign's store)."""
    target = Path(path)
    _check_target(target, owned)
    here = Path(os.path.abspath(target))
    existed = target.exists()
    created = [p for p in here.parents if not p.exists()]
    ensure_dir(here.parent)
    lock = staging = st = None
    on_target = existed or in_place
    try:
        if in_place:
            ensure_dir(target)
        if on_target:
            lock = _lock(target, target)
        if not in_place:
            staging = _staging_folder(target)
            if lock is None:
                lock = _lock(staging, target)
        st = Staged(target, owned, staging)
        try:
            yield st
            st.commit()
        except BaseException as exc:
            st._abandon(stopped=not isinstance(exc, Exception))
            raise
    except BaseException:
        if lock is not None:
            held_in_target = on_target or (st is not None and st.committed)
            _release(lock, target / LOCK_NAME if held_in_target else Path(lock.name))
            lock = None
        _remove_empty(created if existed else [here, *created])
        raise
    finally:
        if lock is not None:
            _release(lock, target / LOCK_NAME)


def _release(lock, lock_path: Path) -> None:
    with contextlib.suppress(OSError):
        lock_path.unlink()
    lock.close()


def _remove_empty(created: list[Path]) -> None:
    for p in created:  # deepest first
        try:
            p.rmdir()  # only if empty
        except FileNotFoundError:
            continue
        except OSError:
            break


def files_written(folder: Path, names: Sequence[str]) -> list[Path]:
    """The files among `names` (relative to `folder`) that exist and are not empty: what a
    command may say it wrote."""
    found = [folder / n for n in names]
    return [p for p in found if p.is_file() and p.stat().st_size > 0]


def fmt_matrix(M: np.ndarray, row_names: Sequence[str]) -> str:
    """A matrix as aligned rows in engineering notation, each row labelled."""
    lines = []
    for name, row in zip(row_names, np.atleast_2d(M), strict=True):
        lines.append(f"  {name:<7}" + " ".join(f"{v:+.5e}" for v in row))
    return "\n".join(lines)


def _terminal_size() -> tuple[int, int]:
    """The terminal's columns and rows (one that does not say, e.g. a fresh pty: 80 × 24;
    tqdm draws nothing in a terminal of 0 rows)."""
    try:
        size = os.get_terminal_size(sys.stderr.fileno())
        return size.columns or 80, size.lines or 24
    except (OSError, ValueError, AttributeError):
        return 80, 24


class Progress:
    """Long work shown on a terminal (issue 28 §7): a line per step on stderr, and a tqdm bar
    for work that counts (a run's simulated time); nothing at all when stderr is not a
    terminal or the command prints JSON."""

    def __init__(self, command: str, enabled: bool) -> None:
        self.command = command
        self.enabled = enabled

    @classmethod
    def of(cls, command: str, args: object = None) -> Progress:
        """On for a terminal's stderr, unless the command's `--json` was given."""
        return cls(command, not getattr(args, "json", False) and sys.stderr.isatty())

    def __call__(self, text: str) -> None:
        """Say that a step starts (what and why it takes time)."""
        if self.enabled:
            sys.stderr.write(f"finhil {self.command}: {text}\n")
            sys.stderr.flush()

    @contextlib.contextmanager
    def watch(self, total: float, read: Callable[[], float], unit: str,
              desc: str) -> Iterator[None]:
        """A bar of `read()` out of `total` while the block runs, sampled by a thread of its own
        a few times a second (the work itself is not touched, so it runs as it would); drawn
        from the first progress on, so that the lines of the steps before it (a firmware
        build, a boot) stay whole."""
        if not self.enabled:
            yield
            return

        done = threading.Event()
        bars: list = []

        def sample() -> None:
            while not done.wait(0.25):
                n = min(total, read())
                if not bars and n <= 0:
                    continue
                if not bars:
                    cols, rows = _terminal_size()
                    bars.append(tqdm(
                        total=total, unit=unit, desc=f"finhil {self.command}: {desc}",
                        file=sys.stderr, ncols=cols, nrows=rows, leave=False,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} "
                                   "{unit} [{elapsed}<{remaining}]"))
                bars[0].n = n
                bars[0].refresh()

        th = threading.Thread(target=sample, name="finhil-progress", daemon=True)
        th.start()
        try:
            yield
        finally:
            done.set()
            th.join()
            for bar in bars:
                bar.close()
