"""DroneCAN node-ID conflicts: two nodes on one bus sending with one node ID.

Imports nothing of ours but ``hal`` itself. Two small pure classes, one for each end of the bus:

- :class:`NodeConflictDetector` (a receiver: the autopilot's ESC telemetry): fed the
  ``uavcan.protocol.NodeStatus`` of each node as it arrives (node id, uptime, transfer id, time),
  it tells when one node id's NodeStatus comes from two sources. One node's NodeStatus is one
  sequence: its uptime counts up with the time and its transfer id steps by one (mod 32; more
  when frames were lost). A message *continues* a sequence when its transfer id is 1 to
  :data:`TRANSFER_ID_AHEAD_MAX` ahead of the sequence's last and its uptime is within
  :data:`UPTIME_TOLERANCE_S` of the last one plus the time that passed; it goes to the sequence
  it fits best, or starts a new one. Two sources are two sequences, each continued in turn, and
  their transfer ids, which count apart, step back or repeat from one message to the next at
  least every other message. A conflict is a message that does both: it continues a sequence
  other than the one continued last (interleaved), and its transfer id is not 1 to
  :data:`TRANSFER_ID_AHEAD_MAX` ahead of the node's message just before. A node that restarts
  (uptime and transfer id back to 0) starts a new sequence and never continues the old one:
  not a conflict, however often it restarts, and not reported here (the thruster monitor sees a
  rebooting ESC by its telemetry). A receiver that reads late (a starved process) may split one
  source's messages over two sequences by their receive times, but they arrive in order, each
  transfer id ahead of the one before: not a conflict either. A sequence not continued for
  :data:`SEQUENCE_GONE_S` is forgotten. A second source at DroneCAN's 1 Hz NodeStatus is found
  on its first or second message, within about a second of joining. A conflict is reported once
  (:meth:`feed` is True that one time) and held while such messages go on; after
  :data:`CONFLICT_CLEAR_S` without that it is over (the second source has gone) and a new one
  would be reported again.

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

UPTIME_TOLERANCE_S = 2.0
"""How far (s) a message's uptime may be from its sequence's last uptime plus the time passed
and still continue it: whole-second uptimes (1 s), send and receive jitter, a late read."""
TRANSFER_ID_AHEAD_MAX = 16
"""The most a transfer id may step ahead (mod 32) and still continue its sequence: up to 15
NodeStatus lost in a row; a step of 0 or of 17…31 is a repeat or a step back."""
SEQUENCE_GONE_S = 10.0
"""A sequence not continued for this long (s) is forgotten (its node restarted, or it was a
second source that has left)."""
SEQUENCES_KEPT = 4
"""The most sequences kept per node id (the newest), against a flood of stray NodeStatus."""
CONFLICT_CLEAR_S = 30.0
"""A conflict is over after this long (s) without another such message from its node id."""

FOREIGN_NODE_TEXT = "CAN node {node_id}: another node on the bus sends with this node's ID"
"""What a sender says when :meth:`ForeignFrameWatch.check` finds its node id ``node_id``
used by another node."""

_TRANSFER_ID_MODULO = 32
LOOPBACK_S = 0.25
"""How long (s, the sender's clock) a NodeStatus frame of ours is kept for its loopback: a bus
that loops our frames back does so within a step of our clock. (Longer would hide a second
node started that much after us on a bus that loops nothing back; a loopback read later than
this by a starved process is taken for another node's.)"""


def _ahead(transfer_id: int, before: int) -> bool:
    """``transfer_id`` is 1 to TRANSFER_ID_AHEAD_MAX ahead of ``before`` (mod 32)."""
    return 1 <= (transfer_id - before) % _TRANSFER_ID_MODULO <= TRANSFER_ID_AHEAD_MAX


@dataclass
class _Sequence:
    """One source's NodeStatus as last heard: uptime (s), transfer id, receive time (s)."""

    uptime_s: int
    transfer_id: int
    time_s: float

    def misfit(self, uptime_s: int, transfer_id: int, time_s: float) -> float | None:
        """How far (s) a message's uptime is from continuing this sequence; None if it does
        not continue it at all."""
        off_s = abs(uptime_s - self.uptime_s - (time_s - self.time_s))
        return off_s if _ahead(transfer_id, self.transfer_id) and off_s <= UPTIME_TOLERANCE_S \
            else None


@dataclass
class _NodeTrack:
    """What the detector keeps of one node id."""

    sequences: list[_Sequence] = field(default_factory=list)
    """Most recently continued last."""
    transfer_id: int | None = None
    """The transfer id of the node's latest message, whichever sequence it went to."""
    in_conflict: bool = False
    last_conflicting_s: float = float("-inf")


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
        track = self._nodes.setdefault(node_id, _NodeTrack())
        back = track.transfer_id is not None and not _ahead(transfer_id, track.transfer_id)
        track.transfer_id = transfer_id
        sequences = [q for q in track.sequences if time_s - q.time_s <= SEQUENCE_GONE_S]
        if track.in_conflict and time_s - track.last_conflicting_s > CONFLICT_CLEAR_S:
            track.in_conflict = False
        fits = [(off_s, i) for i, q in enumerate(sequences)
                if (off_s := q.misfit(uptime_s, transfer_id, time_s)) is not None]
        if not fits:
            sequences.append(_Sequence(uptime_s, transfer_id, time_s))
            track.sequences = sequences[-SEQUENCES_KEPT:]
            return False
        _, best = min(fits)
        latest = sequences[-1]
        sequence = sequences.pop(best)
        two_sources = sequence is not latest and back
        sequence.uptime_s, sequence.transfer_id, sequence.time_s = uptime_s, transfer_id, time_s
        sequences.append(sequence)
        track.sequences = sequences
        if not two_sources:
            return False
        track.last_conflicting_s = time_s
        if track.in_conflict:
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
