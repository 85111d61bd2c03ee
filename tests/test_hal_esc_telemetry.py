"""ESC telemetry receiver (hal.esc_telemetry): values, receive times, and malformed input.

Every bad input is sent as real frames on a python-can virtual bus; it must be ignored, counted,
and leave the values the autopilot reads as they were.
"""

from __future__ import annotations

import itertools
import threading

import can
import dronecan
import pytest
from dronecan import transport

from hal.can_bus import CanLink
from hal.dronecan_codec import Decoder, Encoder, EscStatus, NodeStatus
from hal.esc_telemetry import EscTelemetry
from hal.timing import LockstepClock
from hal.vehicle import load_vehicle

_channels = itertools.count()
VEHICLE = load_vehicle("ukwial")  # ESC indices 0..5 on nodes 20..25


@pytest.fixture
def rig():
    """(telemetry on the autopilot's link, a second link to inject frames, the clock)."""
    channel = f"virtual:telemetry-{next(_channels)}"
    autopilot, injector = CanLink(channel), CanLink(channel)
    clock = LockstepClock()
    yield EscTelemetry(autopilot, VEHICLE, clock=clock), injector, clock
    autopilot.close()
    injector.close()


def _status(rpm: int, esc_index: int = 0) -> EscStatus:
    return EscStatus(esc_index=esc_index, rpm=rpm, current_a=2.0, voltage_v=300.0,
                     temperature_k=300.0, error_count=0, power_rating_pct=10)


def _send(link: CanLink, frames: list[can.Message]) -> None:
    assert link.send_all(frames) == len(frames)


def _with_data(msg: can.Message, data: bytes) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=True, data=data)


def test_latest_status_per_esc_with_receive_time_on_the_callers_clock(rig):
    telemetry, injector, clock = rig
    esc0, esc3 = Encoder(20), Encoder(23)
    clock.set_s(12.5)
    _send(injector, esc0.esc_status(_status(100)))
    _send(injector, esc3.esc_status(_status(-300, esc_index=3)))
    _send(injector, esc3.node_status(NodeStatus(uptime_s=7, health=1, mode=0)))
    assert telemetry.poll(timeout_s=1.0) == 7
    clock.set_s(12.52)
    _send(injector, esc0.esc_status(_status(150)))
    telemetry.poll(timeout_s=1.0)
    first, fourth = telemetry.status(0), telemetry.status(3)
    assert (first.status.rpm, first.received_s, first.node_id) == (150, 12.52, 20)
    assert (fourth.status.rpm, fourth.received_s) == (-300, 12.5)
    assert telemetry.status(1) is None
    node = telemetry.node_status(23)
    assert (node.status.uptime_s, node.status.health, node.received_s) == (7, 1, 12.5)
    assert telemetry.status_counts() == {0: 2, 3: 1}
    assert telemetry.counters().status_received == 3


def test_poll_is_bounded_by_max_frames(rig):
    telemetry, injector, _ = rig
    encoder = Encoder(21)
    for k in range(10):
        _send(injector, encoder.esc_status(_status(k, esc_index=1)))
    assert telemetry.poll(max_frames=12) == 12
    assert telemetry.poll(max_frames=100) == 18
    assert telemetry.status(1).status.rpm == 9


def test_reader_thread_delivers_status(rig):
    telemetry, injector, _ = rig
    arrived = threading.Event()
    telemetry.start()
    try:
        _send(injector, Encoder(25).esc_status(_status(555, esc_index=5)))
        for _ in range(100):
            sample = telemetry.status(5)
            if sample is not None:
                arrived.set()
                break
            arrived.wait(0.05)
    finally:
        telemetry.stop()
    assert arrived.is_set() and telemetry.status(5).status.rpm == 555


def _good_baseline(telemetry, injector, clock) -> None:
    clock.set_s(1.0)
    _send(injector, Encoder(20).esc_status(_status(100)))
    _send(injector, Encoder(20).node_status(NodeStatus(uptime_s=3)))
    telemetry.poll(timeout_s=1.0)
    clock.set_s(2.0)


def _assert_baseline_unchanged(telemetry) -> None:
    sample = telemetry.status(0)
    assert (sample.status.rpm, sample.received_s) == (100, 1.0)
    assert telemetry.node_status(20).status.uptime_s == 3
    assert telemetry.status_counts() == {0: 1}


def test_wrong_dlc_is_ignored_and_counted(rig):
    telemetry, injector, clock = rig
    _good_baseline(telemetry, injector, clock)
    (frame,) = Encoder(20).node_status(NodeStatus(uptime_s=99))
    status = Encoder(20).esc_status(_status(7777))
    _send(injector, [_with_data(frame, frame.data[:3] + frame.data[-1:])])  # short NodeStatus
    _send(injector, [_with_data(frame, b"")])                               # DLC 0
    _send(injector, status[:2] + [_with_data(status[2], status[2].data[1:])])  # short last frame
    telemetry.poll(timeout_s=1.0)
    c = telemetry.counters()
    assert c.malformed_frames == 2
    assert c.crc_failures == 1  # the shortened multi-frame Status no longer matches its CRC
    _assert_baseline_unchanged(telemetry)


