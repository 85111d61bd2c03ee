"""The vehicle as the ground stations see it: the commands :mod:`autopilot.links.gcs` needs that
are about MAVLink rather than flight (arming that sets home, home, origin, reboot, requested
messages), and the :class:`~autopilot.links.telemetry.VehicleStatus` the streams are built from.

Imports ``hal``, ``mission``, ``autopilot.result``, ``autopilot.snapshot``, ``autopilot.links``
and AUTO's mode number; never the loop. It reads the vehicle only through the step's
:class:`~autopilot.snapshot.VehicleSnapshot` (``snapshot()``, the latest) and arms through the
narrow :class:`Arming` protocol (the flight commands go from :mod:`autopilot.links.gcs` to the
commander itself), so the loop keeps no MAVLink. A request answered while the links read (at a
step's start) sees the snapshot of the step before.

Home is where the vehicle was when it was first armed with a position estimate (ArduPilot sets
it at arming), or where DO_SET_HOME put it; it goes out as HOME_POSITION and as item 0 of a
mission download. The origin of the local frame is fixed at start (``--origin``): a
SET_GPS_GLOBAL_ORIGIN for another origin is refused with the reason, since every stored
position and the sensor link's conversion are about it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Protocol

from autopilot.links import telemetry
from autopilot.links.streams import STREAMS
from autopilot.links.telemetry import EscReading, VehicleStatus
from autopilot.modes.auto import Auto
from autopilot.result import Result
from autopilot.snapshot import VehicleSnapshot
from hal.dronecan_codec import RAW_COMMAND_MAX
from hal.frames import KELVIN_OFFSET
from hal.mavlink import MavlinkMessage, mavlink2
from hal.timing import Clock
from mission.geodesy import GeodeticOrigin, geodetic, local_ned
from mission.items import MissionItem

if TYPE_CHECKING:
    from autopilot.health.effectiveness import EffectivenessReport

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

class Arming(Protocol):
    """The one flight command the face makes itself, arming, since home is set at the first,
    and whether the vehicle is armed now (the commander's:
    :class:`autopilot.vehicle_commands.Commander`)."""

    armed: bool

    def arm(self, force: bool = False) -> Result: ...


class VehicleFace:
    """The vehicle for :class:`autopilot.links.gcs.GroundStations`, from its snapshots.

    ``snapshot`` gives the latest step's record; ``arming`` arms; ``stop`` ends the loop (a
    reboot); ``origin`` is the local frame's geodetic origin; ``clock`` the loop's clock, whose
    time at construction is the ``time_boot_ms`` 0 of every message.
    """

    def __init__(self, snapshot: Callable[[], VehicleSnapshot], arming: Arming,
                 stop: Callable[[], None], origin: GeodeticOrigin, clock: Clock) -> None:
        self.snapshot = snapshot
        self.arming = arming
        self.stop = stop
        self.origin = origin
        self.clock = clock
        self.boot_s = clock.now_s()
        self.home_ned: tuple[float, float, float] | None = None
        self.reboot_requested = False
        self._reported = 0
        self._run = 0

    def arm(self, force: bool = False) -> Result:
        """Arm (the commander's checks); home is set here the first time, as ArduPilot does."""
        result = self.arming.arm(force=force)
        estimate = self.snapshot().estimate
        if result.accepted and self.home_ned is None and estimate.position_ok:
            self.home_ned = (estimate.north_m, estimate.east_m, estimate.depth_m)
        return result

    # --- MAVLink-only commands
    def set_home(self, lat_deg: float | None, lon_deg: float | None,
                 depth_m: float | None) -> Result:
        """DO_SET_HOME: here (all None, needs a position estimate) or at a latitude/longitude."""
        if lat_deg is None or lon_deg is None:
            estimate = self.snapshot().estimate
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

    def reboot(self) -> Result:
        """PREFLIGHT_REBOOT_SHUTDOWN: refused while armed; else the process restarts itself.
        Armed is the commander's now, not the last snapshot's: an arm answered earlier in the
        same step is not in the snapshot yet, and a reboot then was accepted armed."""
        if self.arming.armed:
            return Result(False, "disarm first")
        self.reboot_requested = True
        self.stop()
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

    def message(self, msg_id: int) -> MavlinkMessage | None:
        """The message REQUEST_MESSAGE asks for, or None if we cannot send it."""
        reply: MavlinkMessage | None = None
        if msg_id == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            reply = mavlink2.MAVLink_autopilot_version_message(
                AUTOPILOT_CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                0, 0, 1, [0] * 18)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
            reply = self.home_position()
        elif msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            reply = telemetry.heartbeat(self.status())
        elif msg_id == mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            reply = mavlink2.MAVLink_gps_global_origin_message(
                int(round(self.origin.lat_deg * 1e7)), int(round(self.origin.lon_deg * 1e7)),
                int(round(self.origin.alt_m * 1000)))
        else:
            stream = next((s for s in STREAMS if s.msg_id == msg_id), None)
            reply = next(iter(stream.build(self.status())), None) if stream is not None else None
        return reply

    def home_position(self) -> MavlinkMessage | None:
        """HOME_POSITION (lat/lon 1e7 deg, alt mm = −depth, local x/y/z m), None before set."""
        if self.home_ned is None:
            return None
        north, east, down = self.home_ned
        lat, lon, _ = geodetic(north, east, down, self.origin)
        home: MavlinkMessage = mavlink2.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(-down * 1000)), north, east,
            down, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        return home

    # --- mission progress for MISSION_ITEM_REACHED
    def newly_reached(self) -> list[int]:
        """Mission items reached since the last call (sequence numbers)."""
        mission = self.snapshot().mission
        if mission.run != self._run:  # a new run (AUTO entered, restarted at arming)
            self._run, self._reported = mission.run, 0
        new, self._reported = mission.reached[self._reported:], len(mission.reached)
        return list(new)

    def current_seq(self) -> int:
        """The mission item being flown (0 outside a mission run)."""
        return self.snapshot().mission.current

    # --- the status the streams report
    def status(self) -> VehicleStatus:
        """Everything the streams report, from the latest snapshot."""
        snap = self.snapshot()
        e, result, mission = snap.estimate, snap.allocation, snap.mission
        lat, lon, _ = geodetic(e.north_m, e.east_m, e.depth_m, self.origin)
        escs = tuple(None if s is None else EscReading(
            s.status.rpm, s.status.current_a, s.status.voltage_v,
            s.status.temperature_k - KELVIN_OFFSET,
            s.status.error_count) for s in snap.escs)
        commands = snap.esc_commands
        healthy = telemetry.SENSORS_PRESENT
        if not e.heading_ok:
            healthy &= ~(mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink2.MAV_SYS_STATUS_AHRS)
        if not e.depth_ok:
            healthy &= ~mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        if not e.position_ok:
            healthy &= ~mavlink2.MAV_SYS_STATUS_SENSOR_GPS
        if not e.velocity_ok:
            healthy &= ~mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if not all(snap.ready):
            healthy &= ~mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        failsafes = snap.failsafes
        lost = tuple(result.lost_dofs) if result is not None else ()
        if lost or "leak" in failsafes:
            state = mavlink2.MAV_STATE_EMERGENCY
        elif failsafes:
            state = mavlink2.MAV_STATE_CRITICAL
        else:
            state = mavlink2.MAV_STATE_ACTIVE if snap.armed else mavlink2.MAV_STATE_STANDBY
        battery = snap.battery
        nav = _nav(snap)
        return VehicleStatus(
            time_boot_s=max(0.0, self.clock.now_s() - self.boot_s), custom_mode=snap.mode,
            armed=snap.armed, system_status=state, north_m=e.north_m, east_m=e.east_m,
            depth_m=e.depth_m, lat_deg=lat, lon_deg=lon, roll_rad=e.roll_rad,
            pitch_rad=e.pitch_rad, yaw_rad=e.yaw_rad, u_m_s=e.u_m_s, v_m_s=e.v_m_s,
            w_m_s=e.w_m_s, p_rad_s=e.p_rad_s, q_rad_s=e.q_rad_s, r_rad_s=e.r_rad_s,
            position_ok=e.position_ok, depth_ok=e.depth_ok, heading_ok=e.heading_ok,
            velocity_ok=e.velocity_ok, position_sigma_m=e.position_sigma_m,
            velocity_sigma_m_s=e.velocity_sigma_m_s, depth_sigma_m=e.depth_sigma_m,
            heading_sigma_rad=e.heading_sigma_rad, sensors_healthy=healthy,
            battery_voltage_v=battery.voltage_v if battery else math.nan,
            battery_current_a=_or_nan(battery.current_a) if battery else math.nan,
            battery_consumed_mah=_or_nan(battery.consumed_mah) if battery else math.nan,
            battery_remaining_pct=int(battery.remaining_pct)
            if battery and battery.remaining_pct is not None else -1,
            throttle_pct=int(round(100 * max((abs(c) for c in commands), default=0)
                                   / RAW_COMMAND_MAX)),
            esc_commands=commands, escs=escs,
            mission_seq=mission.current, mission_total=mission.total,
            mission_state=_mission_state(snap),
            nav_bearing_deg=math.degrees(e.yaw_rad) % 360,
            target_bearing_deg=nav[0], wp_distance_m=nav[1], xtrack_error_m=nav[2],
            depth_error_m=snap.setpoints.depth_m - e.depth_m
            if snap.setpoints.depth_m is not None else 0.0,
            allocation_scale=float(result.scale) if result is not None else 1.0,
            saturated_count=int(result.saturated.sum()) if result is not None else 0,
            lost_dof_count=len(lost),
            extra={**effectiveness_values(snap.effectiveness),
                   **thrust_limit_values(snap.dof_shares, snap.speed_factor)},
            rangefinder=snap.rangefinder, rangefinder_span_m=snap.rangefinder_span_m)


