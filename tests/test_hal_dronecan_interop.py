"""Interoperability with a peer: the dronecan package's own Node receive and broadcast paths.

The peer is ``dronecan.node.Node`` (its TransferManager, handler dispatch, transfer-id counters
and broadcast) on a python-can virtual bus, through a minimal driver adapter written here. The
package's own python-can driver is not used: it passes receive timeouts in milliseconds and
calls ``flush_tx_buffer()`` (see DESIGN.md).
"""

from __future__ import annotations

import dataclasses
import itertools

import can
import dronecan
import pytest
from dronecan.driver.common import AbstractDriver, CANFrame

from hal.can_bus import CanLink
from hal.dronecan_codec import (
    ESC_STATUS_ID,
    NODE_STATUS_ID,
    PRIORITY_RAW_COMMAND,
    RAW_COMMAND_ID,
    Decoder,
    EscStatus,
    NodeStatus,
)
from hal.esc_command import EscCommandSender
from hal.esc_node import EscNodeHost
from hal.esc_telemetry import EscTelemetry
from hal.timing import LockstepClock
from hal.vehicle import load_vehicle

_channels = itertools.count()


class _VirtualBusDriver(AbstractDriver):
    """dronecan driver over a python-can bus, timeouts in seconds."""

    def __init__(self, bus: can.BusABC) -> None:
        super().__init__()
        self.bus = bus

    def receive(self, timeout=None):
        msg = self.bus.recv(timeout)
        if msg is None:
            return None
        frame = CANFrame(msg.arbitration_id, bytearray(msg.data), msg.is_extended_id)
        self._rx_hook(frame)
        return frame

    def send(self, message_id, message, extended=False, canfd=False):
        self.bus.send(can.Message(arbitration_id=message_id, data=bytes(message),
                                  is_extended_id=extended))

    def close(self):
        self.bus.shutdown()


@pytest.fixture
def peer():
    """(our link, dronecan Node with node id 99) on one fresh virtual bus."""
    channel = f"interop-{next(_channels)}"
    link = CanLink(f"virtual:{channel}")
    node = dronecan.node.Node(_VirtualBusDriver(can.Bus(interface="virtual", channel=channel)),
                              node_id=99)
    yield link, node
    node.close()
    link.close()


def _first_thrusters(escs: int):
    """bluerov2_heavy cut to its first ``escs`` thrusters."""
    vehicle = load_vehicle("bluerov2_heavy")
    return dataclasses.replace(vehicle, thrusters=vehicle.thrusters[:escs])


@pytest.mark.parametrize("escs", [4, 6, 8])
def test_raw_command_we_send_is_decoded_by_dronecan_into_the_same_values(peer, escs):
    link, node = peer
    vehicle = _first_thrusters(escs)
    sender = EscCommandSender(link, vehicle)
    received = []
    node.add_handler(dronecan.uavcan.equipment.esc.RawCommand,
                     lambda event: received.append(event))
    sent = []
    for k in range(3):
        thrusts = [(-1) ** i * (10.0 + 3.0 * i + k) for i in range(escs)]
        assert sender.send_thrusts(thrusts, armed=True)
        sent.append(sender.last_commands)
    node.spin(0)
    assert [tuple(e.message.cmd) for e in received] == sent
    assert [e.transfer.transfer_id for e in received] == [0, 1, 2]
    assert {e.transfer.source_node_id for e in received} == {10}
    assert {e.transfer.transfer_priority for e in received} == {PRIORITY_RAW_COMMAND}
    assert all(any(c != 0 for c in s) for s in sent)


@pytest.mark.parametrize("escs", [4, 6, 8])
def test_raw_command_broadcast_by_dronecan_is_decoded_by_the_esc_nodes(peer, escs):
    link, node = peer
    host = EscNodeHost.from_vehicle(_first_thrusters(escs), link)
    commands = [(-1) ** i * (1000 * i + 17) for i in range(escs)]
    before = host.raw_commands_received
    node.broadcast(dronecan.uavcan.equipment.esc.RawCommand(cmd=commands))
    assert host.wait_for_command(before, timeout_s=5.0)
    host.service(0.0)
    assert [n.command for n in host.nodes] == commands


def test_status_and_node_status_we_send_are_decoded_by_dronecan(peer):
    link, node = peer
    host = EscNodeHost.from_vehicle(load_vehicle("ukwial"), link)
    esc = host.esc(4)
    esc.set_telemetry(rpm=1499, current_a=11.5, voltage_v=301.0, temperature_k=330.0,
                      error_count=3, power_rating_pct=88)
    statuses, node_statuses = [], []
    node.add_handler(dronecan.uavcan.equipment.esc.Status, statuses.append)
    node.add_handler(dronecan.uavcan.protocol.NodeStatus, node_statuses.append)
    host.service(0.0)
    host.service(0.02)
    node.spin(0)
    mine = [e.message for e in statuses if e.transfer.source_node_id == esc.node_id]
    assert mine, "no Status from node 24"
    m = mine[-1]
    assert (m.esc_index, m.rpm, m.current, m.voltage, m.temperature, m.error_count,
            m.power_rating_pct) == (4, 1499, 11.5, 301.0, 330.0, 3, 88)
    assert {e.transfer.source_node_id for e in node_statuses} >= {t.node_id for t in host.nodes}


def test_status_and_node_status_broadcast_by_dronecan_are_decoded_by_telemetry(peer):
    link, node = peer
    vehicle = load_vehicle("ukwial")
    vehicle = dataclasses.replace(vehicle, thrusters=tuple(
        dataclasses.replace(t, node_id=99) if t.esc_index == 2 else t
        for t in vehicle.thrusters))
    telemetry = EscTelemetry(link, vehicle, clock=LockstepClock(5.0))
    node.broadcast(dronecan.uavcan.equipment.esc.Status(
        esc_index=2, rpm=-900, current=4.25, voltage=299.5, temperature=310.0, error_count=12,
        power_rating_pct=33))
    node.health = 1
    node.mode = 0
    node._send_node_status()
    assert telemetry.poll(timeout_s=1.0) >= 4
    sample = telemetry.status(2)
    assert sample is not None and sample.node_id == 99 and sample.received_s == 5.0
    assert sample.status == EscStatus(esc_index=2, rpm=-900, current_a=4.25, voltage_v=299.5,
                                      temperature_k=310.0, error_count=12, power_rating_pct=33)
    node_sample = telemetry.node_status(99)
    assert node_sample is not None
    assert (node_sample.status.health, node_sample.status.mode) == (1, 0)


def test_decoder_reports_data_type_ids_and_transfer_ids_as_dronecan_sends_them(peer):
    link, node = peer
    decoder = Decoder()
    node.broadcast(dronecan.uavcan.protocol.NodeStatus(uptime_sec=42, health=2, mode=1))
    for _ in range(2):
        node.broadcast(dronecan.uavcan.equipment.esc.RawCommand(cmd=[1, 2, 3, 4, 5, 6, 7]))
    out = []
    while (msg := link.recv(0.2)) is not None:
        received = decoder.feed(msg)
        if received is not None:
            out.append(received)
    assert [(r.data_type_id, r.transfer_id) for r in out] == [
        (NODE_STATUS_ID, 0), (RAW_COMMAND_ID, 0), (RAW_COMMAND_ID, 1)]
    assert out[0].value == NodeStatus(uptime_s=42, health=2, mode=1)
    assert out[2].value == (1, 2, 3, 4, 5, 6, 7)
    assert ESC_STATUS_ID == 1034
