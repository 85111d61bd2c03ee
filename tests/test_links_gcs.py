"""The ground-station service over real UDP with pymavlink as the ground station, on a stand-in
vehicle (the real vehicle process is tested end to end elsewhere): heartbeat, modes, commands,
parameters, streams and their rates, pilot input, GUIDED targets, TIMESYNC, PING, FTP, signing."""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from autopilot.events import EventQueue
from autopilot.links import streams as stream_params
from autopilot.links.endpoint import GcsEndpoint
from autopilot.links.gcs import PARAMETERS as GCS_PARAMETERS
from autopilot.links.gcs import GroundStations
from autopilot.links.signing import SigningKeyStore
from autopilot.links.telemetry import VehicleStatus
from autopilot.params import ParamDef, ParamRegistry
from autopilot.result import Result
from hal.mavlink import mavlink2, mavutil
from hal.timing import LockstepClock
from tests.ports import free_udp_port


@dataclass
class StandInVehicle:
    """Records what the ground station asked; refuses to arm without ``can_arm``. Both the
    flight commands (the commander's) and the face's (home, origin, reboot, messages)."""

    mode: int = 19
    armed: bool = False
    can_arm: bool = True
    pilot: list[tuple[int, ...]] = field(default_factory=list)
    targets: list[tuple[Any, ...]] = field(default_factory=list)
    heartbeats: list[float] = field(default_factory=list)
    calls: list[str] = field(default_factory=list)

    def arm(self, force: bool = False) -> Result:
        if not (self.can_arm or force):
            return Result(False, "no position estimate")
        self.armed = True
        return Result(True)

    def disarm(self, force: bool = False) -> Result:
        self.armed = False
        return Result(True)

    def set_mode(self, mode: int) -> Result:
        if mode not in (0, 2, 3, 4, 9, 16, 19):
            return Result(False, f"unknown mode {mode}")
        self.mode = mode
        return Result(True)

    def start_mission(self, first_item: int = 0) -> Result:
        self.calls.append(f"start {first_item}")
        return Result(True)

    def set_home(self, lat: Any, lon: Any, depth: Any) -> Result:
        self.calls.append(f"home {lat} {lon} {depth}")
        return Result(True)

    def set_origin(self, lat: float, lon: float, alt: float) -> Result:
        self.calls.append(f"origin {lat:.7f} {lon:.7f}")
        return Result(True)

    def change_speed(self, speed: float) -> Result:
        return Result(True)

    def condition_yaw(self, heading: float, rate: float, direction: int,
                      relative: bool) -> Result:
        return Result(True)

    def motor_test(self, thruster: int, throttle: float, duration: float) -> Result:
        if self.armed:
            return Result(False, "vehicle is armed")
        self.calls.append(f"motor {thruster} {throttle:.2f} {duration:.1f}")
        return Result(True)

    def reboot(self) -> Result:
        return Result(False, "disarm first") if self.armed else Result(True)

    def pilot_input(self, x: int, y: int, z: int, r: int, buttons: int, pitch: int = 0,
                    roll: int = 0) -> None:
        self.pilot.append((x, y, z, r, buttons, pitch, roll))

    def gcs_heartbeat(self, now_s: float) -> None:
        self.heartbeats.append(now_s)

    def set_position_target(self, north: Any, east: Any, depth: Any, yaw: Any) -> bool:
        self.targets.append((north, east, depth, yaw))
        return self.mode == 4

    def set_global_target(self, lat: float, lon: float, depth: Any, yaw: Any) -> bool:
        self.targets.append((lat, lon, depth, yaw))
        return self.mode == 4

    def message(self, msg_id: int) -> Any:
        if msg_id == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return mavlink2.MAVLink_autopilot_version_message(
                mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2, 0, 0, 0, 0, [0] * 8, [0] * 8,
                [0] * 8, 0, 0, 0)
        return None

    def status(self) -> VehicleStatus:
        return VehicleStatus(time_boot_s=0.0, custom_mode=self.mode, armed=self.armed,
                             system_status=mavlink2.MAV_STATE_STANDBY)


