"""Controllers without the plant: PID anti-windup from the allocator, the cascades' feed-forward,
track guidance geometry."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from autopilot.allocation import ThrustAllocator
from autopilot.control.controller import ControlConfig, Controller, Setpoints
from autopilot.control.pid import PID, blocked_directions
from autopilot.control.speed_fit import SpeedFit, horizontal_share
from autopilot.control.track import track_velocity
from hal.vehicle import load_vehicle
from tests.estimates import estimate

UKWIAL = load_vehicle("ukwial")


def test_pid_integral_stops_at_its_output_limit_and_when_the_allocator_is_short() -> None:
    pid = PID(1.0, 1.0, i_limit=100.0, out_limit=2.0)
    for _ in range(100):
        pid.update(5.0, 0.1)
    assert pid.output == 2.0 and pid.integral == pytest.approx(0.0)   # P alone saturates
    pid = PID(0.1, 1.0, i_limit=100.0)
    for _ in range(10):
        pid.update(1.0, 0.1, blocked=+1)
    assert pid.integral == 0.0                                        # allocator short upward
    for _ in range(10):
        pid.update(-1.0, 0.1, blocked=+1)
    assert pid.integral == pytest.approx(-1.0)                        # unwinding is allowed
    for _ in range(2000):
        pid.update(1.0, 0.1)
    assert pid.integral == 100.0                                      # and it is limited


def test_blocked_directions_name_the_dofs_the_allocator_could_not_deliver() -> None:
    assert blocked_directions([10, -10, 5, 0, 0, 3], [10, -4, 5, 0, 0, -1]) == (0, -1, 0, 0, 0, 1)
    allocator = ThrustAllocator.from_vehicle(UKWIAL)
    r = allocator.allocate([5000.0, 0, 0, 0, 0, 0])
    assert blocked_directions(r.tau_demanded.tolist(), r.tau_achieved.tolist())[0] == 1


def test_depth_hold_feeds_the_buoyancy_forward_in_the_body_frame() -> None:
    ctl = Controller(UKWIAL, ControlConfig.from_params({}))
    tau = ctl.compute(Setpoints(depth_m=5.0, pitch_rad=None, roll_rad=None), estimate(), 0.02)
    assert tau[2] == pytest.approx(UKWIAL.rigid_body.net_buoyancy_n)
    pitched = estimate(pitch_rad=math.radians(30))
    tau = ctl.compute(Setpoints(depth_m=5.0, pitch_rad=None, roll_rad=None), pitched, 0.02)
    b = UKWIAL.rigid_body.net_buoyancy_n
    assert tau[0] == pytest.approx(-b * math.sin(math.radians(30)), abs=1e-9)
    assert tau[2] == pytest.approx(b * math.cos(math.radians(30)), abs=1e-9)


def test_position_hold_feeds_the_current_drag_forward_and_roll_is_not_demanded_on_ukwial() -> None:
    allocator = ThrustAllocator.from_vehicle(UKWIAL)
    controllable = [n not in allocator.uncontrolled_dofs for n in "XYZKMN"]
    ctl = Controller(UKWIAL, ControlConfig.from_params({}), controllable)
    est = estimate(current_north_m_s=0.3, roll_rad=0.2)
    tau = ctl.compute(Setpoints(north_m=0.0, east_m=0.0, depth_m=5.0, yaw_rad=0.0), est, 0.02)
    d = UKWIAL.hydrodynamics
    assert tau[0] == pytest.approx(-(d.linear_damping[0] + d.quadratic_damping[0] * 0.3) * 0.3)
    assert tau[3] == 0.0 and "K" in allocator.uncontrolled_dofs


def test_heading_hold_turns_the_short_way_across_north() -> None:
    ctl = Controller(UKWIAL, ControlConfig.from_params({}))
    est = estimate(yaw_rad=math.radians(179))
    tau = ctl.compute(Setpoints(yaw_rad=math.radians(-179)), est, 0.02)
    assert tau[5] > 0.0                                            # right turn through 180°
    config = replace(ControlConfig.from_params({"ATC_RATE_Y_MAX": 10.0}))
    ctl.configure(config)
    ctl.reset()
    ctl.compute(Setpoints(yaw_rad=math.radians(90)), estimate(), 0.02)
    assert ctl.yaw.rate_target == pytest.approx(math.radians(90 * 0.02))   # ATC_ACCEL_Y_MAX
    for _ in range(50):
        ctl.compute(Setpoints(yaw_rad=math.radians(90)), estimate(), 0.02)
    assert ctl.yaw.rate_target == pytest.approx(math.radians(10))  # the rate limit holds


def test_track_velocity_geometry() -> None:
    cmd = track_velocity((0, 0), (0, 100), (2.0, 50.0), 1.0, cross_track_gain=0.5,
                         approach_gain=0.5)
    assert cmd.cross_track_m == pytest.approx(-2.0)    # north of an eastward line is left
    assert cmd.vel_east_m_s == pytest.approx(1.0) and cmd.vel_north_m_s == pytest.approx(-1.0)
    near = track_velocity((0, 0), (0, 100), (0.0, 99.0), 1.0, cross_track_gain=0.5,
                          approach_gain=0.5)
    assert near.vel_east_m_s == pytest.approx(0.5) and near.along_to_go_m == pytest.approx(1.0)
    point = track_velocity((5, 5), (5, 5), (0.0, 5.0), 1.0, cross_track_gain=0.5,
                           approach_gain=1.0)
    assert point.vel_north_m_s == pytest.approx(1.0) and point.distance_m == pytest.approx(5.0)


def test_speed_fit_slows_while_the_horizontal_demand_is_cut_and_recovers_once_it_is_met() -> None:
    fit = SpeedFit(down_per_s=2.0, up_per_s=0.05, min_factor=0.1)
    assert horizontal_share([100.0, 0.0, 5.0, 0, 0, 0], [60.0, 30.0, 5.0, 0, 0, 0]) == 0.6
    assert horizontal_share([0.0, 0.0, 5.0, 0, 0, 0], [0.0, 0.0, 1.0, 0, 0, 0]) == 1.0
    for _ in range(10):                                   # 0.1 s at 60 %: −2 · 0.4 · 0.1
        fit.update([100.0, 0, 0, 0, 0, 0], [60.0, 0, 0, 0, 0, 0], 0.01)
    assert fit.factor == pytest.approx(0.92)
    for _ in range(1000):                                 # nothing delivered: down to the floor
        fit.update([100.0, 0, 0, 0, 0, 0], [-5.0, 0, 0, 0, 0, 0], 0.01)
    assert fit.factor == pytest.approx(0.1) and fit.share == 0.0
    for _ in range(200):                                  # 2 s met: + 0.05 /s
        fit.update([50.0, 20.0, 0, 0, 0, 0], [50.0, 20.0, 0, 0, 0, 0], 0.01)
    assert fit.factor == pytest.approx(0.2)
    fit.reset()
    assert fit.factor == 1.0


def test_speed_fit_off_never_slows() -> None:
    fit = SpeedFit(down_per_s=0.0, up_per_s=0.05, min_factor=0.1)
    fit.update([100.0, 0, 0, 0, 0, 0], [0.0, 0, 0, 0, 0, 0], 1.0)
    assert fit.factor == 1.0 and fit.share == 0.0


def test_track_velocity_slows_along_the_line_but_keeps_its_correction_toward_it() -> None:
    cmd = track_velocity((0, 0), (0, 100), (0.5, 50.0), 1.0, cross_track_gain=0.8,
                         approach_gain=0.5, speed_factor=0.3)
    assert cmd.vel_east_m_s == pytest.approx(0.3) and cmd.vel_north_m_s == pytest.approx(-0.4)


def test_position_hold_goes_no_faster_than_the_fitted_share_of_its_speed() -> None:
    ctl = Controller(UKWIAL, ControlConfig.from_params({}))
    ctl.speed_fit.factor = 0.25
    ctl.compute(Setpoints(north_m=50.0, east_m=0.0, depth_m=5.0, yaw_rad=0.0), estimate(), 0.01)
    for _ in range(200):
        ctl.compute(Setpoints(north_m=50.0, east_m=0.0, depth_m=5.0, yaw_rad=0.0), estimate(), 0.01)
    assert math.hypot(*ctl.velocity_target_ne) == pytest.approx(0.25)
