"""Latitude, longitude, altitude ↔ local NED about an origin: the one place anything converts.

The autopilot (mission items, USBL fixes, GLOBAL_POSITION_INT) and the ground-station tools use
these functions, so a waypoint and a fix at the same place agree. Horizontal positions are
pymap3d's WGS-84 tangent plane about the origin (north, east in metres); the vertical is the
altitude difference, so ``down`` is depth below the origin's surface rather than distance below
the tangent plane (the two differ by d²/2R: 0.8 mm at 100 m, 8 cm at 1 km from the origin).

Altitudes: MAV_FRAME_GLOBAL(_INT) z is above mean sea level, the origin's own altitude is
``origin.alt_m``; MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT) z is above the origin (the origin is home),
so depth = −z, as ArduSub. MAV_FRAME_LOCAL_NED x, y, z are north, east, down in metres.

Imports ``hal`` (MAVLink enums) and :mod:`mission.items` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import pymap3d

from hal.mavlink import mavlink2 as mav
from mission.items import (
    ABSOLUTE_ALT_FRAMES,
    GLOBAL_FRAMES,
    Mission,
    MissionError,
    MissionItem,
    has_position,
)


@dataclass(frozen=True)
class GeodeticOrigin:
    """Origin of the local NED frame: latitude, longitude (degrees, WGS-84), altitude AMSL (m)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        for name, value, limit in (("lat_deg", self.lat_deg, 90.0),
                                   ("lon_deg", self.lon_deg, 180.0),
                                   ("alt_m", self.alt_m, 10_000.0)):
            if not (math.isfinite(value) and -limit <= value <= limit):
                raise MissionError(f"origin {name}: {value!r} not in [{-limit:g}, {limit:g}]")


DEFAULT_ORIGIN = GeodeticOrigin(54.5333, 18.5667, 0.0)
"""The simulator's default origin (Gdynia harbour at the sea surface; ``sim_bridge.sensors.
GDYNIA_HARBOUR``): the shipped global missions are about it."""


def local_ned(lat_deg: float, lon_deg: float, alt_m: float,
              origin: GeodeticOrigin) -> tuple[float, float, float]:
    """(north_m, east_m, down_m) of a point at ``alt_m`` above mean sea level, about ``origin``."""
    north, east, _ = pymap3d.geodetic2ned(lat_deg, lon_deg, origin.alt_m,
                                          origin.lat_deg, origin.lon_deg, origin.alt_m)
    return float(north), float(east), origin.alt_m - alt_m


_INVERSE_STEPS = 5
_INVERSE_TOLERANCE_M = 1e-6


def geodetic(north_m: float, east_m: float, down_m: float,
             origin: GeodeticOrigin) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m above mean sea level) of a local NED point about ``origin``.

    The inverse of :func:`local_ned` to within 1 µm horizontally (a few Newton steps remove the
    offset that the tangent plane's height above the ellipsoid causes far from the origin);
    latitude and longitude are rounded to 1e-12° (0.1 µm), so the origin comes back as itself.
    """
    target_n, target_e = north_m, east_m
    for _ in range(_INVERSE_STEPS):
        lat, lon, _ = pymap3d.ned2geodetic(target_n, target_e, 0.0,
                                           origin.lat_deg, origin.lon_deg, origin.alt_m)
        north, east, _ = local_ned(float(lat), float(lon), origin.alt_m, origin)
        if math.hypot(north - north_m, east - east_m) < _INVERSE_TOLERANCE_M:
            break
        target_n += north_m - north
        target_e += east_m - east
    return round(float(lat), 12), round(float(lon), 12), origin.alt_m - down_m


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
