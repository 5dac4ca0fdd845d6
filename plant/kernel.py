"""The compiled plant kernel: the right-hand side of `finhil.plant.dynamics`, the RK4 step of
`finhil.plant.integrate` and the fin servo of `finhil.plant.servo`, compiled with numba.

The kernel is the Python reference written again in the same operations in the same order
(every sum left to right as Python evaluates it, no fused multiply-add, no reassociation:
numba compiles without fast-math), with the same libm `sin`, `cos` and the correctly rounded
`sqrt`: it returns the reference's floats bit for bit, which the tests check on random states
and along every test trajectory. So a run is the same with or without the kernel; it is only
faster (an RK4 step ~1.5 µs instead of ~45 µs).

The reference stays the definition and the fallback: with numba missing, or with
`FINHIL_KERNEL=python` in the environment, `available()` is False and the callers use the Python
code. Compiled functions are cached on disk by numba (`cache=True`), so a process pays the
compilation once per install, later ones load it in a fraction of a second.
"""

from __future__ import annotations

import math
import os

import numpy as np

from finhil.plant.kernel_layout import (
    N_DIM,
    N_PAR,
    P_IX,
    P_IXZ,
    P_M,
    P_MX,
    P_MZ,
    P_PROP,
    P_PROP_ARGS,
    P_WB,
    P_XG,
    P_YG,
    P_ZG,
)

ENV = "FINHIL_KERNEL"  # "python": use the reference even where numba is installed

_compiled = None
_failed: str | None = None


def available() -> bool:
    """Whether the compiled kernel is in use (numba importable and not switched off)."""
    return _load() is not None


def why_not() -> str | None:
    """Why the kernel is not in use (None when it is)."""
    _load()
    if os.environ.get(ENV, "").lower() == "python":
        return f"{ENV}=python"
    return _failed


def _load():
    global _compiled, _failed
    if os.environ.get(ENV, "").lower() == "python":
        return None
    if _compiled is None and _failed is None:
        try:
            _compiled = _build()
        except Exception as exc:  # numba missing or unusable: the reference runs
            _failed = f"{type(exc).__name__}: {exc}"
    return _compiled


def compiled():
    """The compiled module (`finhil.plant._kernel_numba`), or None (see `available`)."""
    return _load()


def _build():
    # deferred: importing the numba side imports numba and loads (or compiles) the kernel
    from finhil.plant import _kernel_numba as nb

    return nb


class PlantKernel:
    """One Plant compiled for the kernel: its constants in one vector, and the step and the
    derivative with the reference's signatures (lists of floats in and out)."""

    __slots__ = ("_c", "_io", "_io_sea", "_rhs", "_rk4", "_rk4_sea")

    def __init__(self, plant, nb) -> None:
        self._c = constants(plant)
        self._io = np.zeros(29)
        self._io_sea = np.zeros(33)
        self._rk4, self._rhs, self._rk4_sea = nb.rk4_io, nb.rhs_io, nb.rk4_sea_io

    def rk4_step(self, x, controls, dt: float) -> list[float]:
        io = self._io
        io[0:12] = x
        io[12:16] = controls
        io[16] = dt
        self._rk4(self._c, io)
        return io[17:29].tolist()

    def rk4_sea_step(self, x, controls, dt: float, t: float, current, sea) -> list[float]:
        """`finhil.plant.sea_plant.rk4_sea_reference`: the step in the sea from time t, the
        current (north, east) held over it; `sea`: the plant's `SeaTables`."""
        io = self._io_sea
        io[0:12] = x
        io[12:16] = controls
        io[16] = dt
        io[29], io[30], io[31] = t, current[0], current[1]
        io[32] = 1.0 if sea.second_order else 0.0
        self._rk4_sea(self._c, sea.comps, sea.strips, sea.lift_array, io)
        return io[17:29].tolist()

    def f(self, x, controls) -> list[float]:
        io = self._io
        io[0:12] = x
        io[12:16] = controls
        self._rhs(self._c, io)
        return io[17:29].tolist()


def warm_up() -> bool:
    """Load (or compile) the kernel's functions now, once per process: a session does it before
    its participants start, so that no link or watchdog sees the stall. True when in use."""
    nb = _load()
    if nb is None:
        return False
    if not _warm:
        c = np.zeros(N_DIM + N_PAR + 36 + 3)
        c[N_DIM + N_PAR:N_DIM + N_PAR + 36:7] = 1.0  # an identity inverse mass matrix
        c[N_DIM + P_IX:N_DIM + P_IXZ + 1] = 1.0
        io = np.zeros(29)
        io[0], io[16] = 1.0, 0.1
        nb.rk4_io(c, io)
        nb.rhs_io(c, io)
        sea_io = np.zeros(33)
        sea_io[0], sea_io[16] = 1.0, 0.1
        nb.rk4_sea_io(c, np.zeros((1, 8)), np.zeros((1, 5)), np.zeros(5), sea_io)  # in a sea
        nb.servo(0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.005, 20)
        _warm.append(True)
    return True


_warm: list[bool] = []


def for_plant(plant) -> PlantKernel | None:
    """The kernel of a Plant, or None where the kernel is not in use. Its functions are loaded
    (or compiled) here, by one call each, not in a time master's first period."""
    nb = _load()
    if nb is None:
        return None
    k = PlantKernel(plant, nb)
    k.rk4_step([0.0] * 12, [0.0] * 4, 0.1)
    k.f([0.0] * 12, [0.0] * 4)
    if getattr(plant, "sea", None) is not None:
        k.rk4_sea_step([0.0] * 12, [0.0] * 4, 0.1, 0.0, (0.0, 0.0), plant.sea)
    nb.servo(0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.005, 20)
    return k


def constants(plant) -> np.ndarray:
    """A Plant's constants as the kernel reads them: dim (90) | par (N_PAR) | minv (36, row by
    row) | strips (x, hy, bz per strip)."""
    v = plant.vehicle
    par = np.zeros(N_PAR)
    par[P_M], (par[P_XG], par[P_YG], par[P_ZG]) = plant.m, (plant.xg, plant.yg, plant.zg)
    par[P_IX:P_IXZ + 1] = plant.inertia
    par[P_WB] = plant.w_minus_b
    par[P_MX:P_MZ + 1] = plant.hs_moment
    h = 0.5 * v.rho
    L = v.length
    prm = v.propulsion.params
    if v.propulsion.model == "npsauv2":
        ct_scale = prm["thrust_coeff"] * L * L / 2.0
        par[P_PROP] = 1.0
        par[P_PROP_ARGS:P_PROP_ARGS + 4] = (h * L * L * prm["cd0"], prm["eta_per_rad_s"],
                                            ct_scale, math.sqrt(ct_scale + 1.0) - 1.0)
    else:
        par[P_PROP] = 0.0
        par[P_PROP_ARGS:P_PROP_ARGS + 4] = (*(h * L * L * prm[k] for k in ("a", "b", "c")),
                                            prm["speed_per_rps"])
    dim = np.array(plant.dim, dtype=float)
    if dim.size != N_DIM:
        raise ValueError(f"the kernel reads {N_DIM} dimensional coefficients, not {dim.size}")
    strips = np.array(plant.strips, dtype=float).reshape(-1)
    minv = np.array(plant.minv, dtype=float).reshape(-1)
    return np.concatenate([dim, par, minv, strips])
