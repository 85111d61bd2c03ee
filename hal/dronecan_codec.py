"""DroneCAN framing of the ESC message set: RawCommand, esc.Status and NodeStatus ↔ CAN frames.

Encodes and decodes ``uavcan.equipment.esc.RawCommand`` (1030), ``uavcan.equipment.esc.Status``
(1034) and ``uavcan.protocol.NodeStatus`` (341) to and from python-can frames, with packers and
unpackers that :mod:`hal.dsdl_codec` generates at import from the DSDL the ``dronecan`` package
parsed (bit-exact with ``dronecan``'s own ``Transfer``; the tests hold the two side by side).
Multi-frame reassembly, CRC and tail-byte checks are here, with a count of everything that
cannot be decoded. ``dronecan``'s node/driver layer is not used (see DESIGN.md).

The ranges both ends share are settled here, once, from the DSDL and the DroneCAN spec:

- :data:`RAW_COMMAND_MAX` (8191): full scale of a RawCommand entry; ``int14`` spans
  −8192…8191, and the command is symmetric about 0 (as ArduPilot's AP_DroneCAN scales it), so
  −8191…8191 is what we send; a −8192 received is decoded as sent;
- :data:`MAX_ESC_INDEX` (19): RawCommand's ``cmd`` holds at most 20 entries, so a thruster we
  command has an ESC index 0…19; ``esc.Status.esc_index`` is ``uint5`` (0…31), the range an
  ESC may report in and :meth:`Encoder.esc_status` accepts;
- :data:`NODE_ID_MIN`…:data:`NODE_ID_MAX` (1…127): the 7-bit node id of a CAN id (0 is
  anonymous), what the codec accepts; :data:`MAX_REGULAR_NODE_ID` (125): the spec reserves 126
  and 127 for network maintenance and debugging tools (libuavcan's
  ``NodeID::MaxRecommendedForRegularNodes``; the DroneCAN GUI tool sits at 127), so a vehicle's
  own nodes (ESCs in the description, the autopilot) are 1…125.

Imports third-party packages only (dronecan, python-can), nothing of ours except ``hal``.

Units: rpm is revolutions per minute (signed), current amperes, voltage volts, temperature
kelvin, uptime seconds. Priorities are DroneCAN's 5-bit transfer priority (0 highest, 31 lowest).
"""

from __future__ import annotations

import enum
import operator
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import can
import dronecan

from hal.dsdl_codec import (
    TAIL_END,
    TAIL_START,
    TAIL_TOGGLE,
    TAIL_TRANSFER_ID,
    DsdlDecodeError,
    compile_message,
    is_message_type,
    message_can_id,
    transfer_crc,
    transfer_frames,
)

RAW_COMMAND_TYPE = dronecan.uavcan.equipment.esc.RawCommand
ESC_STATUS_TYPE = dronecan.uavcan.equipment.esc.Status
NODE_STATUS_TYPE = dronecan.uavcan.protocol.NodeStatus

RAW_COMMAND_CODEC = compile_message(RAW_COMMAND_TYPE)
ESC_STATUS_CODEC = compile_message(ESC_STATUS_TYPE)
NODE_STATUS_CODEC = compile_message(NODE_STATUS_TYPE)

RAW_COMMAND_ID = RAW_COMMAND_CODEC.data_type_id
ESC_STATUS_ID = ESC_STATUS_CODEC.data_type_id
NODE_STATUS_ID = NODE_STATUS_CODEC.data_type_id

PRIORITY_RAW_COMMAND = 7
"""ArduPilot's AP_DroneCAN sends RawCommand at libcanard's HIGH (8) minus one."""
PRIORITY_ESC_STATUS = 24
"""libcanard LOW, as ArduPilot's AP_Periph ESC firmware sends ``esc.Status``."""
PRIORITY_NODE_STATUS = 24
"""libcanard LOW, as AP_Periph sends ``NodeStatus``."""

