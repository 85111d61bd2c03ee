"""Telemetry messages built from one snapshot of the vehicle: what ground stations display.

Imports ``hal``, ``mission.protocol`` and ``autopilot.links`` only; pure functions of a
:class:`VehicleStatus`, so every field's units and frame are pinned here once. The vehicle
process fills the snapshot each loop (estimate, mode, outputs, telemetry) and the stream
scheduler asks for the messages that are due.

Conventions, as ArduSub sends them: angles in rad (ATTITUDE) or cdeg (GLOBAL_POSITION_INT hdg),
positions NED in m (LOCAL_POSITION_NED) or 1e7 deg and mm (GLOBAL_POSITION_INT: ``alt`` and
``relative_alt`` are −depth, the surface is 0), velocities in cm/s NED, the thrusters' outputs as
servo PWM µs (1100 … 1500 neutral … 1900, ArduSub's range) from the ESC commands ±8191.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from hal.dronecan_codec import RAW_COMMAND_MAX
from hal.frames import rotation_ned_from_body
from hal.mavlink import mavlink2
from mission.protocol import mission_current_message

PWM_NEUTRAL_US = 1500
PWM_SPAN_US = 400

SENSORS_PRESENT = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
                   | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
                   | mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
                   | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                   | mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                   | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                   | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                   | mavlink2.MAV_SYS_STATUS_AHRS | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY)
"""SYS_STATUS sensor bits this vehicle has (ArduSub's set plus the USBL as GPS, the DVL as
vision position)."""


@dataclass(frozen=True)
class EscReading:
    """One thruster's latest ESC telemetry (None fields: not reported)."""

    rpm: float
    current_a: float
    voltage_v: float
    temperature_c: float
    error_count: int


@dataclass(frozen=True)
class LinkErrors:
    """What the ground-station links refused or lost since start, over every endpoint.

    ``bad``: bad data (bad CRC, wrong length, cut short, garbage: once per UDP datagram, once per
    stretch of bytes on TCP); ``signature``: frames refused while signing is on (unsigned, wrong
    key, replayed); ``unknown``: whole frames of message ids this dialect does not have;
    ``send_drops``: our packets dropped on send (full buffer, no peer); ``received``: valid
    messages taken.
    """

    bad: int = 0
    signature: int = 0
    unknown: int = 0
    send_drops: int = 0
    received: int = 0

    @property
    def refused(self) -> int:
        """Every packet refused on receipt."""
        return self.bad + self.signature + self.unknown


@dataclass(frozen=True)
class VehicleStatus:
    """Everything the streams report, at one loop time. Units in the names; frames NED/body FRD.

    ``health_*`` are the estimator's flags; ``sensors_healthy`` the SYS_STATUS bits that are
    healthy now (a failed thruster clears MOTOR_OUTPUTS). ``nav_*`` are None outside a mode that
    navigates to a target.
    """

    time_boot_s: float
    custom_mode: int
    armed: bool
    system_status: int
    north_m: float = 0.0
    east_m: float = 0.0
    depth_m: float = 0.0
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    u_m_s: float = 0.0
    v_m_s: float = 0.0
    w_m_s: float = 0.0
    p_rad_s: float = 0.0
    q_rad_s: float = 0.0
    r_rad_s: float = 0.0
    position_ok: bool = False
    depth_ok: bool = False
    heading_ok: bool = False
    velocity_ok: bool = False
    position_sigma_m: float = math.inf
    velocity_sigma_m_s: float = math.inf
    depth_sigma_m: float = math.inf
    heading_sigma_rad: float = math.inf
    sensors_healthy: int = 0
    load_pct: float = 0.0
    battery_voltage_v: float = math.nan
    battery_current_a: float = math.nan
    battery_consumed_mah: float = math.nan
    battery_remaining_pct: int = -1
    throttle_pct: int = 0
    esc_commands: tuple[int, ...] = ()
    escs: tuple[EscReading | None, ...] = ()
    mission_seq: int = 0
    mission_total: int = 0
    mission_state: int = mavlink2.MISSION_STATE_NO_MISSION
    nav_roll_deg: float = 0.0
    nav_pitch_deg: float = 0.0
    nav_bearing_deg: float = 0.0
    target_bearing_deg: float | None = None
    wp_distance_m: float | None = None
    xtrack_error_m: float | None = None
    depth_error_m: float = 0.0
    allocation_scale: float = 1.0
    saturated_count: int = 0
    lost_dof_count: int = 0
    links: LinkErrors = LinkErrors()
    extra: dict[str, float] = field(default_factory=dict)
    rangefinder: Any = None
    """The downward rangefinder's latest reading (``autopilot.sensors.RangeMeasurement``; None
    before one came)."""
    rangefinder_span_m: tuple[float, float] = (0.0, 0.0)
    """The span (m) the rangefinder's readings are judged by (``autopilot.rangefinder``)."""

    @property
    def time_boot_ms(self) -> int:
        """``time_boot_s`` in ms, wrapped to 32 bits as MAVLink carries it."""
        return int(self.time_boot_s * 1000) & 0xFFFFFFFF

    @cached_property
    def velocity_ned_m_s(self) -> tuple[float, float, float]:
        """Velocity over ground in NED (m/s) from the body velocity and the attitude (computed
        once per snapshot; three messages use it)."""
        v = rotation_ned_from_body(self.roll_rad, self.pitch_rad, self.yaw_rad) @ (
            self.u_m_s, self.v_m_s, self.w_m_s)
        return float(v[0]), float(v[1]), float(v[2])


