"""What ``python -m mission monitor`` shows: one status line from the vehicle's latest messages.

Imports ``hal`` only. The line: mode, armed, the distance to the waypoint and the cross-track
error (NAV_CONTROLLER_OUTPUT), then one column per thruster of the vehicle, ``N:RPMrpm/CURRENTA``
from ESC_TELEMETRY_1_TO_4 … 9_TO_12. How many thrusters the vehicle has comes from its
SERVO_OUTPUT_RAW, where a channel without a thruster reads 0 µs (as ArduSub sends it); until one
came, the ESC slots that report a voltage are shown.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hal.mavlink import mavutil

ESC_BLOCKS = ("ESC_TELEMETRY_1_TO_4", "ESC_TELEMETRY_5_TO_8", "ESC_TELEMETRY_9_TO_12")
"""The ESC telemetry messages, four thrusters each, in thruster order."""
SERVO_CHANNELS = 16
"""SERVO_OUTPUT_RAW's channels (servo1_raw … servo16_raw)."""


def thruster_count(latest: Mapping[str, Any]) -> int:
    """The vehicle's thrusters: the SERVO_OUTPUT_RAW channels with an output (the last one not
    0 µs), else the ESC telemetry slots with a voltage; 0 when neither has come."""
    servo = latest.get("SERVO_OUTPUT_RAW")
    if servo is not None:
        used = [n for n in range(1, SERVO_CHANNELS + 1) if getattr(servo, f"servo{n}_raw", 0)]
        return max(used, default=0)
    slots = [4 * block + k + 1 for block, kind in enumerate(ESC_BLOCKS) if kind in latest
             for k, volts in enumerate(latest[kind].voltage) if volts]
    return max(slots, default=0)


def thruster_columns(latest: Mapping[str, Any]) -> list[str]:
    """One ``N:RPMrpm/CURRENTA`` per thruster (rpm, A), ``N:–`` where its ESC block has not come."""
    columns = []
    for number in range(1, thruster_count(latest) + 1):
        block = latest.get(ESC_BLOCKS[(number - 1) // 4]) if number <= 4 * len(ESC_BLOCKS) \
            else None
        if block is None:
            columns.append(f"{number}:–")
            continue
        slot = (number - 1) % 4
        columns.append(f"{number}:{block.rpm[slot]}rpm/{block.current[slot] / 100:.1f}A")
    return columns


def status_line(latest: Mapping[str, Any], heartbeat: Any | None) -> str:
    """The monitor's line from the latest message of each kind (``latest``, by type name) and
    the vehicle's last HEARTBEAT (None before it came)."""
    mode = mavutil.mode_string_v10(heartbeat) if heartbeat is not None else "?"
    armed = "ARMED" if heartbeat is not None and heartbeat.base_mode & 128 else "disarmed"
    nav = latest.get("NAV_CONTROLLER_OUTPUT")
    nav_text = f" dist {nav.wp_dist} m xtrack {nav.xtrack_error:.2f} m" if nav else ""
    thrusters = " ".join(thruster_columns(latest)) or "–"
    return f"{mode} {armed}{nav_text} | {thrusters}"
