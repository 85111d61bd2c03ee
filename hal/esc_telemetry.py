"""Autopilot side of the thruster bus: the latest ESC Status and NodeStatus, and what went wrong.

Imports third-party packages only, nothing of ours except ``hal`` itself.

:class:`EscTelemetry` reads the bus either by a bounded :meth:`~EscTelemetry.poll` from the
control loop or from its own reader thread (:meth:`~EscTelemetry.start`); both are thread-safe.
It keeps, per ESC index, the latest ``esc.Status`` with its receive time on the caller's clock
(lockstep: simulated time), and per node the latest ``NodeStatus``; both can be read by ESC index
or node id, or for every thruster at once in the vehicle description's thruster order. Only the
nodes of the vehicle description are listened to; a frame from any other node is counted and
dropped, even if it claims a known ESC index, and so is a known node reporting an ESC index that
is not its own. Every NodeStatus also goes to a :class:`~hal.node_conflict.NodeConflictDetector`:
:meth:`~EscTelemetry.new_node_conflicts` names each node id found sending from two nodes, once.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from hal.can_bus import CanLink
from hal.dronecan_codec import (
    DEFAULT_AUTOPILOT_NODE_ID,
    ESC_STATUS_ID,
    NODE_STATUS_ID,
    Decoder,
    EscStatus,
    NodeStatus,
    Received,
    check_node_id,
)
from hal.loop_thread import LoopThread
from hal.node_conflict import NodeConflictDetector
from hal.timing import Clock
from hal.vehicle import VehicleDescription


@dataclass(frozen=True)
class EscSample:
    """The latest Status of one ESC: the values, the node that sent it, when it arrived (s)."""

    status: EscStatus
    node_id: int
    received_s: float


@dataclass(frozen=True)
class NodeSample:
    """The latest NodeStatus of one node and when it arrived (s, caller's clock)."""

    status: NodeStatus
    received_s: float


@dataclass(frozen=True)
class TelemetryCounters:
    """Counts since start. Frames are CAN frames; transfers whole DroneCAN messages.

    ``send_failures`` counts frames the link could not send (failed or timed out),
    ``error_frames`` the CAN error frames the link received (never decoded), both from
    :meth:`hal.can_bus.CanLink.health`.
    """

    frames_received: int
    status_received: int
    node_status_received: int
    unknown_node_frames: int
    wrong_esc_index: int
    malformed_frames: int
    unassemblable_transfers: int
    crc_failures: int
    unknown_data_type: int
    ignored_transfers: int
    own_frames: int
    send_failures: int
    bus_reopens: int
    error_frames: int


class EscTelemetry:
    """Latest ESC telemetry of a vehicle's thrusters from the bus (see the module docstring)."""

    def __init__(self, link: CanLink, vehicle: VehicleDescription, *, clock: Clock,
                 own_node_id: int = DEFAULT_AUTOPILOT_NODE_ID) -> None:
        """``link``: the bus; ``vehicle``: the frame (which nodes and ESC indices to listen
        to, and the thruster order); ``clock``: stamps every sample (required: the loop's clock,
        in lockstep the simulated time); ``own_node_id``: the autopilot's node id (its echoes
        are dropped)."""
        self.link = link
        self.clock = clock
        self._index_of_node = {t.node_id: t.esc_index for t in vehicle.thrusters}
        self._esc_indices = tuple(t.esc_index for t in vehicle.thrusters)
        self._node_ids = tuple(t.node_id for t in vehicle.thrusters)
        self._decoder = Decoder(wanted=(ESC_STATUS_ID, NODE_STATUS_ID),
                                own_node_ids=(check_node_id(own_node_id),),
                                known_node_ids=tuple(self._index_of_node))
        self._lock = threading.Lock()
        self._reader = threading.Lock()
        self._status: dict[int, EscSample] = {}
        self._node_status: dict[int, NodeSample] = {}
        self._status_received = 0
        self._node_status_received = 0
        self._status_counts: dict[int, int] = {}
        self._node_status_counts: dict[int, int] = {}
        self._wrong_esc_index = 0
        self._conflicts = NodeConflictDetector()
        self._new_conflicts: list[int] = []
        self._reader_thread = LoopThread("esc-telemetry", lambda: self.poll(timeout_s=0.05))

    def poll(self, max_frames: int = 256, timeout_s: float = 0.0) -> int:
        """Process the frames waiting, at most ``max_frames``; returns how many it read.

        Waits at most ``timeout_s`` for the first frame and never for later ones, so a call
        takes about ``timeout_s`` plus ``max_frames`` decodes (≈0.1 ms each) at worst. One
        reader at a time: while another (e.g. the reader thread) is reading, returns 0 at once.
        """
        if not self._reader.acquire(blocking=False):
            return 0
        count = 0
        wait_s = timeout_s
        try:
            while count < max_frames:
                msg = self.link.recv(wait_s)
                if msg is None:
                    break
                wait_s = 0.0
                count += 1
                now_s = self.clock.now_s()
                with self._lock:
                    self._take(self._decoder.feed(msg), now_s)
        finally:
            self._reader.release()
        return count

    def _take(self, received: Received | None, now_s: float) -> None:
        if received is None:
            return
        node = received.source_node_id
        if received.data_type_id == NODE_STATUS_ID:
            if self._conflicts.feed(node, received.value.uptime_s, received.transfer_id, now_s):
                self._new_conflicts.append(node)
            self._node_status[node] = NodeSample(received.value, now_s)
            self._node_status_received += 1
            self._node_status_counts[node] = self._node_status_counts.get(node, 0) + 1
            return
        status: EscStatus = received.value
        if status.esc_index != self._index_of_node[node]:
            self._wrong_esc_index += 1
            return
        self._status[status.esc_index] = EscSample(status, node, now_s)
        self._status_received += 1
        self._status_counts[status.esc_index] = self._status_counts.get(status.esc_index, 0) + 1

    def status(self, esc_index: int) -> EscSample | None:
        """Latest Status of ESC ``esc_index`` (None if none has arrived)."""
        with self._lock:
            return self._status.get(esc_index)

    def statuses(self) -> dict[int, EscSample]:
        """Latest Status of every ESC heard from, by ESC index (a copy)."""
        with self._lock:
            return dict(self._status)

    def node_status(self, node_id: int) -> NodeSample | None:
        """Latest NodeStatus of node ``node_id`` (None if none has arrived)."""
        with self._lock:
            return self._node_status.get(node_id)

    def thruster_statuses(self) -> tuple[EscSample | None, ...]:
        """Latest Status of each thruster's ESC, in thruster order (None: none yet); one
        consistent snapshot."""
        with self._lock:
            return tuple(self._status.get(i) for i in self._esc_indices)

    def thruster_node_statuses(self) -> tuple[NodeSample | None, ...]:
        """Latest NodeStatus of each thruster's ESC node, in thruster order (None: none yet)."""
        with self._lock:
            return tuple(self._node_status.get(n) for n in self._node_ids)

    def new_node_conflicts(self) -> tuple[int, ...]:
        """Node ids found sending from two nodes since the last call (each conflict once; see
        :mod:`hal.node_conflict`)."""
        with self._lock:
            found, self._new_conflicts = tuple(self._new_conflicts), []
            return found

    def status_counts(self) -> dict[int, int]:
        """How many Status messages were accepted per ESC index (e.g. to judge a rate)."""
        with self._lock:
            return dict(self._status_counts)

    def node_status_counts(self) -> dict[int, int]:
        """How many NodeStatus messages were accepted per node id."""
        with self._lock:
            return dict(self._node_status_counts)

    def counters(self) -> TelemetryCounters:
        """A snapshot of the counters."""
        health = self.link.health()
        with self._lock:
            c = self._decoder.counters
            return TelemetryCounters(
                frames_received=c.frames, status_received=self._status_received,
                node_status_received=self._node_status_received,
                unknown_node_frames=c.unknown_node_frames, wrong_esc_index=self._wrong_esc_index,
                malformed_frames=c.malformed_frames,
                unassemblable_transfers=c.unassemblable_transfers, crc_failures=c.crc_failures,
                unknown_data_type=c.unknown_data_type, ignored_transfers=c.ignored_transfers,
                own_frames=c.own_frames, send_failures=health.send_failures + health.send_timeouts,
                bus_reopens=health.reopens, error_frames=health.error_frames)

    def start(self) -> None:
        """Read the bus in a daemon thread until :meth:`stop` (instead of calling :meth:`poll`)."""
        self._reader_thread.start()

    def stop(self) -> None:
        """Stop the reader thread (returns once it has ended, within about 50 ms)."""
        self._reader_thread.stop()
