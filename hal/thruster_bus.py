"""The autopilot's one contract with its thrusters: commands out, telemetry in, bus health.

Imports third-party packages only, nothing of ours except ``hal`` itself.

:class:`Thrusters` is the seam the vehicle loop talks to; :class:`ThrusterBus` implements it on
a CAN bus: it opens the bus a spec string names and puts the ESC command sender, the telemetry
receiver and (optionally) a CAN log behind one object, so the autopilot never knows which bus it
is on. Tests may put any other implementation behind the seam. Vectors and tuples "in thruster
order" are ordered like ``vehicle.thrusters``; ESC indices and node ids are the wiring::

    with ThrusterBus(load_vehicle("ukwial"), "auto", clock=loop_clock) as thrusters:
        thrusters.send_thrusts(f_n, armed=armed)         # once per control loop (N per thruster)
        thrusters.sent_commands()                        # what that RawCommand said, thruster order
        thrusters.publish_node_status(loop_clock.now_s())  # the autopilot node's 1 Hz NodeStatus
        thrusters.poll()                                 # or reader_thread=True
        statuses = thrusters.thruster_statuses()         # EscSample | None per thruster
        thrusters.new_node_conflicts()                   # node ids two nodes send with, once
        thrusters.counters(), thrusters.health()
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

from hal.can_bus import BusHealth, CanLink
from hal.can_log import CanLog, attach_log
from hal.dronecan_codec import DEFAULT_AUTOPILOT_NODE_ID, Health, NodeMode
from hal.esc_command import EscCommandSender
from hal.esc_telemetry import EscSample, EscTelemetry, NodeSample, TelemetryCounters
from hal.timing import Clock
from hal.vehicle import VehicleDescription


class Thrusters(Protocol):
    """What the vehicle loop needs of its thrusters (times are seconds on the loop's clock)."""

    def send_thrusts(self, thrusts_n: Sequence[float], *, armed: bool) -> bool:
        """This loop's command for thrusts (N, thruster order); neutral when not ``armed``.
        True if it went out."""
        ...

    def send_commands(self, commands: Sequence[int], *, armed: bool) -> bool:
        """Raw ESC commands (−8191…8191, thruster order; e.g. a motor test)."""
        ...

    def send_neutral(self) -> bool:
        """Every motor stopped (command 0)."""
        ...

    def sent_commands(self) -> tuple[int, ...]:
        """The ESC commands of the last RawCommand sent (−8191…8191, thruster order; 0 before
        the first): what the thrusters were told, whichever call sent it."""
        ...

    def publish_node_status(self, now_s: float, *, health: Health = Health.OK,
                            mode: NodeMode = NodeMode.OPERATIONAL) -> bool:
        """The autopilot node's own status, if due at ``now_s``; True if one was sent."""
        ...

    def poll(self, max_frames: int = 256, timeout_s: float = 0.0) -> int:
        """Read waiting telemetry (bounded); how many frames were read."""
        ...

    def thruster_statuses(self) -> tuple[EscSample | None, ...]:
        """Latest ESC Status of each thruster (thruster order; None before the first)."""
        ...

    def thruster_node_statuses(self) -> tuple[NodeSample | None, ...]:
        """Latest NodeStatus of each thruster's ESC node (thruster order)."""
        ...

    def status(self, esc_index: int) -> EscSample | None:
        """Latest Status of ESC ``esc_index`` (None before the first)."""
        ...

    def new_node_conflicts(self) -> tuple[int, ...]:
        """Node ids found sending from two nodes on the bus since the last call (each once)."""
        ...

    def node_status(self, node_id: int) -> NodeSample | None:
        """Latest NodeStatus of node ``node_id`` (None before the first)."""
        ...

    def counters(self) -> TelemetryCounters:
        """Telemetry and send counters."""
        ...

    def health(self) -> BusHealth:
        """Bus counters and state."""
        ...

    def close(self) -> None:
        """Stop reading, release the bus."""
        ...


class ThrusterBus:
    """:class:`Thrusters` on a CAN bus: ESC commands, ESC telemetry and bus health of one
    vehicle."""

    def __init__(self, vehicle: VehicleDescription, spec: str | None = "auto", *,
                 clock: Clock, node_id: int = DEFAULT_AUTOPILOT_NODE_ID,
                 reader_thread: bool = False, log_path: str | Path | None = None,
                 link: CanLink | None = None) -> None:
        """``vehicle``: the frame (thruster order, ESC indices, node ids); ``spec``: the bus
        (see :mod:`hal.can_bus`), or an open ``link`` instead; ``clock``: the loop's clock, it
        stamps every telemetry sample (required: in lockstep it is the simulated time);
        ``node_id``: the autopilot's node id; ``reader_thread``: read telemetry in a thread
        rather than by :meth:`poll`; ``log_path``: a CAN log of every frame (.asc/.blf/.log/.trc).
        """
        self.vehicle = vehicle
        self.link = link if link is not None else CanLink(spec)
        self.log: CanLog | None = attach_log(self.link, log_path) if log_path else None
        self.commands = EscCommandSender(self.link, vehicle, node_id=node_id)
        self.telemetry = EscTelemetry(self.link, vehicle, clock=clock, own_node_id=node_id)
        if reader_thread:
            self.telemetry.start()

    def send_thrusts(self, thrusts_n: Sequence[float], *, armed: bool) -> bool:
        """This loop's RawCommand for thrusts (N, thruster order); neutral when disarmed.
        True if it went out (see :meth:`EscCommandSender.send_thrusts`)."""
        return self.commands.send_thrusts(thrusts_n, armed=armed)

    def send_commands(self, commands: Sequence[int], *, armed: bool) -> bool:
        """A RawCommand of raw entries (−8191…8191, thruster order); neutral when disarmed."""
        return self.commands.send_commands(commands, armed=armed)

    def send_neutral(self) -> bool:
        """A RawCommand with every entry 0."""
        return self.commands.send_neutral()

    def sent_commands(self) -> tuple[int, ...]:
        """The last RawCommand's entry of each thruster (thruster order)."""
        last = self.commands.last_commands
        return tuple(last[t.esc_index] for t in self.vehicle.thrusters)

    def publish_node_status(self, now_s: float, *, health: Health = Health.OK,
                            mode: NodeMode = NodeMode.OPERATIONAL) -> bool:
        """The autopilot node's NodeStatus, if due at ``now_s`` (1 Hz)."""
        return self.commands.publish_node_status(now_s, health=health, mode=mode)

    def poll(self, max_frames: int = 256, timeout_s: float = 0.0) -> int:
        """Read waiting telemetry frames (bounded; see :meth:`EscTelemetry.poll`)."""
        return self.telemetry.poll(max_frames, timeout_s)

    def thruster_statuses(self) -> tuple[EscSample | None, ...]:
        """Latest Status of each thruster's ESC with its receive time, in thruster order."""
        return self.telemetry.thruster_statuses()

    def thruster_node_statuses(self) -> tuple[NodeSample | None, ...]:
        """Latest NodeStatus of each thruster's ESC node, in thruster order."""
        return self.telemetry.thruster_node_statuses()

    def status(self, esc_index: int) -> EscSample | None:
        """Latest Status of ESC ``esc_index`` with its receive time (None before the first)."""
        return self.telemetry.status(esc_index)

    def node_status(self, node_id: int) -> NodeSample | None:
        """Latest NodeStatus of node ``node_id``."""
        return self.telemetry.node_status(node_id)

    def new_node_conflicts(self) -> tuple[int, ...]:
        """Node ids found sending from two nodes since the last call (see
        :meth:`EscTelemetry.new_node_conflicts`)."""
        return self.telemetry.new_node_conflicts()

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
