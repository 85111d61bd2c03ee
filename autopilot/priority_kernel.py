"""The allocator's saturated blocks compiled: one numba call per block whose answer breaks a limit.

``autopilot.allocation`` decides λ from the attainable set's facets, meets an unattainable
demand level by level under ``Saturation.PRIORITY`` (``priority_demand``, its reference in
Python with DAQP) and then finds the minimum-norm thrusts of what it met
(``_null_space_move``); :func:`saturated_block` does all of it, for SCALE as for PRIORITY.
Profiled on BlueROV2 Heavy's unattainable demands (cProfile, 1000
calls): 69 µs a call at the median, 55 % of it in ``priority_demand``'s Python and numpy glue
around small products, the rest in DAQP calls and the result's assembly; no one operation
dominates, so no rewrite in numpy could reach the 20 µs the loop's budget sets. This module does
the same work in one compiled call: the levels, their QPs and the null-space QP.

The QPs here are all of one kind, min ½ (z − z₀)ᵀ W (z − z₀) subject to A z ≤ b with W
diagonal and positive and at most a few variables (a level's two or three DOFs, the
null-space coordinates); with u = W^½ z each is the Euclidean projection of u₀ = W^½ z₀ onto a
polyhedron, solved exactly by the dual active-set method of Goldfarb and Idnani (1983), the
family DAQP belongs to: start at u₀, add the most violated constraint, step in the null space of
the active ones while their multipliers stay non-negative, drop one whose multiplier reaches 0.
With at most a few variables the active set's small linear systems are solved afresh each
step (Gaussian elimination with partial pivoting) instead of updating a factorisation.

Levels and their matrices are packed per readiness mask into two flat arrays
(:func:`pack_levels`), so the kernel's arguments are plain arrays. The two entry points are
compiled for their one signature when this module is imported, into numba's cache beside it
(``make`` does it once at install, 15-30 s here): a process that imports the allocator pays
numba's import and the cache's load (0.7 s of CPU here), never a compilation inside the loop.
The code is generated for numba's ``generic`` x86-64 CPU (``NUMBA_CPU_NAME``, unless the
environment says otherwise): numba keys its cache by the CPU's name and features, and a cache
made for this machine's CPU would be compiled again, for minutes under emulation, by the
SocketCAN test's qemu guest (``-cpu max``) that runs this same tree; the kernel's scalar loops
gain nothing from the host's vector extensions (same figures in ``make bench``).
``tests/test_priority_kernel.py`` pins the kernel to the reference on random frames and demands
(thrusts within 1e-6 N of DAQP's).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Any

os.environ.setdefault("NUMBA_CPU_NAME", "generic")   # read once, when numba is first imported

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
from numba import njit  # noqa: E402

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

OK = 0
"""Kernel status: the answer is the priority fit's."""

FALL_THROUGH = 1
"""Kernel status: a level's QP or the null-space QP has no answer; the caller goes on as the
reference does when ``priority_demand`` or ``_null_space_move`` returns None."""

NOT_SOLVED = 2
"""Kernel status: an active-set QP did not converge in ``MAX_ITERATIONS`` (not seen in any test);
the caller runs the reference for this demand."""

MAX_ITERATIONS = 64
"""Active-set changes a QP may take before the kernel gives up (``NOT_SOLVED``)."""

PRIMAL_TOL = 1e-9
"""A constraint violated by less than this (in its own units, N or N·m, times 1 + |b|) is met:
the ``primal_tol`` the allocator gives DAQP too."""

SCALE_SNAP = 1e-9
"""A scale λ this close to 1 is rounding on a demand at the edge of the attainable set: λ = 1."""

BOX_RTOL = 1e-9
"""Without redundancy, a thrust past its limit by less than this share of the block's largest
is rounding, not a reason to scale the demand down."""

BOUNDARY_SHRINK = 1e-9
"""An unattainable demand's share λ is taken this fraction below the attainable set's boundary,
so the QP that finds its thrusts has a feasible set of positive width despite rounding."""

