"""Thrust allocation by the SVD method of J. Garus, generalised to any thruster readiness.

Given the demanded body-frame forces and moments τ = [X, Y, Z, K, M, N] (N, N·m) this module
finds the thrusts f (N) with B P f = τ, B the 6×n configuration matrix of the vehicle
description and P the diagonal readiness matrix (pᵢᵢ = 0 for a failed thruster).

What the paper gives, and what we add:

* B is split into independent blocks (the paper's horizontal subsystem X, Y, N and the vertical
  one) wherever its sparsity allows; each block T = U S Vᵀ is decomposed once.
* All thrusters ready: f = V [S_T⁻¹; 0] Uᵀ τ (eq. 4.6).
* Some failed: V_f* = Vᵀ without the failed columns, τ = U S V_f* f′ (eq. 4.7). With as many
  ready thrusters as DOFs, f′ = (S V_f*)⁻¹ Uᵀ τ (eq. 4.10). With more, eq. 4.8 as printed needs
  [(S V_f*)ᵀ S V_f*]⁻¹, an m×m matrix of rank ≤ 3 — singular for m > 3 — so we use the
  minimum-norm form f′ = (S V_f*)ᵀ [(S V_f*)(S V_f*)ᵀ]⁻¹ Uᵀ τ, which equals eq. 4.10 at m = 3.
* Rank loss (the ready thrusters cannot span the block's DOFs): the DOF-weighted least-squares
  best, minimum norm among those; the lost directions are reported.
* Saturation (not in the paper): when the unconstrained answer breaks a thruster's asymmetric
  limits we move along the null space of T P, closed-form for one redundant thruster and a small
  linear programme beyond that, so an attainable demand is still met exactly. An unattainable one
  is scaled down along its own direction as little as possible (``Saturation.SCALE``), or
  solved as a DOF-weighted bounded least-squares problem (``Saturation.PRIORITY``). The result
  always says what was achieved; nothing is clipped silently.

Every matrix that depends on the readiness mask is computed once per mask and cached.

Imports from ``hal`` only (the vehicle description).
"""

from __future__ import annotations

import enum
import math
import operator
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.optimize import linprog, lsq_linear

from hal.vehicle import DOF_NAMES, VehicleDescription

_STRUCTURE_EPS = 1e-9
"""Entries of B smaller than this (in magnitude) are structural zeros when finding blocks."""

_RANK_RTOL = 1e-9
"""Singular values below this fraction of the largest count as zero (rank decisions)."""

_SCALE_SNAP = 1e-9
"""A scale λ this close to 1 is rounding on a demand at the edge of the attainable set: λ = 1."""

_LIMIT_TOL_N = 1e-9
"""Slack (N, N·m) for rounding in the fast-path check of limits and of unreachable directions."""


class Saturation(enum.Enum):
    """What the allocator does with a demand no thrust vector within the limits can meet."""

    SCALE = "scale"
    """Achieve the largest multiple λ·τ (0 ≤ λ < 1) of the demand: its direction is kept."""

    PRIORITY = "priority"
    """Minimise the DOF-priority-weighted squared error within the limits (bounded LSQ)."""


class AllocationError(ValueError):
    """A demand or readiness mask the allocator cannot take (wrong shape, NaN, infinite)."""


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

    thrust_n: np.ndarray
    tau_demanded: np.ndarray
    tau_achieved: np.ndarray
    saturated: np.ndarray
    attainable: bool
    scale: float
    lost_dofs: tuple[str, ...]
    lost_directions: np.ndarray


@dataclass(frozen=True)
class _Block:
    """An independent part of B: the DOF rows and thruster columns that touch only each other."""

    dofs: np.ndarray
    thrusters: np.ndarray
    T: np.ndarray
    U: np.ndarray
    S: np.ndarray
    Vt: np.ndarray


