"""DroneCAN node-ID conflicts: two nodes on one bus sending with one node ID.

Imports nothing of ours but ``hal`` itself. Two small pure classes, one for each end of the bus:

- :class:`NodeConflictDetector` (a receiver: the autopilot's ESC telemetry): fed the
  ``uavcan.protocol.NodeStatus`` of each node as it arrives (node id, uptime, transfer id, time),
  it tells when one node id's NodeStatus comes from two sources. One node's NodeStatus is one
  sequence: its uptime counts up with the time, its transfer id steps by one (mod 32, more when a
  frame was lost). Two sources interleave two such sequences, so a message either goes back in
  uptime (the younger after the older), jumps ahead in uptime (the older after the younger), or
  repeats or steps back in transfer id (two sources of about one age). Each message is judged
  against the one before it from the same node id:

  * **restart**: the uptime went back by more than :data:`UPTIME_BACK_S`;
  * **out of sequence**: the transfer id is not 1…16 ahead (mod 32) of the one before (a lost
    frame skips it forward, never back or not at all), or the uptime is more than
    :data:`UPTIME_AHEAD_S` further ahead than the time that passed.

  A conflict is :data:`CONFLICT_MESSAGES` such messages within :data:`CONFLICT_WINDOW_S`, at
  least one of them out of sequence. A node that restarts (uptime back to 0, transfer ids from
  0) makes one restart and then a clean sequence again: not a conflict, however often it
  restarts, and it is not reported here (the thruster monitor sees a rebooting ESC by its
  telemetry). Two sources at DroneCAN's 1 Hz NodeStatus are found on the first or second message
  of the second source, within about a second. A conflict is reported once (:meth:`feed` is True
  that one time) and held while the suspect messages go on; after :data:`CONFLICT_CLEAR_S`
  without one it is over (the second source has gone) and a new one would be reported again.

- :class:`ForeignFrameWatch` (a sender: the simulated ESC nodes): it keeps each NodeStatus frame
  it sends for :data:`LOOPBACK_S`, and a NodeStatus with one of its node ids that arrives is its
  own if it equals a kept frame, which it then takes off (a bus that loops our frames back,
  python-can's own ``udp_multicast`` with ``leave_host=true``, brings each back once); any
  other is another node's, said once per node id. Most buses loop nothing back to the sender
  (``socketcan``, ``virtual``, and the default host-local ``udp_multicast``,
  :mod:`hal.host_local_multicast`), and there every NodeStatus with our id is another node's,
  but for one that equals a frame we sent less than :data:`LOOPBACK_S` before: a second node
  with our id goes through the same uptimes and transfer ids, so its frames equal ours sent as
  long before as it started after us. So a node started within :data:`LOOPBACK_S` of us is
  not found here (on a looping bus it is: our loopback and its copy both arrive); the
  receiver's :class:`NodeConflictDetector` sees its transfer ids repeat.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import can

from hal.dronecan_codec import NODE_STATUS_ID, source_node_id

UPTIME_BACK_S = 1.0
"""An uptime more than this (s) below the one before is a restart (DroneCAN's uptime is whole
seconds: one source never goes back)."""
UPTIME_AHEAD_S = 2.0
"""An uptime more than this (s) further ahead than the receive times are apart is out of
sequence (whole-second uptimes and receive jitter stay within it)."""
TRANSFER_ID_AHEAD_MAX = 16
"""The most a transfer id may step ahead (mod 32) and still be in sequence: up to 15 NodeStatus
lost in a row; a step of 17…31 is a step back."""
CONFLICT_MESSAGES = 2
"""Suspect messages (restart or out of sequence) within :data:`CONFLICT_WINDOW_S` that make a
conflict, at least one of them out of sequence."""
CONFLICT_WINDOW_S = 10.0
"""The window (s) in which :data:`CONFLICT_MESSAGES` suspect messages make a conflict."""
CONFLICT_CLEAR_S = 30.0
"""A conflict is over after this long (s) without a suspect message from its node id."""

FOREIGN_NODE_TEXT = "CAN node {node_id}: another node on the bus sends with this node's ID"
"""What a sender says when :meth:`ForeignFrameWatch.check` finds its node id ``node_id``
used by another node."""

_TRANSFER_ID_MODULO = 32
LOOPBACK_S = 0.25
"""How long (s, the sender's clock) a NodeStatus frame of ours is kept for its loopback: a bus
that loops our frames back does so within a step of our clock. (Longer would hide a second
node started that much after us on a bus that loops nothing back; a loopback read later than
this by a starved process is taken for another node's.)"""


@dataclass
class _NodeTrack:
    """What the detector keeps of one node id."""

    uptime_s: int
    transfer_id: int
    time_s: float
    suspects: deque[tuple[float, bool]] = field(default_factory=deque)
    """(time s, out of sequence) of the suspect messages within the window."""
    in_conflict: bool = False
    last_suspect_s: float = float("-inf")


class NodeConflictDetector:
    """Finds node ids whose NodeStatus comes from two sources (see the module docstring).

    Pure: no clock, no bus; times are the caller's (s, any clock that does not go back).
    """

    def __init__(self) -> None:
        self._nodes: dict[int, _NodeTrack] = {}

    def feed(self, node_id: int, uptime_s: int, transfer_id: int, time_s: float) -> bool:
        """One NodeStatus of ``node_id`` (``uptime_s`` its uptime field, s; ``transfer_id``
        0…31) received at ``time_s`` (s); True when it makes a new conflict of this node id
        (once, until the conflict is over)."""
        track = self._nodes.get(node_id)
        if track is None:
            self._nodes[node_id] = _NodeTrack(uptime_s, transfer_id, time_s)
            return False
        elapsed_s = time_s - track.time_s
        restart = uptime_s < track.uptime_s - UPTIME_BACK_S
        step = (transfer_id - track.transfer_id) % _TRANSFER_ID_MODULO
        out_of_sequence = not restart and (
            not 1 <= step <= TRANSFER_ID_AHEAD_MAX
            or uptime_s - track.uptime_s > elapsed_s + UPTIME_AHEAD_S)
        track.uptime_s, track.transfer_id, track.time_s = uptime_s, transfer_id, time_s
        suspects = track.suspects
        while suspects and suspects[0][0] < time_s - CONFLICT_WINDOW_S:
            suspects.popleft()
        if track.in_conflict and time_s - track.last_suspect_s > CONFLICT_CLEAR_S:
            track.in_conflict = False
        if not (restart or out_of_sequence):
            return False
        suspects.append((time_s, out_of_sequence))
        track.last_suspect_s = time_s
        if track.in_conflict or len(suspects) < CONFLICT_MESSAGES \
                or not any(out for _, out in suspects):
            return False
        track.in_conflict = True
        return True

    def conflicting(self) -> tuple[int, ...]:
        """The node ids in conflict now (sorted): found, and not over yet."""
        return tuple(sorted(n for n, t in self._nodes.items() if t.in_conflict))


class ForeignFrameWatch:
    """A sender's watch for its own node ids on frames it did not send (see the module
    docstring): :meth:`sent` each NodeStatus frame that goes out, :meth:`check` each frame that
    comes in."""

    def __init__(self, node_ids: Iterable[int]) -> None:
        """``node_ids``: the node ids this sender sends with."""
        self._sent: dict[int, deque[tuple[float, bytes]]] = {n: deque() for n in node_ids}
        self._said: set[int] = set()

    def sent(self, frames: Sequence[can.Message], time_s: float) -> None:
        """Frames this sender put on the bus at ``time_s`` (s, its clock); only its NodeStatus
        frames are kept, for :data:`LOOPBACK_S`."""
        for msg in frames:
            kept = self._sent.get(source_node_id(msg))
            if kept is not None and _is_node_status(msg):
                _forget_before(kept, time_s - LOOPBACK_S)
                kept.append((time_s, _key(msg)))

    def check(self, msg: can.Message, time_s: float) -> int | None:
        """A frame received at ``time_s`` (s, the clock of :meth:`sent`): its node id if it is a
        NodeStatus with one of our node ids that is not one of our kept frames (a match is
        ours, looped back, and is taken off), the first time for that node id; else None."""
        node = source_node_id(msg)
        kept = self._sent.get(node)
        if kept is None or not _is_node_status(msg):
            return None
        _forget_before(kept, time_s - LOOPBACK_S)
        key = _key(msg)
        for entry in kept:
            if entry[1] == key:
                kept.remove(entry)
                return None
        if node in self._said:
            return None
        self._said.add(node)
        return node


def _forget_before(kept: deque[tuple[float, bytes]], time_s: float) -> None:
    while kept and kept[0][0] < time_s:
        kept.popleft()


def _is_node_status(msg: can.Message) -> bool:
    return bool(msg.is_extended_id) and (msg.arbitration_id >> 8) & 0xFFFF == NODE_STATUS_ID \
        and not msg.arbitration_id & 0x80


def _key(msg: can.Message) -> bytes:
    return msg.arbitration_id.to_bytes(4, "big") + bytes(msg.data)