BLOCKED_RTOL = 1e-9
"""A demand y is on the far side of a facet through 0 when c·y exceeds this share of 1 + max |y|
(below it, rounding)."""

NULL_DIRECTION_EPS = 1e-12
"""An entry of a unit null-space direction this small does not move its thrust."""

BELOW_ONE = math.nextafter(1.0, 0.0)
"""The share reported for an unattainable demand's fit: below 1 even where it rounds to 1."""

_PIVOT_EPS = 1e-13
"""A pivot below this share of the matrix's scale is zero: the rows are dependent."""

_CURVATURE_EPS = 1e-12
"""A constraint whose normal keeps less than this share of its squared length once projected on
the active ones' null space (a_pᵀ P a_p ≤ this · |a_p|²) lies in their span: no full step."""


# one row of the level table: kind (1: one DOF, 2: several), start, stop, rows, rising,
# falling, and the offsets into the float buffer of bound, R_before, R_level, weights,
# ratio_bound, ratio_rows
_COLUMNS = 12


def pack_levels(levels: Sequence[Any]) -> tuple[IntArray, FloatArray]:
    """The ``allocation._PriorityLevel`` records of one block as (table, buffer): one int row
    per level, its matrices row-major in one float array."""
    table = np.zeros((len(levels), _COLUMNS), dtype=np.int64)
    parts: list[FloatArray] = []
    offset = 0
    for i, level in enumerate(levels):
        arrays = (level.bound, level.R_before, level.R_level, level.weights, level.ratio_bound,
                  level.ratio_rows)
        starts = []
        for array in arrays:
            flat = np.ascontiguousarray(array, dtype=np.float64).reshape(-1)
            starts.append(offset)
            parts.append(flat)
            offset += flat.size
        table[i, :6] = (1 if level.qp is None else 2, level.start, level.stop,
                        level.bound.size, level.rising, level.falling)
        table[i, 6:] = starts
    buffer = np.concatenate(parts) if parts else np.zeros(0)
    return table, buffer


@njit(cache=True)
def _dot(a: FloatArray, b: FloatArray) -> float:
    """a·b for short vectors (a loop: no BLAS call for two or three entries)."""
    s = 0.0
    for i in range(a.size):
        s += a[i] * b[i]
    return s


@njit(cache=True)
def _matvec(M: FloatArray, x: FloatArray) -> FloatArray:
    """M x for small matrices (loops: no BLAS call)."""
    out = np.zeros(M.shape[0])
    for i in range(M.shape[0]):
        s = 0.0
        for j in range(M.shape[1]):
            s += M[i, j] * x[j]
        out[i] = s
    return out


@njit(cache=True)
def _solve_small(M: FloatArray, rhs: FloatArray) -> tuple[bool, FloatArray]:
    """x with M x = rhs (k×k, k small) by elimination with partial pivoting; False if singular."""
    k = rhs.size
    a = M.copy()
    x = rhs.copy()
    scale = 0.0
    for i in range(k):
        for j in range(k):
            scale = max(scale, abs(a[i, j]))
    for c in range(k):
        p = c
        for r in range(c + 1, k):
            if abs(a[r, c]) > abs(a[p, c]):
                p = r
        if abs(a[p, c]) <= _PIVOT_EPS * (1.0 + scale):
            return False, x
        if p != c:
            for j in range(k):
                a[c, j], a[p, j] = a[p, j], a[c, j]
            x[c], x[p] = x[p], x[c]
        for r in range(c + 1, k):
            f = a[r, c] / a[c, c]
            for j in range(c, k):
                a[r, j] -= f * a[c, j]
            x[r] -= f * x[c]
    for c in range(k - 1, -1, -1):
        s = x[c]
        for j in range(c + 1, k):
            s -= a[c, j] * x[j]
        x[c] = s / a[c, c]
    return True, x


