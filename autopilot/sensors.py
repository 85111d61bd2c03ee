"""The sensor link in: MAVLink messages → typed measurements (SI units, body frame FRD / NED).

Imports ``hal`` (pymavlink through ``hal.mavlink``, water physics from ``hal.frames``),
``mission.geodesy`` (lat/lon → local NED, pymap3d on WGS-84) and ``autopilot.params``; never
``sim_bridge`` (the simulator is one sender among others: a companion computer with a DVL and
an underwater GPS sends the same messages).

=================== ===================== ===================================================
message             measurement           what is taken
=================== ===================== ===================================================
HIL_SENSOR          :class:`ImuMeasurement` specific force (m/s², body), gyro (rad/s, body);
                                          mag (gauss, body), depth from ``abs_pressure``
                                          (hPa) and temperature (°C) only when their
                                          ``fields_updated`` bits say they are fresh
VISION_POSITION_DELTA :class:`DvlMeasurement` velocity = ``position_delta`` / dt (body),
                                          dt = ``time_delta_usec``, confidence % → 0..1
DISTANCE_SENSOR     :class:`RangeMeasurement` current/min/max_distance (cm → m), orientation
                                          (MAV_SENSOR_ORIENTATION, 25 down), signal_quality
                                          (% ; 0 → None, unknown)
GPS_INPUT           :class:`UsblMeasurement` lat/lon → north/east about the origin
                                          (``mission.geodesy``), depth = −alt unless ignored,
                                          ``horiz_accuracy`` (0 = not given)
BATTERY_STATUS      :class:`BatteryMeasurement` voltage (sum of the modules), current, mAh,
                                          remaining % (None where the sender says unknown)
NAMED_VALUE_FLOAT   :class:`LeakMeasurement` name ``LEAK``: value ≥ 0.5 is wet
=================== ===================== ===================================================

Times are seconds on the sender's clock (``time_usec``; ``time_boot_ms`` for NAMED_VALUE_FLOAT and
DISTANCE_SENSOR;
BATTERY_STATUS carries no time and takes the latest HIL_SENSOR's). In lockstep that is the
simulated time the loop runs on.

Bad input changes nothing: a message with a non-finite or out-of-range field that the
measurement needs yields no measurement, and the link counts it under the message's type. A
HIL_SENSOR whose optional parts (mag, pressure, temperature) are bad still yields its IMU part,
with the bad part None and counted under ``HIL_SENSOR.mag`` / ``.pressure`` / ``.temperature``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from autopilot.params import ParamDef
from hal.frames import (
    GRAVITY_M_S2,
    SEAWATER_DENSITY_KG_M3,
    STANDARD_ATMOSPHERE_HPA,
    depth_from_pressure_m,
)
from hal.mavlink import open_connection
from mission.geodesy import GeodeticOrigin, local_ned

DEFAULT_SENSOR_LINK = "udpin:127.0.0.1:14560"
"""Where the autopilot listens for the simulator's (or a companion's) sensor messages."""

FRESH_WATER_REFERENCE_KG_M3 = 1000.0
"""``BARO_SPEC_GRAV`` is the water's density relative to this (kg/m³)."""

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("BARO_SPEC_GRAV", 1.025, 0.98, 1.05, "",
             "Specific gravity of the water for depth from pressure (1.0 fresh, 1.025 sea): "
             "density = value x 1000 kg/m3"),
    ParamDef("BARO1_GND_PRESS", STANDARD_ATMOSPHERE_HPA * 100.0, 80000.0, 110000.0, "Pa",
             "Absolute pressure at the surface (depth 0)"),
)

