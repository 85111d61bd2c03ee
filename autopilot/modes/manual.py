"""MANUAL (ArduSub 19): sticks straight to thrust, nothing stabilised.

Imports ``autopilot.modes``; never the loop.
"""

from __future__ import annotations

from autopilot.control.controller import Setpoints
from autopilot.modes.base import Mode, ModeContext
from autopilot.modes.pilot import manual_forces


class Manual(Mode):
    """Forces and yaw moment from the sticks, pitch and roll moments from MANUAL_CONTROL's
    ``s`` and ``t`` (full stick: the axis' largest moment, not scaled by the pilot gain, as
    ArduSub's); nothing held."""

    name = "MANUAL"

    def run(self, ctx: ModeContext) -> Setpoints:
        sp = Setpoints(pitch_rad=None, roll_rad=None)
        manual_forces(ctx, sp)
        p, m = ctx.pilot, ctx.axis_max
        sp.pitch_moment_nm, sp.roll_moment_nm = p.pitch * m[4], p.roll * m[3]
        return sp
