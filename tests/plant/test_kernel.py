"""The compiled plant kernel (issue 21 §3): the same floats as the Python reference, bit for bit
— every right-hand side, every RK4 step and every servo sub-step on random states (hypothesis),
and every test trajectory (straight, turning, stepped and swept fins, a dive, both shipped
vehicles) — so within 1e-12 relative a fortiori; the reference stays and can be forced."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vehicle_support import SPEED_MPS, TURN_RUDDER_RAD

from finhil.plant import kernel
from finhil.plant import trim as trim_mod
from finhil.plant.dynamics import Plant
from finhil.plant.integrate import rk4_step, rk4_step_reference, simulate
from finhil.plant.servo import FinServo, _substeps, substeps_reference
from finhil.plant.vehicle import load

VEHICLES = ("npsauv2", "thesis-30kt")
REL = 1e-12  # the bound; the kernel meets it with zero difference


def _plants(name: str) -> tuple[Plant, Plant]:
    v = load(name)
    return Plant(v), Plant(v, kernel=False)


@pytest.fixture(scope="module", params=VEHICLES)
def pair(request) -> tuple[Plant, Plant]:
    return _plants(request.param)


def test_the_kernel_is_in_use_here():
    """numba is a dependency: the suite runs the compiled kernel (or says why not)."""
    assert kernel.available(), kernel.why_not()
    fast, ref = _plants("npsauv2")
    assert fast.compiled() is not None and ref.compiled() is None


def _close(a, b) -> bool:
    return all(x == y or abs(x - y) <= REL * max(abs(x), abs(y)) for x, y in zip(a, b,
                                                                                strict=True))


states = st.tuples(st.floats(-2.0, 20.0), *[st.floats(-1.0, 1.0)] * 5,
                   st.floats(-1.2, 1.2), st.floats(-1.2, 1.2),
                   st.floats(-1e4, 1e4), st.floats(-1e4, 1e4), st.floats(0.0, 1e3),
                   st.floats(-10.0, 10.0))
controls = st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5),
                     st.floats(-30.0, 30.0))


@settings(max_examples=300, deadline=None)
@given(x=states, u=controls, dt=st.sampled_from([0.1, 0.05, 0.02, 0.3]))
def test_rhs_and_rk4_step_are_the_reference_bit_for_bit(pair, x, u, dt):
    fast, ref = pair
    x, u = list(x), list(u)
    k = fast.compiled()
    f_ref = ref.f(x, u)
    assert k.f(x, u) == f_ref and _close(k.f(x, u), f_ref)
    step_ref = rk4_step_reference(ref, x, u, dt)
    assert rk4_step(fast, x, u, dt) == step_ref
    assert rk4_step(ref, x, u, dt) == step_ref  # a plant without the kernel: the reference


def _schedules(plant: Plant, speed: float, rudder: float):
    """Test trajectories: (x0, controls, seconds) — straight, the design turn, fins stepped at
    10 s, fins swept sinusoidally, a dive on the stern planes."""
    straight = trim_mod.straight(plant, speed)
    x0 = [float(a) for a in straight.state]
    c0 = [float(c) for c in straight.controls]
    turn = list(c0)
    turn[2] = rudder

    def stepped(t):
        return [c0[0] + (0.05 if t >= 10 else 0.0), c0[1], c0[2] - (0.08 if t >= 10 else 0.0),
                c0[3]]

    def swept(t):
        return [c0[0] + 0.1 * math.sin(0.3 * t), 0.0, c0[2] + 0.15 * math.sin(0.21 * t + 1),
                c0[3] * (1 + 0.2 * math.sin(0.05 * t))]

    def dive(t):
        return [c0[0] - 0.12 if t < 60 else c0[0] + 0.1, c0[1], c0[2], c0[3]]

    return [(x0, c0, 60.0), (x0, turn, 300.0), (x0, stepped, 120.0), (x0, swept, 300.0),
            (x0, dive, 200.0)]


@pytest.mark.parametrize("name", VEHICLES)
def test_every_test_trajectory_is_the_reference_bit_for_bit(name):
    fast, ref = _plants(name)
    v = fast.vehicle
    for x0, ctrl, seconds in _schedules(ref, v.design_speed_mps if name != "npsauv2"
                                        else SPEED_MPS, math.radians(v.design_rudder_deg)
                                        if name != "npsauv2" else TURN_RUDDER_RAD):
        for dt in (0.1, 0.05):
            _, xs, us = simulate(fast, x0, ctrl, seconds, dt)
            _, xs2, us2 = simulate(ref, x0, ctrl, seconds, dt)
            assert np.all(np.isfinite(xs))
            assert np.array_equal(xs, xs2) and np.array_equal(us, us2)
            scale = np.maximum(np.abs(xs), np.abs(xs2))
            assert np.all(np.abs(xs - xs2) <= REL * scale)


@settings(max_examples=300, deadline=None)
@given(a=st.floats(-0.6, 0.6), r=st.floats(-0.3, 0.3), target=st.floats(-1.0, 1.0),
       wn=st.floats(0.2, 5.0), z=st.floats(0.1, 1.5), rmax=st.floats(0.01, 0.5),
       lim=st.floats(0.05, 0.6), h=st.sampled_from([0.005, 0.0025, 0.01]),
       n=st.integers(1, 40))
def test_servo_substeps_are_the_reference_bit_for_bit(a, r, target, wn, z, rmax, lim, h, n):
    assert _substeps()(a, r, target, wn, z, rmax, lim, h, n) == substeps_reference(
        a, r, target, wn, z, rmax, lim, h, n)


def test_servo_takes_integer_angles(vehicle):
    """A servo started at an integer angle (a test's 0) runs the kernel like a float one."""
    fin = vehicle.fins["rudder"]
    a, b = FinServo(fin, 0, 0), FinServo(fin, 0.0, 0.0)
    a.command_received(0.1)
    b.command_received(0.1)
    assert a.advance(0.1) == b.advance(0.1) and (a.angle, a.rate) == (b.angle, b.rate)


def test_the_reference_can_be_forced(monkeypatch):
    monkeypatch.setenv(kernel.ENV, "python")
    assert not kernel.available() and kernel.why_not() == f"{kernel.ENV}=python"
    assert Plant(load("npsauv2")).compiled() is None
