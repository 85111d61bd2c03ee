"""``python -m mission monitor`` as a new user runs it (issue 23): a vehicle of six thrusters,
played by a pymavlink connection over real UDP on 127.0.0.1, is shown with six thruster columns
(not the eight slots of two ESC_TELEMETRY messages) and no stray leading ", "."""

from __future__ import annotations

import subprocess
import sys
import time

from hal.mavlink import mavlink2, mavutil
from mission.tools.runner import free_port

THRUSTERS = 6


def _vehicle_messages() -> list[object]:
    servo = [1500 + 10 * n for n in range(THRUSTERS)] + [0] * (16 - THRUSTERS)
    rpm = [1000 + 100 * n for n in range(THRUSTERS)] + [0, 0]
    current = [150 + 10 * n for n in range(THRUSTERS)] + [0, 0]
    volts = [1600] * THRUSTERS + [0, 0]
    esc = [mavlink2.MAVLink_esc_telemetry_1_to_4_message,
           mavlink2.MAVLink_esc_telemetry_5_to_8_message]
    return [
        mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_SUBMARINE,
                                           mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 129, 2, 4, 3),
        mavlink2.MAVLink_servo_output_raw_message(0, 0, *servo),
        *[build([30] * 4, volts[4 * b:4 * b + 4], current[4 * b:4 * b + 4], [0] * 4,
                rpm[4 * b:4 * b + 4], [0] * 4) for b, build in enumerate(esc)],
    ]


def test_monitor_shows_one_column_per_thruster() -> None:
    port = free_port()
    monitor = subprocess.Popen([sys.executable, "-m", "mission", "--master",
                                f"udpin:127.0.0.1:{port}", "monitor"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                         source_component=1)
    try:
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline and monitor.poll() is None:
            for msg in _vehicle_messages():
                vehicle.mav.send(msg)
            time.sleep(0.1)
    finally:
        vehicle.close()
        monitor.terminate()
        _, shown = monitor.communicate(timeout=20)
    frames = [f.strip() for f in shown.replace("\r", "\n").splitlines() if "|" in f]
    last = frames[-1]
    assert last.startswith("mission 0/1 |"), frames
    status = "|".join(last.split("|")[2:]).strip()  # after the bar
    assert status.startswith("ALT_HOLD ARMED | "), status
    columns = status.split(" | ", 1)[1].split()
    assert columns == [f"{n + 1}:{1000 + 100 * n}rpm/{(150 + 10 * n) / 100:.1f}A"
                       for n in range(THRUSTERS)], status
    assert not any(f.startswith(", ") or "|, " in f or "| ," in f for f in frames), frames
