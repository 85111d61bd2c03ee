"""GUIDED (ArduSub 4): go to the target the ground station sets (SET_POSITION_TARGET_*,
:meth:`Guided.set_target`) along a straight line at WPNAV_SPEED and hold there; without a
target, hold where GUIDED was entered. Needs a position.

A target set stays requested until the next one: GUIDED entered again flies to it.

Imports ``autopilot.modes``, ``autopilot.control`` and ``autopilot.result``; never the loop.
"""

from __future__ import annotations

import math
from typing import Any

from autopilot.control.controller import Setpoints
from autopilot.control.track import track_velocity
from autopilot.modes.base import GuidedTarget, Mode, ModeContext
from autopilot.result import Result


class Guided(Mode):
    """Straight to the guided target, then hold."""

    name = "GUIDED"
    needs_position = True
    needs_depth = True
    needs_heading = True

    def __init__(self) -> None:
        self.requested: GuidedTarget | None = None
        """The latest target the ground station set (kept across entries)."""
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
        if self.requested is not None and self.requested is not self.target:
            self.target = self.requested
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

    def set_target(self, north_m: float, east_m: float, depth_m: float,
                   yaw_rad: float | None = None) -> Result:
        """The goal (m NED about the origin, depth ≥ 0; heading rad or None to keep)."""
        values = (north_m, east_m, depth_m) + ((yaw_rad,) if yaw_rad is not None else ())
        if not all(math.isfinite(v) for v in values) or depth_m < 0.0:
            return Result(False, f"guided target {values} is not finite or above the surface")
        self.requested = GuidedTarget(north_m, east_m, depth_m, yaw_rad)
        return Result(True)

    def set_parts(self, estimate: Any, north_m: float | None, east_m: float | None,
                  depth_m: float | None, yaw_rad: float | None) -> Result:
        """SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET: each None keeps that part of the
        present target (or of ``estimate``, m NED and rad)."""
        g, e = self.requested, estimate
        n = north_m if north_m is not None else (g.north_m if g else e.north_m)
        ea = east_m if east_m is not None else (g.east_m if g else e.east_m)
        d = depth_m if depth_m is not None else (g.depth_m if g else e.depth_m)
        yaw = yaw_rad if yaw_rad is not None else (g.yaw_rad if g else None)
        return self.set_target(n, ea, d, yaw)
