"""Latitude, longitude, altitude ↔ local NED about an origin: the one place anything converts.

The simulator (USBL fixes, the truth stream), the autopilot (mission items, USBL fixes,
GLOBAL_POSITION_INT) and the ground-station tools use these functions, so a waypoint, a fix and
the truth at the same place agree. Horizontal positions are pymap3d's WGS-84 tangent plane about
the origin (north, east in metres); the vertical is the altitude difference, so ``down`` is
depth below the origin's surface rather than distance below the tangent plane (the two differ by
d²/2R: 0.8 mm at 100 m, 8 cm at 1 km from the origin).

Imports third-party packages only (pymap3d), nothing of ours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pymap3d


class GeodesyError(ValueError):
    """An origin that is not a place on the Earth (latitude, longitude or altitude)."""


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
                raise GeodesyError(f"origin {name}: {value!r} not in [{-limit:g}, {limit:g}]")


DEFAULT_ORIGIN = GeodeticOrigin(54.5333, 18.5667, 0.0)
"""Where the simulator puts the vehicle and the autopilot its origin unless told otherwise:
Gdynia harbour at the sea surface. The shipped global missions are about it."""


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
