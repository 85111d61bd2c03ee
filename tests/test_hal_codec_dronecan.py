"""The generated codec (hal.dsdl_codec, hal.dronecan_codec) is bit-exact with the dronecan package.

``dronecan`` is the reference: its ``Transfer`` packs and unpacks payloads and cuts frames, its
``f16_from_f32`` rounds float16 and its ``crc16_from_bytes`` is the transfer CRC. Every message
type of the DSDL that the compiler accepts (76 of them, with voids, bools, static and dynamic
arrays, float32/64) is held against it, besides our three.
"""

from __future__ import annotations

import copy
import math
import struct
import uuid

import can
import dronecan
import pytest
from dronecan import transport
from dronecan.dsdl import ArrayType, CompoundType, PrimitiveType, VoidType
from hypothesis import example, given, settings
from hypothesis import strategies as st

from hal.can_bus import CanLink
from hal.dronecan_codec import (
    ESC_STATUS_CODEC,
    ESC_STATUS_TYPE,
    NODE_STATUS_CODEC,
    NODE_STATUS_TYPE,
    PRIORITY_ESC_STATUS,
    PRIORITY_NODE_STATUS,
    PRIORITY_RAW_COMMAND,
    RAW_COMMAND_CODEC,
    RAW_COMMAND_TYPE,
    Decoder,
    Encoder,
    EscStatus,
    NodeStatus,
)
from hal.dsdl_codec import (
    CanFrame,
    DsdlCodecError,
    DsdlDecodeError,
    compile_message,
    float16_bits,
    signature_crc,
    transfer_crc,
)


def _compiled() -> dict[str, object]:
    out = {}
    for (_, kind), t in sorted(dronecan.DATATYPES.items(), key=lambda kv: kv[0]):
        if kind != CompoundType.KIND_MESSAGE:
            continue
        try:
            out[t.full_name] = compile_message(t)
        except DsdlCodecError:
            pass
    return out


CODECS = _compiled()
OURS = {RAW_COMMAND_CODEC.full_name: RAW_COMMAND_CODEC, ESC_STATUS_CODEC.full_name:
        ESC_STATUS_CODEC, NODE_STATUS_CODEC.full_name: NODE_STATUS_CODEC}


def _primitive_values(t: PrimitiveType) -> st.SearchStrategy:
    """Any value dronecan accepts for the type: in range, the edges, and beyond (saturation)."""
    if t.kind == PrimitiveType.KIND_BOOLEAN:
        return st.booleans()
    if t.kind == PrimitiveType.KIND_FLOAT:
        low, high = t.value_range
        edges = st.sampled_from([low, high, -0.0, 0.0, math.inf, -math.inf, math.nan, 65504.0,
                                 65519.99, 65520.0, 2.0 ** -24, 2.0 ** -25, 2.0 ** -14,
                                 2049.0, 1.0 + 2.0 ** -11])
        width = 64 if t.bitlen == 64 else 32
        return st.one_of(edges, st.floats(width=width), st.floats(-70000.0, 70000.0),
                         st.floats(-1e-3, 1e-3))
    low, high = t.value_range
    return st.one_of(st.integers(low, high), st.sampled_from([low, high, 0]),
                     st.integers(low - 2 ** t.bitlen, high + 2 ** t.bitlen))


def _field_values(ft: object) -> st.SearchStrategy:
    if isinstance(ft, PrimitiveType):
        return _primitive_values(ft)
    assert isinstance(ft, ArrayType)
    low = ft.max_size if ft.mode == ArrayType.MODE_STATIC else 0
    return st.lists(_primitive_values(ft.value_type), min_size=low, max_size=ft.max_size)


def _values(codec) -> st.SearchStrategy:
    return st.tuples(*[_field_values(f.type) for f in codec.dsdl_type.fields
                       if not isinstance(f.type, VoidType)])


def _dronecan_payload(codec, values) -> bytes:
    message = codec.dsdl_type(**dict(zip(codec.field_names, values, strict=True)))
    return bytes(transport.Transfer(payload=message).payload or b"")


def _dronecan_unpack(codec, payload: bytes):
    """Field values as dronecan decodes ``payload``, or None where the old Decoder dropped it
    (an unpack error, or a length its re-encoding does not give)."""
    message = codec.dsdl_type()
    try:
        message._unpack(transport.bits_from_bytes(bytearray(payload)), True)
    except (ValueError, IndexError, KeyError):
        return None
    if len(transport.Transfer(payload=message).payload or b"") != len(payload):
        return None
    out = []
    for name in codec.field_names:
        value = getattr(message, name)
        out.append(tuple(value) if isinstance(value, transport.ArrayValue) else value)
    return tuple(out)


