"""The fence: how far from the origin and how deep a mission may send the vehicle.

Imports ``autopilot.params``, ``hal.mavlink`` and ``mission.items``; never the loop.
ArduPilot's parameter names: ``FENCE_ENABLE`` (0 off, 1 on), ``FENCE_RADIUS`` (m, a circle
about the origin every local position is about: the vehicle's home), ``FENCE_ALT_MIN`` (m, the
deepest point as an altitude, negative below the surface, as ArduSub reads it). A mission with
a position outside is refused at upload, naming the item and why, with the MAV_MISSION_RESULT
of the field at fault (INVALID_PARAM5_X for the distance, INVALID_PARAM7 for the depth); the
stored mission stays. Departure from ArduSub: ``FENCE_ENABLE`` is 1 by default (ArduSub's is
0), so a waypoint 100 km away is never flown by mistake. In flight the vehicle checks its estimate
against the same fence each iteration (:func:`breach`) and the failsafes
(:mod:`autopilot.failsafe`) take ``FENCE_ACTION``: 0 report only, 1 surface (the default:
ArduSub's failsafes surface where a copter would return to launch).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from autopilot.params import ParamDef
from hal.mavlink import mavlink2
from mission.items import has_position

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("FENCE_ENABLE", 1, 0, 1, "", "Fence: 0 off, 1 missions checked against it at "
             "upload", integer=True),
    ParamDef("FENCE_RADIUS", 300.0, 30.0, 10000.0, "m", "Fence: largest horizontal distance "
             "from the origin (home)"),
    ParamDef("FENCE_ALT_MIN", -100.0, -1000.0, 0.0, "m", "Fence: the deepest point, as an "
             "altitude (negative: below the surface)"),
)

Refusal = tuple[int, str, int]
"""(MAV_MISSION_RESULT, reason, index of the item at fault)."""


@dataclass(frozen=True)
class Breach:
    """How a position is outside the fence: ``deep`` (below the depth limit; else too far out)
    and the reason, e.g. "312 m out, fence 300 m"."""

    deep: bool
    reason: str


def breach(north_m: float, east_m: float, down_m: float, params: Mapping[str, float]
           ) -> Breach | None:
    """How the position (m NED about the origin) is outside the fence of ``params``; None
    inside it or with the fence off."""
    if not params["FENCE_ENABLE"]:
        return None
    radius_m, deepest_m = params["FENCE_RADIUS"], -params["FENCE_ALT_MIN"]
    distance = math.hypot(north_m, east_m)
    if distance > radius_m:
        return Breach(False, f"{distance:.0f} m out, fence {radius_m:.0f} m")
    if down_m > deepest_m:
        return Breach(True, f"{down_m:.0f} m deep, fence {deepest_m:.0f} m")
    return None


def breach_reason(estimate: Any, params: Mapping[str, float]) -> str | None:
    """Why the estimated position (m NED about the origin) is outside the fence; None inside,
    with the fence off, or without a position."""
    if not estimate.position_ok:
        return None
    outside = breach(estimate.north_m, estimate.east_m, estimate.depth_m, params)
    return None if outside is None else outside.reason


def mission_outside_fence(items: Sequence[Any], to_local: Callable[[Any], tuple[float, ...]],
                          params: Mapping[str, float]) -> Refusal | None:
    """The first item of ``items`` (item 0, home, excepted) whose position lies outside the
    fence of ``params``, as a :data:`Refusal`; None when every one is inside or the fence is off.
    ``to_local`` gives an item's (north, east, down) in m about the origin."""
    for index, item in enumerate(items[1:], start=1):
        if not has_position(item):
            continue
        north, east, down = to_local(item)[:3]
        outside = breach(north, east, down, params)
        if outside is not None:
            code = (mavlink2.MAV_MISSION_INVALID_PARAM7 if outside.deep
                    else mavlink2.MAV_MISSION_INVALID_PARAM5_X)
            return code, outside.reason, index
    return None
