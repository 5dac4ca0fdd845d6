"""Fin servos and sensors of the plant emulator (issue 7 §1): the truth models, alone.

The servo is checked against the exact solution of its own equation (a damped second-order step
response, ζ and ωn from the vehicle file), its rate and deflection limits against the vehicle
file's numbers, and its command-timeout behaviours period by period. The sensors are checked
against the state they measure (eqs. 2-13 and 2-14 written out here, not imported) and their
error models against their parameters.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from finhil.plant.sensors import CHANNELS, SensorSuite, truth
from finhil.plant.servo import TIMEOUT_BEHAVIOURS, FinServo
from finhil.plant.vehicle import Fin, Sensor, load

PERIOD_S = 0.1  # the control period the plant advances its servos by
TAU = 2.0 * math.pi
VEHICLE = load("thesis-30kt")  # the thesis's boat: its rate limits are the ones issue 7 names
FINS = ("stern", "rudder")


def exact_step(t: float | np.ndarray, step: float, wn: float, zeta: float) -> np.ndarray:
    """δ(t) of δ̈ = ωn²(δc − δ) − 2ζωn δ̇ from rest at 0 for a step δc = step (ζ < 1)."""
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    t = np.asarray(t, dtype=float)
    return step * (1.0 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(
        1.0 - zeta * zeta) * np.sin(wd * t)))


def unlimited(fin: Fin) -> Fin:
    """The same servo with its rate and deflection limits far away (10 rad/s, 1.5 rad)."""
    return dataclasses.replace(fin, rate_limit_rad_s=10.0, max_deflection_rad=1.5)


def drive(servo: FinServo, command: float | None, periods: int) -> list[float]:
    """Advance `periods` periods, sending `command` each period (None: no FIN_CMD); returns the
    angle at the end of each period."""
    out = []
    for _ in range(periods):
        if command is not None:
            servo.command_received(command)
        servo.advance(PERIOD_S)
        out.append(servo.angle)
    return out


# ------------------------------------------------------------------------------- the servo


def test_vehicle_file_servo_numbers() -> None:
    """The thesis's servo (4.1) as the vehicle file gives it: ζ = 0.9, rate limits 7 °/s
    (rudder) and 6 °/s (stern planes). The tests below read the numbers from the file."""
    f = VEHICLE.fins
    assert f["rudder"].damping_ratio == f["stern"].damping_ratio == 0.9
    assert math.degrees(f["rudder"].rate_limit_rad_s) == pytest.approx(7.0, abs=1e-12)
    assert math.degrees(f["stern"].rate_limit_rad_s) == pytest.approx(6.0, abs=1e-12)


@pytest.mark.parametrize("fin_name", FINS)
@pytest.mark.parametrize("step", [0.1, -0.05])
def test_step_response_matches_exact_solution(fin_name: str, step: float) -> None:
    """The docstring's claim: with the limits far away, the angle at every period end over 30 s
    is within 0.5 % of the step of the exact second-order response (semi-implicit Euler at 20
    substeps has a first-order global error ≈ ωn h ≈ 0.2 % here; 10 substeps would roughly
    double it, 5 would break the bound)."""
    fin = unlimited(VEHICLE.fins[fin_name])
    servo = FinServo(fin, 0.0, 0.0)
    angles = np.array(drive(servo, step, 300))
    t = PERIOD_S * np.arange(1, 301)
    exact = exact_step(t, step, fin.natural_frequency_rad_s, fin.damping_ratio)
    err = np.abs(angles - exact).max() / abs(step)
    assert err < 0.005, f"{fin_name}: max error {100 * err:.3f} % of the step"
    assert not servo.flags.rate_limited and not servo.flags.position_limited
    # the response really is the second-order one: it rises, overshoots by ζ = 0.9's 0.15 %
    # (exp(−ζπ/√(1−ζ²)) = 0.0015) and settles, so a first-order lag would fail the bound above
    assert angles[-1] == pytest.approx(step, rel=1e-4)


@pytest.mark.parametrize("fin_name", FINS)
def test_mean_angle_is_the_period_average(fin_name: str) -> None:
    """advance() returns the mean angle over the period (what the plant integrates with): it
    lies between the start and end angles while the fin moves one way, and matches the exact
    solution's average over the period (Simpson on 201 points) within 0.5 % of the step."""
    fin = unlimited(VEHICLE.fins[fin_name])
    servo = FinServo(fin, 0.0, 0.0)
    step = 0.1
    wn, z = fin.natural_frequency_rad_s, fin.damping_ratio
    rising = 0
    for k in range(100):
        start, rate0 = servo.angle, servo.rate
        servo.command_received(step)
        mean = servo.advance(PERIOD_S)
        end = servo.angle
        if k == 0 or (rate0 > 0 and servo.rate > 0):  # rising all through the period
            assert start < mean < end, f"period {k}: {start} {mean} {end}"
            rising += 1
        tt = np.linspace(k * PERIOD_S, (k + 1) * PERIOD_S, 201)
        y = exact_step(tt, step, wn, z)
        exact_mean = (y[0] + y[-1] + 4 * y[1:-1:2].sum() + 2 * y[2:-1:2].sum()) / 600.0
        assert abs(mean - exact_mean) < 0.005 * step, f"period {k}"
    assert rising > 30  # the rise takes ~5 s (the peak is at π/ωd = 5.2 s for the stern)


