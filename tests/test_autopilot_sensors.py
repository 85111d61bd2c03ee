"""The autopilot's sensor link: the simulator's messages over real UDP on 127.0.0.1 become the
measurements they carry; bad fields never become a measurement and are counted."""

from __future__ import annotations

import math

import pytest

from autopilot.sensors import (
    PARAMETERS,
    BatteryMeasurement,
    DvlMeasurement,
    ImuMeasurement,
    LeakMeasurement,
    SensorReceiver,
    SensorReceiverError,
    SensorsConfig,
    UsblMeasurement,
)
from hal.frames import GRAVITY_M_S2
from sim_bridge import sensor_link as sim_link
from sim_bridge.sensors import (
    BatterySample,
    DvlSample,
    ImuSample,
    LeakSample,
    SensorConfig,
    SensorSuite,
)
from tests.ports import free_udp_port

ORIGIN = (54.5333, 18.5667)
DT = 1.0 / 400.0


@pytest.fixture
def link_pair():
    port = free_udp_port()
    receiver = SensorReceiver(f"udpin:127.0.0.1:{port}", *ORIGIN)
    sender = sim_link.SensorSender(f"udpout:127.0.0.1:{port}")
    yield sender, receiver
    sender.close()
    receiver.close()


def _moving_state(t: float) -> list[float]:
    return [3.0 + 0.4 * t, -2.0 + 0.1 * t, 7.5, 0.05, -0.03, 1.0 + 0.05 * t,
            0.4, 0.1, 0.0, 0.0, 0.0, 0.05]


def test_every_simulated_sensor_arrives_as_its_measurement(link_pair):
    sender, receiver = link_pair
    suite = SensorSuite(SensorConfig(usbl_noise_m=0.0, usbl_depth_noise_m=0.0,
                                     battery_rate_hz=5.0, leak_rate_hz=5.0), seed=3)
    sent = []
    truth = {}
    measurements = []
    for k in range(402):
        t = k * DT
        state = _moving_state(t)
        truth[round(t * 1e6)] = state
        samples = suite.sample(t, state, DT, lambda us: BatterySample(us, 16.0, 4.2, 12.0, -1.0))
        sender.send(samples)
        frame = receiver.wait_for_frame(2.0)
        # lockstep framing: the previous frame's trailing messages, then this frame's HIL_SENSOR
        assert [type(m) for m in frame].count(ImuMeasurement) == 1
        assert isinstance(frame[-1], ImuMeasurement) and frame[-1].time_s == pytest.approx(t)
        assert receiver.frame_time_s == pytest.approx(t)
        measurements.extend(frame)
        sent.extend(samples)
    del sent[-len(samples):]
    measurements.pop()
    assert len(measurements) == len(sent)
    fresh = {"mag": 0, "pressure": 0}
    for s, m in zip(sent, measurements, strict=True):
        if not isinstance(s, BatterySample):  # BATTERY_STATUS has no time of its own
            assert m.time_s == pytest.approx(s.time_us * 1e-6)
        if isinstance(s, ImuSample):
            assert isinstance(m, ImuMeasurement)
            assert m.accel_m_s2 == pytest.approx(s.accel_m_s2, abs=1e-5)
            assert m.gyro_rad_s == pytest.approx(s.gyro_rad_s, abs=1e-6)
            if s.fields_updated & 0x1C0:
                assert m.mag_gauss == pytest.approx(s.mag_gauss, abs=1e-6)
                fresh["mag"] += 1
            else:
                assert m.mag_gauss is None
            if s.fields_updated & 0x200:
                assert m.depth_m == pytest.approx((s.abs_pressure_hpa - 1013.25) * 100.0
                                                  / (1025.0 * GRAVITY_M_S2), abs=1e-4)
                assert m.depth_m == pytest.approx(7.5, abs=0.02)
                assert m.temperature_c == pytest.approx(s.temperature_c, abs=1e-4)
                fresh["pressure"] += 1
            else:
                assert m.depth_m is None and m.temperature_c is None
        elif isinstance(s, DvlSample):
            assert isinstance(m, DvlMeasurement)
            assert m.dt_s == pytest.approx(0.2)
            assert m.velocity_m_s == pytest.approx((0.4, 0.1, 0.0), abs=0.05)
            assert m.confidence == 1.0
        elif isinstance(s, BatterySample):
            assert isinstance(m, BatteryMeasurement)
            assert m.voltage_v == pytest.approx(16.0, abs=1e-3)
            assert m.current_a == pytest.approx(4.2)
            assert m.consumed_mah == 12.0
            assert m.remaining_pct is None
        elif isinstance(s, LeakSample):
            assert isinstance(m, LeakMeasurement) and m.wet is False
        else:
            assert isinstance(m, UsblMeasurement)
            true = truth[s.time_us - 500_000]
            assert (m.north_m, m.east_m) == pytest.approx(true[:2], abs=0.015)
            assert m.depth_m == pytest.approx(7.5, abs=1e-4)
            assert m.horizontal_accuracy_m == 0.0
    assert fresh == {"mag": 101, "pressure": 51}  # 100 Hz and 50 Hz over 1 s, both ends
    kinds = [type(m).__name__ for m in measurements]
    assert {k: kinds.count(k) for k in set(kinds)} == {
        "ImuMeasurement": 401, "DvlMeasurement": 5, "UsblMeasurement": 1,
        "BatteryMeasurement": 6, "LeakMeasurement": 6}
    counters = receiver.counters()
    assert counters.rejected == {} and counters.bad_data == 0
    assert counters.measurements == counters.messages == len(sent) + 1