def _comparable(value):
    """NaN compares equal to NaN (its payload bits are not part of the contract)."""
    if isinstance(value, float):
        return "nan" if math.isnan(value) else struct.pack("<d", value)
    if isinstance(value, tuple | list):
        return tuple(_comparable(v) for v in value)
    return value


def test_every_supported_dsdl_message_compiles_and_the_rest_is_refused_by_name():
    assert len(CODECS) >= 70 and set(OURS) <= set(CODECS)
    refused = [t for (_, k), t in dronecan.DATATYPES.items()
               if k == CompoundType.KIND_MESSAGE and t.full_name not in CODECS]
    for t in refused:
        with pytest.raises(DsdlCodecError, match=t.full_name.replace(".", r"\.")):
            compile_message(t)


@pytest.mark.parametrize("name", sorted(CODECS))
def test_signature_crc_is_dronecans_base_crc(name):
    codec = CODECS[name]
    assert codec.base_crc == signature_crc(codec.signature) == codec.dsdl_type.base_crc
    assert codec.signature == codec.dsdl_type.get_data_type_signature()
    assert codec.data_type_id == codec.dsdl_type.default_dtid


@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
def test_transfer_crc_is_crc16_ccitt_as_dronecan_computes_it(data, initial):
    assert transfer_crc(data, initial) == dronecan.dsdl.crc16_from_bytes(data, initial)


@given(st.one_of(st.floats(width=32), st.floats(-70000.0, 70000.0), st.floats(-1e-4, 1e-4),
                 st.integers(0, 2 ** 32 - 1).map(
                     lambda u: struct.unpack("<f", struct.pack("<I", u))[0])))
@example(2049.0)          # a tie: away from zero (struct's "e" gives 2048)
@example(math.nan)        # 0x7FFF (struct's "e" gives 0x7E00)
@example(65520.0)         # rounds to inf
@example(2.0 ** -25)      # half the smallest subnormal
@example(3 * 2.0 ** -26)  # a subnormal tie
@settings(max_examples=3000)
def test_float16_rounding_is_libcanards_as_dronecan_has_it(x):
    assert float16_bits(x) == transport.f16_from_f32(x)


@pytest.mark.parametrize("x, bits", [(0.0, 0x0000), (1.0, 0x3C00), (-2.0, 0xC000),
                                     (999999.0, 0x7C00), (-65519.0, 0xFBFF)])
def test_float16_matches_libcanards_own_reference_values(x, bits):
    assert float16_bits(x) == bits  # libcanard's canardDSDLFloat16Serialize test table


def test_float16_differs_from_structs_e_only_where_libcanard_rounds_otherwise():
    assert float16_bits(2049.0) == 0x6801 and struct.pack("<e", 2049.0) == b"\x00\x68"
    assert float16_bits(math.nan) == 0x7FFF and struct.pack("<e", math.nan) == b"\x00\x7e"


@settings(max_examples=40, deadline=None)
@given(st.data())
@pytest.mark.parametrize("name", sorted(CODECS))
def test_pack_is_bit_exact_with_dronecan_for_every_type(name, data):
    codec = CODECS[name]
    values = data.draw(_values(codec))
    assert codec.pack(*values) == _dronecan_payload(codec, values)


@settings(max_examples=40, deadline=None)
@given(st.data())
@pytest.mark.parametrize("name", sorted(CODECS))
def test_unpack_agrees_with_dronecan_on_valid_and_random_payloads(name, data):
    codec = CODECS[name]
    valid = _dronecan_payload(codec, data.draw(_values(codec)))
    top = (codec.dsdl_type.get_max_bitlen() + 7) // 8 + 3
    for payload in (valid, data.draw(st.binary(max_size=top)),
                    valid[:data.draw(st.integers(0, len(valid)))],
                    valid + data.draw(st.binary(min_size=1, max_size=3))):
        expected = _dronecan_unpack(codec, payload)
        if expected is None:
            with pytest.raises(DsdlDecodeError):
                codec.unpack(payload)
        else:
            assert _comparable(codec.unpack(payload)) == _comparable(expected)


commands = st.lists(st.integers(-8191, 8191), max_size=20)
statuses = st.builds(EscStatus, esc_index=st.integers(0, 31), rpm=st.integers(-10 ** 6, 10 ** 6),
                     current_a=st.floats(), voltage_v=st.floats(), temperature_k=st.floats(),
                     error_count=st.integers(-5, 2 ** 33), power_rating_pct=st.integers(-5, 300))
