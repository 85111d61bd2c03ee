"""Cascaded hold loops: an outer P on the position/angle error gives a rate, an inner PID on the
rate error gives an acceleration. One class for depth, heading, pitch, roll and each
horizontal axis.

Imports ``autopilot.control.pid`` only. Gains are in mass-normalised units (outer 1/s, inner
1/s and 1/s², limits in m/s² or rad/s²); the caller multiplies the acceleration by the
vehicle's inertia (with added mass) from the vehicle description, so one set of defaults works
on frames of very different size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.control.pid import PID


@dataclass(frozen=True)
class LoopGains:
    """Gains of one cascade: ``pos_p`` (1/s), ``rate_p`` (1/s), ``rate_i`` (1/s²), ``rate_d``
    (1), ``i_limit`` (m/s² or rad/s²), ``rate_limit`` (m/s or rad/s, the outer loop's output),
    ``rate_slew`` (m/s² or rad/s²: how fast the rate target may change)."""

    pos_p: float
    rate_p: float
    rate_i: float
    rate_d: float
    i_limit: float
    rate_limit: float
    rate_slew: float = math.inf


class CascadeLoop:
    """Position (or angle) → rate → acceleration, with the rate limited and the integral kept
    from winding up (``blocked`` from the allocator, see :mod:`autopilot.control.pid`)."""

    def __init__(self, gains: LoopGains) -> None:
        self.gains = gains
        self.rate = PID(gains.rate_p, gains.rate_i, gains.rate_d, i_limit=gains.i_limit)
        self.rate_target = 0.0
        self._engaged = False

    def reset(self) -> None:
        """Forget the integral and the rate target (mode change, disarm, not held)."""
        self.rate.reset()
        self._engaged = False

    def hold(self, error: float, rate: float, dt_s: float, *, rate_ff: float = 0.0,
             accel_ff: float = 0.0, blocked: int = 0, integrate: bool = True) -> float:
        """Acceleration for a position/angle ``error`` (target − measured) at measured ``rate``;
        ``rate_ff`` is the target's own rate (feed-forward); ``integrate`` as
        :meth:`track_rate`'s."""
        g = self.gains
        target = max(-g.rate_limit, min(g.rate_limit, g.pos_p * error + rate_ff))
        if not self._engaged:
            self.rate_target = rate       # bumpless: start the rate target from the rate
        step = g.rate_slew * dt_s
        target = max(self.rate_target - step, min(self.rate_target + step, target))
        return self.track_rate(target, rate, dt_s, accel_ff=accel_ff, blocked=blocked,
                               integrate=integrate)

    def track_rate(self, rate_target: float, rate: float, dt_s: float, *,
                   accel_ff: float = 0.0, blocked: int = 0, integrate: bool = True) -> float:
        """Acceleration to follow ``rate_target`` (the inner loop only); ``integrate`` False
        holds the integral (the target brakes: its error is the thrust's lag, not a force)."""
        self.rate_target = rate_target
        self._engaged = True
        err = rate_target - rate
        return self.rate.update(err, dt_s, feed_forward=accel_ff, blocked=blocked,
                                integrate=integrate)

