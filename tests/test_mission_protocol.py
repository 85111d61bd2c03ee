"""The vehicle side of the mission protocol with a fake clock: every message packed and parsed
by pymavlink as a link would, the mission kept in a real store file."""

import math
from dataclasses import replace

import pytest

from hal.mavlink import mavlink2 as mav
from mission.files import load_mission_file, shipped_mission_path
from mission.items import MAX_ITEMS, Mission, MissionItem
from mission.protocol import (
    DUPLICATE_RESEND_S,
    REQUEST_RETRY_S,
    UPLOAD_TIMEOUT_S,
    MissionProtocol,
    item_float_message,
    item_from_message,
    item_int_message,
)
from mission.store import MissionStore, MissionStoreError

WP = mav.MAV_CMD_NAV_WAYPOINT
LOCAL = mav.MAV_FRAME_LOCAL_NED
REL_INT = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
LOCAL_TRACK = load_mission_file(shipped_mission_path("paper-track-local.waypoints"))
GLOBAL_TRACK = load_mission_file(shipped_mission_path("paper-track-global.waypoints"))
OLD = Mission((MissionItem(WP, LOCAL), MissionItem(WP, LOCAL, x=1.0, y=2.0, z=3.0)))


class Wire:
    """One direction of a link: packs with the sender's ids, parses as the receiver would."""

    def __init__(self, system, component):
        self.sender = mav.MAVLink(None, srcSystem=system, srcComponent=component)
        self.receiver = mav.MAVLink(None)

    def carry(self, msg):
        return self.receiver.decode(bytearray(msg.pack(self.sender)))


class Gcs:
    """A ground station talking to ``proto``: what it sends in, what comes back parsed."""

    def __init__(self, proto, system=255, component=190):
        self.proto, self.system, self.component = proto, system, component
        self.up, self.down = Wire(system, component), Wire(1, 1)

    def send(self, msg, now_s):
        return [self.down.carry(m) for m in self.proto.handle(self.up.carry(msg), now_s)]

    def count(self, n, now_s=0.0, mission_type=mav.MAV_MISSION_TYPE_MISSION):
        return self.send(mav.MAVLink_mission_count_message(1, 1, n, mission_type), now_s)

    def item(self, item, seq, now_s=0.0, use_int=True):
        build = item_int_message if use_int else item_float_message
        return self.send(build(item, seq, 1, 1), now_s)

    def upload(self, mission, now_s=0.0, use_int=True):
        """A complete upload, answering each request; returns the final answers."""
        out = self.count(len(mission.items), now_s)
        while out and out[0].get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            assert (out[0].target_system, out[0].target_component) == (self.system,
                                                                      self.component)
            out = self.item(mission.items[out[0].seq], out[0].seq, now_s, use_int)
        return out

    def download(self, use_int=True, now_s=0.0):
        (count,) = self.send(mav.MAVLink_mission_request_list_message(1, 1, 0), now_s)
        assert count.get_type() == "MISSION_COUNT"
        build = mav.MAVLink_mission_request_int_message if use_int else \
            mav.MAVLink_mission_request_message
        items = []
        for seq in range(count.count):
            (msg,) = self.send(build(1, 1, seq, 0), now_s)
            assert msg.get_type() == ("MISSION_ITEM_INT" if use_int else "MISSION_ITEM")
            assert (msg.seq, msg.target_system) == (seq, self.system)
            items.append(msg)
        self.send(mav.MAVLink_mission_ack_message(1, 1, 0, 0), now_s)
        return items


def as_mission(messages):
    return Mission(tuple(item_from_message(m) for m in messages))


def on_the_int_grid(mission):
    """The mission as MISSION_ITEM_INT carries it: latitude and longitude to 1e-7 degrees."""
    return Mission(tuple(replace(i, x=round(i.x * 1e7) / 1e7, y=round(i.y * 1e7) / 1e7)
                         for i in mission.items))


@pytest.fixture
def store(tmp_path):
    s = MissionStore(tmp_path / "mission.json")
    s.save(OLD)
    return s


@pytest.fixture
def changes():
    return []


@pytest.fixture
def proto(store, changes):
    return MissionProtocol(store, on_mission=changes.append)


def ack_of(out):
    acks = [m for m in out if m.get_type() == "MISSION_ACK"]
    assert len(acks) == 1, out
    return acks[0]