DEFAULT_AUTOPILOT_NODE_ID = 10
"""The autopilot's own node id by default (ArduPilot's ``CAN_D1_UC_NODE`` default)."""

RAW_COMMAND_MAX = int(RAW_COMMAND_CODEC.field_range("cmd")[1])
"""Full scale of one RawCommand entry: we send −8191…8191 (the int14's maximum, symmetric)."""
MAX_ESC_INDEX = int(RAW_COMMAND_CODEC.field_type("cmd").max_size) - 1
"""Highest ESC index a RawCommand carries (19: 20 entries)."""
MAX_STATUS_ESC_INDEX = int(ESC_STATUS_CODEC.field_range("esc_index")[1])
"""Highest ESC index an ``esc.Status`` can report (31: uint5)."""
NODE_ID_MIN, NODE_ID_MAX = 1, 127
"""Node ids a node may send from (7 bits of the CAN id; 0 is anonymous)."""
MAX_REGULAR_NODE_ID = 125
"""Highest node id for a vehicle's own nodes (126, 127: maintenance and debugging tools)."""


class Health(enum.IntEnum):
    """``uavcan.protocol.NodeStatus`` health (the DSDL's HEALTH_* constants)."""

    OK = 0
    WARNING = 1
    ERROR = 2
    CRITICAL = 3


class NodeMode(enum.IntEnum):
    """``uavcan.protocol.NodeStatus`` mode (the DSDL's MODE_* constants; 4…6 are reserved and
    decode as plain ints)."""

    OPERATIONAL = 0
    INITIALIZATION = 1
    MAINTENANCE = 2
    SOFTWARE_UPDATE = 3
    OFFLINE = 7


def _check_enum_against_dsdl(enum_type: type[enum.IntEnum], prefix: str) -> None:
    """The members must be exactly the DSDL's constants named ``prefix``*: one source."""
    dsdl = {c.name[len(prefix):]: int(c.value) for c in NODE_STATUS_TYPE.constants
            if c.name.startswith(prefix)}
    ours = {m.name: int(m.value) for m in enum_type}
    if dsdl != ours:
        raise ImportError(f"{enum_type.__name__} {ours} differs from the DSDL's {dsdl}")


_check_enum_against_dsdl(Health, "HEALTH_")
_check_enum_against_dsdl(NodeMode, "MODE_")
_MODES: dict[int, int] = {int(m): m for m in NodeMode}
_monotonic = time.monotonic
_HEALTHS = tuple(Health)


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
    """One ``uavcan.protocol.NodeStatus``: a node's uptime (s), health and mode.

    Decoded, ``health`` is a :class:`Health` and ``mode`` a :class:`NodeMode` (a reserved mode value
    stays an int).
    """

    uptime_s: int = 0
    health: int = Health.OK
    mode: int = NodeMode.OPERATIONAL
    sub_mode: int = 0
    vendor_specific_status_code: int = 0


class Received(NamedTuple):
    """A decoded transfer of our message set (a named tuple: made once per transfer, cheaply).

    ``value`` is a tuple of ints (RawCommand), an :class:`EscStatus` or a :class:`NodeStatus`.
    """

    data_type_id: int
    source_node_id: int
    transfer_id: int
    priority: int
    value: Any


def check_node_id(node_id: int) -> int:
    """Return ``node_id`` if it is a valid DroneCAN node id (1…127), else raise CodecError."""
    if (isinstance(node_id, bool) or not isinstance(node_id, int)
            or not NODE_ID_MIN <= node_id <= NODE_ID_MAX):
        raise CodecError(f"node id must be an integer in {NODE_ID_MIN}..{NODE_ID_MAX}, "
                         f"got {node_id!r}")
    return node_id


def source_node_id(msg: can.Message) -> int:
    """Source node id (0 for anonymous) of a DroneCAN frame."""
    return int(msg.arbitration_id) & 0x7F


