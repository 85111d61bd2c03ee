"""The compiled saturated-block kernel pinned to its reference: the same thrusts (to 1e-6 N of
the limits' scale) and share as the Python path (``priority_demand`` and DAQP), for PRIORITY and
SCALE, saturating and unattainable demands, on random frames and masks and on BlueROV2 Heavy's
and Ukwiał's own; its QP (the projection onto a polyhedron) against DAQP."""

from __future__ import annotations

import daqp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.allocation import Saturation, ThrustAllocator
from autopilot.priority_kernel import FALL_THROUGH, OK, project
from hal.vehicle import load_vehicle
from tests.test_allocation import frames, thrusts_in_box


def _pair(B, low, high, ready, saturation=Saturation.PRIORITY):
    pair = []
    for compiled in (True, False):
        allocator = ThrustAllocator(B, low, high, compiled=compiled, saturation=saturation)
        allocator.set_readiness(ready)
        pair.append(allocator)
    return pair


def _assert_same(fast, reference, taus) -> int:
    """Each demand's result the same from both; returns how many were unattainable."""
    scale = 1.0 + float(np.abs(fast.high_n).max())
    cut = 0
    for tau in taus:
        a, b = fast.allocate(tau), reference.allocate(tau)
        np.testing.assert_allclose(a.thrust_n, b.thrust_n, rtol=0, atol=1e-6 * scale)
        np.testing.assert_allclose(a.tau_achieved, b.tau_achieved, rtol=0, atol=1e-5 * scale)
        assert a.attainable == b.attainable
        assert abs(a.scale - b.scale) <= 1e-7
        cut += not a.attainable
    return cut


@settings(max_examples=120, deadline=None)
@given(frames(), st.floats(0.5, 5.0), st.sampled_from(Saturation))
def test_the_kernel_gives_the_references_thrusts_on_random_frames(frame, over, saturation):
    B, low, high, ready, share, rng = frame
    fast, reference = _pair(B, low, high, ready, saturation)
    taus = [over * (B @ thrusts_in_box(rng.uniform(-1, 1, size=B.shape[1]), low, high, ready))
            for _ in range(20)]
    _assert_same(fast, reference, taus)


def test_the_kernel_gives_the_references_thrusts_for_the_shipped_frames_and_each_failure():
    rng = np.random.default_rng(7)
    for name in ("bluerov2_heavy", "ukwial"):
        vehicle = load_vehicle(name)
        B = vehicle.configuration_matrix()
        low, high = vehicle.thrust_limits_n
        n = B.shape[1]
        cut = 0
        for failed in [None, *range(n)]:
            ready = np.arange(n) != failed
            fast, reference = _pair(B, low, high, ready)
            taus = [rng.uniform(0.7, 4.0) * (B @ thrusts_in_box(rng.uniform(-1, 1, size=n),
                                                               low, high, ready))
                    for _ in range(150)]
            cut += _assert_same(fast, reference, taus)
        assert cut > 80 * n, f"{name}: too few unattainable demands to pin the kernel ({cut})"


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 3), st.integers(1, 40), st.integers(0, 2**32 - 1))
def test_the_projection_onto_a_polyhedron_is_daqps(dim, rows, seed):
    """min ½‖u − u₀‖² over A u ≤ b: the same point as DAQP, or both say it is empty."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(rows, dim))
    b = rng.normal(size=rows) + (rng.random() < 0.8) * 2.0     # mostly non-empty
    u0 = 3.0 * rng.normal(size=dim)
    status, u = project(A, b, u0)
    model = daqp.Model()
    model.setup(np.eye(dim), -u0, A, b, np.full(rows, -1e30))
    model.settings = {"primal_tol": 1e-9}
    x, _, flag, _ = model.solve()
    if flag >= 1:
        assert status == OK
        np.testing.assert_allclose(u, x, atol=1e-7 * (1.0 + np.abs(x).max()))
        assert (A @ u - b).max() <= 1e-8 * (1.0 + np.abs(b).max())
    else:
        assert status == FALL_THROUGH