def texts(out):
    return [m.text for m in out if m.get_type() == "STATUSTEXT"]


@pytest.mark.parametrize("mission", [LOCAL_TRACK, GLOBAL_TRACK], ids=["local", "global"])
def test_upload_then_download_gives_the_same_mission_also_after_a_restart(store, proto, changes,
                                                                          mission):
    gcs = Gcs(proto)
    out = gcs.upload(mission)
    assert ack_of(out).type == mav.MAV_MISSION_ACCEPTED
    assert (out[0].target_system, out[0].target_component) == (255, 190)
    wire = as_mission(gcs.download())
    expected = on_the_int_grid(mission) if mission is GLOBAL_TRACK else mission
    assert wire == expected and changes == [expected] and store.load() == expected
    restarted = MissionProtocol(MissionStore(store.path))
    assert as_mission(Gcs(restarted).download()) == expected
    assert proto.counters.uploads_completed == 1 and proto.counters.requests_resent == 0


def test_wire_coordinates_follow_mavlink_scaling(proto):
    gcs = Gcs(proto)
    gcs.upload(Mission((MissionItem(WP, REL_INT, x=54.5333, y=18.5667),
                        MissionItem(WP, LOCAL, x=60.0, y=-90.25, z=5.0))))
    home, point = gcs.download()
    assert (home.x, home.y) == (545333000, 185667000)     # degrees × 1e7
    assert (point.x, point.y, point.z) == (600000, -902500, 5.0)   # metres × 1e4


def test_older_ground_station_uploading_mission_item_gets_mission_request(store, proto):
    gcs = Gcs(proto)
    (first,) = gcs.count(len(LOCAL_TRACK.items))
    assert first.get_type() == "MISSION_REQUEST_INT"
    (second,) = gcs.item(LOCAL_TRACK.items[0], 0, use_int=False)
    assert second.get_type() == "MISSION_REQUEST" and second.seq == 1
    out = gcs.upload(LOCAL_TRACK, use_int=False)
    assert ack_of(out).type == mav.MAV_MISSION_ACCEPTED
    downloaded = gcs.download(use_int=False)
    assert as_mission(downloaded) == LOCAL_TRACK == store.load()


def test_unanswered_request_is_resent_each_second_alternating_until_an_item_arrives(proto):
    gcs = Gcs(proto)
    gcs.count(3, now_s=0.0)
    assert proto.tick(0.5) == []
    (again,) = [gcs.down.carry(m) for m in proto.tick(REQUEST_RETRY_S + 0.01)]
    assert (again.get_type(), again.seq, again.target_system) == ("MISSION_REQUEST", 0, 255)
    (third,) = [gcs.down.carry(m) for m in proto.tick(2 * REQUEST_RETRY_S + 0.02)]
    assert third.get_type() == "MISSION_REQUEST_INT"
    (nxt,) = gcs.item(OLD.items[0], 0, now_s=2.5)
    assert nxt.get_type() == "MISSION_REQUEST_INT" and nxt.seq == 1
    resent = [gcs.down.carry(m) for m in proto.tick(2.5 + REQUEST_RETRY_S + 0.01)]
    assert [(m.get_type(), m.seq) for m in resent] == [("MISSION_REQUEST_INT", 1)]
    assert proto.counters.requests_resent == 3


def test_lost_request_then_the_upload_completes(store, proto):
    gcs = Gcs(proto)
    gcs.count(len(LOCAL_TRACK.items), now_s=0.0)
    t = 0.0
    for seq, item in enumerate(LOCAL_TRACK.items):
        if seq == 3:   # the request for item 3 is lost: the GCS waits for the retry
            t += 1.5
            (retry,) = [gcs.down.carry(m) for m in proto.tick(t)]
            assert retry.seq == 3
        out = gcs.item(item, seq, now_s=t)
        t += 0.01
    assert ack_of(out).type == mav.MAV_MISSION_ACCEPTED and store.load() == LOCAL_TRACK


