"""SURFACE (ArduSub 9): ascend at PILOT_SPEED_UP to the surface and stay there; heading and
attitude held, horizontal thrust from the sticks. The failsafes' refuge, so it asks for no
estimate: without a depth estimate it pushes up with half the heave authority.

Imports ``autopilot.modes``; never the loop.
"""

from __future__ import annotations

from autopilot.control.controller import Setpoints
from autopilot.events import Severity
from autopilot.modes.base import Mode, ModeContext
from autopilot.modes.pilot import HeadingHold, manual_forces

BLIND_ASCENT_SHARE = 0.5
"""Share of the largest upward force used when there is no depth estimate."""


class Surface(Mode):
    """Up to the surface; says so once when there."""

    name = "SURFACE"

    def __init__(self) -> None:
        self.heading = HeadingHold()
        self.target_m = 0.0
        self.surfaced = False

    def enter(self, ctx: ModeContext) -> None:
        self.heading.reset(ctx.estimate.yaw_rad)
        self.target_m = ctx.estimate.depth_m
        self.surfaced = False

    def run(self, ctx: ModeContext) -> Setpoints:
        est, c = ctx.estimate, ctx.config
        sp = Setpoints()
        manual_forces(ctx, sp, heave=False, yaw=False)
        if est.heading_ok:
            self.heading.apply(ctx, sp)
        else:
            sp.yaw_rad = None
        if not est.depth_ok:
            sp.heave_n = -BLIND_ASCENT_SHARE * ctx.axis_max[2]
            return sp
        self.target_m = max(0.0, min(self.target_m, est.depth_m + 1.0) - c.climb_rate_m_s
                            * ctx.dt_s)
        sp.depth_m = self.target_m
        sp.depth_rate_m_s = -c.climb_rate_m_s if self.target_m > 0.0 else 0.0
        if not self.surfaced and est.depth_m <= c.surface_depth_m:
            self.surfaced = True
            ctx.events.post(ctx.now_s, Severity.NOTICE, "Surfaced")
        return sp
