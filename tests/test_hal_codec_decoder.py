"""hal.dronecan_codec.Decoder against a reference built on dronecan's TransferManager.

The reference is the decoder the HAL had before the generated codec: ``dronecan``'s
``TransferManager`` reassembles, ``Transfer.from_frames`` checks tail bytes and CRC and decodes,
and the same counters are kept. On any sequence of frames (whole transfers of several nodes
interleaved, every transfer id, single and multi-frame, corrupted CRCs, flipped toggles,
shortened or lengthened frames, garbage) both must return the same transfers and the same counts.
"""

from __future__ import annotations

import math
import struct

import can
import dronecan
from dronecan import transport
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.dronecan_codec import (
    ESC_STATUS_ID,
    NODE_STATUS_ID,
    RAW_COMMAND_ID,
    DecodeCounters,
    Decoder,
    Encoder,
    EscStatus,
    NodeStatus,
)

_MESSAGE_KIND = dronecan.dsdl.CompoundType.KIND_MESSAGE


class _ReferenceDecoder:
    """The former hal.dronecan_codec.Decoder: dronecan's reassembly, checks and unpacking."""

    def __init__(self, wanted, own_node_ids=(), known_node_ids=None):
        self.wanted = frozenset(wanted)
        self.own_node_ids = frozenset(own_node_ids)
        self.known_node_ids = None if known_node_ids is None else frozenset(known_node_ids)
        self.counters = DecodeCounters()
        self.manager = transport.TransferManager()

    def feed(self, msg):
        c = self.counters
        c.frames += 1
        if (not msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame
                or not 1 <= len(msg.data) <= 8):
            c.malformed_frames += 1
            return None
        source = msg.arbitration_id & 0x7F
        if source in self.own_node_ids:
            c.own_frames += 1
            return None
        if self.known_node_ids is not None and source not in self.known_node_ids:
            c.unknown_node_frames += 1
            return None
        frame = transport.Frame(msg.arbitration_id, msg.data)
        if not frame.start_of_transfer and frame.transfer_key not in self.manager.active_transfers:
            c.malformed_frames += 1
            return None
        frames = self.manager.receive_frame(frame)
        return None if frames is None else self._decode(frames)

    def _decode(self, frames):
        c = self.counters
        header = transport.Transfer()
        header.message_id = frames[0].message_id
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
        if received_len != len(transport.Transfer(payload=transfer.payload).payload or b""):
            c.malformed_frames += 1
            return None
        c.transfers += 1
        p = transfer.payload
        if transfer.data_type_id == RAW_COMMAND_ID:
            value = tuple(p.cmd)
        elif transfer.data_type_id == ESC_STATUS_ID:
            value = EscStatus(esc_index=p.esc_index, rpm=p.rpm, current_a=p.current,
                              voltage_v=p.voltage, temperature_k=p.temperature,
                              error_count=p.error_count, power_rating_pct=p.power_rating_pct)
        else:
            value = NodeStatus(uptime_s=p.uptime_sec, health=p.health, mode=p.mode,
                               sub_mode=p.sub_mode,
                               vendor_specific_status_code=p.vendor_specific_status_code)
        return (transfer.data_type_id, transfer.source_node_id, transfer.transfer_id,
                transfer.transfer_priority, value)


def _comparable(value):
    if isinstance(value, float):
        return "nan" if math.isnan(value) else struct.pack("<d", value)
    if isinstance(value, EscStatus | NodeStatus):
        return (type(value).__name__, *(_comparable(v) for v in vars(value).values()))
    if isinstance(value, tuple):
        return tuple(_comparable(v) for v in value)
    return value


NODES = (20, 21, 22, 23)
_floats = st.one_of(st.floats(-70000, 70000), st.sampled_from([math.nan, math.inf, -0.0]))
_transfers = st.one_of(
    st.tuples(st.just("raw"), st.lists(st.integers(-8191, 8191), max_size=20)),
    st.tuples(st.just("status"), st.builds(
        EscStatus, esc_index=st.integers(0, 31), rpm=st.integers(-200000, 200000),
        current_a=_floats, voltage_v=_floats, temperature_k=_floats,
        error_count=st.integers(0, 2 ** 32), power_rating_pct=st.integers(0, 127))),
    st.tuples(st.just("node"), st.builds(
        NodeStatus, uptime_s=st.integers(0, 2 ** 32 - 1), health=st.integers(0, 3),
        mode=st.integers(0, 7), sub_mode=st.integers(0, 7))))


