"""Holds that stop where the pilot lets go (issue 24 item 1), in the closed loop in one process
(real simulator, real vehicle loop; ``tests/closed_loop.py``), measured on the simulator's
truth: after a full-rate move and release the vehicle stops near its stopping point (its rate
braked at the configured acceleration from where it was let go), holds there, and does not
come back.

The depth run uses the real estimator on noisy sensors; the heading and position runs are about
control alone and read the true state (``truth_estimator``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from autopilot.control.stopping import stopping_point
from autopilot.vehicle import Vehicle
from hal.frames import rotation_ned_from_body
from tests.closed_loop import ClosedLoop

NEUTRAL = (0, 0, 500, 0)


def _release(tmp_path: Path, mode: str, stick: tuple[int, int, int, int],
             released: Callable[[ClosedLoop], bool], hold_s: float, *,
             truth_estimator: bool, start_depth_m: float = 5.0, buoyancy: str = "0",
             ) -> tuple[dict[str, np.ndarray], float, Vehicle]:
    """``mode`` entered, 1 s centred, then ``stick`` (MANUAL_CONTROL x, y, z, r) until
    ``released``, then centred for ``hold_s``: the truth, the release time and the vehicle;
    ``buoyancy`` the simulator's offset (N, + up)."""
    loop = ClosedLoop(tmp_path, start=(0.0, 0.0, start_depth_m, 0.0),
                      params={"FS_PILOT_INPUT": 0}, truth_estimator=truth_estimator,
                      buoyancy=[buoyancy])
    try:
        v = loop.vehicle
        entry_s = loop.settle()
        assert v.set_mode(mode).accepted and v.arm().accepted
        loop.run_until(entry_s + 1.0, lambda v: v.pilot_input(*NEUTRAL))
        while not released(loop):
            v.pilot_input(*stick)
            loop.step()
        release_s = v.clock.now_s()
        loop.run_until(release_s + hold_s, lambda v: v.pilot_input(*NEUTRAL))
        truth = loop.truth()
    finally:
        loop.close()
    return truth, release_s, v


def _ned_velocity(eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
    return rotation_ned_from_body(*eta[3:6]) @ nu[:3]


@pytest.mark.parametrize("buoyancy", ["0", "10", "-10"])
def test_alt_hold_after_a_full_rate_descent_to_20_m_stops_at_the_stopping_point_and_holds(
        tmp_path: Path, buoyancy: str) -> None:
    """Full stick down (PILOT_SPEED_DN 0.5 m/s) from 18 m, released at 20 m: stopped within
    0.15 m beyond the stopping point (the rate going on for the thrusters' lag, then braked at
    PILOT_ACCEL_Z 1 m/s²), then within ±0.1 m of the depth held for 30 s, never back up by more
    than 0.1 m; neutral, 10 N light and 10 N heavy (ArduSub's autotest buoyancy)."""
    truth, release_s, v = _release(
        tmp_path, "ALT_HOLD", (0, 0, 0, 0), lambda loop: loop.sim.plant.state[2] >= 20.0,
        32.0, truth_estimator=False, start_depth_m=18.0, buoyancy=buoyancy)
    t, eta, nu = truth["t_s"], truth["eta"], truth["nu"]
    i = int(np.searchsorted(t, release_s))
    rate = _ned_velocity(eta[i], nu[i])[2]
    assert rate > 0.45                                        # it was descending at full rate
    accel, lag = v.mode_config.accel_z_m_s2, max(t.time_constant_s
                                                 for t in v.description.thrusters)
    (stop,) = stopping_point((eta[i, 2],), (rate,), accel, lag_s=lag)
    (kinematic,) = stopping_point((eta[i, 2],), (rate,), accel)
    depth = eta[i:, 2]
    peak = int(np.argmax(depth))
    assert depth[peak] - stop <= 0.15
    assert depth[peak] - kinematic <= 0.2     # v·lag (0.1 m) more than braking at once
    held = v.setpoints.depth_m
    assert held is not None
    window = t[i:] <= t[i + peak] + 30.0
    assert np.max(np.abs(depth[peak:][window[peak:]] - held)) <= 0.1
    assert depth[peak] - np.min(depth[peak:]) <= 0.1          # no bounce back


def test_heading_after_a_full_rate_yaw_stops_and_holds_within_2_deg(tmp_path: Path) -> None:
    """Full yaw stick (ATC_RATE_Y_MAX 45°/s) for 3 s in ALT_HOLD, released: the heading comes
    to rest at the heading held and stays within ±2° of it, without swinging back past it."""
    truth, release_s, v = _release(
        tmp_path, "ALT_HOLD", (0, 0, 500, 1000),
        lambda loop: loop.clock.now_s() >= 5.0, 10.0, truth_estimator=True)
    t, eta, nu = truth["t_s"], truth["eta"], truth["nu"]
    i = int(np.searchsorted(t, release_s))
    assert math.degrees(nu[i, 5]) > 40.0                       # it was turning at full rate
    held = v.setpoints.yaw_rad
    assert held is not None
    error = np.degrees([math.remainder(y - held, 2 * math.pi) for y in eta[i:, 5]])
    assert np.max(error) <= 3.0                               # at most this far past it
    settled = t[i:] >= release_s + 2.0
    assert np.max(np.abs(error[settled])) <= 2.0
    # braked toward the stopping heading: held within its lag lead of the kinematic point
    (stop,) = stopping_point((eta[i, 5],), (nu[i, 5],), v.mode_config.yaw_accel_rad_s2)
    assert 0.0 <= math.degrees(math.remainder(held - stop, 2 * math.pi)) <= 12.0


def test_poshold_after_a_full_speed_surge_stops_and_holds_within_0_3_m(tmp_path: Path) -> None:
    """Full surge stick (WPNAV_SPEED 1 m/s) for 6 s in POSHOLD, released: the vehicle stops no
    more than 0.3 m past the position held, holds within 0.3 m and does not come back by more
    than that."""
    truth, release_s, v = _release(
        tmp_path, "POSHOLD", (1000, 0, 500, 0),
        lambda loop: loop.clock.now_s() >= 9.0, 10.0, truth_estimator=True)
    t, eta = truth["t_s"], truth["eta"]
    i = int(np.searchsorted(t, release_s))
    north = eta[i:, 0]
    assert v.setpoints.north_m is not None and v.setpoints.east_m is not None
    held_n, held_e = v.setpoints.north_m, v.setpoints.east_m
    peak = int(np.argmax(north))
    assert north[peak] - held_n <= 0.3
    assert north[peak] - np.min(north[peak:]) <= 0.3          # no bounce back
    settled = t[i:] >= release_s + 3.0
    assert np.max(np.hypot(north[settled] - held_n, eta[i:, 1][settled] - held_e)) <= 0.3
