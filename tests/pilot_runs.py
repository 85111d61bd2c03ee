"""Full-rate moves released in the closed loop (``tests/closed_loop.py``), for the tests of the
pilot's holds and their benchmark (``bench/bench_pilot_stopping.py``). Not a test module.

A run enters a mode, centres the sticks for 1 s, holds one stick until a condition, then centres
them for the hold time; :func:`figures` reads the simulator's truth from the release on.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from autopilot.control.stopping import stopping_point
from autopilot.vehicle import Vehicle
from hal.frames import rotation_ned_from_body
from tests.closed_loop import ClosedLoop

NEUTRAL = (0, 0, 500, 0)
CURRENT = (0.3, 45.0)
"""The sea current of the heading and position runs (m/s, toward degrees)."""


@dataclass(frozen=True)
class Released:
    """A run's truth (``t_s``, ``eta``, ``nu`` arrays), when the stick was released, and the
    vehicle as it ended."""

    truth: dict[str, np.ndarray]
    release_s: float
    vehicle: Vehicle

    @property
    def index(self) -> int:
        """The truth's first sample at or after the release."""
        return int(np.searchsorted(self.truth["t_s"], self.release_s))


def release_run(tmp_path: Path, mode: str, stick: tuple[int, int, int, int],
                released: Callable[[ClosedLoop], bool], hold_s: float, *,
                vehicle: str = "ukwial", truth_estimator: bool, start_depth_m: float = 5.0,
                buoyancy: str = "0", current: tuple[float, float] | None = None) -> Released:
    """``mode`` entered, 1 s centred, then ``stick`` (MANUAL_CONTROL x, y, z, r) until
    ``released``, then centred for ``hold_s``; ``buoyancy`` the simulator's offset (N, + up),
    ``current`` (m/s, toward degrees)."""
    loop = ClosedLoop(tmp_path, vehicle, start=(0.0, 0.0, start_depth_m, 0.0),
                      params={"FS_PILOT_INPUT": 0}, truth_estimator=truth_estimator,
                      buoyancy=[buoyancy], current=current)
    try:
        v = loop.vehicle
        entry_s = loop.settle()
        assert v.commands.set_mode(mode).accepted and v.commands.arm().accepted
        loop.run_until(entry_s + 1.0, lambda v: v.commands.pilot_input(*NEUTRAL))
        while not released(loop):
            v.commands.pilot_input(*stick)
            loop.step()
        release_s = v.clock.now_s()
        loop.run_until(release_s + hold_s, lambda v: v.commands.pilot_input(*NEUTRAL))
        truth = loop.truth()
    finally:
        loop.close()
    return Released(truth, release_s, v)


def ned_velocity(eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Velocity (m/s, NED) from one truth sample's pose and body velocity."""
    return rotation_ned_from_body(*eta[3:6]) @ nu[:3]


@dataclass(frozen=True)
class Figures:
    """One axis after a release (m or deg): the rate at release, past the stopping point (with
    the thrust's lag) and past the kinematic one where the vehicle first stopped (the peak),
    the largest excursion from the target held over ``window_s`` from the peak, and how far it
    came back from the peak."""

    rate: float
    past_stop: float
    past_kinematic: float
    excursion: float
    back: float


def _first_stop(forward: np.ndarray) -> int:
    """The index where a motion (values growing forward from the first) first stops: the first
    sample not beyond the one before it (the last sample if it never stops)."""
    back = np.flatnonzero(np.diff(forward) <= 0.0)
    return int(back[0]) if back.size else len(forward) - 1


def figures(run: Released, axis: str, window_s: float) -> Figures:
    """:class:`Figures` of ``axis`` "depth" (m), "heading" (deg) or "north" (m)."""
    t, eta, nu = run.truth["t_s"], run.truth["eta"], run.truth["nu"]
    i, v = run.index, run.vehicle
    c, sp = v.commands.ctx.config, v.snapshot.setpoints
    lag = v.commands.ctx.thrust_lag_s          # the thrusters' time constant (s)
    if axis == "depth":
        values, rate, accel, held = eta[i:, 2], ned_velocity(eta[i], nu[i])[2], \
            c.accel_z_m_s2, sp.depth_m
    elif axis == "north":
        values, rate, accel, held = eta[i:, 0], ned_velocity(eta[i], nu[i])[0], \
            c.accel_xy_m_s2, sp.north_m
    else:
        values = np.unwrap(eta[i:, 5])
        rate, accel, held = nu[i, 5], c.yaw_accel_rad_s2, sp.yaw_rad
        held = values[0] + math.remainder(held - values[0], 2 * math.pi)
    assert held is not None
    sign = 1.0 if rate >= 0 else -1.0
    (stop,) = stopping_point((values[0],), (rate,), accel, lag_s=lag)
    (kinematic,) = stopping_point((values[0],), (rate,), accel)
    k = _first_stop(sign * values)
    peak = values[k]
    window = t[i:][k:] <= t[i + k] + window_s
    scale = math.degrees(1.0) if axis == "heading" else 1.0
    return Figures(rate * scale, sign * (peak - stop) * scale, sign * (peak - kinematic) * scale,
                   float(np.max(np.abs(values[k:][window] - held))) * scale,
                   float(sign * peak - np.min(sign * values[k:])) * scale)
