"""The thesis's two controllers by name: which plant outputs each commands and in what units.

Light on purpose (no python-control): scenarios, the run configuration and the command line read
it without paying for the design bench. The output sets themselves are the plant's
(`plant.linearize.OUTPUTS`, the rows of its C matrices, thesis Table 2-3).
"""

from __future__ import annotations

from finhil.defaults import PSI_ZDOT, R_THETA
from finhil.plant.linearize import OUTPUTS

#: controller name → the key of its C matrix in `plant.linearize`
CONTROLLERS = {PSI_ZDOT: "psidot_zdot", R_THETA: "r_theta"}
#: controller name → the outputs it commands, in the compensator's order
CONTROLLER_OUTPUTS = {name: OUTPUTS[key] for name, key in CONTROLLERS.items()}
#: the SI unit of each output inside finhil (the scenario files' units are in their column names)
OUTPUT_UNITS = {"psidot": "rad/s", "zdot": "m/s", "r": "rad/s", "theta": "rad"}


def integral_unit(output: str) -> str:
    """The unit of an output's error integrated over time (rad/s → rad, rad → rad·s)."""
    unit = OUTPUT_UNITS[output]
    return unit.removesuffix("/s") if unit.endswith("/s") else f"{unit}·s"
