"""The autopilot's one contract with its thrusters: commands out, telemetry in, bus health.

Imports third-party packages only, nothing of ours except ``hal`` itself.

:class:`ThrusterBus` opens the bus a spec string names and puts the ESC command sender, the
telemetry receiver and (optionally) a CAN log behind one object, so the autopilot never knows
which bus it is on::

    with ThrusterBus(load_vehicle("ukwial"), "auto", clock=loop_clock) as thrusters:
        thrusters.send_thrusts(f_n, armed=armed)       # once per control loop (N per thruster)
        thrusters.publish_node_status(loop_clock())    # the autopilot node's 1 Hz NodeStatus
        thrusters.poll()                               # or reader_thread=True
        sample = thrusters.status(esc_index)           # EscSample: status, node_id, received_s
        thrusters.counters(), thrusters.health()
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hal.can_bus import BusHealth, CanLink
from hal.can_log import CanLog, attach_log
from hal.dronecan_codec import DEFAULT_AUTOPILOT_NODE_ID, HEALTH_OK, MODE_OPERATIONAL
from hal.esc_command import EscCommandSender
from hal.esc_telemetry import EscSample, EscTelemetry, NodeSample, TelemetryCounters


class ThrusterBus:
    """ESC commands, ESC telemetry and bus health of one vehicle on one bus."""

    def __init__(self, vehicle: Any, spec: str | None = "auto", *,
                 node_id: int = DEFAULT_AUTOPILOT_NODE_ID,
                 clock: Callable[[], float] = time.monotonic, reader_thread: bool = False,
                 log_path: str | Path | None = None, link: CanLink | None = None) -> None:
        """``vehicle``: a :class:`hal.vehicle.VehicleDescription`; ``spec``: the bus (see
        :mod:`hal.can_bus`), or an open ``link`` instead; ``node_id``: the autopilot's node id;
        ``clock``: seconds, stamps telemetry; ``reader_thread``: read telemetry in a thread
        rather than by :meth:`poll`; ``log_path``: a CAN log of every frame (.asc/.blf/.log/.trc).
        """
        self.link = link if link is not None else CanLink(spec)
        self.log: CanLog | None = attach_log(self.link, log_path) if log_path else None
        self.commands = EscCommandSender(self.link, vehicle, node_id=node_id)
        self.telemetry = EscTelemetry(self.link, vehicle, clock=clock, own_node_id=node_id)
        if reader_thread:
            self.telemetry.start()

    def send_thrusts(self, thrusts_n: Sequence[float], *, armed: bool) -> bool:
        """This loop's RawCommand for thrusts (N, ordered like the thrusters); neutral when
        disarmed. True if it went out (see :meth:`EscCommandSender.send_thrusts`)."""
        return self.commands.send_thrusts(thrusts_n, armed=armed)

    def send_neutral(self) -> bool:
        """A RawCommand with every entry 0."""
        return self.commands.send_neutral()

    def publish_node_status(self, now_s: float, *, health: int = HEALTH_OK,
                            mode: int = MODE_OPERATIONAL) -> bool:
        """The autopilot node's NodeStatus, if due at ``now_s`` (1 Hz)."""
        return self.commands.publish_node_status(now_s, health=health, mode=mode)

    def poll(self, max_frames: int = 256, timeout_s: float = 0.0) -> int:
        """Read waiting telemetry frames (bounded; see :meth:`EscTelemetry.poll`)."""
        return self.telemetry.poll(max_frames, timeout_s)

    def status(self, esc_index: int) -> EscSample | None:
        """Latest Status of ESC ``esc_index`` with its receive time (None before the first)."""
        return self.telemetry.status(esc_index)

    def statuses(self) -> dict[int, EscSample]:
        """Latest Status of every ESC heard from, by ESC index."""
        return self.telemetry.statuses()

    def node_status(self, node_id: int) -> NodeSample | None:
        """Latest NodeStatus of node ``node_id``."""
        return self.telemetry.node_status(node_id)

    def counters(self) -> TelemetryCounters:
        """Telemetry and send counters (unknown nodes, malformed, CRC, send failures, …)."""
        return self.telemetry.counters()

    def health(self) -> BusHealth:
        """Bus counters and state (frames, failures, error frames, bus-off, reopens)."""
        return self.link.health()

    def close(self) -> None:
        """Stop the reader thread, close the log and the bus."""
        self.telemetry.stop()
        if self.log is not None:
            self.log.close()
        self.link.close()

    def __enter__(self) -> ThrusterBus:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
