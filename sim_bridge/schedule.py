"""Piecewise constant in simulated time: which of several steps, each from its start, holds now.

Imports nothing of ours. The sea current (``sim_bridge.current``) and the buoyancy offset
(``sim_bridge.buoyancy``) are both such schedules.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence


class StepTimes:
    """The start times (simulated s) of a schedule's steps, strictly increasing."""

    def __init__(self, starts: Sequence[float], what: str, error: type[ValueError]) -> None:
        """Raises ``error`` naming ``what`` ("current segments") for times not strictly
        increasing."""
        starts = list(starts)
        if starts != sorted(starts) or len(set(starts)) != len(starts):
            raise error(f"{what} must have strictly increasing start times, got {starts}")
        self._starts = starts

    def index_at(self, t_s: float) -> int:
        """The step in force at ``t_s`` (the latest start ≤ t), −1 before the first."""
        return bisect.bisect_right(self._starts, t_s) - 1
