"""The vehicle's controllers: from a mode's setpoints and the estimate to τ = [X Y Z K M N].

Imports ``hal`` (vehicle description, frames) and ``autopilot.control``; never the estimator,
the modes or the loop (the estimate is any object with :class:`NavEstimate`'s fields).

Per degree of freedom, a cascade of :class:`~autopilot.control.loops.CascadeLoop` (position or
angle → rate → acceleration), the acceleration times the vehicle's inertia (mass with added
mass, from the description), plus feed-forward where the model knows the force:

- depth hold: the net buoyancy (``rigid_body.net_buoyancy_n``, 17 N for Ukwiał) pushed down in
  the NED frame, rotated into the body with the attitude, so it stays right when pitched; the
  heave damping at the climb rate target (``CTL_DRAG_FF``) and the target's own acceleration,
  so a target that brakes is followed without the integral's drag share overshooting it;
- horizontal velocity and position hold in the NED frame (north, east): the integral lives in
  NED, where a sea current is constant, so it stays valid through a turn; the hull's damping at
  the target velocity relative to the water (the estimator's current) is fed forward
  (``CTL_DRAG_FF`` scales it, 0 off);
- heading, pitch and roll hold on ZYX Euler angles with their rates from the body rates; the
  heading target's acceleration and the yaw damping at the rate target fed forward.

The speed that fits (:mod:`autopilot.control.speed_fit`, ``WPNAV_FIT_*``): the share of the
horizontal demand the allocator delivered sets a speed factor k; the position hold goes no
faster than k × WPNAV_SPEED toward its target, and the modes read k (``speed_fit``) for their
legs' along-track speed.

Degrees of freedom the thrusters cannot produce (``controllable`` False, e.g. roll on Ukwiał)
get 0. The allocator's answer comes back through :meth:`Controller.feedback`: a DOF it could
not deliver blocks the integral pushing further that way (anti-windup).

Gains are parameters (ArduSub's names where ArduSub has the loop: ``PSC_POSZ_P``,
``PSC_VELZ_P``, ``ATC_ANG_YAW_P``, ``ATC_RAT_YAW_P`` …) in mass-normalised units, so one set of
defaults serves every shipped frame; they were tuned in closed loop on ``ukwial`` and
``bluerov2_heavy`` (tests/test_closed_loop.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from autopilot.control.loops import CascadeLoop, LoopGains
from autopilot.control.pid import blocked_directions
from autopilot.control.speed_fit import SpeedFit
from autopilot.params import ParamDef, values_for
from hal.frames import wrap_pi
from hal.vehicle import VehicleDescription

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("PSC_POSZ_P", 1.0, 0.0, 10.0, "1/s", "Depth error to climb rate gain"),
    ParamDef("PSC_VELZ_P", 3.0, 0.0, 50.0, "1/s", "Climb rate error to vertical accel gain"),
    ParamDef("PSC_VELZ_I", 1.0, 0.0, 50.0, "1/s/s", "Climb rate error integral gain"),
    ParamDef("PSC_VELZ_IMAX", 2.0, 0.0, 20.0, "m/s/s", "Vertical integral limit"),
    ParamDef("PSC_POSXY_P", 1.0, 0.0, 10.0, "1/s", "Horizontal position error to velocity gain"),
    ParamDef("PSC_VELXY_P", 2.0, 0.0, 50.0, "1/s", "Horizontal velocity error to accel gain"),
    ParamDef("PSC_VELXY_I", 0.8, 0.0, 50.0, "1/s/s", "Horizontal velocity integral gain"),
    ParamDef("PSC_VELXY_IMAX", 2.0, 0.0, 20.0, "m/s/s", "Horizontal integral limit"),
    ParamDef("ATC_ANG_YAW_P", 1.5, 0.0, 20.0, "1/s", "Heading error to yaw rate gain"),
    ParamDef("ATC_RAT_YAW_P", 4.0, 0.0, 100.0, "1/s", "Yaw rate error to yaw accel gain"),
    ParamDef("ATC_RAT_YAW_I", 2.0, 0.0, 100.0, "1/s/s", "Yaw rate error integral gain"),
    ParamDef("ATC_RAT_YAW_IMAX", 2.0, 0.0, 50.0, "rad/s/s", "Yaw integral limit"),
    ParamDef("ATC_RATE_Y_MAX", 45.0, 1.0, 360.0, "deg/s", "Largest yaw rate the loops command"),
    ParamDef("ATC_ANG_PIT_P", 3.0, 0.0, 20.0, "1/s", "Pitch error to pitch rate gain"),
    ParamDef("ATC_RAT_PIT_P", 6.0, 0.0, 100.0, "1/s", "Pitch rate error to pitch accel gain"),
    ParamDef("ATC_RAT_PIT_I", 4.0, 0.0, 100.0, "1/s/s", "Pitch rate error integral gain"),
    ParamDef("ATC_RAT_PIT_IMAX", 5.0, 0.0, 50.0, "rad/s/s", "Pitch integral limit"),
    ParamDef("ATC_ANG_RLL_P", 3.0, 0.0, 20.0, "1/s", "Roll error to roll rate gain"),
    ParamDef("ATC_RAT_RLL_P", 6.0, 0.0, 100.0, "1/s", "Roll rate error to roll accel gain"),
    ParamDef("ATC_RAT_RLL_I", 4.0, 0.0, 100.0, "1/s/s", "Roll rate error integral gain"),
    ParamDef("ATC_RAT_RLL_IMAX", 5.0, 0.0, 50.0, "rad/s/s", "Roll integral limit"),
    ParamDef("ATC_RATE_RP_MAX", 30.0, 1.0, 360.0, "deg/s", "Largest roll/pitch rate commanded"),
    ParamDef("PILOT_SPEED_UP", 50.0, 5.0, 500.0, "cm/s", "Largest climb rate (depth loops)"),
    ParamDef("PILOT_SPEED_DN", 50.0, 5.0, 500.0, "cm/s", "Largest descent rate (depth loops)"),
    ParamDef("WPNAV_SPEED", 100.0, 5.0, 500.0, "cm/s", "Horizontal speed of AUTO/GUIDED legs"),
    ParamDef("WPNAV_ACCEL", 100.0, 10.0, 1000.0, "cm/s/s", "Horizontal acceleration limit of "
             "the velocity target"),
    ParamDef("PILOT_ACCEL_Z", 100.0, 10.0, 1000.0, "cm/s/s", "Vertical acceleration limit of "
             "the climb rate target"),
    ParamDef("ATC_ACCEL_Y_MAX", 9000.0, 100.0, 72000.0, "cdeg/s/s", "Yaw acceleration limit "
             "of the yaw rate target"),
    ParamDef("CTL_DRAG_FF", 1.0, 0.0, 1.5, "", "Share of the hull drag fed forward"),
    ParamDef("WPNAV_FIT_DN", 2.0, 0.0, 50.0, "1/s", "Speed factor decrease per second at no "
             "horizontal thrust delivered (0: the speed is never fitted)"),
    ParamDef("WPNAV_FIT_UP", 0.05, 0.001, 5.0, "1/s", "Speed factor recovery per second while "
             "the horizontal demand is met"),
    ParamDef("WPNAV_FIT_MIN", 0.1, 0.01, 1.0, "", "Lowest speed factor (share of the leg's "
             "speed)"),
)


@dataclass(frozen=True)
class ControlConfig:
    """Gains of every loop (see ``PARAMETERS``), SI units (m/s, rad/s)."""

    depth: LoopGains
    horizontal: LoopGains
    yaw: LoopGains
    pitch: LoopGains
    roll: LoopGains
    climb_rate_max_m_s: float
    descent_rate_max_m_s: float
    speed_m_s: float
    accel_m_s2: float
    drag_ff: float
    fit_down_per_s: float
    fit_up_per_s: float
    fit_min_factor: float

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> ControlConfig:
        """The config for parameter ``values`` (missing names take their defaults)."""
        v = values_for(PARAMETERS, values)
        rp_max = math.radians(v["ATC_RATE_RP_MAX"])
        descent = v["PILOT_SPEED_DN"] / 100.0

        def att(axis: str, rate_limit: float, slew: float = math.inf) -> LoopGains:
            return LoopGains(v[f"ATC_ANG_{axis}_P"], v[f"ATC_RAT_{axis}_P"],
                             v[f"ATC_RAT_{axis}_I"], 0.0, v[f"ATC_RAT_{axis}_IMAX"], rate_limit,
                             slew)

        return cls(
            depth=LoopGains(v["PSC_POSZ_P"], v["PSC_VELZ_P"], v["PSC_VELZ_I"], 0.0,
                            v["PSC_VELZ_IMAX"], descent, v["PILOT_ACCEL_Z"] / 100.0),
            horizontal=LoopGains(v["PSC_POSXY_P"], v["PSC_VELXY_P"], v["PSC_VELXY_I"], 0.0,
                                 v["PSC_VELXY_IMAX"], v["WPNAV_SPEED"] / 100.0),
            yaw=att("YAW", math.radians(v["ATC_RATE_Y_MAX"]),
                    math.radians(v["ATC_ACCEL_Y_MAX"] / 100.0)),
            pitch=att("PIT", rp_max),
            roll=att("RLL", rp_max),
            climb_rate_max_m_s=v["PILOT_SPEED_UP"] / 100.0,
            descent_rate_max_m_s=descent,
            speed_m_s=v["WPNAV_SPEED"] / 100.0,
            accel_m_s2=v["WPNAV_ACCEL"] / 100.0,
            drag_ff=v["CTL_DRAG_FF"],
            fit_down_per_s=v["WPNAV_FIT_DN"],
            fit_up_per_s=v["WPNAV_FIT_UP"],
            fit_min_factor=v["WPNAV_FIT_MIN"],
        )


@dataclass
class Setpoints:
    """What a mode asks of the controllers in one iteration.

    For each group a hold target, or ``None`` and a direct force/moment (body frame, N or N·m):
    depth ``depth_m`` (m, down) with ``depth_rate_m_s`` and ``depth_accel_m_s2`` its
    feed-forward rate and acceleration (down +), else ``heave_n``; heading ``yaw_rad`` with
    ``yaw_rate_rad_s`` and ``yaw_accel_rad_s2``, else ``yaw_moment_nm``; pitch and
    roll ``pitch_rad``/``roll_rad``, or None and the moments ``pitch_moment_nm`` (nose up +)
    and ``roll_moment_nm`` (right +); horizontal position ``north_m``/``east_m`` with
    the velocity ``vel_north_m_s``/``vel_east_m_s`` and acceleration
    ``accel_north_m_s2``/``accel_east_m_s2`` (NED) as feed-forward, or, with
    ``velocity_hold``, that velocity alone, else ``surge_n``/``sway_n``. ``depth_braking``,
    ``yaw_braking``, ``horizontal_braking``: that target is braking after a release (a
    ``Brake`` of ``autopilot.control.stopping``), so its loop's integral holds what it had: the
    error while the thrust catches up with the brake is no force to learn, and learnt it pulls
    the vehicle back once stopped.
    """

    depth_m: float | None = None
    depth_rate_m_s: float = 0.0
    depth_accel_m_s2: float = 0.0
    heave_n: float = 0.0
    yaw_rad: float | None = None
    yaw_rate_rad_s: float = 0.0
    yaw_accel_rad_s2: float = 0.0
    yaw_moment_nm: float = 0.0
    pitch_rad: float | None = 0.0
    roll_rad: float | None = 0.0
    pitch_moment_nm: float = 0.0
    roll_moment_nm: float = 0.0
    north_m: float | None = None
    east_m: float | None = None
    vel_north_m_s: float = 0.0
    vel_east_m_s: float = 0.0
    accel_north_m_s2: float = 0.0
    accel_east_m_s2: float = 0.0
    velocity_hold: bool = False
    surge_n: float = 0.0
    sway_n: float = 0.0
    depth_braking: bool = False
    yaw_braking: bool = False
    horizontal_braking: bool = False


def _limit_norm(a: float, b: float, limit: float) -> tuple[float, float]:
    norm = math.hypot(a, b)
    if norm > limit:
        return (a * limit / norm, b * limit / norm) if limit > 0.0 else (0.0, 0.0)
    return a, b


class Controller:
    """All hold loops of one vehicle (see the module docstring)."""

    def __init__(self, vehicle: VehicleDescription, config: ControlConfig,
                 controllable: Sequence[bool] = (True,) * 6) -> None:
        self.vehicle = vehicle
        self.mass = vehicle.rigid_body.mass_matrix_diag
        self.buoyancy_n = vehicle.rigid_body.net_buoyancy_n
        self.d_lin = vehicle.hydrodynamics.linear_damping
        self.d_quad = vehicle.hydrodynamics.quadratic_damping
        self.controllable = tuple(bool(c) for c in controllable)
        self.blocked: tuple[int, ...] = (0,) * 6
        self.config = config
        self.depth = CascadeLoop(config.depth)
        self.north = CascadeLoop(config.horizontal)
        self.east = CascadeLoop(config.horizontal)
        self.yaw = CascadeLoop(config.yaw)
        self.pitch = CascadeLoop(config.pitch)
        self.roll = CascadeLoop(config.roll)
        self._loops = (self.depth, self.north, self.east, self.yaw, self.pitch, self.roll)
        self.velocity_target_ne = (0.0, 0.0)
        self._horizontal_engaged = False
        self.speed_fit = SpeedFit(config.fit_down_per_s, config.fit_up_per_s,
                                  config.fit_min_factor)

    def configure(self, config: ControlConfig) -> None:
        """New gains (parameters changed); integrals are kept."""
        self.config = config
        for loop, gains in ((self.depth, config.depth), (self.north, config.horizontal),
                            (self.east, config.horizontal), (self.yaw, config.yaw),
                            (self.pitch, config.pitch), (self.roll, config.roll)):
            loop.gains = gains
            loop.rate.kp, loop.rate.ki = gains.rate_p, gains.rate_i
            loop.rate.kd, loop.rate.i_limit = gains.rate_d, gains.i_limit
        fit = self.speed_fit
        fit.down_per_s, fit.up_per_s = config.fit_down_per_s, config.fit_up_per_s
        fit.min_factor = config.fit_min_factor

    def reset(self) -> None:
        """Forget every integral and the fitted speed (disarm, mode change)."""
        for loop in self._loops:
            loop.reset()
        self._horizontal_engaged = False
        self.speed_fit.reset()

    def feedback(self, tau_demanded: Sequence[float], tau_achieved: Sequence[float],
                 dt_s: float) -> None:
        """What the allocator delivered of the last demand, ``dt_s`` seconds long (anti-windup
        and, while the horizontal velocity is held, the speed that fits, for the next step)."""
        self.blocked = blocked_directions(tau_demanded, tau_achieved)
        if self._horizontal_engaged:
            self.speed_fit.update(tau_demanded, tau_achieved, dt_s)
        else:
            self.speed_fit.reset()

    def compute(self, sp: Setpoints, est: Any, dt_s: float) -> list[float]:
        """τ = [X Y Z K M N] (N, N·m, body frame) for setpoints ``sp`` at estimate ``est``."""
        m, ctl, blocked = self.mass, self.controllable, self.blocked
        phi, theta, psi = est.roll_rad, est.pitch_rad, est.yaw_rad
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(theta), math.sin(theta)
        cp, sp_ = math.cos(psi), math.sin(psi)
        # rows of R (body → NED); R^T maps NED → body
        r11, r12, r13 = cp * ct, -sp_ * cf + cp * st * sf, sp_ * sf + cp * cf * st
        r21, r22, r23 = sp_ * ct, cp * cf + sf * st * sp_, -cp * sf + st * sp_ * cf
        r31, r32, r33 = -st, ct * sf, ct * cf
        u, v, w = est.u_m_s, est.v_m_s, est.w_m_s
        vn = r11 * u + r12 * v + r13 * w
        ve = r21 * u + r22 * v + r23 * w
        vd = r31 * u + r32 * v + r33 * w
        tau = [0.0] * 6
        f_ned = [0.0, 0.0, 0.0]

        if sp.depth_m is not None and ctl[2]:
            a = self.depth.hold(sp.depth_m - est.depth_m, vd, dt_s, rate_ff=sp.depth_rate_m_s,
                                accel_ff=sp.depth_accel_m_s2, blocked=blocked[2],
                                integrate=not sp.depth_braking)
            rt = self.depth.rate_target
            drag = (self.d_lin[2] + self.d_quad[2] * abs(rt)) * rt
            f_ned[2] = m[2] * a + self.buoyancy_n + self.config.drag_ff * drag
        else:
            self.depth.reset()
            tau[2] += sp.heave_n

        if (sp.north_m is not None and sp.east_m is not None) or sp.velocity_hold:
            g = self.config.horizontal
            tn, te = sp.vel_north_m_s, sp.vel_east_m_s
            if not sp.velocity_hold:
                tn += g.pos_p * (sp.north_m - est.north_m)
                te += g.pos_p * (sp.east_m - est.east_m)
            tn, te = _limit_norm(tn, te, max(g.rate_limit * self.speed_fit.factor,
                                             math.hypot(sp.vel_north_m_s, sp.vel_east_m_s)))
            # the target velocity changes at most WPNAV_ACCEL (from the velocity on engaging)
            pn, pe = self.velocity_target_ne if self._horizontal_engaged else (vn, ve)
            dn, de = _limit_norm(tn - pn, te - pe, self.config.accel_m_s2 * dt_s)
            tn, te = pn + dn, pe + de
            self.velocity_target_ne = (tn, te)
            self._horizontal_engaged = True
            bx = blocked[0] if ctl[0] else 0
            by = blocked[1] if ctl[1] else 0
            bn, be = cp * bx - sp_ * by, sp_ * bx + cp * by
            learn = not sp.horizontal_braking
            an = self.north.track_rate(tn, vn, dt_s, accel_ff=sp.accel_north_m_s2,
                                       blocked=int(round(bn)), integrate=learn)
            ae = self.east.track_rate(te, ve, dt_s, accel_ff=sp.accel_east_m_s2,
                                      blocked=int(round(be)), integrate=learn)
            # body surge/sway acceleration (yaw rotation) times inertia, plus drag feed-forward
            ax, ay = cp * an + sp_ * ae, -sp_ * an + cp * ae
            cn, ce = est.current_north_m_s, est.current_east_m_s
            ux, uy = cp * (tn - cn) + sp_ * (te - ce), -sp_ * (tn - cn) + cp * (te - ce)
            k = self.config.drag_ff
            tau[0] += m[0] * ax + k * (self.d_lin[0] + self.d_quad[0] * abs(ux)) * ux
            tau[1] += m[1] * ay + k * (self.d_lin[1] + self.d_quad[1] * abs(uy)) * uy
        else:
            self.north.reset()
            self.east.reset()
            self.velocity_target_ne = (0.0, 0.0)
            self._horizontal_engaged = False
            tau[0] += sp.surge_n
            tau[1] += sp.sway_n

        # NED forces into the body frame (R^T)
        tau[0] += r11 * f_ned[0] + r21 * f_ned[1] + r31 * f_ned[2]
        tau[1] += r12 * f_ned[0] + r22 * f_ned[1] + r32 * f_ned[2]
        tau[2] += r13 * f_ned[0] + r23 * f_ned[1] + r33 * f_ned[2]

        p, q, r = est.p_rad_s, est.q_rad_s, est.r_rad_s
        if sp.yaw_rad is not None and ctl[5]:
            yaw_rate = (q * sf + r * cf) / ct
            a = self.yaw.hold(wrap_pi(sp.yaw_rad - psi), yaw_rate, dt_s,
                              rate_ff=sp.yaw_rate_rad_s, accel_ff=sp.yaw_accel_rad_s2,
                              blocked=blocked[5], integrate=not sp.yaw_braking)
            rt = self.yaw.rate_target
            drag = (self.d_lin[5] + self.d_quad[5] * abs(rt)) * rt
            tau[5] = m[5] * a + self.config.drag_ff * drag
        else:
            self.yaw.reset()
            tau[5] = sp.yaw_moment_nm
        if sp.pitch_rad is not None and ctl[4]:
            a = self.pitch.hold(sp.pitch_rad - theta, q * cf - r * sf, dt_s, blocked=blocked[4])
            tau[4] = m[4] * a
        else:
            self.pitch.reset()
            tau[4] = sp.pitch_moment_nm
        if sp.roll_rad is not None and ctl[3]:
            a = self.roll.hold(wrap_pi(sp.roll_rad - phi), p + (q * sf + r * cf) * st / ct, dt_s,
                               blocked=blocked[3])
            tau[3] = m[3] * a
        else:
            self.roll.reset()
            tau[3] = sp.roll_moment_nm
        return [t if c else 0.0 for t, c in zip(tau, ctl, strict=True)]
