"""Sensor faults: what a failing DVL, USBL, magnetometer or pressure sensor sends, and when.

Imports nothing of ours; never ``autopilot``. The text form is ``SENSOR:MODE[=VALUE]@START[-END]``
(simulated seconds; no END: to the end of the run), e.g. ``usbl:outlier=30@40-45``. What each
mode does to the samples is :class:`sim_bridge.sensors.SensorSuite`'s business; this module only
names the faults and says which are active at a time.

========== =========== ==========================================================================
sensor     mode        what the sensor sends while the fault is active
========== =========== ==========================================================================
``usbl``   ``outage``  no fixes (acoustic shadow, transponder lost)
``usbl``   ``outlier`` fixes VALUE metres north of the truth (a multipath or a wrong reply)
``dvl``    ``outage``  no reports (the instrument or its link is down)
``dvl``    ``lost``    bottom lock lost: zero deltas, confidence 0 (as the random dropouts)
``dvl``    ``stuck``   the last report's deltas and confidence again and again, freshly stamped
                       (a hung driver)
``mag``    ``step``    the field turned by VALUE degrees about the body z axis (a magnetic
                       disturbance: the heading it gives is off by −VALUE)
``depth``  ``spike``   the pressure of VALUE metres more water (a spike, a bubble on the port)
``imu``,   ``nonfinite`` NaN, +inf or −inf in one float field of each message (a driver bug):
``dvl``,               the k-th message while active gets value k // n mod 3 of (NaN, +inf,
``usbl``               −inf) in its field k mod n, so a window of 3 n messages puts each value
                       in each field: HIL_SENSOR's 12 (acc, gyro, mag, abs_pressure,
                       pressure_alt, temperature), VISION_POSITION_DELTA's 7 (position_delta,
                       angle_delta, confidence), GPS_INPUT's 3 (alt, horiz_accuracy,
                       vert_accuracy; latitude and longitude are integers on the wire)
========== =========== ==========================================================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

MODES = {"usbl": ("outage", "outlier", "nonfinite"), "dvl": ("outage", "lost", "stuck",
                                                             "nonfinite"),
         "mag": ("step",), "depth": ("spike",), "imu": ("nonfinite",)}
"""The modes of each sensor."""
_VALUED = {("usbl", "outlier"), ("mag", "step"), ("depth", "spike")}


class SensorFaultError(ValueError):
    """A sensor fault text or value that cannot be used (the message says why)."""


@dataclass(frozen=True)
class SensorFault:
    """``sensor`` in ``mode`` from ``start_s`` to ``end_s`` (simulated s), with ``value`` (m or
    degrees, see the module doc; 0 for the modes without one)."""

    sensor: str
    mode: str
    start_s: float
    end_s: float = math.inf
    value: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in MODES.get(self.sensor, ()):
            raise SensorFaultError(f"sensor fault {self.describe()}: no mode {self.mode!r} for "
                                   f"{self.sensor!r}; "
                                   + "; ".join(f"{s}: {', '.join(m)}" for s, m in MODES.items()))
        if not (math.isfinite(self.start_s) and self.start_s >= 0.0
                and self.end_s > self.start_s):
            raise SensorFaultError(f"sensor fault {self.describe()}: needs 0 <= START < END")
        if not math.isfinite(self.value):
            raise SensorFaultError(f"sensor fault {self.describe()}: value must be finite")

    def active(self, t_s: float) -> bool:
        """Whether the fault is on at ``t_s``."""
        return self.start_s <= t_s < self.end_s

    def describe(self) -> str:
        """The text form (``usbl:outlier=30@40-45``)."""
        value = f"={self.value:g}" if (self.sensor, self.mode) in _VALUED else ""
        end = "" if math.isinf(self.end_s) else f"-{self.end_s:g}"
        return f"{self.sensor}:{self.mode}{value}@{self.start_s:g}{end}"


def parse_sensor_fault(text: str) -> SensorFault:
    """``SENSOR:MODE[=VALUE]@START[-END]`` → :class:`SensorFault` (see the module doc)."""
    head, sep, when = text.partition("@")
    sensor, colon, mode_text = head.partition(":")
    if not sep or not colon:
        raise SensorFaultError(f"sensor fault {text!r}: expected SENSOR:MODE[=VALUE]@START[-END]"
                               ", e.g. usbl:outlier=30@40-45")
    mode, equals, value_text = mode_text.partition("=")
    sensor, mode = sensor.strip().lower(), mode.strip().lower()
    valued = (sensor, mode) in _VALUED
    if valued != bool(equals):
        raise SensorFaultError(f"sensor fault {text!r}: {sensor}:{mode} "
                               + ("needs =VALUE" if valued else "takes no =VALUE"))
    start_text, dash, end_text = when.partition("-")
    start = _number(text, "start", start_text)
    end = _number(text, "end", end_text) if dash else math.inf
    value = _number(text, "value", value_text) if valued else 0.0
    return SensorFault(sensor, mode, start, end, value)


def _number(text: str, what: str, value: str) -> float:
    try:
        return float(value)
    except ValueError:
        raise SensorFaultError(f"sensor fault {text!r}: {what} {value!r} is not a number") \
            from None


NONFINITE = (math.nan, math.inf, -math.inf)
"""The values a ``nonfinite`` fault puts in, in turn."""


def nonfinite(values: Sequence[float], k: int) -> tuple[float, ...]:
    """``values`` with field ``k mod n`` set to ``NONFINITE[k // n mod 3]`` (see the module
    doc)."""
    out = list(values)
    out[k % len(out)] = NONFINITE[(k // len(out)) % len(NONFINITE)]
    return tuple(out)
