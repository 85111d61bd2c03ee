"""Hazards that passed without a word (issue 23), against the whole stack as processes
(tests/stack.py: autopilot and simulator in lockstep, a pymavlink ground station over UDP)."""

from __future__ import annotations

from pathlib import Path

from hal.mavlink import mavlink2
from mission.items import Mission, MissionItem
from tests.stack import Stack


def _wp(north: float, east: float) -> MissionItem:
    return MissionItem(command=mavlink2.MAV_CMD_NAV_WAYPOINT, frame=mavlink2.MAV_FRAME_LOCAL_NED,
                       param2=1.0, param4=90.0, x=north, y=east, z=5.0)


def test_a_mission_uploaded_while_auto_flies_is_said(tmp_path: Path) -> None:
    stack = Stack(tmp_path, autopilot_args=["--set", "FS_PILOT_INPUT=0"])
    try:
        gcs = stack.gcs
        first = Mission((_wp(0, 0), _wp(10, 10), _wp(10, 40)))
        gcs.upload(first)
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
    finally:
        stack.close()
