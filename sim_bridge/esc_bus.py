"""Glue between the simulated thrusters and the CAN bus: one HAL ESC node per thruster.

Imports ``hal.esc_node`` (the ESC node side), ``hal.dronecan_codec`` (health codes) and
``sim_bridge.simulator``; never ``autopilot``. Node ids and ESC indices come from the vehicle
description, through ``EscNodeHost.from_vehicle``.

Each frame the owner calls :meth:`EscBus.publish` (the fault switches into the nodes; each node
builds its thruster's telemetry itself when its Status is due, through its ``telemetry_source``)
and reads :meth:`EscBus.commands` (what the nodes hold: the last RawCommand
entry, or 0 once it is older than the ESC timeout). How each fault shows on the bus:
``esc_offline`` → node offline (no frames, commands ignored); ``telemetry_lost`` → no Status,
NodeStatus goes on; ``dead`` and ``stalled`` → NodeStatus health WARNING (the ESC sees its motor
desynchronise); everything else shows only in the Status values (``sim_bridge.thrusters``).

A NodeStatus with one of the nodes' ids that these nodes did not send (another node on the bus
has the id: a second simulator on the same bus) is said once per node id, as a warning of the
``sim_bridge`` logger (stderr).
"""

from __future__ import annotations

import functools
import logging

from hal.can_bus import CanLink
from hal.dronecan_codec import Health
from hal.esc_node import DEFAULT_COMMAND_TIMEOUT_S, DEFAULT_STATUS_RATE_HZ, EscNodeHost
from hal.node_conflict import FOREIGN_NODE_TEXT
from sim_bridge.faults import FaultMode
from sim_bridge.simulator import Simulator

log = logging.getLogger("sim_bridge")


def _say_foreign_node(node_id: int) -> None:
    """Warn (stderr) that another node on the bus sends with our node id ``node_id``."""
    log.warning("%s (a second simulator on the same bus?)",
                FOREIGN_NODE_TEXT.format(node_id=node_id))


class EscBus:
    """The simulator's ESC nodes on ``link``, ordered like the vehicle's thrusters."""

    def __init__(self, sim: Simulator, link: CanLink, *,
                 timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S,
                 status_rate_hz: float = DEFAULT_STATUS_RATE_HZ) -> None:
        self.sim = sim
        self.link = link
        self.host = EscNodeHost.from_vehicle(sim.vehicle, link, timeout_s=timeout_s,
                                             status_rate_hz=status_rate_hz,
                                             on_foreign_node=_say_foreign_node)
        self.nodes = [self.host.esc(t.esc_index) for t in sim.vehicle.thrusters]
        for i, node in enumerate(self.nodes):
            node.telemetry_source = functools.partial(sim.telemetry, i)
        self._published: tuple[FaultMode, ...] = ()
        self.publish()

    def publish(self) -> None:
        """Put each thruster's fault switches into its node, when the modes have changed since
        the last call (a fault comes seldom; this is called every frame)."""
        modes = tuple(self.sim.modes)
        if modes == self._published:
            return
        self._published = modes
        for node, mode in zip(self.nodes, modes, strict=True):
            node.online = mode is not FaultMode.ESC_OFFLINE
            node.telemetry_enabled = mode is not FaultMode.TELEMETRY_LOST
            node.health = (Health.WARNING if mode in (FaultMode.DEAD, FaultMode.STALLED)
                           else Health.OK)

    def commands(self) -> list[int]:
        """The command each node holds now (0 if timed out), ordered like the thrusters."""
        return [node.command for node in self.nodes]

    @property
    def commands_received(self) -> int:
        """RawCommand transfers received so far (compare for :meth:`wait_for_command`)."""
        return self.host.raw_commands_received

    def service(self, now_s: float) -> None:
        """Lockstep: take the frames waiting, apply timeouts, send telemetry due at ``now_s``."""
        self.host.service(now_s)

    def wait_for_command(self, after_count: int, timeout_s: float) -> bool:
        """Wait (wall clock, at most ``timeout_s``) for RawCommand number ``after_count`` + 1."""
        return self.host.wait_for_command(after_count, timeout_s)

    def start_real_time(self) -> None:
        """Run the nodes on the wall clock in the HAL's thread."""
        self.host.start()

    def stop(self) -> None:
        """Stop the real-time thread, if running."""
        self.host.stop()
