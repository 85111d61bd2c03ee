"""Allocation with thruster effectiveness: P = diag(e) generalises the binary readiness mask.

The allocator then uses the paper's SVD method on T·diag(e) (eq. 4.6 on the weighted T), with
the commanded thrusts within the thrusters' limits; e is held in levels of EFFECTIVENESS_STEP
with a hysteresis of one step, and each level's decomposition is cached.
"""

import numpy as np
import pytest

from autopilot.allocation import EFFECTIVENESS_STEP, AllocationError, Form, ThrustAllocator
from hal.vehicle import load_vehicle
from tests.test_allocation import PAPER_T, paper_allocator, tau_of


def test_a_thruster_at_half_effectiveness_is_allocated_on_the_weighted_T_by_eq_4_6():
    allocator = paper_allocator()
    assert allocator.set_effectiveness([1.0, 1.0, 0.5, 1.0])
    tau_xyn = np.array([320.0, -140.0, 60.0])
    result = allocator.allocate(tau_of(tau_xyn))
    weighted = PAPER_T * np.array([1.0, 1.0, 0.5, 1.0])
    U, sigma, Vt = np.linalg.svd(weighted)
    S_star = np.zeros((4, 3))
    S_star[:3, :3] = np.diag(1.0 / sigma)
    np.testing.assert_allclose(result.thrust_n, Vt.T @ S_star @ U.T @ tau_xyn, atol=1e-9)
    np.testing.assert_allclose(weighted @ result.thrust_n, tau_xyn, atol=1e-9)   # e·f meets τ
    assert allocator.forms == (Form.EQ_4_6,)
    assert 0.0 < abs(result.thrust_n[2]) < abs(np.linalg.pinv(PAPER_T) @ tau_xyn)[2] * 2
    np.testing.assert_allclose(allocator.P, [1.0, 1.0, 0.5, 1.0])


def test_binary_effectiveness_is_the_readiness_mask_exactly():
    by_mask, by_effectiveness = paper_allocator(), paper_allocator()
    by_mask.set_readiness([True, True, False, True])
    by_effectiveness.set_effectiveness([1.0, 1.0, 0.0, 1.0])
    tau = tau_of([200.0, 90.0, -40.0])
    np.testing.assert_array_equal(by_mask.allocate(tau).thrust_n,
                                  by_effectiveness.allocate(tau).thrust_n)
    assert by_effectiveness.forms == (Form.EQ_4_10,)


def test_effectiveness_moves_only_by_more_than_a_step_and_levels_are_cached():
    allocator = paper_allocator()
    assert not allocator.set_effectiveness([1.0, 1.0, 1.0 - EFFECTIVENESS_STEP, 1.0])
    assert allocator.set_effectiveness([1.0, 1.0, 0.9, 1.0])
    np.testing.assert_allclose(allocator.effectiveness, [1.0, 1.0, 0.9, 1.0])
    level_09 = allocator._solution
    assert not allocator.set_effectiveness([1.0, 1.0, 0.87, 1.0])       # within a step: kept
    assert allocator.set_effectiveness([1.0, 1.0, 0.61, 1.0])
    np.testing.assert_allclose(allocator.effectiveness, [1.0, 1.0, 0.6, 1.0])
    assert allocator.set_effectiveness([1.0, 1.0, 0.9, 1.0])
    assert allocator._solution is level_09


def test_a_failed_thruster_stays_out_whatever_its_effectiveness():
    allocator = paper_allocator()
    allocator.set_readiness([True, False, True, True])
    allocator.set_effectiveness([1.0, 0.5, 0.5, 1.0])
    np.testing.assert_allclose(allocator.P, [1.0, 0.0, 0.5, 1.0])
    assert allocator.allocate(tau_of([100.0, 30.0, 10.0])).thrust_n[1] == 0.0
    allocator.set_readiness([True, True, True, True])
    np.testing.assert_allclose(allocator.P, [1.0, 0.5, 0.5, 1.0])


def test_saturated_demand_reports_what_the_weak_thruster_really_gives():
    vehicle = load_vehicle("bluerov2_heavy")
    allocator = ThrustAllocator.from_vehicle(vehicle)
    e = np.array([1.0, 1.0, 0.5, 1.0, 1.0, 1.0, 1.0, 1.0])
    allocator.set_effectiveness(e)
    tau = np.array([400.0, 150.0, 20.0, 0.0, 0.0, 30.0])          # far beyond what it can give
    result = allocator.allocate(tau)
    low, high = vehicle.thrust_limits_n
    assert np.all(result.thrust_n <= high + 1e-9) and np.all(result.thrust_n >= low - 1e-9)
    np.testing.assert_allclose(result.tau_achieved,
                               vehicle.configuration_matrix() @ (e * result.thrust_n), atol=1e-9)
    assert not result.attainable and 0.0 < result.scale < 1.0


@pytest.mark.parametrize("bad", [[1.0, 1.0, 1.0], [1.0, 1.0, 1.2, 1.0], [1.0, -0.1, 1.0, 1.0],
                                 [1.0, np.nan, 1.0, 1.0], ["a", "b", "c", "d"]])
def test_bad_effectiveness_is_refused_and_changes_nothing(bad):
    allocator = paper_allocator()
    allocator.set_effectiveness([1.0, 1.0, 0.5, 1.0])
    with pytest.raises(AllocationError):
        allocator.set_effectiveness(bad)
    np.testing.assert_allclose(allocator.effectiveness, [1.0, 1.0, 0.5, 1.0])