class Rig:
    """The service on one udpin endpoint, a pymavlink ground station, a lockstep clock."""

    def __init__(self, tmp_path: Path) -> None:
        self.port = free_udp_port()
        self.clock = LockstepClock()
        defs: list[ParamDef] = [*GCS_PARAMETERS, *stream_params.PARAMETERS]
        self.params = ParamRegistry(defs, tmp_path / "params.parm")
        self.vehicle = StandInVehicle()
        self.events = EventQueue()
        self.endpoint = GcsEndpoint(f"udpin:127.0.0.1:{self.port}", self.clock)
        self.gcs_service = GroundStations([self.endpoint], self.vehicle, self.vehicle,
                                          self.params, self.events,
                                          signing_store=SigningKeyStore(tmp_path / "key"),
                                          unix_time_s=time.time)
        self.gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}",
                                              source_system=255, source_component=190)
        self.received: list[Any] = []

    def run(self, seconds: float, step_s: float = 0.01) -> None:
        """Advance the loop clock by ``seconds`` in loop steps, serving and collecting."""
        for _ in range(round(seconds / step_s)):
            self.clock.set_s(self.clock.now_s() + step_s)
            self.gcs_service.service(self.clock.now_s(), self.vehicle.status)
            time.sleep(0.0005)
            while (msg := self.gcs.recv_match(blocking=False)) is not None:
                self.received.append(msg)

    def of(self, kind: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == kind]

    def hello(self) -> None:
        self.gcs.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        self.run(0.05)

    def close(self) -> None:
        self.gcs.close()
        self.gcs_service.close()


@pytest.fixture
def rig(tmp_path: Path) -> Any:
    r = Rig(tmp_path)
    r.hello()
    yield r
    r.close()


def test_heartbeat_at_1_hz_as_a_submarine_pymavlink_understands(rig: Rig) -> None:
    rig.run(3.0)
    beats = rig.of("HEARTBEAT")
    assert 3 <= len(beats) <= 4
    assert beats[-1].type == mavlink2.MAV_TYPE_SUBMARINE
    assert beats[-1].autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert mavutil.mode_string_v10(beats[-1]) == "MANUAL"
    assert rig.gcs.mode_mapping()["ALT_HOLD"] == 2
    assert rig.vehicle.heartbeats, "the GCS heartbeat reached the vehicle's failsafe"


def test_set_mode_arm_and_refusal_with_reason(rig: Rig) -> None:
    rig.gcs.set_mode("ALT_HOLD")
    rig.run(0.1)
    assert rig.vehicle.mode == 2
    rig.vehicle.can_arm = False
    rig.gcs.arducopter_arm()
    rig.run(0.1)
    acks = rig.of("COMMAND_ACK")
    assert acks[-1].command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
    assert acks[-1].result == mavlink2.MAV_RESULT_FAILED
    assert rig.of("STATUSTEXT")[-1].text == "PreArm: no position estimate"
    rig.gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                  1, 21196, 0, 0, 0, 0, 0)
    rig.run(1.1)
    assert rig.vehicle.armed and rig.gcs.motors_armed()


def test_unknown_command_is_unsupported_and_other_targets_ignored(rig: Rig) -> None:
    rig.gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_DO_SET_SERVO, 0, 1, 1500, 0, 0, 0, 0, 0)
    rig.gcs.mav.command_long_send(7, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                  1, 0, 0, 0, 0, 0, 0)
    rig.run(0.1)
    acks = rig.of("COMMAND_ACK")
    assert [(a.command, a.result) for a in acks] == [
        (mavlink2.MAV_CMD_DO_SET_SERVO, mavlink2.MAV_RESULT_UNSUPPORTED)]
    assert not rig.vehicle.armed


