"""The bench's defaults in one registry (as python-control's `config.defaults`): what a run,
a design or a build takes when the user names nothing, each with what it is and its unit.

A core as low as `finhil.datafiles`: it imports nothing of finhil, so `plant/`, `firmware_sim/`,
`bus/` and `tools/` all read their defaults here and none restates one. The controllers' names
live here too (`PSI_ZDOT`, `R_THETA`): code compares and indexes by these constants, only data
files (scenarios, TOML) and command-line help spell the words. Wire facts (the CAN bit rate, the
frames, ranges and value tables) are not defaults: they are the DBC's (`finhil.bus.wire`).
"""

from __future__ import annotations

from dataclasses import dataclass

#: the thesis's two controllers (DESIGN.md: the ψ̇–ż controller commands heading rate and depth
#: rate, thesis eqs. 2-13, 2-14; the r–θ controller yaw rate and pitch)
PSI_ZDOT = "psi-zdot"
R_THETA = "r-theta"
CONTROLLER_NAMES = (PSI_ZDOT, R_THETA)

CONTROLLER = PSI_ZDOT
VEHICLE = "thesis-30kt"
RATE_HZ = 10
# the fastest build: the l1 bounds' impulse responses (slowest pole ~0.01 rad/s) must decay
# within their 200,000 periods, and a lockstep run at 200 Hz still takes minutes per hour
MAX_RATE_HZ = 200
SCENARIO = {PSI_ZDOT: "appendix-c", R_THETA: "table-5-1"}
REQUIREMENTS = "thesis"
BUS = "virtual:finhil"


@dataclass(frozen=True)
class Default:
    """One default: its value, its unit ("" for a name) and what it is."""

    value: object
    unit: str
    what: str


#: name → Default: the registry a user reads (`finhil.defaults.defaults`) and tests check
defaults: dict[str, Default] = {
    "controller": Default(CONTROLLER, "", "the controller designed, built and run when none is "
                                          f"named (one of {', '.join(CONTROLLER_NAMES)})"),
    "vehicle": Default(VEHICLE, "", "the shipped vehicle file (plant/vehicles/NAME.toml) when "
                                    "none is named; its design speed is the default speed"),
    "rate_hz": Default(RATE_HZ, "Hz", "the firmware's control rate of an image built when "
                                      "--rate-hz is not given"),
    "max_rate_hz": Default(MAX_RATE_HZ, "Hz", "the fastest control rate a build makes and an "
                                              "image may carry"),
    "scenario": Default(SCENARIO, "", "per controller, the shipped scenario a run plays when "
                                      "none is named"),
    "requirements": Default(REQUIREMENTS, "", "the shipped requirements set verdicts judge by "
                                              "(tools/spec/NAME.toml)"),
    "bus": Default(BUS, "", "the CAN bus spec INTERFACE:CHANNEL (python-can) when none is "
                            "named"),
}
