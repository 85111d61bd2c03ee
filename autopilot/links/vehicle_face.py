"""The vehicle as the ground stations see it: the commands :mod:`autopilot.links.gcs` needs that
are about MAVLink rather than flight (home, origin, motor test, reboot, requested messages), and
the :class:`~autopilot.links.telemetry.VehicleStatus` snapshot the streams are built from.

Imports ``hal``, ``mission`` and ``autopilot.links``; it reads the vehicle through its public
state (``armed``, ``mode``, ``estimate``, ``result``, ``thrusts_n``, ``ready``, ``thrusters``,
``failsafes``, ``auto``, ``thrust_limit``, ``controller.speed_fit``, ``rangefinder``) and calls
its API for everything else, so the loop keeps no MAVLink.

Home is where the vehicle was when it was first armed with a position estimate (ArduPilot sets
it at arming), or where DO_SET_HOME put it; it goes out as HOME_POSITION and as item 0 of a
mission download. The origin of the local frame is fixed at start (``--origin``): a
SET_GPS_GLOBAL_ORIGIN for another origin is refused with the reason, since every stored
position and the sensor link's conversion are about it.
"""

from __future__ import annotations

import math
from typing import Any

from autopilot.links import telemetry
from autopilot.links.streams import STREAMS
from autopilot.links.telemetry import EscReading, VehicleStatus
from autopilot.result import Result
from hal.dronecan_codec import RAW_COMMAND_MAX
from hal.frames import KELVIN_OFFSET
from hal.mavlink import mavlink2
from mission.geodesy import GeodeticOrigin, geodetic, local_ned
from mission.items import MissionItem

AUTOPILOT_CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
"""What AUTOPILOT_VERSION tells ground stations we speak (MAVSDK and QGC read it)."""

FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255
"""0.1.0, official release (the last byte: FIRMWARE_VERSION_TYPE_OFFICIAL)."""

