"""Simulated sensors: IMU, magnetometer, pressure (depth), DVL, echo sounder, USBL/underwater GPS,
battery, leak.

Imports numpy, ``hal`` and ``sim_bridge.seabed`` only (no links, no plant): it turns true state
into noisy samples; the MAVLink encoding is ``sim_bridge.sensor_link``'s job. Never imports
``autopilot``.

Every noise stream is seeded (one ``numpy.random.SeedSequence`` child per sensor, so turning one
sensor's options does not change another's noise), and sampled on simulated time only, so a run
is reproducible for a seed. Biases are drawn once per run from N(0, bias_sigma) and exposed
(``SensorSuite.accel_bias_m_s2`` …) so tests can check them.

Frames and units: body frame x forward, y right, z down (FRD); NED earth frame; SI units except
where MAVLink wants others (gauss, hPa), which the names say.

- IMU at the centre of gravity: specific force f = a − g in body (m/s²; at rest level it reads
  [0, 0, −9.81] as ArduPilot expects), a = ν̇₁ + ω × ν₁ from the change of ν over the frame;
  gyro ω (rad/s).
- Magnetometer: the Earth field (NED, gauss; default Gdynia) rotated into body.
- Pressure: p = p_atm + ρ g·depth (hPa, ``hal.frames.pressure_at_depth_hpa``), ρ seawater
  (1025 kg/m³) by default; ``pressure_alt_m`` = −depth. Temperature = water temperature (°C,
  ``hal.frames.WATER_TEMPERATURE_C`` by default, the motors' ambient too).
- DVL (bottom lock): body-frame position delta ∫ν₁dt and angle delta ∫ω dt over the interval,
  with velocity noise σ_v giving σ_v·Δt on the delta; optional random bottom-lock dropouts
  (confidence 0 and zero deltas while lock is lost). Over a seabed (``sim_bridge.seabed``) with
  the description's DVL limits (``hal.vehicle.Dvl``) the lock follows the altitude a = seabed
  depth − depth and the body rate |ω|: lost (confidence 0, zero deltas) below the minimum
  altitude, above the maximum or beyond the rate limit; its quality q falls linearly from 1 to
  :data:`EDGE_QUALITY` over the top fifth of the altitude span and of the rate limit, and the
  report carries confidence 100·q % with velocity noise σ_v / q. Without a seabed the DVL
  holds lock everywhere.
- Echo sounder (Ping-style, on the body z axis; ``hal.vehicle.Rangefinder``), only over a
  seabed: the first echo inside its beam off a locally level bed, so the range is a when the
  tilt α (body z from vertical) is within half the beam β and a / cos(α − β/2) beyond, plus
  N(0, σ); signal quality 100 % falling to 100·:data:`EDGE_QUALITY` % over the top fifth of its
  span; out of its span it reports the limit it passed with quality 1 % (MAVLink's "invalid
  signal").
- USBL / underwater GPS: the true position ``usbl_latency_s`` earlier, plus N(0, σ) per
  horizontal axis, as latitude/longitude about the origin (``hal.geodesy.geodetic``: pymap3d's
  WGS-84 tangent plane, the exact inverse of the ``local_ned`` the autopilot reads it with);
  depth goes in the altitude (−depth).
- Sensor faults (``sim_bridge.sensor_faults``: USBL outages and outliers, DVL outages, lost
  lock and a stuck DVL, a magnetometer step, depth spikes) change the samples last, each while
  it is active; the noise streams are drawn as without them.

The body-to-NED rotation is written out in :meth:`SensorSuite.sample` as scalars (a numpy matrix
costs ≈ 2 µs a frame, a tenth of the in-process simulator's step); a property test pins it to
``hal.frames.rotation_ned_from_body``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from hal.frames import (
    GRAVITY_M_S2,
    SEAWATER_DENSITY_KG_M3,
    STANDARD_ATMOSPHERE_HPA,
    WATER_TEMPERATURE_C,
    pressure_at_depth_hpa,
)
from hal.geodesy import DEFAULT_ORIGIN, GeodeticOrigin, geodetic
from hal.timing import Periodic
from hal.vehicle import Dvl, Rangefinder
from sim_bridge.seabed import Seabed
from sim_bridge.sensor_faults import SensorFault, nonfinite

"""Default origin of the local NED frame (latitude, longitude in degrees)."""


@dataclass(frozen=True)
class SensorConfig:
    """Noise, biases, rates and environment of the simulated sensors (defaults: a work ROV)."""

    accel_noise_m_s2: float = 0.02
    accel_bias_sigma_m_s2: float = 0.03
    gyro_noise_rad_s: float = 0.002
    gyro_bias_sigma_rad_s: float = 0.0005
    mag_noise_gauss: float = 0.002
    mag_rate_hz: float = 100.0
    magnetic_field_ned_gauss: tuple[float, float, float] = (0.172, 0.018, 0.472)
    """Earth field at Gdynia (about 17.3 µT horizontal, 47 µT down, declination +6°)."""
    pressure_noise_hpa: float = 0.2
    pressure_rate_hz: float = 50.0
    atmospheric_pressure_hpa: float = STANDARD_ATMOSPHERE_HPA
    water_density_kg_m3: float = SEAWATER_DENSITY_KG_M3
    water_temperature_c: float = WATER_TEMPERATURE_C
    temperature_noise_c: float = 0.02
    dvl_rate_hz: float = 5.0
    dvl_velocity_noise_m_s: float = 0.01
    dvl_dropout_rate_per_s: float = 0.0
    """Mean number of bottom-lock losses per second (0: never)."""
    dvl_dropout_duration_s: float = 2.0
    rangefinder_rate_hz: float = 10.0
    """Echo sounder reports per second (Ping: about 10)."""
    rangefinder_noise_m: float = 0.01
    """Echo sounder range noise (1σ, m)."""
    usbl_rate_hz: float = 1.0
    usbl_noise_m: float = 0.5
    usbl_depth_noise_m: float = 0.1
    usbl_latency_s: float = 0.5
    origin_lat_deg: float = DEFAULT_ORIGIN.lat_deg
    """The local frame's origin (``hal.geodesy``): latitude, degrees (WGS-84)."""
    origin_lon_deg: float = DEFAULT_ORIGIN.lon_deg
    """The origin's longitude, degrees (WGS-84)."""
    gps_start_week: int = 2400
    gps_start_week_ms: int = 0
    battery_rate_hz: float = 1.0
    leak_rate_hz: float = 1.0
    leak_at_s: float = math.inf
    """Simulated time at which the leak sensor turns wet (inf: never)."""

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if isinstance(value, tuple) or name in ("origin_lat_deg", "origin_lon_deg"):
                continue
            if math.isnan(value) or value < 0.0:
                raise ValueError(f"SensorConfig.{name} must be >= 0, got {value}")
        for name in ("mag_rate_hz", "pressure_rate_hz", "dvl_rate_hz", "rangefinder_rate_hz",
                     "usbl_rate_hz", "battery_rate_hz", "leak_rate_hz", "water_density_kg_m3"):
            if not 0.0 < getattr(self, name) < math.inf:
                raise ValueError(f"SensorConfig.{name} must be > 0 and finite")
        GeodeticOrigin(self.origin_lat_deg, self.origin_lon_deg)  # or GeodesyError, naming which

    @property
    def origin(self) -> GeodeticOrigin:
        """The local frame's origin at the sea surface."""
        return GeodeticOrigin(self.origin_lat_deg, self.origin_lon_deg)


