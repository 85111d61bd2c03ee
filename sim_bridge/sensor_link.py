"""The MAVLink sensor link: sensor samples out to the autopilot, as a companion computer sends them.

Imports ``hal`` (pymavlink through ``hal.mavlink``, rotations and quaternions from
``hal.frames``, latitude/longitude from ``hal.geodesy``, Periodic) and ``sim_bridge.sensors``
(the sample types); never
``autopilot``.

MAVLink 2, ardupilotmega dialect, from system 1 component 191 (MAV_COMP_ID_ONBOARD_COMPUTER,
a companion computer on the vehicle). The URL is pymavlink's (default
``udpout:127.0.0.1:14560``; the autopilot listens on ``udpin:127.0.0.1:14560``). Every message
carries simulated time in ``time_usec`` (``time_boot_ms`` for NAMED_VALUE_FLOAT). With the
simulator and the autopilot in one process the URL is ``memory:NAME`` (``hal.mavlink_memory``).

==================== ===================== ================================================
sample               message               fields
==================== ===================== ================================================
ImuSample            HIL_SENSOR            acc m/s², gyro rad/s, mag gauss, abs_pressure
                                           hPa, pressure_alt = −depth m, temperature °C,
                                           fields_updated bits; diff_pressure 0, id 0
DvlSample            VISION_POSITION_DELTA position_delta m and angle_delta rad (body
                                           frame), time_delta_usec, confidence % (0: no
                                           bottom lock, the deltas are zero and invalid)
RangeSample          DISTANCE_SENSOR       min/max/current_distance cm, type ultrasound,
                                           id 0, orientation PITCH_270 (down), covariance
                                           unknown, signal_quality % (1: invalid)
UsblFix              GPS_INPUT             fix_type 3, lat/lon degE7, alt = −depth m,
                                           horiz/vert_accuracy m; velocities and speed
                                           accuracy flagged ignored (a USBL has none)
BatterySample        BATTERY_STATUS        bus voltage as equal series modules of ≤ 65.5 V
                                           (a cell entry is uint16 mV), current cA,
                                           consumed mAh, remaining % (−1: tether supply)
LeakSample           NAMED_VALUE_FLOAT     name ``LEAK``, 1.0 wet / 0.0 dry (no standard
                                           MAVLink message carries a leak detector)
==================== ===================== ================================================

:class:`StateLink` sends the true state as HIL_STATE_QUATERNION (to a ground station, for a
truth overlay; ``--gcs-truth URL``): attitude quaternion from ZYX Euler, body rates, position as
lat/lon about the origin, altitude = −depth (mm), NED velocity over ground (cm/s), true specific
force (mG).
"""

from __future__ import annotations

import math
import socket
from collections.abc import Iterable, Sequence

from hal.frames import GRAVITY_M_S2, quaternion_from_euler, rotation_ned_from_body
from hal.geodesy import GeodeticOrigin, geodetic
from hal.mavlink import is_network_url, mavutil, open_connection
from hal.mavlink_memory import is_memory_url
from hal.timing import Periodic
from sim_bridge.sensors import (
    BatterySample,
    DvlSample,
    ImuSample,
    LeakSample,
    RangeSample,
    Sample,
    UsblFix,
)

DEFAULT_SENSOR_LINK = "udpout:127.0.0.1:14560"
COMPANION_COMPONENT_ID = 191
_GPS_IGNORE = 8 | 16 | 32  # GPS_INPUT_IGNORE_FLAG_VEL_HORIZ | VEL_VERT | SPEED_ACCURACY
_UINT16_MAX = 65535
_UINT8_UNKNOWN = 255  # DISTANCE_SENSOR covariance: unknown
_MODULE_MAX_MV = 65534


class SensorSenderError(RuntimeError):
    """The sensor link cannot be opened (bad URL, address in use) or is not MAVLink 2."""


def battery_module_voltages_mv(voltage_v: float) -> list[int]:
    """BATTERY_STATUS ``voltages``: ``voltage_v`` split into equal modules of ≤ 65.534 V (mV)."""
    total_mv = max(0.0, voltage_v * 1000.0)
    modules = max(1, math.ceil(total_mv / _MODULE_MAX_MV))
    if modules > 10:
        raise ValueError(f"battery voltage {voltage_v} V does not fit BATTERY_STATUS voltages")
    return [round(total_mv / modules)] * modules + [_UINT16_MAX] * (10 - modules)


_URL_FORMS = ("udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT or tcpin:HOST:PORT (pymavlink "
              "URLs), or memory:NAME (in-memory, one process)")


def _open(url: str, source_system: int, source_component: int) -> mavutil.mavfile:
    """Open ``url`` and check that a first send can reach its destination (pymavlink's UDP
    sender drops send errors silently, so an unusable address is refused here)."""
    if not url.strip():
        raise SensorSenderError(f"MAVLink link: the URL is empty; expected {_URL_FORMS}")
    if not (is_network_url(url) or is_memory_url(url)):
        raise SensorSenderError(f"MAVLink link {url!r}: not a network URL; expected {_URL_FORMS}")
    try:
        connection = open_connection(
            url, source_system=source_system, source_component=source_component,
            dialect="ardupilotmega")
    except (OSError, ValueError, OverflowError) as exc:
        raise SensorSenderError(f"MAVLink link {url!r}: {exc}; expected {_URL_FORMS}") from exc
    if connection.WIRE_PROTOCOL_VERSION != "2.0":
        connection.close()
        raise SensorSenderError("MAVLink link: pymavlink was imported for MAVLink 1; set "
                              "MAVLINK20=1 before anything imports pymavlink.mavutil")
    destination = getattr(connection, "destination_addr", None)
    if isinstance(connection, mavutil.mavudp) and destination is not None:
        host, port = destination
        problem = None
        if not 1 <= port <= 65535:
            problem = f"port {port} is not 1..65535"
        else:
            try:
                socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
            except OSError as exc:
                problem = f"host {host!r} does not resolve ({exc.strerror or exc})"
        if problem is not None:
            connection.close()
            raise SensorSenderError(f"MAVLink link {url!r}: {problem}; expected {_URL_FORMS}")
    return connection


