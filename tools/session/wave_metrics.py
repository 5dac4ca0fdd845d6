"""The metrics of section 2.5's wave requirement (`2.5-waves`) over a run in a sea: "it is
desired that the ship actuators do not respond to normal environmental disturbances", waves met
at 0.13–9.5 rad/s of encounter. A pure function of the run's record, for the requirement and
the campaign to judge: the fins' angle and rate RMS, the fins' power in the encounter band, the
depth and pitch RMS and the worst (shallowest) depth.
"""

from __future__ import annotations

import math

import numpy as np

from finhil.plant.dynamics import STATE_INDEX

ENCOUNTER_BAND_RAD_S = (0.13, 9.5)  # thesis 2.5: the waves' encounter frequencies


def band_power(x: np.ndarray, dt: float, band: tuple[float, float]) -> float:
    """The variance of x carried by angular frequencies within `band` (rad/s): the one-sided
    periodogram of x less its linear trend, Hann-windowed (so that a slow drift does not leak
    into the band) and scaled by the window's mean square (the whole axis is then ≈ var(x))."""
    x = np.asarray(x, dtype=float)
    n = x.size
    if n < 2:
        return 0.0
    i = np.arange(n)
    x = x - np.polyval(np.polyfit(i, x, 1), i)
    win = np.hanning(n)
    spec = np.abs(np.fft.rfft(x * win)) ** 2 / (n * n * np.mean(win * win))
    spec[1:(n + 1) // 2] *= 2.0  # one-sided: every bin but DC (and Nyquist for even n) twice
    w = 2.0 * math.pi * np.fft.rfftfreq(n, dt)
    inside = (w >= band[0]) & (w <= band[1])
    return float(spec[inside].sum())


def wave_metrics(t: np.ndarray, fins_rad: np.ndarray, fin_rate_rad_s: np.ndarray,
                 depth_m: np.ndarray, theta_rad: np.ndarray,
                 fin_names: tuple[str, ...] = ("stern", "sail", "rudder"),
                 band: tuple[float, float] = ENCOUNTER_BAND_RAD_S,
                 skip_s: float = 0.0, hull_top_m: float | None = None) -> dict:
    """Per fin: angle RMS about its mean (deg), rate RMS (deg/s), the angle's power in the
    encounter band (deg²) and its share of the angle's variance; depth RMS about the mean (m),
    the shallowest and deepest depth (m), pitch RMS about the mean (deg). `skip_s`: the start
    left out (the transient of entering the sea). `hull_top_m`: how far the hull's top stands
    above the depth's reference (its axis): with it, `broached` says whether the hull broke the
    surface (the plant has no free surface: what follows a broach is outside its model).
    Records are sampled at a fixed step."""
    t = np.asarray(t, dtype=float)
    keep = t >= t[0] + skip_s
    if np.count_nonzero(keep) < 2:
        raise ValueError(f"fewer than two samples after the first {skip_s:g} s")
    dt = float(np.median(np.diff(t)))
    fins = np.asarray(fins_rad, dtype=float)[keep]
    rates = np.asarray(fin_rate_rad_s, dtype=float)[keep]
    depth = np.asarray(depth_m, dtype=float)[keep]
    theta = np.asarray(theta_rad, dtype=float)[keep]
    deg = 180.0 / math.pi
    out: dict = {"band_rad_s": list(band), "duration_s": float(t[keep][-1] - t[keep][0])}
    for i, name in enumerate(fin_names):
        a = fins[:, i]
        var = float(np.var(a))
        bp = band_power(a, dt, band)
        out[name] = {"angle_rms_deg": math.sqrt(var) * deg,
                     "rate_rms_deg_s": float(np.sqrt(np.mean(rates[:, i] ** 2))) * deg,
                     "band_power_deg2": bp * deg * deg,
                     "band_share": bp / var if var > 0 else 0.0}
    out["depth_rms_m"] = float(np.std(depth))
    out["depth_min_m"] = float(np.min(depth))
    out["depth_max_m"] = float(np.max(depth))
    out["pitch_rms_deg"] = float(np.std(theta)) * deg
    if hull_top_m is not None:
        out["broached"] = bool(out["depth_min_m"] - hull_top_m < 0.0)
    return out


def run_sea_metrics(plant_node, vehicle, skip_s: float = 60.0) -> dict:
    """`wave_metrics` of a HIL run from its plant node's records (the summary's `sea`): the hull's
    top above its axis from the vehicle's widest cross-flow station."""
    rec = plant_node.rec
    x = np.array(rec.state)
    t = np.array(rec.t)
    top = max(vehicle.crossflow.breadth_m) / 2
    skip = min(skip_s, max(0.0, float(t[-1] - t[0]) / 2))
    return wave_metrics(t, np.array(rec.fins), np.array(rec.fin_rate), x[:, STATE_INDEX["z"]],
                        x[:, STATE_INDEX["theta"]], skip_s=skip, hull_top_m=top)
