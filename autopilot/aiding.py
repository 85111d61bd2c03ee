"""The DVL's aiding of the navigation filter as the pilot hears of it: the DVL is lost when the
filter has fused none of its velocities for :data:`DVL_LOST_S`, and regained at the next one.

Imports ``autopilot.events``, ``autopilot.sensors`` and ``hal.timing``; never the loop or
``sim_bridge``. :class:`AidingWatch` is the estimator seam (``autopilot.seams.NavEstimator``)
around the real estimator: every measurement (and the thrusts) still goes to it unchanged, the
watch only notes which DVL reports the filter took (``process`` returned True) and says, on the
loop's clock,

- :data:`DVL_LOST_TEXT` (WARNING) once the last fused DVL velocity is :data:`DVL_LOST_S` old,
  whatever the cause: bottom lock lost (confidence under ``VISO_QUAL_MIN``: above the DVL's
  range, too close to the seabed, a steep turn), no reports at all (the instrument or its link
  down), reports gated out or refused (stuck, non-finite);
- :data:`DVL_REGAINED_TEXT` (INFO) with how long it was lost, at the first fused one after.

ArduPilot's EKF3 says "EKF3 IMU0 is using external nav data" and "EKF3 IMU0 stopped aiding";
it has no words for a DVL, so these follow its form: the core, the sensor, what happened. Nothing
is said before the DVL was first fused (a vehicle at the surface, above the DVL's range, has
not lost what it never had).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from autopilot.events import EventQueue, Severity
from autopilot.sensors import DvlMeasurement
from hal.timing import Clock

DVL_LOST_S = 1.0
"""No DVL velocity fused for this long (s; five reports at the usual 5 Hz) is a lost DVL."""
DVL_LOST_TEXT = "EKF3 IMU0 DVL lost"
"""What the pilot hears when the DVL is lost (WARNING)."""
DVL_REGAINED_TEXT = "EKF3 IMU0 DVL regained after {lost_s:.1f} s"
"""What the pilot hears when it is back (INFO): how long it was lost (s, from its last fused
report to this one)."""


class AidingWatch:
    """The estimator seam around ``estimator`` (see the module docstring): measurements and the
    estimate pass through; the DVL's loss and return are posted to ``events`` at ``clock``'s
    time. ``lost`` says whether the DVL counts as lost now."""

    def __init__(self, estimator: Any, events: EventQueue, clock: Clock) -> None:
        self.estimator = estimator
        self.events = events
        self.clock = clock
        self.lost = False
        self._fused_s: float | None = None
        """Loop time (s) of the last fused DVL report (None: none yet)."""

    def process(self, m: Any) -> bool:
        """``m`` to the estimator; a fused DVL report ends a loss (and says so)."""
        fused: bool = self.estimator.process(m)
        if fused and isinstance(m, DvlMeasurement):
            now = self.clock.now_s()
            if self.lost and self._fused_s is not None:
                self.lost = False
                self.events.post(now, Severity.INFO,
                                 DVL_REGAINED_TEXT.format(lost_s=now - self._fused_s))
            self._fused_s = now
        return fused

    def thrust(self, thrusts_n: Sequence[float], driven: bool, p_diag: Sequence[float],
               known_n: Sequence[float]) -> None:
        """The thrusts commanded, to the estimator (its vehicle model's input, unchanged)."""
        self.estimator.thrust(thrusts_n, driven, p_diag, known_n)

    def estimate(self) -> Any:
        """The estimator's estimate; a DVL unfused for :data:`DVL_LOST_S` is said lost first."""
        if not self.lost and self._fused_s is not None:
            now = self.clock.now_s()
            if now - self._fused_s >= DVL_LOST_S:
                self.lost = True
                self.events.post(now, Severity.WARNING, DVL_LOST_TEXT)
        return self.estimator.estimate()

    def counters(self) -> Any:
        """The estimator's counters per sensor (``autopilot.estimator.Estimator.counters``)."""
        return self.estimator.counters()
