"""Printing helpers shared by the commands: strict JSON (never NaN) and matrix tables."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence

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
    from pathlib import Path

    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create the output folder {path}: {exc.strerror}") from None


def fmt_matrix(M: np.ndarray, row_names: Sequence[str]) -> str:
    """A matrix as aligned rows in engineering notation, each row labelled."""
    lines = []
    for name, row in zip(row_names, np.atleast_2d(M), strict=True):
        lines.append(f"  {name:<7}" + " ".join(f"{v:+.5e}" for v in row))
    return "\n".join(lines)
