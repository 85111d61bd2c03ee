"""Holds that stop where the pilot lets go (issue 24 item 1), in the closed loop in one process
(real simulator, real vehicle loop; ``tests/closed_loop.py``), measured on the simulator's
truth: after a full-rate move and release the vehicle stops near its stopping point (its rate
braked at the configured acceleration from where it was let go), holds there, and does not
come back.

Every run uses the real estimator on the simulator's noisy sensors; the heading and position
runs fly in a 0.3 m/s current, as the figures of bench/bench_pilot_stopping.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.pilot_runs import CURRENT, figures, release_run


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
    """Full yaw stick (ATC_RATE_Y_MAX 45°/s) for 3 s in ALT_HOLD, released, real estimator
    in a 0.3 m/s current: the heading is held where the vehicle stopped, within ±2° of it for
    10 s, and does not swing back by more than 1°."""
    run = release_run(tmp_path, "ALT_HOLD", (0, 0, 500, 1000),
                      lambda loop: loop.clock.now_s() >= 5.0, 15.0, truth_estimator=False,
                      current=CURRENT)
    f = figures(run, "heading", 10.0)
    assert f.rate > 40.0                                      # it was turning at full rate
    assert f.past_stop <= 7.0   # the thrust's reversal answers later than its time constant
    assert f.excursion <= 2.0
    assert f.back <= 1.0                                      # no bounce back


def test_poshold_after_a_full_speed_surge_stops_and_holds_within_0_3_m(tmp_path: Path) -> None:
    """Full surge stick (WPNAV_SPEED 1 m/s) for 6 s in POSHOLD, released, real estimator in a
    0.3 m/s current: the vehicle stops no more than 0.3 m past its stopping point, holds within
    0.3 m of the point held for 10 s, and comes back from where it stopped by no more than
    0.25 m (the estimate's velocity lags the brake: README, "Flying by hand")."""
    run = release_run(tmp_path, "POSHOLD", (1000, 0, 500, 0),
                      lambda loop: loop.clock.now_s() >= 9.0, 15.0, truth_estimator=False,
                      current=CURRENT)
    f = figures(run, "north", 10.0)
    assert f.rate > 0.9                                       # it was at full speed
    assert f.past_stop <= 0.3
    assert f.excursion <= 0.3
    assert f.back <= 0.25
    v = run.vehicle
    assert v.snapshot.setpoints.north_m is not None and v.snapshot.setpoints.east_m is not None
    eta = run.truth["eta"][run.index:]
    assert np.max(np.abs(eta[:, 1] - v.snapshot.setpoints.east_m)) <= 0.3   # and across the track
