"""`finhil design`: run the LQG/LTR procedure, write design.json, report.md and the plots."""

from __future__ import annotations

import argparse
import math
import sys

from finhil.defaults import CONTROLLER
from finhil.plant.vehicle import load
from finhil.tools.commands._args import bounded
from finhil.tools.design.lqg_ltr import CONTROLLERS, DesignError
from finhil.tools.design.point import (
    MAX_INTEGRATOR_NOISE,
    MAX_PITCH_GAIN,
    PITCH_GAIN,
    REFERENCE_CHOICES,
    SETTLING_CHOICES,
    SHAPINGS,
    THESIS_CHOICES,
    DesignRequest,
    choices_for,
    parse_scaling,
)
from finhil.tools.design.report import write_design
from finhil.tools.output import Progress, emit_json, staged_output
from finhil.tools.spec.args import add_spec_argument, requirements_of
from finhil.tools.spec.judge import verdict_line

# the slowest loop a design may ask for: a crossover period of ~100 minutes, beyond any scenario
# (below it μ = 1/ω0² overflows the Riccati solvers: numpy warnings, then no design)
MIN_CROSSOVER = 1e-3
_crossover = bounded(MIN_CROSSOVER, 10.0, "rad/s", lo_open=False)


# the weights and scalings a design may ask for, measured at their ends (q 1e-6 and 1e8 design;
# scalings of 1e-6 and 1e6 design or are refused in one line); beyond, the Riccati solvers
# overflow with numpy warnings (--q 1e300, --scaling 1e300,1)
Q_RANGE = (1e-6, 1e8)
SCALING_RANGE = (1e-6, 1e6)


#: What `finhil design` writes into its folder (a reused folder is cleared of these, and only
#: these): the artifact, the report and its plots.
DESIGN_OWNED = ("design.json", "report.md", "fig_*.png")


def _q(text: str) -> float | None:
    if text == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not Q_RANGE[0] <= value <= Q_RANGE[1]:
        raise argparse.ArgumentTypeError(f"must be a number in [{Q_RANGE[0]:g}, "
                                         f"{Q_RANGE[1]:g}] or 'auto', got {text!r}")
    return value


def _scaling(text: str) -> str:
    """--scaling as the design parses it, with S1,S2 each within SCALING_RANGE."""
    try:
        _mode, Sy = parse_scaling(text)
    except DesignError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--scaling ")) from None
    lo, hi = SCALING_RANGE
    if Sy is not None and not all(lo <= 1.0 / v <= hi for v in Sy.diagonal()):
        raise argparse.ArgumentTypeError(f"S1,S2 must each lie in [{lo:g}, {hi:g}], got "
                                         f"{text!r}")
    return text


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _noise(text: str) -> tuple[float, float]:
    """--integrator-noise STERN,RUDDER: two numbers in [0, MAX_INTEGRATOR_NOISE]."""
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 2 or not all(math.isfinite(x) and 0 <= x <= MAX_INTEGRATOR_NOISE for x in v):
        raise argparse.ArgumentTypeError(f"must be two numbers STERN,RUDDER in [0, "
                                         f"{MAX_INTEGRATOR_NOISE:g}], got {text!r}")
    return v


def _pitch_gain(text: str) -> float:
    """--pitch-gain K: a number with |K| ≤ MAX_PITCH_GAIN (rad of stern per rad of pitch)."""
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v) or abs(v) > MAX_PITCH_GAIN:
        raise argparse.ArgumentTypeError(f"must be a number in [-{MAX_PITCH_GAIN:g}, "
                                         f"{MAX_PITCH_GAIN:g}] (rad/rad), got {text!r}")
    return v


def _settling_text() -> str:
    """SETTLING_CHOICES as the help says them: per controller ω0, q and the noise."""
    return "; ".join(f"{c}: ω0 {ch['crossover_rad_s']:g}, q {ch['q']:g}, noise "
                     + ",".join(f"{v:g}" for v in ch["integrator_noise"])
                     for c, ch in SETTLING_CHOICES.items())


_UNSET = object()  # an option not given (its value comes from --thesis or the reference)


def choices(args: argparse.Namespace) -> dict:
    """ω0, q, the scaling, the integrator noise and the pitch gain: as given, else the thesis's
    (--thesis) or the settling-first ones (--settling), else the reference's."""
    base = choices_for("thesis" if args.thesis else "settling" if args.settling else
                       "reference", args.controller)
    given = {"crossover_rad_s": args.crossover, "q": args.q, "scaling": args.scaling,
             "integrator_noise": args.integrator_noise, "pitch_gain": args.pitch_gain}
    return {k: base[k] if v is _UNSET else v for k, v in given.items()}


