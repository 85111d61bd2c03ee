"""Thrust allocation by the SVD method of J. Garus, generalised to any thruster readiness.

Given the demanded body-frame forces and moments τ = [X, Y, Z, K, M, N] (N, N·m) this module
finds the thrusts f (N) with B P f = τ, B the 6×n configuration matrix of the vehicle
description and P the diagonal readiness matrix (pᵢᵢ = 0 for a failed thruster). Beyond the
paper, pᵢᵢ may be a thruster's effectiveness eᵢ ∈ (0, 1) (a fouled or damaged propeller gives
eᵢ times the thrust asked of it; ``autopilot.health.effectiveness`` estimates it): the allocation is
then the same method on the weighted matrix T·diag(e) with the commanded thrusts within the
thrusters' own limits, i.e. the effective thrusts eᵢfᵢ within limits scaled by eᵢ, so a thruster
at e = 0.5 is still used, for half of what it gives when healthy.

What the paper gives, and what we add:

* B is split into independent blocks (the paper's horizontal subsystem X, Y, N and the vertical
  one) wherever its sparsity allows; each block T = U S Vᵀ is decomposed once.
* All thrusters ready: f = V [S_T⁻¹; 0] Uᵀ τ (eq. 4.6).
* Some failed: V_f* = Vᵀ without the failed columns, τ = U S V_f* f′ (eq. 4.7). With as many
  ready thrusters as DOFs, f′ = (S V_f*)⁻¹ Uᵀ τ (eq. 4.10). With more, eq. 4.8 as printed needs
  [(S V_f*)ᵀ S V_f*]⁻¹, an m×m matrix of rank ≤ 3 — singular for m > 3 — so we use the
  minimum-norm form f′ = (S V_f*)ᵀ [(S V_f*)(S V_f*)ᵀ]⁻¹ Uᵀ τ, which equals eq. 4.10 at m = 3.
* Rank loss (the ready thrusters cannot span the block's DOFs): the DOF-weighted least-squares
  best, minimum norm among those; the lost directions are reported. On a hull whose righting
  moment holds roll or pitch (:func:`righted_dofs`: Ukwiał's pitch) such a DOF is reported
  apart (``hull_held_dofs``), not among the lost ones a failsafe acts on: with one vertical
  thruster left Ukwiał holds its depth with it, and the fit still gives the pitch controller its
  share, which damps the hull's lightly damped pitch (0.46 Hz). Given up altogether (weighted
  out of the fit, asked nothing), the depth loop pumped that pitch to ±25°; with its share the
  paper's mission with thruster 5 dead kept the pitch within 8° and the depth within 0.13 m.
* Saturation (not in the paper), decided per block when the answer above breaks a limit:

  - Whether the demand is attainable, and the largest share λ of it that is, come from the
    attainable set itself: the ready thrusters within their limits produce a zonotope in τ
    space, whose facets are spanned by (rank − 1) of their columns. Its facets are enumerated
    once per readiness mask (C(n, rank − 1) subsets: 56 for an 8-thruster 6-DOF frame), so the
    gauge ρ(τ) = maxᵢ cᵢ·τ / dᵢ (facet normal cᵢ, support dᵢ) is one small matrix-vector product
    and λ = min(1, 1/ρ) is exact — the "direct allocation" of Durham (1993), with the facet
    search replaced by that product. This is the largest λ a linear programme would find.
  - The thrusts are then the minimum-norm ones that meet λ·τ within the limits,
    min ‖f‖² subject to T f = λ τ and low ≤ f ≤ high, a strictly convex QP of at most a few
    dozen variables, solved by DAQP (Arnström, Bemporad, Axehill 2022), a dual active-set
    solver written for embedded MPC: a few µs here. (The linear programme this replaced, HiGHS
    through ``scipy.optimize.linprog``, took 1.4 ms at the median on BlueROV2 Heavy; its profile
    put 93 % of the call in linprog, mostly scipy's option checks and input cleaning, with
    HiGHS's own solve at 0.3 ms.) The answer is the nearest point to the paper's minimum-norm
    f0 = A τ among those that fit (‖f‖² = ‖f0‖² + ‖f − f0‖² on T f = τ), so it is continuous in
    τ across the edge of the unsaturated region. With no redundant thruster the only answer is
    λ·f0 and no QP is needed. With one redundant thruster (Ukwiał's horizontal block, four
    thrusters on three DOFs; BlueROV2 Heavy with one of its eight failed) the QP is over one
    variable, the step z along the null-space direction n: each limit bounds z to an interval,
    and the answer is the point of their intersection nearest 0, computed directly (3 µs where
    DAQP's update and solve take 10).
  - ``Saturation.PRIORITY`` (default) meets an unattainable demand by DOF priority levels
    (``priority_levels``; by default ``DEFAULT_PRIORITY_LEVELS``: roll and pitch, then heave,
    then yaw, then surge and sway, the order ArduSub's AP_Motors6DOF fits its outputs in):
    lexicographically, the first level as far as the limits allow, then the next within what is
    left, and so on; the levels that can be met are met exactly, and the least-squares remainder
    (weighted by ``dof_priority`` within a level) falls only on the first that cannot and those
    after it. The attainable set of a prefix of levels is the projection of the block's, the
    zonotope of those rows, so its facets are enumerated per mask as above; with the levels
    before held, a level's values lie in a slice of it, {z : R z ≤ room}: a level met there
    costs one product; a level of one DOF that is not gets the nearest end of its interval
    (exact); a level of several a QP over those two or three values (DAQP, a few µs). The
    thrusts are then the minimum-norm ones for that attainable demand (the null-space QP
    above). Under rank loss PRIORITY scales as SCALE does (the weighted fit of what remains).
    (Tried first and left: one DAQP QP over all thrusts per level, 120 µs at the median on
    BlueROV2 Heavy's unattainable demands; and DAQP's own hierarchical mode, which normalises
    each soft row, so a level's residual is not its least squares, and near the edge of the
    attainable set it left a lower level far from its best.)
    ``Saturation.SCALE`` keeps the demand's direction and scales it by λ. An attainable demand
    is met exactly in both; the result always says what was achieved, and nothing is clipped
    silently.

Every matrix that depends on the readiness mask is computed once per mask and cached; the masks
with at most one failed thruster are computed when the allocator is built, so the first
allocation after a single failure costs no more than any other. With effectiveness, P is keyed
on e quantised to ``EFFECTIVENESS_STEP`` (0.05) with a hysteresis of one step (a thruster's
level moves only when its estimate is more than a step away from it), so an estimate that
wanders does not recompute the decomposition every loop: a new level costs one decomposition
of the blocks it touches (≈ 1 ms for BlueROV2 Heavy's 6×8 block), then it is cached. For a
binary P (every eᵢ 0 or 1) nothing changes: the paper's eqs. 4.6–4.10 on T itself.

Imports from ``hal`` only (the vehicle description).
"""

from __future__ import annotations

import enum
import itertools
import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import daqp
import numpy as np
import numpy.typing as npt

from autopilot.priority_kernel import (
    BELOW_ONE,
    BLOCKED_RTOL,
    BOUNDARY_SHRINK,
    BOX_RTOL,
    NULL_DIRECTION_EPS,
    OK,
    PRIMAL_TOL,
    SCALE_SNAP,
    pack_levels,
    saturated_block,
)
from hal.vehicle import DOF_NAMES, VehicleDescription

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IndexArray = npt.NDArray[np.intp]
IntTable = npt.NDArray[np.int64]

_FLOAT64 = np.dtype(np.float64)
"""What a demand is computed in (builtin dtypes are singletons: an identity test suffices)."""

_STRUCTURE_EPS = 1e-9
"""Entries of B smaller than this (in magnitude) are structural zeros when finding blocks."""