@dataclass(frozen=True)
class _BlockSolution:
    """One block's allocation for one readiness mask: eq. 4.6 / 4.10 / min-norm / weighted LS."""

    block: _Block
    active: np.ndarray
    T_active: np.ndarray
    A: np.ndarray
    null_space: np.ndarray
    low_n: np.ndarray
    high_n: np.ndarray
    lost_directions: np.ndarray
    line_search: _LineSearch | None
    high_slack_n: np.ndarray
    low_slack_n: np.ndarray
    high_slack: list[float]
    low_slack: list[float]
    """The limits plus rounding slack (N), as arrays for vector tests and as lists for the
    quick per-call fit test (a list compare beats numpy's at this size)."""


@dataclass(frozen=True)
class _MaskSolution:
    """The whole vehicle's allocation for one readiness mask, with the fast-path matrices.

    ``bound_check @ τ <= bound_rhs`` holds exactly when f = A τ is within every limit and τ has
    no component the ready thrusters cannot produce (lost or uncontrolled directions): then
    A τ is the answer and the demand is met; otherwise the slow path decides.
    """

    A: np.ndarray
    bound_check: np.ndarray
    bound_rhs: list[float]
    blocks: tuple[_BlockSolution, ...]
    lost_dofs: tuple[str, ...]
    lost_directions: np.ndarray


