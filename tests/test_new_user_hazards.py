"""Hazards that passed without a word (issue 23), against the whole stack as processes
(tests/stack.py: autopilot and simulator in lockstep, a pymavlink ground station over UDP, and
the ground-station command line as a subprocess on a second port of the autopilot)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from hal.mavlink import mavlink2
from mission.files import save_wpl
from mission.items import Mission, MissionItem
from mission.tools.runner import free_port
from tests.stack import Stack


def _wp(north: float, east: float, depth: float = 5.0) -> MissionItem:
    return MissionItem(command=mavlink2.MAV_CMD_NAV_WAYPOINT, frame=mavlink2.MAV_FRAME_LOCAL_NED,
                       param2=1.0, param4=90.0, x=north, y=east, z=depth)


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Stack, str]]:
    """The stack and the URL the command line reaches the autopilot at."""
    cli_port = free_port()
    running = Stack(tmp_path_factory.mktemp("hazards"),
                    autopilot_args=["--set", "FS_PILOT_INPUT=0",
                                    "--gcs", f"udpout:127.0.0.1:{cli_port}"])
    try:
        yield running, f"udpin:127.0.0.1:{cli_port}"
    finally:
        running.close()


def _cli(master: str, *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mission", "--master", master, *argv],
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize(("far", "answer"), [
    (_wp(10, 100_000),
     "mission refused: MAV_MISSION_INVALID_PARAM5_X (Item 2: 100000 m out, fence 300 m)"),
    (_wp(10, 40, depth=150),
     "mission refused: MAV_MISSION_INVALID_PARAM7 (Item 2: 150 m deep, fence 100 m)"),
])
def test_a_mission_outside_the_fence_is_refused_at_upload_with_the_reason(
        stack: tuple[Stack, str], far: MissionItem, answer: str, tmp_path: Path) -> None:
    running, master = stack
    kept = Mission((_wp(0, 0), _wp(10, 10), _wp(10, 40)))
    running.gcs.upload(kept)
    save_wpl(tmp_path / "far.waypoints", Mission((_wp(0, 0), _wp(10, 10), far)))
    done = _cli(master, "upload", str(tmp_path / "far.waypoints"))
    assert done.returncode == 1
    assert done.stderr.strip() == f"ukwial-mission upload: {answer}"
    back = running.gcs.download()
    assert [(i.x, i.y, i.z) for i in back.items[1:]] == [(10, 10, 5), (10, 40, 5)]  # unchanged


def test_the_fence_turned_off_lets_the_far_mission_in(stack: tuple[Stack, str],
                                                      tmp_path: Path) -> None:
    running, master = stack
    save_wpl(tmp_path / "far.waypoints", Mission((_wp(0, 0), _wp(10, 10), _wp(10, 100_000))))
    assert _cli(master, "param", "set", "FENCE_ENABLE", "0").stdout.strip() == "FENCE_ENABLE 0"
    try:
        done = _cli(master, "upload", str(tmp_path / "far.waypoints"))
        assert done.returncode == 0 and done.stdout.startswith("uploaded 3 items"), done.stderr
    finally:
        running.gcs.param_set("FENCE_ENABLE", 1)


def test_a_mission_uploaded_while_auto_flies_is_said(stack: tuple[Stack, str]) -> None:
    running, _ = stack
    gcs = running.gcs
    gcs.statustexts.clear()
    gcs.upload(Mission((_wp(0, 0), _wp(10, 10), _wp(10, 40))))
    assert not any("replaced" in t for t in gcs.statustexts)  # disarmed: nothing to say
    gcs.wait_estimate(60.0)
    gcs.arm()
    gcs.start()
    gcs.pump(0.5)
    gcs.statustexts.clear()
    gcs.upload(Mission((_wp(0, 0), _wp(10, 10), _wp(20, 10))))
    gcs.pump(1.0)
    assert "Mission replaced in flight: flown from next start" in gcs.statustexts, \
        gcs.statustexts


@pytest.mark.parametrize(("action", "mode"), [(1, "SURFACE"), (0, "ALT_HOLD")])
def test_outside_the_fence_in_flight_the_fence_action_is_taken(
        action: int, mode: str, tmp_path: Path) -> None:
    from tests.closed_loop import ClosedLoop  # the autopilot and the simulator in one process
    loop = ClosedLoop(tmp_path, start=(40.0, 0.0, 5.0, 0.0),
                      params={"FENCE_RADIUS": 30.0, "FENCE_ACTION": action,
                              "FS_PILOT_INPUT": 0})
    try:
        v = loop.vehicle
        loop.settle()
        assert v.commands.set_mode("ALT_HOLD").accepted and v.commands.arm().accepted
        loop.run_until(v.clock.now_s() + 1.0)
        texts = [e.text for e in v.events.drain()]
    finally:
        loop.close()
    assert [t for t in texts if t.startswith("Fence")] == ["Fence breached: 40 m out, fence 30 m"]
    assert v.commands.mode.name == mode