_RANK_RTOL = 1e-9
"""Singular values below this fraction of the largest count as zero (rank decisions)."""


_LIMIT_TOL_N = 1e-9
"""Slack (N, N·m) for rounding in the fast-path check of limits and of unreachable directions."""


_AT_LIMIT_N = 1e-6
"""A thrust this close (N) to one of its limits is reported as saturated."""

_HULL_TRIM_MAX_RAD = math.radians(5.0)
"""Roll or pitch is left to the hull when its righting moment (W·BG) holds the trim that the
net buoyancy, carried by the vertical thruster farthest out on that axis, would give within this
angle: Ukwiał's pitch 1.2° (17 N at 0.35 m against 279 N·m); not BlueROV2 Heavy's roll (11°) or
pitch (6°; 2 N at 0.22 and 0.12 m against 2.3 N·m), nor need they be: with four vertical
thrusters no single failure loses a DOF."""

_LOST_DOF_EPS = 1e-9
"""A DOF whose column in the lost directions has a larger norm than this is reported lost."""


_SUPPORT_FLOOR = 1e-12
"""A facet whose support is below this share of the largest passes through 0 (one-sided
thrusters): a demand on its far side is blocked (λ = 0) rather than divided by ≈ 0."""

_NORMAL_SIGN_EPS = 1e-6
_NORMAL_DECIMALS = 9
"""Facet normals from different column subsets are the same facet when they agree to this many
decimals once signed alike (first entry larger than ``_NORMAL_SIGN_EPS`` positive)."""


EFFECTIVENESS_STEP = 0.05
"""Quantum of the effectiveness levels the allocator decomposes for (and its hysteresis)."""

_LEVELS = round(1.0 / EFFECTIVENESS_STEP)
"""Effectiveness levels per unit: a weight is the integer level / ``_LEVELS``."""

_WEIGHTED_CACHE_MAX = 256
"""Most cached solutions of weighted (non-binary) P kept; beyond it they are dropped (the
binary ones stay)."""


_PRIORITY_SHRINK = 1e-6
"""``Saturation.PRIORITY`` meets level j of L (0 first) within the attainable set scaled by
1 − sⱼ, sⱼ = this · (L − j) / L, so a level's slice of the set (1 − sⱼ₊₁)·Z of the next prefix
keeps a width of this / L around what the levels before reached, and the null-space QP of the
final demand has room: scaling about 0 commutes with projection, so a point of
(1 − sⱼ)·proj(Z) has a non-empty slice in (1 − sⱼ)·Z, and a wider one in (1 − sⱼ₊₁)·Z. (One
constant inset for every level left the next level's slice empty to rounding wherever a level
was cut at the boundary: 2360 of 2651 unattainable BlueROV2 Heavy demands fell back to SCALE.)"""

_UNBOUNDED = 1e30
"""DAQP's infinity: a lower bound the level QP's facet rows do not have."""

_QP_SETTINGS = {"primal_tol": PRIMAL_TOL}
"""DAQP settings (see https://darnstrom.github.io/daqp/parameters); the bound tolerance is
tightened from 1e-6 so thrusts leave the solver within a nanonewton of their limits."""



_NO_MOVE = np.zeros(1)
"""The null-space move of a block without redundant thrusters (added to its answer: 0)."""

KNOWN_FORCE_MARGIN = 0.1
"""A failed thruster's known force (a stuck one's) costs a DOF when the ready thrusters, having
cancelled it and holding every other DOF, cannot also give this share of the DOF's reach
(:meth:`ThrustAllocator.dof_reach`) in both directions: the vehicle could hold still on it, at
best, but not steer. Ukwiał at ±75 N with thruster 1 stuck at its limit: the other three must
all be at +75 N to cancel it, X, Y and N have no margin, and the vehicle was carried 300 m off
the track while the mission "went on"; at ±750 N the same ESC stuck at 75 N leaves 90 % of the
reach. The margin the track needs is of the order of the drag of a 0.3 m/s current at cruise
against a reach sized for 1 m/s: a tenth."""

KNOWN_FORCE_CLEAR = 0.2
"""A DOF lost to a known force is given back once this share of its reach is left both ways
(hysteresis: a stuck force read from a noisy rpm near the margin does not flap the failsafe)."""

_KNOWN_FORCE_QUANTUM_N = 0.5
"""Known forces are compared in steps of this (N): the lost DOFs are worked out again only when
one moved by more (a stuck thruster's force is refreshed from each ESC Status)."""

_new_tuple = tuple.__new__
"""Builds the fast path's AllocationResult without the NamedTuple's Python-level ``__new__``
(what ``_make`` does too): 0.1 µs of the 2 µs that path takes."""


DEFAULT_PRIORITY_LEVELS: tuple[int, ...] = (4, 4, 2, 1, 1, 3)
"""Priority level of each DOF [X Y Z K M N] (1 first): roll and pitch, then heave, then yaw,
then surge and sway — attitude and depth before the track, as ArduSub fits its horizontal
outputs into what the vertical and attitude ones leave."""


class Saturation(enum.Enum):
    """What the allocator does with a demand no thrust vector within the limits can meet."""

    SCALE = "scale"
    """Achieve the largest multiple λ·τ (0 ≤ λ < 1) of the demand: its direction is kept."""

    PRIORITY = "priority"
    """Meet the DOFs level by level (``priority_levels``): each level's weighted least-squares
    best within what the levels before it leave (lexicographic bounded least squares)."""


class Form(enum.Enum):
    """Which of the paper's equations (or our extension) gives a block's unsaturated thrusts."""

    EQ_4_6 = "eq. 4.6 (all thrusters ready)"
    EQ_4_10 = "eq. 4.10 (as many ready thrusters as DOFs)"
    MINIMUM_NORM = "minimum-norm form of eq. 4.8 (more ready thrusters than DOFs)"
    WEIGHTED_LEAST_SQUARES = "DOF-weighted least squares (rank loss)"


class AllocationError(ValueError):
    """A demand or readiness mask the allocator cannot take (wrong shape, type, NaN, infinite)."""


class AllocationResult(NamedTuple):
    """What one allocation did (its arrays are shared with the allocator's answer: read only).

    ``thrust_n``: thrust per thruster (N), ordered as the vehicle's thrusters, zero where not
    ready. ``tau_demanded``/``tau_achieved``: [X Y Z K M N] (N, N·m, body frame) asked and
    produced (B P f). ``saturated``: thrusters at a limit. ``attainable``: the demand was met
    exactly. ``scale``: the share λ of the demand met along its direction (1.0 when met; for
    ``Saturation.PRIORITY`` the best-fit share). ``lost_dofs``: DOFs the ready thrusters can no
    longer produce on their own (names from ``DOF_NAMES``); ``lost_directions``: unit vectors in
    τ space (rows) that no combination of the ready thrusters produces.
    """

    thrust_n: FloatArray
    tau_demanded: FloatArray
    tau_achieved: FloatArray
    saturated: BoolArray
    attainable: bool
    scale: float
    lost_dofs: tuple[str, ...]
    lost_directions: FloatArray
    known_n: FloatArray


@dataclass(frozen=True)
class Block:
    """An independent part of B: the DOF rows and thruster columns that touch only each other.

    ``dofs``/``thrusters``: indices into τ and into the vehicle's thrusters. ``T``: the block's
    configuration matrix (DOFs × thrusters), the paper's T for Ukwiał's horizontal subsystem.
    ``U``, ``singular_values``, ``Vt``: its decomposition T = U S Vᵀ (eq. 4.2).
    """

    dofs: IndexArray
    thrusters: IndexArray
    T: FloatArray
    U: FloatArray
    singular_values: FloatArray
    Vt: FloatArray

    @property
    def S(self) -> FloatArray:
        """The m×n matrix S = [S_T | 0] of eq. 4.2."""
        S = np.zeros(self.T.shape)
        S[: self.singular_values.size, : self.singular_values.size] = np.diag(
            self.singular_values)
        return S


