"""ALT_HOLD (ArduSub 2, "depth hold"): STABILIZE with the depth held; the throttle stick
climbs or descends at up to PILOT_SPEED_UP/DN and the depth is held where it is released.

Imports ``autopilot.modes``; never the loop.
"""

from __future__ import annotations

from autopilot.control.controller import Setpoints
from autopilot.modes.base import Mode, ModeContext
from autopilot.modes.pilot import DepthHold, HeadingHold, manual_forces


class AltHold(Mode):
    """Attitude and depth held, horizontal translation manual."""

    name = "ALT_HOLD"
    needs_depth = True
    needs_heading = True

    def __init__(self) -> None:
        self.heading = HeadingHold()
        self.depth = DepthHold()

    def enter(self, ctx: ModeContext) -> None:
        self.heading.reset(ctx.estimate.yaw_rad)
        self.depth.reset(ctx.estimate.depth_m)

    def run(self, ctx: ModeContext) -> Setpoints:
        sp = Setpoints()
        manual_forces(ctx, sp, heave=False, yaw=False)
        self.heading.apply(ctx, sp)
        self.depth.apply(ctx, sp)
        return sp
