"""The ground-station face of the real vehicle loop, flown against the real simulator in one
process (closed_loop.ClosedLoop, lockstep): pymavlink ground stations over real UDP upload,
download and clear missions, read and set parameters, change modes, arm, and watch AUTO reach
its waypoints; the mission survives a restart of the links (the store). The two-process tests
with ``python -m autopilot`` are in test_autopilot_mavlink.py."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from autopilot.links.stage import build_links
from hal.geodesy import DEFAULT_ORIGIN
from hal.mavlink import mavlink2, mavutil
from mission.files import load_mission_file, shipped_mission_path
from mission.items import Mission, MissionItem
from mission.tools.ground import GroundStationError, VehicleLink
from tests.closed_loop import ClosedLoop
from tests.ports import free_udp_port

PAPER = shipped_mission_path("paper-track-local.waypoints")


class Flying:
    """The closed loop stepped by a thread, with links on a udpin endpoint."""

    def __init__(self, tmp_path: Path) -> None:
        # the true state as the estimate (as when this test was written): it is about the links
        self.loop = ClosedLoop(tmp_path, loop_rate_hz=50.0, truth_estimator=True)
        self.port = free_udp_port()
        self.state = tmp_path / "state"
        self.attach()
        self._start()
        self.received: list[Any] = []
        self.gcs = VehicleLink(f"udpout:127.0.0.1:{self.port}", timeout_s=10.0,
                               on_message=self.received.append)

    def attach(self) -> None:
        self.loop.vehicle.links = build_links(
            self.loop.vehicle, [f"udpin:127.0.0.1:{self.port}"], self.loop.clock,
            origin=DEFAULT_ORIGIN, state_dir=self.state,
            log_dir=self.state / "log", unix_time_s=time.time)

    def _start(self) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def restart_links(self) -> None:
        """Stop the loop, close the links, build them again (as a restarted process does)."""
        self._stop.set()
        self._thread.join(timeout=10)
        self.loop.vehicle.links.close()
        self.attach()
        self._start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.loop.vehicle.step()
            time.sleep(0.0002)  # let the ground station's thread in

    def of(self, kind: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == kind]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.gcs.close()
        self.loop.close()


@pytest.fixture
def flying(tmp_path: Path) -> Iterator[Flying]:
    rig = Flying(tmp_path)
    rig.gcs.connect()
    yield rig
    rig.close()


def _same(a: MissionItem, b: MissionItem) -> bool:
    return (a.command, a.frame, a.autocontinue) == (b.command, b.frame, b.autocontinue) and all(
        (math.isnan(x) and math.isnan(y)) or math.isclose(x, y, abs_tol=1e-4)
        for x, y in zip((a.param1, a.param2, a.param3, a.param4, a.x, a.y, a.z),
                        (b.param1, b.param2, b.param3, b.param4, b.x, b.y, b.z), strict=True))


def test_heartbeat_modes_and_arming(flying: Flying) -> None:
    beat = flying.gcs.heartbeat
    assert beat.type == mavlink2.MAV_TYPE_SUBMARINE
    assert mavutil.mode_string_v10(beat) == "MANUAL"
    flying.gcs.set_mode("ALT_HOLD")
    flying.gcs.arm()
    flying.gcs.pump(1.5)
    assert flying.loop.vehicle.commands.armed
    assert mavutil.mode_string_v10(flying.gcs.heartbeat) == "ALT_HOLD"
    assert flying.gcs.heartbeat.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    flying.gcs.disarm()
    assert not flying.loop.vehicle.commands.armed


def test_mission_upload_download_bad_item_and_restart(flying: Flying) -> None:
    mission = load_mission_file(PAPER)
    flying.gcs.upload(mission)
    back = flying.gcs.download()
    assert len(back.items) == len(mission.items)
    assert all(_same(a, b) for a, b in zip(mission.items[1:], back.items[1:], strict=True))
    bad = Mission(mission.items[:2] + (MissionItem(command=mavlink2.MAV_CMD_DO_SET_SERVO,
                                                   frame=mavlink2.MAV_FRAME_MISSION),))
    with pytest.raises(GroundStationError, match="UNSUPPORTED"):
        flying.gcs.upload(bad)
    assert len(flying.gcs.download().items) == len(mission.items)
    flying.restart_links()  # the stored mission comes back
    again = flying.gcs.download()
    assert all(_same(a, b) for a, b in zip(mission.items[1:], again.items[1:], strict=True))


def test_parameters_listed_set_and_refused(flying: Flying) -> None:
    values = flying.gcs.param_list()
    assert len(values) == len(flying.loop.vehicle.params)
    assert flying.gcs.param_set("WPNAV_SPEED", 40.0) == 40.0
    with pytest.raises(GroundStationError, match="refused"):
        flying.gcs.param_set("WPNAV_SPEED", 1e6)
    assert flying.loop.vehicle.params["WPNAV_SPEED"] == 40.0


def test_auto_flies_the_uploaded_mission_and_reports_progress(flying: Flying) -> None:
    flying.gcs.upload(load_mission_file(PAPER))
    flying.gcs.arm()
    flying.gcs.start()
    reached = flying.gcs.wait(("MISSION_ITEM_REACHED",), 20.0)
    assert reached is not None and reached.seq == 1
    flying.gcs.pump(3.0)
    assert mavutil.mode_string_v10(flying.gcs.heartbeat) == "AUTO"
    current = flying.of("MISSION_CURRENT")[-1]
    assert current.seq == 2 and current.total == 6
    nav = flying.of("NAV_CONTROLLER_OUTPUT")
    assert nav[-1].wp_dist < nav[0].wp_dist or nav[0].wp_dist == 0
    assert flying.of("GLOBAL_POSITION_INT")[-1].relative_alt == pytest.approx(-5000, abs=500)


def test_a_restarted_mission_reports_its_items_reached_again(flying: Flying) -> None:
    """AUTO entered, then MISSION_START: the run starts over, and so does MISSION_ITEM_REACHED
    (the second "item 1 reached" used to be swallowed: the count of items reached was the same)."""
    flying.gcs.upload(load_mission_file(PAPER))
    flying.gcs.set_mode("AUTO")
    first = flying.gcs.wait(("MISSION_ITEM_REACHED",), 20.0)
    flying.gcs.arm()
    flying.gcs.start()
    again = flying.gcs.wait(("MISSION_ITEM_REACHED",), 20.0)
    assert first is not None and first.seq == 1
    assert again is not None and again.seq == 1