def heartbeat(s: VehicleStatus) -> Any:
    """HEARTBEAT as ArduSub sends it: a submarine, ArduPilot, custom mode, armed flag."""
    base = (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
            | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if s.armed else 0))
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, base, s.custom_mode,
        s.system_status, 3)


def pwm_for_command(command: int) -> int:
    """Servo PWM (µs) for an ESC command (±8191): 1500 ± 400, ArduSub's thruster range."""
    return PWM_NEUTRAL_US + round(PWM_SPAN_US * command / RAW_COMMAND_MAX)


def attitude(s: VehicleStatus) -> Any:
    """ATTITUDE: roll, pitch, yaw (rad), body rates (rad/s)."""
    return mavlink2.MAVLink_attitude_message(s.time_boot_ms, s.roll_rad, s.pitch_rad, s.yaw_rad,
                                             s.p_rad_s, s.q_rad_s, s.r_rad_s)


def local_position_ned(s: VehicleStatus) -> Any:
    """LOCAL_POSITION_NED: position (m) and velocity (m/s) about the origin, NED."""
    vn, ve, vd = s.velocity_ned_m_s
    return mavlink2.MAVLink_local_position_ned_message(s.time_boot_ms, s.north_m, s.east_m,
                                                       s.depth_m, vn, ve, vd)


def global_position_int(s: VehicleStatus) -> Any:
    """GLOBAL_POSITION_INT: lat/lon (1e7 deg), alt = relative_alt = −depth (mm), cm/s, cdeg."""
    vn, ve, vd = s.velocity_ned_m_s
    alt_mm = int(round(-s.depth_m * 1000))
    hdg = int(round(math.degrees(s.yaw_rad) * 100)) % 36000
    return mavlink2.MAVLink_global_position_int_message(
        s.time_boot_ms, int(round(s.lat_deg * 1e7)), int(round(s.lon_deg * 1e7)), alt_mm, alt_mm,
        _i16(vn * 100), _i16(ve * 100), _i16(vd * 100), hdg)


def vfr_hud(s: VehicleStatus) -> Any:
    """VFR_HUD: speed over ground (m/s), heading (deg), throttle (%), alt = −depth, climb (m/s)."""
    vn, ve, vd = s.velocity_ned_m_s
    speed = math.hypot(vn, ve)
    heading = int(round(math.degrees(s.yaw_rad))) % 360
    return mavlink2.MAVLink_vfr_hud_message(speed, speed, heading, s.throttle_pct, -s.depth_m, -vd)


def sys_status(s: VehicleStatus) -> Any:
    """SYS_STATUS: sensor bits (present, enabled, healthy), load, battery, and the links' errors
    since start (:class:`LinkErrors`; every count saturates at 65535):

    ``drop_rate_comm`` the share of received packets refused (c%: 10000 is all), ``errors_comm``
    every refused packet, ``errors_count1`` bad data, ``errors_count2`` signature refusals,
    ``errors_count3`` unknown message ids, ``errors_count4`` our packets dropped on send.
    """
    voltage_mv = 0xFFFF if math.isnan(s.battery_voltage_v) else int(s.battery_voltage_v * 1000)
    current_ca = -1 if math.isnan(s.battery_current_a) else _i16(s.battery_current_a * 100)
    links = s.links
    heard = links.refused + links.received
    drop_rate = round(10000 * links.refused / heard) if heard else 0
    return mavlink2.MAVLink_sys_status_message(
        SENSORS_PRESENT, SENSORS_PRESENT, s.sensors_healthy & SENSORS_PRESENT,
        min(1000, int(s.load_pct * 10)), min(voltage_mv, 0xFFFF), current_ca,
        s.battery_remaining_pct, drop_rate, _u16(links.refused), _u16(links.bad),
        _u16(links.signature), _u16(links.unknown), _u16(links.send_drops))


def servo_output_raw(s: VehicleStatus) -> Any:
    """SERVO_OUTPUT_RAW: each thruster's output as PWM µs (0 for channels without one)."""
    pwm = [pwm_for_command(c) for c in s.esc_commands[:16]]
    pwm += [0] * (16 - len(pwm))
    return mavlink2.MAVLink_servo_output_raw_message(int(s.time_boot_s * 1e6) & 0xFFFFFFFF, 0,
                                                     *pwm)