@pytest.mark.parametrize("fin_name", FINS)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_big_step_is_rate_limited_at_the_vehicle_rate(fin_name: str, sign: float) -> None:
    """A 20° step: the fin moves at exactly the file's rate limit (7 °/s rudder, 6 °/s stern)
    for several periods, never faster, and the flag is set while it does; 30 s later it has
    arrived and the flag is clear."""
    fin = VEHICLE.fins[fin_name]
    servo = FinServo(fin, 0.0, 0.0)
    angles = [0.0]
    flags = []
    rates = []
    for _ in range(300):
        servo.command_received(sign * math.radians(20.0))
        servo.advance(PERIOD_S)
        angles.append(servo.angle)
        flags.append(servo.flags.rate_limited)
        rates.append(servo.rate)
    speed = np.abs(np.diff(angles)) / PERIOD_S
    rmax = fin.rate_limit_rad_s
    assert speed.max() <= rmax * (1 + 1e-12)
    assert np.abs(rates).max() <= rmax * (1 + 1e-12)
    at_limit = np.isclose(speed, rmax, rtol=1e-9, atol=0.0)
    assert at_limit.sum() >= 3, f"{fin_name}: at the rate limit for {at_limit.sum()} periods"
    # every period spent wholly at the limit reports it
    assert all(flags[k] for k in np.nonzero(at_limit)[0])
    # and the flag is not stuck: it is clear once the fin has arrived
    assert not flags[-1]
    assert servo.angle == pytest.approx(sign * math.radians(20.0), abs=1e-6)


@pytest.mark.parametrize("fin_name", FINS)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_deflection_limit_holds(fin_name: str, sign: float) -> None:
    """A command of 2 rad (beyond every limit): the command is clamped, the angle never passes
    the deflection limit, ends exactly on it, and the position flag is set when it gets there."""
    fin = VEHICLE.fins[fin_name]
    lim = fin.max_deflection_rad
    servo = FinServo(fin, 0.0, 0.0)
    angles = []
    pos_flags = []
    for _ in range(1000):
        servo.command_received(sign * 2.0)
        servo.advance(PERIOD_S)
        angles.append(servo.angle)
        pos_flags.append(servo.flags.position_limited)
    assert servo.command == sign * lim
    assert np.abs(angles).max() <= lim
    assert servo.angle == sign * lim
    assert any(pos_flags)


def test_position_flag_stays_set_while_resting_on_the_limit() -> None:
    """Commanded beyond its limit for 100 s, the rudder sits on its limit for ~90 s: every
    period it spends there must report PosLimited."""
    fin = VEHICLE.fins["rudder"]
    servo = FinServo(fin, 0.0, 0.0)
    resting = 0
    flagged = 0
    for _ in range(1000):
        servo.command_received(2.0)
        start = servo.angle
        servo.advance(PERIOD_S)
        if start == servo.angle == fin.max_deflection_rad:
            resting += 1
            flagged += servo.flags.position_limited
    assert resting > 800
    assert flagged == resting


