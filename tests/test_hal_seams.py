"""The shared time seams and frame maths of ``hal``: Periodic's written semantics, the clocks,
rotations and quaternions against each other."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hal.frames import (
    depth_from_pressure_m,
    euler_from_quaternion,
    euler_rate_matrix,
    pressure_at_depth_hpa,
    quaternion_from_euler,
    rotation_ned_from_body,
    wrap_pi,
)
from hal.timing import Clock, LockstepClock, Periodic, WallClock

angles = st.floats(-math.pi, math.pi)
pitches = st.floats(-1.5, 1.5)


def test_periodic_fires_first_at_first_s_then_on_its_grid() -> None:
    tick = Periodic(10.0, first_s=1.0)
    assert [t for t in (0.0, 0.99, 1.0, 1.05, 1.1, 1.15, 1.2) if tick.due(t)] == [1.0, 1.1, 1.2]


def test_periodic_says_when_it_fires_next() -> None:
    tick = Periodic(50.0)
    assert tick.due(0.0) and tick.next_s == 0.02
    assert tick.fires_from_s == 0.02 - tick.tolerance_s
    assert not tick.due(math.nextafter(tick.fires_from_s, 0.0)) and tick.due(tick.fires_from_s)


def test_periodic_after_a_stall_fires_once_and_keeps_its_grid() -> None:
    tick = Periodic(10.0)
    assert tick.due(0.0)
    assert tick.due(0.55) and not tick.due(0.56)
    assert tick.next_s == pytest.approx(0.6)


def test_periodic_does_not_drift_over_an_hour_at_400_hz() -> None:
    tick = Periodic(50.0)
    fired = sum(tick.due(k / 400.0) for k in range(400 * 3600))
    assert fired == 50 * 3600


@pytest.mark.parametrize("rate", [0.0, -1.0, math.nan, math.inf])
def test_periodic_refuses_a_rate_without_meaning(rate: float) -> None:
    with pytest.raises(ValueError, match="must be a finite number > 0"):
        Periodic(rate)


def test_lockstep_clock_never_goes_backwards() -> None:
    clock = LockstepClock()
    clock.set_s(2.5)
    with pytest.raises(ValueError):
        clock.set_s(2.0)
    with pytest.raises(ValueError):
        clock.set_s(math.nan)
    assert clock.now_s() == 2.5
    assert isinstance(clock, Clock) and isinstance(WallClock(), Clock)


@given(angles, pitches, angles)
def test_quaternion_and_rotation_agree(phi: float, theta: float, psi: float) -> None:
    w, x, y, z = quaternion_from_euler(phi, theta, psi)
    from_q = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    np.testing.assert_allclose(from_q, rotation_ned_from_body(phi, theta, psi), atol=1e-12)
    back = euler_from_quaternion((w, x, y, z))
    assert abs(wrap_pi(back[0] - phi)) < 1e-9           # roll ±π are one angle
    assert back[1] == pytest.approx(theta, abs=1e-9)
    assert abs(wrap_pi(back[2] - psi)) < 1e-9


@given(angles, pitches, angles, st.tuples(*[st.floats(-2, 2)] * 3))
def test_euler_rates_integrate_the_rotation(phi: float, theta: float, psi: float,
                                            omega: tuple[float, float, float]) -> None:
    dt = 1e-6
    r0 = rotation_ned_from_body(phi, theta, psi)
    rates = euler_rate_matrix(phi, theta) @ np.array(omega)
    r1 = rotation_ned_from_body(*(np.array([phi, theta, psi]) + dt * rates))
    wx, wy, wz = omega
    skew = np.array([[0, -wz, wy], [wz, 0, -wx], [-wy, wx, 0]])
    np.testing.assert_allclose((r1 - r0) / dt, r0 @ skew, atol=1e-4)


@given(st.floats(-1e3, 1e3))
def test_wrap_pi_range(angle: float) -> None:
    wrapped = wrap_pi(angle)
    assert -math.pi < wrapped <= math.pi
    assert math.isclose(math.cos(wrapped), math.cos(angle), abs_tol=1e-9)


def test_depth_and_pressure_are_inverse() -> None:
    assert pressure_at_depth_hpa(10.0) == pytest.approx(1013.25 + 1025 * 9.80665 * 10 / 100)
    assert depth_from_pressure_m(pressure_at_depth_hpa(37.5, density_kg_m3=997.0),
                                 density_kg_m3=997.0) == pytest.approx(37.5)
