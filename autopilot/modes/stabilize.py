"""STABILIZE (ArduSub 0): roll and pitch held level, heading held (yaw stick turns), forward,
lateral and vertical thrust from the sticks.

Imports ``autopilot.modes``; never the loop.
"""

from __future__ import annotations

from autopilot.control.controller import Setpoints
from autopilot.modes.base import Mode, ModeContext
from autopilot.modes.pilot import HeadingHold, manual_forces


class Stabilize(Mode):
    """Attitude held, translation manual."""

    name = "STABILIZE"
    needs_heading = True

    def __init__(self) -> None:
        self.heading = HeadingHold()

    def enter(self, ctx: ModeContext) -> None:
        self.heading.reset(ctx.estimate.yaw_rad)

    def run(self, ctx: ModeContext) -> Setpoints:
        sp = Setpoints()
        manual_forces(ctx, sp, yaw=False)
        self.heading.apply(ctx, sp)
        return sp
