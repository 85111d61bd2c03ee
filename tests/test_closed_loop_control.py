"""Closed loop in one process (real simulator, real vehicle loop and estimator over virtual CAN
and UDP): depth, heading and pitch held while the pilot surges; GUIDED. Errors are measured on
the truth the simulator recorded."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from tests.closed_loop import ClosedLoop

SETTLE_S = 3.0


def _surge_run(tmp_path: Path, vehicle: str, depth_m: float, stick_x: int, gain: float,
               duration_s: float) -> tuple[dict[str, np.ndarray], float, float]:
    """ALT_HOLD entered as soon as the estimate allows, the pilot surging; the truth from
    SETTLE_S after the entry, with the depth and heading targets taken on entry."""
    params = {"JS_GAIN_DEFAULT": gain, "FS_PILOT_INPUT": 0}
    loop = ClosedLoop(tmp_path, vehicle, start=(0.0, 0.0, depth_m, 0.0), params=params)
    try:
        v = loop.vehicle
        entry_s = loop.settle(sigma_m=math.inf)
        assert v.commands.set_mode("ALT_HOLD").accepted and v.commands.arm().accepted
        loop.run_until(entry_s + duration_s, lambda v: v.commands.pilot_input(stick_x, 0, 500, 0))
        target_depth, target_yaw = v.snapshot.setpoints.depth_m, v.snapshot.setpoints.yaw_rad
        truth = loop.truth()
    finally:
        loop.close()
    assert target_depth is not None and target_yaw is not None
    m = truth["t_s"] > entry_s + SETTLE_S
    return {k: truth[k][m] for k in ("t_s", "eta", "nu")}, target_depth, target_yaw


@pytest.mark.parametrize("vehicle", ["ukwial", "bluerov2_heavy"])
@pytest.mark.parametrize("depth_m", [5.0, 20.0])
def test_alt_hold_keeps_depth_within_0_3_m_and_heading_within_2_deg_while_surging(
        tmp_path: Path, vehicle: str, depth_m: float) -> None:
    truth, depth, yaw = _surge_run(tmp_path, vehicle, depth_m, 500, 0.5, 12.0)
    eta, nu = truth["eta"], truth["nu"]
    assert abs(depth - depth_m) < 0.5                   # held where ALT_HOLD was entered
    assert np.max(np.abs(eta[:, 2] - depth)) <= 0.3
    assert np.degrees(np.max(np.abs(eta[:, 5] - yaw))) <= 2.0
    assert np.mean(nu[:, 0]) > 0.3                      # it really was moving forward


def test_bluerov2_heavy_keeps_pitch_within_5_deg_at_full_surge(tmp_path: Path) -> None:
    truth, depth, yaw = _surge_run(tmp_path, "bluerov2_heavy", 5.0, 1000, 1.0, 15.0)
    eta, nu = truth["eta"], truth["nu"]
    assert np.degrees(np.max(np.abs(eta[:, 4]))) <= 5.0
    assert np.degrees(np.max(np.abs(eta[:, 5] - yaw))) <= 2.0
    assert np.max(np.abs(eta[:, 2] - depth)) <= 0.3
    # full stick at gain 1 is the frame's full surge: its top speed, about 0.9 m/s
    assert np.mean(nu[-100:, 0]) > 0.85


def test_guided_goes_straight_to_its_target_and_holds_there_with_its_heading(
        tmp_path: Path) -> None:
    loop = ClosedLoop(tmp_path, params={"FS_PILOT_INPUT": 0})
    try:
        v = loop.vehicle
        loop.settle()
        assert not v.commands.set_position_target(20.0, 15.0, 8.0, None)    # only in GUIDED
        assert v.commands.set_mode("GUIDED").accepted and v.commands.arm().accepted
        entry_s = v.clock.now_s()
        assert v.commands.set_position_target(20.0, 15.0, 8.0, math.radians(45.0))
        loop.run_until(40.0)
        truth = loop.truth()
    finally:
        loop.close()
    eta, t = truth["eta"], truth["t_s"]
    end = t > 35.0
    assert np.max(np.hypot(eta[end, 0] - 20.0, eta[end, 1] - 15.0)) < 0.2
    assert np.max(np.abs(eta[end, 2] - 8.0)) < 0.1
    assert np.degrees(np.max(np.abs(eta[end, 5] - math.radians(45.0)))) < 1.0
    # on the way: never more than 0.5 m off the straight line from where GUIDED began
    start = eta[np.searchsorted(t, entry_s), :2]
    d = (np.array([20.0, 15.0]) - start) / np.hypot(*(np.array([20.0, 15.0]) - start))
    rel = eta[t >= entry_s, :2] - start
    assert np.max(np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0])) < 0.5


def test_a_vehicle_slow_to_start_answers_each_frame_once(tmp_path: Path) -> None:
    """The simulator re-sends frame 0 every second until it is answered; a vehicle that steps
    first 2.5 s after the simulator started finds three copies queued and answers the first
    only: one RawCommand per frame (an answer to a copy, arriving once the simulator has sent
    frame 1, is taken for frame 1's, and the loop runs frames behind the plant it commands)."""
    loop = ClosedLoop(tmp_path)
    try:
        time.sleep(2.5)
        loop.run_until(1.0)
        time.sleep(0.2)                       # the last answer reaches the simulated ESCs
        frames = round(loop.clock.now_s() / loop.sim.frame_s) + 1
        answers = loop.escs.commands_received
        frames_apart = (loop.sim.t_s - loop.clock.now_s()) / loop.sim.frame_s
    finally:
        loop.close()
    assert answers == frames == 51
    assert round(frames_apart) == 1, frames_apart
