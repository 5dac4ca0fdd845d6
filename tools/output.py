"""Printing helpers shared by the commands: strict JSON (never NaN) and matrix tables."""

from __future__ import annotations

import contextlib
import json
import sys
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


@contextlib.contextmanager
def output_folder(path: str | Path) -> Iterator[Path]:
    """A command's output folder: created (with its parents) when missing, and removed again —
    with the parents it created — when the command fails and leaves it empty, so that a failed
    run leaves no empty folder behind. A folder that existed is never removed."""
    path = Path(path)
    created = [p for p in (path, *path.parents) if not p.exists()]
    ensure_dir(path)
    try:
        yield path
    except BaseException:
        for p in created:  # deepest first
            try:
                p.rmdir()  # only if empty
            except OSError:
                break
        raise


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
