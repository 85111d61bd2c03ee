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
from pathlib import Path

import numpy as np
import pytest

from autopilot.control.stopping import stopping_point
from tests.pilot_runs import figures, release_run


@pytest.mark.parametrize("buoyancy", ["0", "10", "-10"])
def test_alt_hold_after_a_full_rate_descent_to_20_m_stops_at_the_stopping_point_and_holds(
        tmp_path: Path, buoyancy: str) -> None:
    """Full stick down (PILOT_SPEED_DN 0.5 m/s) from 18 m, released at 20 m: stopped within
    0.15 m beyond the stopping point (the rate going on for the thrusters' lag, then braked at
    PILOT_ACCEL_Z 1 m/s²), then within ±0.1 m of the depth held for 30 s, never back up by more
    than 0.1 m; neutral, 10 N light and 10 N heavy (ArduSub's autotest buoyancy)."""
    run = release_run(tmp_path, "ALT_HOLD", (0, 0, 0, 0),
                      lambda loop: loop.sim.plant.state[2] >= 20.0, 32.0,
                      truth_estimator=False, start_depth_m=18.0, buoyancy=buoyancy)
    f = figures(run, "depth", 30.0)
    assert f.rate > 0.45                                      # it was descending at full rate
    assert f.past_stop <= 0.15
    assert f.past_kinematic <= 0.2     # v·lag (0.1 m) more than braking at once
    assert f.excursion <= 0.1
    assert f.back <= 0.1                                      # no bounce back


def test_heading_after_a_full_rate_yaw_stops_and_holds_within_2_deg(tmp_path: Path) -> None:
    """Full yaw stick (ATC_RATE_Y_MAX 45°/s) for 3 s in ALT_HOLD, released: the heading comes
    to rest at the heading held and stays within ±2° of it, without swinging back past it."""
    run = release_run(tmp_path, "ALT_HOLD", (0, 0, 500, 1000),
                      lambda loop: loop.clock.now_s() >= 5.0, 10.0, truth_estimator=True)
    t, eta, nu, v, i = (run.truth["t_s"], run.truth["eta"], run.truth["nu"], run.vehicle,
                        run.index)
    release_s = run.release_s
    assert math.degrees(nu[i, 5]) > 40.0                       # it was turning at full rate
    held = v.snapshot.setpoints.yaw_rad
    assert held is not None
    error = np.degrees([math.remainder(y - held, 2 * math.pi) for y in eta[i:, 5]])
    assert np.max(error) <= 3.0                               # at most this far past it
    settled = t[i:] >= release_s + 2.0
    assert np.max(np.abs(error[settled])) <= 2.0
    # braked toward the stopping heading: held within its lag lead of the kinematic point
    (stop,) = stopping_point((eta[i, 5],), (nu[i, 5],), v.commands.ctx.config.yaw_accel_rad_s2)
    assert 0.0 <= math.degrees(math.remainder(held - stop, 2 * math.pi)) <= 12.0


def test_poshold_after_a_full_speed_surge_stops_and_holds_within_0_3_m(tmp_path: Path) -> None:
    """Full surge stick (WPNAV_SPEED 1 m/s) for 6 s in POSHOLD, released: the vehicle stops no
    more than 0.3 m past the position held, holds within 0.3 m and does not come back by more
    than that."""
    run = release_run(tmp_path, "POSHOLD", (1000, 0, 500, 0),
                      lambda loop: loop.clock.now_s() >= 9.0, 10.0, truth_estimator=True)
    t, eta, v, i, release_s = (run.truth["t_s"], run.truth["eta"], run.vehicle, run.index,
                               run.release_s)
    north = eta[i:, 0]
    assert v.snapshot.setpoints.north_m is not None and v.snapshot.setpoints.east_m is not None
    held_n, held_e = v.snapshot.setpoints.north_m, v.snapshot.setpoints.east_m
    peak = int(np.argmax(north))
    assert north[peak] - held_n <= 0.3
    assert north[peak] - np.min(north[peak:]) <= 0.3          # no bounce back
    settled = t[i:] >= release_s + 3.0
    assert np.max(np.hypot(north[settled] - held_n, eta[i:, 1][settled] - held_e)) <= 0.3
