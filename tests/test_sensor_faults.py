"""Sensor faults (issue 13, item 5): USBL outliers and outages, DVL dropouts and a stuck DVL, a
magnetometer step, depth spikes, NaN and ±inf in every field: rejected and counted, the vehicle
holds or takes FS_EKF_ACTION, nothing non-finite reaches a thruster.

- Every float field of every sensor message, NaN, +inf and −inf in turn, and the integer fields
  at their extremes, over real UDP into the autopilot's SensorReceiver and on into the estimator: a
  field the measurement uses gets the message (or its optional part) refused and counted, a
  field it does not use changes nothing, and the estimate stays finite.
- The estimator on its own: a time stamp far ahead is refused at once and leaves the filter
  where it was (it used to predict towards it step by step: a time of 10¹² s never returned,
  and every true measurement after it was "too old"); a real jump of the sensors' time, two
  IMU samples agreeing on it, is followed; a DVL repeating itself to the last bit is stuck.
- The closed loop (``tests/closed_loop.py``, the simulator's sensor faults of
  ``sim_bridge/sensor_faults.py``) holding POSHOLD through one fault after another, then the
  DVL unusable for 12 s (NaN in half its reports, then stuck): with the velocity a random walk
  (``EK3_VEL_AID`` = 0) the filter loses it and takes FS_EKF_ACTION (3: depth hold); predicted
  from the thrust by the vehicle model (1) it holds on through it, with the USBL, and no
  failsafe fires. At every iteration the thrusts are finite and the RawCommand the ESCs hold
  is integers in range.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from autopilot.estimator import Estimator
from autopilot.sensors import (
    DvlMeasurement,
    ImuMeasurement,
    SensorReceiver,
    SensorsConfig,
    UsblMeasurement,
    parse_sensor_message,
)
from hal.dronecan_codec import RAW_COMMAND_MAX
from hal.frames import wrap_pi
from hal.mavlink import mavlink2, mavutil
from mission.geodesy import GeodeticOrigin
from sim_bridge.sensor_faults import (
    SensorFault,
    SensorFaultError,
    parse_sensor_fault,
)
from sim_bridge.sensors import FIELDS_MAG, DvlSample, ImuSample, SensorSuite, UsblFix
from tests.closed_loop import ClosedLoop
from tests.ports import free_udp_port

ORIGIN = GeodeticOrigin(54.5333, 18.5667)
BAD = (math.nan, math.inf, -math.inf)
_IMU_FIELDS = 0x3F | 0x1C0 | 0x200 | 0x800 | 0x1000


def _message(kind: str, t_s: float, **change: Any) -> Any:
    """A good sensor message of ``kind`` at ``t_s`` (at rest, 5 m deep, on the origin) with
    ``change``'s fields replaced."""
    t_us = round(t_s * 1e6)
    lat, lon = ORIGIN.lat_deg, ORIGIN.lon_deg
    values: dict[str, Any]
    if kind == "HIL_SENSOR":
        values = dict(time_usec=t_us, xacc=0.0, yacc=0.0, zacc=-9.81, xgyro=0.0, ygyro=0.0,
                      zgyro=0.0, xmag=0.172, ymag=0.018, zmag=0.472, abs_pressure=1516.3,
                      diff_pressure=0.0, pressure_alt=-5.0, temperature=10.0,
                      fields_updated=_IMU_FIELDS, id=0)
    elif kind == "VISION_POSITION_DELTA":
        values = dict(time_usec=t_us, time_delta_usec=200_000, angle_delta=[0.0, 0.0, 0.0],
                      position_delta=[0.001 * (t_us % 7), 0.0, 0.0], confidence=100.0)
    elif kind == "GPS_INPUT":
        values = dict(time_usec=t_us, gps_id=0, ignore_flags=8 | 16 | 32, time_week_ms=0,
                      time_week=2400, fix_type=3, lat=round(lat * 1e7), lon=round(lon * 1e7),
                      alt=-5.0, hdop=1.0, vdop=1.0, vn=0.0, ve=0.0, vd=0.0, speed_accuracy=0.0,
                      horiz_accuracy=0.5, vert_accuracy=0.1, satellites_visible=10, yaw=0)
    elif kind == "NAMED_VALUE_FLOAT":
        values = dict(time_boot_ms=round(t_s * 1e3), name=b"LEAK", value=0.0)
    else:
        values = dict(id=0, battery_function=1, type=3, temperature=32767,
                      voltages=[16000] + [65535] * 9, current_battery=500, current_consumed=10,
                      energy_consumed=-1, battery_remaining=80)
    values.update(change)
    return getattr(mavlink2, f"MAVLink_{kind.lower()}_message")(**values)


