"""Deterministic fixed-step integration of the nonlinear plant (classical RK4).

The step is chosen from the fastest mode of the linearization: RK4's local relative error per
step is about (|λ|·dt)⁵/120 and it is stable up to |λ|·dt ≈ 2.8; `choose_step` takes the largest
step that divides the control period and keeps |λ|max·dt ≤ 0.25 (error ≈ 1e-5 of the fastest
mode's change per step, an 11× margin to the stability limit). At the thesis's 30 kn design
point |λ|max ≈ 0.5 rad/s and for NPS AUV II at 3 kn ≈ 0.9 rad/s, so the 10 Hz control period
itself, 0.1 s, is the step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from finhil.plant.dynamics import Plant
from finhil.plant.sea_plant import rk4_sea_reference

MAX_LAMBDA_DT = 0.25


def choose_step(fastest_rad_s: float, period_s: float) -> float:
    """Largest period/k with k ≥ 1 such that fastest·dt ≤ MAX_LAMBDA_DT."""
    k = max(1, math.ceil(period_s * fastest_rad_s / MAX_LAMBDA_DT))
    return period_s / k


def rk4_step(plant: Plant, x: list[float], controls: Sequence[float], dt: float,
             t: float = 0.0) -> list[float]:
    """One classical Runge–Kutta step with the controls held over the step: the compiled
    kernel's (`finhil.plant.kernel`, the same floats bit for bit) where it is in use, else the
    reference. `t`: the step's start time, read only by a plant in a sea (`Plant.sea`)."""
    k = plant.compiled()
    if plant.sea is not None:
        if k is not None:
            return k.rk4_sea_step(x, controls, dt, t, plant.sea.current_ne(t), plant.sea)

        return rk4_sea_reference(plant, x, controls, dt, t)
    if k is not None:
        return k.rk4_step(x, controls, dt)
    return rk4_step_reference(plant, x, controls, dt)


def rk4_step_reference(plant: Plant, x: list[float], controls: Sequence[float],
                       dt: float) -> list[float]:
    """The RK4 step in plain Python over `Plant.f` (the reference the kernel is checked
    against)."""
    f = plant.f
    k1 = f(x, controls)
    h = 0.5 * dt
    k2 = f([a + h * b for a, b in zip(x, k1, strict=True)], controls)
    k3 = f([a + h * b for a, b in zip(x, k2, strict=True)], controls)
    k4 = f([a + dt * b for a, b in zip(x, k3, strict=True)], controls)
    s = dt / 6.0
    return [a + s * (b1 + 2.0 * (b2 + b3) + b4)
            for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)]


def simulate(
    plant: Plant,
    x0: Sequence[float],
    controls: Callable[[float], Sequence[float]] | Sequence[float],
    duration_s: float,
    dt: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate from x0 for duration_s; controls fixed or a function of time (held per step).

    Returns times (n+1), states (n+1 × 12) and the controls applied over each step (n+1 × 4,
    the last row repeating the final controls).
    """
    n = round(duration_s / dt)
    if n < 1 or not math.isclose(n * dt, duration_s, rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(f"duration {duration_s} s is not a positive multiple of the step {dt} s")
    fixed = None if callable(controls) else [float(c) for c in controls]
    xs = np.empty((n + 1, 12))
    us = np.empty((n + 1, 4))
    x = [float(a) for a in x0]
    xs[0] = x
    for i in range(n):
        u = fixed if fixed is not None else [float(c) for c in controls(i * dt)]
        us[i] = u
        x = rk4_step(plant, x, u, dt)
        xs[i + 1] = x
    us[n] = us[n - 1]
    return np.arange(n + 1) * dt, xs, us
