"""Name-or-path lookup of the data files finhil ships (vehicles in plant/vehicles, scenarios in
scenarios/): one rule for both, so `--vehicle` and `--scenario` read the same way."""

from __future__ import annotations

from pathlib import Path


def shipped_file(name_or_path: str, folder: Path, kind: str, error: type[Exception]) -> Path:
    """`name_or_path` as an existing file: a path (it ends in .toml, names a folder or exists)
    or the name of a shipped `folder/NAME.toml`. Raises `error` naming what is missing and
    the shipped names."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or "/" in name_or_path or p.exists():
        if not p.is_file():
            raise error(f"{kind} file {name_or_path!r} does not exist")
        return p
    candidate = folder / f"{name_or_path}.toml"
    if not candidate.is_file():
        known = ", ".join(sorted(f.stem for f in folder.glob("*.toml")))
        raise error(f"unknown {kind} {name_or_path!r} (shipped: {known})")
    return candidate