@njit(cache=True)
def _directions(A: FloatArray, active: IntArray, count: int,
                p: int) -> tuple[bool, FloatArray, FloatArray]:
    """For adding constraint ``p`` with the first ``count`` of ``active`` held: the primal step
    direction −P a_p (P the projector onto the active normals' null space) and the active
    multipliers' rates −(A_S A_Sᵀ)⁻¹ A_S a_p; False when A_S A_Sᵀ is singular."""
    d = A.shape[1]
    ap = A[p]
    rate = np.zeros(count)
    if count == 0:
        return True, -ap.copy(), rate
    gram = np.empty((count, count))
    proj = np.empty(count)
    for i in range(count):
        ai = A[active[i]]
        proj[i] = _dot(ai, ap)
        for j in range(count):
            gram[i, j] = _dot(ai, A[active[j]])
    ok, coef = _solve_small(gram, proj)
    if not ok:
        return False, np.zeros(d), rate
    step = -ap.copy()
    for i in range(count):
        step += coef[i] * A[active[i]]
        rate[i] = -coef[i]
    return True, step, rate


@njit("Tuple((int64, float64[::1]))(float64[:, ::1], float64[::1], float64[::1])", cache=True)
def project(A: FloatArray, b: FloatArray, u0: FloatArray) -> tuple[int, FloatArray]:
    """The point of {u : A u ≤ b} nearest ``u0`` (Euclidean), by Goldfarb–Idnani's dual active
    set: (``OK``, u), (``FALL_THROUGH``, u0) when the set is empty, (``NOT_SOLVED``, u0) when
    ``MAX_ITERATIONS`` active-set changes were not enough."""
    m, d = A.shape
    u = u0.copy()
    active = np.empty(d + 1, dtype=np.int64)
    lam = np.zeros(d + 1)
    count = 0
    for _ in range(MAX_ITERATIONS):
        p = -1
        worst = 0.0
        for i in range(m):
            v = _dot(A[i], u) - b[i]
            if v > PRIMAL_TOL * (1.0 + abs(b[i])) and v > worst:
                worst, p = v, i
        if p < 0:
            return 0, u
        lam_p = 0.0
        added = False
        while not added:
            ok, step, rate = _directions(A, active, count, p)
            if not ok:
                return 2, u0
            curvature = -_dot(A[p], step)           # a_pᵀ P a_p ≥ 0
            violation = _dot(A[p], u) - b[p]
            # with d constraints held no direction is left (P = 0): rounding must not make one
            full = (violation / curvature
                    if count < d and curvature > _CURVATURE_EPS * _dot(A[p], A[p]) else math.inf)
            partial, blocking = math.inf, -1
            for i in range(count):
                if rate[i] < 0.0:
                    t = -lam[i] / rate[i]
                    if t < partial:
                        partial, blocking = t, i
            if full == math.inf and partial == math.inf:
                return 1, u0                          # no point meets every constraint
            t = min(full, partial)
            if full < math.inf:
                u = u + t * step
            for i in range(count):
                lam[i] += t * rate[i]
            lam_p += t
            if t == full:
                active[count], lam[count] = p, lam_p
                count += 1
                added = True
            else:                                     # drop the blocking constraint
                for i in range(blocking, count - 1):
                    active[i], lam[i] = active[i + 1], lam[i + 1]
                count -= 1
            if count > d:
                return 2, u0
    return 2, u0


@njit(cache=True)
def _weighted_projection(R: FloatArray, room: FloatArray, own: FloatArray,
                         weights: FloatArray) -> tuple[int, FloatArray]:
    """min ½ (z − own)ᵀ W (z − own) over R z ≤ room, W = diag(weights): (status, z)."""
    root = np.sqrt(weights)
    scaled = R / root[None, :]
    status, u = project(scaled, room, own * root)
    return status, u / root