@pytest.mark.parametrize("behaviour,final", [("hold-then-trim", "trim"),
                                             ("hold-then-centre", "centre"),
                                             ("hold", "hold")])
def test_command_timeout_behaviours(behaviour: str, final: str) -> None:
    """Settled at 5° with trim at 2°, the commands stop. The last command arrived at the start
    of the last commanded period, so at the end of the k-th period without one (k + 1)·0.1 s
    have passed. Timeout 0.45 s and hold 2.0 s (off the 0.1 s grid: unambiguous boundaries):
    k = 1-3 no timeout; from k = 4 (0.5 s > 0.45 s) the flag; through k = 23 (2.4 s) the fin
    holds; from k = 24 (2.5 s > 2.45 s) it goes to trim / centre, or holds for good."""
    fin = VEHICLE.fins["rudder"]
    trim, held = math.radians(2.0), math.radians(5.0)
    servo = FinServo(fin, trim, trim, timeout_s=0.45, hold_s=2.0, behaviour=behaviour)
    drive(servo, held, 200)
    assert servo.angle == pytest.approx(held, abs=1e-9)
    assert not servo.flags.timeout
    timeouts = []
    angles = []
    for _ in range(600):
        servo.advance(PERIOD_S)
        timeouts.append(servo.flags.timeout)
        angles.append(servo.angle)
    assert timeouts[:3] == [False] * 3
    assert all(timeouts[3:])
    assert angles[:23] == pytest.approx([held] * 23, abs=1e-9)  # the hold
    target = {"trim": trim, "centre": 0.0, "hold": held}[final]
    assert angles[-1] == pytest.approx(target, abs=1e-6)
    if final == "hold":
        assert angles == pytest.approx([held] * 600, abs=1e-9)
    else:
        assert abs(angles[23] - held) > 1e-6, "the return starts at k = 24"
        # on its way back the fin obeys its rate limit
        speed = np.abs(np.diff([held, *angles])) / PERIOD_S
        assert speed.max() <= fin.rate_limit_rad_s * (1 + 1e-12)
    # a fresh command ends the timeout at once
    servo.command_received(held)
    servo.advance(PERIOD_S)
    assert not servo.flags.timeout


def test_unknown_timeout_behaviour_is_refused() -> None:
    """A misspelt behaviour is a clear error naming the known ones."""
    with pytest.raises(ValueError, match="hold-then-trim"):
        FinServo(VEHICLE.fins["rudder"], 0.0, 0.0, behaviour="hold-then-center")
    assert "hold-then-centre" in TIMEOUT_BEHAVIOURS


# ----------------------------------------------------------------------------- the sensors


def a_state(psi: float = 0.7) -> list[float]:
    """A 12-element state with every channel nonzero and distinct (u v w p q r φ θ x y z ψ)."""
    return [14.4, 0.69, 0.16, 0.011, 0.003, -0.018, -0.165, 0.021, 120.0, -35.0, 42.5, psi]


def heading_rate_2_13(x: list[float]) -> float:
    """Eq. 2-13 with the standard Euler kinematics: ψ̇ = (q sinφ + r cosφ)/cosθ."""
    q, r, phi, theta = x[4], x[5], x[6], x[7]
    return (q * math.sin(phi) + r * math.cos(phi)) / math.cos(theta)


def depth_rate_2_14(x: list[float]) -> float:
    """Eq. 2-14: ż = −u sinθ + v cosθ sinφ + w cosθ cosφ."""
    u, v, w, phi, theta = x[0], x[1], x[2], x[6], x[7]
    return (-u * math.sin(theta) + v * math.cos(theta) * math.sin(phi)
            + w * math.cos(theta) * math.cos(phi))


def noisy(channel: str, **model: float) -> dict[str, Sensor]:
    """Error models with only `channel` imperfect."""
    return {channel: Sensor(**model)}


def test_truth_channels_from_the_state() -> None:
    """truth(): each channel is its state element, ψ̇ and ż are eqs. 2-13/2-14."""
    x = a_state()
    t = truth(x)
    assert set(t) == set(CHANNELS)
    for name, i in (("u", 0), ("v", 1), ("w", 2), ("p", 3), ("q", 4), ("r", 5), ("phi", 6),
                    ("theta", 7), ("depth", 10), ("psi", 11)):
        assert t[name] == x[i], name
    assert t["psidot"] == pytest.approx(heading_rate_2_13(x), rel=1e-14)
    assert t["depth_rate"] == pytest.approx(depth_rate_2_14(x), rel=1e-14)
    # the roll coupling matters at this state: r alone would be 1.4 % off ψ̇
    assert abs(t["psidot"] - x[5]) > 1e-4