# HIL_SENSOR fields_updated bits (MAVLink HIL_SENSOR_UPDATED_FLAGS)
_FIELDS_ACCEL = 0x7
_FIELDS_GYRO = 0x38
_FIELDS_MAG = 0x1C0
_FIELDS_ABS_PRESSURE = 0x200
_FIELDS_TEMPERATURE = 0x1000
# GPS_INPUT ignore_flags (GPS_INPUT_IGNORE_FLAGS)
_GPS_IGNORE_ALT = 1
_GPS_IGNORE_HORIZONTAL_ACCURACY = 64
_GPS_FIX_3D = 3
_UINT16_UNUSED = 65535
_ACCEL_LIMIT_M_S2 = 16.0 * GRAVITY_M_S2
"""Beyond ±16 g a MEMS accelerometer has saturated: the sample says nothing."""
_GYRO_LIMIT_RAD_S = math.radians(2000.0)
_MAG_LIMIT_GAUSS = 8.0
_DVL_DT_MAX_S = 10.0


@dataclass(frozen=True)
class SensorsConfig:
    """How raw sensor values become measurements: water density and surface pressure."""

    water_density_kg_m3: float = SEAWATER_DENSITY_KG_M3
    surface_pressure_hpa: float = STANDARD_ATMOSPHERE_HPA

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> SensorsConfig:
        """From parameter values (missing names take their defaults; see :data:`PARAMETERS`)."""
        v = {p.name: float(values.get(p.name, p.default)) for p in PARAMETERS}
        return cls(water_density_kg_m3=v["BARO_SPEC_GRAV"] * FRESH_WATER_REFERENCE_KG_M3,
                   surface_pressure_hpa=v["BARO1_GND_PRESS"] / 100.0)


@dataclass(frozen=True)
class ImuMeasurement:
    """IMU at ``time_s``: specific force (m/s², body FRD; [0, 0, −9.81] level at rest), gyro
    (rad/s, body), and the parts the message said were fresh: mag (gauss, body), depth (m,
    positive down, from absolute pressure), temperature (°C)."""

    time_s: float
    accel_m_s2: tuple[float, float, float]
    gyro_rad_s: tuple[float, float, float]
    mag_gauss: tuple[float, float, float] | None
    depth_m: float | None
    temperature_c: float | None


@dataclass(frozen=True)
class DvlMeasurement:
    """DVL velocity over ground (m/s, body FRD) averaged over the ``dt_s`` before ``time_s``;
    ``confidence`` 0..1 (0: bottom lock lost, the velocity means nothing)."""

    time_s: float
    velocity_m_s: tuple[float, float, float]
    dt_s: float
    confidence: float


@dataclass(frozen=True)
class RangeMeasurement:
    """A rangefinder's reading at ``time_s``: ``distance_m`` along its ``orientation``
    (MAV_SENSOR_ORIENTATION; 25 is down), the span it gave (m), ``sensor_id``, ``sensor_type``
    (MAV_DISTANCE_SENSOR) and its signal quality (%, 1 invalid … 100 perfect; None when the
    sender gave none)."""

    time_s: float
    distance_m: float
    min_distance_m: float
    max_distance_m: float
    orientation: int
    sensor_id: int
    sensor_type: int
    quality_pct: int | None


@dataclass(frozen=True)
class UsblMeasurement:
    """Acoustic position fix stamped ``time_s`` (when it was sent; the fix itself is older by
    the sensor's latency): north/east (m, NED about the origin), depth (m, None if not given),
    horizontal accuracy (m, 1σ; 0 when the sender gave none)."""

    time_s: float
    north_m: float
    east_m: float
    depth_m: float | None
    horizontal_accuracy_m: float


@dataclass(frozen=True)
class BatteryMeasurement:
    """Supply at ``time_s``: voltage (V), current (A), charge used (mAh), charge left (%); None
    where the sender says it does not know (a tether supply has no remaining %)."""

    time_s: float
    voltage_v: float
    current_a: float | None
    consumed_mah: float | None
    remaining_pct: float | None


@dataclass(frozen=True)
class LeakMeasurement:
    """The leak detector at ``time_s``: ``wet`` once water is in a housing."""

    time_s: float
    wet: bool


Measurement = (ImuMeasurement | DvlMeasurement | RangeMeasurement | UsblMeasurement
               | BatteryMeasurement | LeakMeasurement)

