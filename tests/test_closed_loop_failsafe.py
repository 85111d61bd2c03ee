"""Failsafes in the closed loop (one process, real simulator): each fires on the loop's
(simulated) clock within its timeout, takes the configured action and says so."""

from __future__ import annotations

import math
from pathlib import Path

from autopilot.vehicle import Vehicle
from tests.closed_loop import ClosedLoop


def _first(loop: ClosedLoop, until_s: float, condition) -> float | None:
    """Step until ``condition(vehicle)`` holds (returns that loop time) or ``until_s`` (None)."""
    v = loop.vehicle
    while v.clock.now_s() < until_s:
        assert v.step()
        if condition(v):
            return v.clock.now_s()
    return None


def _texts(v: Vehicle) -> list[str]:
    return [e.text for e in v.events.drain()]


def test_leak_surfaces_when_fs_leak_enable_is_2(tmp_path: Path) -> None:
    loop = ClosedLoop(tmp_path, leak_at_s=4.0, params={"FS_LEAK_ENABLE": 2, "FS_PILOT_INPUT": 0})
    try:
        v = loop.vehicle
        loop.settle(sigma_m=math.inf)
        assert v.commands.set_mode("ALT_HOLD").accepted and v.commands.arm().accepted
        assert v.clock.now_s() < 4.0
        t = _first(loop, 10.0, lambda v: v.commands.mode.name == "SURFACE")
        # the LEAK message comes at 1 Hz: the first wet one is at most 1 s after the leak
        assert t is not None and 4.0 <= t <= 5.0 + 0.05
        assert "Leak detected!" in _texts(v)
        depth_at_switch = v.snapshot.estimate.depth_m
        loop.run_until(t + 4.0)
        assert v.snapshot.estimate.depth_m < depth_at_switch - 1.0      # going up
    finally:
        loop.close()


def test_gcs_loss_enters_depth_hold_after_fs_gcs_timeout(tmp_path: Path) -> None:
    loop = ClosedLoop(tmp_path, params={"FS_GCS_ENABLE": 3, "FS_GCS_TIMEOUT": 1.5,
                                        "FS_PILOT_INPUT": 0})
    try:
        v = loop.vehicle
        loop.settle(sigma_m=math.inf)
        assert v.commands.set_mode("STABILIZE").accepted and v.commands.arm().accepted
        last = v.clock.now_s() + 1.0
        loop.run_until(last, lambda v: v.commands.gcs_heartbeat())
        t = _first(loop, last + 5.0, lambda v: v.commands.mode.name == "ALT_HOLD")
        assert t is not None and last + 1.5 <= t <= last + 1.5 + 0.05
        assert "GCS failsafe: no heartbeat" in _texts(v) and v.commands.armed
    finally:
        loop.close()


def test_pilot_input_loss_disarms_when_fs_pilot_input_is_2(tmp_path: Path) -> None:
    loop = ClosedLoop(tmp_path, params={"FS_PILOT_INPUT": 2, "FS_PILOT_TIMEOUT": 1.0})
    try:
        v = loop.vehicle
        loop.settle(sigma_m=math.inf)
        assert v.commands.arm().accepted
        last = v.clock.now_s() + 2.0
        loop.run_until(last, lambda v: v.commands.pilot_input(0, 0, 500, 0))
        t = _first(loop, last + 5.0, lambda v: not v.commands.armed)
        assert t is not None and last + 1.0 <= t <= last + 1.0 + 0.05
        assert _texts(v).count("Lost manual control") == 1
    finally:
        loop.close()


def test_critical_battery_disarms_when_batt_fs_crt_act_is_2(tmp_path: Path) -> None:
    loop = ClosedLoop(tmp_path, battery_mah=1000.0,
                      params={"BATT_CAPACITY": 1000.0, "BATT_CRT_MAH": 999.9,
                              "BATT_FS_CRT_ACT": 2, "FS_PILOT_INPUT": 0})
    try:
        v = loop.vehicle
        loop.settle(sigma_m=math.inf)
        assert v.commands.set_mode("ALT_HOLD").accepted and v.commands.arm().accepted
        t = _first(loop, 20.0, lambda v: not v.commands.armed)
        assert t is not None
        assert "Battery critical" in _texts(v)
    finally:
        loop.close()


def test_ekf_failsafe_leaves_poshold_for_depth_hold_when_the_position_is_too_uncertain(
        tmp_path: Path) -> None:
    # FS_EKF_THRESH 0.1 × WP_RADIUS 0.5 m = 0.05 m: the filter's σ of ~0.15 m on the simulated
    # USBL is "too uncertain" here, so the failsafe's whole path runs on the real estimator
    loop = ClosedLoop(tmp_path, params={"FS_EKF_ACTION": 3, "FS_EKF_THRESH": 0.1,
                                        "WP_RADIUS": 0.5, "FS_PILOT_INPUT": 0})
    try:
        v = loop.vehicle
        loop.settle()
        assert v.commands.set_mode("POSHOLD").accepted and v.commands.arm().accepted
        entered = v.clock.now_s()
        t = _first(loop, entered + 5.0, lambda v: v.commands.mode.name == "ALT_HOLD")
        assert t is not None and entered + 1.0 <= t <= entered + 1.0 + 0.05
        assert "EKF failsafe: estimate unhealthy" in _texts(v) and v.commands.armed
    finally:
        loop.close()


def test_arming_is_refused_while_a_thruster_is_found_failed_unless_forced(
        tmp_path: Path) -> None:
    loop = ClosedLoop(tmp_path, faults=("3:telemetry_lost@0",),
                      params={"FS_PILOT_INPUT": 0})
    try:
        v = loop.vehicle
        loop.settle(sigma_m=math.inf)
        assert v.commands.set_mode("ALT_HOLD").accepted
        assert v.snapshot.ready[2] is False
        refused = v.commands.arm()
        assert not refused.accepted and refused.reason.startswith("Thruster 3 failed: ")
        assert not v.commands.armed
        assert any(t.startswith("Arming refused: Thruster 3") for t in _texts(v))
        v.health.monitor.set_manual(2, False)   # the pilot puts it out by hand: then it may arm
        loop.run_until(v.clock.now_s() + 0.1)
        assert v.commands.arming_refusal() is None and v.commands.arm().accepted
        assert v.commands.disarm().accepted
        v.health.monitor.set_manual(2, None)
        loop.run_until(v.clock.now_s() + 0.5)
        assert v.commands.arming_refusal() is not None
        assert v.commands.arm(force=True).accepted   # forced: armed
    finally:
        loop.close()
