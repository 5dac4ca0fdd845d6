"""The turn feedforward (issue 31): fin offsets from the nonlinear trim as a function of speed and
the commanded bearing rate, tabulated into the firmware image (`firmware_sim.feedforward`).

A trim here is the one the controller is asked to hold: at surge speed u, the first controlled
output at its command (ψ̇ for ψ̇–ż, r for r–θ) and the second at zero (ż for ψ̇–ż, θ for r–θ),
steady (the 8 design-state derivatives zero), with the stern, rudder and propeller free (the sail
planes locked at zero). The table holds each fin's trim angle minus the image's design-point
trim, so at the design point the offset is nil and the integrators keep carrying what they carry
today; elsewhere they carry only what the trim does not know (the residual).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from finhil.firmware_sim.fixed_point import to_q
from finhil.plant.dynamics import Plant
from finhil.plant.trim import _solve, straight

# the controlled outputs per controller: the first's index in the state derivative (or state),
# the second's: ψ̇ = f[11], ż = f[10]; r = x[5], θ = x[7]
# the bearing-rate value each fin's table is read at: (stern, rudder)
INPUTS = {"command": ("command", "command"), "measured": ("measured", "measured"),
          "mixed": ("measured", "command"), "roll": ("roll", "command")}
SPEED_SIGNAL = ("SENS_SPEED", "U")
RATE_SIGNALS = {"psi-zdot": ("SENS_DEPTH", "PsiDot"), "r-theta": ("SENS_RATES", "R")}


@dataclass(frozen=True)
class HeldTrim:
    """A steady turn holding the controller's outputs: state (u v w p q r φ θ), fins, rps."""

    speed_mps: float
    rate_rad_s: float
    state: np.ndarray
    stern_rad: float
    rudder_rad: float
    rps: float


def held_trim(plant: Plant, controller: str, u: float, rate: float,
              guess: np.ndarray | None = None) -> tuple[HeldTrim, np.ndarray]:
    """The trim at surge speed u with the first output at `rate` (rad/s) and the second at zero;
    returns it and the solver's vector (a guess for a neighbouring point)."""
    if controller == "psi-zdot":
        def fun(z):  # z = v w p q r phi theta stern rudder rps
            x = [u, z[0], z[1], z[2], z[3], z[4], z[5], z[6], 0.0, 0.0, 0.0, 0.0]
            d = plant.f_complex(x, [z[7], 0.0, z[8], z[9]])
            return np.array([*d[:8], d[10], d[11] - rate])
    elif controller == "r-theta":
        def fun(z):  # z = v w p q phi stern rudder rps (r = rate, θ = 0)
            x = [u, z[0], z[1], z[2], z[3], rate, z[4], 0.0, 0.0, 0.0, 0.0, 0.0]
            d = plant.f_complex(x, [z[5], 0.0, z[6], z[7]])
            return np.array(d[:8])
    else:
        raise ValueError(f"no feedforward for controller {controller!r}")
    if guess is None:
        base = straight(plant, u)
        s, c = base.state, base.controls
        guess = (np.array([s[1], s[2], 0, 0, 0, s[6], s[7], c[0], c[2], c[3]])
                 if controller == "psi-zdot"
                 else np.array([s[1], s[2], 0, 0, s[6], c[0], c[2], c[3]]))
    z, _res = _solve(fun, np.asarray(guess, dtype=float),
                     f"{controller} trim at {u:.3g} m/s, rate {math.degrees(rate):.3g} deg/s")
    if controller == "psi-zdot":
        st = np.array([u, *z[:7]])
        t = HeldTrim(u, rate, st, float(z[7]), float(z[8]), float(z[9]))
    else:
        st = np.array([u, z[0], z[1], z[2], z[3], rate, z[4], 0.0])
        t = HeldTrim(u, rate, st, float(z[5]), float(z[6]), float(z[7]))
    return t, z


def trim_grid(plant: Plant, controller: str, speeds_mps: list[float],
              rates_rad_s: list[float]) -> list[list[HeldTrim]]:
    """Held trims over a grid (speed-major), each rate row continued from the one nearest zero
    (a turn is found from the straight run, its neighbour from it)."""
    out = []
    order = sorted(range(len(rates_rad_s)), key=lambda k: abs(rates_rad_s[k]))
    for u in speeds_mps:
        row: list[HeldTrim | None] = [None] * len(rates_rad_s)
        guesses: dict[int, np.ndarray] = {}
        for k in order:
            near = min(guesses, key=lambda j: abs(rates_rad_s[j] - rates_rad_s[k]), default=None)
            g = guesses.get(near) if near is not None else None
            # continuation in small rate steps from the nearest solved point
            r0 = rates_rad_s[near] if near is not None else 0.0
            steps = max(1, math.ceil(abs(rates_rad_s[k] - r0) / math.radians(0.25)))
            for i in range(1, steps + 1):
                rate = rates_rad_s[k] if i == steps else r0 + (rates_rad_s[k] - r0) * i / steps
                t, g = held_trim(plant, controller, u, rate, g)
            row[k] = t
            guesses[k] = g
        out.append(row)  # type: ignore[arg-type]
    return out


