"""Simulated sensors (sim_bridge.sensors): noise statistics, biases, rates, latency, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.frames import GRAVITY_M_S2, rotation_ned_from_body
from sim_bridge.sensors import (
    BatterySample,
    DvlSample,
    ImuSample,
    LeakSample,
    SensorConfig,
    SensorSuite,
    UsblFix,
)

DT = 1.0 / 400.0
N = 20000


def _collect(suite: SensorSuite, state_at, frames: int = N, battery=(300.0, 5.0, 0.0, -1.0)):
    out: dict[type, list] = {}

    def supply(time_us: int) -> BatterySample:
        return BatterySample(time_us, *battery)

    for k in range(frames):
        t = k * DT
        for s in suite.sample(t, state_at(t), DT, supply):
            out.setdefault(type(s), []).append(s)
    return out


def _still(depth_m=10.0, phi=0.1, theta=-0.05, psi=1.0):
    state = (3.0, 4.0, depth_m, phi, theta, psi, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    return lambda t: state


def _check_stats(values: np.ndarray, mean: np.ndarray, sigma: float) -> None:
    """Sample mean within 5 standard errors, sample std within 5 % of the setting."""
    assert values.mean(axis=0) == pytest.approx(mean, abs=5 * sigma / math.sqrt(len(values)))
    assert values.std(axis=0) == pytest.approx(sigma, rel=0.05)


def test_imu_noise_and_bias_match_their_settings():
    config = SensorConfig(accel_noise_m_s2=0.05, accel_bias_sigma_m_s2=0.1,
                          gyro_noise_rad_s=0.01, gyro_bias_sigma_rad_s=0.02)
    suite = SensorSuite(config, seed=11)
    imu = _collect(suite, _still(phi=0.1, theta=-0.05))[ImuSample]
    accel = np.array([s.accel_m_s2 for s in imu])
    gyro = np.array([s.gyro_rad_s for s in imu])
    phi, theta = 0.1, -0.05
    # at rest the accelerometer reads −g in body axes: [g sinθ, −g cosθ sinφ, −g cosθ cosφ]
    gravity = GRAVITY_M_S2 * np.array([math.sin(theta), -math.cos(theta) * math.sin(phi),
                                       -math.cos(theta) * math.cos(phi)])
    _check_stats(accel, gravity + np.array(suite.accel_bias_m_s2), 0.05)
    _check_stats(gyro, np.array(suite.gyro_bias_rad_s), 0.01)
    assert np.any(np.abs(suite.accel_bias_m_s2) > 0.0)


def test_level_vehicle_at_rest_reads_minus_g_on_z_as_ardupilot_expects():
    suite = SensorSuite(SensorConfig(accel_noise_m_s2=0.0, accel_bias_sigma_m_s2=0.0))
    imu = suite.sample(0.0, (0.0,) * 12, DT)[0]
    assert imu.accel_m_s2 == pytest.approx((0.0, 0.0, -GRAVITY_M_S2))


def test_accelerometer_sees_the_vehicle_accelerate():
    config = SensorConfig(accel_noise_m_s2=0.0, accel_bias_sigma_m_s2=0.0)
    suite = SensorSuite(config)
    suite.sample(0.0, (0.0,) * 12, DT)
    imu = suite.sample(DT, (0.0,) * 6 + (0.5 * DT, 0.0, 0.0, 0.0, 0.0, 0.0), DT)[0]
    assert imu.accel_m_s2[0] == pytest.approx(0.5)


def test_pressure_gives_depth_with_seawater_density_and_its_noise():
    config = SensorConfig(pressure_noise_hpa=0.5, pressure_rate_hz=400.0)
    imu = _collect(SensorSuite(config, seed=2), _still(depth_m=12.0))[ImuSample]
    pressure = np.array([s.abs_pressure_hpa for s in imu])
    expected = 1013.25 + 1025.0 * GRAVITY_M_S2 * 12.0 / 100.0
    _check_stats(pressure, expected, 0.5)
    assert imu[-1].pressure_alt_m == pytest.approx(-12.0)
    temperature = np.array([s.temperature_c for s in imu])
    _check_stats(temperature, 10.0, config.temperature_noise_c)


def test_magnetometer_points_at_the_earth_field_rotated_into_body():
    config = SensorConfig(mag_noise_gauss=0.004, mag_rate_hz=400.0)
    imu = _collect(SensorSuite(config, seed=3), _still(phi=0.0, theta=0.0, psi=math.pi / 2),
                   frames=5000)[ImuSample]
    mag = np.array([s.mag_gauss for s in imu])
    north, east, down = config.magnetic_field_ned_gauss
    # heading east: body x points east, body y points south
    _check_stats(mag, np.array([east, -north, down]), 0.004)


def test_slow_fields_are_flagged_only_when_they_are_new():
    config = SensorConfig(mag_rate_hz=100.0, pressure_rate_hz=50.0)
    imu = _collect(SensorSuite(config), _still(), frames=400)[ImuSample]
    flags = [s.fields_updated for s in imu]
    assert len(imu) == 400
    assert sum(1 for f in flags if f & 0x1C0) == 100
    assert sum(1 for f in flags if f & 0x200) == 50
    assert all(f & 0x3F == 0x3F for f in flags)


def test_dvl_reports_body_frame_displacement_with_its_noise_and_rate():
    config = SensorConfig(dvl_rate_hz=10.0, dvl_velocity_noise_m_s=0.02)
    velocity = (0.8, -0.3, 0.1)

    def moving(t):
        return (0.0, 0.0, 10.0, 0.0, 0.0, 0.3, *velocity, 0.0, 0.0, 0.05)

    dvl = _collect(SensorSuite(config, seed=5), moving, frames=400 * 200)[DvlSample]
    assert len(dvl) == 10 * 200 - 1  # at 0.1 … 199.9 s: the first report needs an interval
    assert dvl[0].time_us == 100000
    interval = 0.1
    assert all(s.time_delta_us == 100000 for s in dvl)
    delta = np.array([s.position_delta_m for s in dvl])
    _check_stats(delta, np.array(velocity) * interval, 0.02 * interval)
    assert dvl[-1].angle_delta_rad == pytest.approx((0.0, 0.0, 0.05 * interval))
    assert all(s.confidence_pct == 100.0 for s in dvl)


def test_dvl_dropouts_report_zero_confidence():
    config = SensorConfig(dvl_dropout_rate_per_s=0.2, dvl_dropout_duration_s=2.0)
    dvl = _collect(SensorSuite(config, seed=9), _still(), frames=400 * 100)[DvlSample]
    lost = [s for s in dvl if s.confidence_pct == 0.0]
    assert 0 < len(lost) < len(dvl)
    assert all(s.position_delta_m == (0.0, 0.0, 0.0) for s in lost)


def test_usbl_fixes_are_noisy_delayed_and_about_the_origin():
    config = SensorConfig(usbl_rate_hz=100.0, usbl_noise_m=0.5, usbl_latency_s=0.5)

    def moving(t):
        return (1.0 * t, 20.0, 15.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    fixes = _collect(SensorSuite(config, seed=4), moving, frames=400 * 60)[UsblFix]
    lat0, lon0 = config.origin_lat_deg, config.origin_lon_deg
    assert (lat0, lon0) == (54.5333, 18.5667)
    t = np.array([f.time_us * 1e-6 for f in fixes])
    north, east, _ = pymap3d.geodetic2ned(np.array([f.lat_deg for f in fixes]),
                                          np.array([f.lon_deg for f in fixes]), 0.0,
                                          lat0, lon0, 0.0)
    _check_stats(north - (t - 0.5), 0.0, 0.5)  # the fix tells where it was 0.5 s ago
    _check_stats(east, 20.0, 0.5)
    assert fixes[0].time_us == 500000
    assert all(f.horiz_accuracy_m == 0.5 for f in fixes)
    assert np.mean([f.alt_m for f in fixes]) == pytest.approx(-15.0, abs=0.02)


def test_gdynia_is_where_the_origin_is_and_a_fix_reads_back_to_the_millimetre():
    """A noiseless fix 1 km north-east of the origin: near Gdynia's degree lengths, and the
    autopilot's conversion (pymap3d ``geodetic2ned``, WGS-84) puts it back where it was."""
    config = SensorConfig(usbl_noise_m=0.0, usbl_latency_s=0.0)
    suite = SensorSuite(config)
    state = (1000.0, 1000.0, 30.0) + (0.0,) * 9
    [fix] = [s for s in suite.sample(0.0, state, DT) if isinstance(s, UsblFix)]
    assert fix.lat_deg == pytest.approx(54.5333 + 1000.0 / 111_330.0, rel=1e-5)
    assert fix.lon_deg == pytest.approx(
        18.5667 + 1000.0 / (111_320.0 * math.cos(math.radians(54.5333))), rel=2e-3)
    north, east, _ = pymap3d.geodetic2ned(fix.lat_deg, fix.lon_deg, 0.0, 54.5333, 18.5667, 0.0)
    assert (north, east) == (pytest.approx(1000.0, abs=1e-3), pytest.approx(1000.0, abs=1e-3))


