"""The downward rangefinder (a Ping-style echo sounder) as ArduSub reads it: its readings
(DISTANCE_SENSOR → :class:`~autopilot.sensors.RangeMeasurement`), their health, and the seabed
depth they give the modes (SURFTRAK).

Imports ``autopilot.params``, ``autopilot.sensors`` and ``hal.timing``; never the loop or
``sim_bridge``.

Parameters by ArduSub's names (AP_RangeFinder, ``ArduSub/Parameters.cpp``): ``RNGFND1_TYPE``
(0 none, 10 MAVLink; 10 by default here, 0 in ArduSub, since the simulator sends one),
``RNGFND1_MIN`` / ``RNGFND1_MAX`` (m; the span used is the narrower of these and the one the
message gives, as AP_RangeFinder_MAVLink), ``RNGFND1_ORIENT`` (25, down: readings of another
orientation are not this rangefinder's), ``RNGFND_SQ_MIN`` (%: a reading of lower signal quality
is not good; an unknown quality passes) and ``SURFTRAK_DEPTH`` (cm, negative below the surface:
SURFTRAK keeps the vehicle deeper than this).

Health, as ArduSub's ``Sub::read_rangefinder`` and ``rangefinder_alt_ok``: a reading is good
when it lies in the span and its quality passes; the rangefinder is healthy after
:data:`GOOD_READINGS_FOR_HEALTH` good readings in a row, and :meth:`RangeTracker.ok` while it is
healthy and its last good reading arrived less than :data:`TIMEOUT_S` ago on the loop's clock
(never the sender's: a companion computer's ``time_boot_ms`` is its own).

The seabed depth (m, NED down) is the estimated depth plus the range, low-passed at
:data:`FILTER_HZ` (ArduSub's ``RANGEFINDER_WPNAV_FILT_HZ``); the filter restarts after
:data:`TIMEOUT_S` without a good reading. Departure from ArduSub, which low-passes the range
itself: we low-pass the seabed depth, since the seabed stays put while the vehicle climbs and
the range does not.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from autopilot.params import ParamDef, values_for
from autopilot.sensors import RangeMeasurement
from hal.timing import Clock

MAVLINK_TYPE = 10
"""``RNGFND1_TYPE`` of a rangefinder whose readings come as DISTANCE_SENSOR."""
DOWN = 25
"""MAV_SENSOR_ROTATION_PITCH_270: the sensor looks down."""
GOOD_READINGS_FOR_HEALTH = 3
"""ArduSub's ``RANGEFINDER_HEALTH_MAX``."""
TIMEOUT_S = 1.0
"""ArduSub's ``RANGEFINDER_TIMEOUT_MS``."""
FILTER_HZ = 0.25
"""Cut-off of the seabed depth's low-pass (Hz)."""

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("RNGFND1_TYPE", MAVLINK_TYPE, 0, 100, "", "Rangefinder 1 type: 0 none, 10 "
             "MAVLink (DISTANCE_SENSOR)", integer=True),
    ParamDef("RNGFND1_MIN", 0.2, 0.0, 100.0, "m", "Rangefinder 1 shortest distance used"),
    ParamDef("RNGFND1_MAX", 50.0, 0.1, 1000.0, "m", "Rangefinder 1 longest distance used"),
    ParamDef("RNGFND1_ORIENT", DOWN, 0, 100, "", "Rangefinder 1 orientation "
             "(MAV_SENSOR_ORIENTATION; 25 down)", integer=True),
    ParamDef("RNGFND_SQ_MIN", 90, 0, 100, "%", "Rangefinder signal quality below which a "
             "reading is not good", integer=True),
    ParamDef("SURFTRAK_DEPTH", -50.0, -10000.0, 0.0, "cm", "SURFTRAK keeps the vehicle deeper "
             "than this (negative: below the surface)"),
)


