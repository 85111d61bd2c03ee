"""What the pilot-driven modes share: sticks to forces, and heading / depth / position targets
that follow the sticks and, on release, stop where the vehicle can stop.

Imports ``autopilot.control`` (setpoints, stopping points), ``autopilot.modes.base`` and
``hal.frames``; never the loop.

Each hold's target is a :class:`StickTarget` (``autopilot.control.stopping``): with the stick
out, a ``ShapedTarget`` whose rate follows the stick's at no more than the axis' acceleration
limit (depth ``PILOT_ACCEL_Z``, heading ``ATC_ACCEL_Y_MAX``) and which never leads the vehicle
by more than the distance to stop from full rate, v²/(2a); on release, a ``Brake`` from the
vehicle's own position and rate (through the thrust's lag, ``ModeContext.thrust_lag_s``) at
that limit to the vehicle's stopping point, where it is held, or, if the vehicle comes to rest
beyond it, where the vehicle stopped (no swing back). While it brakes the setpoints say so
(``Setpoints.*_braking``: the loop's integral holds). POSHOLD's sticks fly a velocity (the
controller's ``WPNAV_ACCEL`` shapes it); on release the position target brakes from the
vehicle's position and velocity at ``WPNAV_ACCEL`` the same way. The pilot gain is the
joystick's (``autopilot.joystick``: JS_GAIN_DEFAULT, then the gain buttons).
"""

from __future__ import annotations

import math
from typing import Any

from autopilot.control.controller import Setpoints
from autopilot.control.stopping import Brake, ShapedTarget
from autopilot.modes.base import ModeContext
from hal.frames import rotation_ned_from_body, wrap_pi


def manual_forces(ctx: ModeContext, sp: Setpoints, *, heave: bool = True,
                  yaw: bool = True) -> None:
    """Sticks straight to body forces: stick × the pilot gain × the axis' largest force."""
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


def stick_out(value: float, deadzone: float) -> bool:
    """The stick is beyond the dead zone (it asks for a rate)."""
    return _stick(value, deadzone) != 0.0


def _vertical_rate(est: Any) -> float:
    """The vehicle's rate down (m/s, NED) from its body velocity and attitude."""
    r = rotation_ned_from_body(est.roll_rad, est.pitch_rad, est.yaw_rad)[2]
    return float(r[0] * est.u_m_s + r[1] * est.v_m_s + r[2] * est.w_m_s)


def _horizontal_velocity(est: Any) -> tuple[float, float]:
    """The vehicle's velocity (m/s, north and east) from its body velocity and attitude."""
    vel = rotation_ned_from_body(est.roll_rad, est.pitch_rad, est.yaw_rad) @ (
        est.u_m_s, est.v_m_s, est.w_m_s)
    return float(vel[0]), float(vel[1])


def _yaw_rate(est: Any) -> float:
    """The vehicle's heading rate (rad/s, ZYX Euler ψ̇) from its body rates."""
    phi = est.roll_rad
    return float((est.q_rad_s * math.sin(phi) + est.r_rad_s * math.cos(phi))
                 / math.cos(est.pitch_rad))


def _lead_limit(rate_max: float, accel: float) -> float:
    """How far a target may lead the vehicle: the distance to stop from ``rate_max``."""
    return rate_max * rate_max / (2.0 * accel)


Axes = tuple[float, ...]


class StickTarget:
    """One hold's target over its axes (depth; heading; north and east): a
    :class:`ShapedTarget` while the stick asks a rate, a :class:`Brake` from the vehicle's own
    position and rate once it is released (at rest where :meth:`hold` puts it)."""

    def __init__(self) -> None:
        self.shaped: ShapedTarget | None = None
        self.brake: Brake | None = None
        self._hold_at: Axes | None = None
        self._elapsed_s = 0.0
        self._stopping = False

    @property
    def braking(self) -> bool:
        """Released and braking: the vehicle has not come to rest yet."""
        return self._stopping

    def hold(self, position: Axes) -> None:
        """Hold ``position`` from the next :meth:`update` on (mode entry)."""
        self.shaped, self.brake, self._hold_at = None, None, position

    def update(self, rate_asked: Axes, position: Axes, rate: Axes, accel: float, lag_s: float,
               dt_s: float) -> tuple[Axes, Axes, Axes]:
        """Target position, rate and acceleration to command this iteration, for the stick's
        ``rate_asked`` (all 0: released) and the vehicle's ``position`` and ``rate``;
        ``accel`` the axis' limit, ``lag_s`` the thrust's lag."""
        if self._hold_at is not None:
            self.brake, self._elapsed_s = Brake(self._hold_at, (0.0,) * len(rate), accel), 0.0
            self._hold_at = None
        if any(rate_asked):
            if self.shaped is None:
                start = (self.brake.at(self._elapsed_s)[:2] if self.brake is not None
                         else (position, rate))
                self.shaped, self.brake = ShapedTarget(*start), None
            self.shaped.step(rate_asked, accel, dt_s)
            return self.shaped.position, self.shaped.rate, self.shaped.accel
        if self.brake is None:   # released (or never held): brake from the vehicle's motion
            self.shaped = None
            self.brake, self._elapsed_s = Brake(position, rate, accel, lag_s), 0.0
            self._stopping = self.brake.speed > 0.0
        else:
            self._elapsed_s += dt_s
        if self._stopping and self._stopped(position, rate):
            self._stopping = False
            self.brake, self._elapsed_s = Brake(position, (0.0,) * len(rate), accel), 0.0
        return self.brake.at(self._elapsed_s)

    def _stopped(self, position: Axes, rate: Axes) -> bool:
        """Whether the vehicle, braking, has come to rest (its rate along the brake no longer
        forward) beyond the brake's end: then the hold moves to where it stopped, as ArduSub
        holds the heading and depth where the vehicle stops rather than swing it back."""
        assert self.brake is not None
        u = self.brake.direction
        if sum(d * r for d, r in zip(u, rate, strict=True)) > 0.0:
            return False
        self._stopping = False
        return sum(d * (p - s) for d, p, s in zip(u, position, self.brake.stop, strict=True)) > 0.0


