"""Image edits for the firmware tests: a changed copy resealed with a valid CRC (what a tool would
write), or left with the stale one (what a corrupted file looks like)."""

from __future__ import annotations

import copy
from collections.abc import Callable

from finhil.firmware_sim.image import seal

Edit = Callable[[dict], object]  # an in-place change to an image dict


def resealed(raw: dict, edit: Edit) -> dict:
    """A deep copy of `raw` with `edit` applied and a correct CRC: only the content is wrong."""
    r = copy.deepcopy(raw)
    r.pop("crc32")
    edit(r)
    return seal(r)


def edited(raw: dict, edit: Edit) -> dict:
    """A deep copy of `raw` with `edit` applied and the old CRC kept (edited, not re-sealed)."""
    r = copy.deepcopy(raw)
    edit(r)
    return r
