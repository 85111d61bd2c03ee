"""The null-space dither that excites the effectiveness estimate: no net τ, within the limits,
on the judged thrusters of both frames, and only with the estimate on."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.allocation import ThrustAllocator
from autopilot.health.effectiveness import judged_thrusters
from autopilot.health.excitation import NullSpaceDither, dither_share
from hal.vehicle import load_vehicle


def _dither(frame: str, share: float = 0.05) -> tuple[ThrustAllocator, NullSpaceDither]:
    vehicle = load_vehicle(frame)
    allocator = ThrustAllocator.from_vehicle(vehicle)
    return allocator, NullSpaceDither(judged_thrusters(vehicle), allocator.low_n,
                                      allocator.high_n, share)


@pytest.mark.parametrize("frame", ["ukwial", "bluerov2_heavy"])
def test_the_dither_moves_the_four_horizontal_thrusters_alike_and_nothing_else(frame):
    allocator, dither = _dither(frame)
    d = dither.direction(allocator.null_space)
    np.testing.assert_allclose(np.abs(d[:4]), 1.0, atol=1e-9)
    np.testing.assert_allclose(d[4:], 0.0, atol=1e-9)
    np.testing.assert_allclose(allocator.B @ d, 0.0, atol=1e-9)


@pytest.mark.parametrize("frame", ["ukwial", "bluerov2_heavy"])
def test_the_dithered_thrusts_give_the_same_tau_within_the_limits(frame):
    """Over a period, with a weak thruster in P and a demand that puts thrusters at a limit."""
    allocator, dither = _dither(frame)
    allocator.set_effectiveness([1.0, 1.0, 0.5] + [1.0] * (allocator.thruster_count - 3))
    limit = float(np.min(np.minimum(allocator.high_n, -allocator.low_n)))
    B_p = allocator.B * allocator.P[None, :]
    moved = 0.0
    for tau in ([0.5 * limit, 0.2 * limit, 0.0, 0.0, 0.0, 0.05 * limit],
                [100.0 * limit, 0.0, 0.0, 0.0, 0.0, 0.0]):
        result = allocator.allocate(tau)
        for k in range(40):
            f = dither.apply(0.05 * k, result.thrust_n, allocator.null_space)
            np.testing.assert_allclose(B_p @ f, result.tau_achieved, atol=1e-6)
            assert np.all(f <= allocator.high_n + 1e-9) and np.all(f >= allocator.low_n - 1e-9)
            moved = max(moved, float(np.abs(f - result.thrust_n).max()))
    assert moved == pytest.approx(2 * 0.05 * limit)        # the weak thruster moves twice as far


def test_the_dither_is_off_without_the_estimate():
    assert dither_share({"THR_EFF_DITHER": 0.1}, enabled=False) == 0.0
    assert dither_share({"THR_EFF_DITHER": 0.1}, enabled=True) == 0.1
    allocator, dither = _dither("ukwial", share=0.0)
    f = allocator.allocate([100.0, 0.0, 0.0, 0.0, 0.0, 0.0]).thrust_n
    np.testing.assert_array_equal(dither.apply(0.5, f, allocator.null_space), f)


def test_no_dither_while_the_horizontal_thrusters_are_idle():
    """Diving, or holding still in slack water: a thruster that is not used is not judged."""
    allocator, dither = _dither("ukwial")
    f = allocator.allocate([10.0, 0.0, 200.0, 0.0, 0.0, 0.0]).thrust_n     # 2.9 N each
    np.testing.assert_array_equal(dither.apply(0.5, f, allocator.null_space), f)
