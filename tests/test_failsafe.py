"""Each failsafe fires within its timeout as configured, takes its action, says so, and clears."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from autopilot.events import EventQueue, Severity
from autopilot.failsafe import EKF_DEBOUNCE_S, Action, FailsafeConfig, Failsafes
from autopilot.sensors import BatteryMeasurement


@dataclass(frozen=True)
class Health:
    position_ok: bool = True
    depth_ok: bool = True
    velocity_ok: bool = True
    position_sigma_m: float = 0.2


def _run(fs: Failsafes, start: float, end: float, dt: float = 0.01, **kw) -> dict[float, list]:
    """Update every ``dt`` from ``start`` to ``end``; the times at which actions fired."""
    fired: dict[float, list] = {}
    args = dict(armed=True, estimate=Health(), needs_position=False, needs_depth=False,
                lost_dofs=())
    args.update(kw)
    n = round((end - start) / dt)
    for k in range(n + 1):
        t = start + k * dt
        actions = fs.update(t, **args)
        if actions:
            fired[round(t, 6)] = actions
    return fired


def _failsafes(**params: float) -> tuple[Failsafes, EventQueue]:
    """Failsafes with ``params``; the pilot-input one off unless asked for (it would fire in
    every test that sends no pilot input)."""
    events = EventQueue()
    values = {"FS_PILOT_INPUT": 0, **params}
    return Failsafes(FailsafeConfig.from_params(values), events), events


@pytest.mark.parametrize("enable, action", [(1, Action.WARN), (2, Action.DISARM),
                                            (3, Action.DEPTH_HOLD), (4, Action.SURFACE)])
def test_gcs_failsafe_fires_after_its_timeout_with_its_action(enable: int,
                                                              action: Action) -> None:
    fs, events = _failsafes(FS_GCS_ENABLE=enable, FS_GCS_TIMEOUT=2.0)
    assert _run(fs, 0.0, 5.0) == {}                      # never heard a GCS: nothing to lose
    fs.gcs_heartbeat(5.0)
    fired = _run(fs, 5.0, 10.0)
    assert list(fired) == [7.01] and fired[7.01] == [action]
    assert "GCS failsafe" in events.drain()[-1].text
    fs.gcs_heartbeat(10.0)
    _run(fs, 10.0, 10.1)
    assert "gcs" not in fs.active and events.drain()[-1].text == "GCS heartbeat back"


def test_gcs_failsafe_off_and_disarmed_never_fire() -> None:
    fs, _ = _failsafes(FS_GCS_ENABLE=0)
    fs.gcs_heartbeat(0.0)
    assert _run(fs, 0.0, 20.0) == {}
    fs, _ = _failsafes(FS_GCS_ENABLE=2)
    fs.gcs_heartbeat(0.0)
    assert _run(fs, 0.0, 20.0, armed=False) == {}


def test_pilot_input_failsafe_counts_from_arming_and_centres_or_disarms() -> None:
    fs, events = _failsafes(FS_PILOT_INPUT=1, FS_PILOT_TIMEOUT=1.0)
    fired = _run(fs, 0.0, 3.0)
    assert min(fired) == pytest.approx(1.01) and fired[min(fired)] == [Action.NEUTRAL_PILOT]
    said = events.drain()
    assert [(e.severity, e.text) for e in said] == [(Severity.CRITICAL, "Lost manual control")]
    fs.pilot_input(3.0)
    assert _run(fs, 3.0, 3.5) == {} and "pilot" not in fs.active
    assert len(events) == 0  # cleared without a word, as ArduSub does
    fs, _ = _failsafes(FS_PILOT_INPUT=2, FS_PILOT_TIMEOUT=0.5)
    fs.pilot_input(0.0)
    fired = _run(fs, 0.0, 2.0)
    assert list(fired) == [0.51] and fired[0.51] == [Action.DISARM]


@pytest.mark.parametrize("enable, expected", [(0, {}), (1, {2.0: [Action.WARN]}),
                                              (2, {2.0: [Action.SURFACE]})])
def test_leak_failsafe_fires_on_the_first_wet_reading(enable: int, expected: dict) -> None:
    fs, events = _failsafes(FS_LEAK_ENABLE=enable)
    _run(fs, 0.0, 1.99)
    fs.leak(True)
    fs.leak(False)                  # latched: a dry reading later does not clear a leak
    assert _run(fs, 2.0, 3.0) == expected
    assert ("leak" in fs.active) == bool(enable)


def test_battery_failsafes_by_voltage_with_timer_and_by_charge_left() -> None:
    fs, events = _failsafes(BATT_LOW_VOLT=14.0, BATT_LOW_TIMER=2.0, BATT_FS_LOW_ACT=3,
                            BATT_CAPACITY=1000.0, BATT_CRT_MAH=100.0, BATT_FS_CRT_ACT=2)
    fs.battery(BatteryMeasurement(0.0, 13.5, 10.0, 500.0, 50.0))
    fired = _run(fs, 0.0, 3.0)
    assert list(fired) == [2.0] and fired[2.0] == [Action.SURFACE]
    fs.battery(BatteryMeasurement(3.0, 13.5, 10.0, 950.0, 5.0))
    fired = _run(fs, 3.0, 3.1)
    assert fired == {3.0: [Action.DISARM]}
    assert {"battery_low", "battery_critical"} <= fs.active
    texts = [e.text for e in events.drain()]
    assert texts == ["Battery low", "Battery critical"]


def test_ekf_failsafe_needs_one_second_of_bad_estimate_in_a_mode_that_uses_it() -> None:
    fs, events = _failsafes(FS_EKF_ACTION=3, FS_EKF_THRESH=0.8, WP_RADIUS=1.0)
    bad = Health(position_ok=False)
    assert _run(fs, 0.0, 5.0, estimate=bad, needs_position=False) == {}
    fired = _run(fs, 5.0, 8.0, estimate=bad, needs_position=True)
    assert list(fired) == [pytest.approx(5.0 + EKF_DEBOUNCE_S)]
    assert list(fired.values())[0] == [Action.DEPTH_HOLD]
    fs, _ = _failsafes(FS_EKF_ACTION=2, FS_EKF_THRESH=0.8, WP_RADIUS=1.0)
    fired = _run(fs, 0.0, 3.0, estimate=Health(position_sigma_m=0.9), needs_position=True)
    assert list(fired.values()) == [[Action.DISARM]]


def test_ekf_failsafe_counts_a_lost_velocity_in_a_mode_that_holds_position() -> None:
    # a DVL without bottom lock: the position is still good, the velocity is not (ArduSub's EKF
    # check looks at the velocity variance too)
    fs, _ = _failsafes(FS_EKF_ACTION=3)
    blind = Health(velocity_ok=False)
    assert _run(fs, 0.0, 5.0, estimate=blind, needs_position=False, needs_depth=True) == {}
    fired = _run(fs, 5.0, 8.0, estimate=blind, needs_position=True)
    assert list(fired) == [pytest.approx(5.0 + EKF_DEBOUNCE_S)]
    assert list(fired.values()) == [[Action.DEPTH_HOLD]]


@pytest.mark.parametrize("value, action", [(0, Action.WARN), (1, Action.HOLD),
                                           (2, Action.SURFACE)])
def test_lost_dof_failsafe_takes_the_configured_action(value: int, action: Action) -> None:
    fs, events = _failsafes(FS_DOF_ACTION=value)
    assert _run(fs, 0.0, 1.0) == {}
    fired = _run(fs, 1.0, 1.5, lost_dofs=("Y", "N"))
    assert fired == {1.0: [action]}
    assert events.drain()[-1].text.startswith("Lost DOF Y N")


@dataclass(frozen=True)
class AtDepth(Health):
    depth_m: float = 5.0


def test_depth_error_warns_once_the_depth_is_off_and_not_closing_and_clears_back_within() -> None:
    fs, events = _failsafes(FS_DEPTH_ERR=0.5)
    # a commanded descent from the surface to 5 m at 0.5 m/s closes on its target: no warning
    for k in range(1001):
        fs.update(k * 0.01, armed=True, estimate=AtDepth(depth_m=min(5.0, 0.005 * k)),
                  needs_position=False, needs_depth=True, lost_dofs=(), depth_target_m=5.0)
    assert "depth" not in fs.active
    # risen to 4 m and staying there: said once, ERROR_STALL_S later
    fired = _run(fs, 10.0, 14.0, estimate=AtDepth(depth_m=4.0), depth_target_m=5.0)
    assert list(fired) == [12.0] and fired[12.0] == [Action.WARN]
    texts = [e.text for e in events.drain()]
    assert texts == ["Depth error: 1.0 m off target"]
    # closing again, still beyond the limit: no second word; back within: cleared
    _run(fs, 14.0, 15.0, estimate=AtDepth(depth_m=4.3), depth_target_m=5.0)
    assert "depth" in fs.active and not events.drain()
    _run(fs, 15.0, 15.5, estimate=AtDepth(depth_m=4.8), depth_target_m=5.0)
    assert [e.text for e in events.drain()] == ["Depth error cleared"]


def test_depth_error_is_off_at_zero_and_without_a_depth_target() -> None:
    fs, events = _failsafes(FS_DEPTH_ERR=0.0)
    _run(fs, 0.0, 5.0, estimate=AtDepth(depth_m=0.0), depth_target_m=5.0)
    fs2, events2 = _failsafes(FS_DEPTH_ERR=0.5)
    _run(fs2, 0.0, 5.0, estimate=AtDepth(depth_m=0.0), depth_target_m=None)
    assert not events.drain() and not events2.drain()


def test_position_error_warns_when_off_and_not_closing_and_a_stuck_force_loses_x_and_y() -> None:
    """Carried off at 0.3 m/s: said ERROR_STALL_S after passing FS_POS_ERR; with no failed
    thruster pushing that is all; with one pushing (``stuck``), X and Y are lost to it and
    FS_DOF_ACTION's hold is asked for, until no thruster pushes."""
    for pushed in (False, True):
        fs, events = _failsafes(FS_POS_ERR=5.0, FS_DOF_ACTION=1)
        drift = {}
        for k in range(3001):
            t = 0.01 * k
            actions = fs.update(t, armed=True, estimate=Health(), needs_position=True,
                                needs_depth=False, lost_dofs=(), stuck=[2] if pushed else [],
                                position_error_m=0.3 * t)
            if actions:
                drift[round(t, 6)] = actions
        texts = [e.text for e in events.drain()]
        assert list(drift) == [18.67]                  # 5 m at 16.67 s, not closing 2 s later
        assert texts[0] == "Position error: 5.6 m off target"
        if pushed:
            assert drift[18.67] == [Action.WARN, Action.HOLD]
            assert texts[1] == "Lost DOF X Y: stuck thruster 2" and "dof" in fs.active
            _run(fs, 30.0, 30.1, position_error_m=None, stuck=[])
            assert "dof" not in fs.active
        else:
            assert drift[18.67] == [Action.WARN] and texts == texts[:1]
    fs, events = _failsafes(FS_POS_ERR=5.0)       # a GUIDED run to a far target closes on it
    _run(fs, 0.0, 20.0, position_error_m=None)
    for k in range(2001):
        fs.update(0.01 * k, armed=True, estimate=Health(), needs_position=True,
                  needs_depth=False, lost_dofs=(), position_error_m=100.0 - 0.5 * 0.01 * k)
    assert not events.drain()
