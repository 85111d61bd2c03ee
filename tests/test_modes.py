"""Modes and the mission runner without the plant: stick mapping, requirements, item sequencing
(on a kinematic stand-in for the vehicle that flies exactly the commanded velocity)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from autopilot.estimator import NavEstimate
from autopilot.events import EventQueue
from autopilot.modes import MODE_NUMBERS, build_modes
from autopilot.modes.auto import Auto, MissionProgress
from autopilot.modes.base import GuidedTarget, Mode, ModeConfig, ModeContext, PilotInput
from autopilot.modes.guided import Guided
from autopilot.modes.mission_runner import MissionRunner
from autopilot.rangefinder import RangefinderConfig, RangeTracker
from autopilot.result import Result
from hal.mavlink import mavutil
from hal.timing import LockstepClock
from mission.items import Mission, MissionItem
from tests.estimates import estimate

M = mavutil.mavlink
LOCAL = M.MAV_FRAME_LOCAL_NED


def _modes() -> dict[int, Mode]:
    """Every mode, AUTO's items taken as local NED, SURFTRAK's rangefinder without readings."""
    return build_modes(lambda item: (item.x, item.y, item.z),
                       RangeTracker(RangefinderConfig.from_params({}), LockstepClock()))


def _ctx(est: NavEstimate | None = None, **config: float) -> ModeContext:
    return ModeContext(0.0, 0.02, est or estimate(), PilotInput(), ModeConfig.from_params(config),
                       (100.0, 50.0, 80.0, 0.0, 40.0, 30.0), EventQueue())


def test_manual_control_units_map_as_ardusub() -> None:
    p = PilotInput.from_manual_control(1000, -500, 500, 2000, 3, 1.0)
    assert (p.x, p.y, p.z, p.r, p.buttons) == (1.0, -0.5, 0.0, 1.0, 3)
    assert PilotInput.from_manual_control(0, 0, 1000, 0, 0, 0.0).z == 1.0     # full up
    assert PilotInput.from_manual_control(0, 0, 0, 0, 0, 0.0).z == -1.0       # full down
    # s and t as ArduSub adds them to its pitch and roll channels' 1500 µs: ±400 is full
    p = PilotInput.from_manual_control(0, 0, 500, 0, 1 << 20, 0.0, pitch=200, roll=-900)
    assert (p.pitch, p.roll, p.buttons) == (0.5, -1.0, 1 << 20)


def test_manual_mode_is_stick_times_gain_times_axis_authority() -> None:
    modes = _modes()
    ctx = _ctx(JS_GAIN_DEFAULT=0.5)
    ctx.pilot = PilotInput(x=1.0, y=-1.0, z=1.0, r=0.5, pitch=0.5, roll=-1.0)
    sp = modes[MODE_NUMBERS["MANUAL"]].run(ctx)
    assert (sp.surge_n, sp.sway_n, sp.heave_n, sp.yaw_moment_nm) == (50.0, -25.0, -40.0, 7.5)
    assert (sp.pitch_moment_nm, sp.roll_moment_nm) == (20.0, 0.0)   # not scaled by the gain
    assert sp.depth_m is None and sp.yaw_rad is None and sp.pitch_rad is None


def test_modes_that_need_a_position_are_refused_without_one_with_the_reason() -> None:
    modes = _modes()
    no_position = estimate(position_ok=False)
    for name in ("POSHOLD", "GUIDED"):
        assert modes[MODE_NUMBERS[name]].refusal(no_position) == f"{name} needs a position estimate"
    assert modes[MODE_NUMBERS["AUTO"]].refusal(estimate()) == "AUTO needs a mission"
    for name in ("MANUAL", "STABILIZE", "ALT_HOLD", "SURFACE"):
        assert modes[MODE_NUMBERS[name]].refusal(no_position) is None


def test_alt_hold_stick_ramps_to_pilot_speed_and_on_release_brakes_to_the_stopping_point(
        ) -> None:
    """On a point that moves at the depth rate asked: the rate ramps at PILOT_ACCEL_Z (1 m/s²)
    to PILOT_SPEED_UP; released at 0.5 m/s up, the target brakes to 0.5²/(2·1) m above where it
    was let go and holds there."""
    modes = _modes()
    mode = modes[MODE_NUMBERS["ALT_HOLD"]]
    ctx = _ctx(PILOT_SPEED_UP=50.0, PILOT_ACCEL_Z=100.0)
    mode.enter(ctx)
    ctx.pilot = PilotInput(z=1.0)
    sp = mode.run(ctx)
    assert sp.depth_rate_m_s == pytest.approx(-0.02) and sp.depth_m == pytest.approx(4.9998)
    for _ in range(50):
        sp = mode.run(ctx)
        ctx.estimate = replace(ctx.estimate, depth_m=ctx.estimate.depth_m
                               + sp.depth_rate_m_s * ctx.dt_s, w_m_s=sp.depth_rate_m_s)
    assert sp.depth_rate_m_s == pytest.approx(-0.5)
    released_at = ctx.estimate.depth_m
    ctx.pilot = PilotInput()
    for _ in range(40):
        sp = mode.run(ctx)
    assert sp.depth_rate_m_s == 0.0
    assert sp.depth_m == pytest.approx(released_at - 0.125, abs=1e-3)
    assert mode.run(ctx).depth_m == sp.depth_m


def test_a_released_heading_is_held_where_the_vehicle_stops_past_its_stopping_point() -> None:
    """Released at 170° turning 45°/s (ATC_ACCEL_Y_MAX 90°/s²): the brake ends at 181.25°
    (across ±180°). A vehicle that stops short of it is brought on to it; one that turns on
    beyond it and stops there (its rate no longer forward) is held where it stopped, as
    ArduSub holds the heading reached after a fast yaw: no swing back."""
    modes = _modes()
    for stopped_deg, held_deg in ((178.0, 181.25), (185.0, 185.0)):
        mode = modes[MODE_NUMBERS["ALT_HOLD"]]
        turning = estimate(yaw_rad=math.radians(170.0), r_rad_s=math.radians(45.0))
        ctx = _ctx(turning)
        mode.enter(ctx)
        ctx.pilot = PilotInput(r=1.0)
        mode.run(ctx)
        ctx.pilot = PilotInput()
        mode.run(ctx)
        ctx.estimate = estimate(yaw_rad=math.remainder(math.radians(stopped_deg), 2 * math.pi))
        for _ in range(100):
            sp = mode.run(ctx)
        assert sp.yaw_rad is not None
        assert math.degrees(sp.yaw_rad) % 360.0 == pytest.approx(held_deg, abs=1e-3)
        assert sp.yaw_rate_rad_s == pytest.approx(0.0, abs=1e-6)


def _wp(n: float, e: float, d: float = 5.0, hold: float = 0.0, heading: float = math.nan,
        command: int = M.MAV_CMD_NAV_WAYPOINT, **params: float) -> MissionItem:
    return MissionItem(command, LOCAL, param1=hold, param4=heading, x=n, y=e, z=d, **params)


def _fly(items: list[MissionItem], seconds: float, dt: float = 0.1) -> tuple[MissionRunner,
                                                                               ModeContext]:
    """Run the mission on a point that moves at the commanded velocity and jumps to a held
    position or depth."""
    ctx = _ctx(WPNAV_SPEED=100.0, WP_RADIUS=0.5)
    ctx.dt_s = dt
    runner = MissionRunner(items, lambda item: (item.x, item.y, item.z))
    runner.start(ctx)
    est = ctx.estimate
    for k in range(round(seconds / dt)):
        ctx.now_s = k * dt
        sp = runner.run(ctx)
        n, e, d, yaw = est.north_m, est.east_m, est.depth_m, est.yaw_rad
        if sp.velocity_hold:
            n, e = n + sp.vel_north_m_s * dt, e + sp.vel_east_m_s * dt
        elif sp.north_m is not None:
            n, e = sp.north_m, sp.east_m
        d = sp.depth_m if sp.depth_m is not None else d
        yaw = sp.yaw_rad if sp.yaw_rad is not None else yaw
        est = replace(est, north_m=n, east_m=e, depth_m=d, yaw_rad=yaw, time_s=ctx.now_s)
        ctx.estimate = est
        if runner.finished:
            break
    return runner, ctx


def test_waypoints_are_reached_in_order_with_their_heading_and_hold_time() -> None:
    items = [_wp(0, 0), _wp(0, 10, heading=90.0, hold=3.0), _wp(10, 10, heading=0.0)]
    runner, ctx = _fly(items, 60.0)
    assert runner.finished and runner.reached == (1, 2)
    assert ctx.estimate.north_m == pytest.approx(10.0, abs=0.6)
    texts = [e.text for e in ctx.events.drain()]
    assert texts == ["Reached command #1", "Reached command #2", "Mission complete"]


def test_hold_time_is_spent_at_the_waypoint() -> None:
    items = [_wp(0, 0), _wp(0, 5, hold=10.0), _wp(0, 6)]
    runner, ctx = _fly(items, 12.0)
    assert not runner.finished and runner.current == 1       # still holding after 12 s
    runner, ctx = _fly(items, 30.0)
    assert runner.finished


def test_do_jump_repeats_change_speed_and_condition_yaw_apply() -> None:
    items = [_wp(0, 0), _wp(0, 2),
             MissionItem(M.MAV_CMD_DO_CHANGE_SPEED, LOCAL, param2=0.5),
             MissionItem(M.MAV_CMD_CONDITION_YAW, LOCAL, param1=45.0),
             _wp(2, 2),
             MissionItem(M.MAV_CMD_DO_JUMP, LOCAL, param1=1, param2=2)]
    runner, ctx = _fly(items, 200.0)
    assert runner.finished and runner.reached == (1, 4, 1, 4, 1, 4)
    assert ctx.estimate.yaw_rad == pytest.approx(math.radians(45.0))
    assert runner._speed_m_s == 0.5


def test_delay_land_and_unsupported_items() -> None:
    items = [_wp(0, 0), MissionItem(M.MAV_CMD_NAV_DELAY, LOCAL, param1=4.0),
             MissionItem(M.MAV_CMD_DO_SET_RELAY, LOCAL),
             MissionItem(M.MAV_CMD_NAV_LAND, LOCAL)]
    runner, ctx = _fly(items, 60.0)
    assert runner.finished and runner.reached == (1, 3)
    assert ctx.estimate.depth_m <= 0.3
    texts = [e.text for e in ctx.events.drain()]
    assert "Mission item 2: command 181 skipped" in texts


def test_the_track_error_counts_off_the_line_and_back_along_it_from_the_best_point() -> None:
    """On a leg east: 2 m forward then 3 m back and 1 m to the side is 3.16 m from the best
    point reached (the FS_POS_ERR failsafe's AUTO error); a new leg starts again at 0."""
    ctx = _ctx(WPNAV_SPEED=1.0, WP_RADIUS=0.5)
    runner = MissionRunner([_wp(0, 0), _wp(0, 50), _wp(50, 50)],
                           lambda item: (item.x, item.y, item.z))
    runner.start(ctx)
    for east, north, expected in ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0),
                                  (-1.0, 1.0, math.hypot(3.0, 1.0))):
        ctx.estimate = replace(ctx.estimate, north_m=north, east_m=east)
        runner.run(ctx)
        assert runner.track_error_m == pytest.approx(expected, abs=1e-9)
    ctx.estimate = replace(ctx.estimate, north_m=0.0, east_m=50.0)
    runner.run(ctx)                         # reached #1: the next leg north starts here
    runner.run(ctx)
    assert runner.reached == (1,) and runner.track_error_m == pytest.approx(0.0, abs=1e-9)


