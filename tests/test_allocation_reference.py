"""The allocator's saturated path pinned to independent references, and its input contract.

References (off the loop path, here only): scipy's HiGHS linear programme for the largest
attainable share λ, SLSQP for the
minimum-norm thrusts within the limits.
"""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, minimize

from autopilot.allocation import (
    AllocationError,
    Form,
    Saturation,
    ThrustAllocator,
    _null_space_move,
    _qp_model,
    facet_gauge,
)
from hal.vehicle import load_vehicle

FRAMES = ("ukwial", "bluerov2_heavy")


def block_targets(allocator: ThrustAllocator, tau: np.ndarray):
    """Per block with a ready thruster: (dofs, ready columns, T, the attainable part of τ)."""
    ready = allocator.readiness
    root_w = np.sqrt(allocator.dof_priority)
    for block in allocator.blocks:
        cols = block.thrusters[ready[block.thrusters]]
        if cols.size == 0:
            continue
        T = allocator.B[np.ix_(block.dofs, cols)]
        w = root_w[block.dofs]
        target = T @ (np.linalg.pinv(w[:, None] * T) @ (w * tau[block.dofs]))
        yield block.dofs, cols, T, target


def lp_scale(T: np.ndarray, low: np.ndarray, high: np.ndarray, target: np.ndarray) -> float:
    """HiGHS: the largest λ ≤ 1 with T f = λ·target for some low ≤ f ≤ high."""
    k = T.shape[1]
    res = linprog(np.r_[np.zeros(k), -1.0], A_eq=np.hstack([T, -target[:, None]]),
                  b_eq=np.zeros(T.shape[0]), bounds=list(zip(low, high, strict=True)) + [(0, 1)],
                  method="highs")
    assert res.status == 0
    return float(res.x[-1])


def assert_within_limits(allocator: ThrustAllocator, f: np.ndarray) -> None:
    assert np.all(f <= allocator.high_n) and np.all(f >= allocator.low_n)
    assert np.all(f[~allocator.readiness] == 0.0)


def assert_scale_matches_the_lp(allocator: ThrustAllocator, tau: np.ndarray) -> None:
    """SCALE: per block λ within 1e-6 of HiGHS's and the block's achieved τ = λ·target."""
    result = allocator.allocate(tau)
    assert_within_limits(allocator, result.thrust_n)
    scales = []
    for dofs, cols, T, target in block_targets(allocator, tau):
        best = lp_scale(T, allocator.low_n[cols], allocator.high_n[cols], target)
        achieved = T @ result.thrust_n[cols]
        tol = 1e-6 * (1.0 + np.abs(target).max())
        np.testing.assert_allclose(achieved, best * target, atol=tol)
        np.testing.assert_allclose(result.tau_achieved[dofs], achieved, atol=1e-9)
        scales.append(best)
    assert result.scale == pytest.approx(min(scales, default=1.0), abs=1e-6)


def box_thrusts(rng, low, high):
    """Thrusts (N) uniform in the box low ≤ f ≤ high, each thruster's share of its limit."""
    share = rng.uniform(-1, 1, size=low.size)
    return np.where(share >= 0, share * high, -share * low)


def thrust_box_demand(allocator, rng, overdrive):
    """τ = overdrive · B P f for f uniform in the box (inside the attainable set at ≤ 1)."""
    f = box_thrusts(rng, allocator.low_n, allocator.high_n)
    return overdrive * (allocator.B @ (f * allocator.readiness))


@pytest.mark.parametrize("frame", FRAMES)
def test_every_readiness_mask_of_the_shipped_frames_scales_as_the_lp(frame):
    allocator = ThrustAllocator.from_vehicle(load_vehicle(frame), saturation=Saturation.SCALE)
    n = allocator.thruster_count
    rng = np.random.default_rng(11)
    for ready in itertools.product((True, False), repeat=n):
        allocator.set_readiness(np.array(ready))
        for overdrive in (0.7, 1.3, 4.0):
            assert_scale_matches_the_lp(allocator, thrust_box_demand(allocator, rng, overdrive))
        assert_scale_matches_the_lp(allocator, rng.normal(scale=5e3, size=6))


@st.composite
def random_frames(draw):
    """A random vehicle (4…10 thrusters, random geometry and asymmetric limits), a mask, a seed.

    About one thruster in five is one-sided (no reverse). Half the frames put every thruster in
    the horizontal plane or vertical, so B splits into blocks as Ukwiał's does.
    """
    n = draw(st.integers(4, 10))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    positions = rng.uniform(-0.5, 0.5, size=(n, 3))
    directions = rng.normal(size=(n, 3))
    if draw(st.booleans()):
        vertical = rng.random(n) < 0.35
        directions[vertical, :2] = 0.0
        directions[~vertical, 2] = 0.0
        positions[~vertical, 2] = 0.0
        directions[vertical, 2] = np.where(directions[vertical, 2] == 0, 1.0,
                                           directions[vertical, 2])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    B = np.vstack([directions.T, np.cross(positions, directions).T])
    high = rng.uniform(20.0, 800.0, size=n)
    low = np.where(rng.random(n) < 0.2, 0.0, -high * rng.uniform(0.0, 1.0, size=n))
    ready = rng.random(n) > 0.25
    return B, low, high, ready, rng


