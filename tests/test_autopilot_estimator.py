"""The estimator against the real simulator's sensors: the plant moves under a scripted thrust in
a 0.3 m/s current, its noisy samples go through the real MAVLink encoding over UDP on 127.0.0.1
into the autopilot's SensorReceiver, and the estimate is compared with the plant's true state.

One 150 s run (module fixture) carries every event, so each test reads its own stretch of it:

- 0–40 s nominal; the first USBL fix sent at or after 30 s is moved 20 m north (an outlier);
- 40–70 s no USBL (dead reckoning on the DVL);
- 70–100 s nominal;
- 100–130 s neither USBL nor DVL (the position must be declared not ok);
- 130–150 s nominal;
- throughout, one sample in 200 has one of its fields replaced by NaN or ±inf before encoding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from autopilot.allocation import ThrustAllocator
from autopilot.estimator import (
    PARAMETERS,
    SENSORS,
    Estimator,
    EstimatorConfig,
    NavEstimate,
)
from autopilot.params import NAME_MAX_CHARS
from autopilot.sensors import (
    DvlMeasurement,
    ImuMeasurement,
    SensorReceiver,
    UsblMeasurement,
)
from hal.frames import wrap_pi
from hal.vehicle import load_vehicle
from mission.geodesy import GeodeticOrigin, geodetic, local_ned
from sim_bridge import sensor_link as sim_link
from sim_bridge.current import SeaCurrent
from sim_bridge.sensors import DvlSample, ImuSample, UsblFix
from sim_bridge.simulator import Simulator, SimulatorConfig
from tests.ports import free_udp_port

DURATION_S = 150.0
OUTLIER_AT_S = 30.0
USBL_OUT = (40.0, 70.0)
ALL_OUT = (100.0, 130.0)
ORIGIN = (54.5333, 18.5667)
NAN_EVERY = 200


@dataclass
class Run:
    """What the run recorded, one row per frame."""

    t: list[float] = field(default_factory=list)
    truth: list[tuple[float, ...]] = field(default_factory=list)
    estimates: list[NavEstimate] = field(default_factory=list)
    frames: list[list] = field(default_factory=list)
    finite: bool = True
    corrupted: dict[str, int] = field(default_factory=dict)
    estimator: Estimator | None = None
    link_rejected: dict[str, int] = field(default_factory=dict)

    def rows(self, start_s: float, end_s: float) -> list[int]:
        return [i for i, t in enumerate(self.t) if start_s <= t < end_s]

    def errors(self, start_s: float, end_s: float) -> dict[str, np.ndarray]:
        rows = self.rows(start_s, end_s)
        out: dict[str, list[float]] = {"position": [], "depth": [], "heading": [], "u": [],
                                       "roll": [], "pitch": []}
        for i in rows:
            s, e = self.truth[i], self.estimates[i]
            out["position"].append(math.hypot(e.north_m - s[0], e.east_m - s[1]))
            out["depth"].append(e.depth_m - s[2])
            out["heading"].append(wrap_pi(e.yaw_rad - s[5]))
            out["u"].append(e.u_m_s - s[6])
            out["roll"].append(e.roll_rad - s[3])
            out["pitch"].append(e.pitch_rad - s[4])
        return {k: np.array(v) for k, v in out.items()}


def _inside(t: float, span: tuple[float, float]) -> bool:
    return span[0] <= t < span[1]


_CORRUPTIONS = [
    (ImuSample, "accel_m_s2", "HIL_SENSOR"), (ImuSample, "gyro_rad_s", "HIL_SENSOR"),
    (ImuSample, "mag_gauss", "HIL_SENSOR.mag"), (ImuSample, "abs_pressure_hpa",
                                                 "HIL_SENSOR.pressure"),
    (ImuSample, "temperature_c", "HIL_SENSOR.temperature"),
    (DvlSample, "position_delta_m", "VISION_POSITION_DELTA"),
    (DvlSample, "confidence_pct", "VISION_POSITION_DELTA"),
    (UsblFix, "alt_m", "GPS_INPUT"), (UsblFix, "horiz_accuracy_m", "GPS_INPUT"),
]


def _corrupt(sample, bad: float, axis: int, name: str):
    value = getattr(sample, name)
    if isinstance(value, tuple):
        value = tuple(bad if i == axis % 3 else v for i, v in enumerate(value))
    else:
        value = bad
    return sample._replace(**{name: value})


def _thrust_pattern(t: float, state) -> np.ndarray:
    """τ (N, N·m): surge with a slow weave, depth held on the truth near 20 m (a script, not
    the controller under test)."""
    z, w = state[2], state[8]
    X = 60.0 + 30.0 * math.sin(0.05 * t)
    Y = 15.0 * math.sin(0.11 * t)
    Z = 17.0 + 200.0 * (20.0 - z) - 300.0 * w
    N = 12.0 * math.sin(0.07 * t) - 40.0 * state[11]
    return np.array([X, Y, Z, 0.0, 0.0, N])


@pytest.fixture(scope="module")
def run() -> Run:
    return simulate()


def simulate() -> Run:
    """The scripted 150 s run of the module docstring, through the real link."""
    vehicle = load_vehicle("ukwial")
    sim = Simulator(vehicle, SimulatorConfig(
        seed=7, eta0=(10.0, 10.0, 20.0, 0.0, 0.0, 0.3), record_truth=False,
        current=SeaCurrent.constant(0.3, 135.0)))
    allocator = ThrustAllocator.from_vehicle(vehicle)
    port = free_udp_port()
    receiver = SensorReceiver(f"udpin:127.0.0.1:{port}", *ORIGIN)
    sender = sim_link.SensorSender(f"udpout:127.0.0.1:{port}")
    estimator = Estimator(EstimatorConfig.from_params({}))
    out = Run(estimator=estimator)
    rng = np.random.default_rng(1)
    bad_values = (math.nan, math.inf, -math.inf)
    frames = round(DURATION_S / sim.frame_s)
    count = 0
    try:
        for k in range(frames):
            t = sim.t_s
            state = sim.plant.state
            samples = []
            for s in sim.sense():
                if isinstance(s, UsblFix) and (_inside(t, USBL_OUT) or _inside(t, ALL_OUT)):
                    continue
                if isinstance(s, DvlSample) and _inside(t, ALL_OUT):
                    continue
                if isinstance(s, UsblFix) and 0.0 <= t - OUTLIER_AT_S < 1.0:
                    north, east = _usbl_north_east(s)
                    lat, lon, _ = geodetic(north + 20.0, east, 0.0, GeodeticOrigin(*ORIGIN))
                    s = s._replace(lat_deg=lat, lon_deg=lon)
                count += 1
                kinds = [c for c in _CORRUPTIONS if isinstance(s, c[0])]
                if count % NAN_EVERY == 0 and kinds:
                    _, name, counted = kinds[int(rng.integers(len(kinds)))]
                    if name != "mag_gauss" or s.fields_updated & 0x1C0:
                        if name not in ("abs_pressure_hpa", "temperature_c") \
                                or s.fields_updated & 0x200:
                            s = _corrupt(s, bad_values[count % 3], count, name)
                            out.corrupted[counted] = out.corrupted.get(counted, 0) + 1
                samples.append(s)
            sender.send(samples)
            frame = receiver.wait_for_frame(2.0)
            assert receiver.frame_time_s is not None and abs(receiver.frame_time_s - t) < 1e-6
            out.frames.append(frame)
            for m in frame:
                estimator.process(m)
            e = estimator.estimate()
            x = estimator.kf.x
            if not (np.isfinite(x).all() and np.isfinite(estimator.kf.P).all()):
                out.finite = False
            out.t.append(t)
            out.truth.append(state)
            out.estimates.append(e)
            sim.step([th.command_for_thrust(f) for th, f in
                      zip(vehicle.thrusters, allocator.allocate(_thrust_pattern(t, state)).thrust_n,
                          strict=True)])
            del k
        out.link_rejected = receiver.counters().rejected
    finally:
        sender.close()
        receiver.close()
    return out


def _usbl_north_east(fix: UsblFix) -> tuple[float, float]:
    north, east, _ = local_ned(fix.lat_deg, fix.lon_deg, 0.0, GeodeticOrigin(*ORIGIN))
    return north, east


def test_position_depth_and_heading_follow_the_truth_in_a_current(run):
    e = run.errors(10.0, 40.0)
    assert np.sqrt(np.mean(e["position"] ** 2)) < 0.5
    assert e["position"].max() < 1.0
    assert np.abs(e["heading"]).max() < math.radians(2.0)
    assert np.abs(e["depth"]).max() < 0.03
    assert np.abs(e["u"]).max() < 0.1
    last = run.estimates[run.rows(39.0, 40.0)[-1]]
    assert last.position_ok and last.depth_ok and last.heading_ok and last.velocity_ok


def test_the_run_is_not_trivial(run):
    # tens of metres over ground, turning through every heading, at up to about 1 m/s
    north, east = (np.array([s[i] for s in run.truth]) for i in (0, 1))
    assert np.hypot(np.diff(north), np.diff(east)).sum() > 60.0
    headings = np.array([s[5] for s in run.truth])
    assert headings.max() - headings.min() > math.radians(300.0)
    assert max(math.hypot(s[6], s[7]) for s in run.truth) > 0.7


def test_a_20_m_usbl_outlier_is_gated_out(run):
    assert run.estimator is not None
    assert run.estimator.counters()["usbl"].rejected_gate == 1
    before = run.errors(OUTLIER_AT_S - 2.0, OUTLIER_AT_S)["position"]
    after = run.errors(OUTLIER_AT_S, OUTLIER_AT_S + 5.0)["position"]
    assert after.max() < before.max() + 0.2  # no jump toward the outlier


def test_a_30_s_usbl_outage_is_dead_reckoned_on_the_dvl(run):
    rows = run.rows(*USBL_OUT)
    sigma = np.array([run.estimates[i].position_sigma_m for i in rows])
    each_second = sigma[::400]
    assert np.all(np.diff(each_second) > 0.0), "the covariance must grow without fixes"
    assert sigma[-1] > 1.5 * sigma[0]
    e = run.errors(*USBL_OUT)
    assert e["position"].max() < 1.0
    assert e["position"][-1] < 3.0 * sigma[-1]  # the covariance is honest about the drift
    assert all(run.estimates[i].position_ok for i in rows)  # the DVL keeps it usable
    assert all(run.estimates[i].velocity_ok for i in rows)
    back = run.rows(USBL_OUT[1] + 5.0, USBL_OUT[1] + 30.0)
    # dead-reckoned on a DVL with no bias (the simulator's), σ grows by its noise and the
    # heading's only: 0.18 m after 30 s, against 0.15 m with fixes
    assert max(run.estimates[i].position_sigma_m for i in back) < 0.9 * sigma[-1]
    assert run.errors(USBL_OUT[1] + 5.0, USBL_OUT[1] + 30.0)["position"].max() < 0.6


def test_without_usbl_and_dvl_position_is_declared_not_ok_and_recovers(run):
    rows = run.rows(*ALL_OUT)
    ok = [run.estimates[i].position_ok for i in rows]
    assert ok[0] and not ok[-1]
    lost = rows[ok.index(False)]
    assert run.estimates[lost].position_sigma_m > 2.0  # EK3_POS_OK_M
    # once declared lost, the truth is indeed worse than when it was ok
    e = run.errors(*ALL_OUT)["position"]
    assert e[-1] > e[0]
    assert not run.estimates[rows[-1]].velocity_ok
    assert run.estimates[rows[-1]].depth_ok and run.estimates[rows[-1]].heading_ok
    back = run.rows(ALL_OUT[1] + 10.0, DURATION_S)
    assert all(run.estimates[i].position_ok for i in back)
    assert run.errors(ALL_OUT[1] + 10.0, DURATION_S)["position"].max() < 1.0


def test_heading_within_2_degrees_and_depth_within_3_cm_all_run(run):
    e = run.errors(5.0, DURATION_S)
    assert np.abs(e["heading"]).max() < math.radians(2.0)
    assert np.abs(e["depth"]).max() < 0.03
    assert np.abs(e["roll"]).max() < math.radians(1.0)
    assert np.abs(e["pitch"]).max() < math.radians(1.0)


def test_non_finite_fields_never_reach_the_state(run):
    assert run.finite
    # every corrupted sample was refused by the link, none reached the estimator
    assert run.link_rejected == run.corrupted
    assert sum(run.corrupted.values()) > 100
    assert len(run.corrupted) >= 5
    counters = run.estimator.counters()
    assert all(counters[name].rejected_nonfinite == 0 for name in SENSORS)


# ------------------------------------------------------------------ the estimator on its own

def _level_imu(t: float, **changes) -> ImuMeasurement:
    m = ImuMeasurement(t, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0), (0.172, 0.018, 0.472), 10.0,
                       10.0)
    return replace(m, **changes)


def _settled() -> Estimator:
    est = Estimator()
    for k in range(400):
        t = k / 400.0
        est.process(_level_imu(t))
        if k % 80 == 79:
            est.process(DvlMeasurement(t, (0.0, 0.0, 0.0), 0.2, 1.0))
        if k == 399:
            est.process(UsblMeasurement(t, 5.0, -3.0, None, 0.5))
    return est


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_measurements_are_refused_and_counted(bad):
    est = _settled()
    x, P = est.kf.x.copy(), est.kf.P.copy()
    t = est.time_s + 0.0025
    cases = [
        ("imu", _level_imu(t, accel_m_s2=(bad, 0.0, -9.8))),
        ("imu", _level_imu(t, gyro_rad_s=(0.0, 0.0, bad))),
        ("imu", _level_imu(bad)),
        ("dvl", DvlMeasurement(t, (bad, 0.0, 0.0), 0.2, 1.0)),
        ("dvl", DvlMeasurement(t, (0.0, 0.0, 0.0), 0.2, bad)),
        ("usbl", UsblMeasurement(t, bad, 0.0, None, 0.5)),
        ("usbl", UsblMeasurement(t, 0.0, 0.0, None, bad)),
    ]
    before = est.counters()
    for _, m in cases:
        assert est.process(m) is False, m
    after = est.counters()
    for sensor in ("imu", "dvl", "usbl"):
        expected = sum(1 for s, _ in cases if s == sensor)
        assert after[sensor].rejected_nonfinite - before[sensor].rejected_nonfinite == expected
    assert np.array_equal(est.kf.x, x) and np.array_equal(est.kf.P, P)
    # parts of an IMU sample: the sample is used, the bad part is refused
    assert est.process(_level_imu(t, mag_gauss=(bad, 0.0, 0.4), depth_m=bad)) is True
    final = est.counters()
    assert final["mag"].rejected_nonfinite == 1 and final["depth"].rejected_nonfinite == 1
    assert np.isfinite(est.kf.x).all()


def test_implausible_measurements_are_refused_and_counted():
    est = _settled()
    t = est.time_s
    assert not est.process(DvlMeasurement(t, (0.1, 0.0, 0.0), 0.2, 0.0))  # bottom lock lost
    assert not est.process(DvlMeasurement(t, (25.0, 0.0, 0.0), 0.2, 1.0))
    assert not est.process(UsblMeasurement(t - 1.0, 5.0, -3.0, None, 0.5))  # out of order
    est.process(_level_imu(t + 0.0025, depth_m=-50.0))
    counters = est.counters()
    assert counters["dvl"].rejected_implausible == 2
    assert counters["usbl"].rejected_implausible == 1
    assert counters["depth"].rejected_implausible == 1


def test_a_persistent_usbl_offset_resets_the_position_after_ek3_pos_rst_s():
    est = _settled()
    t0 = est.time_s
    accepted = est.counters()["usbl"].accepted
    k = 0
    while est.time_s < t0 + 12.0:
        k += 1
        t = t0 + k / 400.0
        est.process(_level_imu(t))
        if k % 80 == 0:
            est.process(DvlMeasurement(t, (0.0, 0.0, 0.0), 0.2, 1.0))
        if k % 400 == 0:
            est.process(UsblMeasurement(t, 35.0, -3.0, None, 0.5))
    e = est.estimate()
    assert est.counters()["usbl"].rejected_gate == 11  # 10 s from the first to the last
    assert est.counters()["usbl"].accepted >= accepted + 1
    assert e.north_m == pytest.approx(35.0, abs=1.0) and e.position_ok


def test_health_needs_each_sensor_first():
    est = Estimator()
    est.process(_level_imu(0.0, mag_gauss=None, depth_m=None))
    e = est.estimate()
    assert not (e.position_ok or e.depth_ok or e.heading_ok or e.velocity_ok)
    est = _settled()
    e = est.estimate()
    assert e.position_ok and e.depth_ok and e.heading_ok and e.velocity_ok
    assert (e.north_m, e.east_m, e.depth_m) == pytest.approx((5.0, -3.0, 10.0), abs=0.05)
    assert e.yaw_rad == pytest.approx(0.0, abs=math.radians(0.5))


def test_parameters_are_ardupilot_style_and_build_the_config():
    names = [p.name for p in PARAMETERS]
    assert len(names) == len(set(names))
    assert all(len(n) <= NAME_MAX_CHARS for n in names)
    assert EstimatorConfig.from_params({}) == EstimatorConfig()
    c = EstimatorConfig.from_params({"GPS_DELAY_MS": 250, "EK3_POS_I_GATE": 300,
                                     "EK3_YAW_OK_DEG": 10.0, "VISO_QUAL_MIN": 50})
    assert c.usbl_latency_s == 0.25 and c.usbl_gate_sigma == 3.0
    assert c.heading_ok_rad == pytest.approx(math.radians(10.0))
    assert c.dvl_confidence_min == 0.5


def _straight_run(config: EstimatorConfig, seconds: float = 20.0) -> tuple[float, float]:
    """1 m/s north at heading 0 (DVL), USBL fixes of where the vehicle was 0.5 s before their
    stamp; returns (estimated north − true north, velocity bias north) at the end."""
    est = Estimator(config)
    k = 0
    t = 0.0
    while t < seconds:
        t = k / 400.0
        est.process(_level_imu(t))
        if k % 80 == 0 and k:
            est.process(DvlMeasurement(t, (1.0, 0.0, 0.0), 0.2, 1.0))
        if k % 400 == 200:
            est.process(UsblMeasurement(t, t - 0.5, 0.0, None, 0.5))
        k += 1
    e = est.estimate()
    return e.north_m - t, e.current_north_m_s


def test_usbl_latency_is_compensated_by_applying_the_fix_at_its_time():
    error, bias = _straight_run(EstimatorConfig.from_params({}))
    assert abs(error) < 0.02 and abs(bias) < 0.005
    # told the fixes are current, the same filter lags the truth by most of the 0.5 m
    error, _ = _straight_run(EstimatorConfig.from_params({"GPS_DELAY_MS": 0}))
    assert error < -0.45
