"""Guest side of the SocketCAN HIL test: the autopilot's ESC end and simulated ESCs on vcan0.

Runs inside the qemu guest (see ``qemu_guest.py``), where ``vcan0`` is a real kernel CAN
interface. Two python-can SocketCAN sockets on it: one carries the autopilot's ESC command sender
and telemetry receiver, the other hosts one simulated ESC node per thruster of the frame. The
ESC side plays a plant that spins each motor at the commanded speed. For 2 s of simulated time at
the loop rate (stepped, as in lockstep, so the emulated guest's speed does not matter) the
autopilot sends thrusts and reads Status back; then it writes what each side saw as JSON
(``OUT/VEHICLE.json``) and the autopilot link's CAN log (``OUT/VEHICLE-can.log``, candump
format). Several frames run one after the other in one process (one interpreter start: under
the guest's emulation an import of the stack's libraries takes tens of seconds).

Usage: ``python vcan_esc_roundtrip.py OUT VEHICLE...``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hal.can_bus import CanLink
from hal.can_log import attach_log
from hal.esc_command import EscCommandSender
from hal.esc_node import EscNodeHost
from hal.esc_telemetry import EscTelemetry
from hal.timing import LockstepClock
from hal.vehicle import load_vehicle

LOOP_HZ = 50.0
STEPS = 100


def roundtrip(vehicle_name: str, log_path: str) -> dict[str, object]:
    """Run the round trip on ``socketcan:vcan0``; what both ends saw."""
    vehicle = load_vehicle(vehicle_name)
    thrusts_n = [(-1) ** i * 0.4 * t.max_forward_n for i, t in enumerate(vehicle.thrusters)]
    autopilot_link = CanLink("socketcan:vcan0")
    esc_link = CanLink("socketcan:vcan0")
    log = attach_log(autopilot_link, log_path)
    host = EscNodeHost.from_vehicle(vehicle, esc_link)
    sender = EscCommandSender(autopilot_link, vehicle)
    clock = LockstepClock()
    telemetry = EscTelemetry(autopilot_link, vehicle, clock=clock)
    for step in range(STEPS):
        clock.set_s(step / LOOP_HZ)
        sender.send_thrusts(thrusts_n, armed=True)
        host.service(clock.now_s())
        for thruster in vehicle.thrusters:
            esc = host.esc(thruster.esc_index)
            esc.set_telemetry(rpm=round(thruster.rpm_for_command(esc.command)), current_a=2.0,
                              voltage_v=vehicle.supply_voltage_v, temperature_k=300.0,
                              error_count=0, power_rating_pct=40)
        telemetry.poll(timeout_s=0.05)
    while telemetry.poll(timeout_s=0.2):
        pass
    log.close()
    statuses = telemetry.statuses()
    report = {
        "loops": STEPS,
        "expected_commands": list(sender.commands_for(thrusts_n)),
        "esc_commands": {t.esc_index: host.esc(t.esc_index).command for t in vehicle.thrusters},
        "commands_received": {t.esc_index: host.esc(t.esc_index).commands_received
                              for t in vehicle.thrusters},
        "reported_rpm": {i: s.status.rpm for i, s in statuses.items()},
        "status_counts": telemetry.status_counts(),
        "node_status_counts": telemetry.node_status_counts(),
        "malformed": telemetry.counters().malformed_frames,
        "crc_failures": telemetry.counters().crc_failures,
    }
    autopilot_link.close()
    esc_link.close()
    return report


def main(out: str, vehicles: list[str]) -> None:
    """One round trip per vehicle, each report and CAN log written to ``out``."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    for name in vehicles:
        report = roundtrip(name, str(folder / f"{name}-can.log"))
        (folder / f"{name}.json").write_text(json.dumps(report))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
