"""Thruster faults in the closed loop (one process: real simulator with fault injection, real
estimator, monitor, allocator and vehicle loop): a fault mid-track is detected, the thruster
leaves the allocation and the track is kept; two failed thrusters lose a DOF and the
configured action is taken. Errors against the simulator's truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from autopilot.health.state import Condition
from hal.mavlink import mavutil
from mission.items import Mission, MissionItem
from mission.tools.fault_names import blamed_thrusters, named_modes
from mission.tools.runner import limited_vehicle_toml
from tests.closed_loop import ClosedLoop
from tests.test_closed_loop_navigation import CURRENT, cross_track_m

M = mavutil.mavlink


def _mission(points: list[tuple[float, float, float]]) -> Mission:
    home = MissionItem(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_LOCAL_NED)
    return Mission((home,) + tuple(
        MissionItem(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_LOCAL_NED, param2=1.0, param4=heading,
                    x=n, y=e, z=5.0) for n, e, heading in points))


# Each fault mode on a horizontal thruster (the four take turns), and the latest time after
# the fault by which it must be out of the allocation: telemetry loss 100 ms, a stuck ESC 2 s
# (on a straight leg its command moves only by the null-space dither, which the rpm_held rule
# watches), the others 300 ms. `degraded` is not here: its telemetry is normal, these rules do
# not see it (tests/test_effectiveness.py finds it from the motion).
FAULTS = [("dead", 3, 0.3), ("esc_offline", 1, 0.1), ("telemetry_lost", 2, 0.1),
          ("stalled", 4, 0.3), ("propeller_lost", 3, 0.3), ("stuck", 1, 2.0)]


@pytest.mark.parametrize("mode, thruster, latency_s", FAULTS)
def test_fault_mid_track_is_detected_reallocated_and_the_track_kept(
        tmp_path: Path, mode: str, thruster: int, latency_s: float | None) -> None:
    track = [(10.0, 10.0, 90.0), (10.0, 50.0, 90.0)]
    fault_s = 25.0
    loop = ClosedLoop(tmp_path, current=CURRENT, faults=[f"{thruster}:{mode}@{fault_s}"],
                      params={"FS_PILOT_INPUT": 0})
    out_at: list[float] = []
    try:
        v = loop.vehicle
        assert v.commands.load_mission(_mission(track)).accepted
        start_s = loop.settle()
        assert start_s < fault_s - 10.0
        assert v.commands.arm().accepted and v.commands.set_mode("AUTO").accepted
        runner = v.commands.auto.runner
        assert runner is not None

        def watch(v) -> None:
            if not out_at and not v.snapshot.ready[thruster - 1]:
                out_at.append(v.clock.now_s())

        while not runner.finished:
            assert v.clock.now_s() < 120.0, f"mission stuck at item {runner.current}"
            loop.run_until(v.clock.now_s() + 1.0, watch)
        texts = [e.text for e in v.events.drain()]
        ready = v.snapshot.ready
        state = v.snapshot.thruster_states[thruster - 1]
        known = v.snapshot.allocation.known_n.copy()
        truth = loop.truth()
    finally:
        loop.close()
    assert out_at and fault_s <= out_at[0] <= fault_s + latency_s + 1e-6
    assert not ready[thruster - 1] and sum(ready) == len(ready) - 1      # only that one
    reason = next(t for t in texts if t.startswith(f"Thruster {thruster} failed"))
    assert mode in named_modes(reason), reason
    assert blamed_thrusters(texts, [thruster]) == [], texts
    if mode == "stuck":      # allocated around as a known force: the one the truth shows
        assert state.condition is Condition.FAILED_KNOWN_FORCE
        held_n = truth["thrust_n"][-1, thruster - 1]
        assert known[thruster - 1] == pytest.approx(held_n, rel=0.02, abs=1.0)
        assert state.force_n == known[thruster - 1] != 0.0
    else:
        assert not known.any()
    assert runner.reached == (1, 2)
    t, eta = truth["t_s"], truth["eta"]
    after = t >= fault_s
    xtrack = cross_track_m(eta[after, :2], [(n, e) for n, e, _ in track])
    assert np.sqrt(np.mean(xtrack ** 2)) <= 0.25


@pytest.mark.parametrize("thruster", [5, 6])
def test_a_vertical_thruster_dead_mid_track_leaves_pitch_to_the_hull_and_the_mission_goes_on(
        tmp_path: Path, thruster: int) -> None:
    """Ukwiał with one vertical thruster holds its depth with it; pitch, lost, is its hull's
    righting moment's (``allocation.righted_dofs``): said once, no failsafe, the leg flown in
    AUTO at 5 m."""
    track = [(10.0, 10.0, 90.0), (10.0, 50.0, 90.0)]
    fault_s = 25.0
    loop = ClosedLoop(tmp_path, current=CURRENT, faults=[f"{thruster}:dead@{fault_s}"],
                      params={"FS_PILOT_INPUT": 0})
    try:
        v = loop.vehicle
        assert v.commands.load_mission(_mission(track)).accepted
        loop.settle()
        assert v.commands.arm().accepted and v.commands.set_mode("AUTO").accepted
        runner = v.commands.auto.runner
        assert runner is not None
        while not runner.finished:
            assert v.clock.now_s() < 120.0, f"mission stuck at item {runner.current}"
            loop.run_until(v.clock.now_s() + 1.0)
        texts = [e.text for e in v.events.drain()]
        mode = v.commands.mode.name
        truth = loop.truth()
    finally:
        loop.close()
    assert "Lost DOF M: the hull holds it" in texts
    assert not [t for t in texts if t.startswith("Lost DOF") and t.endswith("thrusters")], texts
    assert mode == "AUTO" and runner.reached == (1, 2)
    after = truth["t_s"] >= fault_s
    eta = truth["eta"][after]
    assert np.abs(eta[:, 2] - 5.0).max() < 0.3
    assert np.degrees(np.abs(eta[:, 4]).max()) < 25.0


@pytest.mark.parametrize("action, mode", [(0, "POSHOLD"), (1, "POSHOLD"), (2, "SURFACE")])
def test_two_horizontal_thrusters_failed_lose_a_dof_and_take_fs_dof_action(
        tmp_path: Path, action: int, mode: str) -> None:
    loop = ClosedLoop(tmp_path, current=CURRENT, faults=["1:dead@12", "2:dead@12"],
                      params={"FS_PILOT_INPUT": 0, "FS_DOF_ACTION": action})
    try:
        v = loop.vehicle
        loop.settle()
        assert v.commands.arm().accepted and v.commands.set_mode("POSHOLD").accepted
        loop.run_until(14.0)
        texts = [e.text for e in v.events.drain()]
        result = v.snapshot.allocation
        assert result is not None and set(result.lost_dofs) == {"Y", "N"}
        assert v.snapshot.ready[:2] == (False, False)
        assert any(t.startswith("Lost DOF Y N") for t in texts)
        assert v.commands.mode.name == mode and v.commands.armed
    finally:
        loop.close()


def test_a_thruster_stuck_at_its_limit_with_no_margin_left_loses_its_dofs_and_holds_depth(
        tmp_path: Path) -> None:
    """Ukwiał limited to ±75 N at full surge: thruster 1 sticks at +75 N (seen once the sticks
    are released and its command leaves the limit it is held at). The other three can
    at best cancel it (``allocation.KNOWN_FORCE_MARGIN``), so X, Y and N are lost to its force:
    said, naming it, and FS_DOF_ACTION's hold is ALT_HOLD (no position to hold), depth kept."""
    path = tmp_path / "ukwial-75n.toml"
    path.write_text(tomli_w.dumps(limited_vehicle_toml("ukwial", 75.0)), encoding="utf-8")
    loop = ClosedLoop(tmp_path, str(path), faults=["1:stuck@14"],
                      params={"FS_PILOT_INPUT": 0, "JS_GAIN_DEFAULT": 1.0})
    try:
        v = loop.vehicle
        entry_s = loop.settle(sigma_m=math.inf)
        assert v.commands.set_mode("MANUAL").accepted and v.commands.arm().accepted
        loop.run_until(16.0, lambda v: v.commands.pilot_input(1000, 0, 500, 0))
        loop.run_until(20.0, lambda v: v.commands.pilot_input(0, 0, 500, 0))     # sticks released
        texts = [e.text for e in v.events.drain()]
        mode, armed, lost = v.commands.mode.name, v.commands.armed, v.snapshot.allocation.lost_dofs
        depth_target = v.snapshot.setpoints.depth_m
        loop.run_until(30.0)
        truth = loop.truth()
    finally:
        loop.close()
    assert entry_s < 14.0
    assert "Thruster 1 failed: stuck at 75 N" in texts, texts
    assert "Lost DOF X Y N: stuck thruster 1" in texts, texts
    assert blamed_thrusters(texts, [1]) == [], texts
    assert (mode, armed, lost) == ("ALT_HOLD", True, ("X", "Y", "N"))
    held = truth["t_s"] > 22.0
    assert depth_target is not None
    assert np.abs(truth["eta"][held, 2] - depth_target).max() < 0.3
