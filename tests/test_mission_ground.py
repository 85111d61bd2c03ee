"""The ground-station client (mission.tools.ground.VehicleLink) against a scripted vehicle over real
UDP: what a lossy link showed (tests/test_reliability_lossy.py) pinned where it is cheap — a late
MISSION_ACK ACCEPTED never ends the next upload, a late PARAM_VALUE is no refusal, the messages
waiting are read away, and a request goes out again after ``retry_s`` without an answer."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from hal.mavlink import mavlink2, mavutil
from mission.files import load_mission_file, shipped_mission_path
from mission.tools.ground import GroundStationError, VehicleLink
from mission.tools.runner import free_port

PAPER = load_mission_file(shipped_mission_path("paper-track-local.waypoints"))


class ScriptedVehicle:
    """A pymavlink connection speaking as system 1 to the ground station's port."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                               source_component=1)

    def send(self, msg: Any) -> None:
        self.conn.mav.send(msg)

    def next(self, kind: str, timeout_s: float = 5.0) -> Any:
        msg = self.conn.recv_match(type=kind, blocking=True, timeout=timeout_s)
        assert msg is not None, f"no {kind} from the ground station"
        return msg


@pytest.fixture
def pair() -> Iterator[tuple[VehicleLink, ScriptedVehicle]]:
    port = free_port()
    gcs = VehicleLink(f"udpin:127.0.0.1:{port}", timeout_s=3.0, retry_s=0.2)
    vehicle = ScriptedVehicle(port)
    vehicle.send(mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 19, 3, 3))
    gcs.connect()
    yield gcs, vehicle
    gcs.close()
    vehicle.conn.close()


def _ack(result: int) -> Any:
    return mavlink2.MAVLink_mission_ack_message(255, 190, result,
                                                mavlink2.MAV_MISSION_TYPE_MISSION)


def test_drain_reads_what_is_waiting(pair: tuple[VehicleLink, ScriptedVehicle]) -> None:
    gcs, vehicle = pair
    seen: list[str] = []
    gcs.on_message = lambda m: seen.append(m.get_type())
    for _ in range(3):
        vehicle.send(_ack(mavlink2.MAV_MISSION_ACCEPTED))
    time.sleep(0.2)
    gcs.drain()
    assert seen == ["MISSION_ACK"] * 3


def test_a_link_not_read_for_a_while_loses_none_of_a_burst(
        pair: tuple[VehicleLink, ScriptedVehicle]) -> None:
    """3000 ATTITUDE messages (some 15 s of the vehicle's streams at 200 a second) sent while the
    ground station reads nothing all come through: its UDP socket's receive buffer holds them
    (``RECEIVE_BUFFER_BYTES``; the usual 208 KiB held 256 of them)."""
    gcs, vehicle = pair
    for k in range(3000):
        vehicle.send(mavlink2.MAVLink_attitude_message(k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    time.sleep(0.2)
    seen: list[int] = []
    gcs.on_message = lambda m: seen.append(m.time_boot_ms)
    gcs.drain()
    assert seen == list(range(3000))


def test_a_late_accepted_does_not_end_the_next_upload(
        pair: tuple[VehicleLink, ScriptedVehicle]) -> None:
    """The vehicle answers the COUNT, but an ACCEPTED from an earlier exchange comes first."""
    gcs, vehicle = pair
    done = threading.Event()
    thread = threading.Thread(target=lambda: (gcs.upload(PAPER), done.set()), daemon=True)
    thread.start()
    count = vehicle.next("MISSION_COUNT")
    vehicle.send(_ack(mavlink2.MAV_MISSION_ACCEPTED))       # late, from before
    items = []
    for seq in range(count.count):
        vehicle.send(mavlink2.MAVLink_mission_request_int_message(
            255, 190, seq, mavlink2.MAV_MISSION_TYPE_MISSION))
        while (item := vehicle.next("MISSION_ITEM_INT")).seq != seq:
            pass
        items.append(item.seq)
        assert not done.is_set(), f"the upload ended after item {seq} of {count.count}"
    vehicle.send(_ack(mavlink2.MAV_MISSION_ACCEPTED))
    thread.join(timeout=5)
    assert done.is_set() and items == list(range(len(PAPER.items)))


def test_an_unanswered_request_goes_out_again_after_retry_s(
        pair: tuple[VehicleLink, ScriptedVehicle]) -> None:
    gcs, vehicle = pair
    thread = threading.Thread(target=gcs.download, daemon=True)
    thread.start()
    first = vehicle.next("MISSION_REQUEST_LIST")
    second = vehicle.next("MISSION_REQUEST_LIST", timeout_s=1.0)   # retry_s is 0.2 s
    assert first is not None and second is not None
    vehicle.send(mavlink2.MAVLink_mission_count_message(255, 190, 0,
                                                        mavlink2.MAV_MISSION_TYPE_MISSION))
    thread.join(timeout=5)
    assert not thread.is_alive()


def _value(name: str, value: float) -> Any:
    return mavlink2.MAVLink_param_value_message(name.encode(), value,
                                                mavlink2.MAV_PARAM_TYPE_REAL32, 100, 7)


def test_a_late_value_is_no_refusal_and_a_refusal_says_why(
        pair: tuple[VehicleLink, ScriptedVehicle]) -> None:
    gcs, vehicle = pair
    result: list[Any] = []
    thread = threading.Thread(target=lambda: result.append(gcs.param_set("WPNAV_SPEED", 35.0)),
                              daemon=True)
    thread.start()
    vehicle.next("PARAM_SET")
    vehicle.send(_value("WPNAV_SPEED", 50.0))     # a late answer to an earlier read
    vehicle.send(_value("WPNAV_SPEED", 35.0))
    thread.join(timeout=5)
    assert result == [35.0]

    def refused() -> None:
        with pytest.raises(GroundStationError, match="is outside"):
            gcs.param_set("WPNAV_SPEED", 1e5)
        result.append("refused")
    thread = threading.Thread(target=refused, daemon=True)
    thread.start()
    vehicle.next("PARAM_SET")
    vehicle.send(_value("WPNAV_SPEED", 35.0))
    vehicle.send(mavlink2.MAVLink_statustext_message(
        mavlink2.MAV_SEVERITY_WARNING, b"WPNAV_SPEED refused: value 100000 is outside 5..50"))
    thread.join(timeout=5)
    assert result[-1] == "refused"