class ImuSample(NamedTuple):
    """One HIL_SENSOR worth: IMU, magnetometer, pressure and temperature at ``time_us``.

    ``fields_updated`` uses HIL_SENSOR's bits (0–2 accel, 3–5 gyro, 6–8 mag, 9 abs pressure,
    11 pressure altitude, 12 temperature).
    """

    time_us: int
    accel_m_s2: tuple[float, float, float]
    gyro_rad_s: tuple[float, float, float]
    mag_gauss: tuple[float, float, float]
    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float
    fields_updated: int


class DvlSample(NamedTuple):
    """A DVL report: body-frame position delta (m) and angle delta (rad) over ``time_delta_us``."""

    time_us: int
    time_delta_us: int
    position_delta_m: tuple[float, float, float]
    angle_delta_rad: tuple[float, float, float]
    confidence_pct: float


class RangeSample(NamedTuple):
    """An echo sounder report (DISTANCE_SENSOR worth): range to the seabed (m, along the body z
    axis), the sensor's span (m) and signal quality (%, 1 = invalid signal, 100 = perfect)."""

    time_us: int
    distance_m: float
    min_distance_m: float
    max_distance_m: float
    quality_pct: int


class UsblFix(NamedTuple):
    """An underwater position fix (GPS_INPUT worth): geodetic position and its accuracy."""

    time_us: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    horiz_accuracy_m: float
    vert_accuracy_m: float
    gps_week: int
    gps_week_ms: int