def _frames_of(encoder: Encoder, kind: str, value) -> list[can.Message]:
    if kind == "raw":
        return encoder.raw_command(value)
    return encoder.esc_status(value) if kind == "status" else encoder.node_status(value)


def _damage(msg: can.Message, how: int, where: int, byte: int) -> can.Message:
    data = bytearray(msg.data)
    if how == 0:
        data[where % len(data)] ^= byte or 1          # a flipped bit anywhere (CRC, payload)
    elif how == 1:
        data[-1] ^= 0x20                               # toggle
    elif how == 2:
        data[-1] ^= (0x80, 0x40, 0x1F)[where % 3]      # start / end / transfer id
    elif how == 3:
        data = data[:-1][:where % len(data)] + data[-1:]   # shortened
    elif how == 4:
        data = data[:-1] + bytes([byte]) + data[-1:] if len(data) < 8 else data[1:]
    else:
        return can.Message(arbitration_id=msg.arbitration_id & 0x7FF, data=data,
                           is_extended_id=False)
    return can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=True)


@st.composite
def bus_traffic(draw):
    """Frames of whole transfers from several nodes, interleaved, some damaged or dropped."""
    encoders = {n: Encoder(n) for n in NODES}
    streams = []
    for _ in range(draw(st.integers(1, 12))):
        node = draw(st.sampled_from(NODES))
        kind, value = draw(_transfers)
        for _ in range(draw(st.integers(0, 33))):
            encoders[node].next_transfer_id({"raw": RAW_COMMAND_ID, "status": ESC_STATUS_ID,
                                             "node": NODE_STATUS_ID}[kind])
        frames = _frames_of(encoders[node], kind, value)
        out = []
        for msg in frames:
            fate = draw(st.integers(0, 30))
            if fate == 0:
                continue
            if fate <= 4:
                out.append(_damage(msg, draw(st.integers(0, 5)), draw(st.integers(0, 7)),
                                   draw(st.integers(0, 255))))
            else:
                out.append(msg)
            if fate == 5:
                out.append(msg)                         # a duplicate
        streams.append(out)
    merged = []
    while any(streams):
        live = [s for s in streams if s]
        merged.append(draw(st.sampled_from(live)).pop(0))
    garbage = st.builds(lambda i, d: can.Message(arbitration_id=i, data=d, is_extended_id=True),
                        st.integers(0, 2 ** 29 - 1), st.binary(max_size=8))
    for _ in range(draw(st.integers(0, 3))):
        merged.insert(draw(st.integers(0, len(merged))), draw(garbage))
    return merged


def _both(wanted, sequence, **filters):
    ours, reference = Decoder(wanted, **filters), _ReferenceDecoder(wanted, **filters)
    for msg in sequence:
        got, expected = ours.feed(msg), reference.feed(msg)
        assert _comparable(None if got is None else tuple(got)) == _comparable(expected)
    assert ours.counters == reference.counters
    return ours.counters


@settings(max_examples=400, deadline=None)
@given(bus_traffic())
def test_interleaved_damaged_traffic_decodes_and_counts_as_dronecan_does(sequence):
    _both((RAW_COMMAND_ID, ESC_STATUS_ID, NODE_STATUS_ID), sequence)


@settings(max_examples=150, deadline=None)
@given(bus_traffic(), st.sets(st.sampled_from((RAW_COMMAND_ID, ESC_STATUS_ID, NODE_STATUS_ID))),
       st.sets(st.sampled_from(NODES + (10,))), st.none() | st.sets(st.sampled_from(NODES)))
def test_filters_count_as_dronecan_does(sequence, wanted, own, known):
    _both(tuple(wanted), sequence, own_node_ids=tuple(own),
          known_node_ids=None if known is None else tuple(known))


def test_the_damage_kinds_are_each_seen_and_counted():
    encoder = Encoder(20)
    status = encoder.esc_status(EscStatus(esc_index=3, rpm=77))
    crc = [_damage(status[0], 0, 0, 0x01), *status[1:]]
    toggle = [status[0], _damage(status[1], 1, 0, 0), status[2]]
    single_toggle = [_damage(encoder.node_status(NodeStatus(uptime_s=1))[0], 1, 0, 0)]
    orphan = [_damage(status[0], 2, 0, 0)]                                   # start bit cleared
    short_single = [_damage(encoder.node_status(NodeStatus())[0], 3, 2, 0)]
    counters = _both((ESC_STATUS_ID, NODE_STATUS_ID),
                     crc + toggle + single_toggle + orphan + short_single)
    assert (counters.crc_failures, counters.unassemblable_transfers,
            counters.malformed_frames, counters.transfers) == (1, 2, 2, 0)
