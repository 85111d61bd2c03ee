"""Seeded MAVLink fuzz datagrams for a ground-station endpoint, each labelled with what it is.

Not a test module: the fuzz tests import it. Imports ``hal.mavlink`` (pymavlink) only; every
frame is packed by pymavlink (MAVLink 2, or MAVLink 1 for ids below 256), then broken or not:

============== ===============================================================================
kind           what the datagram holds
============== ===============================================================================
random         random bytes (a third of them start with a MAVLink 1 or 2 marker)
bad_crc        a whole frame whose checksum was changed
truncated      a frame cut short
bad_length     a frame whose payload-length byte was changed
bitflip        a frame with one to four bits flipped anywhere
unknown_id     a well-formed MAVLink 2 (or 1) frame of a message id the dialect does not have
wrong_target   a valid command-like message addressed to another system or component
non_finite     a valid message addressed to us, every float field NaN or ±inf
out_of_range   a valid message addressed to us with a value no handler accepts (an unknown mode,
               arm param1 = 7, a parameter set to 1e30, a 5000-item mission, a motor test at
               300 %, …)
============== ===============================================================================

The valid-frame kinds (the last three) are *invalid input* by construction: no mode, arming,
mission or parameter change may follow from them. Two rules make that true: every valid frame
comes from a system that is not the pilot's ground station (so MANUAL_CONTROL, RC overrides and
heartbeats count for nothing), and commands whose parameters may all be NaN by the MAVLink
definition (NaN is their "unused": NAV_LAND, NAV_LOITER_UNLIM, MISSION_START, …) are left out of
``non_finite``. SETUP_SIGNING and REQUEST_DATA_STREAM only ever go to other targets (to us they
would be valid requests).

:func:`refusals` is the oracle for what an endpoint must count: a fresh pymavlink parser (robust
parsing, as the endpoint's) over the datagram alone; its BAD_DATA (or an incomplete frame left
at the end) is a bad datagram, a whole frame of an unknown id an unknown one.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from hal.mavlink import ARDUSUB_MODE_NAMES
from hal.mavlink import mavlink2 as mav

KINDS = ("random", "bad_crc", "truncated", "bad_length", "bitflip", "unknown_id", "wrong_target",
         "non_finite", "out_of_range")
BROKEN_KINDS = frozenset(KINDS[:6])

NON_FINITE = (math.nan, math.inf, -math.inf)
MODE_NUMBERS = frozenset(ARDUSUB_MODE_NAMES)
"""ArduSub's custom mode numbers (the vehicle refuses every other)."""

NAN_MEANS_DEFAULT = frozenset({
    mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_MISSION_START,
    mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mav.MAV_CMD_GET_HOME_POSITION,
})
"""Commands that act whatever their parameters say (NaN marks an unused one): not invalid."""

COMMANDS = tuple(sorted(set(mav.enums["MAV_CMD"]) - NAN_MEANS_DEFAULT - {mav.MAV_CMD_ENUM_END}))

TARGETED = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "PARAM_REQUEST_READ",
            "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_CLEAR_ALL",
            "MISSION_SET_CURRENT", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
            "MISSION_ACK", "SETUP_SIGNING", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE",
            "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
            "SET_ATTITUDE_TARGET", "REQUEST_DATA_STREAM", "SET_GPS_GLOBAL_ORIGIN",
            "FILE_TRANSFER_PROTOCOL", "PING")
"""Messages with a target that the vehicle acts on (its links route every one of them)."""

FLOAT_MESSAGES = ("COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "MISSION_ITEM_INT",
                  "MISSION_ITEM", "SET_POSITION_TARGET_LOCAL_NED",
                  "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET", "ATTITUDE",
                  "LOCAL_POSITION_NED", "VFR_HUD", "HIL_SENSOR")
"""Messages sent to us with every float non-finite (the last four are not for a vehicle)."""

_UNKNOWN_V1_IDS = tuple(i for i in range(256) if i not in mav.mavlink_map)


@dataclass(frozen=True)
class Datagram:
    """One fuzz datagram and its kind (see the module table)."""

    kind: str
    data: bytes


def _message_class(name: str) -> Any:
    return mav.mavlink_map[getattr(mav, f"MAVLINK_MSG_ID_{name}")]