# Where a bad value in each float field must be counted: the whole message, an optional part
# of a HIL_SENSOR, or nowhere (a field the measurement does not use: it changes nothing).
WHOLE = {"HIL_SENSOR": {"xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro"},
         "VISION_POSITION_DELTA": {"position_delta", "confidence"},
         "GPS_INPUT": {"alt", "horiz_accuracy"}, "NAMED_VALUE_FLOAT": {"value"}}
PART = {"xmag": "HIL_SENSOR.mag", "ymag": "HIL_SENSOR.mag", "zmag": "HIL_SENSOR.mag",
        "abs_pressure": "HIL_SENSOR.pressure", "temperature": "HIL_SENSOR.temperature"}
UNUSED = {"HIL_SENSOR": {"diff_pressure", "pressure_alt"},
          "VISION_POSITION_DELTA": {"angle_delta"},
          "GPS_INPUT": {"hdop", "vdop", "vn", "ve", "vd", "speed_accuracy", "vert_accuracy"}}


def _wire(msg: Any) -> Any:
    """``msg`` as it arrives: packed and decoded (its floats float32)."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    return mav.decode(bytearray(msg.pack(mav)))


def _bad_messages(t0_s: float) -> list[tuple[str, str, Any, Any]]:
    """(kind, field, bad message, the same message good) for every float field (each element
    of an array field) and each of NaN, +inf, −inf; one frame (10 ms) apart."""
    out = []
    t = t0_s
    for kind in WHOLE:
        cls = getattr(mavlink2, f"MAVLink_{kind.lower()}_message")
        floats = [n for n, ty in zip(cls.fieldnames, cls.fieldtypes, strict=True)
                  if ty == "float"]
        for name in floats:
            good = _message(kind, t)
            value = getattr(good, name)
            for element in range(len(value) if isinstance(value, list) else 1):
                for bad in BAD:
                    t += 0.01
                    good = _message(kind, t)
                    if isinstance(value, list):
                        spoilt = list(value)
                        spoilt[element] = bad
                        msg = _message(kind, t, **{name: spoilt})
                    else:
                        msg = _message(kind, t, **{name: bad})
                    out.append((kind, name, msg, good))
    return out


def _warm(estimator: Estimator, until_s: float) -> None:
    """The estimator at rest on the origin, 5 m deep, heading 0, fed good IMU, DVL and USBL."""
    origin, config = ORIGIN, SensorsConfig()
    t = 0.0
    while t < until_s:
        kinds = ["HIL_SENSOR"] + (["VISION_POSITION_DELTA"] if round(t * 100) % 20 == 0
                                  else []) + (["GPS_INPUT"] if round(t * 100) % 100 == 0 else [])
        for kind in kinds:
            m = parse_sensor_message(_message(kind, t), origin, config, t)
            assert m is not None
            estimator.process(m)
        t = round(t + 0.01, 6)


def test_nan_and_inf_in_every_float_field_are_refused_and_counted_or_change_nothing() -> None:
    port = free_udp_port()
    link = SensorReceiver(f"udpin:127.0.0.1:{port}", ORIGIN.lat_deg, ORIGIN.lon_deg)
    sender = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                        source_component=191)
    estimator = Estimator()
    _warm(estimator, 3.0)
    cases = _bad_messages(3.0)
    try:
        for kind, name, msg, good in cases:
            before = dict(link.counters().rejected)
            arrived = link.counters().messages
            sender.mav.send(msg)
            got = []
            deadline = time.monotonic() + 5.0
            while link.counters().messages == arrived and time.monotonic() < deadline:
                got = link.poll()
                time.sleep(0.0005)
            after = link.counters().rejected
            added = {k: n - before.get(k, 0) for k, n in after.items() if n != before.get(k)}
            clean = parse_sensor_message(_wire(good), link.origin, link.config, 0.0)
            if name in WHOLE[kind]:
                assert added == {kind: 1} and got == [], (kind, name, msg)
            elif name in PART:
                assert added == {PART[name]: 1} and len(got) == 1, (kind, name, msg)
            else:
                assert name in UNUSED[kind] and added == {} and got == [clean], (kind, name, msg)
            for m in got:
                estimator.process(m)
            e = estimator.estimate()
            assert all(math.isfinite(v) for v in vars(e).values() if isinstance(v, float)), e
    finally:
        sender.close()
        link.close()
    # the float fields: HIL_SENSOR 13, VISION_POSITION_DELTA 7, GPS_INPUT 9, NAMED_VALUE_FLOAT 1
    assert len(cases) == 3 * (13 + 7 + 9 + 1)
    assert estimator.counters()["imu"].accepted > 300


@pytest.mark.parametrize("kind, change, counted", [
    ("GPS_INPUT", {"lat": 2 ** 31 - 1}, "GPS_INPUT"),
    ("GPS_INPUT", {"fix_type": 0}, "GPS_INPUT"),
    ("GPS_INPUT", {"horiz_accuracy": -1.0}, "GPS_INPUT"),
    ("VISION_POSITION_DELTA", {"time_delta_usec": 0}, "VISION_POSITION_DELTA"),
    ("VISION_POSITION_DELTA", {"time_delta_usec": 2 ** 64 - 1}, "VISION_POSITION_DELTA"),
    ("VISION_POSITION_DELTA", {"confidence": 101.0}, "VISION_POSITION_DELTA"),
    ("HIL_SENSOR", {"xacc": 1e30}, "HIL_SENSOR"),
    ("HIL_SENSOR", {"fields_updated": 0}, "HIL_SENSOR"),
    ("HIL_SENSOR", {"xmag": 0.0, "ymag": 0.0, "zmag": 0.0}, "HIL_SENSOR.mag"),
    ("HIL_SENSOR", {"abs_pressure": -1.0}, "HIL_SENSOR.pressure"),
    ("HIL_SENSOR", {"temperature": 1e9}, "HIL_SENSOR.temperature"),
    ("BATTERY_STATUS", {"battery_remaining": 127}, "BATTERY_STATUS"),
    ("BATTERY_STATUS", {"voltages": [65535] * 10}, "BATTERY_STATUS"),
])
def test_integer_and_range_extremes_are_refused_and_counted(kind: str, change: dict[str, Any],
                                                            counted: str) -> None:
    rejects: dict[str, int] = {}
    parse_sensor_message(_message(kind, 1.0, **change), ORIGIN, SensorsConfig(), 1.0, rejects)
    assert rejects == {counted: 1}


def _imu(t_s: float) -> ImuMeasurement:
    return ImuMeasurement(t_s, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0), (0.172, 0.018, 0.472), 5.0,
                          None)


def test_a_time_stamp_far_ahead_is_refused_at_once_and_the_filter_stays() -> None:
    estimator = Estimator()
    _warm(estimator, 2.0)
    before, counted = estimator.estimate(), estimator.counters()
    for far_s in (1e12, 2 ** 64 / 1e6, 3600.0):          # uint64's end; an hour ahead
        assert estimator.process(_imu(far_s)) is False
        assert estimator.process(_imu(2.0)) is True       # the true stream goes on
    for m in (UsblMeasurement(1e9, 0.0, 0.0, None, 0.5),
              DvlMeasurement(1e9, (0.0, 0.0, 0.0), 0.2, 1.0)):
        assert estimator.process(m) is False
    c = {k: v.rejected_implausible - counted[k].rejected_implausible
         for k, v in estimator.counters().items()}
    assert c == {"imu": 3, "mag": 0, "depth": 0, "usbl": 1, "dvl": 1}
    after = estimator.estimate()
    assert after.time_s == 2.0 and after.position_ok and after.position_sigma_m <= \
        before.position_sigma_m + 0.01


def test_a_real_jump_of_the_sensor_time_is_followed_once_two_imu_samples_agree() -> None:
    estimator = Estimator()
    _warm(estimator, 2.0)
    sigma = estimator.estimate().position_sigma_m
    assert estimator.process(_imu(62.0)) is False         # a minute of outage: one alone
    assert estimator.process(_imu(62.01)) is False        # confirmed: the filter goes there
    assert estimator.estimate().time_s == 62.0
    assert estimator.process(_imu(62.02)) is True
    assert estimator.estimate().position_sigma_m > sigma  # a minute predicted without fixes
    assert estimator.process(_imu(5.0)) is False          # the sender restarted
    assert estimator.process(_imu(5.01)) is False
    assert estimator.process(_imu(5.02)) is True and estimator.estimate().time_s == 5.02


def test_a_moving_dvl_repeating_its_velocity_to_the_last_bit_is_stuck() -> None:
    estimator = Estimator()
    _warm(estimator, 2.0)
    counted = estimator.counters()["dvl"].rejected_implausible
    t = 2.0
    results = []
    for k in range(8):
        t = round(t + 0.2, 6)
        for j in range(20):
            estimator.process(_imu(round(t - 0.19 + 0.01 * j, 6)))
        velocity = (0.06, -0.002, 0.001) if k >= 2 else (0.03 * k, 0.0, 0.0)
        results.append(estimator.process(DvlMeasurement(t, velocity, 0.2, 1.0)))
    # k = 2 is the first of the same velocity; two repeats are still taken, the third is stuck
    assert results == [True] * 5 + [False] * 3
    assert estimator.counters()["dvl"].rejected_implausible - counted == 3
    for _ in range(6):                     # at rest on the seabed: 0 mm/s again and again
        t = round(t + 0.2, 6)
        for j in range(20):
            estimator.process(_imu(round(t - 0.19 + 0.01 * j, 6)))
        assert estimator.process(DvlMeasurement(t, (0.0, 0.0, 0.0), 0.2, 1.0))


def test_sensor_fault_texts_and_what_they_do_to_the_samples() -> None:
    assert parse_sensor_fault("usbl:outlier=30@40-45") == SensorFault("usbl", "outlier", 40.0,
                                                                      45.0, 30.0)
    assert parse_sensor_fault("dvl:stuck@10").end_s == math.inf
    assert parse_sensor_fault("mag:step=-15@3-4").describe() == "mag:step=-15@3-4"
    for text, message in [("usbl:bogus@1", "no mode 'bogus'"), ("mag:step@3", "needs =VALUE"),
                          ("dvl:lost=2@3", "takes no =VALUE"), ("imu:nonfinite@5-4", "START < END"),
                          ("depth:spike=x@1", "value 'x'"), ("usbl:outage", "expected SENSOR")]:
        with pytest.raises(SensorFaultError, match=message):
            parse_sensor_fault(text)
    faults = [parse_sensor_fault(f) for f in ("mag:step=90@0.2-0.4", "depth:spike=2@0.2-0.4",
                                              "dvl:stuck@0.6-1.0", "usbl:outage@0-1")]
    faulty, plain = SensorSuite(seed=1, faults=faults), SensorSuite(seed=1)
    state = [10.0, 10.0, 5.0, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0]
    got: dict[str, list[tuple[float, Any]]] = {"faulty": [], "plain": []}
    for i in range(400):
        t = i * 0.0025
        got["faulty"] += [(t, x) for x in faulty.sample(t, state, 0.0025)]
        got["plain"] += [(t, x) for x in plain.sample(t, state, 0.0025)]

    def of(name: str, kind: type) -> list[tuple[float, Any]]:
        return [(t, x) for t, x in got[name] if isinstance(x, kind)]
    assert of("faulty", UsblFix) == [] and len(of("plain", UsblFix)) >= 1
    for (t, a), (_, b) in zip(of("faulty", ImuSample), of("plain", ImuSample), strict=True):
        inside = 0.2 <= t < 0.4
        turned = math.atan2(a.mag_gauss[1], a.mag_gauss[0]) - math.atan2(b.mag_gauss[1],
                                                                         b.mag_gauss[0])
        mag_fresh, pressure_fresh = a.fields_updated & FIELDS_MAG, a.fields_updated & 0x200
        assert wrap_pi(turned) == pytest.approx(math.pi / 2 if inside and mag_fresh else 0.0,
                                                abs=1e-9)
        deeper = 2.0 if inside and pressure_fresh else 0.0
        assert a.pressure_alt_m == pytest.approx(b.pressure_alt_m - deeper)
        assert a.accel_m_s2 == b.accel_m_s2 and a.gyro_rad_s == b.gyro_rad_s
    dvl = of("faulty", DvlSample)
    held = [x.position_delta_m for t, x in dvl if t >= 0.6]
    before = [x.position_delta_m for t, x in dvl if t < 0.6]
    assert len(held) >= 2 and set(held) == {before[-1]}
    assert [x for t, x in dvl if t < 0.6] == [x for t, x in of("plain", DvlSample) if t < 0.6]


FAULTS = ["usbl:outlier=30@14-19", "depth:spike=3@20-20.1", "mag:step=40@21-24",
          "dvl:lost@25-25.6", "usbl:outage@27-33", "imu:nonfinite@34-36.2",
          "usbl:nonfinite@34-44", "dvl:nonfinite@46-53", "dvl:stuck@54-58"]
DVL_BAD_AT_S, END_S = 46.0, 58.0
WINDOWS = [(13.9, 19.6), (19.9, 20.2), (20.9, 24.1), (24.9, 25.8), (26.9, 33.2), (33.9, 44.6),
           (45.9, 53.1), (53.9, END_S)]
"""Where each fault's rejections are counted (a USBL fix is sent 0.5 s after its time)."""