GOOD_HIL = [1_000_000, 0.1, -0.2, -9.8, 0.01, -0.02, 0.03, 0.17, 0.02, 0.47, 1063.5, 0.0, -5.0,
            10.0, 0x1FFF, 0]
HIL_FIELDS = ["time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag",
              "zmag", "abs_pressure", "diff_pressure", "pressure_alt", "temperature"]
GOOD_DVL = [2_000_000, 200_000, [0.0, 0.0, 0.0], [0.08, 0.02, -0.01], 100.0]
GOOD_GPS = [3_000_000, 0, 8 | 16 | 32, 0, 2400, 3, 545333000, 185667000, -5.0, 1.0, 1.0, 0.0,
            0.0, 0.0, 0.0, 0.5, 0.1, 10]


def _exchange(sender, receiver, send) -> list:
    """Send one message, then a frame-ending HIL_SENSOR; what the receiver made of the first."""
    send(sender.mav)
    sender.mav.hil_sensor_send(*GOOD_HIL)
    frame = receiver.wait_for_frame(2.0)
    assert frame and isinstance(frame[-1], ImuMeasurement)
    return frame[:-1]


def _all_finite(m) -> bool:
    values = []
    for value in vars(m).values():
        values.extend(value if isinstance(value, tuple) else [value])
    return all(math.isfinite(v) for v in values if isinstance(v, float))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_imu_fields_never_become_measurements(link_pair, bad):
    sender, receiver = link_pair
    for index, name in enumerate(HIL_FIELDS[1:], start=1):
        args = list(GOOD_HIL)
        args[index] = bad
        before = receiver.counters().rejected
        sender.mav.hil_sensor_send(*args)
        frame = receiver.wait_for_frame(2.0)
        sender.mav.hil_sensor_send(*GOOD_HIL)  # the link still works afterwards
        assert len(receiver.wait_for_frame(2.0)) == 1
        rejected = receiver.counters().rejected
        grew = {k: rejected.get(k, 0) - before.get(k, 0) for k in rejected}
        grew = {k: v for k, v in grew.items() if v}
        assert receiver.frame_time_s == pytest.approx(1.0)
        if name in ("diff_pressure", "pressure_alt"):  # fields the autopilot does not read
            assert len(frame) == 1 and _all_finite(frame[0]) and not grew
        elif name in ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro"):
            assert frame == [] and grew == {"HIL_SENSOR": 1}, name
        else:
            part = {"xmag": "mag", "ymag": "mag", "zmag": "mag", "abs_pressure": "pressure",
                    "temperature": "temperature"}[name]
            (imu,) = frame
            assert _all_finite(imu), name
            assert grew == {f"HIL_SENSOR.{part}": 1}, name
            assert imu.mag_gauss is None if part == "mag" else imu.mag_gauss is not None
            assert imu.depth_m is None if part == "pressure" else imu.depth_m is not None
            assert (imu.temperature_c is None) == (part == "temperature")


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_dvl_usbl_leak_fields_never_become_measurements(link_pair, bad):
    sender, receiver = link_pair
    cases = []
    for axis in range(3):
        args = [list(a) if isinstance(a, list) else a for a in GOOD_DVL]
        args[3][axis] = bad
        cases.append(("VISION_POSITION_DELTA", args, "vision_position_delta_send"))
    args = list(GOOD_DVL)
    args[4] = bad
    cases.append(("VISION_POSITION_DELTA", args, "vision_position_delta_send"))
    for index in (8, 15):  # alt, horiz_accuracy
        args = list(GOOD_GPS)
        args[index] = bad
        cases.append(("GPS_INPUT", args, "gps_input_send"))
    cases.append(("NAMED_VALUE_FLOAT", [5000, b"LEAK", bad], "named_value_float_send"))
    for kind, args, method in cases:
        before = receiver.counters().rejected.get(kind, 0)
        got = _exchange(sender, receiver,
                        lambda mav, method=method, args=args: getattr(mav, method)(*args))
        assert got == [], (kind, args)
        assert receiver.counters().rejected[kind] == before + 1
    good = _exchange(sender, receiver, lambda mav: mav.vision_position_delta_send(*GOOD_DVL))
    assert good == [DvlMeasurement(2.0, pytest.approx((0.4, 0.1, -0.05)), 0.2, 1.0)]


