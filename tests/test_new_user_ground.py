"""The ground station's tlog and its joystick stand-in (issue 23), against a vehicle played by a
pymavlink connection over real UDP on 127.0.0.1; the tlog is read back by ``mavlogdump.py`` as a
user would."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from hal.mavlink import mavlink2, mavutil
from mission.tools.ground import VehicleLink
from mission.tools.runner import free_port


def test_the_tlog_holds_both_directions_and_mavlogdump_reads_it(tmp_path: Path) -> None:
    port = free_port()
    gcs = VehicleLink(f"udpin:127.0.0.1:{port}", timeout_s=3.0)
    tlog = tmp_path / "ground.tlog"
    gcs.log_to(tlog)
    vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                         source_component=1)
    try:
        vehicle.mav.heartbeat_send(mavlink2.MAV_TYPE_SUBMARINE,
                                   mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 19, 3)
        vehicle.mav.statustext_send(mavlink2.MAV_SEVERITY_INFO, b"hello from the vehicle")
        gcs.connect()
        gcs.pump(0.3)
        gcs.send_heartbeat()
    finally:
        gcs.close()
        vehicle.close()
    dump = subprocess.run([sys.executable, str(Path(sys.executable).parent / "mavlogdump.py"),
                           "--types", "HEARTBEAT,STATUSTEXT", str(tlog)],
                          capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0, dump.stderr
    lines = dump.stdout.splitlines()
    assert any("HEARTBEAT {type : 12" in line for line in lines), lines  # received: the vehicle
    assert any("HEARTBEAT {type : 6" in line for line in lines), lines  # sent: ours, a GCS
    assert any("hello from the vehicle" in line for line in lines), lines
    stamps = [msg._timestamp for msg in _read(tlog)]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 60.0


def test_neutral_sticks_go_out_as_qgroundcontrol_sends_them(tmp_path: Path) -> None:
    port = free_port()
    gcs = VehicleLink(f"udpin:127.0.0.1:{port}", timeout_s=3.0)
    vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                         source_component=1)
    try:
        vehicle.mav.heartbeat_send(mavlink2.MAV_TYPE_SUBMARINE,
                                   mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 19, 3)
        gcs.connect()
        gcs.hold_sticks_neutral()
        gcs.pump(1.0)
        sticks = []
        while (msg := vehicle.recv_match(type="MANUAL_CONTROL", blocking=True,
                                         timeout=0.5)) is not None:
            sticks.append(msg)
    finally:
        gcs.close()
        vehicle.close()
    assert len(sticks) >= 5  # at least 5 Hz while the link waits (25 Hz when messages flow)
    assert {(m.target, m.x, m.y, m.z, m.r, m.buttons) for m in sticks} == {(1, 0, 0, 500, 0, 0)}


def test_neutral_sticks_keep_the_vehicles_time_when_it_runs_faster_than_the_wall() -> None:
    """A lockstep vehicle 200 times faster than real time (its ATTITUDE's time_boot_ms one
    second further every 5 ms): sticks keep coming every second or two of the vehicle's time,
    within its FS_PILOT_TIMEOUT of 3 s, where the wall clock's 25 Hz alone left 8 s between
    two of them."""
    port = free_port()
    gcs = VehicleLink(f"udpin:127.0.0.1:{port}", timeout_s=3.0)
    vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                         source_component=1)
    heard_at_s = []  # the vehicle's time (s) at each stick it heard
    try:
        vehicle.mav.heartbeat_send(mavlink2.MAV_TYPE_SUBMARINE,
                                   mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 19, 3)
        gcs.connect()
        gcs.hold_sticks_neutral()
        for second in range(1, 41):
            vehicle.mav.attitude_send(second * 1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            gcs.pump(0.005)
            while vehicle.recv_match(type="MANUAL_CONTROL", blocking=False) is not None:
                heard_at_s.append(second)
    finally:
        gcs.close()
        vehicle.close()
    gaps = [b - a for a, b in zip([1, *heard_at_s], [*heard_at_s, 40], strict=True)]
    assert max(gaps) <= 2, heard_at_s
    assert gcs.vehicle_time_s == 40.0


def _read(path: Path) -> list[object]:
    log = mavutil.mavlink_connection(str(path))
    messages = []
    while (msg := log.recv_match()) is not None:
        messages.append(msg)
    log.close()
    return messages