class VehicleFace:
    """Wraps a :class:`autopilot.vehicle.Vehicle` for :class:`autopilot.links.gcs.GroundStations`.

    ``origin`` is the local frame's geodetic origin; ``boot_s`` the loop time at start (the
    ``time_boot_ms`` of every message counts from it).
    """

    def __init__(self, vehicle: Any, origin: GeodeticOrigin, boot_s: float) -> None:
        self.vehicle = vehicle
        self.origin = origin
        self.boot_s = boot_s
        self.home_ned: tuple[float, float, float] | None = None
        self.reboot_requested = False
        self._reported: int = 0
        self._reached_list: list[int] = []

    # --- the flight API: the vehicle's own calls
    def disarm(self, force: bool = False) -> Any:
        """Disarm (the vehicle's)."""
        return self.vehicle.disarm(force=force)

    def set_mode(self, mode: int) -> Any:
        """Switch mode by ArduSub number (the vehicle's checks and reasons)."""
        return self.vehicle.set_mode(mode)

    def start_mission(self, first_item: int = 0) -> Any:
        """MISSION_START."""
        return self.vehicle.start_mission(first_item)

    def change_speed(self, speed_m_s: float) -> Any:
        """DO_CHANGE_SPEED (m/s)."""
        return self.vehicle.change_speed(speed_m_s)

    def condition_yaw(self, heading_deg: float, rate_deg_s: float, direction: int,
                      relative: bool) -> Any:
        """CONDITION_YAW."""
        return self.vehicle.condition_yaw(heading_deg, rate_deg_s, direction, relative)

    def pilot_input(self, x: int, y: int, z: int, r: int, buttons: int, pitch: int = 0,
                    roll: int = 0) -> None:
        """MANUAL_CONTROL axes as ArduSub reads them (buttons 0…31, pitch ``s``, roll ``t``)."""
        self.vehicle.pilot_input(x, y, z, r, buttons, pitch, roll)

    def gcs_heartbeat(self, now_s: float) -> None:
        """A heartbeat of the pilot's ground station (the GCS failsafe)."""
        self.vehicle.gcs_heartbeat(now_s)

    def set_position_target(self, north_m: float | None, east_m: float | None,
                            depth_m: float | None, yaw_rad: float | None) -> bool:
        """GUIDED target, local NED (m, rad; None keeps that part)."""
        return bool(self.vehicle.set_position_target(north_m, east_m, depth_m, yaw_rad))

    def set_global_target(self, lat_deg: float, lon_deg: float, depth_m: float | None,
                          yaw_rad: float | None) -> bool:
        """GUIDED target by latitude/longitude."""
        return bool(self.vehicle.set_global_target(lat_deg, lon_deg, depth_m, yaw_rad))

    def arm(self, force: bool = False) -> Any:
        """Arm (the vehicle's checks); home is set here the first time, as ArduPilot does."""
        result = self.vehicle.arm(force=force)
        estimate = self.vehicle.estimate
        if result.accepted and self.home_ned is None and estimate.position_ok:
            self.home_ned = (estimate.north_m, estimate.east_m, estimate.depth_m)
        return result

    # --- MAVLink-only commands
    def set_home(self, lat_deg: float | None, lon_deg: float | None,
                 depth_m: float | None) -> Result:
        """DO_SET_HOME: here (all None, needs a position estimate) or at a latitude/longitude."""
        if lat_deg is None or lon_deg is None:
            estimate = self.vehicle.estimate
            if not estimate.position_ok:
                return Result(False, "no position estimate for home")
            self.home_ned = (estimate.north_m, estimate.east_m, estimate.depth_m)
            return Result(True)
        north, east, _ = local_ned(lat_deg, lon_deg, self.origin.alt_m, self.origin)
        self.home_ned = (north, east, depth_m or 0.0)
        return Result(True)

    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> Result:
        """SET_GPS_GLOBAL_ORIGIN: accepted only for the origin the vehicle has (see module doc)."""
        same = (abs(lat_deg - self.origin.lat_deg) < 1e-7
                and abs(lon_deg - self.origin.lon_deg) < 1e-7)
        return Result(True) if same else Result(False, "origin fixed at start (--origin)")

    def motor_test(self, thruster: int, throttle: float, duration_s: float) -> Result:
        """DO_MOTOR_TEST: one thruster (0-based) at ``throttle`` (−1…1) for ``duration_s``."""
        count = len(self.vehicle.description.thrusters)
        if not 0 <= thruster < count:
            return Result(False, f"no thruster {thruster + 1} (1..{count})")
        result: Result = self.vehicle.motor_test(thruster, throttle, duration_s)
        return result

    def reboot(self) -> Result:
        """PREFLIGHT_REBOOT_SHUTDOWN: refused while armed; else the process restarts itself."""
        if self.vehicle.armed:
            return Result(False, "disarm first")
        self.reboot_requested = True
        self.vehicle.stop()
        return Result(True)

    # --- messages on request
    def home_item(self) -> MissionItem | None:
        """Home as mission item 0 (global, relative altitude = −depth), None before it is set."""
        if self.home_ned is None:
            return None
        lat, lon, _ = geodetic(*self.home_ned, self.origin)
        return MissionItem(command=mavlink2.MAV_CMD_NAV_WAYPOINT,
                           frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT, x=lat, y=lon,
                           z=-self.home_ned[2])

    def message(self, msg_id: int) -> Any | None:
        """The message REQUEST_MESSAGE asks for, or None if we cannot send it."""
        if msg_id == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return mavlink2.MAVLink_autopilot_version_message(
                AUTOPILOT_CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                0, 0, 1, [0] * 18)
        if msg_id == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
            return self.home_position()
        if msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            return telemetry.heartbeat(self.status())
        if msg_id == mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            return mavlink2.MAVLink_gps_global_origin_message(
                int(round(self.origin.lat_deg * 1e7)), int(round(self.origin.lon_deg * 1e7)),
                int(round(self.origin.alt_m * 1000)))
        for stream in STREAMS:
            if stream.msg_id == msg_id:
                return next(iter(stream.build(self.status())), None)
        return None

    def home_position(self) -> Any | None:
        """HOME_POSITION (lat/lon 1e7 deg, alt mm = −depth, local x/y/z m), None before set."""
        if self.home_ned is None:
            return None
        north, east, down = self.home_ned
        lat, lon, _ = geodetic(north, east, down, self.origin)
        return mavlink2.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(-down * 1000)), north, east,
            down, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)

    # --- mission progress for MISSION_ITEM_REACHED
    def newly_reached(self) -> list[int]:
        """Mission items reached since the last call (sequence numbers)."""
        runner = self.vehicle.auto.runner
        reached: list[int] = runner.reached if runner is not None else []
        if reached is not self._reached_list:  # a new run (AUTO entered, restarted at arming)
            self._reached_list, self._reported = reached, 0
        new, self._reported = reached[self._reported:], len(reached)
        return list(new)

    def current_seq(self) -> int:
        """The mission item being flown (0 outside a mission run)."""
        runner = self.vehicle.auto.runner
        return int(runner.current) if runner is not None else 0

    # --- the snapshot
    def status(self) -> VehicleStatus:
        """Everything the streams report, now."""
        v = self.vehicle
        e = v.estimate
        lat, lon, _ = geodetic(e.north_m, e.east_m, e.depth_m, self.origin)
        result = v.result
        statuses = v.thrusters.thruster_statuses()
        escs = tuple(None if s is None else EscReading(
            s.status.rpm, s.status.current_a, s.status.voltage_v,
            s.status.temperature_k - KELVIN_OFFSET,
            s.status.error_count) for s in statuses)
        commands = v.thrusters.sent_commands()
        healthy = telemetry.SENSORS_PRESENT
        if not e.heading_ok:
            healthy &= ~(mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink2.MAV_SYS_STATUS_AHRS)
        if not e.depth_ok:
            healthy &= ~mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        if not e.position_ok:
            healthy &= ~mavlink2.MAV_SYS_STATUS_SENSOR_GPS
        if not e.velocity_ok:
            healthy &= ~mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if not all(v.ready):
            healthy &= ~mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        failsafes = v.failsafes.active
        lost = tuple(result.lost_dofs) if result is not None else ()
        if lost or "leak" in failsafes:
            state = mavlink2.MAV_STATE_EMERGENCY
        elif failsafes:
            state = mavlink2.MAV_STATE_CRITICAL
        else:
            state = mavlink2.MAV_STATE_ACTIVE if v.armed else mavlink2.MAV_STATE_STANDBY
        battery = v.failsafes.last_battery
        nav = self._nav(e)
        runner = v.auto.runner
        total = len(runner.items) - 1 if runner is not None else 0
        return VehicleStatus(
            time_boot_s=max(0.0, v.clock.now_s() - self.boot_s), custom_mode=v.mode.number,
            armed=v.armed, system_status=state, north_m=e.north_m, east_m=e.east_m,
            depth_m=e.depth_m, lat_deg=lat, lon_deg=lon, roll_rad=e.roll_rad,
            pitch_rad=e.pitch_rad, yaw_rad=e.yaw_rad, u_m_s=e.u_m_s, v_m_s=e.v_m_s,
            w_m_s=e.w_m_s, p_rad_s=e.p_rad_s, q_rad_s=e.q_rad_s, r_rad_s=e.r_rad_s,
            position_ok=e.position_ok, depth_ok=e.depth_ok, heading_ok=e.heading_ok,
            velocity_ok=e.velocity_ok, position_sigma_m=e.position_sigma_m,
            velocity_sigma_m_s=e.velocity_sigma_m_s, depth_sigma_m=e.depth_sigma_m,
            heading_sigma_rad=e.heading_sigma_rad, sensors_healthy=healthy,
            battery_voltage_v=battery.voltage_v if battery else math.nan,
            battery_current_a=battery.current_a if battery else math.nan,
            battery_consumed_mah=battery.consumed_mah if battery else math.nan,
            battery_remaining_pct=int(battery.remaining_pct)
            if battery and battery.remaining_pct is not None else -1,
            throttle_pct=int(round(100 * max((abs(c) for c in commands), default=0)
                                   / RAW_COMMAND_MAX)),
            esc_commands=commands, escs=escs,
            mission_seq=self.current_seq(), mission_total=max(total, 0),
            mission_state=_mission_state(v, runner),
            nav_bearing_deg=math.degrees(e.yaw_rad) % 360,
            target_bearing_deg=nav[0], wp_distance_m=nav[1], xtrack_error_m=nav[2],
            depth_error_m=v.setpoints.depth_m - e.depth_m
            if getattr(v.setpoints, "depth_m", None) is not None else 0.0,
            allocation_scale=float(result.scale) if result is not None else 1.0,
            saturated_count=int(result.saturated.sum()) if result is not None else 0,
            lost_dof_count=len(lost),
            extra={**effectiveness_values(v.effectiveness_report),
                   **thrust_limit_values(v.thrust_limit.shares, v.controller.speed_fit.factor)},
            rangefinder=v.rangefinder.latest, rangefinder_span_m=v.rangefinder.span_m)

    def _nav(self, e: Any) -> tuple[float | None, float | None, float | None]:
        """Bearing (deg) and distance (m) to the target, and the guidance's own cross-track
        error of the leg (m, + right of the leg looking along it: ``TrackCommand``'s sign)."""
        runner = self.vehicle.auto.runner
        if runner is None or self.vehicle.mode is not self.vehicle.auto or runner.target is None:
            return None, None, None
        tn, te, _ = runner.target
        dn, de = tn - e.north_m, te - e.east_m
        bearing = math.degrees(math.atan2(de, dn)) % 360
        track = runner.track
        return bearing, math.hypot(dn, de), track.cross_track_m if track is not None else None


