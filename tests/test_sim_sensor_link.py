"""The MAVLink sensor link over real UDP on 127.0.0.1: what goes out is what a receiver decodes."""

from __future__ import annotations

import math

import pymap3d
import pytest

from hal.mavlink import mavutil
from sim_bridge.sensor_link import SensorSender, StateLink, battery_module_voltages_mv
from sim_bridge.sensors import (
    BatterySample,
    DvlSample,
    ImuSample,
    LeakSample,
    SensorConfig,
    SensorSuite,
    UsblFix,
)
from tests.ports import free_udp_port

DT = 1.0 / 400.0


@pytest.fixture
def link_pair():
    port = free_udp_port()
    receiver = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
    sender = SensorSender(f"udpout:127.0.0.1:{port}")
    yield sender, receiver
    sender.close()
    receiver.close()


def _receive_all(receiver, expected: int) -> list:
    out = []
    while len(out) < expected:
        msg = receiver.recv_match(blocking=True, timeout=2.0)
        if msg is None:
            break
        if msg.get_type() != "BAD_DATA":
            out.append(msg)
    return out


def test_one_second_of_sensors_arrives_as_mavlink2_from_a_companion(link_pair):
    sender, receiver = link_pair
    suite = SensorSuite(SensorConfig(leak_at_s=0.0), seed=1)
    sent, received = [], []
    state = (5.0, -3.0, 8.0, 0.05, -0.02, 0.7, 0.4, 0.1, 0.0, 0.0, 0.0, 0.02)
    for k in range(400):  # frame by frame, as in lockstep (a UDP buffer does not hold a second)
        samples = suite.sample(k * DT, state, DT,
                               lambda us: BatterySample(us, 295.0, 12.5, 3.0, 42.0))
        sender.send(samples)
        sent.extend(samples)
        received.extend(_receive_all(receiver, len(samples)))
    assert len(received) == len(sent) == sender.sent
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 191 for m in received)
    assert all(m.get_msgbuf()[0] == 0xFD for m in received)  # MAVLink 2 magic
    by_type: dict[str, list] = {}
    for m in received:
        by_type.setdefault(m.get_type(), []).append(m)
    imu = [s for s in sent if isinstance(s, ImuSample)]
    hil = by_type["HIL_SENSOR"]
    assert len(hil) == len(imu) == 400
    for sample, msg in zip(imu, hil, strict=True):
        assert msg.time_usec == sample.time_us
        assert (msg.xacc, msg.yacc, msg.zacc) == pytest.approx(sample.accel_m_s2, rel=1e-6)
        assert (msg.xgyro, msg.ygyro, msg.zgyro) == pytest.approx(sample.gyro_rad_s, rel=1e-6)
        assert (msg.xmag, msg.ymag, msg.zmag) == pytest.approx(sample.mag_gauss, rel=1e-6)
        assert msg.abs_pressure == pytest.approx(sample.abs_pressure_hpa, rel=1e-6)
        assert msg.pressure_alt == pytest.approx(-8.0)
        assert msg.fields_updated == sample.fields_updated
    dvl = [s for s in sent if isinstance(s, DvlSample)]
    vpd = by_type["VISION_POSITION_DELTA"]
    assert len(vpd) == len(dvl) == 4  # at 0.2, 0.4, 0.6, 0.8 s
    assert list(vpd[-1].position_delta) == pytest.approx(dvl[-1].position_delta_m, rel=1e-6)
    assert vpd[-1].time_delta_usec == 200000 and vpd[-1].confidence == 100.0
    fix = next(s for s in sent if isinstance(s, UsblFix))
    gps = by_type["GPS_INPUT"][0]
    assert (gps.lat, gps.lon) == (round(fix.lat_deg * 1e7), round(fix.lon_deg * 1e7))
    assert gps.fix_type == 3 and gps.horiz_accuracy == pytest.approx(0.5)
    assert gps.ignore_flags & 8 and gps.ignore_flags & 16  # a USBL gives no velocity
    battery = by_type["BATTERY_STATUS"][0]
    assert sum(v for v in battery.voltages if v != 65535) == pytest.approx(295000, abs=5)
    assert battery.current_battery == 1250
    assert (battery.current_consumed, battery.battery_remaining) == (3, 42)
    leak = by_type["NAMED_VALUE_FLOAT"][0]
    assert (leak.name, leak.value) == ("LEAK", 1.0)
    assert not [s for s in sent if isinstance(s, BatterySample | LeakSample)][0].time_us


def test_voltages_above_one_cell_entry_are_split_into_modules():
    assert battery_module_voltages_mv(16.0) == [16000] + [65535] * 9
    assert battery_module_voltages_mv(300.0) == [60000] * 5 + [65535] * 5
    with pytest.raises(ValueError, match="does not fit"):
        battery_module_voltages_mv(700.0)


def test_a_bad_url_is_refused_with_its_name():
    with pytest.raises(Exception, match="nosuchscheme|sensor link"):
        SensorSender("nosuchscheme:1.2.3.4")


def test_true_state_goes_to_the_ground_station_as_hil_state_quaternion():
    port = free_udp_port()
    receiver = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
    origin = (54.5333, 18.5667)
    link = StateLink(f"udpout:127.0.0.1:{port}", origin, rate_hz=10.0)
    try:
        state = (30.0, -20.0, 7.5, 0.0, 0.0, math.pi / 2, 1.0, 0.0, 0.0, 0.0, 0.0, 0.1)
        sent = [link.send(k * 25_000, state, (0.0, 0.0, -9.80665)) for k in range(8)]
        assert sent == [True, False, False, False, True, False, False, False]
        msg = receiver.recv_match(type="HIL_STATE_QUATERNION", blocking=True, timeout=2.0)
    finally:
        link.close()
        receiver.close()
    north, east, _ = pymap3d.geodetic2ned(msg.lat * 1e-7, msg.lon * 1e-7, 0.0, *origin, 0.0)
    assert (north, east) == (pytest.approx(30.0, abs=0.01), pytest.approx(-20.0, abs=0.01))
    assert msg.alt == -7500
    assert list(msg.attitude_quaternion) == pytest.approx(
        [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)], abs=1e-6)
    assert (msg.vx, msg.vy, msg.vz) == (0, 100, 0)  # heading east at 1 m/s
    assert msg.zacc == -1000 and msg.yawspeed == pytest.approx(0.1)


