"""The speed that fits: the share of its speed a leg can fly now, from what the allocator
delivered of the horizontal demand.

Imports nothing of ours; pure (the caller passes ``dt_s``). The allocator meets the DOFs in
priority order (``autopilot.allocation``: attitude, depth, heading, then surge and sway), so
on a leg against the current the horizontal demand is the one cut. Its achieved share

    s = clip(τ_a,xy · τ_d,xy / |τ_d,xy|², 0, 1)   (X, Y in the body frame, N)

says by how much. The speed factor k falls at ``down_per_s`` × (1 − s) while the demand is cut
and rises at ``up_per_s`` while it is met, between ``min_factor`` and 1: in steady state the
horizontal demand is cut by the share up / down at most (2.5 % with the defaults), so the
cross-track correction keeps its thrust and the vehicle flies the leg slower instead of
saturating for minutes. The track guidance flies k × the leg's speed along its line (the
correction toward the line is not slowed), the position hold k × WPNAV_SPEED toward its target.
"""

from __future__ import annotations

from collections.abc import Sequence

_NO_DEMAND_N = 1e-6
"""A horizontal demand smaller than this (N) is met whatever was delivered."""

_MET_SHARE = 1.0 - 1e-9
"""A share above this is the demand met (rounding of B P f, of known forces taken off τ)."""


def horizontal_share(tau_demanded: Sequence[float], tau_achieved: Sequence[float]) -> float:
    """The share s ∈ [0, 1] of the demanded horizontal force [X, Y] (body, N) delivered along
    it (1 when nothing horizontal was asked)."""
    dx, dy = tau_demanded[0], tau_demanded[1]
    asked = dx * dx + dy * dy
    if asked <= _NO_DEMAND_N * _NO_DEMAND_N:
        return 1.0
    return min(1.0, max(0.0, (tau_achieved[0] * dx + tau_achieved[1] * dy) / asked))


class SpeedFit:
    """The speed factor k ∈ [``min_factor``, 1] fitted to the share delivered (module
    docstring); ``down_per_s`` (1/s; 0: never fitted, k stays 1) and ``up_per_s`` (1/s) are
    its rates. ``share`` is the latest step's s."""

    def __init__(self, down_per_s: float, up_per_s: float, min_factor: float) -> None:
        self.down_per_s, self.up_per_s, self.min_factor = down_per_s, up_per_s, min_factor
        self.factor = 1.0
        self.share = 1.0

    def reset(self) -> None:
        """Back to the full speed (mode change, arming)."""
        self.factor = 1.0
        self.share = 1.0

    def update(self, tau_demanded: Sequence[float], tau_achieved: Sequence[float],
               dt_s: float) -> float:
        """k after one step of ``dt_s`` seconds that delivered ``tau_achieved`` of
        ``tau_demanded`` (body frame, N and N·m)."""
        self.share = horizontal_share(tau_demanded, tau_achieved)
        if self.down_per_s > 0.0:
            step = (self.up_per_s if self.share > _MET_SHARE else
                    -self.down_per_s * (1.0 - self.share)) * dt_s
            self.factor = min(1.0, max(self.min_factor, self.factor + step))
        return self.factor
