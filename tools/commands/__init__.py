"""The `finhil` commands: one module per subcommand, named for it, each with a `register(sub)`
that adds exactly that subcommand. `finhil.tools.cli` finds them here; nothing lists them by hand.
Modules whose names start with `_` hold what several commands share."""

from __future__ import annotations

import pkgutil


def names() -> list[str]:
    """The subcommands, in alphabetical order (one per module of this folder)."""
    return sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))