@settings(max_examples=200, deadline=None)
@given(random_frames(), st.floats(0.3, 8.0))
def test_scale_equals_the_lp_on_random_frames_masks_and_demands(frame, overdrive):
    B, low, high, ready, rng = frame
    allocator = ThrustAllocator(B, low, high, saturation=Saturation.SCALE)
    allocator.set_readiness(ready)
    assert_scale_matches_the_lp(allocator, thrust_box_demand(allocator, rng, overdrive))


@settings(max_examples=60, deadline=None)
@given(random_frames())
def test_attainable_saturating_demands_get_the_minimum_norm_thrusts_within_limits(frame):
    B, low, high, ready, rng = frame
    allocator = ThrustAllocator(B, low, high)
    allocator.set_readiness(ready)
    tau = thrust_box_demand(allocator, rng, 0.95)
    result = allocator.allocate(tau)
    assert result.attainable and result.scale == 1.0
    assert_within_limits(allocator, result.thrust_n)
    np.testing.assert_allclose(result.tau_achieved, tau, atol=1e-6 * (1 + np.abs(tau).max()))
    cols = np.flatnonzero(ready)
    if cols.size == 0:
        return
    start = result.thrust_n[cols]
    reference = minimize(lambda f: f @ f, np.clip(start * 0.9, low[cols], high[cols]),
                         jac=lambda f: 2 * f, method="SLSQP",
                         bounds=list(zip(low[cols], high[cols], strict=True)),
                         constraints=[{"type": "eq", "fun": lambda f: B[:, cols] @ f - tau,
                                       "jac": lambda f: B[:, cols]}],
                         options={"ftol": 1e-12, "maxiter": 500})
    if reference.success:
        assert start @ start <= reference.x @ reference.x * (1 + 1e-6) + 1e-6


@pytest.mark.parametrize("frame", FRAMES)
def test_the_closed_form_step_of_one_redundant_thruster_equals_daqps(frame):
    """A block with one redundant thruster moves its thrusts along its null-space direction by
    the smallest step that brings them within the limits, in closed form: the same step (1e-9
    N) as DAQP's QP on the same bounds, under every mask that leaves such a block; and neither
    finds one when the thrusts cannot be brought within the limits."""
    allocator = ThrustAllocator.from_vehicle(load_vehicle(frame))
    rng = np.random.default_rng(11)
    n = allocator.thruster_count
    checked = {"moved": 0, "none": 0}
    for failed in (None, *range(n)):
        allocator.set_readiness([i != failed for i in range(n)])
        for bs in allocator._solution.blocks:
            if bs.redundancy != 1:
                continue
            qp = _qp_model(np.eye(1), bs.null_space, bs.high_n, bs.low_n)
            direction = bs.null_space[:, 0]
            span = np.abs(bs.high_n - bs.low_n).max()
            for _ in range(300):
                inside = box_thrusts(rng, bs.low_n, bs.high_n)
                base = inside - rng.uniform(-2, 2) * span * direction
                if rng.random() < 0.2:              # often past reach of any step; a thrust
                    moves = np.abs(direction) > 1e-6  # the direction leaves alone stays within
                    base = base + moves * rng.uniform(-2, 2, size=base.size) * span
                qp.update(bupper=bs.high_n - base, blower=bs.low_n - base)
                z, _, flag, _ = qp.solve()
                move = _null_space_move(bs, base)
                assert (move is not None) == (flag >= 1)
                if move is not None:
                    np.testing.assert_allclose(move, z[0] * direction, atol=1e-9)
                    assert np.all(base + move <= bs.high_n + 1e-9)
                    assert np.all(base + move >= bs.low_n - 1e-9)
                checked["moved" if move is not None else "none"] += 1
    assert checked["moved"] > 500 and checked["none"] > 10, checked


@pytest.mark.parametrize("frame", FRAMES)
def test_thrusts_change_continuously_as_a_demand_crosses_into_saturation(frame):
    """Along a ray through the edge of the unsaturated region SCALE's thrusts have no jump."""
    allocator = ThrustAllocator.from_vehicle(load_vehicle(frame), saturation=Saturation.SCALE)
    rng = np.random.default_rng(5)
    for _ in range(20):
        direction = thrust_box_demand(allocator, rng, 1.0)
        shares = np.linspace(0.05, 3.0, 600)
        thrusts = np.array([allocator.allocate(s * direction).thrust_n for s in shares])
        steps = np.abs(np.diff(thrusts, axis=0)).max(axis=1)
        # f0 grows by max|A τ|·Δs per step; a saturated step never moves a thruster more than
        # a few times that (the unsaturated step bounds the scale of the geometry)
        unsaturated_step = np.abs(allocator.allocate(direction).thrust_n).max() * (
            shares[1] - shares[0])
        assert steps.max() <= 20.0 * max(unsaturated_step, 1e-9)