def find_blocks(B: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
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


def _rank(singular_values: np.ndarray) -> int:
    if singular_values.size == 0 or singular_values[0] == 0.0:
        return 0
    return int(np.sum(singular_values > _RANK_RTOL * singular_values[0]))


def _decompose(dofs: np.ndarray, thrusters: np.ndarray, B: np.ndarray) -> _Block:
    """T = U S Vᵀ (eq. 4.2) for one block, S the m×n matrix [S_T | 0]."""
    T = B[np.ix_(dofs, thrusters)]
    U, sigma, Vt = np.linalg.svd(T)
    S = np.zeros(T.shape)
    S[: sigma.size, : sigma.size] = np.diag(sigma)
    return _Block(dofs=dofs, thrusters=thrusters, T=T, U=U, S=S, Vt=Vt)


def _block_solution(block: _Block, ready: np.ndarray, weights: np.ndarray,
                    low_n: np.ndarray, high_n: np.ndarray) -> _BlockSolution:
    """The paper's decomposition applied to one readiness mask of one block (eqs. 4.6–4.10)."""
    local = np.flatnonzero(ready[block.thrusters])
    m = block.dofs.size
    T_active = block.T[:, local]
    U_a, s_a, Vt_a = np.linalg.svd(T_active) if local.size else (np.eye(m), np.zeros(0), None)
    rank = _rank(s_a)                                     # = rank of S V_f* (U is orthogonal)
    SV = block.S @ block.Vt[:, local]                     # S V_f*, m × (ready count), eq. 4.7
    if rank == m and local.size == block.thrusters.size:
        sigma = np.diag(block.S)[:m]
        S_star = np.zeros((block.thrusters.size, m))
        S_star[:m, :m] = np.diag(1.0 / sigma)
        A = block.Vt.T @ S_star @ block.U.T               # eq. 4.6
    elif rank == m and local.size == m:
        A = np.linalg.inv(SV) @ block.U.T                 # eq. 4.10
    elif rank == m:
        A = SV.T @ np.linalg.inv(SV @ SV.T) @ block.U.T   # eq. 4.8 in its minimum-norm form
    else:
        root_w = np.sqrt(weights[block.dofs])             # rank loss: weighted least squares
        A = np.linalg.pinv(root_w[:, None] * (block.U @ SV)) * root_w[None, :]
    lost = np.zeros((m - rank, 6))
    lost[:, block.dofs] = U_a[:, rank:].T
    null_space = Vt_a[rank:].T if Vt_a is not None else np.zeros((0, 0))
    thrusters = block.thrusters[local]
    low, high = low_n[thrusters], high_n[thrusters]
    k = null_space.shape[1] if null_space.size else 0
    line_search = _LineSearch(null_space[:, 0] if k else None, low, high) if k <= 1 else None
    return _BlockSolution(block=block, active=thrusters, T_active=T_active, A=A,
                          null_space=null_space, low_n=low, high_n=high, lost_directions=lost,
                          line_search=line_search, high_slack_n=high + _LIMIT_TOL_N,
                          low_slack_n=low - _LIMIT_TOL_N,
                          high_slack=(high + _LIMIT_TOL_N).tolist(),
                          low_slack=(low - _LIMIT_TOL_N).tolist())


class _LineSearch:
    """Closed-form saturation handling for a block with at most one redundant thruster.

    Finds the largest λ ≤ 1 and a z with low ≤ λ·f0 + z·n ≤ high (n the null-space vector of
    the ready thrusters, or none), z nearest 0 so the answer stays closest to minimum norm.
    Each thruster i with nᵢ ≠ 0 bounds z between two lines in λ:
    lowerᵢ(λ) = lower_pᵢ + slopeᵢ·λ ≤ z ≤ upperᵢ(λ), slopeᵢ = −f0ᵢ/nᵢ; the set is non-empty while
    every lower line stays below every upper line, so each pair (i, j) whose gap closes as λ
    grows caps λ at gap_roomᵢⱼ / gap_slopeᵢⱼ. A thruster with nᵢ = 0 caps λ at its limit / f0ᵢ.
    λ = 0, z = 0 is always feasible (0 is within every thruster's limits).
    Everything that does not depend on τ is computed here, once per readiness mask.
    """

    def __init__(self, n: np.ndarray | None, low: np.ndarray, high: np.ndarray) -> None:
        n = np.zeros(low.size) if n is None else n
        self.n = n
        self.moving = np.abs(n) > _STRUCTURE_EPS
        self.fixed = ~self.moving
        self.has_fixed = bool(self.fixed.any())
        safe = np.where(self.moving, n, 1.0)
        self.lower_p = np.where(n > 0, low / safe, high / safe)[self.moving]
        self.upper_p = np.where(n > 0, high / safe, low / safe)[self.moving]
        self.neg_inv_n = (-1.0 / safe)[self.moving]
        self.gap_room = self.upper_p[None, :] - self.lower_p[:, None]
        self.low_fixed, self.high_fixed = low[self.fixed], high[self.fixed]

    def solve(self, f0: np.ndarray) -> tuple[float, np.ndarray]:
        """(λ, f) with f = λ·f0 + z·n inside the limits, λ as large as possible (≤ 1)."""
        lam = 1.0
        if self.has_fixed:
            g = f0[self.fixed]
            safe = np.where(g == 0.0, 1.0, g)
            caps = np.where(g > 0, self.high_fixed / safe,
                            np.where(g < 0, self.low_fixed / safe, np.inf))
            lam = min(lam, float(caps.min()))
        if self.lower_p.size == 0:
            lam = 1.0 if lam > 1.0 - _SCALE_SNAP else lam
            return lam, lam * f0
        slope = f0[self.moving] * self.neg_inv_n
        lo_z = float((self.lower_p + slope * lam).max())
        hi_z = float((self.upper_p + slope * lam).min())
        if lo_z > hi_z + _LIMIT_TOL_N:
            gap_slope = slope[:, None] - slope[None, :]
            rising = gap_slope > 0
            lam = min(lam, float(np.min(self.gap_room[rising] / gap_slope[rising])))
            lam = 1.0 if lam > 1.0 - _SCALE_SNAP else max(lam, 0.0)
            lo_z = float((self.lower_p + slope * lam).max())
            hi_z = float((self.upper_p + slope * lam).min())
        z = min(max(0.0, lo_z), max(lo_z, hi_z))
        return lam, lam * f0 + z * self.n


def _scale_by_lp(f0: np.ndarray, N: np.ndarray, low: np.ndarray,
                 high: np.ndarray) -> tuple[float, np.ndarray]:
    """Largest λ ≤ 1 and exact thrusts λ·f0 + N z within the limits, by one small LP (HiGHS).

    For k ≥ 2 redundant thrusters (``N`` is n×k). Variables (z, λ): maximise λ subject to
    low ≤ λ f0 + N z ≤ high, 0 ≤ λ ≤ 1. λ = 0, z = 0 is always feasible.
    """
    k = N.shape[1]
    f0c = f0[:, None]
    A_ub = np.vstack([np.hstack([N, f0c]), np.hstack([-N, -f0c])])
    b_ub = np.concatenate([high, -low])
    c = np.zeros(k + 1)
    c[-1] = -1.0
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=[(None, None)] * k + [(0, 1)], method="highs")
    if res.status != 0:
        return 0.0, np.zeros_like(f0)
    lam = float(res.x[-1])
    lam = 1.0 if lam > 1.0 - _SCALE_SNAP else lam
    return lam, lam * f0 + N @ res.x[:k]


