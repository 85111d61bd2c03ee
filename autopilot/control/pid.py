"""PID with feed-forward, output limit and anti-windup that hears the allocator.

Imports nothing of ours except the allocator's result type (read only). Pure: no clock, no
parameters; the caller passes ``dt_s``.

Anti-windup is conditional integration: the integral does not grow while the output is at its
own limit in the direction it would grow, nor while the allocator reported that it could not
deliver more in that direction (``blocked``: +1 / −1 / 0, from :func:`blocked_directions`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

_SHORTFALL_TOL = 1e-6
"""Relative shortfall of an achieved τ component below which it counts as delivered."""


def _clamp(value: float, limit: float) -> float:
    return -limit if value < -limit else limit if value > limit else value


def blocked_directions(tau_demanded: Sequence[float],
                       tau_achieved: Sequence[float]) -> tuple[int, ...]:
    """Per DOF [X Y Z K M N]: +1 / −1 when the allocator delivered less than demanded in the
    positive / negative direction (saturation, lost DOF), else 0."""
    out = []
    for d, a in zip(tau_demanded, tau_achieved, strict=True):
        short = abs(d) - abs(a) if d * a >= 0.0 else abs(d)
        out.append((1 if d > 0 else -1) if short > _SHORTFALL_TOL * max(1.0, abs(d)) else 0)
    return tuple(out)


class PID:
    """u = kp·e + ∫ki·e dt + kd·ė + ff, |∫| ≤ i_limit, |u| ≤ out_limit (units of u).

    ``error_rate`` (ė) is passed in by the caller (usually −measured rate, so a setpoint step
    gives no derivative kick); without it the D term is 0.
    """

    def __init__(self, kp: float, ki: float = 0.0, kd: float = 0.0, *,
                 i_limit: float = math.inf, out_limit: float = math.inf) -> None:
        self.kp, self.ki, self.kd = kp, ki, kd
        self.i_limit = i_limit
        self.out_limit = out_limit
        self.integral = 0.0
        self.output = 0.0

    def reset(self, integral: float = 0.0) -> None:
        """Forget the integral (or start it at ``integral``, e.g. for a bumpless transfer)."""
        self.integral = _clamp(integral, self.i_limit)

    def update(self, error: float, dt_s: float, *, error_rate: float = 0.0,
               feed_forward: float = 0.0, blocked: int = 0, integrate: bool = True) -> float:
        """One step: the output for ``error`` over ``dt_s`` seconds (see the class docstring);
        ``integrate`` False holds the integral as it is (an error that is no force to learn)."""
        p = self.kp * error
        d = self.kd * error_rate
        unlimited = p + self.integral + d + feed_forward
        push = self.ki * error
        at_limit = abs(unlimited) >= self.out_limit and push * unlimited > 0.0
        if integrate and push != 0.0 and not at_limit and not (blocked and blocked * push > 0.0):
            self.integral = _clamp(self.integral + push * dt_s, self.i_limit)
        self.output = _clamp(p + self.integral + d + feed_forward, self.out_limit)
        return self.output