def _random_value(rng: random.Random, kind: str, name: str) -> Any:
    if kind == "char":
        return bytes(rng.choice(b"ABCDEFGHIJKLMNOPQRSTUVWXYZ_0123456789\x00\xff")
                     for _ in range(rng.randint(0, 16)))
    if kind in ("float", "double"):
        return rng.choice((0.0, 1.0, -1.0, rng.uniform(-1e6, 1e6), rng.uniform(-1, 1) * 1e30))
    bits = int("".join(c for c in kind if c.isdigit()) or 8)
    if kind.startswith("u"):
        return rng.randrange(2 ** bits)
    return rng.randrange(-2 ** (bits - 1), 2 ** (bits - 1))


def _fields(cls: Any) -> list[tuple[str, str, int]]:
    """(name, type, array length or 0) of each constructor argument of a message class."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return [(name, kind, lengths[name])
            for name, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True)]


def random_message(rng: random.Random, name: str, **fixed: Any) -> Any:
    """A ``name`` message with every field random for its type, but ``fixed``."""
    cls = _message_class(name)
    values = []
    for field, kind, length in _fields(cls):
        if field in fixed:
            values.append(fixed[field])
        elif length and kind != "char":
            values.append([_random_value(rng, kind, field) for _ in range(length)])
        elif kind == "char" and length:
            values.append(_random_value(rng, kind, field)[:length])
        else:
            values.append(_random_value(rng, kind, field))
    return cls(*values)


class Fuzzer:
    """Seeded fuzz datagrams for a vehicle of system ``target_system`` (component 1) whose
    pilot's ground station is ``pilot_system``; ``param_names`` are real parameter names (so a
    refused set is tried on names that exist). :meth:`datagrams` yields them."""

    def __init__(self, seed: int, *, target_system: int = 1, pilot_system: int = 255,
                 param_names: tuple[str, ...] = ("WPNAV_SPEED", "FS_GCS_ENABLE")) -> None:
        self.rng = random.Random(seed)
        self.target_system = target_system
        self.pilot_system = pilot_system
        self.param_names = param_names
        self._packer = mav.MAVLink(None, 2, 1)
        self._makers: dict[str, Callable[[], Datagram]] = {
            "random": self._random, "bad_crc": self._bad_crc, "truncated": self._truncated,
            "bad_length": self._bad_length, "bitflip": self._bitflip,
            "unknown_id": self._unknown_id, "wrong_target": self._valid(self._wrong_target),
            "non_finite": self._valid(self._non_finite),
            "out_of_range": self._valid(self._out_of_range)}

    def datagrams(self, count: int) -> Iterator[Datagram]:
        """``count`` datagrams, the kinds in equal shares, shuffled."""
        for _ in range(count):
            yield self._makers[self.rng.choice(KINDS)]()

    # --- packing
    def _source(self) -> int:
        while True:
            system = self.rng.randrange(1, 256)
            if system != self.pilot_system:
                return system

    def _pack(self, msg: Any) -> bytes:
        packer = self._packer
        packer.srcSystem = self._source()
        packer.srcComponent = self.rng.randrange(256)
        packer.seq = self.rng.randrange(256)
        v1 = msg.id < 256 and self.rng.random() < 0.3
        return bytes(msg.pack(packer, force_mavlink1=v1))

    def _valid(self, make: Callable[[], Any]) -> Callable[[], Datagram]:
        kind = {self._wrong_target: "wrong_target", self._non_finite: "non_finite",
                self._out_of_range: "out_of_range"}[make]
        return lambda: Datagram(kind, self._pack(make()))

    def _any_valid_frame(self) -> bytes:
        make = self.rng.choice((self._wrong_target, self._non_finite, self._out_of_range))
        return self._pack(make())

    # --- broken frames
    def _random(self) -> Datagram:
        data = bytearray(self.rng.randbytes(self.rng.randint(1, 300)))
        if self.rng.random() < 1 / 3:
            data[0] = self.rng.choice((mav.PROTOCOL_MARKER_V1, mav.PROTOCOL_MARKER_V2))
        return Datagram("random", bytes(data))

    def _bad_crc(self) -> Datagram:
        frame = bytearray(self._any_valid_frame())
        crc_at = len(frame) - 2
        frame[crc_at] ^= self.rng.randrange(1, 256)
        return Datagram("bad_crc", bytes(frame))

    def _truncated(self) -> Datagram:
        frame = self._any_valid_frame()
        return Datagram("truncated", frame[:self.rng.randrange(1, len(frame))])

    def _bad_length(self) -> Datagram:
        frame = bytearray(self._any_valid_frame())
        frame[1] = (frame[1] + self.rng.randrange(1, 256)) % 256
        return Datagram("bad_length", bytes(frame))

    def _bitflip(self) -> Datagram:
        frame = bytearray(self._any_valid_frame())
        for _ in range(self.rng.randint(1, 4)):
            bit = self.rng.randrange(len(frame) * 8)
            frame[bit // 8] ^= 1 << (bit % 8)
        return Datagram("bitflip", bytes(frame))

    def _unknown_id(self) -> Datagram:
        payload = self.rng.randbytes(self.rng.randint(1, 255))
        crc = self.rng.randrange(65536)
        source, component, seq = self._source(), self.rng.randrange(256), self.rng.randrange(256)
        if self.rng.random() < 0.3:
            header = struct.pack("<BBBBBB", mav.PROTOCOL_MARKER_V1, len(payload), seq, source,
                                 component, self.rng.choice(_UNKNOWN_V1_IDS))
        else:
            while (msg_id := self.rng.randrange(2 ** 24)) in mav.mavlink_map:
                pass
            header = struct.pack("<BBBBBBBHB", mav.PROTOCOL_MARKER_V2, len(payload), 0, 0, seq,
                                 source, component, msg_id & 0xFFFF, msg_id >> 16)
        return Datagram("unknown_id", header + payload + struct.pack("<H", crc))

    # --- valid frames that are invalid input
    def _targets(self) -> dict[str, int]:
        """A wrong (system, component): another system, or ours with another component."""
        if self.rng.random() < 0.5:
            system = self.rng.choice([s for s in range(2, 256) if s != self.target_system])
            return {"target_system": system, "target_component": self.rng.randrange(256),
                    "target": system}
        return {"target_system": self.target_system, "target_component": self.rng.randrange(2, 256),
                "target": self.rng.randrange(2, 256)}

    def _wrong_target(self) -> Any:
        name = self.rng.choice(TARGETED)
        targets = self._targets()
        if name in ("SET_MODE", "SET_GPS_GLOBAL_ORIGIN"):    # no component field: other system
            system = self.rng.choice([s for s in range(2, 256) if s != self.target_system])
            targets = {"target_system": system}
        if name == "MANUAL_CONTROL":
            targets = {"target": targets["target"]}
        if name == "PING":     # a PING is for us with target 0 only
            targets = {"target_system": self.rng.randrange(1, 256),
                       "target_component": self.rng.randrange(256)}
        cls = _message_class(name)
        return random_message(self.rng, name, **{k: v for k, v in targets.items()
                                                 if k in cls.fieldnames})

    def _us(self) -> dict[str, int]:
        return {"target_system": self.rng.choice((0, self.target_system)),
                "target_component": self.rng.choice((0, 1))}

    def _non_finite(self) -> Any:
        name = self.rng.choice(FLOAT_MESSAGES)
        cls = _message_class(name)
        fixed: dict[str, Any] = {k: v for k, v in self._us().items() if k in cls.fieldnames}
        for field, kind, length in _fields(cls):
            if kind == "float":
                fixed[field] = ([self.rng.choice(NON_FINITE) for _ in range(length)] if length
                                else self.rng.choice(NON_FINITE))
        if name in ("COMMAND_LONG", "COMMAND_INT"):
            fixed["command"] = self.rng.choice(COMMANDS)
        if name == "PARAM_SET":
            fixed["param_id"] = self.rng.choice(self.param_names).encode()
        return random_message(self.rng, name, **fixed)

    def _out_of_range(self) -> Any:
        rng, us = self.rng, self._us()
        custom = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        bad_mode = rng.choice([m for m in range(0, 64) if m not in MODE_NUMBERS]
                              + [rng.randrange(64, 2 ** 31)])
        cases: list[Callable[[], Any]] = [
            lambda: mav.MAVLink_command_long_message(
                us["target_system"], us["target_component"], mav.MAV_CMD_COMPONENT_ARM_DISARM,
                rng.randrange(256), rng.choice((2.0, 7.0, -1.0, 0.5, 1e9)),
                rng.choice((0.0, 21196.0, 1e30)), 0, 0, 0, 0, 0),
            lambda: mav.MAVLink_command_long_message(
                us["target_system"], us["target_component"], mav.MAV_CMD_DO_SET_MODE,
                0, float(custom), float(bad_mode), 0, 0, 0, 0, 0),
            lambda: mav.MAVLink_command_long_message(
                us["target_system"], us["target_component"], mav.MAV_CMD_DO_SET_MODE,
                0, 0.0, float(rng.choice(sorted(MODE_NUMBERS))), 0, 0, 0, 0, 0),
            lambda: mav.MAVLink_set_mode_message(self.target_system, custom, bad_mode),
            lambda: mav.MAVLink_command_long_message(
                us["target_system"], us["target_component"], mav.MAV_CMD_DO_MOTOR_TEST, 0,
                float(rng.randrange(1, 9)), float(mav.MOTOR_TEST_THROTTLE_PERCENT),
                rng.choice((300.0, -250.0, 1e20)), 2.0, 0, 0, 0),
            lambda: mav.MAVLink_command_long_message(
                us["target_system"], us["target_component"], mav.MAV_CMD_DO_CHANGE_SPEED, 0,
                0.0, rng.choice((-5.0, 0.0, 1e9)), 0, 0, 0, 0, 0),
            lambda: mav.MAVLink_command_long_message(
                us["target_system"], us["target_component"],
                mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, rng.choice((2.0, 3.0, 99.0)), 0, 0,
                0, 0, 0, 0),
            lambda: mav.MAVLink_command_int_message(
                us["target_system"], us["target_component"], mav.MAV_FRAME_GLOBAL_INT,
                mav.MAV_CMD_DO_SET_HOME, 0, 0, 0.0, 0, 0, 0, rng.choice((2 ** 31 - 1, -2 ** 31)),
                rng.choice((2 ** 31 - 1, -2 ** 31)), 0.0),
            lambda: mav.MAVLink_param_set_message(
                us["target_system"], us["target_component"],
                rng.choice(self.param_names).encode(), rng.choice((1e30, -1e30, 3.4e38)),
                mav.MAV_PARAM_TYPE_REAL32),
            lambda: mav.MAVLink_param_set_message(
                us["target_system"], us["target_component"], b"NO_SUCH_PARAM",
                rng.uniform(-10, 10), mav.MAV_PARAM_TYPE_REAL32),
            lambda: mav.MAVLink_mission_count_message(
                us["target_system"], us["target_component"], rng.randrange(1001, 65536),
                mav.MAV_MISSION_TYPE_MISSION),
            lambda: mav.MAVLink_mission_count_message(
                us["target_system"], us["target_component"], rng.randrange(1, 10),
                rng.choice((mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY, 77))),
            lambda: random_message(rng, "MISSION_ITEM_INT", **us,
                                   mission_type=mav.MAV_MISSION_TYPE_MISSION),
            lambda: mav.MAVLink_mission_set_current_message(
                us["target_system"], us["target_component"], rng.randrange(100, 65536)),
            lambda: mav.MAVLink_mission_request_int_message(
                us["target_system"], us["target_component"], rng.randrange(100, 65536),
                mav.MAV_MISSION_TYPE_MISSION),
            lambda: mav.MAVLink_manual_control_message(
                self.target_system, rng.choice((32767, -32768)), rng.choice((32767, -32768)),
                rng.choice((32767, -32768)), rng.choice((32767, -32768)), rng.randrange(65536)),
            lambda: random_message(rng, "RC_CHANNELS_OVERRIDE", **us),
            lambda: mav.MAVLink_set_gps_global_origin_message(
                self.target_system, rng.choice((2 ** 31 - 1, -2 ** 31, 910_000_000)),
                rng.choice((2 ** 31 - 1, -2 ** 31, 1_810_000_000)), rng.randrange(-2 ** 31,
                                                                                2 ** 31)),
            lambda: random_message(rng, "FILE_TRANSFER_PROTOCOL", target_network=0, **us),
            lambda: random_message(rng, "SET_POSITION_TARGET_LOCAL_NED", **us),
            lambda: mav.MAVLink_heartbeat_message(
                rng.randrange(256), rng.randrange(256), rng.randrange(256),
                rng.randrange(2 ** 32), rng.randrange(256), rng.randrange(256)),
        ]
        return rng.choice(cases)()


def refusals(data: bytes) -> tuple[int, int]:
    """(bad, unknown): 1 if a fresh robust pymavlink parser finds bad data in ``data`` alone
    (or an incomplete frame at its end), and the number of whole frames of unknown ids."""
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    bad = unknown = 0
    for msg in parser.parse_buffer(data) or ():
        if msg.get_type() == "BAD_DATA":
            bad = 1
        elif msg.get_type().startswith("UNKNOWN_"):
            unknown += 1
    if parser.buf_len() > 0:
        bad = 1
    return bad, unknown
