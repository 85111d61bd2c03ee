"""ESC command sender (hal.esc_command): thrust → RawCommand through the vehicle's thrust curve."""

from __future__ import annotations

import dataclasses
import math

import pytest

from hal.can_bus import CanLink
from hal.dronecan_codec import RAW_COMMAND_ID, Decoder
from hal.esc_command import EscCommandError, EscCommandSender
from hal.vehicle import load_vehicle


def _received_commands(link: CanLink) -> list[tuple[int, ...]]:
    decoder = Decoder()
    out = []
    while (msg := link.recv(0.0)) is not None:
        received = decoder.feed(msg)
        if received is not None and received.data_type_id == RAW_COMMAND_ID:
            assert received.source_node_id == 10
            out.append(received.value)
    return out


def test_thrust_maps_through_each_thrusters_curve_to_its_esc_index(virtual_link_pair):
    autopilot, listener = virtual_link_pair
    vehicle = load_vehicle("ukwial")
    sender = EscCommandSender(autopilot, vehicle)
    thrusts = [750.0, -750.0, 187.5, -10.0, 0.0, 2000.0]
    assert sender.send_thrusts(thrusts, armed=True)
    (commands,) = _received_commands(listener)
    assert commands == tuple(t.command_for_thrust(f) for t, f in zip(vehicle.thrusters, thrusts,
                                                                     strict=True))
    assert commands[0] == 8191 and commands[1] == -8191 and commands[4] == 0
    assert commands[5] == 8191  # beyond the limit: full scale, not more
    assert commands[2] == round(8191 * math.sqrt(187.5 / 750.0))


def test_disarmed_sends_neutral_for_every_esc(virtual_link_pair):
    autopilot, listener = virtual_link_pair
    sender = EscCommandSender(autopilot, load_vehicle("bluerov2_heavy"))
    assert sender.send_thrusts([30.0] * 8, armed=False)
    assert sender.send_neutral()
    assert _received_commands(listener) == [(0,) * 8, (0,) * 8]


def test_one_broadcast_per_call_covers_unused_esc_indices_with_zero(virtual_link_pair):
    autopilot, listener = virtual_link_pair
    vehicle = load_vehicle("ukwial")
    moved = dataclasses.replace(vehicle, thrusters=tuple(
        dataclasses.replace(t, esc_index=t.esc_index + 2 * (t.esc_index >= 3))
        for t in vehicle.thrusters))
    sender = EscCommandSender(autopilot, moved)
    sender.send_commands([1, 2, 3, 4, 5, 6], armed=True)
    sender.send_commands([6, 5, 4, 3, 2, 1], armed=True)
    assert _received_commands(listener) == [(1, 2, 3, 0, 0, 4, 5, 6), (6, 5, 4, 0, 0, 3, 2, 1)]
    assert sender.transfers_sent == 2


def test_bad_vectors_are_refused_and_nothing_is_sent(virtual_link_pair):
    autopilot, listener = virtual_link_pair
    sender = EscCommandSender(autopilot, load_vehicle("ukwial"))
    with pytest.raises(EscCommandError, match="expected 6 values"):
        sender.send_thrusts([1.0] * 5, armed=True)
    with pytest.raises(EscCommandError, match="not finite"):
        sender.send_thrusts([1.0, math.nan, 0.0, 0.0, 0.0, 0.0], armed=True)
    with pytest.raises(EscCommandError, match="-8191..8191"):
        sender.send_commands([9000, 0, 0, 0, 0, 0], armed=True)
    assert _received_commands(listener) == []
    assert sender.transfers_sent == 0


def test_send_failure_is_counted_not_raised(virtual_link_pair):
    autopilot, _ = virtual_link_pair
    sender = EscCommandSender(autopilot, load_vehicle("ukwial"), node_id=11)
    autopilot.close()
    assert not sender.send_thrusts([0.0] * 6, armed=True)
    assert sender.send_failures == 1 and sender.node_id == 11


def test_autopilot_node_status_goes_out_once_a_second_on_the_callers_clock(virtual_link_pair):
    autopilot, listener = virtual_link_pair
    sender = EscCommandSender(autopilot, load_vehicle("ukwial"))
    sent = [sender.publish_node_status(100.0 + k * 0.01) for k in range(301)]  # 3 s at 100 Hz
    assert sum(sent) == 4 and sent[0] and sent[100] and sent[300]
    decoder = Decoder()
    statuses = []
    while (msg := listener.recv(0.0)) is not None:
        received = decoder.feed(msg)
        if received is not None:
            statuses.append((received.source_node_id, received.value.uptime_s))
    assert statuses == [(10, 0), (10, 1), (10, 2), (10, 3)]
