"""The telemetry recording's layout: entity paths, series styles, the 3D geometry of the boat and
the rerun blueprint (issue 9 §1).

The blueprint groups the plots by control axis — the heading axis (ψ̇, r and the rudder that
drives them) beside the depth axis (ż, θ, depth and the stern planes) — and puts the 3D views
(track in the earth frame, attitude with the fins at their angles), the health plots (firmware
saturation counters, bus load and rejections, fin limit flags, sail planes) and the event log in a
third column. Units are in the entity names where they are not SI (`_deg`, `_deg_s`): the plots
show degrees, which is what an engineer reads at a glance; the bus carries radians.
"""

from __future__ import annotations

from dataclasses import dataclass

# --- timelines ------------------------------------------------------------------------------
TICK = "tick"  # the SYNC tick (sequence)
SIM_TIME = "sim_time"  # simulated time, s (DIAG_POS_Z.SimTimeMs, else tick x period)
WALL_TIME = "wall_time"  # when the tap saw the period's SYNC (timestamp)

# --- controlled outputs: name → (entity, unit factor from SI, label) --------------------------
OUTPUTS: dict[str, tuple[str, float, str]] = {
    "psidot": ("heading/psidot_deg_s", 57.29577951308232, "dψ/dt (deg/s)"),
    "r": ("heading/r_deg_s", 57.29577951308232, "r (deg/s)"),
    "zdot": ("depth/zdot_m_s", 1.0, "ż (m/s, down +)"),
    "theta": ("depth/theta_deg", 57.29577951308232, "θ (deg)"),
}
FIN_ENTITIES: dict[str, str] = {"rudder": "heading/rudder_deg", "stern": "depth/stern_deg",
                                "sail": "fins/sail_deg"}
FIN_ORDER = ("stern", "rudder", "sail")
FIN_FLAGS = ("rate limited", "position limited", "command timeout")
DEPTH = "depth/depth_m"  # sensor, truth
SEA_ELEVATION = "sea/elevation_m"  # the wave elevation at the boat (m, up +): a run in waves
SEA_HEAVE = "sea/heave_force_n"  # the waves' force along body z (N, down +), at the recorded truth
SEA_PITCH = "sea/pitch_moment_nm"  # the waves' moment about body y (N·m, bow up +)
FIN_LIMITS = "fins/limit_flags"  # per fin in FIN_ORDER: FIN_FLAGS (0/1)
SATURATION = "firmware/saturation"  # SatState, SatRate, SatPos (FW_STATUS, mod 256)
FW_STATE = "firmware/state"
FW_FAULTS = "firmware/faults"
FW_STEP_TIME = "firmware/step_time_us"
FW_ANSWERED = "firmware/answered"  # 1 when FIN_CMD answered this period's SYNC
FW_GAIN_SET = "firmware/gain_set"  # FW_SCHED.Set: a scheduled image's set in use (cell corner)
FW_BLEND = "firmware/blend_weights"  # interpolate: the four corners' weights (gain_set.weights)
BUS_LOAD = "bus/load_percent"
BUS_FRAMES = "bus/frames"
REJECTED = "bus/rejected"  # total, then per reason (bus.codec.REASONS), cumulative
EVENTS = "events"
LINK_SETPOINT = "link/setpoint"  # the ground station's SET_POSITION_TARGET (yaw rate, vz)
LINK_MANUAL = "link/manual_control"  # its MANUAL_CONTROL axes
LINK_PACKETS = "link/packets"  # packets per vehicle second each way, rejections
WORLD = "world"
WORLD_SUB = "world/sub"
WORLD_TRACK = "world/track"
ATTITUDE = "attitude"
BODY = "attitude/body"

# series colours (RGB): commanded, measured/actual, error, truth
COMMANDED = (255, 140, 0)
MEASURED = (31, 119, 180)
ERROR = (214, 39, 40)
TRUTH = (44, 160, 44)


# the boat drawn when no vehicle is named (a bare tap, as in the tests); runs name theirs
DRAWING_LENGTH_M = 90.0


@dataclass(frozen=True)
class BoatShape:
    """A generic submarine drawn from its length: hull ellipsoid, fairwater, stern planes, rudder
    and sail planes (body axes x forward, y starboard, z down; metres). Proportions only: the
    vehicle file has no drawing, and the picture needs none to be read."""

    length_m: float = DRAWING_LENGTH_M

    @property
    def diameter_m(self) -> float:
        return self.length_m / 8.6  # SUBOFF's length-to-diameter ratio

    def hull(self) -> tuple[list[float], list[float]]:
        """(center, half sizes) of the hull ellipsoid."""
        L, D = self.length_m, self.diameter_m
        return [0.0, 0.0, 0.0], [L / 2, D / 2, D / 2]

    def fairwater(self) -> tuple[list[float], list[float]]:
        """(center, half sizes) of the sail (fairwater) box."""
        L, D = self.length_m, self.diameter_m
        h = 0.6 * D
        return [0.22 * L, 0.0, -(D / 2 + h / 2) + 0.05 * D], [0.07 * L, 0.018 * L, h / 2]

    def fins(self) -> dict[str, tuple[list[float], list[float], list[float]]]:
        """Per fin: (hinge position, hinge axis, half sizes of the fin box around its hinge).
        The stern and sail planes turn about the body y axis, the rudder about the body z axis,
        by their actual angle (right-hand rule: the sign of the DBC angle)."""
        L, D = self.length_m, self.diameter_m
        h = 0.6 * D
        return {
            "stern": ([-0.43 * L, 0.0, 0.0], [0.0, 1.0, 0.0], [0.035 * L, D / 2 + 0.09 * L,
                                                              0.004 * L]),
            "rudder": ([-0.45 * L, 0.0, 0.0], [0.0, 0.0, 1.0], [0.035 * L, 0.004 * L,
                                                               D / 2 + 0.08 * L]),
            "sail": ([0.22 * L, 0.0, -(D / 2 + 0.55 * h)], [0.0, 1.0, 0.0],
                     [0.025 * L, 0.018 * L + 0.06 * L, 0.003 * L]),
        }