def test_upload_abandoned_half_way_times_out_and_leaves_the_old_mission(store, proto, changes):
    gcs = Gcs(proto)
    gcs.count(len(LOCAL_TRACK.items), now_s=10.0)
    gcs.item(LOCAL_TRACK.items[0], 0, now_s=10.1)
    gcs.item(LOCAL_TRACK.items[1], 1, now_s=10.2)
    sent = []
    t = 10.2
    while not any(m.get_type() == "MISSION_ACK" for m in sent):
        t += 0.1
        sent += [gcs.down.carry(m) for m in proto.tick(t)]
        assert t < 30
    ack = ack_of(sent)
    assert ack.type == mav.MAV_MISSION_OPERATION_CANCELLED and ack.target_system == 255
    assert t == pytest.approx(10.2 + UPLOAD_TIMEOUT_S, abs=0.11)
    assert [m.seq for m in sent if m.get_type().startswith("MISSION_REQUEST")] == [2] * 7
    assert "timed out" in texts(sent)[0]
    assert not proto.uploading and proto.tick(t + 5) == []
    assert store.load() == OLD and proto.mission == OLD and changes == []
    assert as_mission(gcs.download()) == OLD
    late = gcs.item(LOCAL_TRACK.items[2], 2, now_s=t + 1)
    assert ack_of(late).type == mav.MAV_MISSION_ERROR


BAD = [
    (MissionItem(mav.MAV_CMD_NAV_TAKEOFF, LOCAL), mav.MAV_MISSION_UNSUPPORTED),
    (MissionItem(WP, mav.MAV_FRAME_BODY_FRD), mav.MAV_MISSION_UNSUPPORTED_FRAME),
    (MissionItem(WP, LOCAL, param1=-1), mav.MAV_MISSION_INVALID_PARAM1),
    (MissionItem(WP, LOCAL, param2=math.nan), mav.MAV_MISSION_INVALID_PARAM2),
    (MissionItem(mav.MAV_CMD_CONDITION_YAW, LOCAL, param3=5), mav.MAV_MISSION_INVALID_PARAM3),
    (MissionItem(WP, LOCAL, param4=math.inf), mav.MAV_MISSION_INVALID_PARAM4),
    (MissionItem(WP, REL_INT, x=95.0), mav.MAV_MISSION_INVALID_PARAM5_X),
    (MissionItem(WP, REL_INT, x=54.0, y=-190.0), mav.MAV_MISSION_INVALID_PARAM6_Y),
    (MissionItem(WP, LOCAL, z=5000.0), mav.MAV_MISSION_INVALID_PARAM7),
    (MissionItem(WP, LOCAL, z=math.nan), mav.MAV_MISSION_INVALID_PARAM7),
    (MissionItem(mav.MAV_CMD_DO_JUMP, mav.MAV_FRAME_MISSION, param1=6),
     mav.MAV_MISSION_INVALID_PARAM1),
]


@pytest.mark.parametrize("bad, code", BAD, ids=[mav.enums["MAV_MISSION_RESULT"][c].name
                                                  for _, c in BAD])
def test_bad_item_gets_its_result_code_and_the_stored_mission_stays(store, proto, changes, bad,
                                                                    code):
    gcs = Gcs(proto)
    mission = Mission(LOCAL_TRACK.items[:3] + (bad,) + LOCAL_TRACK.items[3:5])
    out = gcs.upload(mission)
    assert ack_of(out).type == code and ack_of(out).target_system == 255
    assert texts(out) and texts(out)[0].startswith("Item 3: ")
    assert not proto.uploading and proto.tick(100.0) == []
    assert store.load() == OLD and changes == [] and as_mission(gcs.download()) == OLD
    assert proto.counters.uploads_refused == 1


def test_too_many_items_is_no_space_before_any_request(store, proto):
    out = Gcs(proto).count(MAX_ITEMS + 1)
    assert ack_of(out).type == mav.MAV_MISSION_NO_SPACE and not proto.uploading
    assert str(MAX_ITEMS) in texts(out)[0] and store.load() == OLD


def test_a_second_ground_station_is_refused_while_one_uploads(store, proto):
    a, b = Gcs(proto, 255, 190), Gcs(proto, 254, 1)
    a.count(len(LOCAL_TRACK.items))
    a.item(LOCAL_TRACK.items[0], 0)
    for out in (b.count(2), b.item(OLD.items[1], 1),
                b.send(mav.MAVLink_mission_request_list_message(1, 1, 0), 0.0),
                b.send(mav.MAVLink_mission_request_int_message(1, 1, 0, 0), 0.0),
                b.send(mav.MAVLink_mission_clear_all_message(1, 1, 0), 0.0)):
        assert ack_of(out).type == mav.MAV_MISSION_DENIED and ack_of(out).target_system == 254
    assert proto.counters.denied == 5
    assert ack_of(a.upload(LOCAL_TRACK)).type == mav.MAV_MISSION_ACCEPTED
    assert ack_of(b.upload(OLD)).type == mav.MAV_MISSION_ACCEPTED   # free again afterwards
    assert store.load() == OLD