def esc_telemetry(s: VehicleStatus) -> list[Any]:
    """ESC_TELEMETRY_1_TO_4 / 5_TO_8 (/ 9_TO_12): rpm, cA, cV, °C, error count per thruster."""
    builders = (mavlink2.MAVLink_esc_telemetry_1_to_4_message,
                mavlink2.MAVLink_esc_telemetry_5_to_8_message,
                mavlink2.MAVLink_esc_telemetry_9_to_12_message)
    out = []
    for block, build in enumerate(builders):
        escs = list(s.escs[block * 4:block * 4 + 4])
        if not escs:
            break
        escs += [None] * (4 - len(escs))
        out.append(build(
            [_u8(e.temperature_c) if e else 0 for e in escs],
            [_u16(e.voltage_v * 100) if e else 0 for e in escs],
            [_u16(e.current_a * 100) if e else 0 for e in escs],
            [0] * 4,
            [_u16(abs(e.rpm)) if e else 0 for e in escs],
            [min(e.error_count, 0xFFFF) if e else 0 for e in escs]))
    return out


def mission_current(s: VehicleStatus) -> Any:
    """MISSION_CURRENT: the item being run, the mission's size and state."""
    total = None if s.mission_state == mavlink2.MISSION_STATE_NO_MISSION else s.mission_total
    return mission_current_message(s.mission_seq, total, s.mission_state)


def nav_controller_output(s: VehicleStatus) -> Any:
    """NAV_CONTROLLER_OUTPUT: desired attitude (deg), bearing to the target (deg), distance (m),
    depth error (m), cross-track error (m)."""
    bearing = int(round(s.target_bearing_deg or 0.0))
    return mavlink2.MAVLink_nav_controller_output_message(
        s.nav_roll_deg, s.nav_pitch_deg, int(round(s.nav_bearing_deg)), bearing,
        min(int(s.wp_distance_m or 0), 0xFFFF), s.depth_error_m, 0.0, s.xtrack_error_m or 0.0)


def ekf_status_report(s: VehicleStatus) -> Any:
    """EKF_STATUS_REPORT: the estimator's health as flags and variances (as EKF3 reports them)."""
    flags = 0
    if s.heading_ok:
        flags |= mavlink2.EKF_ATTITUDE
    if s.velocity_ok:
        flags |= mavlink2.EKF_VELOCITY_HORIZ | mavlink2.EKF_VELOCITY_VERT
    if s.position_ok:
        flags |= mavlink2.EKF_POS_HORIZ_REL | mavlink2.EKF_POS_HORIZ_ABS
    if s.depth_ok:
        flags |= mavlink2.EKF_POS_VERT_ABS
    return mavlink2.MAVLink_ekf_status_report_message(
        flags, _variance(s.velocity_sigma_m_s), _variance(s.position_sigma_m),
        _variance(s.depth_sigma_m), _variance(s.heading_sigma_rad), 0.0)


def distance_sensor(s: VehicleStatus) -> list[Any]:
    """DISTANCE_SENSOR as ArduSub forwards its rangefinder: the latest reading (cm) with the
    span it is judged by, the sender's type, id and orientation, its signal quality (0:
    unknown); none before a reading came."""
    r = s.rangefinder
    if r is None:
        return []
    low, high = s.rangefinder_span_m
    return [mavlink2.MAVLink_distance_sensor_message(
        s.time_boot_ms, _u16(100.0 * low), _u16(100.0 * high), _u16(100.0 * r.distance_m),
        r.sensor_type, r.sensor_id, r.orientation, 0, signal_quality=r.quality_pct or 0)]


def battery_status(s: VehicleStatus) -> Any:
    """BATTERY_STATUS: pack voltage (first cell field, mV), current (cA), consumed (mAh), %."""
    voltages = [0xFFFF] * 10
    if not math.isnan(s.battery_voltage_v):
        voltages[0] = min(int(s.battery_voltage_v * 1000), 0xFFFE)
    current = -1 if math.isnan(s.battery_current_a) else _i16(s.battery_current_a * 100)
    consumed = -1 if math.isnan(s.battery_consumed_mah) else int(s.battery_consumed_mah)
    return mavlink2.MAVLink_battery_status_message(
        0, mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LION, 0x7FFF, voltages,
        current, consumed, -1, s.battery_remaining_pct)


def allocation_values(s: VehicleStatus) -> list[Any]:
    """NAMED_VALUE_FLOAT for the allocation state no standard message carries: ``ALLOC_LAM`` (the
    share λ of the demand met), ``ALLOC_SAT`` (thrusters at a limit), ``ALLOC_LOST`` (DOFs lost),
    and any ``extra`` values of the snapshot (names ≤ 10 characters)."""
    values = {"ALLOC_LAM": s.allocation_scale, "ALLOC_SAT": float(s.saturated_count),
              "ALLOC_LOST": float(s.lost_dof_count), **s.extra}
    return [mavlink2.MAVLink_named_value_float_message(s.time_boot_ms, name[:10].encode(), value)
            for name, value in values.items()]


def _variance(sigma: float) -> float:
    """EKF_STATUS_REPORT's normalised innovation-like figure: here σ, capped (∞ → 10)."""
    return 10.0 if not math.isfinite(sigma) else min(float(sigma), 10.0)


def _i16(value: float) -> int:
    return max(-32768, min(32767, int(round(value))))


def _u16(value: float) -> int:
    return max(0, min(0xFFFF, int(round(value))))


def _u8(value: float) -> int:
    return max(0, min(0xFF, int(round(value))))

