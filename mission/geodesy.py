"""Mission items' positions in local NED and in the other frames, by :mod:`hal.geodesy`.

The conversions themselves (``GeodeticOrigin``, ``DEFAULT_ORIGIN``, ``local_ned``,
``geodetic``) are :mod:`hal.geodesy`'s, which the simulator uses too; they are imported here so
the mission library and its users name them from one place.

Altitudes: MAV_FRAME_GLOBAL(_INT) z is above mean sea level, the origin's own altitude is
``origin.alt_m``; MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT) z is above the origin (the origin is home),
so depth = −z, as ArduSub. MAV_FRAME_LOCAL_NED x, y, z are north, east, down in metres.

Imports ``hal`` (geodesy, MAVLink enums) and :mod:`mission.items` only.
"""

from __future__ import annotations

from dataclasses import replace

from hal.geodesy import DEFAULT_ORIGIN, GeodesyError, GeodeticOrigin, geodetic, local_ned
from hal.mavlink import mavlink2 as mav
from mission.items import (
    ABSOLUTE_ALT_FRAMES,
    GLOBAL_FRAMES,
    Mission,
    MissionError,
    MissionItem,
    has_position,
)

__all__ = ["DEFAULT_ORIGIN", "GeodesyError", "GeodeticOrigin", "geodetic", "item_in_frame",
           "local_ned", "local_ned_of_item", "mission_in_frame"]


def local_ned_of_item(item: MissionItem, origin: GeodeticOrigin) -> tuple[float, float, float]:
    """(north_m, east_m, down_m) of an item's position about ``origin``, for any supported frame.

    Raises :class:`MissionError` for an item without a position (see ``items.has_position``) or
    in a frame that has none.
    """
    if not has_position(item):
        raise MissionError(f"command {item.command} item has no position")
    if item.frame == mav.MAV_FRAME_LOCAL_NED:
        return float(item.x), float(item.y), float(item.z)
    if item.frame not in GLOBAL_FRAMES:
        raise MissionError(f"frame {item.frame} has no position")
    alt_m = item.z if item.frame in ABSOLUTE_ALT_FRAMES else origin.alt_m + item.z
    return local_ned(item.x, item.y, alt_m, origin)


def item_in_frame(item: MissionItem, frame: int, origin: GeodeticOrigin) -> MissionItem:
    """The same item with its position in ``frame`` (any supported frame) about ``origin``.

    Items without a position keep their fields and take the new frame only if they had a
    position frame (MAV_FRAME_MISSION stays as it is).
    """
    if not has_position(item):
        if item.frame in GLOBAL_FRAMES or item.frame == mav.MAV_FRAME_LOCAL_NED:
            return replace(item, frame=frame)
        return item
    north, east, down = local_ned_of_item(item, origin)
    if frame == mav.MAV_FRAME_LOCAL_NED:
        return replace(item, frame=frame, x=north, y=east, z=down)
    if frame not in GLOBAL_FRAMES:
        raise MissionError(f"frame {frame} has no position")
    lat, lon, alt = geodetic(north, east, down, origin)
    z = alt if frame in ABSOLUTE_ALT_FRAMES else alt - origin.alt_m
    return replace(item, frame=frame, x=lat, y=lon, z=z)


def mission_in_frame(mission: Mission, frame: int, origin: GeodeticOrigin) -> Mission:
    """Every item of ``mission`` in ``frame`` about ``origin`` (see :func:`item_in_frame`)."""
    return Mission(tuple(item_in_frame(item, frame, origin) for item in mission.items))
