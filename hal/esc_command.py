"""Autopilot side of the thruster bus: thrust demands (N) → one DroneCAN RawCommand per loop.

Imports third-party packages only, nothing of ours except ``hal`` itself.

Every control loop the autopilot calls :meth:`EscCommandSender.send_thrusts` once: the thrust of
each thruster goes through that thruster's curve in the vehicle description
(``Thruster.command_for_thrust``: thrust ∝ n|n|, command ∝ n) to its RawCommand entry at its ESC
index, and one RawCommand broadcast carries all entries. Disarmed, every entry is neutral (0).
Entries for ESC indices no thruster uses are 0. The autopilot's node also owes the bus its
``NodeStatus`` once a second (every DroneCAN node does):
:meth:`EscCommandSender.publish_node_status` sends it when due on the caller's clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from hal.can_bus import CanLink
from hal.dronecan_codec import (
    DEFAULT_AUTOPILOT_NODE_ID,
    RAW_COMMAND_MAX,
    Encoder,
    Health,
    NodeMode,
    NodeStatus,
)
from hal.timing import Periodic
from hal.vehicle import VehicleDescription

NODE_STATUS_PERIOD_S = 1.0
"""Period (s) of the autopilot node's NodeStatus."""


class EscCommandError(ValueError):
    """A thrust or command vector does not fit the vehicle (wrong length, not finite, range)."""


class EscCommandSender:
    """Sends one RawCommand broadcast per call for all ESC indices of a vehicle's thrusters.

    ``thrusts_n`` and ``commands`` are ordered like ``vehicle.thrusters``. The send is bounded
    by the link's ``send_timeout_s`` per frame (see :mod:`hal.can_bus`); a failed send is
    counted, never raised.
    """

    def __init__(self, link: CanLink, vehicle: VehicleDescription, *,
                 node_id: int = DEFAULT_AUTOPILOT_NODE_ID) -> None:
        """``link``: the bus; ``vehicle``: the frame (thruster order, curves, ESC indices);
        ``node_id``: the autopilot's DroneCAN node id (default 10, as ArduPilot's)."""
        self.link = link
        self.thrusters = tuple(vehicle.thrusters)
        self.encoder = Encoder(node_id)
        self.width = max(t.esc_index for t in self.thrusters) + 1
        self.last_commands: tuple[int, ...] = (0,) * self.width
        self.transfers_sent = 0
        self.send_failures = 0
        self._started_s: float | None = None
        self._node_status_tick = Periodic(1.0 / NODE_STATUS_PERIOD_S)

    @property
    def node_id(self) -> int:
        """The autopilot's node id, the source of every RawCommand."""
        return self.encoder.node_id

    def _check_length(self, values: Sequence[float], what: str) -> None:
        if len(values) != len(self.thrusters):
            raise EscCommandError(f"{what}: expected {len(self.thrusters)} values (one per "
                                  f"thruster), got {len(values)}")

    def commands_for(self, thrusts_n: Sequence[float]) -> tuple[int, ...]:
        """RawCommand entries (by ESC index) for thrusts (N) ordered like the thrusters."""
        self._check_length(thrusts_n, "thrusts_n")
        out = [0] * self.width
        for thruster, thrust in zip(self.thrusters, thrusts_n, strict=True):
            if not math.isfinite(thrust):
                raise EscCommandError(f"thrust for {thruster.name} is not finite: {thrust!r}")
            out[thruster.esc_index] = thruster.command_for_thrust(thrust)
        return tuple(out)

    def send_thrusts(self, thrusts_n: Sequence[float], *, armed: bool) -> bool:
        """Send this loop's RawCommand for thrusts (N); neutral when not ``armed``.

        Returns True if every frame went out. Raises :class:`EscCommandError` (and sends
        nothing) for a vector of the wrong length or a non-finite thrust.
        """
        commands = self.commands_for(thrusts_n)
        return self._send(commands if armed else (0,) * self.width)

    def send_commands(self, commands: Sequence[int], *, armed: bool) -> bool:
        """Send raw entries (−8191…8191, ordered like the thrusters; e.g. a motor test)."""
        self._check_length(commands, "commands")
        out = [0] * self.width
        for thruster, command in zip(self.thrusters, commands, strict=True):
            if not -RAW_COMMAND_MAX <= command <= RAW_COMMAND_MAX:
                raise EscCommandError(f"command for {thruster.name} must be in -8191..8191, "
                                      f"got {command!r}")
            out[thruster.esc_index] = int(command)
        return self._send(tuple(out) if armed else (0,) * self.width)

    def send_neutral(self) -> bool:
        """Send a RawCommand with every entry 0 (motors stopped)."""
        return self._send((0,) * self.width)

    def publish_node_status(self, now_s: float, *, health: Health = Health.OK,
                            mode: NodeMode = NodeMode.OPERATIONAL) -> bool:
        """Send the autopilot's NodeStatus if one is due at ``now_s`` (s, caller's clock; one per
        second on a grid from the first call, which also starts the uptime; see
        :class:`hal.timing.Periodic`). Returns True if one was sent."""
        if self._started_s is None:
            self._started_s = now_s
            self._node_status_tick.reset(now_s)
        if not self._node_status_tick.due(now_s):
            return False
        frames = self.encoder.node_status(NodeStatus(
            uptime_s=int(now_s - self._started_s), health=health, mode=mode))
        return self.link.send_all(frames) == len(frames)

    def _send(self, commands: tuple[int, ...]) -> bool:
        frames = self.encoder.raw_command(commands)
        self.last_commands = commands
        if self.link.send_all(frames) == len(frames):
            self.transfers_sent += 1
            return True
        self.send_failures += 1
        return False
