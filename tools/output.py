"""Printing helpers shared by the commands: strict JSON (never NaN) and matrix tables."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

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


def write_atomic(path: str | Path, text: str) -> None:
    """Write a file whole or not at all: to a temporary name beside it, then renamed over it
    (a reader or a crash never sees half a summary, image or design)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def output_folder(path: str | Path) -> Iterator[Path]:
    """A command's output folder: created (with its parents) when missing, held with a lock
    (another finhil command writing into it is refused in one line, not interleaved), and
    removed again — with the parents it created — when the command fails and leaves it empty,
    so that a failed run leaves no empty folder behind. A folder that existed is never removed."""
    path = Path(path)
    created = [p for p in (path, *path.parents) if not p.exists()]
    ensure_dir(path)
    lock_path = path / LOCK_NAME
    try:
        lock = open(lock_path, "a+")  # noqa: SIM115 — closed below
    except OSError as exc:
        _remove_empty(created)
        raise UsageError(f"cannot write into {path}: {exc.strerror}") from None
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        lock.close()
        raise UsageError(f"{path} is in use by another finhil command; wait for it or choose "
                         "another --out") from None
    try:
        yield path
    except BaseException:
        _release(lock, lock_path)
        _remove_empty(created)
        raise
    _release(lock, lock_path)


def _release(lock, lock_path: Path) -> None:
    with contextlib.suppress(OSError):
        lock_path.unlink()
    lock.close()


def _remove_empty(created: list[Path]) -> None:
    for p in created:  # deepest first
        try:
            p.rmdir()  # only if empty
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
