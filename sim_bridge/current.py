"""Sea current: constant or piecewise constant in time, as a water velocity in NED.

Imports ``sim_bridge.schedule`` only; never ``autopilot``.

A current is given as a speed (m/s) and the direction *toward which it flows* (degrees from
north, clockwise: 90° flows east), the oceanographic convention the paper uses ("0.3 m/s,
direction 135°" flows toward the south-east). It is uniform in space and horizontal.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from sim_bridge.schedule import StepTimes

STILL_WATER = (0.0, 0.0, 0.0)
"""Velocity of still water (NED, m/s)."""


class CurrentError(ValueError):
    """A current specification that cannot be used (negative speed, bad text, unsorted times)."""


@dataclass(frozen=True)
class CurrentSegment:
    """From ``start_s`` (simulated seconds) on, the water flows at ``speed_m_s`` toward
    ``direction_deg`` (degrees from north, clockwise)."""

    start_s: float
    speed_m_s: float
    direction_deg: float

    def __post_init__(self) -> None:
        for name in ("start_s", "speed_m_s", "direction_deg"):
            if not math.isfinite(getattr(self, name)):
                raise CurrentError(f"current {name} must be finite, got {getattr(self, name)}")
        if self.speed_m_s < 0.0:
            raise CurrentError(f"current speed must be >= 0 m/s, got {self.speed_m_s}")
        if not 0.0 <= self.direction_deg < 360.0:
            raise CurrentError(f"current direction must be 0 <= DIR < 360 degrees (toward, "
                               f"clockwise from north), got {self.direction_deg:g}")

    @property
    def velocity_ned(self) -> tuple[float, float, float]:
        """Water velocity [north, east, down] (m/s)."""
        chi = math.radians(self.direction_deg)
        return (self.speed_m_s * math.cos(chi), self.speed_m_s * math.sin(chi), 0.0)


class SeaCurrent:
    """A piecewise-constant current: the segment with the latest ``start_s`` ≤ t applies.

    Before the first segment's start the water is still.
    """

    def __init__(self, segments: Sequence[CurrentSegment] = ()) -> None:
        self._times = StepTimes([s.start_s for s in segments], "current segments", CurrentError)
        self.segments = tuple(segments)
        self._velocities = [s.velocity_ned for s in segments]

    @classmethod
    def constant(cls, speed_m_s: float, direction_deg: float) -> SeaCurrent:
        """A current that flows at ``speed_m_s`` toward ``direction_deg`` all the time."""
        return cls([CurrentSegment(0.0, speed_m_s, direction_deg)])

    def velocity_ned(self, t_s: float) -> tuple[float, float, float]:
        """Water velocity [north, east, down] (m/s) at simulated time ``t_s``; the same tuple
        object for as long as one segment lasts (callers may detect changes with ``is``)."""
        i = self._times.index_at(t_s)
        if i < 0:
            return STILL_WATER
        return self._velocities[i]


def parse_current(text: str) -> CurrentSegment:
    """Parse ``SPEED@DIR[@START]`` (m/s, degrees toward, seconds), e.g. ``0.3@135``."""
    parts = text.split("@")
    if len(parts) not in (2, 3):
        raise CurrentError(f"current {text!r}: expected SPEED@DIR or SPEED@DIR@START_S, "
                           f"e.g. 0.3@135")
    try:
        numbers = [float(p) for p in parts]
    except ValueError as exc:
        raise CurrentError(f"current {text!r}: {exc}") from exc
    start = numbers[2] if len(numbers) == 3 else 0.0
    try:
        return CurrentSegment(start, numbers[0], numbers[1])
    except CurrentError as exc:
        raise CurrentError(f"current {text!r}: {str(exc).removeprefix('current ')}") from None