node_statuses = st.builds(NodeStatus, uptime_s=st.integers(0, 2 ** 32 - 1),
                          health=st.integers(0, 3), mode=st.integers(0, 7),
                          sub_mode=st.integers(0, 7),
                          vendor_specific_status_code=st.integers(0, 0xFFFF))


def _dronecan_frames(payload, node_id, transfer_id, priority):
    transfer = transport.Transfer(payload=payload, source_node_id=node_id,
                                  transfer_id=transfer_id, transfer_priority=priority)
    return [(f.message_id, bytes(f.bytes)) for f in transfer.to_frames()]


def _ours(frames):
    assert all(f.is_extended_id and not f.is_remote_frame for f in frames)
    return [(f.arbitration_id, bytes(f.data)) for f in frames]


@given(commands, st.integers(1, 127), st.integers(0, 31))
@example([8191, -8191] * 10, 127, 31)
@example([], 1, 0)
@example([1, 2, 3, 4], 10, 5)       # 7 bytes: the longest single frame
@example([1, 2, 3, 4, 5], 10, 6)    # 9 bytes: the shortest multi-frame
def test_raw_command_frames_are_dronecans_for_every_transfer_id(cmd, node_id, transfer_id):
    encoder = Encoder(node_id)
    for _ in range(transfer_id):
        encoder.next_transfer_id(RAW_COMMAND_CODEC.data_type_id)
    assert _ours(encoder.raw_command(cmd)) == _dronecan_frames(
        RAW_COMMAND_TYPE(cmd=cmd), node_id, transfer_id, PRIORITY_RAW_COMMAND)


@given(statuses, st.integers(1, 127), st.integers(0, 40))
def test_esc_status_frames_are_dronecans_values_saturating(status, node_id, sends):
    encoder = Encoder(node_id)
    for _ in range(sends):
        encoder.esc_status(status)
    reference = ESC_STATUS_TYPE(
        esc_index=status.esc_index, rpm=status.rpm, current=status.current_a,
        voltage=status.voltage_v, temperature=status.temperature_k,
        error_count=status.error_count, power_rating_pct=status.power_rating_pct)
    assert _ours(encoder.esc_status(status)) == _dronecan_frames(
        reference, node_id, sends % 32, PRIORITY_ESC_STATUS)


@given(node_statuses, st.integers(1, 127))
def test_node_status_frame_is_dronecans(status, node_id):
    reference = NODE_STATUS_TYPE(
        uptime_sec=status.uptime_s, health=status.health, mode=status.mode,
        sub_mode=status.sub_mode, vendor_specific_status_code=status.vendor_specific_status_code)
    assert _ours(Encoder(node_id).node_status(status)) == _dronecan_frames(
        reference, node_id, 0, PRIORITY_NODE_STATUS)


@given(commands, st.integers(1, 127), st.integers(0, 31))
def test_codec_frames_are_what_can_message_builds_and_copy_with_own_data(cmd, node_id,
                                                                        transfer_id):
    frames = Encoder(node_id).raw_command(cmd)
    slots = [name for name in can.Message.__slots__ if name != "__weakref__"]
    for frame in frames:
        built = can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                            is_extended_id=True)
        assert [getattr(frame, name) for name in slots] == [getattr(built, name) for name in slots]
        frame.timestamp, frame.channel = 12.5, "bench"
        copied = copy.deepcopy(frame)
        assert type(copied) is CanFrame and copied is not frame
        assert all(getattr(copied, name) == getattr(frame, name)
                   for name in can.Message.__slots__ if name != "__weakref__")
        copied.data[0] ^= 0xFF
        assert copied.data != frame.data


def test_frames_sent_on_a_virtual_bus_arrive_whole_and_decode():
    channel = f"virtual:copy-{uuid.uuid4().hex[:6]}"
    with CanLink(channel) as sender, CanLink(channel) as receiver:
        cmd = [8191, -8191, 0, 1, -1, 4000, -4000, 77]
        frames = Encoder(10).raw_command(cmd)
        assert sender.send_all(frames) == len(frames)
        decoder = Decoder()
        decoded = [decoder.feed(receiver.recv(1.0)) for _ in frames][-1]
        assert decoded is not None and decoded.value == tuple(cmd)
        assert [f.data for f in frames] == [bytearray(f.data) for f in frames]
