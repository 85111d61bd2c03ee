"""The ranges both ends share have one source (hal.dronecan_codec), settled by the DSDL and spec."""

from __future__ import annotations

import copy
import tomllib
from importlib import resources

import can
import dronecan
import pytest
from dronecan import transport

from hal import dronecan_codec as codec
from hal.vehicle import VehicleDescriptionError, load_vehicle, parse_vehicle


def _ukwial() -> dict:
    return tomllib.loads(resources.files("hal").joinpath("vehicles", "ukwial.toml").read_text())


def test_the_constants_are_the_dsdls():
    cmd = [f for f in dronecan.uavcan.equipment.esc.RawCommand.fields if f.name == "cmd"][0]
    assert codec.RAW_COMMAND_MAX == cmd.type.value_type.value_range[1] == 8191
    assert codec.MAX_ESC_INDEX + 1 == cmd.type.max_size == 20
    status = {f.name: f for f in dronecan.uavcan.equipment.esc.Status.fields}
    assert codec.MAX_STATUS_ESC_INDEX == status["esc_index"].type.value_range[1] == 31
    assert (codec.NODE_ID_MIN, codec.NODE_ID_MAX, codec.MAX_REGULAR_NODE_ID) == (1, 127, 125)
    constants = {c.name: c.value for c in dronecan.uavcan.protocol.NodeStatus.constants}
    assert {f"HEALTH_{h.name}": int(h) for h in codec.Health}.items() <= constants.items()
    assert {f"MODE_{m.name}": int(m) for m in codec.NodeMode}.items() <= constants.items()


def test_the_vehicle_loader_and_the_thrust_curve_use_them():
    thruster = load_vehicle("ukwial").thrusters[0]
    assert thruster.command_for_thrust(1e9) == codec.RAW_COMMAND_MAX
    assert thruster.command_for_thrust(-1e9) == -codec.RAW_COMMAND_MAX


@pytest.mark.parametrize("field, good, bad", [
    ("esc_index", codec.MAX_ESC_INDEX, codec.MAX_ESC_INDEX + 1),
    ("node_id", codec.MAX_REGULAR_NODE_ID, codec.MAX_REGULAR_NODE_ID + 1),
    ("node_id", codec.NODE_ID_MIN, codec.NODE_ID_MIN - 1),
])
def test_a_vehicle_description_takes_the_commandable_escs_and_regular_node_ids(field, good, bad):
    data = _ukwial()
    data["thrusters"][0][field] = good
    assert getattr(parse_vehicle(copy.deepcopy(data), "ok.toml").thrusters[0], field) == good
    data["thrusters"][0][field] = bad
    with pytest.raises(VehicleDescriptionError, match=rf"thrusters\[0\]\.{field}"):
        parse_vehicle(data, "bad.toml")


def test_the_wire_takes_every_node_id_and_status_index_the_dsdl_allows():
    assert codec.Encoder(codec.NODE_ID_MAX).node_id == 127
    assert codec.Encoder(7).esc_status(codec.EscStatus(esc_index=31))
    for bad in (0, 128, True, 5.0):
        with pytest.raises(codec.CodecError, match="node id"):
            codec.Encoder(bad)
    with pytest.raises(codec.CodecError, match="esc_index"):
        codec.Encoder(7).esc_status(codec.EscStatus(esc_index=32))
    with pytest.raises(codec.CodecError, match="at most 20"):
        codec.Encoder(7).raw_command([0] * 21)
    with pytest.raises(codec.CodecError, match="entry 2"):
        codec.Encoder(7).raw_command([0, 1, -8192])


def test_a_received_minus_8192_and_reserved_modes_decode_as_sent():
    frames = codec.Encoder(9).raw_command([1, 2])
    message = dronecan.uavcan.equipment.esc.RawCommand(cmd=[-8192])
    raw = transport.Transfer(payload=message, source_node_id=9, transfer_priority=7).to_frames()
    decoder = codec.Decoder()
    assert decoder.feed(frames[0]).value == (1, 2)
    got = decoder.feed(can.Message(arbitration_id=raw[0].message_id, data=raw[0].bytes,
                                   is_extended_id=True))
    assert got.value == (-8192,)
    status = transport.Transfer(payload=dronecan.uavcan.protocol.NodeStatus(mode=5, health=3),
                                source_node_id=9, transfer_priority=24).to_frames()[0]
    value = decoder.feed(can.Message(arbitration_id=status.message_id, data=status.bytes,
                                     is_extended_id=True)).value
    assert value.health is codec.Health.CRITICAL and value.mode == 5
    assert not isinstance(value.mode, codec.NodeMode)


def test_a_record_with_a_float_where_the_dsdl_has_an_integer_is_a_codec_error():
    with pytest.raises(codec.CodecError, match="esc.Status"):
        codec.Encoder(7).esc_status(codec.EscStatus(esc_index=1, rpm=12.5))
    with pytest.raises(codec.CodecError, match="NodeStatus"):
        codec.Encoder(7).node_status(codec.NodeStatus(uptime_s=1.5))
    with pytest.raises(codec.CodecError, match="integers"):
        codec.Encoder(7).raw_command([1.5])