def test_bad_tail_byte_is_ignored_and_counted(rig):
    telemetry, injector, clock = rig
    _good_baseline(telemetry, injector, clock)
    frames = Encoder(20).esc_status(_status(8888))
    tail = frames[1].data[-1]
    flipped_toggle = _with_data(frames[1], frames[1].data[:-1] + bytes([tail ^ 0x20]))
    _send(injector, [frames[0], flipped_toggle, frames[2]])
    no_start = _with_data(frames[0], frames[0].data[:-1] + bytes([frames[0].data[-1] & 0x7F]))
    _send(injector, [no_start])
    telemetry.poll(timeout_s=1.0)
    c = telemetry.counters()
    assert c.unassemblable_transfers == 1  # the toggle error
    assert c.malformed_frames == 1  # the frame that starts no transfer
    assert c.status_received == 1
    _assert_baseline_unchanged(telemetry)


def test_bad_multi_frame_crc_is_ignored_and_counted(rig):
    telemetry, injector, clock = rig
    _good_baseline(telemetry, injector, clock)
    frames = Encoder(20).esc_status(_status(9999))
    bad_crc = _with_data(frames[0], bytes([frames[0].data[0] ^ 0xFF]) + frames[0].data[1:])
    _send(injector, [bad_crc, *frames[1:]])
    telemetry.poll(timeout_s=1.0)
    assert telemetry.counters().crc_failures == 1
    _assert_baseline_unchanged(telemetry)


def test_unknown_data_type_id_is_ignored_and_counted(rig):
    telemetry, injector, clock = rig
    _good_baseline(telemetry, injector, clock)
    transfer = transport.Transfer(payload=dronecan.uavcan.protocol.NodeStatus(uptime_sec=5),
                                  source_node_id=20, transfer_id=1, transfer_priority=24)
    transfer.data_type_id = 1004
    assert (1004, dronecan.dsdl.CompoundType.KIND_MESSAGE) not in dronecan.DATATYPES
    _send(injector, [can.Message(arbitration_id=f.message_id, data=f.bytes, is_extended_id=True)
                     for f in transfer.to_frames()])
    telemetry.poll(timeout_s=1.0)
    assert telemetry.counters().unknown_data_type == 1
    _assert_baseline_unchanged(telemetry)


def test_unknown_node_claiming_a_known_esc_index_is_ignored_and_counted(rig):
    telemetry, injector, clock = rig
    _good_baseline(telemetry, injector, clock)
    _send(injector, Encoder(77).esc_status(_status(-5000, esc_index=0)))
    _send(injector, Encoder(77).node_status(NodeStatus(uptime_s=1000)))
    telemetry.poll(timeout_s=1.0)
    c = telemetry.counters()
    assert c.unknown_node_frames == 4
    assert telemetry.node_status(77) is None
    _assert_baseline_unchanged(telemetry)


def test_known_node_reporting_another_esc_index_is_ignored_and_counted(rig):
    telemetry, injector, clock = rig
    _good_baseline(telemetry, injector, clock)
    _send(injector, Encoder(21).esc_status(_status(-4000, esc_index=0)))  # node 21 is ESC 1
    telemetry.poll(timeout_s=1.0)
    assert telemetry.counters().wrong_esc_index == 1
    _assert_baseline_unchanged(telemetry)


def test_good_frames_still_decode_after_garbage(rig):
    telemetry, injector, clock = rig
    _good_baseline(telemetry, injector, clock)
    frames = Encoder(20).esc_status(_status(1))
    _send(injector, [frames[0], frames[1]])  # a transfer left incomplete
    _send(injector, [can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False)])
    _send(injector, Encoder(20).esc_status(_status(200)))
    telemetry.poll(timeout_s=1.0)
    assert telemetry.status(0).status.rpm == 200
    assert telemetry.counters().malformed_frames == 1  # the 11-bit frame


def test_own_echo_is_not_counted_as_unknown(rig):
    telemetry, injector, clock = rig
    _send(injector, Encoder(10).raw_command([1, 2, 3, 4, 5, 6]))
    telemetry.poll(timeout_s=1.0)
    c = telemetry.counters()
    assert (c.own_frames, c.unknown_node_frames) == (2, 0)


def test_polling_while_the_reader_thread_runs_loses_no_multi_frame_transfer(rig):
    telemetry, injector, _ = rig
    encoder = Encoder(22)
    telemetry.start()
    try:
        for k in range(200):
            _send(injector, encoder.esc_status(_status(k, esc_index=2)))
            telemetry.poll()
        for _ in range(200):
            if telemetry.counters().status_received == 200:
                break
            threading.Event().wait(0.02)
    finally:
        telemetry.stop()
    c = telemetry.counters()
    assert (c.status_received, c.unassemblable_transfers, c.crc_failures) == (200, 0, 0)
    assert telemetry.status(2).status.rpm == 199


def test_transfer_left_incomplete_is_dropped_and_counted_after_its_timeout():
    decoder = Decoder(stale_after_s=0.01)
    frames = Encoder(20).esc_status(_status(5))
    decoder.feed(frames[0])
    decoder.feed(frames[1])
    threading.Event().wait(0.05)
    assert decoder.feed(frames[2]) is None  # its transfer was dropped: an orphan now
    c = decoder.counters
    assert (c.unassemblable_transfers, c.malformed_frames, c.transfers) == (1, 1, 0)
