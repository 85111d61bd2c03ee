"""POSHOLD (ArduSub 16): ALT_HOLD with the horizontal position held; the x/y sticks move the
vehicle at up to WPNAV_SPEED and it holds where they are released. Needs a position.

Imports ``autopilot.modes``; never the loop.
"""

from __future__ import annotations

from autopilot.control.controller import Setpoints
from autopilot.modes.base import Mode, ModeContext
from autopilot.modes.pilot import DepthHold, HeadingHold, PositionHold


class PosHold(Mode):
    """Attitude, depth and position held."""

    name = "POSHOLD"
    needs_position = True
    needs_depth = True
    needs_heading = True

    def __init__(self) -> None:
        self.heading = HeadingHold()
        self.depth = DepthHold()
        self.position = PositionHold()

    def enter(self, ctx: ModeContext) -> None:
        est = ctx.estimate
        self.heading.reset(est.yaw_rad)
        self.depth.reset(est.depth_m)
        self.position.reset(est.north_m, est.east_m)

    def run(self, ctx: ModeContext) -> Setpoints:
        sp = Setpoints()
        self.heading.apply(ctx, sp)
        self.depth.apply(ctx, sp)
        self.position.apply(ctx, sp)
        return sp
