"""The mission protocol driven by pymavlink clients over real UDP on 127.0.0.1, as pymavlink
scripts and MAVProxy's mission files (``mavwp``) do it; the vehicle side is a plain loop around
MissionProtocol on its own mavutil connection."""

import threading
import time

import pytest

from hal.mavlink import mavutil
from hal.timing import WallClock
from mission.files import shipped_mission_path
from mission.protocol import MissionProtocol
from mission.store import MissionStore
from tests.ports import free_udp_port

TIMEOUT_S = 10.0


class VehicleLoop:
    """The vehicle process's part: read, handle, tick, send; in a thread for the test."""

    def __init__(self, proto, port):
        self.proto = proto
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1,
                                               source_component=1)
        self.clock = WallClock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            msg = self.conn.recv_msg()
            now_s = self.clock.now_s()
            out = self.proto.handle(msg, now_s) if msg is not None else []
            for reply in out + self.proto.tick(now_s):
                self.conn.mav.send(reply)
            if msg is None:
                time.sleep(0.001)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=TIMEOUT_S)
        self.conn.close()


@pytest.fixture
def link(tmp_path):
    port = free_udp_port()
    store = MissionStore(tmp_path / "mission.json")
    proto = MissionProtocol(store)
    with VehicleLoop(proto, port):
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                         source_component=190)
        try:
            yield gcs, store
        finally:
            gcs.close()


def mavwp_loader(path):
    from pymavlink import mavwp  # after hal.mavlink selected MAVLink 2
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    return loader


def answer_requests(gcs, item_for_seq):
    """Send each requested item until the MISSION_ACK; returns the ACK and the request types."""
    kinds = []
    while True:
        msg = gcs.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                             blocking=True, timeout=TIMEOUT_S)
        assert msg is not None, "no answer from the vehicle"
        if msg.get_type() == "MISSION_ACK":
            return msg, kinds
        kinds.append(msg.get_type())
        gcs.mav.send(item_for_seq(msg.seq))


def test_mavwp_file_uploaded_with_float_items_and_downloaded_with_mission_request(link):
    gcs, store = link
    loader = mavwp_loader(shipped_mission_path("paper-track-local.waypoints"))
    gcs.waypoint_count_send(loader.count())
    ack, kinds = answer_requests(gcs, loader.wp)
    assert ack.type == mavutil.mavlink.MAV_MISSION_ACCEPTED
    assert kinds[0] == "MISSION_REQUEST_INT" and set(kinds[1:]) == {"MISSION_REQUEST"}
    assert len(store.load().items) == loader.count()

    gcs.waypoint_request_list_send()
    count = gcs.recv_match(type="MISSION_COUNT", blocking=True, timeout=TIMEOUT_S)
    assert count.count == loader.count()
    for seq in range(count.count):
        gcs.waypoint_request_send(seq)
        item = gcs.recv_match(type="MISSION_ITEM", blocking=True, timeout=TIMEOUT_S)
        sent = loader.wp(seq)
        assert [getattr(item, f) for f in ("seq", "frame", "command", "param1", "param2",
                                           "param4", "x", "y", "z")] == \
            [getattr(sent, f) for f in ("seq", "frame", "command", "param1", "param2",
                                        "param4", "x", "y", "z")]


def test_global_file_uploaded_with_mission_item_int_as_a_script_builds_it(link):
    gcs, store = link
    loader = mavwp_loader(shipped_mission_path("paper-track-global.waypoints"))

    def as_int(seq):
        w = loader.wp(seq)
        return gcs.mav.mission_item_int_encode(
            0, 0, seq, w.frame, w.command, 0, w.autocontinue, w.param1, w.param2, w.param3,
            w.param4, int(round(w.x * 1e7)), int(round(w.y * 1e7)), w.z,
            mavutil.mavlink.MAV_MISSION_TYPE_MISSION)

    gcs.waypoint_count_send(loader.count())
    ack, kinds = answer_requests(gcs, as_int)
    assert ack.type == mavutil.mavlink.MAV_MISSION_ACCEPTED
    assert set(kinds) == {"MISSION_REQUEST_INT"}
    stored = store.load()
    for seq, item in enumerate(stored.items):
        assert round(item.x * 1e7) == round(loader.wp(seq).x * 1e7)
        assert round(item.y * 1e7) == round(loader.wp(seq).y * 1e7)
        assert item.param4 == loader.wp(seq).param4


def test_clear_all_over_udp(link):
    gcs, store = link
    gcs.waypoint_clear_all_send()
    ack = gcs.recv_match(type="MISSION_ACK", blocking=True, timeout=TIMEOUT_S)
    assert ack.type == mavutil.mavlink.MAV_MISSION_ACCEPTED
    assert store.load().items == () and store.path.exists()
