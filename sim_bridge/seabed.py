"""The seabed under the simulated vehicle: its depth (m, NED down) at a horizontal position.

Imports numpy only; nothing of ours. The sensors (``sim_bridge.sensors``) read the DVL's and the
echo sounder's altitude from it: altitude = seabed depth − vehicle depth.

Three kinds, each a :class:`Seabed`:

- flat: one depth everywhere (``30``: 30 m deep);
- sloped: a plane, ``depth_m`` at the origin of the local frame, deepening by ``grade`` metres
  per metre toward ``toward_deg`` (degrees from north; ``30,0.1,90``: 30 m at the origin, 10 %
  deeper per metre east, so 31 m at 10 m east and 29 m at 10 m west);
- grid: depths from a CSV file (``bed.csv``), bilinear between its points and held at the edge
  value beyond them. The file's first row is a label cell (any text, e.g. ``north\\east``) then
  the east coordinates (m, increasing); each further row is a north coordinate (m, increasing)
  then the depth (m, > 0) at each east coordinate::

      north\\east, 0, 10, 20
      0,  12.0, 12.5, 13.0
      10, 11.0, 11.5, 12.0

The text form (``--seabed``) is the depth, the three numbers of a slope, or a path ending in
``.csv``; a scenario's ``[seabed]`` table has ``depth_m`` (with ``grade`` and ``toward_deg`` for
a slope) or ``file`` (relative to the scenario file). Errors raise :class:`SeabedError` naming
the file or text and what is wrong.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np


class SeabedError(ValueError):
    """A seabed that cannot be used (bad text, bad file, a depth above the surface)."""


class Seabed(Protocol):
    """The seabed's depth (m, NED down, > 0) at north, east (m, local NED)."""

    def depth_m(self, north_m: float, east_m: float) -> float: ...

    def describe(self) -> str: ...


@dataclass(frozen=True)
class FlatSeabed:
    """One depth (m) everywhere."""

    depth: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.depth) and self.depth > 0.0):
            raise SeabedError(f"seabed depth must be a finite number > 0 m, got {self.depth}")

    def depth_m(self, north_m: float, east_m: float) -> float:
        """The seabed's depth (m)."""
        return self.depth

    def describe(self) -> str:
        """One line for logs and truth files."""
        return f"flat {self.depth:g} m"


@dataclass(frozen=True)
class SlopedSeabed:
    """A plane: ``depth`` (m) at the origin, ``grade`` m deeper per m toward ``toward_deg``."""

    depth: float
    grade: float
    toward_deg: float

    def __post_init__(self) -> None:
        FlatSeabed(self.depth)
        if not (math.isfinite(self.grade) and math.isfinite(self.toward_deg)):
            raise SeabedError(f"seabed slope {self.grade}, {self.toward_deg}°: must be finite")

    def depth_m(self, north_m: float, east_m: float) -> float:
        """The seabed's depth (m) at the point; where the plane would rise above the surface
        it is held at 0.1 m (a shore the vehicle does not reach)."""
        toward = math.radians(self.toward_deg)
        along = north_m * math.cos(toward) + east_m * math.sin(toward)
        return max(0.1, self.depth + self.grade * along)

    def describe(self) -> str:
        """One line for logs and truth files."""
        return f"sloped {self.depth:g} m at the origin, {self.grade:g} m/m toward " \
               f"{self.toward_deg:g}°"


class GridSeabed:
    """Depths (m) on a north × east grid (m, increasing), bilinear between the points."""

    def __init__(self, north_m: np.ndarray, east_m: np.ndarray, depth_m: np.ndarray,
                 source: str = "grid") -> None:
        self.north, self.east, self.depths, self.source = north_m, east_m, depth_m, source
        if depth_m.shape != (len(north_m), len(east_m)) or min(depth_m.shape) < 2:
            raise SeabedError(f"{source}: needs at least 2 × 2 depths, one per north and east "
                              f"coordinate")
        for name, axis in (("north", north_m), ("east", east_m)):
            if not (np.all(np.isfinite(axis)) and np.all(np.diff(axis) > 0.0)):
                raise SeabedError(f"{source}: the {name} coordinates must increase")
        if not (np.all(np.isfinite(depth_m)) and np.all(depth_m > 0.0)):
            raise SeabedError(f"{source}: every depth must be a finite number > 0 m")

    @classmethod
    def from_csv(cls, path: str | Path) -> GridSeabed:
        """Read the CSV file described in the module docstring."""
        try:
            with open(path, newline="", encoding="utf-8") as f:
                rows = [row for row in csv.reader(f) if row and any(c.strip() for c in row)]
        except (OSError, UnicodeDecodeError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            raise SeabedError(f"{path}: cannot read: {reason}") from None
        if len(rows) < 3:
            raise SeabedError(f"{path}: expected a header row of east coordinates and at least "
                              f"2 rows of depths")
        try:
            east = np.array([float(c) for c in rows[0][1:]])
            north = np.array([float(row[0]) for row in rows[1:]])
            depths = np.array([[float(c) for c in row[1:]] for row in rows[1:]])
        except ValueError as exc:
            raise SeabedError(f"{path}: {exc}") from None
        except IndexError:
            raise SeabedError(f"{path}: a row has no north coordinate") from None
        if depths.ndim != 2:
            raise SeabedError(f"{path}: every row needs one depth per east coordinate")
        return cls(north, east, depths, str(path))

    def depth_m(self, north_m: float, east_m: float) -> float:
        """The seabed's depth (m): bilinear inside the grid, the edge value beyond it."""
        i, a = _cell(self.north, north_m)
        j, b = _cell(self.east, east_m)
        d = self.depths
        return float((1 - a) * ((1 - b) * d[i, j] + b * d[i, j + 1])
                     + a * ((1 - b) * d[i + 1, j] + b * d[i + 1, j + 1]))

    def describe(self) -> str:
        """One line for logs and truth files."""
        return f"grid {self.source} ({len(self.north)} × {len(self.east)})"


def _cell(axis: np.ndarray, value: float) -> tuple[int, float]:
    """The grid cell holding ``value`` on ``axis`` and the share across it (0…1, clamped)."""
    i = int(np.clip(np.searchsorted(axis, value) - 1, 0, len(axis) - 2))
    share = (value - axis[i]) / (axis[i + 1] - axis[i])
    return i, min(1.0, max(0.0, float(share)))


def parse_seabed(text: str) -> Seabed:
    """``DEPTH``, ``DEPTH,GRADE,TOWARD_DEG`` or ``FILE.csv`` → a :class:`Seabed`."""
    if text.strip().lower().endswith(".csv"):
        return GridSeabed.from_csv(text.strip())
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise SeabedError(f"seabed {text!r}: expected DEPTH, DEPTH,GRADE,TOWARD_DEG or a .csv "
                          f"file") from None
    if len(values) == 1:
        return FlatSeabed(values[0])
    if len(values) == 3:
        return SlopedSeabed(*values)
    raise SeabedError(f"seabed {text!r}: expected DEPTH, DEPTH,GRADE,TOWARD_DEG or a .csv file")