# Field order of our records in the DSDL's field order, found by name from the DSDL.
_STATUS_FIELDS = {"error_count": "error_count", "voltage": "voltage_v", "current": "current_a",
                  "temperature": "temperature_k", "rpm": "rpm",
                  "power_rating_pct": "power_rating_pct", "esc_index": "esc_index"}
_NODE_STATUS_FIELDS = {"uptime_sec": "uptime_s", "health": "health", "mode": "mode",
                       "sub_mode": "sub_mode",
                       "vendor_specific_status_code": "vendor_specific_status_code"}
for _codec, _names in ((ESC_STATUS_CODEC, _STATUS_FIELDS),
                       (NODE_STATUS_CODEC, _NODE_STATUS_FIELDS)):
    if set(_codec.field_names) != set(_names):
        raise ImportError(f"{_codec.full_name} fields {_codec.field_names} are not {_names}")
_STATUS_ATTRS = tuple(_STATUS_FIELDS[n] for n in ESC_STATUS_CODEC.field_names)
_NODE_STATUS_ATTRS = tuple(_NODE_STATUS_FIELDS[n] for n in NODE_STATUS_CODEC.field_names)
# The record's fields (in the record's order) picked from the values in the DSDL's order.
_STATUS_PICK = operator.itemgetter(*(_STATUS_ATTRS.index(f.name) for f in fields(EscStatus)))
_NODE_STATUS_PICK = operator.itemgetter(
    *(_NODE_STATUS_ATTRS.index(f.name) for f in fields(NodeStatus)))
# A record's values in the DSDL's field order.
_STATUS_VALUES = operator.attrgetter(*_STATUS_ATTRS)
_NODE_STATUS_VALUES = operator.attrgetter(*_NODE_STATUS_ATTRS)
_HEALTH_AT = _NODE_STATUS_ATTRS.index("health")
_MODE_AT = _NODE_STATUS_ATTRS.index("mode")


def _esc_status_of(values: tuple[Any, ...]) -> EscStatus:
    return EscStatus(*_STATUS_PICK(values))


def _node_status_of(values: tuple[Any, ...]) -> NodeStatus:
    typed = list(values)
    typed[_HEALTH_AT] = _HEALTHS[values[_HEALTH_AT]]
    typed[_MODE_AT] = _MODES.get(values[_MODE_AT], values[_MODE_AT])
    return NodeStatus(*_NODE_STATUS_PICK(typed))