@pytest.mark.parametrize("frame", FRAMES)
def test_priority_thrusts_are_continuous_where_a_demand_becomes_unattainable(frame):
    """Just inside and just past the attainable set's boundary PRIORITY's thrusts agree (deeper
    in, where a level stops being met, a lexicographic answer may jump: the levels below lose
    the freedom the met level left them)."""
    vehicle = load_vehicle(frame)
    priority = ThrustAllocator.from_vehicle(vehicle)
    scale = ThrustAllocator.from_vehicle(vehicle, saturation=Saturation.SCALE)
    rng = np.random.default_rng(5)
    for _ in range(20):
        direction = thrust_box_demand(priority, rng, 1.0)
        edge = 10.0 * scale.allocate(10.0 * direction).scale
        inside = priority.allocate((1.0 - 1e-5) * edge * direction)
        past = priority.allocate((1.0 + 1e-5) * edge * direction)
        assert inside.attainable and not past.attainable
        np.testing.assert_allclose(past.thrust_n, inside.thrust_n,
                                   atol=1e-3 * np.abs(inside.thrust_n).max())


def test_the_gauge_is_exact_on_a_box_and_a_one_sided_thruster_blocks():
    """Three orthogonal thrusters: the attainable set is the box itself."""
    G = np.eye(3)
    gauge, blocking = facet_gauge(G, np.array([-1.0, -2.0, -3.0]), np.array([4.0, 5.0, 6.0]))
    assert blocking.size == 0
    for y, expected in (([4.0, 0, 0], 1.0), ([-2.0, 0, 0], 2.0), ([2.0, 5.0, -1.5], 1.0),
                        ([0, 0, 0.6], 0.1)):
        assert np.max(gauge @ np.array(y)) == pytest.approx(expected)
    gauge, blocking = facet_gauge(G, np.array([0.0, -2.0, -3.0]), np.array([4.0, 5.0, 6.0]))
    np.testing.assert_allclose(blocking, [[-1.0, 0.0, 0.0]])
    assert np.max(gauge @ np.array([2.0, -1.0, 0.0])) == pytest.approx(0.5)


def test_the_forms_name_the_equation_that_applies():
    ukwial = ThrustAllocator.from_vehicle(load_vehicle("ukwial"))
    assert ukwial.forms == (Form.EQ_4_6, Form.EQ_4_6)
    ukwial.set_readiness([True, True, False, True, True, True])
    assert ukwial.forms == (Form.EQ_4_10, Form.EQ_4_6)
    heavy = ThrustAllocator.from_vehicle(load_vehicle("bluerov2_heavy"))
    assert heavy.forms == (Form.EQ_4_6,)
    heavy.set_readiness(np.arange(8) != 2)
    assert heavy.forms == (Form.MINIMUM_NORM,)
    heavy.set_readiness(np.arange(8) >= 4)          # only the vertical thrusters
    assert heavy.forms == (Form.WEIGHTED_LEAST_SQUARES,)


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("bad", [
    "abc", [1j, 0, 0, 0, 0, 0], np.array([0, 0, 2 + 1j, 0, 0, 0]), ["1"] * 6, [None] * 6,
    {"X": 1.0}, [True] * 6, [[1.0, 2.0]] * 6, [[1.0], [1.0, 2.0]], 5.0, [1.0] * 7,
])
def test_a_demand_that_is_not_six_real_numbers_is_refused_with_a_clear_message(bad):
    allocator = ThrustAllocator.from_vehicle(load_vehicle("ukwial"))
    with pytest.raises(AllocationError, match="tau must be"):
        allocator.allocate(bad)
    with pytest.raises(AllocationError, match="taus must be"):
        allocator.allocate_batch([bad, bad])


def test_integer_demands_are_taken_as_numbers():
    allocator = ThrustAllocator.from_vehicle(load_vehicle("ukwial"))
    ints = allocator.allocate([100, 0, 50, 0, 0, 10])
    floats = allocator.allocate([100.0, 0.0, 50.0, 0.0, 0.0, 10.0])
    np.testing.assert_array_equal(ints.thrust_n, floats.thrust_n)
    np.testing.assert_array_equal(allocator.allocate_batch([[100, 0, 50, 0, 0, 10]])[0],
                                  floats.thrust_n)


@pytest.mark.parametrize("bad", [[2, 1, 1, 1, 1, 1], [1j] * 6, "abcdef", [0.5] * 6])
def test_a_readiness_mask_that_is_not_booleans_is_refused_and_changes_nothing(bad):
    allocator = ThrustAllocator.from_vehicle(load_vehicle("ukwial"))
    allocator.set_readiness([True, False, True, True, True, True])
    with pytest.raises(AllocationError, match="readiness must be 6 booleans"):
        allocator.set_readiness(bad)
    assert list(allocator.readiness) == [True, False, True, True, True, True]


def test_a_thruster_that_cannot_push_is_refused():
    B = load_vehicle("ukwial").configuration_matrix()
    with pytest.raises(AllocationError, match="low < high"):
        ThrustAllocator(B, [-1.0, 0, -1, -1, -1, -1], [1.0, 0, 1, 1, 1, 1])
