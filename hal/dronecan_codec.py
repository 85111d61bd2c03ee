"""DroneCAN framing of the ESC message set, with the ``dronecan`` package's types and transport.

Encodes and decodes ``uavcan.equipment.esc.RawCommand`` (1030), ``uavcan.equipment.esc.Status``
(1034) and ``uavcan.protocol.NodeStatus`` (341) to and from python-can frames. The wire format
is the ``dronecan`` package's: its DSDL types, ``Transfer.to_frames()`` / ``from_frames()`` and a
``TransferManager`` for multi-frame reassembly. Nothing of the wire format is written here; we
only count what cannot be decoded. Its node/driver layer is not used (see DESIGN.md).

Imports third-party packages only (dronecan, python-can), nothing of ours except ``hal``.

Units: rpm is revolutions per minute (signed), current amperes, voltage volts, temperature
kelvin, uptime seconds. Priorities are DroneCAN's 5-bit transfer priority (0 highest, 31 lowest).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import can
import dronecan
from dronecan import transport

RAW_COMMAND_TYPE = dronecan.uavcan.equipment.esc.RawCommand
ESC_STATUS_TYPE = dronecan.uavcan.equipment.esc.Status
NODE_STATUS_TYPE = dronecan.uavcan.protocol.NodeStatus

RAW_COMMAND_ID = RAW_COMMAND_TYPE.default_dtid
ESC_STATUS_ID = ESC_STATUS_TYPE.default_dtid
NODE_STATUS_ID = NODE_STATUS_TYPE.default_dtid

PRIORITY_RAW_COMMAND = 7
"""ArduPilot's AP_DroneCAN sends RawCommand at libcanard's HIGH (8) minus one."""
PRIORITY_ESC_STATUS = 24
"""libcanard LOW, as ArduPilot's AP_Periph ESC firmware sends ``esc.Status``."""
PRIORITY_NODE_STATUS = 24
"""libcanard LOW, as AP_Periph sends ``NodeStatus``."""

DEFAULT_AUTOPILOT_NODE_ID = 10
"""The autopilot's own node id by default (ArduPilot's ``CAN_D1_UC_NODE`` default)."""

RAW_COMMAND_MAX = 8191
"""Full scale of one RawCommand entry (int14: −8191…8191)."""
MAX_ESC_INDEX = 19
"""Highest ESC index a RawCommand carries (20 entries)."""

HEALTH_OK, HEALTH_WARNING, HEALTH_ERROR, HEALTH_CRITICAL = 0, 1, 2, 3
"""NodeStatus health values."""
MODE_OPERATIONAL, MODE_INITIALIZATION, MODE_MAINTENANCE, MODE_SOFTWARE_UPDATE, MODE_OFFLINE = (
    0, 1, 2, 3, 7)
"""NodeStatus mode values."""

_MESSAGE_KIND = dronecan.dsdl.CompoundType.KIND_MESSAGE


class CodecError(ValueError):
    """A value cannot be encoded (out of range, bad node id)."""


@dataclass(frozen=True)
class EscStatus:
    """One ``uavcan.equipment.esc.Status``: what an ESC reports about its motor."""

    esc_index: int
    rpm: int = 0
    current_a: float = 0.0
    voltage_v: float = 0.0
    temperature_k: float = 0.0
    error_count: int = 0
    power_rating_pct: int = 0


@dataclass(frozen=True)
class NodeStatus:
    """One ``uavcan.protocol.NodeStatus``: a node's uptime (s), health and mode."""

    uptime_s: int = 0
    health: int = HEALTH_OK
    mode: int = MODE_OPERATIONAL
    sub_mode: int = 0
    vendor_specific_status_code: int = 0


@dataclass(frozen=True)
class Received:
    """A decoded transfer of our message set.

    ``value`` is a tuple of ints (RawCommand), an :class:`EscStatus` or a :class:`NodeStatus`.
    """

    data_type_id: int
    source_node_id: int
    transfer_id: int
    priority: int
    value: Any


def check_node_id(node_id: int) -> int:
    """Return ``node_id`` if it is a valid DroneCAN node id (1…127), else raise CodecError."""
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 1 <= node_id <= 127:
        raise CodecError(f"node id must be an integer in 1..127, got {node_id!r}")
    return node_id


def frames_of(payload: Any, source_node_id: int, transfer_id: int,
              priority: int) -> list[can.Message]:
    """CAN frames (extended id, classic CAN) of one broadcast transfer of a dronecan payload."""
    transfer = transport.Transfer(payload=payload, source_node_id=source_node_id,
                                  transfer_id=transfer_id, transfer_priority=priority)
    return [can.Message(arbitration_id=f.message_id, data=f.bytes, is_extended_id=True)
            for f in transfer.to_frames()]