def blueprint(commanded: tuple[str, ...] = (), duration_s: float | None = None,
              length_m: float = DRAWING_LENGTH_M, sea: bool = False):
    """The default layout of a finhil recording (a `rerun.blueprint.Blueprint`).

    `commanded`: the outputs the operator commands (their plots come first on each axis);
    `duration_s`: the run's simulated length, if known: every plot then shows the whole run
    (0 to duration on `sim_time`) instead of a window around the time cursor; `length_m`: the
    boat's length (the attitude view looks at it from port, a little above); `sea`: a run in
    waves (the depth axis also plots the wave elevation at the boat)."""
    # deferred: rerun, a heavy optional dependency, only when a recording is made
    import rerun.blueprint as rrb
    from rerun.encodings import TimeRange

    B = rrb.TimeRangeBoundary
    whole = TimeRange(start=B.absolute(seconds=0.0), end=B.absolute(seconds=duration_s)) if (
        duration_s) else TimeRange(start=B.infinite(), end=B.infinite())

    def plot(origin: str, name: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=name,
                                  plot_legend=rrb.PlotLegend(corner="LeftTop"),
                                  axis_x=rrb.TimeAxis(view_range=whole))

    def outputs_of(axis: tuple[str, ...]) -> list:
        names = sorted(axis, key=lambda n: n not in commanded)
        return [plot(OUTPUTS[n][0], OUTPUTS[n][2] + (" — commanded, measured, error"
                                                     if n in commanded else " — measured"))
                for n in names]

    heading = rrb.Vertical(*outputs_of(("psidot", "r")),
                           plot(FIN_ENTITIES["rudder"], "rudder (deg) — commanded, actual"),
                           name="heading axis: dψ/dt, r, rudder")
    depth = rrb.Vertical(*outputs_of(("zdot", "theta")),
                         plot(FIN_ENTITIES["stern"], "stern planes (deg) — commanded, actual"),
                         plot(DEPTH, "depth (m, down +)"),
                         *([plot(SEA_ELEVATION, "wave elevation at the boat (m, up +)"),
                            plot(SEA_HEAVE, "wave heave force (N, down +)"),
                            plot(SEA_PITCH, "wave pitch moment (N·m, bow up +)")]
                           if sea else []),
                         name="depth axis: ż, θ, depth, stern planes")
    views3d = rrb.Horizontal(
        rrb.Spatial3DView(origin=WORLD, name="track (N, E, depth ↓)", background=(12, 24, 48)),
        rrb.Spatial3DView(origin=ATTITUDE, name="pitch, roll, fins", background=(12, 24, 48),
                          eye_controls=rrb.EyeControls3D(
                              position=(0.35 * length_m, -1.5 * length_m, -0.35 * length_m),
                              look_target=(0.0, 0.0, 0.0), eye_up=(0.0, 0.0, -1.0))),
    )
    health = rrb.Tabs(
        plot(SATURATION, "compensator saturation counters (FW_STATUS, mod 256)"),
        plot(BUS_LOAD, "bus load (% of bit rate, 1 s window)"),
        plot(REJECTED, "rejected frames (tap's decoder, cumulative)"),
        plot(FIN_LIMITS, "fin rate / position limit and timeout flags"),
        plot(FIN_ENTITIES["sail"], "sail planes (deg)"),
        plot(FW_STATE, "firmware state (0 BOOT 1 STANDBY 2 ACTIVE 3 FAILSAFE)"),
        plot(FW_GAIN_SET, "gain set in use (FW_SCHED: scheduled images)"),
        plot(FW_BLEND, "blend weights of the cell's four corner sets (interpolate)"),
        plot(LINK_SETPOINT, "operator link: setpoints (ground station → vehicle)"),
        plot(LINK_MANUAL, "operator link: joystick (MANUAL_CONTROL)"),
        plot(LINK_PACKETS, "operator link: packets and rejections"),
        name="health",
    )
    events = rrb.TextLogView(origin=EVENTS,
                             name="events: firmware state, faults, bus, operator link")
    right = rrb.Vertical(views3d, health, events, row_shares=[3, 2, 2])
    return rrb.Blueprint(
        rrb.Horizontal(heading, depth, right, column_shares=[1, 1, 1.3]),
        rrb.TimePanel(timeline=SIM_TIME, state="collapsed"),
        collapse_panels=True,
    )