def test_guided_keeps_the_requested_target_across_entries_and_fills_the_parts_not_given() -> None:
    guided = _modes()[MODE_NUMBERS["GUIDED"]]
    assert isinstance(guided, Guided)
    ctx = _ctx(est=estimate(north_m=1.0, east_m=2.0, depth_m=3.0, yaw_rad=0.5))
    assert not guided.set_target(1.0, 2.0, -1.0).accepted            # above the surface
    assert guided.set_parts(ctx.estimate, 20.0, None, None, None).accepted
    assert guided.requested == GuidedTarget(20.0, 2.0, 3.0, None)    # the rest from the estimate
    assert guided.set_parts(ctx.estimate, None, None, 8.0, 1.0).accepted
    assert guided.requested == GuidedTarget(20.0, 2.0, 8.0, 1.0)     # the rest from the target
    guided.enter(ctx)
    sp = guided.run(ctx)
    assert sp.depth_m == 8.0 and sp.yaw_rad == 1.0 and sp.velocity_hold   # flying to it


def test_auto_speed_and_heading_need_a_run_and_its_progress_follows_the_run() -> None:
    auto = _modes()[MODE_NUMBERS["AUTO"]]
    assert isinstance(auto, Auto)
    assert auto.progress() == MissionProgress()
    assert auto.change_speed(1.0, flying=False) == Result(False, "not in AUTO")
    assert auto.change_speed(11.0, flying=True) == Result(False, "speed 11.0 m/s not in (0, 10]")
    assert not auto.set_heading(0.0)
    auto.load(Mission((_wp(0.0, 0.0), _wp(10.0, 0.0), _wp(10.0, 10.0))))
    ctx = _ctx(WPNAV_SPEED=100.0)
    auto.enter(ctx)
    auto.run(ctx)
    progress = auto.progress()
    assert (progress.loaded, progress.run, progress.running, progress.current) == (True, 1, True, 1)
    assert progress.total == 2 and progress.target_ned_m == (10.0, 0.0, 5.0)
    assert auto.progress() is progress                       # nothing changed: the same record
    assert auto.change_speed(0.5, flying=True).accepted and auto.set_heading(1.0)
    assert auto.set_current(2) and auto.progress().current == 2


def test_a_finished_auto_run_stays_on_its_last_item_as_ardupilots_mission_current() -> None:
    """The runner's index goes past the end when the last item is reached; the progress (and
    MISSION_CURRENT) stays on the last item, as ArduPilot's, not "item 3 of 2"."""
    auto = _modes()[MODE_NUMBERS["AUTO"]]
    assert isinstance(auto, Auto)
    auto.load(Mission((_wp(0.0, 0.0), _wp(10.0, 0.0), _wp(10.0, 10.0))))
    auto.enter(_ctx())
    auto.set_current(2)
    there = _ctx(estimate(north_m=10.0, east_m=10.0, depth_m=5.0))
    for _ in range(3):
        auto.run(there)
    progress = auto.progress()
    assert progress.finished and progress.reached[-1] == 2
    assert (progress.current, progress.total) == (2, 2)
