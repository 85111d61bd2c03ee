"""The thrust-limit watch: a DOF (or the speed of a leg) cut for more than THR_LIM_TIME is said
once, with its share, and said over once it has been met for THR_LIM_CLEAR."""

from __future__ import annotations

from autopilot.events import EventQueue
from autopilot.thrust_limit import ThrustLimitConfig, ThrustLimitWatch, dof_shares

REACH = (200.0, 200.0, 150.0, 30.0, 30.0, 40.0)


def _steps(watch: ThrustLimitWatch, start_s: float, seconds: float, demanded, achieved,
           speed_factor: float = 1.0, armed: bool = True) -> None:
    for k in range(round(seconds / 0.01)):
        watch.update(start_s + k * 0.01, demanded, achieved, REACH, speed_factor, armed=armed)


def _watch() -> tuple[ThrustLimitWatch, EventQueue]:
    events = EventQueue()
    return ThrustLimitWatch(ThrustLimitConfig.from_params({}), events), events


def test_a_cut_surge_is_said_once_after_a_second_with_its_share_and_over_once_met_10_s() -> None:
    watch, events = _watch()
    asked, given = [100.0, 0, 20.0, 0, 0, 5.0], [80.0, 0, 20.0, 0, 0, 5.0]
    _steps(watch, 0.0, 0.9, asked, given)
    assert not events.drain()                                   # not a second yet
    _steps(watch, 0.9, 5.0, asked, given)
    said = events.drain()
    assert [e.text for e in said] == ["Thrust limit: surge at 80 %"] and said[0].severity == 4
    assert 1.0 < said[0].time_s <= 1.02 and watch.shares[0] == 0.8
    _steps(watch, 5.9, 9.0, asked, asked)                     # met, not yet for 10 s
    _steps(watch, 14.9, 0.5, asked, given)
    assert not events.drain()
    _steps(watch, 15.4, 12.0, asked, asked)
    said = events.drain()
    assert [e.text for e in said] == ["Thrust limit over: surge"] and 25.4 < said[0].time_s < 25.5


def test_short_cuts_small_shortfalls_and_disarmed_demands_say_nothing() -> None:
    watch, events = _watch()
    for k in range(10):                          # 0.5 s cut, 0.5 s met, over and over
        _steps(watch, k * 1.0, 0.5, [100.0, 0, 0, 0, 0, 0], [50.0, 0, 0, 0, 0, 0])
        _steps(watch, k * 1.0 + 0.5, 0.5, [100.0, 0, 0, 0, 0, 0], [100.0, 0, 0, 0, 0, 0])
    _steps(watch, 10.0, 3.0, [0, 0, 0, 0.2, 0, 0], [0, 0, 0, 0.1, 0, 0])  # 0.1 N·m of 30
    _steps(watch, 13.0, 3.0, [100.0, 0, 0, 0, 0, 0], [10.0, 0, 0, 0, 0, 0], armed=False)
    assert not events.drain()


def test_a_leg_slowed_to_the_speed_that_fits_is_said() -> None:
    watch, events = _watch()
    _steps(watch, 0.0, 2.0, [100.0, 0, 0, 0, 0, 0], [100.0, 0, 0, 0, 0, 0], speed_factor=0.6)
    assert [e.text for e in events.drain()] == ["Thrust limit: speed at 60 %"]


def test_shares_are_clipped_to_what_was_asked() -> None:
    assert dof_shares([10.0, -10.0, 0.0, 5.0, 1.0, -2.0],
                      [5.0, 5.0, 3.0, 7.0, 1.0, -1.0]) == [0.5, 0.0, 1.0, 1.0, 1.0, 0.5]