class ThrustAllocator:
    """Distributes a demanded τ among the thrusters by Garus's SVD method (see module docstring).

    ``B``: configuration matrix (6×n, rows X Y Z K M N, columns thrusters). ``low_n``/``high_n``:
    per-thruster thrust limits (N, low ≤ 0 ≤ high). ``dof_priority``: six weights (X…N) for rank
    loss and for ``Saturation.PRIORITY``; larger is more important. The readiness mask starts
    all-ready; change it with :meth:`set_readiness`.
    """

    def __init__(self, B: np.ndarray, low_n: np.ndarray, high_n: np.ndarray, *,
                 dof_priority: tuple[float, ...] = (1.0,) * 6,
                 saturation: Saturation = Saturation.SCALE) -> None:
        B = np.array(B, dtype=float)
        if B.ndim != 2 or B.shape[0] != 6 or B.shape[1] < 1 or not np.isfinite(B).all():
            raise AllocationError(f"B must be a finite 6×n matrix, got shape {B.shape}")
        n = B.shape[1]
        self.low_n = np.array(low_n, dtype=float).reshape(-1)
        self.high_n = np.array(high_n, dtype=float).reshape(-1)
        if self.low_n.shape != (n,) or self.high_n.shape != (n,):
            raise AllocationError(f"limits must have {n} entries, one per thruster")
        if not (np.all(self.low_n <= 0.0) and np.all(self.high_n >= 0.0)):
            raise AllocationError("limits must satisfy low ≤ 0 ≤ high for every thruster")
        weights = np.array(dof_priority, dtype=float)
        if weights.shape != (6,) or not np.all(weights > 0) or not np.isfinite(weights).all():
            raise AllocationError("dof_priority must be six positive finite weights (X Y Z K M N)")
        self.B = B
        self.dof_priority = weights
        self.saturation = Saturation(saturation)
        self.blocks = tuple(_decompose(d, t, B) for d, t in find_blocks(B))
        controlled = np.zeros(6, dtype=bool)
        for block in self.blocks:
            controlled[block.dofs] = True
        self._controlled = controlled
        self.uncontrolled_dofs = tuple(DOF_NAMES[i] for i in np.flatnonzero(~controlled))
        self._cache: dict[bytes, _MaskSolution] = {}
        self._readiness = np.ones(n, dtype=bool)
        self._none_saturated = np.zeros(n, dtype=bool)
        self._none_saturated.flags.writeable = False
        self._high_at_limit = self.high_n - 1e-6
        self._low_at_limit = self.low_n + 1e-6
        self._solution = self._solve_mask(self._readiness)

    @classmethod
    def from_vehicle(cls, vehicle: VehicleDescription, **options) -> ThrustAllocator:
        """An allocator for a vehicle description's B and thrust limits."""
        low, high = vehicle.thrust_limits_n
        return cls(vehicle.configuration_matrix(), low, high, **options)

    @property
    def thruster_count(self) -> int:
        """Number of thrusters n (columns of B)."""
        return self.B.shape[1]

    @property
    def readiness(self) -> np.ndarray:
        """The current readiness mask P (True: thruster ready), a copy."""
        return self._readiness.copy()

    def set_readiness(self, ready) -> None:
        """Set the readiness mask P: one bool per thruster, False for a failed one.

        The decomposition for each mask is computed on its first use and cached.
        """
        mask = np.asarray(ready)
        if mask.shape != (self.thruster_count,) or mask.dtype.kind not in "bi":
            raise AllocationError(
                f"readiness must be {self.thruster_count} booleans, got {np.asarray(ready)!r}")
        mask = mask.astype(bool)
        solution = self._mask_solution(mask)
        self._readiness = mask
        self._solution = solution

    def _mask_solution(self, ready: np.ndarray) -> _MaskSolution:
        """The cached solution for a readiness mask, computed on first use."""
        solution = self._cache.get(ready.tobytes())
        return self._solve_mask(ready) if solution is None else solution

    def _solve_mask(self, ready: np.ndarray) -> _MaskSolution:
        n = self.thruster_count
        blocks = tuple(_block_solution(b, ready, self.dof_priority, self.low_n, self.high_n)
                       for b in self.blocks)
        A = np.zeros((n, 6))
        for bs in blocks:
            A[np.ix_(bs.active, bs.block.dofs)] = bs.A
        lost = np.vstack([np.zeros((0, 6))] + [bs.lost_directions for bs in blocks])
        lost_dofs = tuple(DOF_NAMES[j] for j in range(6)
                          if lost.size and np.linalg.norm(lost[:, j]) > 1e-9)
        unreachable = np.vstack([lost, np.eye(6)[~self._controlled]])
        bounds = np.concatenate([self.high_n, -self.low_n, np.zeros(2 * unreachable.shape[0])])
        solution = _MaskSolution(
            A=A,
            bound_check=np.vstack([A, -A, unreachable, -unreachable]),
            bound_rhs=(bounds + _LIMIT_TOL_N).tolist(),
            blocks=blocks,
            lost_dofs=lost_dofs,
            lost_directions=lost,
        )
        self._cache[ready.tobytes()] = solution
        return solution

    def allocate(self, tau) -> AllocationResult:
        """Thrusts (N) for the demand ``tau`` = [X Y Z K M N] (N, N·m, body frame).

        Raises :class:`AllocationError` for a demand that is not six finite numbers.
        """
        tau = np.array(tau, dtype=float)
        if tau.shape != (6,):
            raise AllocationError(f"tau must be 6 numbers [X Y Z K M N], got shape {tau.shape}")
        sol = self._solution
        stacked = np.dot(sol.bound_check, tau)
        # every row within its bound (a list compare is faster than numpy's at this size):
        # limits kept and no unreachable component, so A τ meets τ (to rounding) — achieved is τ
        if all(map(operator.le, stacked.tolist(), sol.bound_rhs)):
            return AllocationResult(stacked[: self.thruster_count], tau, tau, self._none_saturated,
                                    True, 1.0, sol.lost_dofs, sol.lost_directions)
        if not all(map(math.isfinite, tau.tolist())):
            raise AllocationError(f"tau must be finite, got {tau}")
        return self._allocate_saturated(tau, sol, stacked[: self.thruster_count])

    def allocate_batch(self, taus) -> np.ndarray:
        """Thrusts (k×n, N) for k demands (k×6): rows follow the same rules as :meth:`allocate`."""
        taus = np.asarray(taus, dtype=float)
        if taus.ndim != 2 or taus.shape[1] != 6:
            raise AllocationError(f"taus must be k×6, got shape {taus.shape}")
        sol = self._solution
        stacked = taus @ sol.bound_check.T
        within = (stacked <= np.array(sol.bound_rhs)).all(axis=1)
        thrusts = stacked[:, : self.thruster_count].copy()
        for row in np.flatnonzero(~within):
            thrusts[row] = self.allocate(taus[row]).thrust_n
        return thrusts

    def _allocate_saturated(self, tau: np.ndarray, sol: _MaskSolution,
                            f_min_norm: np.ndarray) -> AllocationResult:
        """Per block: keep the minimum-norm answer where it fits, else search (SCALE/PRIORITY)."""
        f = np.zeros(self.thruster_count)
        scale = 1.0
        for index, bs in enumerate(sol.blocks):
            f0 = f_min_norm[bs.active]
            values = f0.tolist()
            if (all(map(operator.le, values, bs.high_slack))
                    and all(map(operator.ge, values, bs.low_slack))):
                f[bs.active] = f0
                continue
            f_b, lam = self._saturated_block(index, bs, f0)
            f[bs.active] = np.minimum(np.maximum(f_b, bs.low_n), bs.high_n)
            scale = min(scale, lam)
        achieved = self.B @ f
        error = max(map(abs, (achieved - tau).tolist()))
        met = error <= 1e-7 * (1.0 + max(map(abs, tau.tolist())))
        at_limit = (f >= self._high_at_limit) | (f <= self._low_at_limit)
        return AllocationResult(f, tau, achieved, at_limit, met, scale, sol.lost_dofs,
                                sol.lost_directions)

    def _saturated_block(self, index: int, bs: _BlockSolution,
                         f0: np.ndarray) -> tuple[np.ndarray, float]:
        """Thrusts for block ``index`` whose minimum-norm answer ``f0`` breaks a limit, and λ."""
        if bs.line_search is not None:
            lam, f_b = bs.line_search.solve(f0)
        else:
            cascaded = self._cascade(index, bs, f0)
            if cascaded is not None:
                return cascaded, 1.0
            lam, f_b = _scale_by_lp(f0, bs.null_space, bs.low_n, bs.high_n)
        if lam >= 1.0 or self.saturation is Saturation.SCALE:
            return f_b, lam
        target = bs.T_active @ f0
        root_w = np.sqrt(self.dof_priority[bs.block.dofs])
        fit = lsq_linear(root_w[:, None] * bs.T_active, root_w * target,
                         bounds=(bs.low_n, bs.high_n), method="bvls")
        along = float(target @ (bs.T_active @ fit.x) / max(target @ target, 1e-300))
        return fit.x, along

    def _cascade(self, index: int, bs: _BlockSolution, f0: np.ndarray) -> np.ndarray | None:
        """Cascaded generalised inverse: a quick exact answer for k ≥ 2 redundant thrusters.

        Thrusters past a limit are fixed at it and the rest of the demand is re-allocated among
        the others with the cached solution for that smaller mask, until all fit. Returns the
        block's thrusts when they meet the demand exactly within the limits, else None (the
        linear programme then decides; the cascade can miss attainable demands).
        """
        target = bs.T_active @ f0
        f = f0
        pinned = np.zeros(f.size, dtype=bool)
        ready = self._readiness.copy()
        exact = True
        past = (f > bs.high_slack_n) | (f < bs.low_slack_n)
        while past.any():
            f = np.minimum(np.maximum(f, bs.low_n), bs.high_n)
            pinned |= past
            ready[bs.active[pinned]] = False
            smaller = self._mask_solution(ready).blocks[index]
            if smaller.active.size == 0:
                return None
            exact = exact and smaller.lost_directions.size == 0
            f[~pinned] = smaller.A @ (target - bs.T_active[:, pinned] @ f[pinned])
            past = (f > bs.high_slack_n) | (f < bs.low_slack_n)
        if exact:
            return f    # every re-allocation had full rank: T f = target by construction
        error = np.abs(bs.T_active @ f - target).max()
        return f if error <= 1e-9 * (1.0 + np.abs(target).max()) else None
