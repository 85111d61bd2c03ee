"""Node-ID conflicts (hal.node_conflict): the detector on made-up NodeStatus sequences, the
foreign-frame watch on real frames."""

from __future__ import annotations

import random
from collections.abc import Iterable

import pytest

from hal.dronecan_codec import Encoder, EscStatus, NodeStatus
from hal.node_conflict import (
    CONFLICT_CLEAR_S,
    LOOPBACK_S,
    ForeignFrameWatch,
    NodeConflictDetector,
)


class Source:
    """One node's NodeStatus sequence at 1 Hz: uptime from ``started_s``, transfer ids from
    ``first_transfer_id``."""

    def __init__(self, started_s: float, first_transfer_id: int = 0) -> None:
        self.started_s = started_s
        self.transfer_id = first_transfer_id

    def at(self, t_s: float) -> tuple[int, int, float]:
        """(uptime s, transfer id, time s) of the message sent at ``t_s``."""
        tid, self.transfer_id = self.transfer_id, (self.transfer_id + 1) % 32
        return int(t_s - self.started_s), tid, t_s


def feed(detector: NodeConflictDetector, node_id: int,
         messages: Iterable[tuple[int, int, float]]) -> list[float]:
    """Feed ``messages`` of ``node_id``; the times at which a conflict was reported."""
    return [t for uptime, tid, t in messages if detector.feed(node_id, uptime, tid, t)]


def alone(source: Source, from_s: float, until_s: float) -> list[tuple[int, int, float]]:
    """``source`` at 1 Hz from ``from_s`` (included) to ``until_s`` (excluded)."""
    return [source.at(from_s + k) for k in range(int(until_s - from_s))]


def interleaved(first: Source, second: Source, from_s: float,
                until_s: float) -> list[tuple[int, int, float]]:
    """``second`` and ``first`` at 1 Hz from ``from_s`` to ``until_s``, half a period apart, in
    arrival order (``second`` first)."""
    return [m for k in range(int(until_s - from_s))
            for m in (second.at(from_s + k), first.at(from_s + k + 0.5))]


def test_one_node_is_never_a_conflict_even_with_frames_lost():
    rng = random.Random(3)
    detector, source = NodeConflictDetector(), Source(0.0, 7)
    messages = [source.at(float(t)) for t in range(600)]
    kept = [m for m in messages if rng.random() > 0.3]  # 30 % of NodeStatus lost
    kept = kept[:100] + kept[115:]                       # and a 20 s telemetry gap
    assert feed(detector, 21, kept) == []
    assert detector.conflicting() == ()


def test_a_receiver_that_reads_late_and_loses_frames_sees_no_conflict():
    """A starved reader: every 7 s it stalls for 3 s, reads what waited at the end of the stall
    (stamped then) and the socket lost one of them; in between it reads on time."""
    detector, source = NodeConflictDetector(), Source(0.0, 9)
    messages = []
    for t in range(300):
        uptime, tid, _ = source.at(float(t))
        if t % 7 == 4:
            continue
        messages.append((uptime, tid, t - t % 7 + 5.9 if t % 7 in (3, 5) else float(t)))
    assert feed(detector, 21, messages) == []


@pytest.mark.parametrize("started_s", [0.0, 0.5, 1.0, 2.0, 3.0])
def test_a_second_source_at_the_same_phase_is_found_whatever_its_age(started_s):
    """Both sources send on the same whole seconds, the second ``started_s`` younger, its
    uptime and transfer id from 0 (two simulators started that far apart)."""
    detector, first, second = NodeConflictDetector(), Source(0.0), Source(started_s)
    messages = alone(first, 0.0, 5.0)
    for t in range(5, 30):
        messages += [first.at(float(t)), second.at(float(t))]
    found = feed(detector, 21, messages)
    assert len(found) == 1 and found[0] <= 6.0, found


def test_a_second_source_started_later_is_a_conflict_within_two_seconds_said_once():
    detector = NodeConflictDetector()
    first = Source(0.0)
    found = feed(detector, 21, alone(first, 0.0, 40.0)
                 + interleaved(first, Source(40.0), 40.0, 100.0))
    assert len(found) == 1 and 40.0 < found[0] <= 42.0, found
    assert detector.conflicting() == (21,)


def test_two_sources_of_one_age_are_a_conflict_by_their_transfer_ids():
    """Both started together: the uptimes agree, the transfer ids repeat."""
    detector = NodeConflictDetector()
    found = feed(detector, 30, interleaved(Source(0.0), Source(0.0), 0.0, 60.0))
    assert len(found) == 1 and found[0] <= 2.0, found