def effectiveness_values(report: Any) -> dict[str, float]:
    """The NAMED_VALUE_FLOATs of the thruster effectiveness (``autopilot.health.effectiveness``):
    ``THR_EFF_i`` each thruster's estimated share of its thrust (1 where not judged), ``THR_SIG_i``
    its 1σ (judged thrusters only), ``CURRENT_N`` / ``CURRENT_E`` the sea current (m/s, NED) the
    fit holds the vehicle against (i from 1; names ≤ 10 characters)."""
    values = {f"THR_EFF_{i + 1}": float(e) for i, e in enumerate(report.effectiveness)}
    values.update({f"THR_SIG_{i + 1}": float(s) for i, s in enumerate(report.sigma)
                   if math.isfinite(s)})
    north, east = report.current_ned_m_s
    if math.isfinite(north) and math.isfinite(east):
        values.update(CURRENT_N=float(north), CURRENT_E=float(east))
    return values


def thrust_limit_values(shares: Any, speed_factor: float) -> dict[str, float]:
    """The NAMED_VALUE_FLOATs of the achieved shares (``autopilot.thrust_limit``): ``SHARE_X`` …
    ``SHARE_N`` each DOF's share of its demand delivered (0…1, 1 met) and ``SPEED_FIT`` the
    share of its speed a leg flies (``autopilot.control.speed_fit``)."""
    values = {f"SHARE_{name}": float(s) for name, s in zip("XYZKMN", shares, strict=True)}
    values["SPEED_FIT"] = float(speed_factor)
    return values


def _mission_state(vehicle: Any, runner: Any) -> int:
    if vehicle.auto.mission is None:
        state = mavlink2.MISSION_STATE_NO_MISSION
    elif runner is None:
        state = mavlink2.MISSION_STATE_NOT_STARTED
    elif runner.finished:
        state = mavlink2.MISSION_STATE_COMPLETE
    elif vehicle.mode is not vehicle.auto:
        state = mavlink2.MISSION_STATE_PAUSED
    else:
        state = mavlink2.MISSION_STATE_ACTIVE
    return int(state)