def test_sensors_off_by_default_equal_truth() -> None:
    """The vehicle's suite with its defaults reports the truth exactly, even with models that
    would add noise, bias and quantization if enabled."""
    models = {c: Sensor(noise_std=0.1, bias=0.5, resolution=0.01) for c in CHANNELS}
    for suite in (SensorSuite(VEHICLE.sensors), SensorSuite(models, seed=1)):
        for psi in (0.7, 5.0):
            assert suite.measure(a_state(psi)) == truth(a_state(psi))


def test_noise_is_seeded() -> None:
    """Same seed: the same sequence; another seed: another; the noise is the model's size."""
    models = noisy("r", noise_std=1e-3)

    def seq(seed: int) -> np.ndarray:
        s = SensorSuite(models, seed=seed, enabled=True)
        return np.array([s.measure(a_state())["r"] for _ in range(2000)])

    a, b, c = seq(7), seq(7), seq(8)
    assert np.array_equal(a, b)
    assert not np.any(a == c)
    dev = a - a_state()[5]
    # sample std of 2000 normal draws: within ±10 % of σ at > 5 standard errors (σ/√(2n))
    assert dev.std() == pytest.approx(1e-3, rel=0.1)
    # channels without a model stay exact
    s = SensorSuite(models, seed=7, enabled=True)
    assert s.measure(a_state())["q"] == a_state()[4]


def test_bias_shifts_the_mean() -> None:
    """With bias b and noise σ the mean of n = 4000 readings is truth + b within 5σ/√n."""
    sigma, bias, n = 2e-3, 0.01, 4000
    s = SensorSuite(noisy("depth_rate", noise_std=sigma, bias=bias), seed=3, enabled=True)
    vals = np.array([s.measure(a_state())["depth_rate"] for _ in range(n)])
    expected = depth_rate_2_14(a_state()) + bias
    assert abs(vals.mean() - expected) < 5 * sigma / math.sqrt(n)
    # without noise the bias is exact
    s = SensorSuite(noisy("theta", bias=-0.002), enabled=True)
    assert s.measure(a_state())["theta"] == pytest.approx(a_state()[7] - 0.002, abs=1e-15)


def test_quantization_to_resolution() -> None:
    """Readings are whole multiples of the resolution, the nearest one to truth + bias."""
    res = 0.05
    s = SensorSuite(noisy("depth", resolution=res, bias=0.013), enabled=True)
    for z in np.linspace(0.0, 3.0, 61) + 0.0071:
        x = a_state()
        x[10] = float(z)
        v = s.measure(x)["depth"]
        k = v / res
        assert abs(k - round(k)) < 1e-9, v
        assert abs(v - (z + 0.013)) <= res / 2 + 1e-12


@pytest.mark.parametrize("psi", [0.0, 0.7, TAU - 1e-9, TAU, 7.0, -0.3, -TAU - 0.1, 100.0])
def test_psi_wrapped(psi: float) -> None:
    """ψ is reported in [0, 2π), the same heading as the state's (which is not wrapped), by
    truth and by the enabled suite (whose bias can push it past 2π)."""
    x = a_state(psi)
    t = truth(x)["psi"]
    assert 0.0 <= t < TAU
    assert math.isclose(math.cos(t), math.cos(psi), abs_tol=1e-12)
    assert math.isclose(math.sin(t), math.sin(psi), abs_tol=1e-12)
    s = SensorSuite(noisy("psi", bias=3.5), enabled=True)
    m = s.measure(x)["psi"]
    assert 0.0 <= m < TAU
    assert math.isclose(math.cos(m), math.cos(psi + 3.5), abs_tol=1e-12)


def test_psi_wrap_edge_tiny_negative() -> None:
    """A heading a hair below zero (after turning to port from 0) must still be < 2π."""
    assert truth(a_state(-1e-17))["psi"] < TAU
