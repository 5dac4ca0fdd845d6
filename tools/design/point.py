"""One LQG/LTR design at a design point: the procedure of `tools.design.lqg_ltr` run end to end.

`run_design` linearizes the vehicle at its design point, augments, shapes, scales, picks μ from
the desired Kalman-filter crossover ω0 and q (given, or found for a target crossover of T), solves
both Riccati equations and forms K(s) and T(s). `Design.artifact()` is the contract the firmware
builder reads (design.json).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from importlib import metadata

import control
import numpy as np
from scipy.optimize import brentq

from finhil.defaults import CONTROLLER, PSI_ZDOT, R_THETA
from finhil.firmware_sim.image import MAX_PITCH_GAIN
from finhil.plant import trim as trim_mod
from finhil.plant.dynamics import Plant, depth_rate, heading_rate
from finhil.plant.linearize import Linearization, linearize
from finhil.plant.vehicle import KNOT, Vehicle
from finhil.tools.design import lqg_ltr as lt
from finhil.tools.design.choice_sets import CHOICE_SETS, NO_PITCH_LOOP
from finhil.tools.design.controllers import CONTROLLER_OUTPUTS, OUTPUT_UNITS
from finhil.tools.firmware.build import vehicle_record

FREQ = np.logspace(-4, 2, 601)  # rad/s: the grid of every frequency-domain check and plot
THESIS_Q = 10.0
#: the thesis's own free parameters (4.3): ω0 = 0.09 rad/s, q = 10, its rounded S_y. On this
#: plant they leave T's σmin crossover at 0.051 (ψ̇–ż) and 0.063 rad/s (r–θ), under section 2.5's
#: 0.07–0.1 (docs/reference-designs.md); `finhil design --thesis` designs with them.
THESIS_CHOICES = {"crossover_rad_s": 0.09, "q": THESIS_Q, "scaling": "thesis",
                  "integrator_noise": (0.0, 0.0), "pitch_gain": 0.0}
#: finhil's reference choices, the defaults: the same procedure with ω0 = 0.1 rad/s (the top of
#: 2.5's band), q = 30 (the smallest of 10, 30, 100 with both of T's crossovers in the band) and
#: the "reference" S_y of REFERENCE_SCALING.
REFERENCE_CHOICES = {"crossover_rad_s": 0.1, "q": 30.0, "scaling": "reference",
                     "integrator_noise": (0.0, 0.0)}
#: per controller, the S_y of the reference designs: ψ̇–ż the rule of 4.3 applied exactly (this
#: plant's separation, not rounded to 10 and 0.01: the rounding leaves σmin(T) at 0.057 rad/s);
#: r–θ the thesis's own 10 (the exact rule's 1.9 breaks 3-2 below 0.063 rad/s).
REFERENCE_SCALING = {PSI_ZDOT: "auto", R_THETA: "thesis"}
#: the reference designs' pitch loop (finhil's departure, issue 27): the firmware
#: adds k·(θ − θ_trim) to the stern command (rad of stern per rad of pitch, SENS_ATTITUDE.Theta)
#: and the thesis's procedure is carried out on the plant with that loop closed. It moves the slow
#: heave–pitch mode (−0.0133 rad/s) that every design without it leaves in the closed loop, so the
#: turn's pull on the stern settles within 2.5's 60 s with T's crossovers in 0.07–0.1 rad/s
#: (docs/reference-designs.md, "The pitch loop").
PITCH_GAIN = 2.5
#: the outputs whose commands set the pitch loop's reference (`Design.pitch_reference`): ż, whose
#: steady pitch is large (11.7° at a 3 m/s climb, 29° of stern at k = 2.5: more than the stern's
#: integrator can carry against the loop). A turn's steady pitch (0.3° per °/s in the design
#: model, the part of it the nonlinear turn disagrees with most) and r–θ's θ (its commands are
#: the thesis's small pitch steps) are left to the integrators: on the bench a reference from
#: them slows the settling (docs/reference-designs.md, "The pitch loop").
PITCH_REFERENCE_OUTPUTS = ("zdot",)
#: per controller, finhil's settling-first choices (`finhil design --settling`): the reference
#: procedure plus fictitious noise on the fin-command integrators (`lqg_ltr.filter_input`), the
#: smallest found with which the nonlinear step-small / step-small-r-theta and nominal-small
#: settle every step within 60 s on both outputs and the linear steps keep the fins inside their
#: rate limits (ψ̇–ż: q = 1 for that); T's σmax then crosses over near 0.2 rad/s,
#: above 2.5's band (docs/reference-designs.md, "Settling first"). They have no pitch loop: the
#: departure found before it.
SETTLING_CHOICES = {
    PSI_ZDOT: {"crossover_rad_s": 0.0577, "q": 1.0, "scaling": "reference",
               "integrator_noise": (4.5, 1.0), "pitch_gain": 0.0},
    R_THETA: {"crossover_rad_s": 0.1, "q": 30.0, "scaling": "reference",
              "integrator_noise": (3.0, 0.0), "pitch_gain": 0.0},
}


def choices_for(which: str, controller: str) -> dict:
    """The DesignRequest choices of the named set (`choice_sets.CHOICE_SETS`: the `finhil
    design --thesis / --settling` flags, a campaign arm's `design`) for one controller."""
    if which not in CHOICE_SETS:
        raise ValueError(f"unknown choice set {which!r} (known: {', '.join(CHOICE_SETS)})")
    if which == "settling":
        return SETTLING_CHOICES[controller]
    if which == "thesis":
        return THESIS_CHOICES
    return {**REFERENCE_CHOICES, "pitch_gain": 0.0 if which == NO_PITCH_LOOP else PITCH_GAIN}


#: the largest integrator noise accepted (relative to L's largest column)
MAX_INTEGRATOR_NOISE = 1000.0


@dataclass
class DesignRequest:
    """What to design: controller, design point, and the free parameters of the procedure."""

    controller: str = CONTROLLER
    speed_kn: float | None = None
    rudder_deg: float | None = None
    crossover_rad_s: float = REFERENCE_CHOICES["crossover_rad_s"]  # ω0 of the Kalman filter
    # loop (thesis 4.3: max 0.09; section 2.5: 0.07–0.1)
    q: float | None = REFERENCE_CHOICES["q"]  # None: choose q for t_crossover_rad_s
    t_crossover_rad_s: float = 0.075  # target crossover of T when q is chosen (thesis: 0.075)
    #: "reference" (default): REFERENCE_SCALING's choice for the controller; "thesis": the
    #: thesis's own Sy⁻¹ (4.3, its rounded factors for its boat, which thesis-30kt is); "auto":
    #: the rule of 4.3 with the exact separation ratio of this plant; "auto-pow10": the same
    #: rounded to a power of ten; "S1,S2": the diagonal of Sy⁻¹ in SI
    scaling: str = REFERENCE_CHOICES["scaling"]
    off_nominal_rudder_deg: float = 8.0
    #: "thesis": L (4-7, 4-8) and the separation that sets S_y computed in the thesis's units
    #: (u, v, w and ż in ft/s), L re-shaped over the scaled plant (Figs 4-12/4-13: "scaled,
    #: shaped"), so G_FOL' = Sy⁻¹ G_FOL Sy. "si": the same in SI (finhil's former default).
    #: "keep-L": thesis units, L of the unscaled plant kept, G_FOL' = Sy⁻¹ G_FOL (3-14 read
    #: literally; it unties the low-frequency σ by the scaling ratio — for comparison only).
    shaping: str = "thesis"
    #: σ of fictitious noise on the stern and rudder command integrators, relative to L's largest
    #: column (`lqg_ltr.filter_input`); (0, 0), the thesis's procedure, adds none
    integrator_noise: tuple[float, float] = REFERENCE_CHOICES["integrator_noise"]
    #: the firmware's pitch loop k (rad of stern per rad of θ − θ_trim); None: the reference
    #: designs' PITCH_GAIN; 0: none (the thesis's structure)
    pitch_gain: float | None = None


SHAPINGS = ("thesis", "si", "keep-L")


@dataclass
class Design:
    """A finished design and everything the analysis needs."""

    request: DesignRequest
    vehicle: Vehicle
    lin: Linearization
    aug: lt.Augmented  # unscaled outputs
    Sy: np.ndarray  # diagonal, scaled output = Sy⁻¹ y
    plant: lt.Augmented  # scaled outputs: the design plant
    L: np.ndarray
    mu: float
    Sigma: np.ndarray
    H: np.ndarray
    q: float
    Kcare: np.ndarray
    G: np.ndarray
    K: control.StateSpace
    T: control.StateSpace
    w: np.ndarray = field(default_factory=lambda: FREQ.copy())
    #: the unscaled shaping the scaling was chosen on, for the SI states (G_FOL = C(sI − A)⁻¹L0)
    L0: np.ndarray | None = None
    #: (Sx, Dy) of the units the shaping and the separation were computed in (identity: SI)
    units: tuple[np.ndarray, np.ndarray] | None = None
    #: the filter's whole noise input Γ (Ξ = ΓΓᵀ): L and the integrator-noise columns (None: L)
    Gamma: np.ndarray | None = None

    @property
    def filter_noise(self) -> np.ndarray:
        """Γ of the FARE: L with the integrator-noise columns, if any."""
        return self.L if self.Gamma is None else self.Gamma

    @property
    def pitch_reference(self) -> np.ndarray:
        """The pitch loop's reference per unit of each commanded output (rad per SI unit):
        θ_ref = θ_trim + this · (command − trim), the steady pitch of the commands of
        PITCH_REFERENCE_OUTPUTS (zero for the others)."""
        m = lt.steady_pitch(self.lin, self.request.controller)
        return np.array([v if o in PITCH_REFERENCE_OUTPUTS else 0.0
                         for o, v in zip(self.outputs, m, strict=True)])

    @property
    def outputs(self) -> tuple[str, str]:
        return CONTROLLER_OUTPUTS[self.request.controller]

    def trim_outputs(self) -> dict[str, float]:
        """The design-point values of the controlled outputs (SI)."""
        s = self.lin.trim.state
        if self.request.controller == PSI_ZDOT:
            return {"psidot": heading_rate(s), "zdot": depth_rate(s)}
        return {"r": float(s[5]), "theta": float(s[7])}

    def artifact(self) -> dict:
        """design.json: the contract the firmware image builder reads."""
        t = self.lin.trim
        s, c = t.state, t.controls
        return {
            "controller": self.request.controller,
            "vehicle": vehicle_record(self.vehicle.name, self.vehicle.sha256, self.vehicle.path),
            "design_point": {
                "speed_mps": t.speed_mps,
                "speed_kn": t.speed_mps / KNOT,
                "rudder_rad": float(c[2]),
                "trim_state": {k: float(s[i]) for i, k in enumerate(
                    ("u", "v", "w", "p", "q", "r", "phi", "theta"))},
                "trim_fins": {"stern_rad": float(c[0]), "sail_rad": float(c[1]),
                              "rudder_rad": float(c[2])},
                "propeller_rps": float(c[3]),
                "trim_outputs": self.trim_outputs(),
            },
            "outputs": list(self.outputs),
            "output_units": [OUTPUT_UNITS[o] for o in CONTROLLER_OUTPUTS[self.request.controller]],
            "inputs": ["stern", "rudder"],
            "states": list(lt.AUG_STATES),
            "A": self.plant.A.tolist(),
            "B": self.plant.B.tolist(),
            "C": self.plant.C.tolist(),
            "Sy": np.diag(self.Sy).tolist(),
            "L": self.L.tolist(),
            "mu": self.mu,
            "H": self.H.tolist(),
            "q": self.q,
            "G": self.G.tolist(),
            "crossover_rad_s": self.request.crossover_rad_s,
            # only a design with integrator noise carries these (absent: Γ = L, none added)
            **({"integrator_noise": [float(v) for v in self.request.integrator_noise],
                "filter_noise": self.Gamma.tolist()} if self.Gamma is not None else {}),
            # only a design with the pitch loop carries it (absent: none, the thesis's structure);
            # A above already has it closed (the stern lag's row)
            **({"pitch_loop": {"fin": "stern", "state": "theta",
                               "gain_rad_per_rad": float(self.request.pitch_gain),
                               "trim_rad": float(s[7]),
                               "reference_rad_per_output": [float(v) for v in
                                                            self.pitch_reference]}}
               if self.request.pitch_gain else {}),
            "finhil_version": _version(),
        }


def artifact_pitch_gain(art: dict) -> float:
    """A design.json's pitch loop gain (rad of stern per rad of θ; 0: none)."""
    return float(art.get("pitch_loop", {}).get("gain_rad_per_rad", 0.0))


def _version() -> str:
    try:
        return metadata.version("finhil")
    except metadata.PackageNotFoundError:
        return "0+unknown"


_LINEARIZATIONS: dict[tuple, Linearization] = {}


def design_point(vehicle: Vehicle, speed_kn: float | None, rudder_deg: float | None,
                 guess: Linearization | None = None) -> Linearization:
    """Linearization at a design point (defaults: the vehicle file's).

    Cached per vehicle file content and point, since both controllers and the off-nominal test
    of each use the same few points. `guess` warm-starts the turn trim from another one.
    """
    speed = (vehicle.design_speed_kn if speed_kn is None else speed_kn) * KNOT
    rudder = math.radians(vehicle.design_rudder_deg if rudder_deg is None else rudder_deg)
    key = (vehicle.path, vehicle.sha256, speed, rudder)
    if key not in _LINEARIZATIONS:
        plant = Plant(vehicle)
        if rudder and guess is not None:
            s, c = guess.trim.state, guess.trim.controls
            t = trim_mod.turn(plant, speed, rudder, guess=np.array([*s[:7], c[0]]))
        else:
            t = trim_mod.at(plant, speed, rudder)
        _LINEARIZATIONS[key] = linearize(plant, t)
    return _LINEARIZATIONS[key]


#: The thesis's own S_y⁻¹ (4.3), for the SI outputs: r–θ "r scaled by a factor of 10 (versus
#: 16)"; ψ̇–ż "ψ̇ scaled up by 10, ż scaled down by 0.01" with ż in ft/s, i.e. 0.01/0.3048 per m/s.
THESIS_SY_INV = {R_THETA: (10.0, 1.0), PSI_ZDOT: (10.0, 0.01 / lt.FT)}


def parse_scaling(text: str) -> tuple[str, np.ndarray | None]:
    """'reference' | 'auto' | 'auto-pow10' | 'thesis' | 'S1,S2' (positive diagonal of Sy⁻¹) →
    mode and optional Sy ('thesis': the controller's THESIS_SY_INV, set by run_design;
    'reference': resolved by run_design through REFERENCE_SCALING)."""
    if text in ("reference", "auto", "auto-pow10", "thesis"):
        return text, None
    try:
        inv = np.array([float(v) for v in text.split(",")])
    except ValueError:
        inv = np.array([])
    if inv.shape != (2,) or not np.all(np.isfinite(inv)) or np.any(inv <= 0):
        raise lt.DesignError(f"--scaling must be reference, auto, auto-pow10, thesis or two "
                             f"positive numbers 'S1,S2' (the diagonal of Sy⁻¹), got {text!r}")
    return "given", np.diag(1.0 / inv)


def run_design(vehicle: Vehicle, req: DesignRequest, lin: Linearization | None = None) -> Design:
    """Carry out the thesis's procedure (4.1–4.3) for one controller."""
    if req.controller not in lt.CONTROLLERS:
        raise lt.DesignError(f"unknown controller {req.controller!r} "
                             f"(known: {', '.join(lt.CONTROLLERS)})")
    for name, value in (("crossover", req.crossover_rad_s),
                        ("T crossover", req.t_crossover_rad_s)):
        if not math.isfinite(value) or value <= 0:
            raise lt.DesignError(f"the {name} must be a positive frequency, got {value}")
    if req.q is not None and (not math.isfinite(req.q) or req.q <= 0):
        raise lt.DesignError(f"q must be positive, got {req.q}")
    noise = tuple(req.integrator_noise)
    if len(noise) != 2 or not all(math.isfinite(v) and 0 <= v <= MAX_INTEGRATOR_NOISE
                                  for v in noise):
        raise lt.DesignError(f"the integrator noise must be two numbers in "
                             f"[0, {MAX_INTEGRATOR_NOISE:g}] (stern, rudder), got {noise}")
    if req.pitch_gain is None:
        req = replace(req, pitch_gain=PITCH_GAIN)
    if not math.isfinite(req.pitch_gain) or abs(req.pitch_gain) > MAX_PITCH_GAIN:
        raise lt.DesignError(f"the pitch gain must be a number in [-{MAX_PITCH_GAIN:g}, "
                             f"{MAX_PITCH_GAIN:g}] rad/rad, got {req.pitch_gain}")
    lin = lin or design_point(vehicle, req.speed_kn, req.rudder_deg)
    aug = lt.augment(lin, req.controller, vehicle.fins["stern"].time_constant_s,
                     vehicle.fins["rudder"].time_constant_s, req.pitch_gain)
    _check_square_and_minimal(aug)
    if req.shaping not in SHAPINGS:
        raise lt.DesignError(f"unknown shaping {req.shaping!r} (known: {', '.join(SHAPINGS)})")
    w = FREQ.copy()
    mode, Sy = parse_scaling(req.scaling)
    if mode == "reference":
        mode = REFERENCE_SCALING[req.controller]
    if mode == "thesis":
        Sy = np.diag(1.0 / np.array(THESIS_SY_INV[req.controller]))
    if req.shaping in ("thesis", "keep-L"):
        Sx, Dy = lt.thesis_units(req.controller)
    else:
        Sx, Dy = np.eye(12), np.eye(2)
    L0 = lt.shaping_matrix_in(aug, Sx, Dy)  # SI states; = shaping_matrix(aug) when Sx = I
    if Sy is None:
        # the rule of 4.3 in the procedure's units: y'' = Sy_u⁻¹ Dy y, so Sy = Dy⁻¹ Sy_u
        aug_u = lt.in_units(aug, Sx, Dy)
        Sy_u = lt.auto_scaling(aug_u, w, pow10=(mode == "auto-pow10"),
                               L=np.linalg.solve(Sx, L0))
        Sy = np.linalg.solve(Dy, Sy_u)
    plant = aug.scaled(Sy)
    # re-shaped over the scaled plant with the states in the same units (its outputs are the
    # scaled ones, the same numbers in either unit system): L = Sx·L'(Sx⁻¹ A Sx, Sy⁻¹ C Sx)
    L = L0 if req.shaping == "keep-L" else lt.shaping_matrix_in(plant, Sx, np.eye(2))
    mu = lt.mu_for_crossover(plant, L, req.crossover_rad_s)
    Gamma = lt.filter_input(L, noise)
    Sigma, H = lt.kalman_gain(plant, Gamma, mu)
    q = choose_q(plant, H, w, req.t_crossover_rad_s) if req.q is None else req.q
    Kcare, G = lt.regulator_gain(plant, q)
    K = lt.compensator(plant, G, H)
    T = lt.loop_transfer(plant, K)
    return Design(req, vehicle, lin, aug, Sy, plant, L, mu, Sigma, H, q, Kcare, G, K, T, w, L0,
                  (Sx, Dy), Gamma if Gamma.shape != L.shape else None)


def loop_crossover(A: np.ndarray, B: np.ndarray, C: np.ndarray, w: np.ndarray) -> dict:
    """Crossovers of a loop transfer: σmax, σmin and their geometric mean (the 'cross')."""
    s = lt.sigma(lt.freqresp(A, B, C, w))
    hi, lo = lt.crossover(w, s[:, 0]), lt.crossover(w, s[:, -1])
    return {"max": hi, "min": lo, "mean": math.sqrt(hi * lo) if hi > 0 and lo > 0 else math.nan}


def choose_q(plant: lt.Augmented, H: np.ndarray, w: np.ndarray, target: float) -> float:
    """q for which the mean crossover of T(s) equals target; T → G_KF as q → ∞ (3-28, 3-29)."""
    gkf = loop_crossover(plant.A, H, plant.C, w)["mean"]

    def gap(logq: float) -> float:
        _, G = lt.regulator_gain(plant, 10.0**logq)
        T = lt.loop_transfer(plant, lt.compensator(plant, G, H))
        c = loop_crossover(T.A, T.B, T.C, w)["mean"]
        return (c if math.isfinite(c) else 0.0) - target

    lo, hi = -4.0, 8.0
    g_lo = gap(lo)
    if g_lo >= 0:
        raise lt.DesignError(
            f"no q in [1e-4, 1e8] gives T a crossover as low as {target:g} rad/s (already "
            f"{g_lo + target:.3g} rad/s at q = 1e-4); choose a higher target or lower the "
            f"filter crossover")
    if not gap(hi) > 0:
        raise lt.DesignError(
            f"no q in [1e-4, 1e8] gives T a crossover of {target:g} rad/s (the Kalman filter "
            f"loop crosses at {gkf:.3g} rad/s and T cannot exceed it); choose a lower target "
            f"or raise the filter crossover")
    return float(10.0 ** brentq(gap, lo, hi, xtol=1e-4))


def _check_square_and_minimal(aug: lt.Augmented) -> None:
    """The procedure needs a square, stabilizable and detectable augmented plant."""
    if aug.B.shape[1] != aug.C.shape[0]:
        raise lt.DesignError("the augmented plant is not square (inputs ≠ outputs)")
    n = aug.A.shape[0]
    for s in np.linalg.eigvals(aug.A):
        if s.real >= -1e-12:
            pbh_c = np.linalg.matrix_rank(np.hstack([aug.A - s * np.eye(n), aug.B]), tol=1e-9)
            pbh_o = np.linalg.matrix_rank(np.vstack([aug.A - s * np.eye(n), aug.C]), tol=1e-9)
            if pbh_c < n:
                raise lt.DesignError(f"the augmented plant is not stabilizable: the mode at "
                                     f"{s:.3g} is not reached by the inputs")
            if pbh_o < n:
                raise lt.DesignError(f"the augmented plant is not detectable: the mode at "
                                     f"{s:.3g} is not seen by the outputs")
