"""MANUAL (ArduSub 19): sticks straight to thrust, nothing stabilised.

Imports ``autopilot.modes``; never the loop.
"""

from __future__ import annotations

from autopilot.control.controller import Setpoints
from autopilot.modes.base import Mode, ModeContext
from autopilot.modes.pilot import manual_forces


class Manual(Mode):
    """Forces and yaw moment from the sticks; roll and pitch free."""

    number = 19
    name = "MANUAL"

    def run(self, ctx: ModeContext) -> Setpoints:
        sp = Setpoints(pitch_rad=None, roll_rad=None)
        manual_forces(ctx, sp)
        return sp