class Encoder:
    """Frames of our message set sent by one node, with its transfer ids.

    Transfer ids count per data type (broadcasts of one node), modulo 32, as DroneCAN defines.
    """

    def __init__(self, node_id: int) -> None:
        """``node_id``: the sending node (1…127)."""
        self.node_id = check_node_id(node_id)
        self._next_transfer_id: dict[int, int] = {}
        self._can_ids = {dtid: message_can_id(priority, dtid, node_id) for dtid, priority in (
            (RAW_COMMAND_ID, PRIORITY_RAW_COMMAND), (ESC_STATUS_ID, PRIORITY_ESC_STATUS),
            (NODE_STATUS_ID, PRIORITY_NODE_STATUS))}

    def next_transfer_id(self, data_type_id: int) -> int:
        """Transfer id for the next broadcast of ``data_type_id`` (0…31, then wraps)."""
        tid = self._next_transfer_id.get(data_type_id, 0)
        self._next_transfer_id[data_type_id] = (tid + 1) & TAIL_TRANSFER_ID
        return tid

    def raw_command(self, commands: Sequence[int]) -> list[can.Message]:
        """Frames of one RawCommand (``commands``: −8191…8191 by ESC index, at most 20)."""
        if len(commands) > MAX_ESC_INDEX + 1:
            raise CodecError(f"RawCommand carries at most {MAX_ESC_INDEX + 1} entries, "
                             f"got {len(commands)}")
        if commands and not -RAW_COMMAND_MAX <= min(commands) <= max(commands) <= RAW_COMMAND_MAX:
            i, c = next((i, c) for i, c in enumerate(commands)
                        if not -RAW_COMMAND_MAX <= c <= RAW_COMMAND_MAX)
            raise CodecError(f"RawCommand entry {i} must be in -{RAW_COMMAND_MAX}.."
                             f"{RAW_COMMAND_MAX}, got {c!r}")
        try:
            payload = RAW_COMMAND_CODEC.pack(commands)
        except TypeError as exc:
            raise CodecError(f"RawCommand entries must be integers: {exc}") from None
        return self._frames(RAW_COMMAND_ID, payload)

    def esc_status(self, status: EscStatus) -> list[can.Message]:
        """Frames of one ``esc.Status`` (values beyond a field's range saturate)."""
        if not 0 <= status.esc_index <= MAX_STATUS_ESC_INDEX:
            raise CodecError(f"esc_index must be in 0..{MAX_STATUS_ESC_INDEX}, "
                             f"got {status.esc_index!r}")
        try:
            payload = ESC_STATUS_CODEC.pack(*_STATUS_VALUES(status))
        except TypeError as exc:
            raise CodecError(f"esc.Status: integer fields need integers: {status!r}: "
                             f"{exc}") from None
        return self._frames(ESC_STATUS_ID, payload)

    def node_status(self, status: NodeStatus) -> list[can.Message]:
        """Frames of one ``NodeStatus``."""
        try:
            payload = NODE_STATUS_CODEC.pack(*_NODE_STATUS_VALUES(status))
        except TypeError as exc:
            raise CodecError(f"NodeStatus: fields must be integers: {status!r}: {exc}") from None
        return self._frames(NODE_STATUS_ID, payload)

    def _frames(self, data_type_id: int, payload: bytes) -> list[can.Message]:
        return transfer_frames(self._can_ids[data_type_id], payload,
                               self.next_transfer_id(data_type_id),
                               _CODECS[data_type_id].base_crc)


_CODECS = {c.data_type_id: c for c in (RAW_COMMAND_CODEC, ESC_STATUS_CODEC, NODE_STATUS_CODEC)}
_VALUE_OF: dict[int, Callable[[tuple[Any, ...]], Any]] = {
    RAW_COMMAND_ID: lambda values: values[0], ESC_STATUS_ID: _esc_status_of,
    NODE_STATUS_ID: _node_status_of}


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