def block(image: dict, plant: Plant, speeds_mps: list[float], rates_rad_s: list[float],
          source: str = "mixed", rolls_rad: list[float] | None = None) -> dict:
    """The image's `feedforward` block: the speed axis (SENS_SPEED.U, raw counts) and per fin
    its second axis (the commanded or measured bearing rate, or the measured roll
    SENS_ATTITUDE.Phi) with the fin's held-trim angle minus the design point's at every node,
    Q(cmd) counts; a turn beyond a fin's reach tabulates the fin at its limit."""
    from finhil.tools.firmware.schedule_build import _axis

    if source not in INPUTS:
        raise ValueError(f"feedforward input must be one of {', '.join(INPUTS)}")
    ctl = image["controller"]
    qcmd = image["q"]["cmd"]
    dp = image["design_point"]["trim_fins_rad"]
    grid = trim_grid(plant, ctl, speeds_mps, rates_rad_s)
    rolls = list(rolls_rad if rolls_rad is not None else np.radians(ROLLS_DEG))
    msg, sig = RATE_SIGNALS[ctl]
    out: dict = {"speed": _axis(*SPEED_SIGNAL, list(speeds_mps), 0.0)}
    for f, ref, src in (("stern", dp["stern_rad"], INPUTS[source][0]),
                        ("rudder", dp["rudder_rad"], INPUTS[source][1])):
        lim = image["fins"][f]["max_deflection_rad"]
        cap = image["fins"][f]["limit_counts"]
        on_roll = src == "roll"
        counts = []
        for row in grid:
            ang = np.clip([t.stern_rad if f == "stern" else t.rudder_rad for t in row], -lim, lim)
            if on_roll:  # the trim's fin against its roll (monotone in the rate), flat beyond
                phi = np.array([t.state[6] for t in row])
                k = np.argsort(phi)
                ang = np.interp(rolls, phi[k], ang[k])
            counts += [max(-cap, min(cap, to_q(float(a) - ref, qcmd))) for a in ang]
        ax = (_axis("SENS_ATTITUDE", "Phi", rolls, 0.0) if on_roll
              else _axis(msg, sig, list(rates_rad_s), 0.0))
        out[f] = {"axis": ax, "source": "measured" if src != "command" else "command",
                  "counts": counts}
    out["slew_fraction"] = 2
    out["note"] = (f"{source}: fin offsets from the held trim (first output at the rate, "
                   "second at zero) minus the design point's; bilinear in raw counts")
    return out


SPEEDS_MPS = (3.0, 5.0, 7.0, 9.0, 11.0, 13.0, 15.5, 17.5)  # the speed log's grid (10–30 kn turns)
ROLLS_DEG = (-32.0, -28.0, -24.0, -20.0, -16.0, -12.0, -8.0, -4.0, 0.0, 4.0, 8.0, 12.0, 16.0)
RATES_DEG_S = (-3.5, -3.0, -2.5, -2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5)


def add_to_image(image: dict, vehicle, source: str = "mixed",
                 speeds_mps=SPEEDS_MPS, rates_deg_s=RATES_DEG_S) -> dict:
    """A copy of a sealed image with the feedforward block, sealed again (verified on load)."""
    from finhil.firmware_sim.image import from_dict, seal

    out = {k: v for k, v in image.items() if k != "crc32"}
    out["feedforward"] = block(image, Plant(vehicle), list(speeds_mps),
                               [math.radians(r) for r in rates_deg_s], source)
    out = seal(out)
    from_dict(out, "<feedforward image>")
    return out


def main(argv: list[str] | None = None) -> int:
    """`python -m finhil.tools.design.feedforward IMAGE --out NEW`: the image with the turn
    feedforward added (exit 2 with a one-line message on bad input)."""
    import argparse
    import json
    import sys
    from pathlib import Path

    from finhil.firmware_sim.image import ImageError, load
    from finhil.plant.trim import TrimError
    from finhil.plant.vehicle import VehicleError, find
    from finhil.tools.output import write_atomic

    ap = argparse.ArgumentParser(prog="python -m finhil.tools.design.feedforward")
    ap.add_argument("image")
    ap.add_argument("--out", required=True)
    ap.add_argument("--source", choices=INPUTS, default="mixed")
    a = ap.parse_args(argv)
    try:
        img = load(a.image)
        v = img.vehicle
        new = add_to_image(img.raw, find(v.name, v.sha256, v.path), a.source)
    except (ImageError, TrimError, VehicleError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_atomic(Path(a.out), json.dumps(new, indent=1) + "\n")
    print(f"{a.out}: {a.image} with the {a.source} feedforward "
          f"({len(SPEEDS_MPS)}×{len(RATES_DEG_S)} nodes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
