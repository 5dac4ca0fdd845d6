"""An image's generated C, from the generator that fits it: `codegen` for a single design,
`codegen_schedule` for a scheduled image (`finhil firmware codegen` writes either). Above both
generators, so that neither imports the other to choose."""

from __future__ import annotations

from pathlib import Path

from finhil.firmware_sim.image import Image
from finhil.tools.firmware import codegen, codegen_schedule


def generate(img: Image) -> dict[str, str]:
    """The header and source (name → text) of the image's step."""
    return (codegen_schedule if img.schedule is not None else codegen).generate(img)


def write(img: Image, out: Path) -> list[Path]:
    """Write the header and source into `out`; the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in generate(img).items():
        (out / name).write_text(text)
        paths.append(out / name)
    return paths