def raw_command_payload(commands: Sequence[int]) -> Any:
    """A dronecan RawCommand payload; ``commands`` are ints −8191…8191, one per ESC index."""
    if len(commands) > MAX_ESC_INDEX + 1:
        raise CodecError(f"RawCommand carries at most {MAX_ESC_INDEX + 1} entries, "
                         f"got {len(commands)}")
    for i, c in enumerate(commands):
        if not -RAW_COMMAND_MAX <= c <= RAW_COMMAND_MAX:
            raise CodecError(f"RawCommand entry {i} must be in -8191..8191, got {c!r}")
    return RAW_COMMAND_TYPE(cmd=[int(c) for c in commands])


def esc_status_payload(status: EscStatus) -> Any:
    """A dronecan ``esc.Status`` payload from an :class:`EscStatus` (values saturate)."""
    if not 0 <= status.esc_index <= 31:
        raise CodecError(f"esc_index must be in 0..31, got {status.esc_index!r}")
    return ESC_STATUS_TYPE(
        esc_index=status.esc_index, rpm=int(status.rpm), current=float(status.current_a),
        voltage=float(status.voltage_v), temperature=float(status.temperature_k),
        error_count=int(status.error_count), power_rating_pct=int(status.power_rating_pct))


def node_status_payload(status: NodeStatus) -> Any:
    """A dronecan ``NodeStatus`` payload from a :class:`NodeStatus`."""
    return NODE_STATUS_TYPE(
        uptime_sec=int(status.uptime_s), health=status.health, mode=status.mode,
        sub_mode=status.sub_mode,
        vendor_specific_status_code=status.vendor_specific_status_code)


class Encoder:
    """Frames of our message set sent by one node, with its transfer ids.

    Transfer ids count per data type (broadcasts of one node), modulo 32, as DroneCAN defines.
    """

    def __init__(self, node_id: int) -> None:
        """``node_id``: the sending node (1…127)."""
        self.node_id = check_node_id(node_id)
        self._next_transfer_id: dict[int, int] = {}

    def next_transfer_id(self, data_type_id: int) -> int:
        """Transfer id for the next broadcast of ``data_type_id`` (0…31, then wraps)."""
        tid = self._next_transfer_id.get(data_type_id, 0)
        self._next_transfer_id[data_type_id] = (tid + 1) & 0x1F
        return tid

    def raw_command(self, commands: Sequence[int]) -> list[can.Message]:
        """Frames of one RawCommand (``commands``: −8191…8191 by ESC index)."""
        payload = raw_command_payload(commands)
        return frames_of(payload, self.node_id, self.next_transfer_id(RAW_COMMAND_ID),
                         PRIORITY_RAW_COMMAND)

    def esc_status(self, status: EscStatus) -> list[can.Message]:
        """Frames of one ``esc.Status``."""
        return frames_of(esc_status_payload(status), self.node_id,
                         self.next_transfer_id(ESC_STATUS_ID), PRIORITY_ESC_STATUS)

    def node_status(self, status: NodeStatus) -> list[can.Message]:
        """Frames of one ``NodeStatus``."""
        return frames_of(node_status_payload(status), self.node_id,
                         self.next_transfer_id(NODE_STATUS_ID), PRIORITY_NODE_STATUS)


def _value_of(data_type_id: int, payload: Any) -> Any:
    if data_type_id == RAW_COMMAND_ID:
        return tuple(int(c) for c in payload.cmd)
    if data_type_id == ESC_STATUS_ID:
        return EscStatus(
            esc_index=int(payload.esc_index), rpm=int(payload.rpm),
            current_a=float(payload.current), voltage_v=float(payload.voltage),
            temperature_k=float(payload.temperature), error_count=int(payload.error_count),
            power_rating_pct=int(payload.power_rating_pct))
    return NodeStatus(
        uptime_s=int(payload.uptime_sec), health=int(payload.health), mode=int(payload.mode),
        sub_mode=int(payload.sub_mode),
        vendor_specific_status_code=int(payload.vendor_specific_status_code))


def _header(can_id: int) -> transport.Transfer:
    """An empty dronecan Transfer with the fields of a 29-bit CAN id filled in."""
    header = transport.Transfer()
    header.message_id = can_id
    return header


def source_node_id(msg: can.Message) -> int:
    """Source node id (0 for anonymous) of a DroneCAN frame."""
    return int(_header(msg.arbitration_id).source_node_id)


def _encoded_length(payload: Any) -> int:
    """Bytes ``payload`` takes on the wire (fixed-size types from the DSDL, others re-encoded)."""
    datatype = dronecan.get_dronecan_data_type(payload)
    if datatype.get_min_bitlen() == datatype.get_max_bitlen():
        return (datatype.get_max_bitlen() + 7) // 8
    return len(transport.Transfer(payload=payload).payload or b"")


@dataclass
class DecodeCounters:
    """What a :class:`Decoder` saw (frames are CAN frames, transfers whole DroneCAN transfers)."""

    frames: int = 0
    transfers: int = 0
    malformed_frames: int = 0
    unassemblable_transfers: int = 0
    crc_failures: int = 0
    unknown_data_type: int = 0
    ignored_transfers: int = 0
    own_frames: int = 0
    unknown_node_frames: int = 0

    def copy(self) -> DecodeCounters:
        """An independent copy (a snapshot)."""
        return DecodeCounters(**{f.name: getattr(self, f.name) for f in fields(self)})