def test_implausible_messages_are_refused_and_counted(link_pair):
    sender, receiver = link_pair
    no_fix = list(GOOD_GPS)
    no_fix[5] = 1
    zero_dt = list(GOOD_DVL)
    zero_dt[1] = 0
    no_imu_bits = list(GOOD_HIL)
    no_imu_bits[14] = 0x1FC0
    cases = [
        ("GPS_INPUT", lambda mav: mav.gps_input_send(*no_fix)),
        ("VISION_POSITION_DELTA", lambda mav: mav.vision_position_delta_send(*zero_dt)),
        ("BATTERY_STATUS", lambda mav: mav.battery_status_send(0, 1, 3, 32767, [65535] * 10,
                                                              100, 10, -1, 50)),
        ("BATTERY_STATUS", lambda mav: mav.battery_status_send(0, 1, 3, 32767,
                                                              [16000] + [65535] * 9,
                                                              100, 10, -1, 120)),
    ]
    for kind, send in cases:
        before = receiver.counters().rejected.get(kind, 0)
        assert _exchange(sender, receiver, send) == []
        assert receiver.counters().rejected[kind] == before + 1
    sender.mav.hil_sensor_send(*no_imu_bits)
    sender.mav.hil_sensor_send(*GOOD_HIL)
    assert len(receiver.wait_for_frame(2.0)) == 0  # the first frame had no fresh IMU part
    assert len(receiver.wait_for_frame(2.0)) == 1
    assert receiver.counters().rejected["HIL_SENSOR"] == 1


def test_usbl_fix_is_local_ned_about_the_origin_and_flags_are_honoured(link_pair):
    sender, receiver = link_pair
    (fix,) = _exchange(sender, receiver, lambda mav: mav.gps_input_send(*GOOD_GPS))
    assert (fix.north_m, fix.east_m, fix.depth_m) == pytest.approx((0.0, 0.0, 5.0), abs=1e-6)
    assert fix.horizontal_accuracy_m == 0.5 and fix.time_s == 3.0
    ignoring = list(GOOD_GPS)
    ignoring[2] |= 1 | 64  # ALT, HORIZONTAL_ACCURACY
    ignoring[6] += 90  # 9e-6 degrees of latitude north: about 1.0 m
    (fix,) = _exchange(sender, receiver, lambda mav: mav.gps_input_send(*ignoring))
    assert fix.depth_m is None and fix.horizontal_accuracy_m == 0.0
    assert fix.north_m == pytest.approx(1.0017, abs=1e-3)
    assert fix.east_m == pytest.approx(0.0, abs=1e-6)


def test_battery_and_leak(link_pair):
    sender, receiver = link_pair
    sender.mav.hil_sensor_send(*GOOD_HIL)
    receiver.wait_for_frame(2.0)  # BATTERY_STATUS has no time: it takes the last frame's
    (battery,) = _exchange(sender, receiver, lambda mav: mav.battery_status_send(
        0, 1, 3, 32767, sim_link.battery_module_voltages_mv(100.0), -1, -1, -1, 40))
    assert battery == BatteryMeasurement(1.0, pytest.approx(100.0), None, None, 40.0)
    (leak,) = _exchange(sender, receiver,
                        lambda mav: mav.named_value_float_send(1234, b"LEAK", 1.0))
    assert leak == LeakMeasurement(1.234, True)
    assert _exchange(sender, receiver,
                     lambda mav: mav.named_value_float_send(1234, b"OTHER", 1.0)) == []
    assert receiver.counters().rejected == {}


def test_wait_for_frame_times_out_empty_and_keeps_what_came(link_pair):
    sender, receiver = link_pair
    sender.mav.vision_position_delta_send(*GOOD_DVL)
    assert receiver.wait_for_frame(0.05) == []
    assert receiver.frame_time_s is None
    sender.mav.hil_sensor_send(*GOOD_HIL)
    frame = receiver.wait_for_frame(2.0)
    assert [type(m) for m in frame] == [DvlMeasurement, ImuMeasurement]
    assert receiver.poll() == []


def test_water_density_and_surface_pressure_are_parameters():
    names = {p.name for p in PARAMETERS}
    assert names == {"BARO_SPEC_GRAV", "BARO1_GND_PRESS"}
    fresh = SensorsConfig.from_params({"BARO_SPEC_GRAV": 1.0, "BARO1_GND_PRESS": 100000.0})
    assert fresh == SensorsConfig(water_density_kg_m3=1000.0, surface_pressure_hpa=1000.0)
    assert SensorsConfig.from_params({}) == SensorsConfig()


def test_a_bad_url_is_a_clear_error():
    with pytest.raises(SensorReceiverError, match="sensor link"):
        SensorReceiver("udpin:127.0.0.1:99999", *ORIGIN)