@njit(cache=True)
def _nearest_step(direction: FloatArray, base: FloatArray, low: FloatArray,
                  high: FloatArray) -> tuple[bool, float]:
    """As ``allocation._nearest_step``: the z nearest 0 with low ≤ base + z·direction ≤ high."""
    z_low, z_high = -math.inf, math.inf
    for i in range(direction.size):
        d = direction[i]
        if d > NULL_DIRECTION_EPS:
            least, most = (low[i] - base[i]) / d, (high[i] - base[i]) / d
        elif d < -NULL_DIRECTION_EPS:
            least, most = (high[i] - base[i]) / d, (low[i] - base[i]) / d
        else:
            continue
        z_low = max(z_low, least)
        z_high = min(z_high, most)
    if z_low <= z_high:
        return True, min(max(0.0, z_low), z_high)
    if z_low - z_high <= PRIMAL_TOL * (1.0 + abs(z_low)):
        return True, 0.5 * (z_low + z_high)
    return False, 0.0


@njit(cache=True)
def _scaled_into_box(f0: FloatArray, low: FloatArray, high: FloatArray) -> tuple[FloatArray, float]:
    """As ``allocation._scaled_into_box``: (λ·f0, λ), λ the largest share of f0 within limits."""
    largest = 0.0
    for i in range(f0.size):
        largest = max(largest, abs(f0[i]))
    slack = BOX_RTOL * (1.0 + largest)
    lam = 1.0
    for i in range(f0.size):
        if f0[i] > high[i] + slack:
            lam = min(lam, high[i] / f0[i])
        elif f0[i] < low[i] - slack:
            lam = min(lam, low[i] / f0[i])
    if lam > 1.0 - SCALE_SNAP:
        lam = 1.0
    return lam * f0, lam


@njit(cache=True)
def _null_space_move(null_space: FloatArray, base: FloatArray, low: FloatArray,
                     high: FloatArray) -> tuple[int, FloatArray]:
    """As ``allocation._null_space_move``: N z, z the smallest that brings ``base`` + N z within
    the limits (N): (status, move)."""
    redundancy = null_space.shape[1]
    if redundancy == 1:
        ok, step = _nearest_step(np.ascontiguousarray(null_space[:, 0]), base, low, high)
        return (0, step * null_space[:, 0]) if ok else (1, base)
    k = base.size
    A = np.empty((2 * k, redundancy))
    b = np.empty(2 * k)
    for i in range(k):
        A[i] = null_space[i]
        A[k + i] = -null_space[i]
        b[i] = high[i] - base[i]
        b[k + i] = base[i] - low[i]
    status, z = project(A, b, np.zeros(redundancy))
    return status, _matvec(null_space, z) if status == 0 else base


@njit(cache=True)
def _priority_fit(table: IntArray, buffer: FloatArray, y: FloatArray, priority_A: FloatArray,
                 null_space: FloatArray, low: FloatArray, high: FloatArray, G: FloatArray,
                 f0: FloatArray) -> tuple[int, FloatArray, float]:
    """One saturated block under ``Saturation.PRIORITY``: the levels (``priority_demand``) met
    for the demand ``y`` (the block's DOFs in level order; N, N·m), the minimum-norm thrusts of
    that (``priority_A``, then the null-space move within ``low``/``high``, N), and the share of
    the block's attainable part of the demand met along it: (status, thrusts, share). ``f0``:
    the demand's minimum-norm thrusts; ``G``: the block's columns in a basis of their range."""
    achieved = np.zeros(y.size)
    for li in range(table.shape[0]):
        kind, start, stop, rows = table[li, 0], table[li, 1], table[li, 2], table[li, 3]
        rising, falling = table[li, 4], table[li, 5]
        o_bound, o_before, o_level = table[li, 6], table[li, 7], table[li, 8]
        o_weights, o_rbound, o_rrows = table[li, 9], table[li, 10], table[li, 11]
        width = stop - start
        if kind == 1:
            high_end, low_end = math.inf, -math.inf
            for r in range(falling):
                ratio = buffer[o_rbound + r]
                for c in range(start):
                    ratio -= buffer[o_rrows + r * start + c] * achieved[c]
                if r < rising:
                    high_end = min(high_end, ratio)
                else:
                    low_end = max(low_end, ratio)
            achieved[start] = (0.5 * (low_end + high_end) if low_end > high_end else
                               min(max(y[start], low_end), high_end))
            continue
        room = buffer[o_bound:o_bound + rows].copy()
        R_level = buffer[o_level:o_level + rows * width].reshape(rows, width)
        if start:
            R_before = buffer[o_before:o_before + rows * start].reshape(rows, start)
            room -= _matvec(R_before, achieved[:start])
        own = y[start:stop].copy()
        met = True
        for r in range(rows):
            if _dot(R_level[r], own) > room[r]:
                met = False
                break
        if met:
            achieved[start:stop] = own
            continue
        status, z = _weighted_projection(R_level, room, own,
                                         buffer[o_weights:o_weights + width].copy())
        if status != 0:
            return status, f0, 1.0
        achieved[start:stop] = z
    fit = _matvec(priority_A, achieved)
    if null_space.shape[1]:
        status, move = _null_space_move(null_space, fit, low, high)
        if status != OK:
            return status, f0, 1.0
        fit = fit + move
    target = _matvec(G, f0)
    share = _dot(target, _matvec(G, fit)) / _dot(target, target)
    return 0, fit, min(share, BELOW_ONE)