def test_a_new_count_from_the_uploader_restarts_its_upload(store, proto):
    gcs = Gcs(proto)
    gcs.count(5)
    gcs.item(LOCAL_TRACK.items[0], 0)
    assert ack_of(gcs.upload(OLD)).type == mav.MAV_MISSION_ACCEPTED and store.load() == OLD


def test_duplicate_items_are_ignored_and_an_item_ahead_re_requests_the_expected_one(store, proto):
    gcs = Gcs(proto)
    gcs.count(len(LOCAL_TRACK.items))
    gcs.item(LOCAL_TRACK.items[0], 0)
    (req2,) = gcs.item(LOCAL_TRACK.items[1], 1)
    assert gcs.item(LOCAL_TRACK.items[1], 1) == []             # a duplicate
    (again,) = gcs.item(LOCAL_TRACK.items[4], 4)               # ahead of the one expected
    assert (req2.seq, again.seq, again.get_type()) == (2, 2, "MISSION_REQUEST_INT")
    out = gcs.upload(LOCAL_TRACK)
    assert ack_of(out).type == mav.MAV_MISSION_ACCEPTED and store.load() == LOCAL_TRACK
    assert (proto.counters.duplicates_ignored, proto.counters.out_of_order) == (1, 1)


def test_a_duplicate_item_long_after_our_request_gets_the_request_again(proto):
    """The ground station repeats its last item when our request was lost: answer at once."""
    gcs = Gcs(proto)
    gcs.count(len(LOCAL_TRACK.items))
    gcs.item(LOCAL_TRACK.items[0], 0, now_s=0.0)
    assert gcs.item(LOCAL_TRACK.items[0], 0, now_s=0.01) == []     # doubled by the link
    (again,) = gcs.item(LOCAL_TRACK.items[0], 0, now_s=DUPLICATE_RESEND_S + 0.01)
    assert (again.get_type(), again.seq) == ("MISSION_REQUEST_INT", 1)
    assert gcs.item(LOCAL_TRACK.items[0], 0, now_s=DUPLICATE_RESEND_S + 0.02) == []
    assert (proto.counters.duplicates_ignored, proto.counters.requests_resent) == (2, 1)


def test_a_lost_final_ack_is_sent_again_when_the_last_item_comes_again(proto):
    gcs = Gcs(proto)
    gcs.upload(LOCAL_TRACK)
    last = len(LOCAL_TRACK.items) - 1
    assert ack_of(gcs.item(LOCAL_TRACK.items[last], last)).type == mav.MAV_MISSION_ACCEPTED
    assert gcs.item(LOCAL_TRACK.items[2], 2) == []
    assert proto.counters.uploads_completed == 1


def test_the_uploader_cancels_with_mission_ack(store, proto):
    gcs = Gcs(proto)
    gcs.count(4)
    gcs.item(LOCAL_TRACK.items[0], 0)
    assert gcs.send(mav.MAVLink_mission_ack_message(1, 1, mav.MAV_MISSION_OPERATION_CANCELLED,
                                                    0), 0.0) == []
    assert not proto.uploading and store.load() == OLD and proto.counters.uploads_cancelled == 1


def test_a_late_download_ack_does_not_cancel_the_next_upload(store, proto):
    """A lossy link that reorders delivers the ACK ending a download after the next COUNT."""
    gcs = Gcs(proto)
    gcs.count(len(LOCAL_TRACK.items))
    assert gcs.send(mav.MAVLink_mission_ack_message(1, 1, mav.MAV_MISSION_ACCEPTED, 0),
                    0.0) == []
    assert proto.uploading
    out = gcs.upload(LOCAL_TRACK)
    assert ack_of(out).type == mav.MAV_MISSION_ACCEPTED and store.load() == LOCAL_TRACK