@dataclass(frozen=True)
class _BlockSolution:
    """One block's allocation for one readiness mask: eq. 4.6 / 4.10 / min-norm / weighted LS.

    ``gauge`` (facets×k, k ready thrusters): rows cᵢᵀ G / dᵢ with G the ready columns in an
    orthonormal basis of their range (see :func:`facet_gauge`), so ρ = max(gauge @ f0) is the
    attainable set's gauge of the block's attainable part of a demand (≤ 1: attainable);
    ``blocking``: rows cᵢᵀ G of its facets through 0 (none without one-sided thrusters).
    ``null_space`` (k×(k − rank)): orthonormal, T_active N = 0; ``redundancy`` = k − rank;
    ``null_space_qp``: a DAQP workspace set up for min ‖z‖² over N z within bounds (None when
    the redundancy is 0 or 1: one direction is solved in closed form, :func:`_nearest_step`),
    so a call only updates the bounds; ``null_vector``, ``null_list``: N's one column, as an
    array and as a list (redundancy 1).
    ``G``: T_active in that basis (rank × k). ``priority_dofs``: the block's DOFs (indices
    into τ) in priority-level order; ``priority``: its levels (:class:`_PriorityLevel`; empty
    under rank loss, where ``Saturation.PRIORITY`` scales as SCALE does); ``priority_A``: the
    minimum-norm thrusts of a demand in that order (A's columns reordered);
    ``priority_table``, ``priority_buffer``: the levels packed for the compiled kernel
    (:func:`autopilot.priority_kernel.pack_levels`).
    """

    block: Block
    form: Form
    active: IndexArray
    A: FloatArray
    low_n: FloatArray
    high_n: FloatArray
    lost_directions: FloatArray
    gauge: FloatArray
    blocking: FloatArray
    null_space: FloatArray
    redundancy: int
    null_space_qp: Any
    null_vector: FloatArray
    null_list: list[float]
    G: FloatArray
    priority_dofs: IndexArray
    priority: tuple[_PriorityLevel, ...]
    priority_A: FloatArray
    priority_table: IntTable
    priority_buffer: FloatArray
    high_list: list[float]
    low_list: list[float]
    high_slack: list[float]
    low_slack: list[float]
    """The limits, and the limits plus rounding slack (N), as lists for the quick per-call tests
    (a list compare beats numpy's at this size)."""


@dataclass(frozen=True)
class _MaskSolution:
    """The whole vehicle's allocation for one readiness mask, with the fast-path matrices.

    ``bound_check @ τ <= bound_rhs`` holds exactly when f = A τ is within every limit (no
    slack: the fast path never passes a limit) and τ has no component the ready thrusters cannot
    produce (lost or uncontrolled directions, to rounding): then A τ is the answer and the
    demand is met; otherwise the slow path decides. ``reach_rhs``: the bounds of the rows after
    the 2n thrust rows (the unreachable directions) alone. ``lost_dofs``: the DOFs lost even
    with those the hull holds given up; ``hull_held``: the DOFs the thrusters lost that the
    hull's righting moment holds. ``B_effective`` = B P (what the
    commanded thrusts produce). ``null_space`` (n×r): orthonormal columns, B P N = 0, zero rows
    for thrusters not ready.
    """

    A: FloatArray
    B_effective: FloatArray
    null_space: FloatArray
    bound_check: FloatArray
    bound_rhs: list[float]
    reach_rhs: list[float]
    blocks: tuple[_BlockSolution, ...]
    lost_dofs: tuple[str, ...]
    lost_directions: FloatArray
    hull_held: tuple[str, ...]


def find_blocks(B: FloatArray) -> list[tuple[IndexArray, IndexArray]]:
    """Split B (6×n) into independent (DOF rows, thruster columns) blocks.

    Two DOFs share a block when a thruster acts on both; rows of B that are all zero (DOFs no
    thruster acts on) belong to no block. Returns index arrays, blocks ordered by first DOF.
    """
    touches = np.abs(B) > _STRUCTURE_EPS
    unassigned = set(np.flatnonzero(touches.any(axis=1)).tolist())
    blocks = []
    while unassigned:
        dofs = {min(unassigned)}
        thrusters: set[int] = set()
        grew = True
        while grew:
            new_thrusters = set(np.flatnonzero(touches[sorted(dofs)].any(axis=0)).tolist())
            new_dofs = set(np.flatnonzero(touches[:, sorted(new_thrusters)].any(axis=1)).tolist())
            grew = new_thrusters != thrusters or new_dofs != dofs
            thrusters, dofs = new_thrusters, dofs | new_dofs
        unassigned -= dofs
        blocks.append((np.array(sorted(dofs)), np.array(sorted(thrusters))))
    return blocks


def _rank(singular_values: FloatArray) -> int:
    if singular_values.size == 0 or singular_values[0] == 0.0:
        return 0
    return int(np.sum(singular_values > _RANK_RTOL * singular_values[0]))


def _decompose(dofs: IndexArray, thrusters: IndexArray, B: FloatArray) -> Block:
    """T = U S Vᵀ (eq. 4.2) for one block."""
    T = B[np.ix_(dofs, thrusters)]
    U, sigma, Vt = np.linalg.svd(T)
    return Block(dofs=dofs, thrusters=thrusters, T=T, U=U, singular_values=sigma, Vt=Vt)