def _or_nan(value: float | None) -> float:
    return math.nan if value is None else value


def _nav(snap: VehicleSnapshot) -> tuple[float | None, float | None, float | None]:
    """Bearing (deg) and distance (m) to AUTO's target, and the guidance's own cross-track
    error of the leg (m, + right of the leg looking along it: ``TrackCommand``'s sign); None
    each outside AUTO or while it holds."""
    target = snap.mission.target_ned_m
    if snap.mode != Auto.number or target is None:
        return None, None, None
    e = snap.estimate
    dn, de = target[0] - e.north_m, target[1] - e.east_m
    bearing = math.degrees(math.atan2(de, dn)) % 360
    return bearing, math.hypot(dn, de), snap.mission.cross_track_m


def effectiveness_values(report: EffectivenessReport) -> dict[str, float]:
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


def thrust_limit_values(shares: Sequence[float], speed_factor: float) -> dict[str, float]:
    """The NAMED_VALUE_FLOATs of the achieved shares (``autopilot.thrust_limit``): ``SHARE_X`` …
    ``SHARE_N`` each DOF's share of its demand delivered (0…1, 1 met) and ``SPEED_FIT`` the
    share of its speed a leg flies (``autopilot.control.speed_fit``)."""
    values = {f"SHARE_{name}": float(s) for name, s in zip("XYZKMN", shares, strict=True)}
    values["SPEED_FIT"] = float(speed_factor)
    return values


def _mission_state(snap: VehicleSnapshot) -> int:
    mission = snap.mission
    if not mission.loaded:
        state = mavlink2.MISSION_STATE_NO_MISSION
    elif not mission.running:
        state = mavlink2.MISSION_STATE_NOT_STARTED
    elif mission.finished:
        state = mavlink2.MISSION_STATE_COMPLETE
    elif snap.mode != Auto.number:
        state = mavlink2.MISSION_STATE_PAUSED
    else:
        state = mavlink2.MISSION_STATE_ACTIVE
    return int(state)