class SensorSender:
    """The simulator's end of the sensor link: a MAVLink 2 connection that sends the sensor
    samples (see the module docstring's table)."""

    def __init__(self, url: str = DEFAULT_SENSOR_LINK, *, source_system: int = 1,
                 source_component: int = COMPANION_COMPONENT_ID) -> None:
        self.connection = _open(url, source_system, source_component)
        self.url = url
        self.mav = self.connection.mav
        self.sent = 0

    def send(self, samples: Iterable[Sample]) -> None:
        """Send one message per sample."""
        mav = self.mav
        for s in samples:
            if type(s) is ImuSample:
                a, g, m = s.accel_m_s2, s.gyro_rad_s, s.mag_gauss
                mav.hil_sensor_send(s.time_us, a[0], a[1], a[2], g[0], g[1], g[2], m[0], m[1],
                                    m[2], s.abs_pressure_hpa, 0.0, s.pressure_alt_m,
                                    s.temperature_c, s.fields_updated, 0)
            elif type(s) is DvlSample:
                mav.vision_position_delta_send(s.time_us, s.time_delta_us, s.angle_delta_rad,
                                               s.position_delta_m, s.confidence_pct)
            elif type(s) is RangeSample:
                mav.distance_sensor_send(
                    s.time_us // 1000, round(100.0 * s.min_distance_m),
                    round(100.0 * s.max_distance_m), round(100.0 * s.distance_m),
                    mavutil.mavlink.MAV_DISTANCE_SENSOR_ULTRASOUND, 0,
                    mavutil.mavlink.MAV_SENSOR_ROTATION_PITCH_270, _UINT8_UNKNOWN,
                    signal_quality=s.quality_pct)
            elif type(s) is UsblFix:
                mav.gps_input_send(s.time_us, 0, _GPS_IGNORE, s.gps_week_ms, s.gps_week, 3,
                                   round(s.lat_deg * 1e7), round(s.lon_deg * 1e7), s.alt_m,
                                   1.0, 1.0, 0.0, 0.0, 0.0, 0.0, s.horiz_accuracy_m,
                                   s.vert_accuracy_m, 10)
            elif type(s) is BatterySample:
                mav.battery_status_send(0, 1, 3, 32767, battery_module_voltages_mv(s.voltage_v),
                                        max(-32768, min(32767, round(s.current_a * 100.0))),
                                        round(s.consumed_mah), -1,
                                        round(s.remaining_pct) if s.remaining_pct >= 0 else -1)
            elif type(s) is LeakSample:
                mav.named_value_float_send(s.time_us // 1000, b"LEAK", 1.0 if s.wet else 0.0)
            else:
                raise TypeError(f"not a sensor sample: {s!r}")
            self.sent += 1

    def close(self) -> None:
        """Close the connection."""
        self.connection.close()


class StateLink:
    """Sends the true state as HIL_STATE_QUATERNION at ``rate_hz`` of simulated time."""

    def __init__(self, url: str, origin_deg: tuple[float, float], *, rate_hz: float = 10.0,
                 source_system: int = 1, source_component: int = COMPANION_COMPONENT_ID) -> None:
        if not rate_hz > 0.0:
            raise ValueError(f"truth stream rate must be > 0 Hz, got {rate_hz}")
        self.connection = _open(url, source_system, source_component)
        self.origin_deg = origin_deg
        self._origin = GeodeticOrigin(*origin_deg)
        self._tick = Periodic(rate_hz)
        self.sent = 0

    def send(self, time_us: int, state: Sequence[float],
             specific_force_m_s2: Sequence[float]) -> bool:
        """Send the state [η; ν] at ``time_us`` if one is due; True if sent."""
        if not self._tick.due(time_us * 1e-6):
            return False
        x, y, z, phi, theta, psi, u, v, w, p, q, r = state
        velocity_ned = (rotation_ned_from_body(phi, theta, psi) @ (u, v, w)).tolist()
        lat, lon, _ = geodetic(x, y, 0.0, self._origin)
        vn, ve, vd = (max(-32768, min(32767, round(100.0 * c))) for c in velocity_ned)
        acc = [max(-32768, min(32767, round(1000.0 * f / GRAVITY_M_S2)))
               for f in specific_force_m_s2]
        speed = min(65535, round(100.0 * math.hypot(*velocity_ned)))
        self.connection.mav.hil_state_quaternion_send(
            time_us, quaternion_from_euler(phi, theta, psi), p, q, r, round(float(lat) * 1e7),
            round(float(lon) * 1e7), round(-z * 1000.0), vn, ve, vd, speed, speed, *acc)
        self.sent += 1
        return True

    def close(self) -> None:
        """Close the connection."""
        self.connection.close()