def test_a_restart_is_not_a_conflict_nor_are_many():
    """A node rebooting (uptime and transfer id back to 0) once, and then every 4 s for a
    while: a clean sequence after each."""
    detector = NodeConflictDetector()
    messages = alone(Source(0.0, 11), 0.0, 50.0) + alone(Source(50.0), 50.0, 80.0)
    for start in range(80, 120, 4):
        messages += alone(Source(float(start)), float(start), start + 4.0)
    assert feed(detector, 21, messages) == []
    assert detector.conflicting() == ()


def test_a_conflict_ends_when_the_second_source_goes_and_a_new_one_is_said_again():
    detector = NodeConflictDetector()
    first = Source(0.0)
    assert len(feed(detector, 21, alone(first, 0.0, 10.0)
                    + interleaved(first, Source(10.0), 10.0, 20.0))) == 1
    quiet_until_s = 20.0 + CONFLICT_CLEAR_S + 2.0
    assert feed(detector, 21, alone(first, 20.0, quiet_until_s)) == []
    assert detector.conflicting() == ()
    found = feed(detector, 21, interleaved(first, Source(quiet_until_s), quiet_until_s,
                                           quiet_until_s + 10.0))
    assert len(found) == 1 and found[0] <= quiet_until_s + 2.0, found


def test_nodes_are_judged_apart():
    detector = NodeConflictDetector()
    a, b = Source(0.0, 3), Source(5.0, 20)
    for t in range(30):
        assert not detector.feed(21, *a.at(float(t)))
        assert not detector.feed(22, *b.at(t + 0.3))
    assert detector.conflicting() == ()


def test_the_foreign_frame_watch_knows_its_own_frames_and_says_a_stranger_once():
    """Ours, looped back a step after each send, are ours; a second node with our id started
    1.5 s after us, the same frames 1.5 s later, is said once; other nodes and other message
    types are not looked at."""
    ours, theirs = Encoder(21), Encoder(21)
    watch = ForeignFrameWatch([21, 22])
    said = []
    for uptime in range(6):
        frames = ours.node_status(NodeStatus(uptime_s=uptime))
        frames += ours.esc_status(EscStatus(0, rpm=100))
        watch.sent(frames, uptime + 0.3)
        assert all(watch.check(f, uptime + 0.3025) is None for f in frames)
        if uptime >= 1:  # theirs, from 1.8 s: uptime and transfer id from 0
            said.append(watch.check(theirs.node_status(NodeStatus(uptime_s=uptime - 1))[0],
                                    uptime + 0.8))
            assert watch.check(theirs.esc_status(EscStatus(0, rpm=5))[0], uptime + 0.8) is None
    assert said == [21, None, None, None, None]
    assert watch.check(Encoder(40).node_status(NodeStatus(uptime_s=3))[0], 6.0) is None


def test_on_a_looping_bus_even_a_twin_is_found():
    """A second node started at our very moment sends our frames to the bit: our loopback
    and its copy arrive, one of them more than we sent."""
    ours, twin = Encoder(21), Encoder(21)
    watch = ForeignFrameWatch([21])
    sent = ours.node_status(NodeStatus(uptime_s=7))
    watch.sent(sent, 7.3)
    assert watch.check(sent[0], 7.3) is None  # our loopback
    assert watch.check(twin.node_status(NodeStatus(uptime_s=7))[0], 7.31) == 21


@pytest.mark.parametrize(("behind_s", "said"), [(0.1, None), (1.5 * LOOPBACK_S, 21)])
def test_on_a_bus_that_loops_nothing_back_a_node_later_than_loopback_s_is_found(behind_s, said):
    """Nothing of ours comes back: a node with our id ``behind_s`` behind us sends our frames
    that much later; within LOOPBACK_S they cannot be told from ours, beyond it they are
    said, once."""
    ours, theirs = Encoder(21), Encoder(21)
    watch = ForeignFrameWatch([21])
    heard = []
    for uptime in range(8):
        watch.sent(ours.node_status(NodeStatus(uptime_s=uptime)), uptime + 0.1)
        frame = theirs.node_status(NodeStatus(uptime_s=uptime))[0]
        heard.append(watch.check(frame, uptime + 0.1 + behind_s))
    assert heard == [said] + [None] * 7