def test_an_empty_upload_and_clear_all_store_the_empty_mission(store, proto, changes):
    gcs = Gcs(proto)
    assert ack_of(gcs.count(0)).type == mav.MAV_MISSION_ACCEPTED
    assert store.load() == Mission() and changes == [Mission()]
    gcs.upload(OLD)
    out = gcs.send(mav.MAVLink_mission_clear_all_message(1, 1, mav.MAV_MISSION_TYPE_ALL), 0.0)
    assert ack_of(out).type == mav.MAV_MISSION_ACCEPTED and store.load() == Mission()
    assert changes == [Mission(), OLD, Mission()] and gcs.download() == []


def test_other_mission_types_are_unsupported(store, proto):
    gcs = Gcs(proto)
    for out in (gcs.count(3, mission_type=mav.MAV_MISSION_TYPE_FENCE),
                gcs.send(mav.MAVLink_mission_request_list_message(
                    1, 1, mav.MAV_MISSION_TYPE_RALLY), 0.0),
                gcs.send(mav.MAVLink_mission_clear_all_message(1, 1, mav.MAV_MISSION_TYPE_FENCE),
                         0.0)):
        ack = ack_of(out)
        assert ack.type == mav.MAV_MISSION_UNSUPPORTED and ack.mission_type != 0
    assert not proto.uploading and store.load() == OLD


def test_partial_lists_are_refused_as_unsupported_and_change_nothing(store, proto):
    gcs = Gcs(proto)
    for msg in (mav.MAVLink_mission_write_partial_list_message(1, 1, 1, 1, 0),
                mav.MAVLink_mission_request_partial_list_message(1, 1, 0, 1, 0)):
        out = gcs.send(msg, 0.0)
        assert ack_of(out).type == mav.MAV_MISSION_UNSUPPORTED and "Partial" in texts(out)[0]
    assert not proto.uploading and store.load() == OLD


def test_set_current_answers_mission_current_and_refuses_a_missing_item(store):
    asked = []
    refuse = {5}

    def set_current(seq):
        asked.append(seq)
        return seq not in refuse

    proto = MissionProtocol(store, set_current=set_current)
    gcs = Gcs(proto)
    gcs.upload(LOCAL_TRACK)
    (cur,) = gcs.send(mav.MAVLink_mission_set_current_message(1, 1, 3), 0.0)
    assert (cur.get_type(), cur.seq, cur.total) == ("MISSION_CURRENT", 3, 6)
    for seq in (5, 40):
        out = gcs.send(mav.MAVLink_mission_set_current_message(1, 1, seq), 0.0)
        assert out[0].seq == 3 and texts(out) == [f"Mission item {seq} not set current"]
    assert asked == [3, 5]
    downloaded = gcs.download()
    assert [m.current for m in downloaded] == [0, 0, 0, 1, 0, 0, 0]


def test_download_puts_the_vehicles_home_at_item_0_and_refuses_a_missing_seq(store):
    home = MissionItem(WP, mav.MAV_FRAME_GLOBAL, x=54.5, y=18.5, z=0.0)
    gcs = Gcs(MissionProtocol(store, home=lambda: home))
    assert as_mission(gcs.download()).items == (home,) + OLD.items[1:]
    out = gcs.send(mav.MAVLink_mission_request_int_message(1, 1, 9, 0), 0.0)
    assert ack_of(out).type == mav.MAV_MISSION_INVALID_SEQUENCE


def test_messages_for_another_vehicle_are_ignored(store, proto):
    gcs = Gcs(proto)
    assert gcs.send(mav.MAVLink_mission_count_message(7, 1, 3, 0), 0.0) == []
    assert gcs.send(mav.MAVLink_mission_request_list_message(1, 42, 0), 0.0) == []
    assert gcs.send(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0.0) == []
    assert not proto.uploading and proto.counters.ignored == 3


class RefusingStore:
    """A store whose disk is full: save fails as MissionStore's does."""

    def __init__(self, inner):
        self.inner = inner

    def load(self):
        return self.inner.load()

    def save(self, mission):
        raise MissionStoreError(f"{self.inner.path}: cannot write: [Errno 28] No space left")


def test_a_store_that_cannot_write_answers_error_and_keeps_the_old_mission(store, changes):
    proto = MissionProtocol(RefusingStore(store), on_mission=changes.append)
    out = Gcs(proto).upload(LOCAL_TRACK)
    assert ack_of(out).type == mav.MAV_MISSION_ERROR and "not stored" in texts(out)[0]
    assert proto.mission == OLD and changes == [] and store.load() == OLD