def test_motor_test_refused_when_armed_and_converted_when_not(rig: Rig) -> None:
    rig.gcs.mav.command_long_send(1, 0, mavlink2.MAV_CMD_DO_MOTOR_TEST, 0, 3,
                                  mavlink2.MOTOR_TEST_THROTTLE_PERCENT, 20, 2, 0, 0, 0)
    rig.run(0.1)
    assert rig.vehicle.calls == ["motor 2 0.20 2.0"]
    rig.vehicle.armed = True
    rig.gcs.mav.command_long_send(1, 0, mavlink2.MAV_CMD_DO_MOTOR_TEST, 0, 3,
                                  mavlink2.MOTOR_TEST_THROTTLE_PWM, 1700, 2, 0, 0, 0)
    rig.run(0.1)
    assert rig.of("COMMAND_ACK")[-1].result == mavlink2.MAV_RESULT_FAILED


def test_parameter_list_and_set_over_the_wire(rig: Rig) -> None:
    rig.gcs.mav.param_request_list_send(1, 1)
    rig.run(0.5)
    values = rig.of("PARAM_VALUE")
    assert sorted(v.param_index for v in values) == list(range(len(rig.params)))
    rig.gcs.param_set_send("SR0_EXTRA1", 4.0)
    rig.gcs.param_set_send("SR0_EXTRA1", 400.0)
    rig.run(0.1)
    assert rig.params["SR0_EXTRA1"] == 4.0
    assert "SR0_EXTRA1 refused" in rig.of("STATUSTEXT")[-1].text


def test_streams_at_their_rates_and_set_message_interval(rig: Rig) -> None:
    rig.received.clear()
    rig.run(2.0)
    assert 18 <= len(rig.of("ATTITUDE")) <= 22
    assert 4 <= len(rig.of("GLOBAL_POSITION_INT")) <= 7
    rig.gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                  mavlink2.MAVLINK_MSG_ID_ATTITUDE, 50_000, 0, 0, 0, 0, 0)
    rig.run(0.05)
    rig.received.clear()
    rig.run(2.0)
    assert 38 <= len(rig.of("ATTITUDE")) <= 42
    rig.gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                  mavlink2.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0)
    rig.run(0.05)
    assert rig.of("MESSAGE_INTERVAL")[-1].interval_us == 50_000
    rig.gcs.mav.request_data_stream_send(1, 1, mavlink2.MAV_DATA_STREAM_POSITION, 0, 0)
    rig.run(0.05)
    rig.received.clear()
    rig.run(1.0)
    assert rig.of("GLOBAL_POSITION_INT") == [] and rig.of("ATTITUDE")


def test_request_message_and_unavailable_one(rig: Rig) -> None:
    rig.gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0,
                                  mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    rig.gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_GET_HOME_POSITION, 0,
                                  0, 0, 0, 0, 0, 0, 0)
    rig.run(0.1)
    assert rig.of("AUTOPILOT_VERSION")
    results = [a.result for a in rig.of("COMMAND_ACK")]
    # home not set yet: FAILED (ask again later) and no STATUSTEXT, as ArduPilot answers
    assert results == [mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_FAILED]
    assert not [t for t in rig.of("STATUSTEXT") if "Home" in t.text]


def test_pilot_input_only_from_the_pilots_ground_station(rig: Rig, tmp_path: Path) -> None:
    rig.gcs.mav.manual_control_send(1, 500, -250, 700, 100, 0)
    other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.port}", source_system=42)
    other.mav.manual_control_send(1, 1000, 1000, 1000, 1000, 0)
    rig.gcs.mav.rc_channels_override_send(1, 1, 0, 0, 1700, 65535, 1900, 1300, 0, 0)
    # the extensions: buttons2 is buttons 16…31; s (pitch) counts with bit 0 set, t (roll)
    # only with bit 1
    rig.gcs.mav.manual_control_send(1, 0, 0, 500, 0, 0b101, 0b11, 1, 100, 200)
    rig.run(0.1)
    other.close()
    assert rig.vehicle.pilot == [(500, -250, 700, 100, 0, 0, 0), (1000, -500, 750, 0, 0, 0, 0),
                                 (0, 0, 500, 0, 0b101 | 0b11 << 16, 100, 0)]


