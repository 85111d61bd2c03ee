"""Properties of the DroneCAN codec (hal.dronecan_codec): round trips, and no input crashes it."""

from __future__ import annotations

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.dronecan_codec import (
    ESC_STATUS_ID,
    RAW_COMMAND_ID,
    Decoder,
    Encoder,
    EscStatus,
    NodeStatus,
)

commands = st.lists(st.integers(-8191, 8191), min_size=0, max_size=20)
node_ids = st.integers(1, 127)


@given(commands, node_ids, st.integers(0, 40))
@settings(max_examples=150, deadline=None)
def test_raw_command_round_trips_for_any_length_and_values(cmd, node_id, repeats):
    encoder, decoder = Encoder(node_id), Decoder()
    for _ in range(repeats % 3 + 1):
        frames = encoder.raw_command(cmd)
        out = [decoder.feed(f) for f in frames]
        assert out[:-1] == [None] * (len(frames) - 1)
        assert out[-1].value == tuple(cmd) and out[-1].source_node_id == node_id
        assert out[-1].data_type_id == RAW_COMMAND_ID
    assert decoder.counters.malformed_frames == decoder.counters.crc_failures == 0


@given(st.integers(0, 31), st.integers(-131071, 131071), st.integers(0, 2**32 - 1),
       st.integers(0, 127), st.sampled_from([0.0, 0.5, 12.25, 300.0, 2048.0]))
@settings(max_examples=100, deadline=None)
def test_esc_status_round_trips(esc_index, rpm, errors, power, value):
    status = EscStatus(esc_index=esc_index, rpm=rpm, current_a=value, voltage_v=value,
                       temperature_k=value, error_count=errors, power_rating_pct=power)
    decoder = Decoder()
    received = [decoder.feed(f) for f in Encoder(42).esc_status(status)][-1]
    assert received.data_type_id == ESC_STATUS_ID and received.value == status


frames = st.builds(
    lambda can_id, data, extended: can.Message(arbitration_id=can_id if extended else can_id
                                               & 0x7FF, data=data, is_extended_id=extended),
    st.integers(0, 2**29 - 1), st.binary(min_size=0, max_size=8), st.booleans())


def _templates() -> list[can.Message]:
    out = Encoder(20).raw_command(list(range(8)))
    out += Encoder(21).esc_status(EscStatus(esc_index=1, rpm=5))
    out += Encoder(22).node_status(NodeStatus(uptime_s=9))
    return out


def _mutate(template: can.Message, data: bytes) -> can.Message:
    return can.Message(arbitration_id=template.arbitration_id, data=data, is_extended_id=True)


mutated = st.builds(_mutate, st.sampled_from(_templates()), st.binary(min_size=0, max_size=8))


@given(st.lists(st.one_of(frames, mutated), max_size=60))
@settings(max_examples=300, deadline=None)
def test_no_sequence_of_frames_makes_the_decoder_raise(sequence):
    decoder = Decoder(known_node_ids=(20, 21, 22), own_node_ids=(10,))
    for msg in sequence:
        received = decoder.feed(msg)
        if received is not None:
            assert received.data_type_id in decoder.wanted
    c = decoder.counters
    assert c.frames == len(sequence)
