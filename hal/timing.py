"""Time seams: the one :class:`Clock` every timer reads, and :class:`Periodic`, the one "is it time
yet?" of every rate-limited action.

Imports nothing of ours. The control loop never reads ``time.monotonic`` behind the caller's back:
it is given a clock. In real time that is :class:`WallClock`; in lockstep it is a
:class:`LockstepClock` set from each sensor frame's ``time_usec``, so failsafes, telemetry rates
and fault debounces all run on simulated time and a run is deterministic for a seed.
"""

from __future__ import annotations

import math
import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """A source of time in seconds (monotonic; its zero is the implementation's)."""

    def now_s(self) -> float:
        """The current time (s)."""
        ...


class WallClock:
    """Real time: ``time.monotonic()`` (s)."""

    def now_s(self) -> float:
        """Seconds of the system's monotonic clock."""
        return time.monotonic()


class LockstepClock:
    """Simulated time, advanced by whoever owns the frame (the sensor frame's ``time_usec``).

    :meth:`set_s` refuses to go backwards (a late or repeated frame must not rewind timers).
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = start_s

    def now_s(self) -> float:
        """The time of the latest frame (s)."""
        return self._now_s

    def set_s(self, t_s: float) -> None:
        """Advance to ``t_s`` (s); raises ``ValueError`` if it is earlier or not finite."""
        if not math.isfinite(t_s) or t_s < self._now_s:
            raise ValueError(f"lockstep time {t_s!r} s is before {self._now_s} s or not finite")
        self._now_s = t_s


class Periodic:
    """Fires at most once per call on the fixed grid ``first_s + k / rate_hz`` (k = 0, 1, …).

    Semantics, written down once for every user:

    - first tick: the first :meth:`due` at or after ``first_s`` returns True;
    - no catch-up: after a stall of several periods it fires once, then waits for the next grid
      point after ``now_s`` (a late loop never sends a burst);
    - no drift: due times are computed from the grid, never accumulated, so a 400 Hz action stays
      on its grid over hours; a call within ``tolerance_s`` (1 ns) before a grid point counts as
      on it (float time stamps of a 400 Hz frame do not always land exactly).
    """

    first_s: float
    _next_s: float
    _fires_from_s: float

    def __init__(self, rate_hz: float, first_s: float = 0.0, *, tolerance_s: float = 1e-9) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate {rate_hz!r} Hz: must be a finite number > 0")
        self.period_s = 1.0 / rate_hz
        self.tolerance_s = tolerance_s
        self.reset(first_s)

    @property
    def next_s(self) -> float:
        """The next grid time at which :meth:`due` fires (s)."""
        return self._next_s

    @property
    def fires_from_s(self) -> float:
        """The earliest time (s) at which :meth:`due` returns True: :attr:`next_s` less the
        tolerance."""
        return self._fires_from_s

    def due(self, now_s: float) -> bool:
        """True (once) if a grid point has been reached at ``now_s``; then skip to the next one."""
        if now_s < self._fires_from_s:  # the common answer, one comparison (a 400 Hz loop path)
            return False
        k = math.floor((now_s + self.tolerance_s - self.first_s) / self.period_s) + 1
        self._set_next(self.first_s + k * self.period_s)
        return True

    def reset(self, first_s: float) -> None:
        """Start the grid again at ``first_s`` (e.g. after a rate change, or at a first call)."""
        self.first_s = first_s
        self._set_next(first_s)

    def _set_next(self, next_s: float) -> None:
        self._next_s = next_s
        self._fires_from_s = next_s - self.tolerance_s