SENSOR_MESSAGES = ("HIL_SENSOR", "VISION_POSITION_DELTA", "DISTANCE_SENSOR", "GPS_INPUT",
                   "BATTERY_STATUS", "NAMED_VALUE_FLOAT")
"""The MAVLink message types this module turns into measurements."""


class SensorReceiverError(RuntimeError):
    """The sensor link cannot be opened (bad URL, address in use)."""


class _Reject(Exception):
    """A message (or part of one) that yields no measurement; ``kind`` is where it is counted."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind


def _finite(kind: str, name: str, *values: float) -> None:
    for value in values:
        if not math.isfinite(value):
            raise _Reject(kind, f"{kind}.{name} is {value!r}")


def _triple(kind: str, name: str, values: tuple[float, float, float],
            limit: float) -> tuple[float, float, float]:
    _finite(kind, name, *values)
    if max(abs(v) for v in values) > limit:
        raise _Reject(kind, f"{kind}.{name} {values} is beyond ±{limit:g}")
    return values


def parse_sensor_message(msg: Any, origin: GeodeticOrigin, config: SensorsConfig, now_s: float,
                         rejects: dict[str, int] | None = None) -> Measurement | None:
    """The measurement a MAVLink message carries, or None (not a sensor message, or rejected).

    ``now_s`` stamps messages that carry no time (BATTERY_STATUS). Each rejection (whole message
    or an optional part of a HIL_SENSOR) adds one to ``rejects[kind]`` when ``rejects`` is given.
    """
    kind = msg.get_type()
    try:
        if kind == "HIL_SENSOR":
            return _imu(msg, config, rejects)
        if kind == "VISION_POSITION_DELTA":
            return _dvl(msg)
        if kind == "DISTANCE_SENSOR":
            return _range(msg)
        if kind == "GPS_INPUT":
            return _usbl(msg, origin)
        if kind == "BATTERY_STATUS":
            return _battery(msg, now_s)
        if kind == "NAMED_VALUE_FLOAT":
            return _leak(msg)
    except _Reject as reject:
        if rejects is not None:
            rejects[reject.kind] = rejects.get(reject.kind, 0) + 1
    return None


def _imu(msg: Any, config: SensorsConfig, rejects: dict[str, int] | None) -> ImuMeasurement:
    kind = "HIL_SENSOR"
    fields = int(msg.fields_updated)
    if fields & (_FIELDS_ACCEL | _FIELDS_GYRO) != _FIELDS_ACCEL | _FIELDS_GYRO:
        raise _Reject(kind, f"{kind}.fields_updated {fields:#x} lacks accel or gyro")
    accel = _triple(kind, "acc", (msg.xacc, msg.yacc, msg.zacc), _ACCEL_LIMIT_M_S2)
    gyro = _triple(kind, "gyro", (msg.xgyro, msg.ygyro, msg.zgyro), _GYRO_LIMIT_RAD_S)
    mag = depth = temperature = None
    try:
        if fields & _FIELDS_MAG == _FIELDS_MAG:
            mag = _triple(kind + ".mag", "mag", (msg.xmag, msg.ymag, msg.zmag), _MAG_LIMIT_GAUSS)
            if not any(mag):
                raise _Reject(kind + ".mag", f"{kind}.mag is zero")
    except _Reject as reject:
        _count(rejects, reject.kind)
        mag = None
    if fields & _FIELDS_ABS_PRESSURE:
        pressure = msg.abs_pressure
        if math.isfinite(pressure) and pressure > 0.0:
            depth = depth_from_pressure_m(pressure, density_kg_m3=config.water_density_kg_m3,
                                          surface_hpa=config.surface_pressure_hpa)
        else:
            _count(rejects, kind + ".pressure")
    if fields & _FIELDS_TEMPERATURE:
        if math.isfinite(msg.temperature) and -5.0 <= msg.temperature <= 100.0:
            temperature = float(msg.temperature)
        else:
            _count(rejects, kind + ".temperature")
    return ImuMeasurement(msg.time_usec / 1e6, accel, gyro, mag, depth, temperature)


def _count(rejects: dict[str, int] | None, kind: str) -> None:
    if rejects is not None:
        rejects[kind] = rejects.get(kind, 0) + 1


def _dvl(msg: Any) -> DvlMeasurement:
    kind = "VISION_POSITION_DELTA"
    delta = tuple(msg.position_delta)
    _finite(kind, "position_delta", *delta)
    _finite(kind, "confidence", msg.confidence)
    dt_s = msg.time_delta_usec / 1e6
    if not 0.0 < dt_s <= _DVL_DT_MAX_S:
        raise _Reject(kind, f"{kind}.time_delta_usec {msg.time_delta_usec} is not in "
                            f"(0, {_DVL_DT_MAX_S:g} s]")
    if not 0.0 <= msg.confidence <= 100.0:
        raise _Reject(kind, f"{kind}.confidence {msg.confidence} is not in 0..100 %")
    return DvlMeasurement(msg.time_usec / 1e6, (delta[0] / dt_s, delta[1] / dt_s,
                                                 delta[2] / dt_s), dt_s, msg.confidence / 100.0)


def _range(msg: Any) -> RangeMeasurement:
    kind = "DISTANCE_SENSOR"
    if msg.min_distance > msg.max_distance:
        raise _Reject(kind, f"{kind}: min_distance {msg.min_distance} cm is above max_distance "
                            f"{msg.max_distance} cm")
    quality = int(getattr(msg, "signal_quality", 0))
    if quality > 100:
        raise _Reject(kind, f"{kind}.signal_quality {quality} is not in 0..100 %")
    return RangeMeasurement(msg.time_boot_ms / 1e3, msg.current_distance / 100.0,
                            msg.min_distance / 100.0, msg.max_distance / 100.0,
                            int(msg.orientation), int(msg.id), int(msg.type), quality or None)


def _usbl(msg: Any, origin: GeodeticOrigin) -> UsblMeasurement:
    kind = "GPS_INPUT"
    if msg.fix_type < _GPS_FIX_3D:
        raise _Reject(kind, f"{kind}.fix_type {msg.fix_type}: no 3D fix")
    lat_deg, lon_deg = msg.lat * 1e-7, msg.lon * 1e-7
    if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
        raise _Reject(kind, f"{kind}: ({lat_deg}, {lon_deg}) is not a latitude and longitude")
    depth = None
    if not msg.ignore_flags & _GPS_IGNORE_ALT:
        _finite(kind, "alt", msg.alt)
        depth = -float(msg.alt)
    accuracy = 0.0
    if not msg.ignore_flags & _GPS_IGNORE_HORIZONTAL_ACCURACY:
        _finite(kind, "horiz_accuracy", msg.horiz_accuracy)
        if msg.horiz_accuracy < 0.0:
            raise _Reject(kind, f"{kind}.horiz_accuracy {msg.horiz_accuracy} is negative")
        accuracy = float(msg.horiz_accuracy)
    north, east, _ = local_ned(lat_deg, lon_deg, 0.0, origin)
    return UsblMeasurement(msg.time_usec / 1e6, north, east, depth, accuracy)


def _battery(msg: Any, now_s: float) -> BatteryMeasurement:
    kind = "BATTERY_STATUS"
    cells = [v for v in msg.voltages if v != _UINT16_UNUSED]
    cells += [v for v in getattr(msg, "voltages_ext", ()) or () if v not in (0, _UINT16_UNUSED)]
    if not cells:
        raise _Reject(kind, f"{kind}.voltages: none given")
    current = None if msg.current_battery == -1 else msg.current_battery / 100.0
    consumed = None if msg.current_consumed == -1 else float(msg.current_consumed)
    remaining = None if msg.battery_remaining == -1 else float(msg.battery_remaining)
    if remaining is not None and not 0.0 <= remaining <= 100.0:
        raise _Reject(kind, f"{kind}.battery_remaining {remaining} is not in 0..100 %")
    return BatteryMeasurement(now_s, sum(cells) / 1000.0, current, consumed, remaining)


def _leak(msg: Any) -> LeakMeasurement | None:
    name = msg.name.decode() if isinstance(msg.name, bytes) else str(msg.name)
    if name.rstrip("\x00") != "LEAK":
        return None
    _finite("NAMED_VALUE_FLOAT", "value", msg.value)
    return LeakMeasurement(msg.time_boot_ms / 1e3, msg.value >= 0.5)


@dataclass
class LinkCounters:
    """What a :class:`SensorReceiver` received: messages (all, by type), measurements produced,
    rejects per kind (see the module docstring), MAVLink bytes it could not decode."""

    messages: int = 0
    by_type: dict[str, int] = field(default_factory=dict)
    measurements: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    bad_data: int = 0


class SensorReceiver:
    """The autopilot's end of the sensor link: a pymavlink connection (default
    :data:`DEFAULT_SENSOR_LINK`) turned into measurements about ``origin``.

    :meth:`poll` takes what has arrived without waiting; :meth:`wait_for_frame` waits for the
    next HIL_SENSOR (lockstep: one loop iteration per sensor frame). :attr:`frame_time_s` is the
    time of the last HIL_SENSOR seen (rejected or not), so the loop can answer a frame whose IMU
    part was refused.
    """

    def __init__(self, url: str = DEFAULT_SENSOR_LINK, origin_lat_deg: float = 0.0,
                 origin_lon_deg: float = 0.0, *, config: SensorsConfig | None = None) -> None:
        self.origin = GeodeticOrigin(origin_lat_deg, origin_lon_deg)
        self.config = config or SensorsConfig()
        try:
            self.connection = open_connection(url, dialect="ardupilotmega")
        except (OSError, ValueError, OverflowError) as exc:
            raise SensorReceiverError(f"sensor link {url!r}: {exc}") from exc
        self.url = url
        self.frame_time_s: float | None = None
        self._counters = LinkCounters()
        self._pending: list[Measurement] = []

    def _take(self, msg: Any, out: list[Measurement]) -> bool:
        """Parse one received message into ``out``; True if it was a HIL_SENSOR."""
        c = self._counters
        kind = msg.get_type()
        if kind == "BAD_DATA":
            c.bad_data += 1
            return False
        c.messages += 1
        c.by_type[kind] = c.by_type.get(kind, 0) + 1
        is_frame = kind == "HIL_SENSOR"
        if is_frame:
            self.frame_time_s = msg.time_usec / 1e6
        measurement = parse_sensor_message(msg, self.origin, self.config,
                                           self.frame_time_s or 0.0, c.rejected)
        if measurement is not None:
            c.measurements += 1
            out.append(measurement)
        return bool(is_frame)

    def poll(self, max_messages: int = 1000) -> list[Measurement]:
        """Measurements from everything that has arrived (never waits)."""
        out, self._pending = self._pending, []
        recv = self.connection.recv_msg
        for _ in range(max_messages):
            msg = recv()
            if msg is None:
                break
            self._take(msg, out)
        return out

    def wait_for_frame(self, timeout_s: float) -> list[Measurement]:
        """Measurements up to and including the next HIL_SENSOR; [] if none came within
        ``timeout_s`` of wall-clock time (an I/O timeout, not a loop timer). What arrived
        before a timeout is kept for the next call, so nothing is lost."""
        out = self._pending
        deadline = time.monotonic() + timeout_s
        connection = self.connection
        while True:
            msg = connection.recv_msg()
            if msg is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    self.frame_time_s = None
                    return []
                connection.select(remaining)
                continue
            if self._take(msg, out):
                self._pending = []
                return out

    def counters(self) -> LinkCounters:
        """A copy of the counters."""
        c = self._counters
        return LinkCounters(c.messages, dict(c.by_type), c.measurements, dict(c.rejected),
                            c.bad_data)

    def close(self) -> None:
        """Close the connection."""
        self.connection.close()