@pytest.mark.parametrize("aided", [0, 1])
def test_poshold_rides_out_usbl_mag_depth_faults_and_without_a_dvl_the_model_or_fs_ekf_action(
        tmp_path: Path, aided: int) -> None:
    loop = ClosedLoop(tmp_path, params={"FS_PILOT_INPUT": 0, "FS_EKF_ACTION": 3,
                                        "EK3_VEL_AID": aided},
                      sensor_faults=FAULTS)
    counts: list[dict[str, Any]] = []
    offsets: list[float] = []
    late: list[float] = []
    depths: list[float] = []
    try:
        v = loop.vehicle
        loop.settle()
        assert v.commands.arm().accepted and v.commands.set_mode("POSHOLD").accepted
        loop.run_until(v.clock.now_s() + 0.05)
        hold = v.snapshot.setpoints                          # where POSHOLD holds

        def check(v) -> None:
            assert all(math.isfinite(f) for f in v.snapshot.thrusts_n), v.snapshot.thrusts_n
            command = loop.escs.host.last_raw_command
            assert all(isinstance(c, int) and abs(c) <= RAW_COMMAND_MAX for c in command)
            s = loop.sim.plant.state
            offset = math.hypot(s[0] - hold.north_m, s[1] - hold.east_m)
            (offsets if v.clock.now_s() < DVL_BAD_AT_S else late).append(offset)
            depths.append(s[2])

        for start, end in WINDOWS:
            loop.run_until(start, check)
            before = (v.estimator.counters(), dict(v.sensors.counters().rejected))
            loop.run_until(end, check)
            after = (v.estimator.counters(), dict(v.sensors.counters().rejected))
            counts.append({
                **{f"{k}.{f}": getattr(after[0][k], f) - getattr(before[0][k], f)
                   for k in after[0] for f in ("accepted", "rejected_nonfinite",
                                               "rejected_implausible", "rejected_gate")},
                **{k: n - before[1].get(k, 0) for k, n in after[1].items()}})
        events = v.events.drain()
        texts = [e.text for e in events]
        ekf_at = next((e.time_s for e in events if e.text.startswith("EKF failsafe")), None)
        mode = v.commands.mode.name
    finally:
        loop.close()
    refused = [{k: n for k, n in c.items() if n and not k.endswith("accepted")} for c in counts]
    print(f"sensor faults, EK3_VEL_AID={aided}: held within {max(offsets):.2f} m, depth "
          f"within {np.ptp(depths):.2f} m; DVL half NaN from {DVL_BAD_AT_S:g} s: "
          f"{max(late):.2f} m off, EKF failsafe at {ekf_at} s; refused {refused}")
    outlier, spike, step, dropout, outage, nonfinite, dvl_nonfinite, stuck = counts
    assert outlier["usbl.rejected_gate"] == 5 and outlier["usbl.accepted"] <= 1
    assert spike["depth.rejected_gate"] == 5
    assert step["mag.rejected_gate"] == 150
    assert dropout["dvl.rejected_implausible"] == 3
    assert outage["usbl.accepted"] == 0
    # each of NaN, +inf, -inf in each field at least once (3 x 12, 3 x 3, 3 x 7 messages)
    assert nonfinite["HIL_SENSOR"] == 56 and nonfinite["HIL_SENSOR.mag"] == 27
    assert nonfinite["HIL_SENSOR.pressure"] == nonfinite["HIL_SENSOR.temperature"] == 9
    assert nonfinite["GPS_INPUT"] == 7 and dvl_nonfinite["VISION_POSITION_DELTA"] == 20
    assert stuck["dvl.rejected_implausible"] >= 15
    assert max(offsets) <= 1.0, max(offsets)           # held through the USBL, mag, depth faults
    assert np.ptp(depths) <= 0.3
    if aided:   # the thrust and the model carry the velocity, the USBL the position
        assert ekf_at is None and mode == "POSHOLD" and max(late) <= 1.0, max(late)
    else:       # without a DVL to trust (NaN in half its reports), FS_EKF_ACTION 3: depth hold
        assert ekf_at is not None and DVL_BAD_AT_S < ekf_at and mode == "ALT_HOLD"
    assert not any(t.startswith("Control output invalid") for t in texts)


def test_the_simulator_takes_sensor_faults_on_its_command_line_beside_its_scenarios(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sim_bridge.__main__ import build_parser, config_from_args
    from sim_bridge.scenario import load_scenario
    args = build_parser().parse_args(["--sensor-fault", "usbl:outlier=30@40-45",
                                      "--sensor-fault", "dvl:stuck@50"])
    assert [f.describe() for f in args.sensor_fault] == ["usbl:outlier=30@40-45", "dvl:stuck@50"]
    scenario_file = tmp_path / "s.toml"
    scenario_file.write_text('sensor_faults = ["dvl:lost@130-190", "usbl:outage@10"]\n')
    config = config_from_args(args, 6, load_scenario(scenario_file, 6))
    assert [f.describe() for f in config.sensor_faults] == [
        "dvl:lost@130-190", "usbl:outage@10", "usbl:outlier=30@40-45", "dvl:stuck@50"]
    with pytest.raises(SystemExit) as stopped:
        build_parser().parse_args(["--sensor-fault", "mag:step@3"])
    assert stopped.value.code == 2
    assert "mag:step needs =VALUE" in capsys.readouterr().err.strip().splitlines()[-1]
