"""MAVLink 2 signing under attack: the real autopilot and simulator (two processes on the wall
clock, so the ground station's 1 Hz heartbeats and the 3 s GCS failsafe share one time), a
signed ground station (mission.tools.ground.VehicleLink with pymavlink's signing) and an attacker on
another UDP port sending 1000 packets a second at the autopilot's ground-station endpoint:
unsigned commands, commands signed with a wrong key (at the ground station's own stream, with
time stamps now and a year ahead, which a bare pymavlink parser would let lock the ground station
out), replays of the ground station's own signed disarm and mode commands, and unsigned
parameter sets and SETUP_SIGNING. Every one is refused and counted (SYS_STATUS errors_count2)
while the ground station changes mode and arms during the attack and its heartbeats keep the GCS
failsafe quiet. RELIABILITY.md section 6 reports the figures."""

from __future__ import annotations

import itertools
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from autopilot.links.endpoint import signing_timestamp
from hal.mavlink import mavlink2, mavutil
from tests.ports import udp_drops
from tests.stack import Stack, sent_while

KEY = bytes(range(7, 39))
RATE_HZ = 1000.0
YEAR_S = 365 * 86400.0


def _packer(key: bytes | None, link_id: int, stamp: int) -> Any:
    """A packer speaking as the ground station (255/190), signing with ``key`` (None: not)."""
    packer = mavlink2.MAVLink(None, 255, mavlink2.MAV_COMP_ID_MISSIONPLANNER)
    if key is not None:
        packer.signing.secret_key, packer.signing.sign_outgoing = key, True
        packer.signing.link_id, packer.signing.timestamp = link_id, stamp
    return packer


class Attacker:
    """A thread sending the attack packets round-robin at ``RATE_HZ`` to ``address``."""

    def __init__(self, address: tuple[str, int], link_id: int, replays: list[bytes]) -> None:
        self.address = address
        self.link_id = link_id
        self.replays = replays
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sent: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _packets(self) -> Iterator[tuple[str, bytes]]:
        disarm = mavlink2.MAVLink_command_long_message(
            1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
        manual = mavlink2.MAVLink_set_mode_message(
            1, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 19)
        no_failsafe = mavlink2.MAVLink_param_set_message(
            1, 1, b"FS_GCS_ENABLE", 0.0, mavlink2.MAV_PARAM_TYPE_REAL32)
        take_over = mavlink2.MAVLink_setup_signing_message(1, 1, list(bytes(32)), 0)
        unsigned = _packer(None, 0, 0)
        wrong_key = os.urandom(32)
        for n in itertools.count():
            now = signing_timestamp(time.time())
            msg = (disarm, manual, no_failsafe, take_over)[n % 4]
            yield "unsigned", bytes(msg.pack(unsigned))
            yield "wrong key", bytes(msg.pack(_packer(wrong_key, self.link_id, now)))
            yield "wrong key, a year ahead", bytes(msg.pack(
                _packer(wrong_key, self.link_id, now + signing_timestamp(YEAR_S)
                        - signing_timestamp(0))))
            yield "replayed", self.replays[n % len(self.replays)]

    def _run(self) -> None:
        period = 1.0 / RATE_HZ
        next_s = time.monotonic()
        for kind, data in self._packets():
            if self._stop.is_set():
                return
            self.sock.sendto(data, self.address)
            self.sent[kind] = self.sent.get(kind, 0) + 1
            next_s += period
            wait = next_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)

    def __enter__(self) -> Attacker:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[Stack]:
    s = Stack(tmp_path, lockstep=False, autopilot_args=["--set", "FS_GCS_ENABLE=2", "--set",
                                                        "FS_GCS_TIMEOUT=3"])
    yield s
    s.close()


def test_signed_ground_station_keeps_control_under_1000_forged_packets_a_second(
        stack: Stack) -> None:
    gcs = stack.gcs
    gcs.conn.mav.setup_signing_send(gcs.target_system, gcs.target_component, list(KEY),
                                    signing_timestamp(time.time()))
    gcs.conn.setup_signing(KEY, sign_outgoing=True)
    gcs.wait(("STATUSTEXT",), 10.0, lambda m: m.text == "Signing on")
    key_file = (stack.folder / "state" / "signing.key").read_bytes()

    def disarmed_in_manual() -> None:
        gcs.set_mode("ALT_HOLD")
        gcs.arm()
        gcs.disarm()
        gcs.set_mode("MANUAL")
    replays = [p for p in sent_while(gcs, disarmed_in_manual)
               if p[7:10] in (b"\x4c\x00\x00", b"\x0b\x00\x00")]   # COMMAND_LONG, SET_MODE
    assert len(replays) >= 4
    gcs.send_heartbeat()
    (endpoint,) = gcs.conn.clients   # the autopilot's udpout endpoint, as the GCS hears it
    before = gcs.wait(("SYS_STATUS",), 5.0)
    assert before is not None

    stack.received.clear()
    with Attacker(endpoint, gcs.conn.mav.signing.link_id, replays) as attacker:
        attack_start = time.monotonic()
        for _ in range(2):
            gcs.send_heartbeat()
            gcs.pump(1.0)
        gcs.set_mode("ALT_HOLD")
        gcs.arm()
        for _ in range(4):   # past the 3 s GCS failsafe, on heartbeats alone
            gcs.send_heartbeat()
            gcs.pump(1.0)
        gcs.set_mode("STABILIZE")
        gcs.send_heartbeat()
        gcs.pump(1.0)
        attack_s = time.monotonic() - attack_start
    gcs.send_heartbeat()
    gcs.pump(1.2)
    after = gcs.wait(("SYS_STATUS",), 5.0)
    assert after is not None

    texts = [m.text for m in stack.of("STATUSTEXT")]
    assert gcs.heartbeat.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED, texts
    assert mavutil.mode_string_v10(gcs.heartbeat) == "STABILIZE"
    texts = [m.text for m in stack.of("STATUSTEXT")]
    assert not [t for t in texts if "GCS" in t or "Disarmed" in t or "MANUAL" in t], texts
    assert gcs.param_get("FS_GCS_ENABLE") == 2
    assert (stack.folder / "state" / "signing.key").read_bytes() == key_file
    sent = sum(attacker.sent.values())
    assert sent >= 0.9 * RATE_HZ * attack_s
    refused = after.errors_count2 - before.errors_count2
    dropped = udp_drops(endpoint[1])   # by the kernel: the autopilot's receive buffer was full
    assert refused <= sent and sent - refused <= dropped
    assert after.errors_comm - before.errors_comm == refused
    print(f"signing under attack: {sent} forged packets in {attack_s:.1f} s "
          f"({sent / attack_s:.0f}/s: {attacker.sent}), {refused} refused and counted, "
          f"{dropped} dropped by the kernel; "
          "the ground station armed and changed mode twice meanwhile")
