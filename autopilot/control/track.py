"""Track-keeping along a straight line between two waypoints (cross-track control).

Imports nothing of ours; pure. The guidance asks for a NED velocity: the leg's speed along the
line, slowing down on the approach, plus a correction toward the line proportional to the
cross-track error (``WP_XTRACK_P``), both within the leg's speed. The velocity loop behind it
(integral in NED) takes out the sea current, so the heading is free for the waypoint's own
(NAV_WAYPOINT param4): an ROV need not point where it goes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class TrackCommand:
    """Velocity (m/s, NED) to fly, with the signed cross-track error (m, + right of the line
    looking along it), the distance still to go along the line (m) and to the waypoint (m)."""

    vel_north_m_s: float
    vel_east_m_s: float
    cross_track_m: float
    along_to_go_m: float
    distance_m: float


def track_velocity(start_ne: tuple[float, float], end_ne: tuple[float, float],
                   position_ne: tuple[float, float], speed_m_s: float, *,
                   cross_track_gain: float, approach_gain: float,
                   speed_factor: float = 1.0) -> TrackCommand:
    """The velocity that follows the line ``start_ne`` → ``end_ne`` (m, NED) from
    ``position_ne``: ``speed_factor`` × ``speed_m_s`` along it (the speed that fits,
    :mod:`autopilot.control.speed_fit`), ``approach_gain`` (1/s) × distance to go near its end,
    ``cross_track_gain`` (1/s) × cross-track error toward it, within ``speed_m_s``."""
    dn, de = end_ne[0] - start_ne[0], end_ne[1] - start_ne[1]
    length = math.hypot(dn, de)
    pn, pe = position_ne[0] - end_ne[0], position_ne[1] - end_ne[1]
    distance = math.hypot(pn, pe)
    if length < 1e-6:
        # a leg of no length: go straight to the point
        k = (min(speed_factor * speed_m_s, approach_gain * distance) / distance
             if distance > 1e-9 else 0.0)
        return TrackCommand(-k * pn, -k * pe, 0.0, distance, distance)
    tn, te = dn / length, de / length
    rn, re = position_ne[0] - start_ne[0], position_ne[1] - start_ne[1]
    along = rn * tn + re * te
    cross = tn * re - te * rn
    to_go = length - along
    along_speed = speed_factor * speed_m_s
    s_along = max(-along_speed, min(along_speed, approach_gain * to_go))
    s_cross = max(-speed_m_s, min(speed_m_s, -cross_track_gain * cross))
    # normal to the right of the line: (−te, tn)
    return TrackCommand(s_along * tn - s_cross * te, s_along * te + s_cross * tn, cross, to_go,
                        distance)
