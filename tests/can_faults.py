"""Bad CAN frames for the fault tests: one round of every kind, and what each must be counted as.

Not a test module: ``test_can_faults.py`` puts these on the vehicle's bus (in-process on a
``virtual`` bus, and end to end on the ``udp_multicast`` bus of two processes). Every frame is
built with the HAL's own codec (``hal.dronecan_codec.Encoder``) and then spoilt, so each kind
is one precise fault; :data:`PER_ROUND` says which counter of
``hal.esc_telemetry.TelemetryCounters`` each round adds to, and by how much. Nothing a round
sends may change what the vehicle does: a spoofed Status says "rpm 0, no current" (a dead
motor, if it were believed), a spoofed NodeStatus says CRITICAL.

Every transfer sent with a known node's id goes at a priority that node does not use
(:data:`SPOOF_PRIORITY`), so it never shares a reassembly key with one of that node's own
transfers in flight on a shared bus (which would spoil that one too, and the count). No frame is
a RawCommand: the simulated ESCs obey a RawCommand from any node, as real ones do, and in
lockstep the simulator takes any RawCommand for the autopilot's answer.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

import can

from hal.dronecan_codec import (
    ESC_STATUS_ID,
    RAW_COMMAND_ID,
    Encoder,
    EscStatus,
    Health,
    NodeStatus,
)
from hal.dsdl_codec import TAIL_END, TAIL_START, TAIL_TOGGLE, message_can_id
from hal.vehicle import VehicleDescription

UNKNOWN_NODE_ID = 99
"""A node the vehicle description does not have."""
UNDEFINED_DATA_TYPE_ID = 9999
"""A message data type id no DSDL defines."""
UNWANTED_DATA_TYPE_ID = 16383
"""``uavcan.protocol.debug.LogMessage``: valid DroneCAN, not ours to read."""

SPOOF_PRIORITY = 23
"""DroneCAN priority of the frames sent with a known node's id (ESCs send at 24)."""

PER_ROUND = {
    "malformed_frames": 4,         # an 11-bit id, an empty frame, a remote frame, an orphan
    "error_frames": 1,             # counted by the link, never decoded
    "unknown_node_frames": 5,      # from node 99: a random frame, a Status (3), a NodeStatus
    "wrong_esc_index": 1,          # thruster 1's node claims thruster 2's index
    "crc_failures": 1,             # thruster 3's own Status with its CRC spoilt
    "unassemblable_transfers": 1,  # thruster 4's own Status with a toggle bit wrong
    "unknown_data_type": 1,
    "ignored_transfers": 1,
}
"""What one :meth:`BadFrames.round` adds to each counter."""


def _frame(can_id: int, data: bytes, **flags: bool) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=flags.pop("extended",
                                                                                True), **flags)


class BadFrames:
    """Rounds of bad frames for ``vehicle`` (see the module doc); ``seed`` fixes the random
    bytes."""

    def __init__(self, vehicle: VehicleDescription, seed: int = 4) -> None:
        if len(vehicle.thrusters) < 4:
            raise ValueError(f"{vehicle.name}: the rounds need four thrusters")
        self.rng = random.Random(seed)
        self.thrusters = vehicle.thrusters
        self.rounds = 0
        self._spoofers = {node: Encoder(node) for node in
                          (UNKNOWN_NODE_ID, *(t.node_id for t in vehicle.thrusters[:4]))}

    def _bytes(self, n: int) -> bytes:
        return bytes(self.rng.randrange(256) for _ in range(n))

    def round(self) -> list[can.Message]:
        """One frame or transfer of every kind of :data:`PER_ROUND`."""
        self.rounds += 1
        t1, t2, t3, t4 = self.thrusters[:4]
        dead = EscStatus(esc_index=t2.esc_index, rpm=0, current_a=0.0, voltage_v=16.0,
                         temperature_k=300.0)
        status_id = message_can_id(SPOOF_PRIORITY, ESC_STATUS_ID, t1.node_id)
        single = bytes((TAIL_START | TAIL_END,))
        data_type = self.rng.randrange(65536)
        return [
            # malformed: an 11-bit id, an empty frame, a remote frame; an error frame
            _frame(self.rng.randrange(0x800), self._bytes(8), extended=False),
            _frame(status_id, b""),
            _frame(status_id, b"", is_remote_frame=True),
            _frame(0, b"", is_error_frame=True),
            # malformed: the middle of a transfer nobody started, from a known node
            _frame(message_can_id(SPOOF_PRIORITY, ESC_STATUS_ID, t2.node_id),
                   self._bytes(7) + bytes((self.rng.randrange(32),))),
            # unknown node: a random frame, a Status claiming thruster 2's index, CRITICAL
            _frame(message_can_id(self.rng.randrange(32),
                                  data_type if data_type != RAW_COMMAND_ID else 0,
                                  UNKNOWN_NODE_ID), self._bytes(8)),
            *self._spoof(UNKNOWN_NODE_ID, dead),
            *self._spoofers[UNKNOWN_NODE_ID].node_status(
                NodeStatus(uptime_s=1, health=Health.CRITICAL)),
            # a known node claiming another thruster's ESC index
            *self._spoof(t1.node_id, dead),
            # a node's own Status, CRC spoilt / toggle bit wrong
            *_spoil_crc(self._spoof(t3.node_id, EscStatus(esc_index=t3.esc_index))),
            *_spoil_toggle(self._spoof(t4.node_id, EscStatus(esc_index=t4.esc_index))),
            # a data type nobody defines, and valid DroneCAN that is not ours to read
            _frame(message_can_id(SPOOF_PRIORITY, UNDEFINED_DATA_TYPE_ID, t1.node_id),
                   self._bytes(7) + single),
            _frame(message_can_id(SPOOF_PRIORITY, UNWANTED_DATA_TYPE_ID, t1.node_id),
                   self._bytes(7) + single),
        ]

    def _spoof(self, node_id: int, status: EscStatus) -> list[can.Message]:
        """The frames of ``status`` sent as node ``node_id``, at :data:`SPOOF_PRIORITY`."""
        priority_bits = 0x1F << 24
        return [_frame(f.arbitration_id & ~priority_bits | SPOOF_PRIORITY << 24, bytes(f.data))
                for f in self._spoofers[node_id].esc_status(status)]

    def expected(self) -> dict[str, int]:
        """What every round so far must have added to each counter."""
        return {name: count * self.rounds for name, count in PER_ROUND.items()}


def _spoil_crc(frames: Sequence[can.Message]) -> list[can.Message]:
    first = frames[0]
    data = bytearray(first.data)
    data[0] ^= 0xFF
    return [_frame(first.arbitration_id, bytes(data)), *frames[1:]]


def _spoil_toggle(frames: Sequence[can.Message]) -> list[can.Message]:
    last = frames[-1]
    data = bytearray(last.data)
    data[-1] ^= TAIL_TOGGLE
    return [*frames[:-1], _frame(last.arbitration_id, bytes(data))]

