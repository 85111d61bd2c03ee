"""pymavlink as ``hal.mavlink`` imports it: MAVLink 2, its CRC computed in C (fastcrc), and its
connections opened without printing to stdout."""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hal.mavlink import is_network_url, mavlink2, open_connection


def test_pymavlink_computes_its_crc_with_fastcrc():
    # The pure-Python fallback costs ~20 µs per HIL_SENSOR on each side of the sensor link.
    assert mavlink2.x25crc is mavlink2._x25crc_fast


@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
def test_the_fast_crc_is_pymavlinks_own_reference(data, seed):
    fast, slow = mavlink2.x25crc(), mavlink2._x25crc_slow()
    fast.crc = slow.crc = seed
    fast.accumulate(data)
    slow.accumulate(data)
    assert fast.crc == slow.crc


def test_a_packed_message_parses_back_with_its_crc_checked():
    sender, receiver = mavlink2.MAVLink(None, 1, 1), mavlink2.MAVLink(None)
    message = mavlink2.MAVLink_hil_sensor_message(
        123456789, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.2, 0.1, 100.0, 20.5,
        0x1FFF, 0)
    wire = bytearray(message.pack(sender))
    parsed = receiver.parse_char(bytes(wire))
    assert parsed is not None and parsed.time_usec == 123456789
    wire[-3] ^= 0x01  # a payload byte: the CRC no longer matches
    with pytest.raises(mavlink2.MAVError, match="CRC"):
        mavlink2.MAVLink(None).parse_char(bytes(wire))


def test_network_urls_are_told_from_devices_and_files():
    assert is_network_url("udpin:127.0.0.1:14560") and is_network_url("TCP:localhost:5760")
    assert not is_network_url("/dev/ttyUSB0") and not is_network_url("garbage")


def test_a_refused_tcp_link_says_so_in_the_log_not_on_stdout(capsys, caplog) -> None:
    """pymavlink prints "Connection refused sleeping" at each retry of a TCP connect; through
    open_connection that is a warning naming the link, stdout stays the process's own."""
    with socket.socket() as probe:                 # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    url = f"tcp:127.0.0.1:{port}"
    with caplog.at_level(logging.WARNING, logger="hal.mavlink"), pytest.raises(OSError):
        open_connection(url, retries=2)
    assert capsys.readouterr().out == ""
    assert any(r.getMessage().startswith(f"MAVLink link {url}: ") and "refused" in
               r.getMessage() for r in caplog.records), caplog.records


def test_mavlink_2_is_chosen_whichever_hal_module_a_process_imports_first():
    """dronecan imports pymavlink too (hal's codec imports dronecan): a process that imports the
    vehicle description first, with no MAVLINK20 in its environment, still gets MAVLink 2."""
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    result = subprocess.run(
        [sys.executable, "-c", "import hal.vehicle\nfrom pymavlink import mavutil\n"
         "print(mavutil.mavlink.WIRE_PROTOCOL_VERSION)"],
        capture_output=True, text=True, timeout=120, env=env, check=True)
    assert result.stdout.split() == ["2.0"]
