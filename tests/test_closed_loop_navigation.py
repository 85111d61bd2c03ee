"""Navigation in the closed loop (one process: real simulator, real estimator on its noisy
sensors, real vehicle loop): position hold in a current, AUTO over the paper's track. Errors
against the simulator's truth, not the estimate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mission.files import load_mission_file, shipped_mission_path
from tests.closed_loop import ClosedLoop

CURRENT = (0.3, 135.0)
"""The paper's sea current: 0.3 m/s toward 135°."""


def cross_track_m(points: np.ndarray, track: list[tuple[float, float]]) -> np.ndarray:
    """Distance (m) of each point (k×2, north/east) to the nearest leg of ``track``."""
    out = np.full(len(points), np.inf)
    for a, b in zip(track, track[1:], strict=False):
        a_, d = np.array(a, float), np.array(b, float) - np.array(a, float)
        s = np.clip(((points - a_) @ d) / (d @ d), 0.0, 1.0)
        out = np.minimum(out, np.linalg.norm(points - (a_ + np.outer(s, d)), axis=1))
    return out


def test_position_hold_drifts_less_than_1_m_in_60_s_of_current(tmp_path: Path) -> None:
    loop = ClosedLoop(tmp_path, current=CURRENT, params={"FS_PILOT_INPUT": 0})
    try:
        v = loop.vehicle
        start_s = loop.settle()
        assert v.commands.set_mode("POSHOLD").accepted and v.commands.arm().accepted
        loop.run_until(start_s + 65.0)
        truth = loop.truth()
    finally:
        loop.close()
    t, eta = truth["t_s"], truth["eta"]
    hold = t >= start_s + 5.0                       # 5 s to stop the drift it had unarmed
    p0 = eta[np.argmax(hold), :2]
    assert t[hold][-1] - t[hold][0] >= 60.0 - 0.1
    assert np.max(np.hypot(*(eta[hold, :2] - p0).T)) < 1.0


@pytest.mark.parametrize("model_error", [0.0, 0.2])
def test_auto_flies_the_paper_track_in_the_current_within_0_15_m_rms(
        tmp_path: Path, model_error: float) -> None:
    """All sensors working, the velocity predicted from the thrust (EK3_VEL_AID 1), the
    simulated hull as the autopilot's model and 20 % off it (issue 26: ≤ 0.15 m RMS)."""
    mission = load_mission_file(shipped_mission_path("paper-track-local.waypoints"))
    loop = ClosedLoop(tmp_path, current=CURRENT, params={"FS_PILOT_INPUT": 0},
                      model_error=model_error)
    try:
        v = loop.vehicle
        assert v.commands.load_mission(mission).accepted
        start_s = loop.settle()
        assert v.commands.arm().accepted and v.commands.set_mode("AUTO").accepted
        runner = v.commands.auto.runner
        assert runner is not None
        while not runner.finished:
            assert v.clock.now_s() < start_s + 400.0, f"mission stuck at item {runner.current}"
            loop.run_until(v.clock.now_s() + 1.0)
        truth = loop.truth()
    finally:
        loop.close()
    assert runner.reached == tuple(range(1, len(mission.items)))   # every waypoint, in order
    track = [(item.x, item.y) for item in mission.items[1:]]
    t, eta = truth["t_s"], truth["eta"]
    flying = t >= start_s
    xtrack = cross_track_m(eta[flying, :2], track)
    rms = float(np.sqrt(np.mean(xtrack ** 2)))
    print(f"\npaper track, model error {model_error:.0%}: RMS cross-track {rms:.3f} m, "
          f"largest {xtrack.max():.3f} m")
    assert rms <= 0.15
    at_depth = t >= start_s + 10.0          # it floated up while unarmed; 10 s to get back
    assert np.max(np.abs(eta[at_depth, 2] - 5.0)) <= 0.3