class Decoder:
    """Reassembles frames into transfers and decodes our three messages; counts the rest.

    Not thread-safe: feed it from one thread. Anything that is not a well-formed transfer of
    RawCommand, esc.Status or NodeStatus is dropped and counted in :attr:`counters`:
    ``malformed_frames`` (not an extended data frame, empty, longer than 8 bytes, a frame that
    belongs to no transfer, a payload of the wrong length), ``crc_failures`` (multi-frame CRC),
    ``unassemblable_transfers`` (toggle errors, transfers left incomplete for
    ``stale_after_s``), ``unknown_data_type`` (a data type id the DSDL does not define),
    ``ignored_transfers`` (valid DroneCAN, but a service, anonymous, or not in ``wanted``).
    Frames from ``own_node_ids`` (our own sends, looped back by ``udp_multicast``) are dropped
    before reassembly and counted in ``own_frames``; with ``known_node_ids`` given, frames from
    any other node are dropped and counted in ``unknown_node_frames``.

    Reassembly is DroneCAN's (as ``dronecan``'s TransferManager does it): a transfer is keyed
    by its CAN id and transfer id, so transfers of several nodes and types interleave freely; a
    start-of-transfer frame restarts its key; the tail bytes' toggle bits are checked once the
    end-of-transfer frame has arrived.
    """

    def __init__(self, wanted: Sequence[int] = (RAW_COMMAND_ID, ESC_STATUS_ID, NODE_STATUS_ID),
                 own_node_ids: Sequence[int] = (), known_node_ids: Sequence[int] | None = None,
                 stale_after_s: float = 1.0) -> None:
        """``wanted``: data type ids to return (a subset of our three); ``own_node_ids``: node
        ids whose frames are ours; ``known_node_ids``: the only other nodes listened to (None:
        all); ``stale_after_s``: wall-clock age (s) after which an incomplete transfer is
        dropped."""
        unknown = set(wanted) - set(_CODECS)
        if unknown:
            raise CodecError(f"cannot decode data type ids {sorted(unknown)}")
        self.wanted = frozenset(wanted)
        self.own_node_ids = frozenset(own_node_ids)
        self.known_node_ids = None if known_node_ids is None else frozenset(known_node_ids)
        self.stale_after_s = stale_after_s
        self.counters = DecodeCounters()
        self._codecs = {dtid: _CODECS[dtid] for dtid in self.wanted}
        self._filtered = bool(self.own_node_ids) or self.known_node_ids is not None
        self._active: dict[tuple[int, int], tuple[list[float], list[bytearray]]] = {}
        self._expiry_period_s = stale_after_s / 4
        self._last_expiry = time.monotonic()

    def feed(self, msg: can.Message) -> Received | None:
        """Take one frame; return the decoded transfer it completes, or None."""
        c = self.counters
        c.frames += 1
        now = _monotonic()
        if now - self._last_expiry >= self._expiry_period_s:
            self._expire(now)
        data = msg.data
        if (not msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame
                or not 1 <= len(data) <= 8):
            c.malformed_frames += 1
            return None
        can_id = msg.arbitration_id
        if self._filtered:
            source = can_id & 0x7F
            if source in self.own_node_ids:
                c.own_frames += 1
                return None
            if self.known_node_ids is not None and source not in self.known_node_ids:
                c.unknown_node_frames += 1
                return None
        tail = data[-1]
        key = (can_id, tail & TAIL_TRANSFER_ID)
        active = self._active
        if tail & TAIL_START:
            if tail & TAIL_END:
                active.pop(key, None)
                return self._complete(can_id, tail, (data,))
            active[key] = ([now], [data])
            return None
        entry = active.get(key)
        if entry is None:
            c.malformed_frames += 1
            return None
        entry[0][0] = now
        entry[1].append(data)
        if tail & TAIL_END:
            del active[key]
            return self._complete(can_id, tail, entry[1])
        return None

    def _complete(self, can_id: int, tail: int,
                  frames: Sequence[bytearray]) -> Received | None:
        c = self.counters
        if can_id & 0x80 or not can_id & 0x7F:
            c.ignored_transfers += 1
            return None
        data_type_id = (can_id >> 8) & 0xFFFF
        codec = self._codecs.get(data_type_id)
        if codec is None:
            if is_message_type(data_type_id):
                c.ignored_transfers += 1
            else:
                c.unknown_data_type += 1
            return None
        if len(frames) == 1:
            if tail & TAIL_TOGGLE:
                c.unassemblable_transfers += 1
                return None
            payload = bytes(frames[0][:-1])
        else:
            toggle = 0
            for frame in frames:
                if frame[-1] & TAIL_TOGGLE != toggle:
                    c.unassemblable_transfers += 1
                    return None
                toggle ^= TAIL_TOGGLE
            buffer = b"".join([frame[:-1] for frame in frames])
            if len(buffer) < 2:
                c.malformed_frames += 1
                return None
            payload = buffer[2:]
            if transfer_crc(payload, codec.base_crc) != buffer[0] | buffer[1] << 8:
                c.crc_failures += 1
                return None
        try:
            values = codec.unpack(payload)
        except DsdlDecodeError:
            c.malformed_frames += 1
            return None
        c.transfers += 1
        return Received(data_type_id, can_id & 0x7F, tail & TAIL_TRANSFER_ID,
                        (can_id >> 24) & 0x1F, _VALUE_OF[data_type_id](values))

    def _expire(self, now: float) -> None:
        self._last_expiry = now
        limit = now - self.stale_after_s
        stale = [key for key, (stamp, _) in self._active.items() if stamp[0] < limit]
        for key in stale:
            del self._active[key]
        self.counters.unassemblable_transfers += len(stale)