def facet_gauge(G: FloatArray, low_n: FloatArray,
                high_n: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The attainable set Z = {G f : low ≤ f ≤ high} as (gauge rows, blocking rows).

    ``G`` (r×k) has rank r, so Z is a zonotope with non-empty interior in Rʳ; each facet is
    parallel to r − 1 independent columns of G, so the unit normals cᵢ of all such subsets (both
    signs, duplicates removed) with supports dᵢ = max over the box of cᵢ·G f give
    Z = {y : cᵢ·y ≤ dᵢ for all i}. Facets with dᵢ > 0 become gauge rows cᵢ / dᵢ: λ y ∈ Z for
    λ ≤ 1 / maxᵢ (cᵢ·y / dᵢ). Facets through 0 (dᵢ = 0, from one-sided thrusters) are returned as
    blocking rows cᵢ: a y with cᵢ·y > 0 has no positive multiple in Z.
    """
    r, k = G.shape
    if r == 1:
        normals = np.ones((1, 1))
    else:
        subsets = np.array(list(itertools.combinations(range(k), r - 1)))
        U, sigma, _ = np.linalg.svd(G[:, subsets].transpose(1, 0, 2))   # (subsets, r, r − 1)
        spans = sigma[:, -1] > _RANK_RTOL * np.linalg.norm(G)           # Frobenius: no SVD
        normals = U[spans, :, -1]
        first = np.argmax(np.abs(normals) > _NORMAL_SIGN_EPS, axis=1)
        normals *= np.sign(normals[np.arange(normals.shape[0]), first])[:, None]
        _, unique = np.unique(np.round(normals, _NORMAL_DECIMALS), axis=0, return_index=True)
        normals = normals[np.sort(unique)]
    normals = np.vstack([normals, -normals])
    along = normals @ G
    support = np.maximum(along * high_n, along * low_n).sum(axis=1)
    through_zero = support <= _SUPPORT_FLOOR * support.max()
    gauge: FloatArray = normals[~through_zero] / support[~through_zero, None]
    blocking: FloatArray = normals[through_zero]
    return gauge, blocking


def _block_solution(block: Block, ready: BoolArray, weights: FloatArray, levels: IndexArray,
                    low_n: FloatArray, high_n: FloatArray) -> _BlockSolution:
    """The paper's decomposition applied to one readiness mask of one block (eqs. 4.6–4.10)."""
    local = np.flatnonzero(ready[block.thrusters])
    m = block.dofs.size
    T_active = block.T[:, local]
    if local.size:
        U_a, s_a, Vt_a = np.linalg.svd(T_active)
    else:
        U_a, s_a = np.eye(m), np.zeros(0)
    rank = _rank(s_a)                                     # = rank of S V_f* (U is orthogonal)
    SV = block.S @ block.Vt[:, local]                     # S V_f*, m × (ready count), eq. 4.7
    A: FloatArray
    if rank == m and local.size == block.thrusters.size:
        S_star = np.zeros((block.thrusters.size, m))
        S_star[:m, :m] = np.diag(1.0 / block.singular_values[:m])
        A, form = block.Vt.T @ S_star @ block.U.T, Form.EQ_4_6
    elif rank == m and local.size == m:
        A, form = np.linalg.inv(SV) @ block.U.T, Form.EQ_4_10
    elif rank == m:                                       # eq. 4.8 in its minimum-norm form
        A, form = SV.T @ np.linalg.inv(SV @ SV.T) @ block.U.T, Form.MINIMUM_NORM
    else:                                                 # rank loss: weighted least squares
        root_w = np.sqrt(weights[block.dofs])
        A = np.asarray(np.linalg.pinv(root_w[:, None] * (block.U @ SV)) * root_w[None, :],
                       dtype=np.float64)
        form = Form.WEIGHTED_LEAST_SQUARES
    lost = np.zeros((m - rank, 6))
    lost[:, block.dofs] = U_a[:, rank:].T
    thrusters = block.thrusters[local]
    low, high = low_n[thrusters], high_n[thrusters]
    basis = U_a[:, :rank]                                 # orthonormal basis of T_active's range
    G = basis.T @ T_active
    order = np.argsort(levels[block.dofs], kind="stable")
    priority_dofs = block.dofs[order]
    redundancy = local.size - rank
    null_space = np.ascontiguousarray(Vt_a[rank:].T) if redundancy else np.zeros((local.size, 0))
    no_facets = np.zeros((0, rank))                      # no redundancy: λ from the box alone
    gauge, blocking = facet_gauge(G, low, high) if redundancy else (no_facets, no_facets)
    priority = (priority_levels_of(T_active[order], levels[priority_dofs],
                                   weights[priority_dofs], low, high)
                if rank == m and local.size else ())
    priority_table, priority_buffer = pack_levels(priority)
    return _BlockSolution(
        block=block, form=form, active=thrusters, A=A, low_n=low, high_n=high,
        lost_directions=lost,
        gauge=gauge @ G, blocking=blocking @ G,
        null_space=null_space, redundancy=redundancy,
        null_space_qp=(_qp_model(np.eye(redundancy), null_space, high, low) if redundancy > 1
                       else None),
        null_vector=np.ascontiguousarray(null_space[:, 0]) if redundancy == 1 else np.zeros(0),
        null_list=null_space[:, 0].tolist() if redundancy == 1 else [],
        G=G,
        priority_dofs=priority_dofs,
        priority=priority,
        priority_A=np.ascontiguousarray(A[:, order]),
        priority_table=priority_table, priority_buffer=priority_buffer,
        high_list=high.tolist(), low_list=low.tolist(),
        high_slack=(high + _LIMIT_TOL_N).tolist(), low_slack=(low - _LIMIT_TOL_N).tolist())


def _qp_model(H: FloatArray, A: FloatArray, high_n: FloatArray, low_n: FloatArray) -> Any:
    """A DAQP workspace for min ½ xᵀHx + qᵀx subject to low ≤ A x ≤ high (q = 0 until updated).

    With more bounds than rows of A the first ones bound x itself (DAQP's convention). A call
    then only updates q or the bounds and solves: no setup on the loop path.
    """
    model = daqp.Model()
    model.setup(H, np.zeros(H.shape[0]), A, high_n, low_n)
    model.settings = _QP_SETTINGS
    return model


@dataclass(frozen=True)
class _PriorityLevel:
    """One level of ``Saturation.PRIORITY`` in one block (of full row rank), for one mask.

    The block's DOFs in level order are indexed 0…m−1; this level has rows ``start:stop``, its
    prefix (this level and those before it) rows ``0:stop``. The prefix's attainable set is the
    zonotope of those rows of T_active (the projection of the block's), {y : R y ≤ rhs} with
    R its facet rows over rhs (:func:`facet_gauge`: gauge rows with rhs 1, facets
    through 0 with rhs 0); the level is met within {y : R y ≤ ``bound``}, that set scaled by
    1 − sⱼ (``_PRIORITY_SHRINK``); ``R_before``, ``R_level`` = R's columns of the levels before
    this one and of this one. ``qp`` (a level of more than one DOF): a DAQP workspace for
    min ½ (z − y)ᵀ W (z − y) over the level's values z with R_level z ≤ room (W its DOFs'
    weights, ``weights``; room per call), None for one DOF. A level of one DOF has its rows
    ordered by the sign of its column (the first ``rising`` positive, then negative up to row
    ``falling``, then zeros), and those first ``falling`` rows divided by the column's entry:
    ``ratio_bound`` and ``ratio_rows`` (the columns before this level), so its interval is a
    product and two slices.
    """

    start: int
    stop: int
    bound: FloatArray
    R_before: FloatArray
    R_level: FloatArray
    weights: FloatArray
    qp: Any
    rising: int
    falling: int
    ratio_bound: FloatArray
    ratio_rows: FloatArray


def priority_levels_of(T_levelled: FloatArray, row_levels: IndexArray, weights: FloatArray,
                       low_n: FloatArray, high_n: FloatArray) -> tuple[_PriorityLevel, ...]:
    """The levels of one block: ``T_levelled`` its rows of T_active (DOFs × ready thrusters,
    full row rank) ordered by ``row_levels`` (ascending), each row's DOF weight, and the ready
    thrusters' limits (N)."""
    ends = [int(e) for e in np.flatnonzero(np.diff(row_levels)) + 1] + [T_levelled.shape[0]]
    out = []
    start = 0
    for j, stop in enumerate(ends):
        gauge, blocking = facet_gauge(T_levelled[:stop], low_n, high_n)
        R = np.vstack([gauge, blocking])
        shrink = _PRIORITY_SHRINK * (len(ends) - j) / len(ends)
        bound = np.concatenate([np.full(gauge.shape[0], 1.0 - shrink),
                                np.zeros(blocking.shape[0])])
        column = R[:, start]
        rising = falling = 0
        if stop - start == 1:                   # rows by the sign of the level's column
            order = np.argsort(np.where(column > 0.0, 0, np.where(column < 0.0, 1, 2)),
                               kind="stable")
            R, bound, column = R[order], bound[order], column[order]
            rising, falling = int(np.sum(column > 0.0)), int(np.sum(column != 0.0))
        R_level = np.ascontiguousarray(R[:, start:stop])
        w = weights[start:stop]
        qp = None
        if stop - start > 1:
            qp = daqp.Model()
            qp.setup(np.diag(w), np.zeros(w.size), R_level, np.ones(R.shape[0]),
                     np.full(R.shape[0], -_UNBOUNDED))
            qp.settings = _QP_SETTINGS
        out.append(_PriorityLevel(
            start=start, stop=stop, bound=bound,
            R_before=np.ascontiguousarray(R[:, :start]), R_level=R_level, weights=w, qp=qp,
            rising=rising, falling=falling, ratio_bound=bound[:falling] / column[:falling],
            ratio_rows=np.ascontiguousarray(R[:falling, :start] / column[:falling, None])))
        start = stop
    return tuple(out)


def priority_demand(levels: tuple[_PriorityLevel, ...], y: FloatArray) -> FloatArray | None:
    """What ``Saturation.PRIORITY`` achieves of a block's demand ``y`` (its DOFs in level order;
    N, N·m), or None where a level's QP has no answer (then the caller scales).

    Level by level, with the levels before it held at what they achieved and the levels after it
    free (the prefix's zonotope says nothing of them), the level's values z are confined to the
    slice R_level z ≤ room of that zonotope, scaled by 1 − sⱼ (``_PRIORITY_SHRINK``): a level
    met there is taken as it is; else a level of one DOF gets the end of its interval nearest
    its demand, a level of more DOFs the weighted least-squares point of the slice (a QP over
    those few values). Exact to that scaling; the result is attainable with room to spare.
    """
    achieved = np.zeros(y.size)
    for level in levels:
        start = level.start              # the levels from here on are 0 in ``achieved``
        if level.qp is None:             # met exactly when within its interval
            ratios = (level.ratio_bound - level.ratio_rows.dot(achieved[:start]) if start
                      else level.ratio_bound)
            high = float(ratios[:level.rising].min(initial=math.inf))
            low = float(ratios[level.rising:].max(initial=-math.inf))
            achieved[start] = (0.5 * (low + high) if low > high else
                               min(max(float(y[start]), low), high))
            continue
        own = y[start:level.stop]
        room = level.bound - level.R_before.dot(achieved[:start]) if start else level.bound
        if float((level.R_level.dot(own) - room).max()) <= 0.0:
            achieved[start:level.stop] = own
            continue
        level.qp.update(f=-level.weights * own, bupper=room)
        z, _, flag, _ = level.qp.solve()
        if flag < 1:
            return None
        achieved[start:level.stop] = z
    return achieved


def _nearest_step(direction: list[float], base: list[float], low: list[float],
                  high: list[float]) -> float | None:
    """The z nearest 0 with low ≤ base + z·direction ≤ high entry by entry (N), or None when no
    z fits.

    This is min z² over the one null-space direction of a block with one redundant thruster,
    the QP DAQP solves for more. Entries whose direction is ≈ 0 do not bound z (λ put their
    ``base`` inside the limits, to rounding). Intervals that miss each other by rounding only (a
    demand on the attainable set's boundary leaves exactly one z) meet at their middle; the
    caller clips the thrusts into the limits.
    """
    z_low, z_high = -math.inf, math.inf
    for d, b, lo, hi in zip(direction, base, low, high, strict=True):
        if d > NULL_DIRECTION_EPS:
            least, most = (lo - b) / d, (hi - b) / d
        elif d < -NULL_DIRECTION_EPS:
            least, most = (hi - b) / d, (lo - b) / d
        else:
            continue
        if least > z_low:
            z_low = least
        if most < z_high:
            z_high = most
    if z_low <= z_high:
        return min(max(0.0, z_low), z_high)
    if z_low - z_high <= PRIMAL_TOL * (1.0 + abs(z_low)):
        return 0.5 * (z_low + z_high)
    return None


def _null_space_move(bs: _BlockSolution, base: FloatArray) -> FloatArray | None:
    """N z with z the smallest that brings ``base`` + N z within the block's limits (N), or None
    when the QP has no solution: in closed form for one redundant thruster, else by DAQP."""
    if bs.redundancy == 1:
        step = _nearest_step(bs.null_list, base.tolist(), bs.low_list, bs.high_list)
        return None if step is None else step * bs.null_vector
    bs.null_space_qp.update(bupper=bs.high_n - base, blower=bs.low_n - base)
    z, _, flag, _ = bs.null_space_qp.solve()
    return bs.null_space.dot(z) if flag >= 1 else None


def _lost_with_free(lost: FloatArray, free: BoolArray) -> FloatArray:
    """The lost directions (rows, τ space) that stay lost when the DOFs ``free`` may take any
    value: the combinations of ``lost``'s orthonormal rows with no component on them."""
    if not free.any():
        return lost
    on_free = lost[:, free]                                 # r × f
    _, s, vt = np.linalg.svd(on_free.T)
    rank = int((s > _LOST_DOF_EPS).sum())
    return np.asarray(vt[rank:] @ lost)


def righted_dofs(vehicle: VehicleDescription) -> tuple[int, ...]:
    """Indices of the DOFs (K 3, M 4) the hull's righting moment holds well enough that their
    loss is no reason for a failsafe: those on which the net buoyancy, carried by the
    vertical-force thruster farthest out on that axis, trims the hull by at most
    ``_HULL_TRIM_MAX_RAD``."""
    rb = vehicle.rigid_body
    held = []
    for dof, axis in ((3, 1), (4, 0)):                       # K: lever along y; M: along x
        arms = [abs(t.position_m[axis]) for t in vehicle.thrusters if abs(t.direction[2]) > 0.0]
        trim_nm = abs(rb.net_buoyancy_n) * max(arms, default=0.0)
        if rb.righting_moment_nm > 0.0 and trim_nm <= rb.righting_moment_nm * math.sin(
                _HULL_TRIM_MAX_RAD):
            held.append(dof)
    return tuple(held)


def _scaled_into_box(f0: FloatArray, bs: _BlockSolution) -> tuple[FloatArray, float]:
    """(λ·f0, λ) with λ ≤ 1 the largest share of f0 within the block's limits (low ≤ 0 ≤ high).

    A thrust past a limit by less than ``BOX_RTOL`` of the largest is rounding (an ill-
    conditioned T turns an exact 0 into ±1e-9 N) and caps nothing; the caller clips it.
    """
    values = f0.tolist()
    slack = BOX_RTOL * (1.0 + max(map(abs, values)))
    lam = 1.0
    for value, lo, hi in zip(values, bs.low_list, bs.high_list, strict=True):
        if value > hi + slack:
            lam = min(lam, hi / value)
        elif value < lo - slack:
            lam = min(lam, lo / value)
    lam = 1.0 if lam > 1.0 - SCALE_SNAP else lam
    return lam * f0, lam


class ThrustAllocator:
    """Distributes a demanded τ among the thrusters by Garus's SVD method (see module docstring).

    ``B``: configuration matrix (6×n, rows X Y Z K M N, columns thrusters). ``low_n``/``high_n``:
    per-thruster thrust limits (N, low ≤ 0 ≤ high, low < high). ``dof_priority``: six weights
    (X…N) for rank loss and, within a level, for ``Saturation.PRIORITY``; larger is more
    important. ``priority_levels``: six positive integers (X…N), the level of each DOF for
    ``Saturation.PRIORITY`` (1 is met first; equal numbers share a level). ``hull_dofs``:
    indices of the DOFs (K 3, M 4) the hull's righting moment holds (:func:`righted_dofs`):
    lost, they are reported in ``hull_held_dofs``, not in ``lost_dofs``. ``compiled``: an
    unattainable demand under PRIORITY goes through the compiled kernel
    (:mod:`autopilot.priority_kernel`); False runs its reference (``priority_demand`` and DAQP),
    which the tests pin the kernel to. The readiness
    mask starts all-ready; change it with :meth:`set_readiness`. One allocator serves one loop
    thread: the cached DAQP workspaces are reused call after call.
    """

    def __init__(self, B: npt.ArrayLike, low_n: npt.ArrayLike, high_n: npt.ArrayLike, *,
                 dof_priority: Sequence[float] = (1.0,) * 6,
                 saturation: Saturation = Saturation.PRIORITY,
                 priority_levels: Sequence[int] = DEFAULT_PRIORITY_LEVELS,
                 hull_dofs: Sequence[int] = (), compiled: bool = True) -> None:
        B = np.array(B, dtype=float)
        if B.ndim != 2 or B.shape[0] != 6 or B.shape[1] < 1 or not np.isfinite(B).all():
            raise AllocationError(f"B must be a finite 6×n matrix, got shape {B.shape}")
        n = int(B.shape[1])
        self.low_n: FloatArray = np.array(low_n, dtype=float).reshape(-1)
        self.high_n: FloatArray = np.array(high_n, dtype=float).reshape(-1)
        if self.low_n.shape != (n,) or self.high_n.shape != (n,):
            raise AllocationError(f"limits must have {n} entries, one per thruster")
        if not (np.all(self.low_n <= 0.0) and np.all(self.high_n >= 0.0)
                and np.all(self.low_n < self.high_n)):
            raise AllocationError("limits must satisfy low ≤ 0 ≤ high and low < high for every "
                                  "thruster (one that cannot push is a failed one: not ready)")
        weights = np.array(dof_priority, dtype=float)
        if weights.shape != (6,) or not np.all(weights > 0) or not np.isfinite(weights).all():
            raise AllocationError("dof_priority must be six positive finite weights (X Y Z K M N)")
        levels = np.array(priority_levels)
        if (levels.shape != (6,) or levels.dtype.kind not in "iu"
                or not np.all(levels >= 1)):
            raise AllocationError("priority_levels must be six integers ≥ 1 (X Y Z K M N; 1 is "
                                  f"met first), got {priority_levels!r}")
        self.priority_levels: IndexArray = levels.astype(np.intp)
        self._hull = np.zeros(6, dtype=bool)
        self._hull[list(hull_dofs)] = True
        self.B: FloatArray = B
        self._n: int = n
        self.dof_priority: FloatArray = weights
        self.saturation = Saturation(saturation)
        self.compiled = compiled
        self.blocks = tuple(_decompose(d, t, B) for d, t in find_blocks(B))
        controlled = np.zeros(6, dtype=bool)
        for block in self.blocks:
            controlled[block.dofs] = True
        self._controlled = controlled
        self.uncontrolled_dofs = tuple(DOF_NAMES[i] for i in np.flatnonzero(~controlled))
        self._cache: dict[bytes, _MaskSolution] = {}
        self._weighted_keys: list[bytes] = []
        self._none_saturated = np.zeros(n, dtype=bool)
        self._none_saturated.flags.writeable = False
        self._no_known = np.zeros(n)
        self._no_known.flags.writeable = False
        self._high_at_limit = self.high_n - _AT_LIMIT_N
        self._low_at_limit = self.low_n + _AT_LIMIT_N
        full = np.full(n, _LEVELS, dtype=np.int16)
        for failed in range(n):
            self._mask_solution(np.where(np.arange(n) != failed, full, 0))
        self._readiness = np.ones(n, dtype=bool)
        self._levels = full
        self._effectiveness_given: object = None
        self._solution = self._mask_solution(full)
        self._reach: tuple[_MaskSolution, tuple[float, ...]] | None = None
        self._known_key: tuple[_MaskSolution, bytes] | None = None
        self._known_lost: tuple[str, ...] = ()

    @classmethod
    def from_vehicle(cls, vehicle: VehicleDescription, *,
                     dof_priority: Sequence[float] = (1.0,) * 6,
                     saturation: Saturation = Saturation.PRIORITY,
                     priority_levels: Sequence[int] = DEFAULT_PRIORITY_LEVELS) -> ThrustAllocator:
        """An allocator for a vehicle description's B and thrust limits; roll and pitch, lost,
        are reported apart where :func:`righted_dofs` says the hull's righting moment holds
        them."""
        low, high = vehicle.thrust_limits_n
        return cls(vehicle.configuration_matrix(), low, high, dof_priority=dof_priority,
                   saturation=saturation, priority_levels=priority_levels,
                   hull_dofs=righted_dofs(vehicle))

    @property
    def thruster_count(self) -> int:
        """Number of thrusters n (columns of B)."""
        return self._n

    @property
    def hull_held_dofs(self) -> tuple[str, ...]:
        """The DOFs the ready thrusters lost that the hull's righting moment holds (not in
        ``lost_dofs``), e.g. ("M",) for Ukwiał with one vertical thruster."""
        return self._solution.hull_held

    def dof_reach(self) -> tuple[float, ...]:
        """Per DOF X…N, the largest |τᵢ| (N, N·m) the ready thrusters give on DOF i alone (every
        other DOF held at 0), the weaker of its two directions; 0 for a lost DOF. Worked out
        once per readiness and effectiveness (twelve allocations)."""
        if self._reach is not None and self._reach[0] is self._solution:
            return self._reach[1]
        big = 10.0 * float(abs(self.low_n).sum() + abs(self.high_n).sum()) + 1.0
        reach = []
        for i in range(6):
            ends = []
            for sign in (1.0, -1.0):
                demand = np.zeros(6)
                demand[i] = sign * big
                ends.append(abs(float(self.allocate(demand).tau_achieved[i])))
            reach.append(min(ends))
        self._reach = (self._solution, tuple(reach))
        return self._reach[1]

    @property
    def readiness(self) -> BoolArray:
        """The current readiness mask P (True: thruster ready), a copy."""
        return self._readiness.copy()

    @property
    def effectiveness(self) -> FloatArray:
        """The effectiveness levels P is built with (multiples of ``EFFECTIVENESS_STEP``), a
        copy; 1.0 for every thruster until :meth:`set_effectiveness`."""
        return self._levels / float(_LEVELS)

    @property
    def P(self) -> FloatArray:
        """The diagonal of P in use: readiness × effectiveness level (0 for a failed thruster)."""
        return np.where(self._readiness, self._levels / float(_LEVELS), 0.0)

    @property
    def null_space(self) -> FloatArray:
        """Commanded thrusts that give no τ under the P in use: an orthonormal basis N (n×r,
        read only) with B P N = 0, zero rows for the thrusters not ready; r = ready thrusters −
        rank, the redundancy the SVD leaves (Ukwiał: 1, its four horizontal thrusters alike;
        BlueROV2 Heavy: 2)."""
        return self._solution.null_space

    @property
    def forms(self) -> tuple[Form, ...]:
        """Per block (as :attr:`blocks`), the equation that gives its thrusts under this mask."""
        return tuple(bs.form for bs in self._solution.blocks)

    def set_readiness(self, ready: Sequence[bool] | npt.NDArray[np.bool_]) -> None:
        """Set the readiness mask P: one bool per thruster, False for a failed one.

        The decomposition for each mask is computed on its first use and cached. A bad mask
        raises :class:`AllocationError` and changes nothing.
        """
        mask = np.asarray(ready)
        if (mask.shape != (self.thruster_count,) or mask.dtype.kind not in "bi"
                or (mask.dtype.kind == "i" and not ((mask == 0) | (mask == 1)).all())):
            raise AllocationError(
                f"readiness must be {self.thruster_count} booleans, got {np.asarray(ready)!r}")
        mask = mask.astype(bool)
        solution = self._mask_solution(np.where(mask, self._levels, 0))
        self._readiness = mask
        self._solution = solution

    def set_effectiveness(self, effectiveness: Sequence[float] | FloatArray) -> bool:
        """Set each thruster's effectiveness eᵢ ∈ [0, 1] (1 healthy): P = diag(ready · e).

        e is held in levels of ``EFFECTIVENESS_STEP``: a thruster's level moves (to the nearest
        level) only when its eᵢ is more than one step away from it, so P and its cached
        decomposition change only when an estimate really moves. Returns True when P changed.
        Values that are not n finite numbers in [0, 1] raise :class:`AllocationError` and
        change nothing. The tuple given last time, given again, returns False at once (the
        loop passes the fit's report every step; it changes at the fit's 20 Hz).
        """
        if effectiveness is self._effectiveness_given:
            return False
        try:
            e = np.array(effectiveness, dtype=float)
        except (TypeError, ValueError) as exc:
            raise AllocationError(f"effectiveness must be {self.thruster_count} numbers in "
                                  f"[0, 1], got {effectiveness!r}") from exc
        if (e.shape != (self.thruster_count,) or not np.isfinite(e).all()
                or not ((e >= 0.0) & (e <= 1.0)).all()):
            raise AllocationError(f"effectiveness must be {self.thruster_count} numbers in "
                                  f"[0, 1], got {effectiveness!r}")
        # a tuple cannot change, and given twice it moves nothing: a level is within half a
        # step of the e it was set from, and one not set was within a step of e already
        self._effectiveness_given = effectiveness if isinstance(effectiveness, tuple) else None
        current = self._levels / float(_LEVELS)
        moved = np.abs(e - current) > EFFECTIVENESS_STEP + 1e-12
        if not moved.any():
            return False
        levels = np.where(moved, np.rint(e * _LEVELS), self._levels).astype(np.int16)
        solution = self._mask_solution(np.where(self._readiness, levels, 0))
        self._levels = levels
        self._solution = solution
        return True

    def _mask_solution(self, levels: npt.NDArray[np.int16]) -> _MaskSolution:
        """The cached solution for P = diag(levels / _LEVELS), computed on first use."""
        key = levels.astype(np.int16).tobytes()
        solution = self._cache.get(key)
        return self._solve_mask(levels, key) if solution is None else solution

    def _solve_mask(self, levels: npt.NDArray[np.int16], key: bytes) -> _MaskSolution:
        n = self.thruster_count
        ready = levels > 0
        weights = levels / float(_LEVELS)
        binary = bool(np.all((levels == 0) | (levels == _LEVELS)))
        B_effective = self.B * weights[None, :]
        blocks = tuple(
            _block_solution(b if np.all(weights[b.thrusters] % 1.0 == 0.0)
                            else _decompose(b.dofs, b.thrusters, B_effective),
                            ready, self.dof_priority, self.priority_levels, self.low_n,
                            self.high_n)
            for b in self.blocks)
        A = np.zeros((n, 6))
        for bs in blocks:
            A[np.ix_(bs.active, bs.block.dofs)] = bs.A
        lost = np.vstack([np.zeros((0, 6))] + [bs.lost_directions for bs in blocks])
        held = self._hull & (np.linalg.norm(lost, axis=0) > _LOST_DOF_EPS)
        lost_dofs = tuple(DOF_NAMES[j] for j in np.flatnonzero(
            np.linalg.norm(_lost_with_free(lost, held), axis=0) > _LOST_DOF_EPS))
        unreachable = np.vstack([lost, np.eye(6)[~self._controlled]])
        rounding = np.full(2 * unreachable.shape[0], _LIMIT_TOL_N)
        null_space = np.zeros((n, sum(bs.redundancy for bs in blocks)))
        column = 0
        for bs in blocks:
            if bs.redundancy:
                null_space[bs.active, column:column + bs.redundancy] = bs.null_space
                column += bs.redundancy
        null_space.flags.writeable = False
        solution = _MaskSolution(
            A=A,
            B_effective=B_effective,
            null_space=null_space,
            bound_check=np.vstack([A, -A, unreachable, -unreachable]),
            bound_rhs=np.concatenate([self.high_n, -self.low_n, rounding]).tolist(),
            reach_rhs=rounding.tolist(),
            blocks=blocks,
            lost_dofs=lost_dofs,
            lost_directions=lost,
            hull_held=tuple(DOF_NAMES[j] for j in np.flatnonzero(held)),
        )
        if not binary:
            self._weighted_keys.append(key)
            if len(self._weighted_keys) > _WEIGHTED_CACHE_MAX:
                del self._cache[self._weighted_keys.pop(0)]
        self._cache[key] = solution
        return solution

    def allocate(self, tau: npt.ArrayLike) -> AllocationResult:
        """Thrusts (N) for the demand ``tau`` = [X Y Z K M N] (N, N·m, body frame).

        Raises :class:`AllocationError` for a demand that is not six finite real numbers.
        """
        try:
            tau = np.array(tau)
        except (TypeError, ValueError) as exc:       # ragged nesting, unconvertible objects
            raise AllocationError(f"tau must be 6 real numbers [X Y Z K M N], got {tau!r}") from exc
        if tau.dtype is not _FLOAT64 or tau.shape != (6,):
            tau = self._checked(tau, "tau", (6,))
        sol = self._solution
        stacked = sol.bound_check.dot(tau)   # the method: 0.3 µs less than np.dot's dispatch
        # every row within its bound (a list compare is faster than numpy's at this size):
        # limits kept and no unreachable component, so A τ meets τ (to rounding) — achieved is τ
        rows = stacked.tolist()
        if all(map(operator.le, rows, sol.bound_rhs)):
            return _new_tuple(AllocationResult, (stacked[: self._n], tau, tau,
                                                 self._none_saturated, True, 1.0, sol.lost_dofs,
                                                 sol.lost_directions, self._no_known))
        if not all(map(math.isfinite, tau.tolist())):
            raise AllocationError(f"tau must be finite, got {tau}")
        reachable = all(map(operator.le, rows[2 * self._n:], sol.reach_rhs))
        return self._allocate_saturated(tau, sol, stacked[: self._n], reachable)

    @staticmethod
    def _checked(values: FloatArray, name: str, shape: tuple[int | None, ...]) -> FloatArray:
        """``values`` as float64 of ``shape`` (None: any length), or AllocationError naming it."""
        wanted = "×".join("k" if s is None else str(s) for s in shape)
        if values.dtype.kind not in "fiu":
            raise AllocationError(f"{name} must be real numbers ({wanted}), got "
                                  f"{values.dtype} values {values!r}")
        if values.ndim != len(shape) or any(
                s is not None and s != got for s, got in zip(shape, values.shape, strict=True)):
            raise AllocationError(f"{name} must be {wanted} numbers [X Y Z K M N], got shape "
                                  f"{values.shape}")
        return values.astype(np.float64)

    def allocate_batch(self, taus: npt.ArrayLike) -> FloatArray:
        """Thrusts (k×n, N) for k demands (k×6): rows follow the same rules as :meth:`allocate`."""
        try:
            taus = np.array(taus)
        except (TypeError, ValueError) as exc:
            raise AllocationError(f"taus must be k×6 real numbers, got {taus!r}") from exc
        taus = self._checked(taus, "taus", (None, 6))
        sol = self._solution
        stacked = taus @ sol.bound_check.T
        within = (stacked <= np.array(sol.bound_rhs)).all(axis=1)
        thrusts: FloatArray = stacked[:, : self.thruster_count].copy()
        for row in np.flatnonzero(~within):
            thrusts[row] = self.allocate(taus[row]).thrust_n
        return thrusts

    def _allocate_saturated(self, tau: FloatArray, sol: _MaskSolution, f_min_norm: FloatArray,
                            reachable: bool) -> AllocationResult:
        """Per block: keep the minimum-norm answer where it fits, else search (SCALE/PRIORITY).

        The demand is met when every block met its share exactly (λ = 1: the QP's equality holds
        to its tolerance, far inside a µN) and it has no unreachable component (``reachable``,
        from the fast path's rows for the lost and uncontrolled directions).
        """
        f = f_min_norm                          # zero where not ready; ours to change
        scale = 1.0
        for bs in sol.blocks:
            f0 = f_min_norm[bs.active]
            values = f0.tolist()
            if (all(map(operator.le, values, bs.high_slack))
                    and all(map(operator.ge, values, bs.low_slack))):
                continue
            f[bs.active], lam = self._saturated_block(bs, f0, tau)
            scale = min(scale, lam)
        f = np.minimum(np.maximum(f, self.low_n), self.high_n)   # rounding never passes a limit
        at_limit = (f >= self._high_at_limit) | (f <= self._low_at_limit)
        return AllocationResult(f, tau, sol.B_effective.dot(f), at_limit,
                                reachable and scale == 1.0, scale, sol.lost_dofs,
                                sol.lost_directions, self._no_known)

    def _saturated_block(self, bs: _BlockSolution, f0: FloatArray,
                         tau: FloatArray) -> tuple[FloatArray, float]:
        """Thrusts for a block whose minimum-norm answer ``f0`` (for the demand ``tau``) breaks a
        limit, and λ.

        With no redundant thruster T f = λ T f0 has the one answer λ f0, and λ comes from the
        limits alone. Otherwise λ comes from the gauge, then f = λ f0 + N z with z the smallest
        that brings f inside the limits: f0 is in the row space of T_active, so
        ‖f‖² = λ²‖f0‖² + ‖z‖² and this is the minimum-norm f with T f = λ T f0, a QP in the
        null-space coordinates only. PRIORITY replaces both, for an unattainable demand, by the
        level-by-level demand (:func:`priority_demand`) and its minimum-norm thrusts, and
        reports as λ the share of the block's attainable part of the demand met along it
        (< 1). Should a QP have no solution (it has not in any test), λ f0 scaled into the box
        is the answer: within the limits, and reported as it is. All of it by the compiled
        kernel (:func:`autopilot.priority_kernel.saturated_block`), or by its reference in
        Python where the kernel is off or could not converge.
        """
        priority = self.saturation is Saturation.PRIORITY and bool(bs.priority)
        if self.compiled:
            status, f, lam = saturated_block(
                f0, tau[bs.priority_dofs], bs.gauge, bs.blocking, bs.G, bs.priority_table,
                bs.priority_buffer, bs.priority_A, bs.null_space, bs.low_n, bs.high_n, priority)
            if status == OK:
                return f, lam
        return self._saturated_reference(bs, f0, tau, priority)

    @staticmethod
    def _saturated_reference(bs: _BlockSolution, f0: FloatArray, tau: FloatArray,
                             priority: bool) -> tuple[FloatArray, float]:
        """:meth:`_saturated_block` in Python (``priority_demand``, DAQP): the compiled
        kernel's reference."""
        if not bs.redundancy:
            base, lam = _scaled_into_box(f0, bs)
        else:
            rho = max(bs.gauge.dot(f0).tolist())
            lam = 1.0 if rho <= 1.0 + SCALE_SNAP else (1.0 - BOUNDARY_SHRINK) / rho
            if bs.blocking.size and float(bs.blocking.dot(f0).max()) > BLOCKED_RTOL * (
                    1.0 + float(np.abs(bs.G.dot(f0)).max())):
                lam = 0.0
            base = f0 if lam == 1.0 else lam * f0
        if lam < 1.0 and priority:
            demand = priority_demand(bs.priority, tau[bs.priority_dofs])
            move = None
            if demand is not None:
                fit = bs.priority_A.dot(demand)
                move = _null_space_move(bs, fit) if bs.redundancy else _NO_MOVE
            if move is not None:
                y = bs.G.dot(f0)
                fit = fit + move
                return fit, min(float(y.dot(bs.G.dot(fit)) / y.dot(y)), BELOW_ONE)
        if not bs.redundancy:
            return base, lam
        move = _null_space_move(bs, base)
        return (base + move, lam) if move is not None else _scaled_into_box(f0, bs)

    def allocate_with_known(self, tau: npt.ArrayLike, known_n: npt.ArrayLike) -> AllocationResult:
        """Thrusts (N) for ``tau`` (N, N·m, body frame) when failed thrusters still push with
        known forces ``known_n`` (N, one per thruster; 0 for every other): τ_rest = τ − B f_known
        is distributed over the ready thrusters by the SVD method (eq. 4.6–4.10 as
        :meth:`allocate`, limits kept), and the result's ``tau_demanded`` is τ, its
        ``tau_achieved`` B P f + B f_known, the τ the vehicle really gets, and its ``lost_dofs``
        add those the known forces leave no margin on (:meth:`lost_to_known`). A known force on
        a thruster that is ready, or values that are not n finite numbers, raise
        :class:`AllocationError` and change nothing."""
        try:
            known = np.array(known_n, dtype=float)
        except (TypeError, ValueError) as exc:
            raise AllocationError(f"known_n must be {self._n} numbers (N), got "
                                  f"{known_n!r}") from exc
        if known.shape != (self._n,) or not np.isfinite(known).all():
            raise AllocationError(f"known_n must be {self._n} finite numbers (N), got "
                                  f"{known_n!r}")
        pushing_ready = self._readiness & (known != 0.0)
        if pushing_ready.any():
            raise AllocationError("known forces are for thrusters out of the allocation; "
                                  f"thrusters {(np.flatnonzero(pushing_ready) + 1).tolist()} "
                                  "are ready")
        try:
            demand = np.array(tau, dtype=float)
        except (TypeError, ValueError) as exc:
            raise AllocationError(f"tau must be 6 real numbers [X Y Z K M N], got {tau!r}") from exc
        tau_known = self.B.dot(known)
        result = self.allocate(demand - tau_known if demand.shape == (6,) else demand)
        lost = self._lost_to_known(known, tau_known)
        if lost:
            lost = tuple(d for d in DOF_NAMES if d in lost or d in result.lost_dofs)
        return result._replace(tau_demanded=result.tau_demanded + tau_known,
                               tau_achieved=result.tau_achieved + tau_known, known_n=known,
                               lost_dofs=lost or result.lost_dofs)

    @property
    def lost_to_known(self) -> tuple[str, ...]:
        """The DOFs the last :meth:`allocate_with_known` found its known forces leave no margin
        on: the ready thrusters, cancelling them and holding every other DOF, cannot give
        ``KNOWN_FORCE_MARGIN`` of the DOF's reach both ways (``KNOWN_FORCE_CLEAR`` to give it
        back). Only blocks of full rank are judged: in one that lost a direction (Ukwiał's
        vertical pair with one failed) the mask's lost and hull-held DOFs say it already."""
        return self._known_lost

    def _lost_to_known(self, known: FloatArray, tau_known: FloatArray) -> tuple[str, ...]:
        sol = self._solution
        key = np.rint(known / _KNOWN_FORCE_QUANTUM_N).astype(np.int64).tobytes()
        if self._known_key is not None and self._known_key[0] is sol and self._known_key[1] == key:
            return self._known_lost
        reach = self.dof_reach()
        lost = []
        for bs in sol.blocks:
            if bs.lost_directions.size:       # its lost or hull-held DOFs are said already
                continue
            for j in bs.block.dofs.tolist():
                share = (KNOWN_FORCE_CLEAR if DOF_NAMES[j] in self._known_lost
                         else KNOWN_FORCE_MARGIN)
                for sign in (1.0, -1.0):
                    demand = np.zeros(6)
                    demand[bs.block.dofs] = -tau_known[bs.block.dofs]
                    demand[j] += sign * share * reach[j]
                    if not self.allocate(demand).attainable:
                        lost.append(DOF_NAMES[j])
                        break
        lost.sort(key=DOF_NAMES.index)
        self._known_key, self._known_lost = (sol, key), tuple(lost)
        return self._known_lost
