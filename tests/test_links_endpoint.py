"""Ground-station endpoints over real sockets on 127.0.0.1: every URL kind, TCP reconnects,
interleaved sources, signing (unsigned, wrong key and replayed packets refused) and the tlog read
back by pymavlink."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from autopilot.links.endpoint import GcsEndpoint, signing_timestamp
from autopilot.links.tlog import Tlog
from autopilot.links.transport import LinkUrlError, parse_link_url
from hal.mavlink import mavlink2, mavutil
from hal.timing import WallClock
from tests.ports import free_tcp_port, free_udp_port

KEY = bytes(range(32))


def _heartbeat() -> Any:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 19,
        mavlink2.MAV_STATE_STANDBY, 3)


def _until(get: Callable[[], list[Any]], count: int = 1, timeout_s: float = 3.0) -> list[Any]:
    got: list[Any] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count and time.monotonic() < deadline:
        got += get()
        time.sleep(0.005)
    return got


def _gcs_messages(gcs: Any) -> Callable[[], list[Any]]:
    def read() -> list[Any]:
        msg = gcs.recv_match(blocking=False)
        return [] if msg is None else [msg]
    return read


@pytest.fixture
def clock() -> WallClock:
    return WallClock()


def test_udpin_endpoint_answers_the_client_that_spoke(clock: WallClock) -> None:
    port = free_udp_port()
    endpoint = GcsEndpoint(f"udpin:127.0.0.1:{port}", clock)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
    try:
        gcs.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        got = _until(endpoint.receive)
        assert [m.get_type() for m in got] == ["HEARTBEAT"] and got[0].get_srcSystem() == 255
        endpoint.send(_heartbeat())
        reply = _until(_gcs_messages(gcs))
        assert reply and reply[0].type == mavlink2.MAV_TYPE_SUBMARINE
        assert reply[0].get_srcSystem() == 1 and reply[0].get_srcComponent() == 1
    finally:
        endpoint.close()
        gcs.close()


def test_udpout_endpoint_reaches_a_listening_ground_station(clock: WallClock) -> None:
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    endpoint = GcsEndpoint(f"udpout:127.0.0.1:{port}", clock)
    try:
        endpoint.send(_heartbeat())
        assert _until(_gcs_messages(gcs))
        gcs.mav.ping_send(1, 2, 1, 1)
        assert [m.get_type() for m in _until(endpoint.receive)] == ["PING"]
    finally:
        endpoint.close()
        gcs.close()


def test_tcp_clients_connect_drop_and_reconnect(clock: WallClock) -> None:
    port = free_tcp_port()
    endpoint = GcsEndpoint(f"tcpin:127.0.0.1:{port}", clock)
    try:
        for attempt in range(3):
            gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=250 + attempt)
            gcs.mav.ping_send(attempt, 7, 0, 0)
            got = _until(endpoint.receive)
            assert got and got[0].seq == 7 and got[0].get_srcSystem() == 250 + attempt
            endpoint.send(_heartbeat())
            assert _until(_gcs_messages(gcs))
            gcs.close()
            _until(endpoint.receive, count=1, timeout_s=0.2)
        assert endpoint.transport_counters.connections == 3
        assert endpoint.transport_counters.disconnects == 3
    finally:
        endpoint.close()


def test_two_tcp_clients_interleaved_each_parsed_whole(clock: WallClock) -> None:
    port = free_tcp_port()
    endpoint = GcsEndpoint(f"tcpin:127.0.0.1:{port}", clock)
    a = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=201)
    b = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=202)
    try:
        for i in range(20):
            a.mav.ping_send(i, i, 0, 0)
            b.mav.ping_send(i, i, 0, 0)
        got = _until(endpoint.receive, count=40)
        assert sorted((m.get_srcSystem(), m.seq) for m in got) == sorted(
            (s, i) for s in (201, 202) for i in range(20))
        assert endpoint.counters.parse_errors == 0
    finally:
        for conn in (a, b, endpoint):
            conn.close()


def test_tcp_client_endpoint_reconnects_to_a_server(clock: WallClock) -> None:
    port = free_tcp_port()
    server = GcsEndpoint(f"tcpin:127.0.0.1:{port}", clock)
    client = GcsEndpoint(f"tcp:127.0.0.1:{port}", clock)
    try:
        def exchange() -> list[Any]:
            client.send(_heartbeat())
            client.receive()
            return server.receive()
        assert _until(exchange)
    finally:
        client.close()
        server.close()


def test_garbage_and_bad_crc_are_counted_not_raised(clock: WallClock) -> None:
    port = free_udp_port()
    endpoint = GcsEndpoint(f"udpin:127.0.0.1:{port}", clock)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        packet = bytearray(mavlink2.MAVLink_ping_message(1, 2, 0, 0).pack(
            mavlink2.MAVLink(None, 255, 0)))
        packet[-1] ^= 0xFF
        raw.sendto(bytes(packet), ("127.0.0.1", port))
        raw.sendto(b"\xfe\x09garbage that is not mavlink", ("127.0.0.1", port))
        time.sleep(0.1)
        assert endpoint.receive() == []
    assert endpoint.counters.parse_errors + endpoint.counters.unknown_messages >= 2
    endpoint.close()


def test_signing_refuses_unsigned_wrong_key_and_replayed_packets(clock: WallClock) -> None:
    port = free_udp_port()
    endpoint = GcsEndpoint(f"udpin:127.0.0.1:{port}", clock)
    endpoint.set_signing_key(KEY, time.time())
    good = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
    good.setup_signing(KEY, sign_outgoing=True)
    wrong = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=254)
    wrong.setup_signing(bytes(32), sign_outgoing=True)
    unsigned = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=253)
    captured: list[bytes] = []
    try:
        good.mav.ping_send(1, 1, 0, 0)
        assert [m.get_srcSystem() for m in _until(endpoint.receive)] == [255]
        signed_packet = mavlink2.MAVLink_ping_message(2, 2, 0, 0)
        captured.append(bytes(signed_packet.pack(good.mav)))
        good.write(captured[0])
        assert _until(endpoint.receive)
        good.write(captured[0])  # the same bytes again: a replay
        wrong.mav.ping_send(3, 3, 0, 0)
        unsigned.mav.ping_send(4, 4, 0, 0)
        unsigned.mav.radio_status_send(200, 190, 100, 10, 10, 0, 0)
        got = _until(endpoint.receive, count=2, timeout_s=0.5)
        assert [m.get_type() for m in got] == ["RADIO_STATUS"]
        assert endpoint.counters.signature_rejects == 3
        endpoint.send(_heartbeat())
    finally:
        for conn in (good, wrong, unsigned, endpoint):
            conn.close()


def test_tlog_read_back_message_for_message(clock: WallClock, tmp_path: Path) -> None:
    port = free_udp_port()
    tlog = Tlog(tmp_path, time.time)
    endpoint = GcsEndpoint(f"udpin:127.0.0.1:{port}", clock, tlog=tlog)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
    try:
        for i in range(5):
            gcs.mav.ping_send(i, i, 0, 0)
        assert len(_until(endpoint.receive, count=5)) == 5
        for _ in range(3):
            endpoint.send(_heartbeat())
        tlog.close()
        log = mavutil.mavlink_connection(str(tlog.path))
        read = []
        while (msg := log.recv_match()) is not None:
            read.append((msg.get_type(), msg.get_srcSystem()))
        assert read == [("PING", 255)] * 5 + [("HEARTBEAT", 1)] * 3
    finally:
        endpoint.close()
        gcs.close()


def test_tlog_rotates_by_size_and_keeps_the_newest(tmp_path: Path) -> None:
    tlog = Tlog(tmp_path, time.time, max_bytes=200, keep_files=3)
    packet = bytes(_heartbeat().pack(mavlink2.MAVLink(None, 1, 1)))
    for _ in range(100):
        tlog.write(packet)
    tlog.close()
    files = sorted(tmp_path.glob("*.tlog"))
    assert len(files) == 3
    assert all(f.stat().st_size <= 200 + len(packet) + 8 for f in files)


@pytest.mark.parametrize(("url", "message"), [
    ("garbage", "expected one of"),
    ("udpout:127.0.0.1:99999", "must be 1..65535"),
    ("tcpin:127.0.0.1:http", "is not a number"),
    ("serial:/dev/ttyS0:57600", "expected one of"),
])
def test_bad_link_urls_are_refused_with_the_reason(url: str, message: str) -> None:
    with pytest.raises(LinkUrlError, match=message):
        parse_link_url(url)


def test_a_datagram_cut_short_does_not_swallow_the_next_one(clock: WallClock) -> None:
    port = free_udp_port()
    endpoint = GcsEndpoint(f"udpin:127.0.0.1:{port}", clock)
    packer = mavlink2.MAVLink(None, 9, 0)
    frames = [bytes(mavlink2.MAVLink_ping_message(i, i, 0, 0).pack(packer)) for i in range(3)]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.sendto(frames[0][:9], ("127.0.0.1", port))
        raw.sendto(frames[1], ("127.0.0.1", port))
        raw.sendto(frames[2] + frames[0][:5], ("127.0.0.1", port))
        got = _until(endpoint.receive, count=2)
    assert [m.seq for m in got] == [1, 2]
    assert endpoint.counters.parse_errors == 2
    endpoint.close()


def _signed_ping(key: bytes, system: int, component: int, link_id: int, stamp: int) -> bytes:
    packer = mavlink2.MAVLink(None, system, component)
    packer.signing.secret_key, packer.signing.sign_outgoing = key, True
    packer.signing.link_id, packer.signing.timestamp = link_id, stamp
    return bytes(mavlink2.MAVLink_ping_message(stamp, 0, 0, 0).pack(packer))


def test_a_wrong_key_from_the_future_cannot_lock_the_ground_station_out(
        clock: WallClock) -> None:
    port = free_udp_port()
    endpoint = GcsEndpoint(f"udpin:127.0.0.1:{port}", clock)
    endpoint.set_signing_key(KEY, time.time())
    now = signing_timestamp(time.time())
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.sendto(_signed_ping(KEY, 255, 190, 3, now), ("127.0.0.1", port))
        assert len(_until(endpoint.receive)) == 1
        # the ground station's own stream (link 3, 255/190), a year ahead, without the key
        gcs.sendto(_signed_ping(bytes(32), 255, 190, 3, now + 100_000 * 86400 * 365),
                   ("127.0.0.1", port))
        gcs.sendto(_signed_ping(KEY, 255, 190, 3, now + 1), ("127.0.0.1", port))
        got = _until(endpoint.receive)
    assert [m.time_usec for m in got] == [now + 1]
    assert endpoint.counters.signature_rejects == 1
    endpoint.close()


def test_replays_from_another_address_or_link_and_stale_new_streams_are_refused(
        clock: WallClock) -> None:
    ports = free_udp_port(), free_udp_port()
    endpoints = [GcsEndpoint(f"udpin:127.0.0.1:{p}", clock) for p in ports]
    shared = mavlink2.MAVLinkSigning()
    for endpoint in endpoints:
        endpoint.share_verification(shared)
        endpoint.set_signing_key(KEY, time.time())
    now = signing_timestamp(time.time())
    packet = _signed_ping(KEY, 255, 190, 0, now)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        gcs.sendto(packet, ("127.0.0.1", ports[0]))
        assert len(_until(endpoints[0].receive)) == 1
        attacker.sendto(packet, ("127.0.0.1", ports[0]))   # the same bytes, another address
        attacker.sendto(packet, ("127.0.0.1", ports[1]))   # and on the other link
        # a stream never heard, signed with the key, but two minutes old
        attacker.sendto(_signed_ping(KEY, 200, 1, 0, now - 12_000_000), ("127.0.0.1", ports[1]))
        time.sleep(0.2)
        assert endpoints[0].receive() == [] and endpoints[1].receive() == []
    assert sum(e.counters.signature_rejects for e in endpoints) == 3
    for endpoint in endpoints:
        endpoint.close()


def test_our_signing_time_stamp_follows_the_calendar(clock: WallClock) -> None:
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    endpoint = GcsEndpoint(f"udpout:127.0.0.1:{port}", clock)
    start = time.time()
    endpoint.set_signing_key(KEY, start)
    endpoint.keep_time(start + 3600.0)   # an hour later, few packets sent meanwhile
    gcs.setup_signing(KEY, sign_outgoing=False)   # a ground station that connects now
    gcs.mav.signing.timestamp = signing_timestamp(start + 3600.0)
    try:
        endpoint.send(_heartbeat())
        got = _until(_gcs_messages(gcs))
        assert got and got[0].get_type() == "HEARTBEAT" and got[0].get_signed()
    finally:
        endpoint.close()
        gcs.close()
