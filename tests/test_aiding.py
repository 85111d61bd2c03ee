"""The DVL aiding watch (``autopilot/aiding.py``) on the estimator seam: what the pilot hears of
the DVL and when, on the loop's clock, with a filter that fuses a report when its confidence
is at least 10 % (as VISO_QUAL_MIN's default)."""

from __future__ import annotations

from autopilot.aiding import DVL_LOST_S, DVL_LOST_TEXT, AidingWatch
from autopilot.events import EventQueue, Severity
from autopilot.sensors import DvlMeasurement, ImuMeasurement
from hal.timing import LockstepClock


class _Filter:
    """The estimator seam: takes a DVL report with confidence ≥ 0.1, every other measurement."""

    def __init__(self) -> None:
        self.seen: list[object] = []

    def process(self, m: object) -> bool:
        self.seen.append(m)
        return not isinstance(m, DvlMeasurement) or m.confidence >= 0.1

    def estimate(self) -> str:
        return "the estimate"

    def counters(self) -> dict[str, int]:
        return {"dvl": len(self.seen)}


def _dvl(t_s: float, confidence: float) -> DvlMeasurement:
    return DvlMeasurement(t_s, (0.0, 0.0, 0.0), 0.2, confidence)


def test_the_dvl_is_lost_a_second_after_its_last_fused_report_and_regained_at_the_next() -> None:
    clock, events, inner = LockstepClock(), EventQueue(), _Filter()
    watch = AidingWatch(inner, events, clock)
    said: list[tuple[float, int, str]] = []

    def step(t_s: float, *measurements: object) -> None:
        clock.set_s(t_s)
        for m in measurements:
            watch.process(m)
        assert watch.estimate() == "the estimate"
        said.extend((e.time_s, e.severity, e.text) for e in events.drain())

    imu = ImuMeasurement(0.0, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0), None, None, None)
    for k in range(30):        # 3 s of no lock from the start: nothing was lost, nothing said
        step(0.1 * k, imu, *([_dvl(0.1 * k, 0.0)] if k % 2 == 0 else []))
    assert said == [] and not watch.lost
    step(3.0, _dvl(3.0, 0.9))                              # the first fused report
    for k in range(1, 10):                                  # lock lost: refused reports
        step(3.0 + 0.1 * k, _dvl(3.0 + 0.1 * k, 0.0))
    assert said == [] and not watch.lost                    # 0.9 s: not yet
    step(3.0 + DVL_LOST_S)
    assert said == [(3.0 + DVL_LOST_S, Severity.WARNING, DVL_LOST_TEXT)] and watch.lost
    step(6.0, _dvl(6.0, 0.05))                              # still below VISO_QUAL_MIN
    step(7.5, _dvl(7.5, 0.5))
    assert said[1:] == [(7.5, Severity.INFO, "EKF3 IMU0 DVL regained after 4.5 s")]
    assert not watch.lost and watch.counters() == {"dvl": len(inner.seen)}
    assert len([m for m in inner.seen if isinstance(m, DvlMeasurement)]) == 15 + 1 + 9 + 2