@settings(max_examples=100, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
def test_the_inlined_rotation_is_hal_frames_rotation(phi, theta, psi):
    """The noiseless IMU at rest reads −Rᵀ g and the magnetometer Rᵀ B with R the shared
    ``hal.frames.rotation_ned_from_body``: the scalar form in ``sample`` is the same matrix."""
    config = SensorConfig(accel_noise_m_s2=0.0, accel_bias_sigma_m_s2=0.0, mag_noise_gauss=0.0)
    [imu, *_] = SensorSuite(config).sample(0.0, (0.0, 0.0, 5.0, phi, theta, psi) + (0.0,) * 6, DT)
    R = rotation_ned_from_body(phi, theta, psi)
    np.testing.assert_allclose(imu.accel_m_s2, -R.T @ (0.0, 0.0, GRAVITY_M_S2), atol=1e-12)
    np.testing.assert_allclose(imu.mag_gauss, R.T @ config.magnetic_field_ned_gauss, atol=1e-12)


def test_battery_and_leak_report_at_their_rates():
    config = SensorConfig(leak_at_s=2.5)
    out = _collect(SensorSuite(config), _still(), frames=400 * 5,
                   battery=(290.0, 36.0, 120.0, 55.0))
    battery, leak = out[BatterySample], out[LeakSample]
    assert len(battery) == 5 and len(leak) == 5
    assert battery[-1] == BatterySample(4_000_000, 290.0, 36.0, 120.0, 55.0)  # at 0, 1, … 4 s
    assert [s.wet for s in leak] == [False, False, False, True, True]


def test_one_seed_gives_the_same_samples_and_another_seed_does_not():
    def run(seed):
        samples = _collect(SensorSuite(SensorConfig(), seed=seed), _still(), frames=800)
        return [s for kind in sorted(samples, key=lambda k: k.__name__) for s in samples[kind]]

    assert run(1) == run(1)
    assert run(1) != run(2)


def test_enabling_dvl_dropouts_leaves_the_imu_noise_alone():
    base = _collect(SensorSuite(SensorConfig(), seed=1), _still(), frames=2000)[ImuSample]
    other = dataclasses.replace(SensorConfig(), dvl_dropout_rate_per_s=1.0)
    changed = _collect(SensorSuite(other, seed=1), _still(), frames=2000)[ImuSample]
    assert base == changed


@pytest.mark.parametrize("change", [{"accel_noise_m_s2": -1.0}, {"dvl_rate_hz": 0.0},
                                    {"origin_lat_deg": 95.0}])
def test_bad_sensor_settings_are_refused(change):
    with pytest.raises(ValueError, match="SensorConfig|origin lat_deg"):
        SensorConfig(**change)


def test_an_origin_south_and_west_is_a_place_like_any_other():
    """The settings' "≥ 0" check once refused a negative latitude or longitude (Valparaíso)."""
    assert SensorConfig(origin_lat_deg=-33.03, origin_lon_deg=-71.63).origin.lat_deg == -33.03
