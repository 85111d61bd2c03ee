"""Runs a mission (``mission.items.Mission``) item by item: what AUTO flies.

Imports ``autopilot.control``, ``autopilot.modes.base`` and ``hal.mavlink`` (MAV_CMD numbers);
the mission items are read through their fields only (``command``, ``frame``, ``param1…4``,
``x``, ``y``, ``z``), and turned into NED metres by the ``to_local`` function the vehicle
passes in (it knows the origin). Never the loop.

Item 0 is home (as ArduPilot), never flown; the run starts at item 1 from where the vehicle is.
Supported, as ArduSub reads them:

================================ ===========================================================
NAV_WAYPOINT (16)                fly the straight line from the previous target; param1 hold
                                 time (s), param2 acceptance radius (m, 0: WP_RADIUS), param4
                                 heading (deg) held on the way and at the point (NaN: face
                                 along the line)
NAV_LOITER_UNLIM (17)            go there and hold until the mission is restarted
NAV_LOITER_TIME (19)             go there and hold param1 seconds
NAV_RETURN_TO_LAUNCH (20)        go above home (item 0) at the present depth, then surface
NAV_LAND (21)                    surface where the vehicle is (a sub "lands" at the top);
                                 the mission ends when surfaced
NAV_DELAY (93)                   hold position param1 seconds
DO_CHANGE_SPEED (178)            param2 speed (m/s, > 0) for the following legs
CONDITION_YAW (115)              param1 heading (deg), param4 1: relative to the present one;
                                 held until a waypoint gives its own heading
DO_JUMP (177)                    go to item param1, param2 times (−1: for ever)
================================ ===========================================================

Anything else is skipped with an event naming it. When the last item is done the vehicle holds
its position and depth and says "Mission complete".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from autopilot.control.controller import Setpoints
from autopilot.control.track import TrackCommand, track_velocity
from autopilot.events import Severity
from autopilot.modes.base import ModeContext
from hal.frames import wrap_pi
from hal.mavlink import mavutil

M = mavutil.mavlink
NAV_WAYPOINT = M.MAV_CMD_NAV_WAYPOINT
NAV_LOITER_UNLIM = M.MAV_CMD_NAV_LOITER_UNLIM
NAV_LOITER_TIME = M.MAV_CMD_NAV_LOITER_TIME
NAV_RETURN_TO_LAUNCH = M.MAV_CMD_NAV_RETURN_TO_LAUNCH
NAV_LAND = M.MAV_CMD_NAV_LAND
NAV_DELAY = M.MAV_CMD_NAV_DELAY
DO_CHANGE_SPEED = M.MAV_CMD_DO_CHANGE_SPEED
CONDITION_YAW = M.MAV_CMD_CONDITION_YAW
DO_JUMP = M.MAV_CMD_DO_JUMP
SUPPORTED = (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND,
             NAV_DELAY, DO_CHANGE_SPEED, CONDITION_YAW, DO_JUMP)
_POSITION_COMMANDS = (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME)

ToLocal = Callable[[Any], tuple[float, float, float]]
"""A mission item → (north, east, down) in metres about the origin."""


class MissionRunner:
    """The state of one mission run: current item, leg, holds, speed, jumps.

    ``reached`` holds the sequence numbers of the items reached so far (for
    MISSION_ITEM_REACHED; a new tuple at each item, so the loop's snapshot holds it as is);
    ``current`` is the item being flown (MISSION_CURRENT).
    """

    def __init__(self, items: Sequence[Any], to_local: ToLocal) -> None:
        self.items = tuple(items)
        self.to_local = to_local
        self.current = 1
        self.finished = False
        self.reached: tuple[int, ...] = ()
        self._jumps_done: dict[int, int] = {}
        self._leg_start: tuple[float, float] | None = None
        self._best_to_go: float | None = None
        """The least distance still to go along the present leg (m) reached so far."""
        self._target: tuple[float, float, float] | None = None
        self._hold_until: float | None = None
        self._holding = False
        self._surfacing = False
        self._speed_m_s: float | None = None
        self._yaw_override: float | None = None
        self._hold_ne: tuple[float, float] | None = None
        self._hold_depth: float | None = None
        self._hold_yaw: float | None = None
        self._jump_pending = False
        self._track: TrackCommand | None = None

    def start(self, ctx: ModeContext) -> None:
        """Begin at item 1 from the vehicle's position."""
        est = ctx.estimate
        self.current, self.finished, self.reached = 1, False, ()
        self._jumps_done.clear()
        self._speed_m_s = self._yaw_override = None
        self._leg_start, self._best_to_go = (est.north_m, est.east_m), None
        self._hold_ne, self._hold_depth, self._hold_yaw = ((est.north_m, est.east_m),
                                                           est.depth_m, est.yaw_rad)
        self._begin(ctx)

    @property
    def target(self) -> tuple[float, float, float] | None:
        """The position being flown to (north, east, down m), None while holding or surfacing."""
        return self._target

    @property
    def leg_start(self) -> tuple[float, float] | None:
        """Where the present leg starts (north, east m): the cross-track reference."""
        return self._leg_start

    @property
    def track(self) -> TrackCommand | None:
        """The guidance's command on the leg being flown, from the last :meth:`run` (its
        ``cross_track_m``: + right of the leg looking along it); None while not on a leg."""
        return self._track

    @property
    def track_error_m(self) -> float | None:
        """How far (m) the vehicle is from the best point of its leg: off the line (the
        cross-track error) and back along it from the furthest it came (a vehicle carried
        backwards along its leg is as lost as one carried sideways); None while not on a leg."""
        track = self._track
        if track is None or self._best_to_go is None:
            return None
        return math.hypot(track.cross_track_m, track.along_to_go_m - self._best_to_go)

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT: fly item ``seq`` next (from where the vehicle is); False for a
        sequence number outside 1 … count−1."""
        if not 1 <= seq < len(self.items):
            return False
        self.current, self.finished, self._jump_pending = seq, False, True
        return True

    def set_speed(self, speed_m_s: float) -> None:
        """DO_CHANGE_SPEED from the ground station: the speed of the legs from now on (m/s)."""
        self._speed_m_s = speed_m_s

    def set_heading(self, yaw_rad: float) -> None:
        """CONDITION_YAW from the ground station: hold this heading (rad) until a waypoint
        gives its own."""
        self._yaw_override = wrap_pi(yaw_rad)

    # --- item sequencing
    def _say(self, ctx: ModeContext, severity: int, text: str) -> None:
        ctx.events.post(ctx.now_s, severity, text)

    def _begin(self, ctx: ModeContext) -> None:
        """Start the item at ``self.current``, running the immediate (DO/CONDITION) ones."""
        for _ in range(len(self.items) * 4 + 4):
            if self.current >= len(self.items):
                self._finish(ctx)
                return
            item = self.items[self.current]
            cmd = item.command
            self._target, self._hold_until, self._holding, self._surfacing = (None, None,
                                                                              False, False)
            if cmd in _POSITION_COMMANDS:
                self._target = self.to_local(item)
                return
            if cmd == NAV_RETURN_TO_LAUNCH:
                home = self.to_local(self.items[0]) if self.items else (0.0, 0.0, 0.0)
                self._target = (home[0], home[1], ctx.estimate.depth_m)
                return
            if cmd == NAV_LAND:
                self._surfacing = True
                self._hold_ne = (ctx.estimate.north_m, ctx.estimate.east_m)
                self._hold_depth = ctx.estimate.depth_m
                return
            if cmd == NAV_DELAY:
                self._hold_until = ctx.now_s + max(0.0, item.param1)
                self._holding = True
                return
            if cmd == DO_CHANGE_SPEED:
                if item.param2 > 0.0:
                    self._speed_m_s = item.param2
            elif cmd == CONDITION_YAW:
                base = ctx.estimate.yaw_rad if item.param4 == 1 else 0.0
                sign = -1.0 if item.param3 == -1 and item.param4 == 1 else 1.0
                self._yaw_override = wrap_pi(base + sign * math.radians(item.param1))
            elif cmd == DO_JUMP:
                target, repeat = int(item.param1), int(item.param2)
                done = self._jumps_done.get(self.current, 0)
                if 1 <= target < len(self.items) and (repeat < 0 or done < repeat):
                    self._jumps_done[self.current] = done + 1
                    self.current = target
                    continue
            else:
                self._say(ctx, Severity.WARNING, f"Mission item {self.current}: command {cmd} "
                          "skipped")
            self.current += 1
        self._say(ctx, Severity.ERROR, "Mission stopped: DO_JUMP loop without motion")
        self._finish(ctx)

    def _advance(self, ctx: ModeContext) -> None:
        self.reached += (self.current,)
        self._say(ctx, Severity.INFO, f"Reached command #{self.current}")
        if self._target is not None:
            self._leg_start, self._best_to_go = (self._target[0], self._target[1]), None
        self.current += 1
        self._begin(ctx)

    def _finish(self, ctx: ModeContext) -> None:
        if not self.finished:
            self.finished = True
            self._say(ctx, Severity.INFO, "Mission complete")

    # --- flying
    def run(self, ctx: ModeContext) -> Setpoints:
        """This iteration's setpoints for the item being flown."""
        est, c = ctx.estimate, ctx.config
        if self._jump_pending:
            self._jump_pending = False
            self._leg_start, self._best_to_go = (est.north_m, est.east_m), None
            self._begin(ctx)
        sp = Setpoints()
        self._track = None
        if self.finished or self._holding or (self._target is None and not self._surfacing):
            if self._holding and self._hold_until is not None and ctx.now_s >= self._hold_until:
                self._advance(ctx)
                return self.run(ctx)
            sp.north_m, sp.east_m = self._hold_ne or (est.north_m, est.east_m)
            sp.depth_m = self._hold_depth if self._hold_depth is not None else est.depth_m
            sp.yaw_rad = self._yaw_override if self._yaw_override is not None else self._hold_yaw
            return sp
        if self._surfacing:
            self._hold_depth = max(0.0, (self._hold_depth or 0.0) - c.climb_rate_m_s * ctx.dt_s)
            sp.north_m, sp.east_m = self._hold_ne or (est.north_m, est.east_m)
            sp.depth_m = self._hold_depth
            sp.depth_rate_m_s = -c.climb_rate_m_s if self._hold_depth > 0.0 else 0.0
            sp.yaw_rad = self._yaw_override if self._yaw_override is not None else self._hold_yaw
            if est.depth_m <= c.surface_depth_m:
                self._advance(ctx)
            return sp
        assert self._target is not None
        item = self.items[self.current]
        tn, te, td = self._target
        start = self._leg_start or (est.north_m, est.east_m)
        speed = self._speed_m_s or c.speed_m_s
        cmd = track_velocity(start, (tn, te), (est.north_m, est.east_m), speed,
                             cross_track_gain=c.xtrack_gain, approach_gain=c.approach_gain,
                             speed_factor=ctx.speed_factor)
        self._track = cmd
        if self._best_to_go is None or cmd.along_to_go_m < self._best_to_go:
            self._best_to_go = cmd.along_to_go_m
        heading = self._leg_heading(item, start, (tn, te))
        self._hold_ne, self._hold_depth, self._hold_yaw = (tn, te), td, heading
        radius = item.param2 if item.command == NAV_WAYPOINT and item.param2 > 0 else \
            c.wp_radius_m
        if self._hold_until is None and cmd.distance_m <= radius:
            self._arrived(ctx, item)
            return self.run(ctx)
        sp.vel_north_m_s, sp.vel_east_m_s, sp.velocity_hold = (cmd.vel_north_m_s,
                                                               cmd.vel_east_m_s, True)
        sp.depth_m = td
        sp.yaw_rad = heading
        return sp

    def _leg_heading(self, item: Any, start: tuple[float, float],
                     end: tuple[float, float]) -> float:
        if item.command == NAV_WAYPOINT and math.isfinite(item.param4):
            self._yaw_override = None
            return wrap_pi(math.radians(item.param4))
        if self._yaw_override is not None:
            return self._yaw_override
        dn, de = end[0] - start[0], end[1] - start[1]
        if math.hypot(dn, de) < 1e-3:
            return self._hold_yaw if self._hold_yaw is not None else 0.0
        return math.atan2(de, dn)

    def _arrived(self, ctx: ModeContext, item: Any) -> None:
        """At the item's point: hold there for its time, or move on."""
        if item.command == NAV_LOITER_UNLIM:
            self._holding, self._hold_until = True, None
            self.reached += (self.current,)
            self._say(ctx, Severity.INFO, f"Reached command #{self.current}: loitering")
            return
        if item.command == NAV_RETURN_TO_LAUNCH:
            self._advance_to_surface(ctx)
            return
        hold = item.param1 if item.command in (NAV_WAYPOINT, NAV_LOITER_TIME) else 0.0
        if hold > 0.0:
            self._holding, self._hold_until = True, ctx.now_s + hold
            return
        self._advance(ctx)

    def _advance_to_surface(self, ctx: ModeContext) -> None:
        self._say(ctx, Severity.INFO, f"Command #{self.current}: home, surfacing")
        self._target, self._surfacing = None, True
