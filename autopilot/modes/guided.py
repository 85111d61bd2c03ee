"""GUIDED (ArduSub 4): go to the target the ground station sets (SET_POSITION_TARGET_*,
``Vehicle.set_guided_target``) along a straight line at WPNAV_SPEED and hold there; without a
target, hold where GUIDED was entered. Needs a position.

Imports ``autopilot.modes`` and ``autopilot.control``; never the loop.
"""

from __future__ import annotations

from autopilot.control.controller import Setpoints
from autopilot.control.track import track_velocity
from autopilot.modes.base import GuidedTarget, Mode, ModeContext


class Guided(Mode):
    """Straight to the guided target, then hold."""

    number = 4
    name = "GUIDED"
    needs_position = True
    needs_depth = True
    needs_heading = True

    def __init__(self) -> None:
        self.target: GuidedTarget | None = None
        self.start_ne = (0.0, 0.0)
        self.yaw_rad = 0.0

    def enter(self, ctx: ModeContext) -> None:
        est = ctx.estimate
        self.target = None
        self.start_ne = (est.north_m, est.east_m)
        self.hold = GuidedTarget(est.north_m, est.east_m, est.depth_m, est.yaw_rad)

    def run(self, ctx: ModeContext) -> Setpoints:
        est, c = ctx.estimate, ctx.config
        if ctx.guided is not None and ctx.guided is not self.target:
            self.target = ctx.guided
            self.start_ne = (est.north_m, est.east_m)
        goal = self.target or self.hold
        sp = Setpoints(depth_m=goal.depth_m)
        sp.yaw_rad = goal.yaw_rad if goal.yaw_rad is not None else self.hold.yaw_rad
        cmd = track_velocity(self.start_ne, (goal.north_m, goal.east_m),
                             (est.north_m, est.east_m), c.speed_m_s,
                             cross_track_gain=c.xtrack_gain, approach_gain=c.approach_gain,
                             speed_factor=ctx.speed_factor)
        if cmd.distance_m <= c.wp_radius_m:
            sp.north_m, sp.east_m = goal.north_m, goal.east_m
        else:
            sp.vel_north_m_s, sp.vel_east_m_s = cmd.vel_north_m_s, cmd.vel_east_m_s
            sp.velocity_hold = True
        return sp