class _TransferManager(transport.TransferManager):
    """dronecan's reassembler, with an expiry that works and reports how many it dropped.

    (dronecan's ``remove_inactive_transfers`` deletes from the dict it iterates over.)
    """

    def expire(self, older_than_s: float) -> int:
        limit = time.monotonic() - older_than_s
        stale = [k for k, t in self.active_transfer_timestamps.items() if t < limit]
        for key in stale:
            del self.active_transfers[key]
            del self.active_transfer_timestamps[key]
        return len(stale)


class Decoder:
    """Reassembles frames into transfers and decodes our three messages; counts the rest.

    Not thread-safe: feed it from one thread. Anything that is not a well-formed transfer of
    RawCommand, esc.Status or NodeStatus is dropped and counted in :attr:`counters`:
    ``malformed_frames`` (not an extended data frame, empty, longer than 8 bytes, a frame that
    belongs to no transfer, a payload of the wrong length), ``crc_failures`` (multi-frame CRC),
    ``unassemblable_transfers`` (toggle / transfer-id errors, transfers left incomplete for
    ``stale_after_s``), ``unknown_data_type`` (a data type id the DSDL does not define),
    ``ignored_transfers`` (valid DroneCAN, but a service, anonymous, or not in ``wanted``).
    Frames from ``own_node_ids`` (our own sends, looped back by ``udp_multicast``) are dropped
    before reassembly and counted in ``own_frames``; with ``known_node_ids`` given, frames from
    any other node are dropped and counted in ``unknown_node_frames``.
    """

    def __init__(self, wanted: Sequence[int] = (RAW_COMMAND_ID, ESC_STATUS_ID, NODE_STATUS_ID),
                 own_node_ids: Sequence[int] = (), known_node_ids: Sequence[int] | None = None,
                 stale_after_s: float = 1.0) -> None:
        """``wanted``: data type ids to return (a subset of our three); ``own_node_ids``: node
        ids whose frames are ours; ``known_node_ids``: the only other nodes listened to (None:
        all); ``stale_after_s``: wall-clock age (s) after which an incomplete transfer is
        dropped."""
        unknown = set(wanted) - {RAW_COMMAND_ID, ESC_STATUS_ID, NODE_STATUS_ID}
        if unknown:
            raise CodecError(f"cannot decode data type ids {sorted(unknown)}")
        self.wanted = frozenset(wanted)
        self.own_node_ids = frozenset(own_node_ids)
        self.known_node_ids = None if known_node_ids is None else frozenset(known_node_ids)
        self.stale_after_s = stale_after_s
        self.counters = DecodeCounters()
        self._manager = _TransferManager()
        self._last_expiry = time.monotonic()

    def feed(self, msg: can.Message) -> Received | None:
        """Take one frame; return the decoded transfer it completes, or None."""
        c = self.counters
        c.frames += 1
        self._expire()
        if (not msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame
                or not 1 <= len(msg.data) <= 8):
            c.malformed_frames += 1
            return None
        if self.own_node_ids or self.known_node_ids is not None:
            source = source_node_id(msg)
            if source in self.own_node_ids:
                c.own_frames += 1
                return None
            if self.known_node_ids is not None and source not in self.known_node_ids:
                c.unknown_node_frames += 1
                return None
        frame = transport.Frame(msg.arbitration_id, msg.data)
        if not frame.start_of_transfer and frame.transfer_key not in self._manager.active_transfers:
            c.malformed_frames += 1
            return None
        frames = self._manager.receive_frame(frame)
        if frames is None:
            return None
        return self._decode(frames)

    def _decode(self, frames: list[transport.Frame]) -> Received | None:
        c = self.counters
        header = _header(frames[0].message_id)
        if header.service_not_message or header.source_node_id == 0:
            c.ignored_transfers += 1
            return None
        if (header.data_type_id, _MESSAGE_KIND) not in dronecan.DATATYPES:
            c.unknown_data_type += 1
            return None
        if header.data_type_id not in self.wanted:
            c.ignored_transfers += 1
            return None
        transfer = transport.Transfer()
        try:
            transfer.from_frames(frames)
        except transport.TransferError as exc:
            if "CRC" in str(exc):
                c.crc_failures += 1
            else:
                c.unassemblable_transfers += 1
            return None
        except (ValueError, IndexError, KeyError):
            c.malformed_frames += 1
            return None
        received_len = sum(len(f.bytes) - 1 for f in frames) - (2 if len(frames) > 1 else 0)
        if received_len != _encoded_length(transfer.payload):
            c.malformed_frames += 1
            return None
        c.transfers += 1
        return Received(
            data_type_id=transfer.data_type_id, source_node_id=transfer.source_node_id,
            transfer_id=transfer.transfer_id, priority=transfer.transfer_priority,
            value=_value_of(transfer.data_type_id, transfer.payload))

    def _expire(self) -> None:
        now = time.monotonic()
        if now - self._last_expiry >= self.stale_after_s / 4:
            self._last_expiry = now
            self.counters.unassemblable_transfers += self._manager.expire(self.stale_after_s)
