"""The answer to a command on the vehicle: done, or refused with the reason.

Imports nothing of ours. The commander's calls (arm, set_mode, load_mission, motor test, …;
``autopilot.vehicle_commands``), the modes' own (GUIDED's target, AUTO's speed) and the MAVLink
face's (set_home, set_origin, reboot) answer with it; the ground-station links
turn it into a MAV_RESULT and, for a refusal, a STATUSTEXT with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Result:
    """Accepted, or refused with the reason (a short sentence for the pilot)."""

    accepted: bool
    reason: str = ""
