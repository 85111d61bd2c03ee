"""The MAVLink face from a snapshot alone: no Vehicle, no loop, only the record the loop publishes
(autopilot.snapshot) and a stand-in for the one command the face makes itself (arming)."""

from __future__ import annotations

import math
from dataclasses import replace

from autopilot.allocation import ThrustAllocator
from autopilot.control.controller import Setpoints
from autopilot.health.effectiveness import EffectivenessReport
from autopilot.health.state import HEALTHY
from autopilot.links.vehicle_face import VehicleFace
from autopilot.modes.auto import MissionProgress
from autopilot.result import Result
from autopilot.sensors import BatteryMeasurement
from autopilot.snapshot import VehicleSnapshot
from hal.dronecan_codec import EscStatus
from hal.esc_telemetry import EscSample
from hal.mavlink import mavlink2
from hal.timing import LockstepClock
from hal.vehicle import load_vehicle
from mission.geodesy import GeodeticOrigin
from tests.estimates import estimate

ORIGIN = GeodeticOrigin(54.5, 18.6)


def _snapshot(**fields: object) -> VehicleSnapshot:
    """A step of Ukwiał holding 6 m in AUTO at (10, 10) m NED, flying to (20, 10) m."""
    allocator = ThrustAllocator.from_vehicle(load_vehicle("ukwial"))
    n = allocator.thruster_count
    result = allocator.allocate([10.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    report = EffectivenessReport((1.0,) * n, (math.nan,) * n, (1.0,) * n, (True,) * n,
                                 (0.1, -0.2), ())
    escs = (EscSample(EscStatus(0, rpm=-900, current_a=2.5, voltage_v=16.0,
                                temperature_k=303.15, error_count=1), 10, 1.9),) + (None,) * (n - 1)
    snap = VehicleSnapshot(
        time_s=2.0, iteration=800, estimate=estimate(north_m=10.0, east_m=10.0, depth_m=5.0),
        mode=3, mode_name="AUTO", armed=True, setpoints=Setpoints(depth_m=6.0), allocation=result,
        thrusts_n=tuple(result.thrust_n.tolist()), thruster_states=(HEALTHY,) * n,
        known_n=(0.0,) * n, ready=(True,) * n, p_diag=(1.0,) * n, effectiveness=report,
        escs=escs, esc_commands=(8191,) + (0,) * (n - 1), failsafes=frozenset(),
        battery=BatteryMeasurement(1.9, 15.8, None, 120.0, 80.0), dof_shares=(1.0,) * 6,
        speed_factor=0.75,
        mission=MissionProgress(loaded=True, run=1, running=True, current=2, total=3,
                                reached=(1,), target_ned_m=(20.0, 10.0, 6.0),
                                cross_track_m=0.5),
        rangefinder=None, rangefinder_span_m=(0.0, 0.0))
    return replace(snap, **fields)  # type: ignore[arg-type]


class Arming:
    """Records the arming the face asked for; accepts it (armed from then on)."""

    def __init__(self) -> None:
        self.calls: list[bool] = []
        self.armed = False

    def arm(self, force: bool = False) -> Result:
        self.calls.append(force)
        self.armed = True
        return Result(True)


class Face:
    """A face on a snapshot the test sets, a lockstep clock at 0 s at boot."""

    def __init__(self, snap: VehicleSnapshot) -> None:
        self.snap = snap
        self.clock = LockstepClock()
        self.arming = Arming()
        self.stopped = 0
        self.face = VehicleFace(lambda: self.snap, self.arming, self._stop, ORIGIN, self.clock)

    def _stop(self) -> None:
        self.stopped += 1


def test_the_status_is_the_snapshots_in_mavlink_units() -> None:
    rig = Face(_snapshot())
    rig.clock.set_s(2.0)
    s = rig.face.status()
    assert (s.custom_mode, s.armed, s.system_status) == (3, True, mavlink2.MAV_STATE_ACTIVE)
    assert (s.north_m, s.east_m, s.depth_m, s.time_boot_ms) == (10.0, 10.0, 5.0, 2000)
    assert (s.mission_seq, s.mission_total, s.mission_state) == (
        2, 3, mavlink2.MISSION_STATE_ACTIVE)
    assert s.target_bearing_deg == 0.0 and s.wp_distance_m == 10.0 and s.xtrack_error_m == 0.5
    assert s.depth_error_m == 1.0 and s.throttle_pct == 100
    assert s.escs[0] is not None and s.escs[0].rpm == -900
    assert s.escs[0].temperature_c == 30.0 and s.escs[1:] == (None,) * (len(s.escs) - 1)
    assert s.battery_voltage_v == 15.8 and math.isnan(s.battery_current_a)
    assert s.battery_remaining_pct == 80
    assert s.extra["SPEED_FIT"] == 0.75 and s.extra["CURRENT_E"] == -0.2
    assert s.sensors_healthy & mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    ready = (True, True, False) + (True,) * (len(s.escs) - 3)
    failed = Face(_snapshot(ready=ready, mode=16, failsafes=frozenset({"leak"}))).face.status()
    assert not failed.sensors_healthy & mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert failed.system_status == mavlink2.MAV_STATE_EMERGENCY
    assert failed.mission_state == mavlink2.MISSION_STATE_PAUSED
    assert failed.target_bearing_deg is None and failed.wp_distance_m is None


def test_requested_messages_come_from_the_snapshot() -> None:
    rig = Face(_snapshot(mode=2, armed=False))
    beat = rig.face.message(mavlink2.MAVLINK_MSG_ID_HEARTBEAT)
    assert beat.custom_mode == 2 and not beat.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    position = rig.face.message(mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert (position.x, position.y, position.z) == (10.0, 10.0, 5.0)
    assert rig.face.message(mavlink2.MAVLINK_MSG_ID_HOME_POSITION) is None   # not armed yet


def test_reached_items_are_announced_once_per_run() -> None:
    rig = Face(_snapshot())
    assert rig.face.newly_reached() == [1] and rig.face.newly_reached() == []
    rig.snap = replace(rig.snap, mission=replace(rig.snap.mission, reached=(1, 2)))
    assert rig.face.newly_reached() == [2]
    rig.snap = replace(rig.snap, mission=replace(rig.snap.mission, run=2, reached=(1,)))
    assert rig.face.newly_reached() == [1]      # AUTO entered again: a new run from item 1


def test_arming_sets_home_once_and_a_reboot_waits_for_disarm() -> None:
    rig = Face(_snapshot(armed=False))
    assert rig.face.arm().accepted and rig.arming.calls == [False]
    assert rig.face.home_ned == (10.0, 10.0, 5.0)
    rig.snap = replace(rig.snap, estimate=estimate(north_m=3.0), armed=True)
    assert rig.face.arm(force=True).accepted and rig.face.home_ned == (10.0, 10.0, 5.0)
    home = rig.face.message(mavlink2.MAVLINK_MSG_ID_HOME_POSITION)
    assert (home.x, home.y, home.z) == (10.0, 10.0, 5.0)
    assert rig.face.reboot() == Result(False, "disarm first") and rig.stopped == 0
    rig.arming.armed = False
    assert rig.face.reboot().accepted and rig.stopped == 1 and rig.face.reboot_requested


def test_a_reboot_just_after_arming_in_the_same_step_is_refused() -> None:
    """The snapshot is the last step's: an arm answered earlier in this step is not in it yet,
    and a reboot judged on it was accepted armed (a ground station's arm and reboot landing
    in one step of a fresh lockstep run did it)."""
    rig = Face(_snapshot(armed=False))
    assert rig.face.arm().accepted
    assert rig.face.reboot() == Result(False, "disarm first") and rig.stopped == 0