def test_guided_targets_and_their_refusal(rig: Rig) -> None:
    rig.gcs.mav.set_position_target_local_ned_send(
        0, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0b0000_1001_1111_1000, 10.0, 20.0, 5.0,
        0, 0, 0, 0, 0, 0, 1.0, 0)
    rig.run(0.1)
    assert rig.vehicle.targets == [(10.0, 20.0, 5.0, 1.0)]
    assert "Guided: target refused" in rig.of("STATUSTEXT")[-1].text


def test_timesync_ping_and_ftp_nak(rig: Rig) -> None:
    rig.gcs.mav.timesync_send(0, 123456)
    rig.gcs.mav.ping_send(99, 5, 0, 0)
    payload = [0] * 251
    payload[0], payload[3] = 7, 4  # seq 7, OpenFileRO
    rig.gcs.mav.file_transfer_protocol_send(0, 1, 1, payload)
    rig.run(0.1)
    sync = rig.of("TIMESYNC")[-1]
    assert sync.ts1 == 123456 and sync.tc1 > 0
    ping = rig.of("PING")[-1]
    assert (ping.seq, ping.target_system, ping.target_component) == (5, 255, 190)
    nak = bytes(rig.of("FILE_TRANSFER_PROTOCOL")[-1].payload)
    assert nak[3] == 129 and nak[5] == 4 and int.from_bytes(nak[0:2], "little") == 8


def test_signing_setup_then_unsigned_commands_refused(rig: Rig, tmp_path: Path) -> None:
    key = bytes(range(1, 33))
    rig.gcs.mav.setup_signing_send(1, 1, list(key), 0)
    rig.run(0.1)
    assert (tmp_path / "key").exists()
    rig.gcs.set_mode("STABILIZE")
    rig.run(0.1)
    assert rig.vehicle.mode == 19 and rig.endpoint.counters.signature_rejects >= 1
    rig.gcs.setup_signing(key, sign_outgoing=True)
    rig.gcs.set_mode("STABILIZE")
    rig.run(0.1)
    assert rig.vehicle.mode == 0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_commands_with_non_finite_parameters_are_denied_and_change_nothing(rig: Rig,
                                                                           bad: float) -> None:
    """Found by the fuzz test (test_links_fuzz.py): these used to raise in int()."""
    commands = (mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_CMD_DO_SET_MODE,
                mavlink2.MAV_CMD_CONDITION_YAW, mavlink2.MAV_CMD_DO_MOTOR_TEST,
                mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAV_CMD_DO_CHANGE_SPEED,
                mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)
    for command in commands:
        rig.gcs.mav.command_long_send(1, 1, command, 0, *[bad] * 7)
    rig.run(0.2)
    acks = {a.command: a.result for a in rig.of("COMMAND_ACK")}
    assert acks == dict.fromkeys(commands, mavlink2.MAV_RESULT_DENIED)
    assert (rig.vehicle.mode, rig.vehicle.armed, rig.vehicle.calls) == (19, False, [])


def test_get_message_interval_of_an_id_outside_uint16_is_denied(rig: Rig) -> None:
    for msg_id in (-1, 70000, 1e12):
        rig.gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL, 0, msg_id,
                                      0, 0, 0, 0, 0, 0)
    rig.run(0.2)
    assert [a.result for a in rig.of("COMMAND_ACK")] == [mavlink2.MAV_RESULT_DENIED] * 3
    assert not rig.of("MESSAGE_INTERVAL")


def test_sys_status_counts_what_the_links_refused(rig: Rig) -> None:
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    good = bytes(mavlink2.MAVLink_ping_message(1, 2, 0, 0).pack(mavlink2.MAVLink(None, 9, 0)))
    unknown = bytes.fromhex("fd0300000009010bcdab") + b"abc" + b"\x00\x00"
    for datagram in (good[:-1] + bytes([good[-1] ^ 1]), good[:7], b"noise", unknown):
        raw.sendto(datagram, ("127.0.0.1", rig.port))
    raw.close()
    rig.run(1.1)
    status = rig.of("SYS_STATUS")[-1]
    assert (status.errors_count1, status.errors_count3, status.errors_comm) == (3, 1, 4)
    received = rig.gcs_service.link_errors().received
    assert status.drop_rate_comm == round(10000 * 4 / (4 + received))
