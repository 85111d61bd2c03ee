"""Stopping points and the acceleration-limited targets the pilot's holds move.

Imports nothing of ours; pure. As ArduPilot's position controller (``AC_PosControl``,
``get_stopping_point_z``) a hold target is a point with a rate of its own. With the stick out
it is a :class:`ShapedTarget`: its rate follows what the stick asks at no more than a
configured acceleration (ArduSub's ``PILOT_ACCEL_Z``, ``ATC_ACCEL_Y_MAX``) and the point moves
at that rate. On release it is a :class:`Brake`: the path of the vehicle from its own position
and rate to its *stopping point* (:func:`stopping_point`), held there: no target left ahead of
the vehicle, no bounce back. The stopping point counts the thrust's own lag (the thrusters'
time constant): the vehicle goes on at its rate that long before the brake takes hold (0.2 s on
Ukwiał: 9° at 45°/s, which a target braking at once had it overshoot and come back).

Positions and rates are in the caller's units (m and m/s, or rad and rad/s), one value per axis
(depth: one; heading: one; horizontal position: north, east).
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def _norm(values: Sequence[float]) -> float:
    return math.sqrt(sum(v * v for v in values))


def stopping_point(position: Sequence[float], rate: Sequence[float], accel: float, *,
                   lag_s: float = 0.0) -> tuple[float, ...]:
    """Where a point at ``position`` moving at ``rate`` comes to rest going on for ``lag_s``
    (s) and then braking straight at ``accel`` (> 0): position + rate·lag +
    rate·|rate| / (2·accel)."""
    if not accel > 0.0:
        raise ValueError(f"the braking acceleration must be > 0, got {accel!r}")
    speed = _norm(rate)
    return tuple(p + r * lag_s + r * speed / (2.0 * accel)
                 for p, r in zip(position, rate, strict=True))


class ShapedTarget:
    """A target point whose rate turns toward the rate asked by at most ``accel`` (norm over
    the axes, units/s²) and whose position moves at that rate (trapezoidal, so a brake from
    rate v ends exactly v²/(2·accel) further on)."""

    def __init__(self, position: Sequence[float], rate: Sequence[float] | None = None) -> None:
        """At ``position`` moving at ``rate`` (default: at rest); from the vehicle's own
        position and rate, then stepped with rate 0, it brakes to their
        :func:`stopping_point`."""
        self.position = tuple(float(p) for p in position)
        self.rate = (tuple(float(r) for r in rate) if rate is not None
                     else (0.0,) * len(self.position))
        if len(self.rate) != len(self.position):
            raise ValueError(f"{len(self.position)} axes of position, {len(self.rate)} of rate")
        self.accel = (0.0,) * len(self.position)
        """The rate's change per second over the last :meth:`step` (feed-forward)."""

    def step(self, rate_asked: Sequence[float], accel: float, dt_s: float) -> None:
        """Move ``dt_s`` seconds on, the rate turned toward ``rate_asked`` within ``accel``."""
        if not accel > 0.0:
            raise ValueError(f"the target's acceleration limit must be > 0, got {accel!r}")
        change = [a - r for a, r in zip(rate_asked, self.rate, strict=True)]
        size, limit = _norm(change), accel * dt_s
        if size > limit:
            change = [c * limit / size for c in change]
        new_rate = tuple(r + c for r, c in zip(self.rate, change, strict=True))
        self.accel = tuple(c / dt_s for c in change) if dt_s > 0.0 else self.accel
        self.position = tuple(p + 0.5 * (r0 + r1) * dt_s
                              for p, r0, r1 in zip(self.position, self.rate, new_rate,
                                                   strict=True))
        self.rate = new_rate

    def place(self, position: Sequence[float]) -> None:
        """Move the point to ``position`` (a limit on its lead), keeping its rate."""
        if len(position) != len(self.position):
            raise ValueError(f"expected {len(self.position)} axes, got {len(position)}")
        self.position = tuple(float(p) for p in position)


class Brake:
    """The path a hold gives a vehicle released at ``position`` moving at ``rate``: the brake
    is commanded at once (``accel``, > 0, straight against the rate, for speed/accel seconds)
    and the vehicle follows that command through its thrust's lag (first order, ``lag_s``), so
    the path goes on at the rate and turns into the brake, coming to rest at the vehicle's
    :func:`stopping_point` (the lag's share, rate·lag, is the integral of the lagged rate's
    excess). A target on this path is where the vehicle can be, not ahead of it: the feedback
    has nothing to push against while the feed-forward brakes."""

    def __init__(self, position: Sequence[float], rate: Sequence[float], accel: float,
                 lag_s: float = 0.0) -> None:
        if not (math.isfinite(accel) and accel > 0.0):
            raise ValueError(f"the braking acceleration must be > 0, got {accel!r}")
        if not (math.isfinite(lag_s) and lag_s >= 0.0):
            raise ValueError(f"the lag must be ≥ 0 s, got {lag_s!r}")
        if len(rate) != len(position):
            raise ValueError(f"{len(position)} axes of position, {len(rate)} of rate")
        self.start = tuple(float(p) for p in position)
        speed = _norm(rate)
        self.speed, self.accel, self.lag_s = speed, accel, lag_s
        self.direction = tuple(r / speed for r in rate) if speed > 0.0 else (0.0,) * len(rate)
        self.stop = stopping_point(self.start, rate, accel, lag_s=lag_s)

    def _along(self, elapsed_s: float) -> tuple[float, float]:
        """Distance gone and speed along the path, ``elapsed_s`` (≥ 0) after release."""
        s, a, lag = self.speed, self.accel, self.lag_s
        braking_s = s / a
        t = min(elapsed_s, braking_s)
        settled = 1.0 - math.exp(-t / lag) if lag > 0.0 else 1.0
        speed = s - a * (t - lag * settled)
        distance = s * t - a * (0.5 * t * t - lag * t + lag * lag * settled)
        if elapsed_s > braking_s and lag > 0.0:   # the lagged brake fades out after the command
            fade = math.exp(-(elapsed_s - braking_s) / lag)
            distance += speed * lag * (1.0 - fade)
            speed *= fade
        return distance, speed

    def at(self, elapsed_s: float) -> tuple[tuple[float, ...], tuple[float, ...],
                                            tuple[float, ...]]:
        """Position and rate on the path and the acceleration to command (the brake, not its
        lagged answer), ``elapsed_s`` after release."""
        t = max(0.0, elapsed_s)
        distance, speed = self._along(t)
        command = -self.accel if t < self.speed / self.accel else 0.0
        u = self.direction
        return (tuple(p + d * distance for p, d in zip(self.start, u, strict=True)),
                tuple(d * speed for d in u), tuple(d * command for d in u))
