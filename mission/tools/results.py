"""What a scenario run achieved, from the simulator's truth file (never from the estimate).

Imports numpy only, nothing of ours: pure functions of arrays, so a run folder from any machine is
scored the same way. The track is the mission's polyline of NAV_WAYPOINTs in local NED (x north,
y east); each truth sample is assigned to a leg causally, as the vehicle switches: the next leg
starts once the sample is within ``switch_radius_m`` (2 m: the vehicle switches on its estimate,
a little before the truth gets there) of the leg's end, or that close to it along the leg
(the index never goes back, and moves on by one leg at a time); its cross-track error is its
distance from the path (the nearer of that leg and the one before it, so cutting a corner inside
the switching radius is not counted as being off the new leg), its heading error the difference
from the leg's target heading (the waypoint's param4, the paper's desired ψ), its depth error the
difference from the leg's target depth.

``results.json`` (one object per run; the README documents it) has at least: ``scenario``,
``vehicle``, ``seed``, ``mission_complete``, ``waypoints_reached``, ``waypoints_total``,
``sim_duration_s``, ``wall_s``, ``rms_cross_track_m``, ``max_cross_track_m``,
``rms_heading_error_deg``, ``rms_depth_error_m``, ``max_depth_error_m``, ``max_thrust_n``,
``saturated_fraction``, ``energy_wh`` and ``faults`` (``thruster``, ``mode``, ``factor`` for
``degraded``, ``injected_at_s``, ``detected_at_s``, ``reason``, ``estimated_effectiveness``: the
thruster's effectiveness the autopilot estimated at the end of the run; a partial fault's
``detected_at_s`` is when that estimate first fell below the reporting threshold).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

SATURATION_SHARE = 0.99
"""A thruster counts as saturated at or above this share of its limit."""


@dataclass(frozen=True)
class Waypoint:
    """A track point: north, east, down (m, NED about the origin), heading to hold (rad)."""

    north_m: float
    east_m: float
    down_m: float
    heading_rad: float


@dataclass(frozen=True)
class TrackErrors:
    """Per-sample errors along the track (arrays over the samples scored) and the leg indices."""

    cross_track_m: np.ndarray
    heading_error_rad: np.ndarray
    depth_error_m: np.ndarray
    leg: np.ndarray


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def track_errors(eta: np.ndarray, track: Sequence[Waypoint], *,
                 switch_radius_m: float = 2.0) -> TrackErrors:
    """Errors of the truth poses ``eta`` (N×6: x, y, z, φ, θ, ψ) along ``track`` (≥ 2 points:
    the start and the waypoints in order); leg k runs from track[k] to track[k+1]."""
    if len(track) < 2:
        raise ValueError("a track needs a start and at least one waypoint")
    starts = np.array([(p.north_m, p.east_m) for p in track[:-1]])
    ends = np.array([(p.north_m, p.east_m) for p in track[1:]])
    legs = ends - starts
    lengths = np.maximum(np.linalg.norm(legs, axis=1), 1e-9)
    units = legs / lengths[:, None]
    xy = eta[:, :2]
    leg = np.zeros(len(eta), dtype=int)
    current = 0
    last = len(legs) - 1
    for i, point in enumerate(xy):
        if current < last:
            along = float(np.dot(point - starts[current], units[current]))
            to_end = float(np.linalg.norm(point - ends[current]))
            if along >= lengths[current] - switch_radius_m or to_end <= switch_radius_m:
                current += 1
        leg[i] = current
    cross = _segment_distances(xy, starts[leg], ends[leg])
    behind = np.maximum(leg - 1, 0)
    cross = np.where(leg > 0, np.minimum(cross, _segment_distances(xy, starts[behind],
                                                                   ends[behind])), cross)
    headings = np.array([p.heading_rad for p in track[1:]])
    depths = np.array([p.down_m for p in track[1:]])
    return TrackErrors(cross, _wrap(eta[:, 5] - headings[leg]), eta[:, 2] - depths[leg], leg)


def _segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each point to its segment a→b (rows)."""
    ab = b - a
    share = np.sum((points - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-18)
    foot = a + np.clip(share, 0.0, 1.0)[:, None] * ab
    return np.linalg.norm(points - foot, axis=1)


def waypoints_reached(eta: np.ndarray, track: Sequence[Waypoint], radius_m: float) -> int:
    """How many waypoints (track[1:]) the truth passed within ``radius_m`` of, in order."""
    reached = 0
    start = 0
    for wp in track[1:]:
        d = np.hypot(eta[start:, 0] - wp.north_m, eta[start:, 1] - wp.east_m)
        hits = np.nonzero(d <= radius_m)[0]
        if len(hits) == 0:
            break
        start += int(hits[0])
        reached += 1
    return reached


def rms(values: np.ndarray) -> float:
    """Root mean square (nan for no samples)."""
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else math.nan


def saturated_fraction(thrust_n: np.ndarray, lower_n: np.ndarray, upper_n: np.ndarray) -> float:
    """Share of samples in which any thruster is at ≥ 99 % of its limit (either direction)."""
    if not len(thrust_n):
        return math.nan
    high = thrust_n >= SATURATION_SHARE * upper_n
    low = thrust_n <= SATURATION_SHARE * lower_n
    return float(np.mean(np.any(high | low, axis=1)))


def energy_wh(times_s: np.ndarray, power_w: np.ndarray) -> float:
    """∫ P dt in Wh by the trapezoid rule (``power_w`` the total electrical power, W)."""
    if len(times_s) < 2:
        return 0.0
    return float(np.sum(0.5 * (power_w[1:] + power_w[:-1]) * np.diff(times_s)) / 3600.0)
