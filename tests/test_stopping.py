"""The stopping point, the braking path and the stick's shaped target (autopilot.control.stopping)
on their own: where a brake ends, how fast a rate may change, what is refused."""

from __future__ import annotations

import math

import pytest

from autopilot.control.stopping import Brake, ShapedTarget, stopping_point


def test_a_brake_ends_at_the_stopping_point_with_its_lag_and_holds_there() -> None:
    """Released at 20 m going 0.5 m/s, braked at 1 m/s² through a 0.2 s lag: the path starts at
    the vehicle at its rate, the brake is commanded at once for 0.5 s, and the path, lagging
    it, comes to rest at the stopping point 0.5·0.2 + 0.5²/2 m on."""
    brake = Brake((20.0,), (0.5,), 1.0, lag_s=0.2)
    assert stopping_point((20.0,), (0.5,), 1.0, lag_s=0.2) == pytest.approx((20.225,))
    assert brake.at(0.0) == ((20.0,), (0.5,), (-1.0,))
    position, rate, accel = brake.at(0.1)
    assert 20.0 + 0.1 * 0.45 < position[0] < 20.05 and 0.45 < rate[0] < 0.5   # turning in
    assert accel == (-1.0,) and brake.at(0.5)[2] == (0.0,)                    # command ends
    position, rate, _ = brake.at(30.0)
    assert position == pytest.approx((20.225,)) and rate == pytest.approx((0.0,))
    without_lag = Brake((20.0,), (0.5,), 1.0)
    assert without_lag.at(0.5) == ((pytest.approx(20.125),), (0.0,), (0.0,))


def test_a_brake_in_two_axes_goes_straight_along_the_velocity() -> None:
    brake = Brake((0.0, 0.0), (0.6, 0.8), 2.0)
    assert brake.stop == pytest.approx((0.15, 0.2))
    (north, east), _, (an, ae) = brake.at(0.1)
    assert east / north == pytest.approx(0.8 / 0.6) and math.hypot(an, ae) == pytest.approx(2.0)


def test_the_shaped_target_turns_its_rate_at_the_limit_and_integrates_it() -> None:
    target = ShapedTarget((5.0,))
    for _ in range(25):                                          # 0.5 s at 1 m/s²
        target.step((-0.5,), 1.0, 0.02)
    assert target.rate == pytest.approx((-0.5,))
    assert target.position == pytest.approx((5.0 - 0.125,))       # v²/2a while ramping up
    target.step((-0.5,), 1.0, 0.02)
    assert target.accel == (0.0,)


def test_bad_limits_are_refused_with_the_reason() -> None:
    with pytest.raises(ValueError, match="braking acceleration must be > 0"):
        Brake((0.0,), (1.0,), 0.0)
    with pytest.raises(ValueError, match="lag must be"):
        Brake((0.0,), (1.0,), 1.0, lag_s=-0.1)
    with pytest.raises(ValueError, match="acceleration limit must be > 0"):
        ShapedTarget((0.0,)).step((1.0,), math.nan, 0.02)
    with pytest.raises(ValueError, match="axes"):
        ShapedTarget((0.0, 0.0), (1.0,))
