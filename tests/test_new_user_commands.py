"""The ground-station commands say what they did (issue 23): ``mode``, ``arm``, ``disarm``,
``start``, ``clear`` and ``download FILE`` run as a user runs them (subprocesses) against a
vehicle played by a pymavlink connection over real UDP on 127.0.0.1 that accepts everything."""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from hal.mavlink import mavlink2, mavutil
from mission.tools.runner import free_port

LOCAL = mavlink2.MAV_FRAME_LOCAL_NED


class AcceptingVehicle(threading.Thread):
    """Heartbeats every 0.2 s; accepts every command; holds a two-waypoint mission."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                               source_component=1)
        self.stop = threading.Event()

    def run(self) -> None:
        mav = self.conn.mav
        while not self.stop.is_set():
            mav.heartbeat_send(mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                               1, 19, 3)
            msg = self.conn.recv_match(blocking=True, timeout=0.2)
            if msg is not None:
                self._answer(mav, msg)

    def _answer(self, mav: Any, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            mav.command_ack_send(msg.command, mavlink2.MAV_RESULT_ACCEPTED)
        elif kind == "MISSION_REQUEST_LIST":
            mav.mission_count_send(255, 190, 3, mavlink2.MAV_MISSION_TYPE_MISSION)
        elif kind == "MISSION_REQUEST_INT":
            mav.mission_item_int_send(255, 190, msg.seq, LOCAL,
                                      mavlink2.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 1, 0, 90,
                                      10000 * msg.seq, 20000 * msg.seq, 5.0,
                                      mavlink2.MAV_MISSION_TYPE_MISSION)
        elif kind == "MISSION_CLEAR_ALL":
            mav.mission_ack_send(255, 190, mavlink2.MAV_MISSION_ACCEPTED,
                                 mavlink2.MAV_MISSION_TYPE_MISSION)


@pytest.fixture
def master() -> Iterator[str]:
    port = free_port()
    vehicle = AcceptingVehicle(port)
    vehicle.start()
    yield f"udpin:127.0.0.1:{port}"
    vehicle.stop.set()
    vehicle.join(timeout=5)
    vehicle.conn.close()


@pytest.mark.parametrize(("argv", "said"), [
    (["mode", "auto"], "mode AUTO set"),
    (["arm"], "armed"),
    (["arm", "--force"], "armed (forced past the pre-arm checks)"),
    (["disarm"], "disarmed"),
    (["start"], "mission started (AUTO from item 1)"),
    (["clear"], "mission cleared"),
    (["download", "back.waypoints"], "downloaded 3 items (home + 2) to back.waypoints"),
])
def test_a_command_that_succeeds_says_what_it_did(argv: list[str], said: str, master: str,
                                                   tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "mission", "--master", master, *argv],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == [said]
    if argv[0] == "download":
        lines = (tmp_path / argv[1]).read_text().splitlines()
        assert lines[0] == "QGC WPL 110" and len(lines) == 4