@njit("Tuple((int64, float64[::1], float64))(float64[::1], float64[::1], float64[:, ::1], "
      "float64[:, ::1], float64[:, ::1], int64[:, ::1], float64[::1], float64[:, ::1], "
      "float64[:, ::1], float64[::1], float64[::1], boolean)", cache=True)
def saturated_block(f0: FloatArray, y: FloatArray, gauge: FloatArray, blocking: FloatArray,
                    G: FloatArray, table: IntArray, buffer: FloatArray, priority_A: FloatArray,
                    null_space: FloatArray, low: FloatArray, high: FloatArray,
                    priority: bool) -> tuple[int, FloatArray, float]:
    """``ThrustAllocator._saturated_block`` compiled: the thrusts (N) and λ of a block whose
    minimum-norm answer ``f0`` breaks a limit: λ from the attainable set's facets (``gauge``,
    ``blocking``, rows over the ready thrusts), then with ``priority`` and λ < 1 the levels'
    fit (``_priority_fit``, ``y`` the demand in level order), else λ f0 moved into the
    limits along the null space, else scaled into them. (status, thrusts, λ): ``NOT_SOLVED``
    where an active-set QP did not converge (the caller runs the reference)."""
    redundancy = null_space.shape[1]
    if redundancy == 0:
        base, lam = _scaled_into_box(f0, low, high)
    else:
        rho = -math.inf
        for r in range(gauge.shape[0]):
            rho = max(rho, _dot(gauge[r], f0))
        lam = 1.0 if rho <= 1.0 + SCALE_SNAP else (1.0 - BOUNDARY_SHRINK) / rho
        if blocking.shape[0]:
            block_max = -math.inf
            for r in range(blocking.shape[0]):
                block_max = max(block_max, _dot(blocking[r], f0))
            reach = 0.0
            for value in _matvec(G, f0):
                reach = max(reach, abs(value))
            if block_max > BLOCKED_RTOL * (1.0 + reach):
                lam = 0.0
        base = f0.copy() if lam == 1.0 else lam * f0
    if lam < 1.0 and priority:
        status, fit, share = _priority_fit(table, buffer, y, priority_A, null_space, low, high, G,
                                          f0)
        if status != FALL_THROUGH:
            return status, fit, share
    if redundancy == 0:
        return OK, base, lam
    status, move = _null_space_move(null_space, base, low, high)
    if status == OK:
        return OK, base + move, lam
    if status == NOT_SOLVED:
        return NOT_SOLVED, f0, 1.0
    scaled, lam = _scaled_into_box(f0, low, high)
    return OK, scaled, lam