def cmd_design(args: argparse.Namespace) -> int:
    if args.vehicle is not None:
        load(args.vehicle)  # a bad vehicle file is refused before the folder is made
    req = DesignRequest(controller=args.controller, speed_kn=args.speed_kn,
                        rudder_deg=args.rudder_deg, **choices(args),
                        t_crossover_rad_s=args.t_crossover,
                        off_nominal_rudder_deg=args.off_nominal_rudder_deg,
                        shaping=args.shaping)
    reqs = requirements_of(args)
    say = Progress.of("design", args)
    with staged_output(args.out, DESIGN_OWNED) as staged:
        say(f"designing the {args.controller} controller (LQG/LTR, robustness analysis, "
            "plots)")
        summary = write_design(staged.path, req, args.vehicle, reqs)
    if args.json:
        emit_json(summary)
    else:
        c = {k: "none in the band" if v is None else f"{v:.4g} rad/s"  # JSON null: no crossing
             for k, v in summary["crossover_rad_s"].items()}
        sys.stdout.write(
            f"{summary['controller']}: mu {summary['mu']:.4g}, q {summary['q']:.4g}, "
            f"Sy {summary['Sy']}, crossover G_KF {c['G_KF']}, T {c['T']}, "
            f"closed loop {'stable' if summary['closed_loop_stable'] else 'UNSTABLE'}\n"
            f"{verdict_line(summary['requirements'])}\n"
            f"wrote {args.out}/design.json, {args.out}/report.md and the plots\n")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil design` to the parser."""
    p = sub.add_parser("design", help="LQG/LTR design with loop shaping, scaling, recovery, "
                                      "robustness analysis and plots")
    p.add_argument("--vehicle", metavar="NAME|PATH", default=None,
                   help="shipped vehicle or vehicle TOML (default: thesis-30kt)")
    p.add_argument("--controller", choices=sorted(CONTROLLERS), default=CONTROLLER)
    p.add_argument("--speed-kn", type=_positive, default=None,
                   help="straight-ahead speed (default: the vehicle's design point)")
    p.add_argument("--rudder-deg", type=bounded(-90.0, 90.0, "deg"), default=None,
                   help="rudder of the design turn (default: the vehicle's design point)")
    ref, th = REFERENCE_CHOICES, THESIS_CHOICES
    which = p.add_mutually_exclusive_group()
    which.add_argument("--thesis", action="store_true",
                       help=f"the thesis's own choices (ω0 {th['crossover_rad_s']:g}, q "
                            f"{th['q']:g}, its rounded Sy) instead of finhil's reference ones (ω0 "
                            f"{ref['crossover_rad_s']:g}, q {ref['q']:g}, Sy by the rule of 4.3); "
                            "--crossover, --q, --scaling still override")
    which.add_argument("--settling", action="store_true",
                       help="finhil's settling-first choices: the reference plus noise on the "
                            f"fin-command integrators ({_settling_text()}): every step settles "
                            "within 60 s on the nonlinear bench, T's σmax crosses over near "
                            "0.2 rad/s")
    p.add_argument("--integrator-noise", type=_noise, default=_UNSET, metavar="STERN,RUDDER",
                   help="σ of fictitious noise on the stern and rudder command integrators in the "
                        "Kalman filter, relative to L's largest column (default 0,0: the "
                        "thesis's procedure)")
    p.add_argument("--pitch-gain", type=_pitch_gain, default=_UNSET, metavar="K",
                   help="the firmware's pitch loop: stern += K·(θ − θ_trim), rad per rad, closed "
                        f"before the procedure (default {PITCH_GAIN:g}; 0: none, as in the "
                        "thesis and --thesis, --settling)")
    p.add_argument("--crossover", type=_crossover, default=_UNSET,
                   metavar="RAD_S",
                   help="desired crossover ω0 of the Kalman filter loop, sets μ (default "
                        f"{ref['crossover_rad_s']:g}; the thesis's {th['crossover_rad_s']:g})")
    p.add_argument("--q", type=_q, default=_UNSET, metavar="Q|auto",
                   help=f"CARE weight q (default {ref['q']:g}; the thesis's {th['q']:g}); "
                        "'auto' chooses q for --t-crossover")
    p.add_argument("--t-crossover", type=_crossover, default=0.075,
                   metavar="RAD_S",
                   help="target crossover of T(s) with --q auto (default 0.075)")
    p.add_argument("--scaling", type=_scaling, default=_UNSET,
                   metavar="reference|thesis|auto|auto-pow10|S1,S2",
                   help="output scaling: the reference designs' (default: ψ̇-ż auto, r-θ "
                        "thesis), the thesis's own Sy⁻¹ (r-θ 10,1; ψ̇-ż 10 and 0.01 per ft/s), "
                        "automatic (the rule of 4.3 with this plant's exact separation), the same "
                        "rounded to powers of ten, or the diagonal of Sy⁻¹ in SI")
    p.add_argument("--shaping", choices=SHAPINGS, default="thesis",
                   help="units and order of loop shaping and scaling: 'thesis' (default; L and "
                        "the separation in the thesis's ft/s units, re-shaped after scaling), "
                        "'si' (the same in SI), 'keep-L' (the unscaled L kept, 3-14 literally)")
    p.add_argument("--off-nominal-rudder-deg", type=bounded(-90.0, 90.0, "deg"), default=8.0,
                   help="rudder of the off-nominal linearization for the E_pre test (default 8)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_spec_argument(p)
    p.set_defaults(func=cmd_design)
