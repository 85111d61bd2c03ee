"""What the ground station is shown is what the vehicle does (issue 24 item 4), through the
real autopilot and simulator processes and a pymavlink ground station over real UDP:
SERVO_OUTPUT_RAW carries the commands last sent to the ESCs (a motor test while disarmed shows
its output), NAV_CONTROLLER_OUTPUT's ``xtrack_error`` is the guidance's cross-track error with
its sign (+ right of the leg looking along it)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from autopilot.links.telemetry import pwm_for_command
from hal.mavlink import mavlink2
from hal.vehicle import load_vehicle
from mission.items import Mission, MissionItem
from tests.stack import Stack

LOCAL = mavlink2.MAV_FRAME_LOCAL_NED
START_NE = (10.0, 10.0)
END_NE = (40.0, 10.0)


def _waypoint(north_m: float, east_m: float) -> MissionItem:
    return MissionItem(mavlink2.MAV_CMD_NAV_WAYPOINT, LOCAL, 0.0, 0.5, 0.0, 0.0, north_m, east_m,
                       5.0)


def _servos(msg: Any, count: int) -> list[int]:
    return [getattr(msg, f"servo{i}_raw") for i in range(1, count + 1)]


def test_servo_output_raw_shows_a_motor_test_while_disarmed_and_xtrack_has_guidance_sign(
        tmp_path: Path) -> None:
    thrusters = load_vehicle("ukwial").thrusters
    count, thruster = len(thrusters), thrusters[1]
    expected = pwm_for_command(thruster.command_for_thrust(0.5 * thruster.max_forward_n))
    home = MissionItem(mavlink2.MAV_CMD_NAV_WAYPOINT, mavlink2.MAV_FRAME_GLOBAL, 0, 0, 0, 0, 0,
                       0, 0)
    # the current flows east across a leg north at 0.5 m/s: it pushes the vehicle right of the
    # leg (0.3 m/s no longer did by 0.3 m once the navigation filter estimated the current)
    stack = Stack(tmp_path, start="10,10,5,0", sim_args=["--current", "0.5@90"])
    try:
        gcs = stack.gcs
        idle = gcs.wait(("SERVO_OUTPUT_RAW",), 10.0)
        gcs.command(mavlink2.MAV_CMD_DO_MOTOR_TEST, 2, mavlink2.MOTOR_TEST_THROTTLE_PERCENT,
                    50.0, 3.0)
        testing = gcs.wait(("SERVO_OUTPUT_RAW",), 10.0, lambda m: m.servo2_raw != 1500)
        gcs.upload(Mission((home, _waypoint(*START_NE), _waypoint(*END_NE))))
        gcs.wait_estimate(30.0)
        gcs.arm()
        gcs.start()
        assert gcs.wait(("MISSION_ITEM_REACHED",), 60.0, lambda m: m.seq == 1) is not None
        stack.received.clear()
        gcs.pump(6.0)
    finally:
        stack.close()
    assert idle is not None and _servos(idle, 8) == [1500] * count + [0] * (8 - count)
    assert testing is not None, "the motor test never showed on SERVO_OUTPUT_RAW"
    assert _servos(testing, count) == [1500, expected] + [1500] * (count - 2)
    # leg north from START_NE: + right of it is + east. The streams have different rates;
    # where a figure and a position went out in the same loop iteration (the position just
    # before or just after it), they must agree to the millimetre
    rights: list[float] = []
    waiting: list[float] = []
    matched: list[float] = []
    for m in stack.received:
        if m.get_type() == "LOCAL_POSITION_NED":
            rights.append(m.y - START_NE[1])
            near = rights[-2:]
            matched += [shown for shown in waiting
                        if any(abs(shown - right) < 1e-3 for right in near)]
            waiting = []
        elif m.get_type() == "NAV_CONTROLLER_OUTPUT":
            waiting.append(m.xtrack_error)
    assert len(matched) >= 5, matched
    assert max(matched) > 0.2, "the current never pushed the vehicle right of the leg"