class BatterySample(NamedTuple):
    """The supply as the vehicle sees it: bus voltage (V), total current (A), charge used (mAh),
    charge left (%, −1 unknown: a tether supply)."""

    time_us: int
    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining_pct: float


class LeakSample(NamedTuple):
    """The leak detector: ``wet`` once water is in the housing."""

    time_us: int
    wet: bool


Sample = ImuSample | DvlSample | RangeSample | UsblFix | BatterySample | LeakSample

BatteryMonitor = Callable[[int], BatterySample]
"""The supply's report at a time (µs): e.g. the simulated thrusters'
``ThrusterBank.battery``."""

EDGE_QUALITY = 0.2
"""A DVL's lock quality and an echo sounder's signal quality at the edge of their span (0…1)."""
INVALID_SIGNAL_PCT = 1
"""DISTANCE_SENSOR's signal quality for a reading that is no echo (MAVLink: 1 invalid)."""

FIELDS_IMU = 0x3F
FIELDS_MAG = 0x1C0
FIELDS_PRESSURE = 0x200 | 0x800 | 0x1000


def _three(values: Sequence[float], first: int) -> tuple[float, float, float]:
    return values[first], values[first + 1], values[first + 2]


class _Normals:
    """Standard normal numbers drawn in blocks from one seeded stream (cheap per call)."""

    def __init__(self, seed: np.random.SeedSequence, width: int, block: int = 2048) -> None:
        self._rng = np.random.default_rng(seed)
        self._width = width
        self._block = block
        self._rows: list[list[float]] = []
        self._next = 0

    def draw(self) -> list[float]:
        """The next ``width`` standard normal numbers."""
        if self._next >= len(self._rows):
            self._rows = self._rng.standard_normal((self._block, self._width)).tolist()
            self._next = 0
        row = self._rows[self._next]
        self._next += 1
        return row

    def uniform(self) -> float:
        """A uniform number in [0, 1) from the same stream."""
        return float(self._rng.random())


def edge_quality(value: float, low: float, high: float) -> float:
    """Quality (0…1) of a reading ``value`` in a sensor's span [``low``, ``high``]: 0 outside,
    1 up to the top fifth, then falling linearly to :data:`EDGE_QUALITY` at ``high``."""
    if not low <= value <= high:
        return 0.0
    knee = high - 0.2 * (high - low)
    if value <= knee:
        return 1.0
    return 1.0 - (1.0 - EDGE_QUALITY) * (value - knee) / (high - knee)


