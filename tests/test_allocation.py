"""The SVD thrust allocator: the paper's method, any readiness mask, rank loss and saturation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, lsq_linear

from autopilot.allocation import (
    KNOWN_FORCE_MARGIN,
    AllocationError,
    Saturation,
    ThrustAllocator,
    find_blocks,
    righted_dofs,
)
from autopilot.allocation_config import AllocationConfig
from autopilot.build import all_parameters
from hal.vehicle import load_vehicle

PAPER_T = np.array([
    [0.875, 0.875, -0.875, -0.875],
    [0.485, -0.485, 0.485, -0.485],
    [0.332, -0.332, -0.332, 0.332],
])
HORIZONTAL = [0, 1, 5]   # the paper's τ = [X, Y, N] rows of B


def planar_B(T: np.ndarray) -> np.ndarray:
    """A 6×n B whose X, Y, N rows are the 3×n horizontal T (the paper's subsystem alone)."""
    B = np.zeros((6, T.shape[1]))
    B[HORIZONTAL] = T
    return B


def paper_allocator(**options) -> ThrustAllocator:
    return ThrustAllocator(planar_B(PAPER_T), -750.0 * np.ones(4), 750.0 * np.ones(4), **options)


def tau_of(xyn) -> np.ndarray:
    tau = np.zeros(6)
    tau[HORIZONTAL] = xyn
    return tau


def test_papers_T_has_the_printed_singular_values():
    sigma = np.linalg.svd(PAPER_T, compute_uv=False)
    np.testing.assert_allclose(sigma, [1.75, 0.97, 0.664], atol=5e-4)


def test_ukwial_description_gives_the_paper_blocks_and_singular_values():
    allocator = ThrustAllocator.from_vehicle(load_vehicle("ukwial"))
    horizontal = allocator.blocks[0]
    assert list(horizontal.dofs) == HORIZONTAL and list(horizontal.thrusters) == [0, 1, 2, 3]
    np.testing.assert_allclose(np.linalg.svd(horizontal.T, compute_uv=False),
                               [1.75, 0.97, 0.664], atol=2e-3)
    assert [list(b.dofs) for b in allocator.blocks] == [[0, 1, 5], [2, 4]]
    assert allocator.uncontrolled_dofs == ("K",)


def test_eq_4_6_equals_V_Sstar_Ut_tau_and_the_pseudo_inverse():
    tau_xyn = np.array([320.0, -140.0, 60.0])
    result = paper_allocator().allocate(tau_of(tau_xyn))
    U, sigma, Vt = np.linalg.svd(PAPER_T)
    S_star = np.zeros((4, 3))
    S_star[:3, :3] = np.diag(1.0 / sigma)
    np.testing.assert_allclose(result.thrust_n, Vt.T @ S_star @ U.T @ tau_xyn, atol=1e-9)
    np.testing.assert_allclose(result.thrust_n, np.linalg.pinv(PAPER_T) @ tau_xyn, atol=1e-9)
    assert result.attainable and not result.saturated.any()


@pytest.mark.parametrize("k", range(4))
def test_each_single_failure_puts_zero_on_that_thruster_and_meets_tau(k):
    allocator = paper_allocator()
    ready = np.ones(4, dtype=bool)
    ready[k] = False
    allocator.set_readiness(ready)
    tau_xyn = np.array([250.0, 90.0, -40.0])
    result = allocator.allocate(tau_of(tau_xyn))
    assert result.thrust_n[k] == 0.0
    np.testing.assert_allclose(PAPER_T @ result.thrust_n, tau_xyn, atol=1e-9)
    # eq. 4.10: f' = (S V_f*)⁻¹ Uᵀ τ
    U, sigma, Vt = np.linalg.svd(PAPER_T)
    S = np.hstack([np.diag(sigma), np.zeros((3, 1))])
    SV = S @ Vt[:, ready]
    np.testing.assert_allclose(result.thrust_n[ready], np.linalg.inv(SV) @ U.T @ tau_xyn,
                               atol=1e-9)


def six_thruster_ring() -> np.ndarray:
    """3×6 horizontal T: six thrusters on a ring, askew, so one failure leaves m = 5."""
    angles = np.deg2rad([30, 90, 150, 210, 270, 330])
    heading = angles + np.deg2rad(70)
    r = 0.5
    x, y = r * np.cos(angles), r * np.sin(angles)
    return np.array([np.cos(heading), np.sin(heading),
                     x * np.sin(heading) - y * np.cos(heading)])


def test_printed_eq_4_8_is_singular_for_m_5_and_the_minimum_norm_form_is_not():
    T = six_thruster_ring()
    U, sigma, Vt = np.linalg.svd(T)
    S = np.hstack([np.diag(sigma), np.zeros((3, 3))])
    ready = np.array([True, True, False, True, True, True])
    SV = S @ Vt[:, ready]
    tau_xyn = np.array([100.0, -50.0, 20.0])
    gram = SV.T @ SV                                   # the m×m matrix eq. 4.8 inverts
    assert gram.shape == (5, 5) and np.linalg.matrix_rank(gram) == 3
    assert np.linalg.cond(gram) > 1e12
    try:
        printed = np.linalg.inv(gram) @ SV.T @ U.T @ tau_xyn
        printed_error = np.linalg.norm(T[:, ready] @ printed - tau_xyn)
    except np.linalg.LinAlgError:
        printed_error = np.inf
    assert printed_error > 1e-3

    allocator = ThrustAllocator(planar_B(T), -750.0 * np.ones(6), 750.0 * np.ones(6))
    allocator.set_readiness(ready)
    result = allocator.allocate(tau_of(tau_xyn))
    np.testing.assert_allclose(T @ result.thrust_n, tau_xyn, atol=1e-9)
    assert result.thrust_n[2] == 0.0
    np.testing.assert_allclose(result.thrust_n[ready], np.linalg.pinv(T[:, ready]) @ tau_xyn,
                               atol=1e-9)


def test_one_vertical_thruster_left_loses_pitch_to_the_hull_and_keeps_heave():
    """Ukwiał's pitch is held by its righting moment (279 N·m against the 6 N·m trim of its net
    buoyancy on one vertical thruster): with thruster 5 or 6 alone, M is reported held by the
    hull, not lost, Z is not lost, and the fit is the weighted least squares of what remains;
    with both gone Z is lost. BlueROV2 Heavy's hull holds neither roll nor pitch."""
    assert righted_dofs(load_vehicle("ukwial")) == (3, 4)
    assert righted_dofs(load_vehicle("bluerov2_heavy")) == ()
    allocator = ThrustAllocator.from_vehicle(load_vehicle("ukwial"))
    assert allocator.hull_held_dofs == ()
    tau = np.array([0.0, 0.0, 17.0, 0.0, 3.0, 0.0])
    for failed in (4, 5):
        ready = np.ones(6, dtype=bool)
        ready[failed] = False
        allocator.set_readiness(ready)
        result = allocator.allocate(tau)
        assert result.lost_dofs == () and allocator.hull_held_dofs == ("M",)
        column = allocator.B[[2, 4], 5 - failed]
        best = np.linalg.lstsq(column[:, None], tau[[2, 4]], rcond=None)[0]
        np.testing.assert_allclose(result.thrust_n[5 - failed], best, atol=1e-9)
        assert not result.attainable
    allocator.set_readiness([True] * 4 + [False] * 2)
    assert allocator.allocate(tau).lost_dofs == ("Z",) and allocator.hull_held_dofs == ("M",)
    allocator.set_readiness([True] * 6)
    assert allocator.hull_held_dofs == ()


def test_two_of_four_failed_reports_the_lost_direction_and_gives_least_squares_best():
    allocator = paper_allocator()
    allocator.set_readiness([False, False, True, True])
    tau = tau_of([200.0, 100.0, 30.0])
    result = allocator.allocate(tau)
    assert set(result.lost_dofs) == {"Y", "N"}
    lost = result.lost_directions
    assert lost.shape == (1, 6)
    # the lost direction is the one the rear pair cannot make: orthogonal to both columns
    np.testing.assert_allclose(lost @ planar_B(PAPER_T)[:, 2:], 0.0, atol=1e-12)
    assert not result.attainable
    best = np.linalg.lstsq(PAPER_T[:, 2:], tau[HORIZONTAL], rcond=None)[0]
    np.testing.assert_allclose(result.thrust_n[2:], best, atol=1e-9)
    assert np.all(result.thrust_n[:2] == 0.0)


def test_dof_priority_decides_what_rank_loss_keeps():
    tau = tau_of([0.0, 100.0, 30.0])
    errors = {}
    for weights in ((1, 1, 1, 1, 1, 100), (1, 100, 1, 1, 1, 1)):
        allocator = paper_allocator(dof_priority=weights)
        allocator.set_readiness([False, False, True, True])
        result = allocator.allocate(tau)
        errors[weights] = np.abs(result.tau_achieved - tau)
    assert errors[(1, 1, 1, 1, 1, 100)][5] < errors[(1, 100, 1, 1, 1, 1)][5]
    assert errors[(1, 100, 1, 1, 1, 1)][1] < errors[(1, 1, 1, 1, 1, 100)][1]


def test_an_attainable_demand_beyond_the_minimum_norm_limits_is_still_met_exactly():
    allocator = paper_allocator()
    tau = tau_of(PAPER_T @ np.array([750.0, -750.0, 750.0, 0.0]))
    assert np.abs(np.linalg.pinv(PAPER_T) @ tau[HORIZONTAL]).max() > 750.0
    result = allocator.allocate(tau)
    assert result.attainable and result.scale == 1.0
    np.testing.assert_allclose(result.tau_achieved, tau, atol=1e-6)
    assert np.abs(result.thrust_n).max() <= 750.0
    assert result.saturated.any()


def max_attainable_scale(T, low, high, tau_xyn) -> float:
    """Reference: the largest λ with T f = λ τ inside the box, by a plain LP on (f, λ)."""
    n = T.shape[1]
    A_eq = np.hstack([T, -tau_xyn[:, None]])
    res = linprog(np.r_[np.zeros(n), -1.0], A_eq=A_eq, b_eq=np.zeros(3),
                  bounds=list(zip(low, high, strict=True)) + [(0, 1)], method="highs")
    return float(res.x[-1])


@pytest.mark.parametrize("failed", [None, 0, 2])
def test_unattainable_demand_is_scaled_along_its_direction_as_little_as_possible(failed):
    allocator = paper_allocator(saturation=Saturation.SCALE)
    ready = np.ones(4, dtype=bool)
    if failed is not None:
        ready[failed] = False
    allocator.set_readiness(ready)
    tau_xyn = np.array([2000.0, 900.0, 150.0])
    result = allocator.allocate(tau_of(tau_xyn))
    assert not result.attainable and 0.0 < result.scale < 1.0
    np.testing.assert_allclose(result.tau_achieved[HORIZONTAL], result.scale * tau_xyn, atol=1e-6)
    assert np.abs(result.thrust_n).max() <= 750.0 + 1e-9
    best = max_attainable_scale(PAPER_T[:, ready], -750 * np.ones(ready.sum()),
                                750 * np.ones(ready.sum()), tau_xyn)
    assert result.scale == pytest.approx(best, abs=1e-7)
    assert result.saturated.any()


def test_priority_saturation_keeps_the_important_dof():
    tau = tau_of([2500.0, 0.0, 400.0])
    yaw_first = paper_allocator(saturation=Saturation.PRIORITY, priority_levels=(2, 2, 2, 2, 2, 1))
    result = yaw_first.allocate(tau)
    assert result.tau_achieved[5] == pytest.approx(400.0, rel=1e-3)
    assert np.abs(result.thrust_n).max() <= 750.0 + 1e-9
    assert not result.attainable


def test_by_default_heading_is_met_before_the_track_and_the_track_gets_what_is_left():
    result = paper_allocator().allocate(tau_of([2500.0, 0.0, 400.0]))
    assert result.tau_achieved[5] == pytest.approx(400.0, abs=1e-6)      # N: level 3 of 4
    assert result.tau_achieved[1] == pytest.approx(0.0, abs=1e-3) and not result.attainable
    # surge: the most the thrusters give with N = 400 N·m and Y = 0 held (HiGHS)
    most = linprog(np.r_[np.zeros(4), -1.0],
                   A_eq=np.hstack([PAPER_T, -np.array([[1.0], [0.0], [0.0]])]),
                   b_eq=[0.0, 0.0, 400.0], bounds=[(-750, 750)] * 4 + [(0, None)], method="highs")
    assert result.tau_achieved[0] == pytest.approx(most.x[-1], rel=1e-6)


def test_asymmetric_limits_are_respected():
    low, high = -40.2 * np.ones(4), 51.5 * np.ones(4)
    allocator = ThrustAllocator(planar_B(PAPER_T), low, high)
    for tau_xyn in ([150.0, 0, 0], [-150.0, 0, 0], [0, 90.0, 0], [60.0, 40.0, 20.0]):
        f = allocator.allocate(tau_of(tau_xyn)).thrust_n
        assert np.all(f <= high + 1e-9) and np.all(f >= low - 1e-9)


@pytest.mark.filterwarnings("ignore:invalid value encountered")
@pytest.mark.parametrize("bad", [
    [np.nan, 0, 0, 0, 0, 0], [0, np.inf, 0, 0, 0, 0], [1.0, 2.0, 3.0], np.zeros((2, 6)),
])
def test_non_finite_or_misshaped_demand_is_refused(bad):
    with pytest.raises(AllocationError):
        paper_allocator().allocate(np.array(bad))


def test_a_bad_readiness_mask_is_refused_and_changes_nothing():
    allocator = paper_allocator()
    allocator.set_readiness([True, False, True, True])
    for bad in ([True, True], [1.5, 0, 1, 1], ["a", "b", "c", "d"]):
        with pytest.raises(AllocationError):
            allocator.set_readiness(bad)
    assert list(allocator.readiness) == [True, False, True, True]
    assert allocator.allocate(tau_of([100, 0, 0])).thrust_n[1] == 0.0


def test_mask_decompositions_are_cached():
    allocator = paper_allocator()
    allocator.set_readiness([True, True, False, True])
    first = allocator._solution
    allocator.set_readiness([True, True, True, True])
    allocator.set_readiness([True, True, False, True])
    assert allocator._solution is first


def test_batch_allocation_equals_one_by_one():
    allocator = ThrustAllocator.from_vehicle(load_vehicle("ukwial"))
    rng = np.random.default_rng(3)
    taus = rng.uniform(-1500, 1500, size=(50, 6))
    taus[:, 3] = 0.0
    batch = allocator.allocate_batch(taus)
    one_by_one = np.array([allocator.allocate(t).thrust_n for t in taus])
    np.testing.assert_allclose(batch, one_by_one, atol=1e-9)


def test_blocks_split_only_where_B_allows():
    B = load_vehicle("bluerov2_heavy").configuration_matrix()
    assert len(find_blocks(B)) == 1
    B_flat = B.copy()
    B_flat[3:5, :4] = 0.0          # horizontals on the CG plane: X, Y, N decouple
    blocks = find_blocks(B_flat)
    assert [list(d) for d, _ in blocks] == [[0, 1, 5], [2, 3, 4]]


# -- properties over random frames, masks and demands -------------------------------------------

def thrusts_in_box(share, low, high, ready) -> np.ndarray:
    """Thrusts (N) at ``share`` ∈ [−1, 1] of each thruster's limit (reverse below 0), 0 off."""
    return np.where(share >= 0, share * high, -share * low) * ready


@st.composite
def frames(draw):
    """A random vehicle: n thrusters (4…8), random positions and unit directions, limits."""
    n = draw(st.integers(4, 8))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    positions = rng.uniform(-0.5, 0.5, size=(n, 3))
    directions = rng.normal(size=(n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    B = np.vstack([directions.T, np.cross(positions, directions).T])
    high = rng.uniform(20.0, 800.0, size=n)
    low = -high * rng.uniform(0.6, 1.0, size=n)
    ready = rng.random(n) > 0.25
    share = rng.uniform(-1, 1, size=n)
    return B, low, high, ready, share, rng


@settings(max_examples=150, deadline=None)
@given(frames())
def test_attainable_demands_are_met_exactly_within_limits(frame):
    B, low, high, ready, share, _ = frame
    f_true = thrusts_in_box(share, low, high, ready)
    tau = B @ f_true
    allocator = ThrustAllocator(B, low, high)
    allocator.set_readiness(ready)
    result = allocator.allocate(tau)
    assert np.all(result.thrust_n <= high + 1e-9) and np.all(result.thrust_n >= low - 1e-9)
    assert np.all(result.thrust_n[~ready] == 0.0)
    assert result.attainable
    np.testing.assert_allclose(B @ result.thrust_n, tau, atol=1e-6 * (1 + np.abs(tau).max()))


@settings(max_examples=150, deadline=None)
@given(frames())
def test_known_forces_of_failed_thrusters_are_taken_off_tau_and_the_sum_meets_it(frame):
    """A stuck thruster's known force f_k: τ_rest = τ − B f_k goes to the ready thrusters, and
    whenever τ_rest is attainable B (f + f_k) = τ to 1e-9 N, limits kept; the result says so."""
    B, low, high, ready, share, rng = frame
    known = np.where(ready, 0.0, rng.uniform(low, high))
    tau = B @ thrusts_in_box(share, low, high, ready) + B @ known
    allocator = ThrustAllocator(B, low, high)
    allocator.set_readiness(ready)
    result = allocator.allocate_with_known(tau, known)
    assert np.all(result.thrust_n <= high + 1e-9) and np.all(result.thrust_n >= low - 1e-9)
    assert np.all(result.thrust_n[~ready] == 0.0)
    assert result.attainable
    np.testing.assert_allclose(B @ (result.thrust_n + known), tau, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(result.known_n, known)
    np.testing.assert_allclose(result.tau_achieved, tau, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(result.tau_demanded, tau)


def test_a_known_force_for_a_ready_thruster_or_a_bad_one_is_refused_and_changes_nothing():
    allocator = paper_allocator()
    allocator.set_readiness([True, False, True, True])
    with pytest.raises(AllocationError, match=r"thrusters \[1\] are ready"):
        allocator.allocate_with_known(tau_of([100.0, 0.0, 0.0]), [50.0, 20.0, 0.0, 0.0])
    with pytest.raises(AllocationError, match="4 finite numbers"):
        allocator.allocate_with_known(tau_of([100.0, 0.0, 0.0]), [0.0, np.nan, 0.0, 0.0])
    with pytest.raises(AllocationError, match="4 finite numbers"):
        allocator.allocate_with_known(tau_of([100.0, 0.0, 0.0]), [0.0, 1.0])
    assert list(allocator.readiness) == [True, False, True, True]
    stuck = allocator.allocate_with_known(tau_of([0.0, 0.0, 0.0]), [0.0, 300.0, 0.0, 0.0])
    np.testing.assert_allclose(stuck.tau_achieved, 0.0, atol=1e-9)
    assert stuck.thrust_n[1] == 0.0 and stuck.known_n[1] == 300.0


def test_a_known_force_that_leaves_no_margin_costs_its_dofs_and_gives_them_back_with_hysteresis():
    """At ±75 N, thruster 1 stuck at its limit takes all three others to their limits just to
    cancel it: X, Y and N are lost (the failsafe's cue); stuck at 20 N it costs nothing. Each
    DOF not lost has KNOWN_FORCE_MARGIN of its reach both ways around the known force; one lost
    comes back only at KNOWN_FORCE_CLEAR."""
    allocator = ThrustAllocator(planar_B(PAPER_T), -75.0 * np.ones(4), 75.0 * np.ones(4))
    allocator.set_readiness([False, True, True, True])
    reach = allocator.dof_reach()
    assert reach[2:5] == (0.0, 0.0, 0.0) and min(reach[i] for i in HORIZONTAL) > 50.0
    at_limit = allocator.allocate_with_known(np.zeros(6), [75.0, 0.0, 0.0, 0.0])
    assert at_limit.lost_dofs == ("X", "Y", "N") == allocator.lost_to_known
    assert at_limit.attainable          # holding still is just possible: no margin to steer
    light = allocator.allocate_with_known(np.zeros(6), [20.0, 0.0, 0.0, 0.0])
    assert light.lost_dofs == () == allocator.lost_to_known
    tau_known = allocator.B @ np.array([20.0, 0.0, 0.0, 0.0])
    for j in HORIZONTAL:
        for sign in (1.0, -1.0):
            demand = -tau_known
            demand[j] += sign * KNOWN_FORCE_MARGIN * reach[j]
            assert allocator.allocate(demand).attainable
    # between the two margins: lost stays lost, kept stays kept
    for force in np.linspace(20.0, 75.0, 111):
        allocator.allocate_with_known(np.zeros(6), [force, 0.0, 0.0, 0.0])
        if allocator.lost_to_known:
            break
    edge = float(force)
    allocator.allocate_with_known(np.zeros(6), [edge - 1.0, 0.0, 0.0, 0.0])
    assert allocator.lost_to_known, "given back below the clearing margin"
    allocator.allocate_with_known(np.zeros(6), [20.0, 0.0, 0.0, 0.0])
    assert allocator.lost_to_known == ()
    allocator.allocate_with_known(np.zeros(6), [edge - 1.0, 0.0, 0.0, 0.0])
    assert allocator.lost_to_known == ()


def test_a_known_force_in_a_block_that_lost_rank_is_left_to_the_hull_and_mask_report():
    """Ukwiał with vertical thruster 5 stuck: its block (Z, M) has one thruster left, so what
    it lost is the mask's word (M, held by the hull), and the horizontal block keeps X, Y, N."""
    allocator = ThrustAllocator.from_vehicle(load_vehicle("ukwial"))
    allocator.set_readiness([True, True, True, True, False, True])
    result = allocator.allocate_with_known(np.zeros(6), [0.0, 0.0, 0.0, 0.0, 60.0, 0.0])
    assert result.lost_dofs == () and allocator.hull_held_dofs == ("M",)


@settings(max_examples=150, deadline=None)
@given(frames())
def test_any_demand_stays_within_limits_and_unsaturated_answers_have_minimum_norm(frame):
    B, low, high, ready, _, rng = frame
    tau = rng.normal(scale=200.0, size=6)
    allocator = ThrustAllocator(B, low, high)
    allocator.set_readiness(ready)
    result = allocator.allocate(tau)
    f = result.thrust_n
    assert np.isfinite(f).all()
    assert np.all(f <= high + 1e-9) and np.all(f >= low - 1e-9)
    assert np.all(f[~ready] == 0.0)
    np.testing.assert_allclose(result.tau_achieved, B @ f, atol=1e-9)
    if not result.saturated.any():
        sol = np.linalg.pinv(B[:, ready]) @ tau
        if result.attainable:
            np.testing.assert_allclose(f[ready], sol, atol=1e-6 * (1 + np.abs(sol).max()))


def coverage(allocator: ThrustAllocator, ready: np.ndarray, samples: int, seed: int) -> float:
    """Share of demands sampled inside the attainable set that are met to 1e-6 relative."""
    rng = np.random.default_rng(seed)
    low, high = allocator.low_n, allocator.high_n
    allocator.set_readiness(ready)
    met = 0
    for _ in range(samples):
        share = rng.uniform(-1, 1, size=low.size)
        f = thrusts_in_box(share, low, high, ready)
        tau = allocator.B @ f
        achieved = allocator.allocate(tau).tau_achieved
        met += np.linalg.norm(achieved - tau) <= 1e-6 * np.linalg.norm(tau)
    return met / samples


@pytest.mark.parametrize("frame", ["ukwial", "bluerov2_heavy"])
def test_coverage_of_the_attainable_set_is_complete_healthy_and_with_each_single_failure(frame):
    allocator = ThrustAllocator.from_vehicle(load_vehicle(frame))
    n = allocator.thruster_count
    masks = [np.ones(n, dtype=bool)] + [np.arange(n) != k for k in range(n)]
    samples = 400 if frame == "ukwial" else 60
    for i, ready in enumerate(masks):
        assert coverage(allocator, ready, samples, seed=i) == 1.0


def reference_max_scale(B, low, high, ready, tau) -> float:
    """The largest λ ≤ 1 with B P f = λ·(attainable part of τ) in the box, by a plain LP on f."""
    n = B.shape[1]
    target = B[:, ready] @ (np.linalg.pinv(B[:, ready]) @ tau)
    bounds = [(lo, hi) if r else (0.0, 0.0) for lo, hi, r in zip(low, high, ready, strict=True)]
    res = linprog(np.r_[np.zeros(n), -1.0], A_eq=np.hstack([B, -target[:, None]]),
                  b_eq=np.zeros(6), bounds=bounds + [(0, 1)], method="highs")
    return float(res.x[-1])


@settings(max_examples=120, deadline=None)
@given(frames(), st.floats(1.5, 6.0))
def test_scaling_keeps_the_direction_and_reaches_the_largest_attainable_share(frame, overdrive):
    B, low, high, ready, share, _ = frame
    tau = overdrive * (B @ thrusts_in_box(share, low, high, ready))
    allocator = ThrustAllocator(B, low, high, saturation=Saturation.SCALE)
    allocator.set_readiness(ready)
    result = allocator.allocate(tau)
    f = result.thrust_n
    assert np.all(f <= high + 1e-9) and np.all(f >= low - 1e-9)
    best = reference_max_scale(B, low, high, ready, tau)
    achieved = B @ f
    scale_tol = 1e-6 * (1 + np.abs(tau).max())
    if len(allocator.blocks) == 1:
        assert result.scale == pytest.approx(best, abs=1e-6)
        np.testing.assert_allclose(achieved, result.scale * (B[:, ready] @ np.linalg.pinv(
            B[:, ready]) @ tau), atol=scale_tol)
    else:
        assert result.scale >= best - 1e-6


def level_errors(B, f, tau, levels) -> list[float]:
    """‖B f − τ‖ over each priority level's DOFs, first level first."""
    return [float(np.linalg.norm((B @ f - tau)[levels == level])) for level in np.unique(levels)]


def lexicographically_no_worse(ours, other, tol) -> bool:
    """At the first level where the two differ by more than ``tol``, ours errs less."""
    for mine, theirs in zip(ours, other, strict=True):
        if abs(mine - theirs) > tol:
            return mine < theirs
    return True


@pytest.mark.parametrize("failed", [None, 0, 5])
def test_bluerov2_far_beyond_its_limits_holds_attitude_then_depth_as_well_as_any_thrusts(failed):
    """Roll and pitch (level 1) as near their demand as any thrusts in the box come (bounded
    least squares), then heave at the end of the interval those attitudes leave it (two LPs)."""
    allocator = ThrustAllocator.from_vehicle(load_vehicle("bluerov2_heavy"))
    B, low, high = allocator.B, allocator.low_n, allocator.high_n
    ready = np.arange(B.shape[1]) != failed
    allocator.set_readiness(ready)
    rng = np.random.default_rng(7)
    attitude, heave = [3, 4], 2
    for _ in range(25):
        tau = rng.uniform(1.5, 6.0) * (B @ thrusts_in_box(rng.uniform(-1, 1, 8), low, high, ready))
        achieved = allocator.allocate(tau).tau_achieved
        best = lsq_linear(B[attitude][:, ready], tau[attitude], bounds=(low[ready], high[ready]),
                          method="bvls")
        assert np.linalg.norm(achieved[attitude] - tau[attitude]) == pytest.approx(
            np.linalg.norm(best.fun), abs=1e-3)
        ends = [sign * linprog(sign * B[heave, ready], A_eq=B[attitude][:, ready],
                               b_eq=achieved[attitude], method="highs",
                               bounds=list(zip(low[ready], high[ready], strict=True))).fun
                for sign in (1.0, -1.0)]
        assert achieved[heave] == pytest.approx(np.clip(tau[heave], *ends), abs=1e-2)


@settings(max_examples=100, deadline=None)
@given(frames(), st.floats(1.2, 6.0))
def test_priority_never_gives_a_higher_level_less_than_another_answer_would(frame, overdrive):
    """Lexicographic: against SCALE's answer, the reversed order's and thrusts drawn in the box,
    the first level where the answers differ is met better by ours; limits are kept. (Under
    rank loss PRIORITY scales: such masks are left out.)"""
    B, low, high, ready, share, rng = frame
    tau = overdrive * (B @ thrusts_in_box(share, low, high, ready))
    levels = rng.integers(1, 4, size=6)
    allocator = ThrustAllocator(B, low, high, priority_levels=tuple(levels))
    allocator.set_readiness(ready)
    if allocator.allocate(np.zeros(6)).lost_dofs:
        return
    result = allocator.allocate(tau)
    f = result.thrust_n
    assert np.all(f <= high + 1e-9) and np.all(f >= low - 1e-9) and np.all(f[~ready] == 0.0)
    others = []
    for options in ({"saturation": Saturation.SCALE},
                    {"priority_levels": tuple(int(levels.max()) + 1 - levels)}):
        other = ThrustAllocator(B, low, high, **options)
        other.set_readiness(ready)
        others.append(other.allocate(tau).thrust_n)
    others += [thrusts_in_box(rng.uniform(-1, 1, size=B.shape[1]), low, high, ready)
               for _ in range(20)]
    ours = level_errors(B, f, tau, levels)
    tol = 1e-4 * (1.0 + np.abs(tau).max())
    for other in others:
        assert lexicographically_no_worse(ours, level_errors(B, other, tau, levels), tol)


def test_the_allocation_parameters_pick_the_method_and_the_levels_the_vehicle_builds() -> None:
    assert AllocationConfig.from_params({}) == AllocationConfig(Saturation.PRIORITY,
                                                                (4, 4, 2, 1, 1, 3))
    config = AllocationConfig.from_params({"ALLOC_SAT": 0, "ALLOC_LVL_N": 1})
    assert config == AllocationConfig(Saturation.SCALE, (4, 4, 2, 1, 1, 1))
    names = [p.name for p in all_parameters()]
    assert {"ALLOC_SAT", "ALLOC_LVL_X", "ALLOC_LVL_N"} <= set(names)
    assert len(names) == len(set(names))
