"""The autopilot's side of the seabed (issue 26 items 3 and 5): DISTANCE_SENSOR and a DVL that
lost bottom lock, sent by the simulator's sensor link over real UDP on 127.0.0.1, as the
autopilot's sensor link reads them; the estimator refusing the invalid DVL; the rangefinder's
health as ArduSub judges it; DISTANCE_SENSOR forwarded to the ground stations; SURFTRAK refused
without a healthy rangefinder."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from autopilot.estimator import Estimator, EstimatorConfig
from autopilot.events import EventQueue
from autopilot.links import telemetry
from autopilot.links.streams import STREAMS
from autopilot.modes import MODE_NUMBERS, build_modes
from autopilot.modes.base import ModeConfig, ModeContext, PilotInput
from autopilot.modes.surftrak import Surftrak
from autopilot.rangefinder import TIMEOUT_S, RangefinderConfig, RangeTracker
from autopilot.sensors import DvlMeasurement, RangeMeasurement, SensorReceiver
from hal.mavlink import mavlink2
from hal.timing import LockstepClock
from sim_bridge.sensor_link import SensorSender
from sim_bridge.sensors import GDYNIA_HARBOUR, DvlSample, RangeSample
from tests.estimates import estimate
from tests.ports import free_udp_port


@pytest.fixture
def link() -> Iterator[tuple[SensorSender, SensorReceiver]]:
    port = free_udp_port()
    receiver = SensorReceiver(f"udpin:127.0.0.1:{port}", *GDYNIA_HARBOUR)
    sender = SensorSender(f"udpout:127.0.0.1:{port}")
    yield sender, receiver
    sender.close()
    receiver.close()


def _received(receiver: SensorReceiver, count: int) -> list[object]:
    out: list[object] = []
    deadline = time.monotonic() + 5.0
    while len(out) < count and time.monotonic() < deadline:
        out += receiver.poll()
        time.sleep(0.01)
    return out


def test_distance_sensor_arrives_in_metres_down_with_its_quality(link) -> None:
    sender, receiver = link
    sender.send([RangeSample(2_500_000, 2.04, 0.5, 30.0, 97), RangeSample(2_600_000, 30.0, 0.5,
                                                                          30.0, 1)])
    good, out = _received(receiver, 2)
    assert good == RangeMeasurement(2.5, 2.04, 0.5, 30.0, 25, 0,
                                    mavlink2.MAV_DISTANCE_SENSOR_ULTRASOUND, 97)
    assert isinstance(out, RangeMeasurement) and out.quality_pct == 1


def test_a_dvl_without_bottom_lock_reaches_the_autopilot_invalid_and_is_not_fused(link) -> None:
    sender, receiver = link
    sender.send([DvlSample(1_000_000, 200_000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)])
    (lost,) = _received(receiver, 1)
    assert isinstance(lost, DvlMeasurement) and lost.confidence == 0.0
    estimator = Estimator(EstimatorConfig())
    before = estimator.estimate().velocity_sigma_m_s
    assert estimator.process(lost) is False
    counts = estimator.counters()["dvl"]
    assert (counts.accepted, counts.rejected_implausible) == (0, 1)
    assert estimator.estimate().velocity_sigma_m_s == before


def _reading(distance_m: float, quality: int | None = 100) -> RangeMeasurement:
    return RangeMeasurement(0.0, distance_m, 0.5, 30.0, 25, 0, 1, quality)


def _tracker(**params: float) -> RangeTracker:
    """A tracker on a lockstep clock of its own, with these parameters."""
    return RangeTracker(RangefinderConfig.from_params(params), LockstepClock())


def _at(tracker: RangeTracker, t_s: float) -> RangeTracker:
    """``tracker`` with its clock set forward to ``t_s``."""
    clock = tracker.clock
    assert isinstance(clock, LockstepClock)
    clock.set_s(t_s)
    return tracker


def test_the_rangefinder_is_healthy_after_three_good_readings_as_ardusub_judges_them() -> None:
    tracker = _tracker()
    for k in range(2):
        _at(tracker, 0.1 * k).update(_reading(2.0), 8.0)
    assert not tracker.ok()
    _at(tracker, 0.2).update(_reading(2.0), 8.0)
    assert tracker.ok() and tracker.seabed_depth_m == 10.0
    _at(tracker, 0.3).update(_reading(2.0, quality=80), 8.0)      # below RNGFND_SQ_MIN 90
    assert not tracker.ok()
    for k in range(3):
        _at(tracker, 0.4 + 0.1 * k).update(_reading(2.0, quality=None), 8.0)  # unknown passes
    assert tracker.ok()
    assert not _at(tracker, 0.6 + TIMEOUT_S).ok()                  # no good reading for 1 s
    _at(tracker, 1.7).update(_reading(31.0), 8.0)                  # beyond the message's span
    assert not tracker.ok()
    narrow = _tracker(RNGFND1_MAX=1.5)
    for k in range(3):
        _at(narrow, 0.1 * k).update(_reading(2.0), 8.0)
    assert not narrow.ok() and narrow.span_m == (0.5, 1.5)         # the narrower span
    sideways = _tracker(RNGFND1_ORIENT=0)
    sideways.update(_reading(2.0), 8.0)
    assert sideways.latest is None                                  # not this orientation


def test_the_seabed_depth_is_filtered_and_follows_a_slope() -> None:
    tracker = _tracker()
    for k in range(100):                 # 10 s at 10 Hz over a seabed deepening 0.05 m/s
        _at(tracker, 0.1 * k).update(_reading(2.0 + 0.005 * k), 8.0)
    assert tracker.seabed_depth_m is not None
    assert 10.495 - 0.05 < tracker.seabed_depth_m < 10.495       # lags by ≈ 0.64 s × 0.05 m/s
    assert tracker.seabed_rate_m_s == pytest.approx(0.05, rel=0.05)


def test_distance_sensor_is_forwarded_in_extra3_as_ardusub_does() -> None:
    stream = next(s for s in STREAMS if s.msg_id == mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR)
    assert stream.group == "EXTRA3"
    status = telemetry.VehicleStatus(time_boot_s=3.0, custom_mode=21, armed=True,
                                     system_status=mavlink2.MAV_STATE_ACTIVE)
    assert stream.build(status) == []                                # no reading yet
    (msg,) = stream.build(telemetry.VehicleStatus(
        time_boot_s=3.0, custom_mode=21, armed=True, system_status=mavlink2.MAV_STATE_ACTIVE,
        rangefinder=_reading(2.04, 97), rangefinder_span_m=(0.5, 30.0)))
    decoded = mavlink2.MAVLink(None).decode(bytearray(msg.pack(mavlink2.MAVLink(None))))
    assert (decoded.time_boot_ms, decoded.current_distance, decoded.min_distance,
            decoded.max_distance, decoded.orientation, decoded.signal_quality) == (
        3000, 204, 50, 3000, 25, 97)


def test_surftrak_is_refused_without_a_healthy_rangefinder_and_takes_the_range_on_entry(
) -> None:
    tracker = _tracker()
    surftrak = build_modes(lambda item: (item.x, item.y, item.z), tracker)[
        MODE_NUMBERS["SURFTRAK"]]
    assert surftrak.refusal(estimate(time_s=0.0)) == "SURFTRAK needs a healthy rangefinder"
    for k in range(3):
        _at(tracker, 0.1 * k).update(_reading(2.0), 5.0)
    assert surftrak.refusal(estimate(time_s=0.2)) is None
    assert surftrak.refusal(estimate(time_s=0.2, depth_ok=False)) == (
        "SURFTRAK needs a depth estimate")
    events = EventQueue()
    surftrak.enter(ModeContext(0.2, 0.02, estimate(time_s=0.2), PilotInput(),
                               ModeConfig.from_params({}), (100.0,) * 6, events))
    assert [e.text for e in events.drain()] == ["rangefinder target is 2.00 meters"]


def test_the_throttle_moves_surftraks_altitude_target_by_the_depth_the_pilot_changed() -> None:
    """5 m deep over a seabed at 7 m: the pilot climbs for 2 s (the vehicle following its
    target exactly), releases, and the target is the new altitude; tracking goes on from it."""
    tracker = _tracker()
    surftrak = build_modes(lambda item: (item.x, item.y, item.z), tracker)[
        MODE_NUMBERS["SURFTRAK"]]
    assert isinstance(surftrak, Surftrak)
    depth, now = 5.0, 0.0
    for k in range(3):
        now = 0.1 * k
        _at(tracker, now).update(_reading(7.0 - depth), depth)
    ctx = ModeContext(now, 0.02, estimate(time_s=now, depth_m=depth), PilotInput(),
                      ModeConfig.from_params({}), (100.0,) * 6, EventQueue())
    surftrak.enter(ctx)
    assert surftrak.altitude_target_m == pytest.approx(2.0)
    for k in range(1, 151):                    # 2 s of full climb, then 1 s released
        ctx.now_s = now = 0.2 + 0.02 * k
        ctx.pilot = PilotInput(z=1.0) if k <= 100 else PilotInput()
        ctx.estimate = estimate(time_s=now, depth_m=depth)
        _at(tracker, now)
        if k % 5 == 0:
            tracker.update(_reading(7.0 - depth), depth)
        setpoints = surftrak.run(ctx)
        assert setpoints.depth_m is not None
        depth = setpoints.depth_m
    assert depth < 4.3 and surftrak.tracking                       # it climbed, and tracks
    assert surftrak.altitude_target_m == pytest.approx(7.0 - depth, abs=0.01)