class HeadingHold:
    """Yaw stick → yaw rate (ATC_RATE_Y_MAX at full stick, ATC_ACCEL_Y_MAX); centred → brake
    to the stopping heading and hold it (rad, NED yaw)."""

    def __init__(self) -> None:
        self.target = StickTarget()

    def reset(self, yaw_rad: float) -> None:
        """Hold the heading ``yaw_rad`` from now on."""
        self.target.hold((yaw_rad,))

    def apply(self, ctx: ModeContext, sp: Setpoints) -> None:
        """Fill the heading part of ``sp``."""
        est, c = ctx.estimate, ctx.config
        yaw = est.yaw_rad
        rate = _stick(ctx.pilot.r, c.deadzone) * c.yaw_rate_rad_s
        shaped = self.target.shaped
        if rate and shaped is not None:   # keep the turning target within its lead of the yaw
            limit = _lead_limit(c.yaw_rate_rad_s, c.yaw_accel_rad_s2)
            shaped.place((yaw + max(-limit, min(limit, wrap_pi(shaped.position[0] - yaw))),))
        brake = self.target.brake   # the yaw unwrapped near the brake's end (its path is)
        if brake is not None:
            yaw = brake.stop[0] + wrap_pi(yaw - brake.stop[0])
        (target,), (target_rate,), (accel,) = self.target.update(
            (rate,), (yaw,), (_yaw_rate(est),), c.yaw_accel_rad_s2, ctx.thrust_lag_s, ctx.dt_s)
        sp.yaw_rad, sp.yaw_rate_rad_s, sp.yaw_accel_rad_s2 = wrap_pi(target), target_rate, accel
        sp.yaw_braking = self.target.braking


class DepthHold:
    """Throttle stick → climb/descent rate (PILOT_SPEED_UP/DN, PILOT_ACCEL_Z); centred → brake
    to the stopping depth and hold it (m, down)."""

    def __init__(self) -> None:
        self.target = StickTarget()

    def reset(self, depth_m: float) -> None:
        """Hold ``depth_m`` from now on."""
        self.target.hold((depth_m,))

    def apply(self, ctx: ModeContext, sp: Setpoints) -> None:
        """Fill the depth part of ``sp``."""
        est, c = ctx.estimate, ctx.config
        depth = est.depth_m
        stick = _stick(ctx.pilot.z, c.deadzone)
        rate = -stick * (c.climb_rate_m_s if stick > 0 else c.descent_rate_m_s)
        shaped = self.target.shaped
        if rate and shaped is not None:   # keep the moving target within its lead of the depth
            limit = _lead_limit(max(c.climb_rate_m_s, c.descent_rate_m_s), c.accel_z_m_s2)
            shaped.place((max(depth - limit, min(depth + limit, shaped.position[0])),))
        (target,), (target_rate,), (accel,) = self.target.update(
            (rate,), (depth,), (_vertical_rate(est),), c.accel_z_m_s2, ctx.thrust_lag_s,
            ctx.dt_s)
        if target <= 0.0:   # the surface: no higher
            target, target_rate, accel = 0.0, max(0.0, target_rate), 0.0
        sp.depth_m, sp.depth_rate_m_s, sp.depth_accel_m_s2 = target, target_rate, accel
        sp.depth_braking = self.target.braking


class PositionHold:
    """x/y sticks → horizontal velocity (body frame, WPNAV_SPEED at full stick); centred →
    brake at WPNAV_ACCEL to the stopping point and hold it (m, NED)."""

    def __init__(self) -> None:
        self.target = StickTarget()

    def reset(self, north_m: float, east_m: float) -> None:
        """Hold this position from now on."""
        self.target.hold((north_m, east_m))

    def apply(self, ctx: ModeContext, sp: Setpoints) -> None:
        """Fill the horizontal part of ``sp``."""
        est, c = ctx.estimate, ctx.config
        x, y = _stick(ctx.pilot.x, c.deadzone), _stick(ctx.pilot.y, c.deadzone)
        if x or y:   # the sticks fly a velocity (the controller shapes it at WPNAV_ACCEL)
            cp, sp_ = math.cos(est.yaw_rad), math.sin(est.yaw_rad)
            sp.vel_north_m_s = c.speed_m_s * (cp * x - sp_ * y)
            sp.vel_east_m_s = c.speed_m_s * (sp_ * x + cp * y)
            sp.velocity_hold = True
            self.target.brake = None
            return
        (sp.north_m, sp.east_m), (sp.vel_north_m_s, sp.vel_east_m_s), \
            (sp.accel_north_m_s2, sp.accel_east_m_s2) = self.target.update(
            (0.0, 0.0), (est.north_m, est.east_m), _horizontal_velocity(est), c.accel_xy_m_s2,
            ctx.thrust_lag_s, ctx.dt_s)
        sp.horizontal_braking = self.target.braking
