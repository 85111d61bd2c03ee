"""What the pilot-driven modes share: sticks to forces, and heading / depth / position targets
that follow the sticks and hold where the sticks are released.

Imports ``autopilot.modes.base`` and ``hal.frames``; never the loop.
"""

from __future__ import annotations

import math

from autopilot.control.controller import Setpoints
from autopilot.modes.base import ModeContext
from hal.frames import wrap_pi

_YAW_LEAD_MAX_RAD = math.radians(30.0)
"""The heading target never runs further ahead of the heading than this."""
_DEPTH_LEAD_MAX_M = 1.0
"""The depth target never runs further ahead of the depth than this."""


def manual_forces(ctx: ModeContext, sp: Setpoints, *, heave: bool = True,
                  yaw: bool = True) -> None:
    """Sticks straight to body forces: stick × JS_GAIN_DEFAULT × the axis' largest force."""
    g, p, m = ctx.config.pilot_gain, ctx.pilot, ctx.axis_max
    sp.surge_n = g * p.x * m[0]
    sp.sway_n = g * p.y * m[1]
    if heave:
        sp.heave_n = -g * p.z * m[2]
    if yaw:
        sp.yaw_moment_nm = g * p.r * m[5]


def _stick(value: float, deadzone: float) -> float:
    """The stick beyond the dead zone, rescaled to −1…1 (0 inside it)."""
    if abs(value) <= deadzone:
        return 0.0
    return math.copysign((abs(value) - deadzone) / (1.0 - deadzone), value)


class HeadingHold:
    """Yaw stick → yaw rate (ATC_RATE_Y_MAX at full stick); centred → hold the heading."""

    def __init__(self) -> None:
        self.target_rad: float | None = None

    def reset(self, yaw_rad: float) -> None:
        """Hold the heading ``yaw_rad`` from now on."""
        self.target_rad = yaw_rad

    def apply(self, ctx: ModeContext, sp: Setpoints) -> None:
        """Fill the heading part of ``sp``."""
        yaw = ctx.estimate.yaw_rad
        if self.target_rad is None:
            self.target_rad = yaw
        rate = _stick(ctx.pilot.r, ctx.config.deadzone) * ctx.config.yaw_rate_rad_s
        target = wrap_pi(self.target_rad + rate * ctx.dt_s)
        lead = wrap_pi(target - yaw)
        if abs(lead) > _YAW_LEAD_MAX_RAD:
            target = wrap_pi(yaw + math.copysign(_YAW_LEAD_MAX_RAD, lead))
        self.target_rad = target
        sp.yaw_rad, sp.yaw_rate_rad_s = target, rate


class DepthHold:
    """Throttle stick → climb/descent rate (PILOT_SPEED_UP/DN); centred → hold the depth."""

    def __init__(self) -> None:
        self.target_m: float | None = None

    def reset(self, depth_m: float) -> None:
        """Hold ``depth_m`` from now on."""
        self.target_m = depth_m

    def apply(self, ctx: ModeContext, sp: Setpoints) -> None:
        """Fill the depth part of ``sp``."""
        depth = ctx.estimate.depth_m
        if self.target_m is None:
            self.target_m = depth
        c = ctx.config
        stick = _stick(ctx.pilot.z, c.deadzone)
        rate = -stick * (c.climb_rate_m_s if stick > 0 else c.descent_rate_m_s)
        target = self.target_m + rate * ctx.dt_s
        target = max(depth - _DEPTH_LEAD_MAX_M, min(depth + _DEPTH_LEAD_MAX_M, target))
        self.target_m = max(0.0, target)
        sp.depth_m, sp.depth_rate_m_s = self.target_m, rate if self.target_m > 0.0 else 0.0


class PositionHold:
    """x/y sticks → horizontal velocity (body frame, WPNAV_SPEED at full stick); centred →
    hold the position where they were released."""

    def __init__(self) -> None:
        self.target_ne: tuple[float, float] | None = None

    def reset(self, north_m: float, east_m: float) -> None:
        """Hold this position from now on."""
        self.target_ne = (north_m, east_m)

    def apply(self, ctx: ModeContext, sp: Setpoints) -> None:
        """Fill the horizontal part of ``sp``."""
        est, c = ctx.estimate, ctx.config
        x, y = _stick(ctx.pilot.x, c.deadzone), _stick(ctx.pilot.y, c.deadzone)
        if x or y:
            cp, sp_ = math.cos(est.yaw_rad), math.sin(est.yaw_rad)
            sp.vel_north_m_s = c.speed_m_s * (cp * x - sp_ * y)
            sp.vel_east_m_s = c.speed_m_s * (sp_ * x + cp * y)
            sp.velocity_hold = True
            self.target_ne = None
            return
        if self.target_ne is None:
            self.target_ne = (est.north_m, est.east_m)
        sp.north_m, sp.east_m = self.target_ne