class SensorSuite:
    """All sensors of one vehicle; :meth:`sample` is called once per loop frame.

    ``sample(t_s, state, dt_s, battery)`` takes the true plant state [η; ν] at simulated time
    ``t_s`` (``dt_s`` since the previous call) and the supply's battery monitor (asked for its
    :class:`BatterySample` only when one is due), and returns the samples due now: always one
    :class:`ImuSample`, and a DVL, echo sounder, USBL, battery or leak sample when theirs is due.
    ``seabed`` (None: none), ``dvl`` and ``rangefinder`` (the vehicle description's; None:
    not described) set the bottom lock and the echo sounder (see the module docstring).
    """

    def __init__(self, config: SensorConfig | None = None, seed: int = 0,
                 faults: Sequence[SensorFault] = (), *, seabed: Seabed | None = None,
                 dvl: Dvl | None = None, rangefinder: Rangefinder | None = None) -> None:
        self.config = c = config or SensorConfig()
        self._origin = c.origin
        self.seabed, self.dvl, self.rangefinder = seabed, dvl, rangefinder
        self.faults = tuple(faults)
        """The sensor faults of the run (``sim_bridge.sensor_faults``), applied by time."""
        self._dvl_sent: DvlSample | None = None
        self._nonfinite_counts = {"imu": 0, "dvl": 0, "usbl": 0}
        streams = np.random.SeedSequence(seed).spawn(7)  # the first six as before the sounder
        biases = np.random.default_rng(streams[0])
        self.accel_bias_m_s2 = tuple((biases.standard_normal(3) * c.accel_bias_sigma_m_s2).tolist())
        self.gyro_bias_rad_s = tuple((biases.standard_normal(3) * c.gyro_bias_sigma_rad_s).tolist())
        self._imu_noise = _Normals(streams[1], 11)
        self._dvl_noise = _Normals(streams[2], 3)
        self._dvl_dropouts = _Normals(streams[3], 1)
        self._usbl_noise = _Normals(streams[4], 3)
        self._range_noise = _Normals(streams[6], 1)
        self._range = Periodic(c.rangefinder_rate_hz)
        self._mag = Periodic(c.mag_rate_hz)
        self._pressure = Periodic(c.pressure_rate_hz)
        self._dvl = Periodic(c.dvl_rate_hz, 1.0 / c.dvl_rate_hz)  # a first delta needs an interval
        self._usbl = Periodic(c.usbl_rate_hz)
        self._battery = Periodic(c.battery_rate_hz)
        self._leak = Periodic(c.leak_rate_hz)
        self._last_mag = (0.0, 0.0, 0.0)
        self._last_pressure = (c.atmospheric_pressure_hpa, 0.0, c.water_temperature_c)
        self._prev_nu: Sequence[float] | None = None
        self._dvl_sum = (0.0,) * 6
        self._dvl_last_us = 0
        self._dvl_lock_lost_until_s = -math.inf
        self._usbl_pending: list[tuple[float, float, float, float]] = []
        self.leak_at_s = c.leak_at_s
        """When the leak detector turns wet (s; from the config, changeable at run time)."""
        self.specific_force_m_s2 = (0.0, 0.0, -GRAVITY_M_S2)
        """True specific force (body, m/s²) at the last :meth:`sample`, before noise and bias."""

    def sample(self, t_s: float, state: Sequence[float], dt_s: float,
               battery: BatteryMonitor | None = None) -> list[Sample]:
        """Samples due at ``t_s`` for true state [η; ν]; ``battery(time_us)``: the supply's
        report at that time, asked when the battery's turn comes (None: no supply, no report)."""
        time_us = round(t_s * 1e6)
        prev, self._prev_nu = self._prev_nu, state[6:]
        samples: list[Sample] = [self._imu(t_s, time_us, state, prev, dt_s)]
        if prev is not None:
            self._integrate_dvl(state, prev, dt_s)
        if self._dvl.due(t_s):
            samples.append(self._dvl_sample(t_s, time_us, state))
        if self._range.due(t_s) and self.seabed is not None and self.rangefinder is not None:
            samples.append(self._range_sample(time_us, state, self.seabed, self.rangefinder))
        if self._usbl.due(t_s):
            self._usbl_pending.append((t_s + self.config.usbl_latency_s, state[0], state[1],
                                       state[2]))
        while self._usbl_pending and self._usbl_pending[0][0] <= t_s + 1e-9:
            samples.append(self._usbl_fix(time_us, *self._usbl_pending.pop(0)[1:]))
        if self._battery.due(t_s) and battery is not None:
            samples.append(battery(time_us))
        if self._leak.due(t_s):
            samples.append(LeakSample(time_us, t_s >= self.leak_at_s))
        if self.faults:
            samples = self._faulty(t_s, samples)
        return samples

    def _faulty(self, t_s: float, samples: list[Sample]) -> list[Sample]:
        """``samples`` as the sensor faults active at ``t_s`` make them (see
        ``sim_bridge.sensor_faults``): dropped or changed."""
        active = {(f.sensor, f.mode): f.value for f in self.faults if f.active(t_s)}
        out: list[Sample] = []
        for sample in samples:
            if isinstance(sample, ImuSample):
                sample = self._faulty_imu(sample, active)
                if ("imu", "nonfinite") in active:
                    v = nonfinite((*sample.accel_m_s2, *sample.gyro_rad_s, *sample.mag_gauss,
                                   sample.abs_pressure_hpa, sample.pressure_alt_m,
                                   sample.temperature_c), self._next_nonfinite("imu"))
                    sample = sample._replace(accel_m_s2=_three(v, 0), gyro_rad_s=_three(v, 3),
                                             mag_gauss=_three(v, 6), abs_pressure_hpa=v[9],
                                             pressure_alt_m=v[10], temperature_c=v[11])
            elif isinstance(sample, DvlSample):
                if ("dvl", "outage") in active:
                    continue
                held = self._dvl_sent
                if ("dvl", "stuck") in active and held is not None:
                    sample = sample._replace(position_delta_m=held.position_delta_m,
                                             angle_delta_rad=held.angle_delta_rad,
                                             confidence_pct=held.confidence_pct)
                elif ("dvl", "lost") in active:
                    sample = sample._replace(position_delta_m=(0.0, 0.0, 0.0),
                                             angle_delta_rad=(0.0, 0.0, 0.0), confidence_pct=0.0)
                self._dvl_sent = sample
                if ("dvl", "nonfinite") in active:
                    v = nonfinite((*sample.position_delta_m, *sample.angle_delta_rad,
                                   sample.confidence_pct), self._next_nonfinite("dvl"))
                    sample = sample._replace(position_delta_m=_three(v, 0),
                                             angle_delta_rad=_three(v, 3), confidence_pct=v[6])
            elif isinstance(sample, UsblFix):
                if ("usbl", "outage") in active:
                    continue
                if ("usbl", "outlier") in active:
                    lat, lon, _ = geodetic(active["usbl", "outlier"], 0.0, 0.0,
                                           GeodeticOrigin(sample.lat_deg, sample.lon_deg))
                    sample = sample._replace(lat_deg=lat, lon_deg=lon)
                if ("usbl", "nonfinite") in active:
                    v = nonfinite((sample.alt_m, sample.horiz_accuracy_m,
                                   sample.vert_accuracy_m), self._next_nonfinite("usbl"))
                    sample = sample._replace(alt_m=v[0], horiz_accuracy_m=v[1],
                                             vert_accuracy_m=v[2])
            out.append(sample)
        return out

    def _next_nonfinite(self, sensor: str) -> int:
        k = self._nonfinite_counts[sensor]
        self._nonfinite_counts[sensor] = k + 1
        return k

    def _faulty_imu(self, sample: ImuSample, active: dict[tuple[str, str], float]) -> ImuSample:
        """The magnetometer turned by a ``mag:step``; the pressure raised by a ``depth:spike``."""
        if ("mag", "step") in active and sample.fields_updated & FIELDS_MAG:
            a = math.radians(active["mag", "step"])
            x, y, z = sample.mag_gauss
            sample = sample._replace(mag_gauss=(x * math.cos(a) - y * math.sin(a),
                                                x * math.sin(a) + y * math.cos(a), z))
        if ("depth", "spike") in active and sample.fields_updated & FIELDS_PRESSURE:
            extra_m = active["depth", "spike"]
            c = self.config
            sample = sample._replace(
                abs_pressure_hpa=sample.abs_pressure_hpa
                + c.water_density_kg_m3 * GRAVITY_M_S2 * extra_m / 100.0,
                pressure_alt_m=sample.pressure_alt_m - extra_m)
        return sample

    def _imu(self, t_s: float, time_us: int, state: Sequence[float],
             prev: Sequence[float] | None, dt_s: float) -> ImuSample:
        """Accelerometer and gyro every frame; magnetometer and pressure when theirs is due
        (otherwise their last values, unflagged). ``prev``: ν of the previous frame."""
        c = self.config
        _, _, z, phi, theta, psi, u, v, w, p, q, r = state
        # R = hal.frames.rotation_ned_from_body(φ, θ, ψ), written out (see the module docstring)
        cphi, sphi = math.cos(phi), math.sin(phi)
        cth, sth = math.cos(theta), math.sin(theta)
        cpsi, spsi = math.cos(psi), math.sin(psi)
        r31, r32, r33 = -sth, cth * sphi, cth * cphi
        if prev is None or dt_s <= 0.0:
            udot = vdot = wdot = 0.0
        else:
            udot, vdot, wdot = (u - prev[0]) / dt_s, (v - prev[1]) / dt_s, (w - prev[2]) / dt_s
        n = self._imu_noise.draw()
        bias_a, bias_g = self.accel_bias_m_s2, self.gyro_bias_rad_s
        sa, sg = c.accel_noise_m_s2, c.gyro_noise_rad_s
        g = GRAVITY_M_S2
        fx = udot + q * w - r * v - r31 * g
        fy = vdot + r * u - p * w - r32 * g
        fz = wdot + p * v - q * u - r33 * g
        self.specific_force_m_s2 = (fx, fy, fz)
        accel = (fx + bias_a[0] + sa * n[0], fy + bias_a[1] + sa * n[1],
                 fz + bias_a[2] + sa * n[2])
        gyro = (p + bias_g[0] + sg * n[3], q + bias_g[1] + sg * n[4], r + bias_g[2] + sg * n[5])
        fields = FIELDS_IMU
        if self._mag.due(t_s):
            rows = (cpsi * cth, -spsi * cphi + cpsi * sth * sphi,
                    spsi * sphi + cpsi * cphi * sth, spsi * cth,
                    cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi,
                    r31, r32, r33)
            self._last_mag = self._magnetometer(rows, n[6:9])
            fields |= FIELDS_MAG
        if self._pressure.due(t_s):
            self._last_pressure = self._pressure_sensor(z, n[9], n[10])
            fields |= FIELDS_PRESSURE
        return ImuSample(time_us, accel, gyro, self._last_mag, *self._last_pressure, fields)

    def _magnetometer(self, rows: Sequence[float],
                      noise: Sequence[float]) -> tuple[float, float, float]:
        """The Earth field in body (gauss): Rᵀ B_ned + noise; ``rows``: R row by row."""
        r11, r12, r13, r21, r22, r23, r31, r32, r33 = rows
        mn, me, md = self.config.magnetic_field_ned_gauss
        sm = self.config.mag_noise_gauss
        return (r11 * mn + r21 * me + r31 * md + sm * noise[0],
                r12 * mn + r22 * me + r32 * md + sm * noise[1],
                r13 * mn + r23 * me + r33 * md + sm * noise[2])

    def _pressure_sensor(self, z: float, noise: float,
                         temperature_noise: float) -> tuple[float, float, float]:
        """(absolute pressure hPa, pressure altitude = −depth m, water temperature °C)."""
        c = self.config
        depth = max(z, 0.0)
        pressure = (pressure_at_depth_hpa(depth, density_kg_m3=c.water_density_kg_m3,
                                          surface_hpa=c.atmospheric_pressure_hpa)
                    + c.pressure_noise_hpa * noise)
        return pressure, -depth, c.water_temperature_c + c.temperature_noise_c * temperature_noise

    def _integrate_dvl(self, state: Sequence[float], prev: Sequence[float], dt_s: float) -> None:
        """Trapezoidal ∫ν dt (body frame) since the DVL's last report."""
        h = 0.5 * dt_s
        s0, s1, s2, s3, s4, s5 = self._dvl_sum
        u, v, w, p, q, r = state[6:]
        self._dvl_sum = (s0 + h * (u + prev[0]), s1 + h * (v + prev[1]),
                         s2 + h * (w + prev[2]), s3 + h * (p + prev[3]),
                         s4 + h * (q + prev[4]), s5 + h * (r + prev[5]))

    def altitude_m(self, state: Sequence[float]) -> float:
        """The true altitude above the seabed (m; inf without one) for the state [η; ν]."""
        if self.seabed is None:
            return math.inf
        return self.seabed.depth_m(state[0], state[1]) - state[2]

    def dvl_lock(self, state: Sequence[float]) -> float:
        """The DVL's bottom-lock quality (0 lost … 1) in the state [η; ν] (module docstring)."""
        dvl = self.dvl
        if self.seabed is None or dvl is None:
            return 1.0
        rate = math.sqrt(state[9] * state[9] + state[10] * state[10] + state[11] * state[11])
        return min(edge_quality(self.altitude_m(state), dvl.min_altitude_m, dvl.max_altitude_m),
                   edge_quality(rate, 0.0, dvl.max_rate_rad_s))

    def _range_sample(self, time_us: int, state: Sequence[float], seabed: Seabed,
                      sounder: Rangefinder) -> RangeSample:
        """The echo sounder's report now (module docstring)."""
        altitude = seabed.depth_m(state[0], state[1]) - state[2]
        tilt = math.acos(max(-1.0, min(1.0, math.cos(state[3]) * math.cos(state[4]))))
        off_beam = max(0.0, tilt - 0.5 * sounder.beam_width_rad)
        distance = (altitude / math.cos(off_beam) if off_beam < 0.5 * math.pi else math.inf)
        distance += self.config.rangefinder_noise_m * self._range_noise.draw()[0]
        low, high = sounder.min_distance_m, sounder.max_distance_m
        quality = edge_quality(distance, low, high)
        if quality == 0.0:
            return RangeSample(time_us, low if distance < low else high, low, high,
                               INVALID_SIGNAL_PCT)
        return RangeSample(time_us, distance, low, high, max(INVALID_SIGNAL_PCT + 1,
                                                             round(100.0 * quality)))

    def _dvl_sample(self, t_s: float, time_us: int, state: Sequence[float]) -> DvlSample:
        """The DVL report of the interval ending now (zero and confidence 0 without lock)."""
        c = self.config
        delta_us = time_us - self._dvl_last_us
        self._dvl_last_us = time_us
        interval_s = delta_us * 1e-6
        if c.dvl_dropout_rate_per_s > 0.0 and t_s >= self._dvl_lock_lost_until_s:
            chance = 1.0 - math.exp(-c.dvl_dropout_rate_per_s * interval_s)
            if self._dvl_dropouts.uniform() < chance:
                self._dvl_lock_lost_until_s = t_s + c.dvl_dropout_duration_s
        n = self._dvl_noise.draw()
        lock = self.dvl_lock(state)
        if t_s < self._dvl_lock_lost_until_s or lock == 0.0:
            sample = DvlSample(time_us, delta_us, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
        else:
            s = c.dvl_velocity_noise_m_s * interval_s / lock
            d = self._dvl_sum
            sample = DvlSample(time_us, delta_us, (d[0] + s * n[0], d[1] + s * n[1],
                                                   d[2] + s * n[2]), d[3:], 100.0 * lock)
        self._dvl_sum = (0.0,) * 6
        return sample

    def _usbl_fix(self, time_us: int, x: float, y: float, z: float) -> UsblFix:
        """A fix of the position (x, y, z NED, m) recorded ``usbl_latency_s`` ago, sent now."""
        c = self.config
        n = self._usbl_noise.draw()
        lat, lon, _ = geodetic(x + c.usbl_noise_m * n[0], y + c.usbl_noise_m * n[1], 0.0,
                               self._origin)
        week_ms = c.gps_start_week_ms + time_us // 1000
        week_length_ms = 7 * 24 * 3600 * 1000
        return UsblFix(time_us, float(lat), float(lon), -(z + c.usbl_depth_noise_m * n[2]),
                       c.usbl_noise_m, c.usbl_depth_noise_m,
                       c.gps_start_week + week_ms // week_length_ms, week_ms % week_length_ms)