@dataclass(frozen=True)
class RangefinderConfig:
    """The rangefinder's parameters in SI units (m, %; ``surftrak_depth_m`` positive down)."""

    enabled: bool
    min_distance_m: float
    max_distance_m: float
    orientation: int
    quality_min_pct: int
    surftrak_depth_m: float

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> RangefinderConfig:
        """From parameter values (missing names take their defaults; see :data:`PARAMETERS`)."""
        v = values_for(PARAMETERS, values)
        return cls(enabled=v["RNGFND1_TYPE"] == MAVLINK_TYPE, min_distance_m=v["RNGFND1_MIN"],
                   max_distance_m=v["RNGFND1_MAX"], orientation=int(v["RNGFND1_ORIENT"]),
                   quality_min_pct=int(v["RNGFND_SQ_MIN"]),
                   surftrak_depth_m=-v["SURFTRAK_DEPTH"] / 100.0)


class RangeTracker:
    """The rangefinder's state: the latest reading, its health, the seabed's depth and rate.

    :meth:`update` takes each reading as it arrives, with the estimated depth then; ``clock`` is
    the loop's, which times the readings' health; :attr:`latest` is the last reading of the
    configured orientation (good or not: the DISTANCE_SENSOR a ground station is sent).
    """

    def __init__(self, config: RangefinderConfig, clock: Clock) -> None:
        self.config = config
        self.clock = clock
        self.latest: RangeMeasurement | None = None
        self.seabed_depth_m: float | None = None
        """The filtered seabed depth (m, down; None before a good reading)."""
        self.seabed_rate_m_s = 0.0
        """How fast the filtered seabed deepens (m/s) under the moving vehicle."""
        self.span_m = (config.min_distance_m, config.max_distance_m)
        """The span the latest reading was judged by (m): the narrower of the parameters' and
        the message's."""
        self._good_in_row = 0
        self._last_good_s = -math.inf

    def update(self, m: RangeMeasurement, depth_m: float | None) -> None:
        """Take reading ``m``, arriving now, with the vehicle at ``depth_m`` (m, down; None: no
        depth estimate, so no seabed depth from it)."""
        c, now_s = self.config, self.clock.now_s()
        if not c.enabled or m.orientation != c.orientation:
            return
        self.latest = m
        low = max(c.min_distance_m, m.min_distance_m)
        high = min(c.max_distance_m, m.max_distance_m)
        self.span_m = (low, high)
        good = (low <= m.distance_m <= high
                and (m.quality_pct is None or m.quality_pct >= c.quality_min_pct))
        self._good_in_row = self._good_in_row + 1 if good else 0
        if not self.healthy or depth_m is None:
            return
        seabed = depth_m + m.distance_m
        dt = now_s - self._last_good_s
        if self.seabed_depth_m is None or dt > TIMEOUT_S:
            self.seabed_depth_m, self.seabed_rate_m_s = seabed, 0.0
        elif dt > 0.0:
            alpha = dt / (dt + 1.0 / (2.0 * math.pi * FILTER_HZ))
            previous = self.seabed_depth_m
            self.seabed_depth_m = previous + alpha * (seabed - previous)
            self.seabed_rate_m_s += alpha * ((self.seabed_depth_m - previous) / dt
                                             - self.seabed_rate_m_s)
        self._last_good_s = now_s

    @property
    def healthy(self) -> bool:
        """The last :data:`GOOD_READINGS_FOR_HEALTH` readings were all good."""
        return self._good_in_row >= GOOD_READINGS_FOR_HEALTH

    def ok(self) -> bool:
        """The seabed depth can be used now: healthy, with a good reading younger than
        :data:`TIMEOUT_S` (ArduSub's ``rangefinder_alt_ok``)."""
        return (self.healthy and self.seabed_depth_m is not None
                and self.clock.now_s() - self._last_good_s < TIMEOUT_S)

    def configure(self, config: RangefinderConfig) -> None:
        """New parameters; the readings so far are judged again from the next one on."""
        self.config = config
        self._good_in_row = 0
