"""CAN faults (issue 13, item 4): bad frames on the thruster bus change nothing and are each
counted; a silent bus is one common-mode event, not a failure of every thruster: the vehicle keeps
its mode and its allocation, and says when the telemetry is back.

In one process (``tests/closed_loop.py``: the real simulator, ESC nodes, estimator, monitor,
allocator and loop on a python-can ``virtual`` bus): the bad frames of ``tests/can_faults.py``
(garbage, a node id the vehicle does not have claiming a thruster's ESC index, a thruster's node
claiming another's index, a Status with its multi-frame CRC spoilt or a toggle bit wrong,
unknown and unwanted data types) go on the bus at ten times the rate of the ESCs' own frames,
just before each of the loop's polls. Every thrust the vehicle commands is then the same, to
the last bit, as in the same run without them; each bad frame is counted where
``hal.esc_telemetry`` says. The HAL refuses a Status whose ESC index is not the one the vehicle
description gives the sending node (ArduPilot keys ESC telemetry by ``esc_index`` alone and
would take it), and anything from a node the description does not list.

The silent bus is every ESC going offline at once (no Status, no NodeStatus, commands ignored:
the ESCs' side of the bus cut); the simulated ESCs come back 4 s later.

End to end: ``python -m autopilot`` and ``python -m sim_bridge`` on their ``udp_multicast`` bus
(``tests/stack.py``), holding position, while a second python-can bus in this process, on the
same group and port, sends the bad frames; the autopilot's counters (in its log when it stops)
count every one, and no thruster is failed.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np

from hal.can_bus import CanLink
from hal.thruster_bus import ThrusterBus
from hal.vehicle import load_vehicle
from mission.items import Mission, MissionItem
from sim_bridge.truth import load_truth
from tests.can_faults import BadFrames
from tests.closed_loop import ClosedLoop
from tests.stack import Stack

WAYPOINT = 16
LOCAL_NED = 1
ROUNDS_PER_STEP = 10
"""Rounds of bad frames per loop iteration: ≥ 10× the ESCs' own frames (asserted)."""


class InjectingBus(ThrusterBus):
    """The vehicle's ThrusterBus, calling ``inject`` before each poll. The simulator is then
    waiting for this iteration's RawCommand, so its frames and these never interleave and the
    run stays deterministic."""

    inject: Callable[[], None] | None = None

    def poll(self, max_frames: int = 256, timeout_s: float = 0.0) -> int:
        if self.inject is not None:
            self.inject()
        return super().poll(max_frames, timeout_s)


class Held:
    """One POSHOLD run: per step (thrusts, mask), the counters over the hold, the events."""

    def __init__(self, tmp_path: Path, bad: BadFrames | None, hold_s: float = 4.0) -> None:
        loop = ClosedLoop(tmp_path, seed=3, params={"FS_PILOT_INPUT": 0},
                          thruster_bus=InjectingBus)
        self.trace: list[tuple[tuple[float, ...], tuple[bool, ...]]] = []
        opened: list[CanLink] = []
        try:
            v = loop.vehicle
            loop.settle()
            assert v.commands.arm().accepted and v.commands.set_mode("POSHOLD").accepted
            if bad is not None:
                injector = CanLink(loop.channel)
                opened.append(injector)

                def put() -> None:
                    while injector.recv(0.0) is not None:   # it hears the whole bus: drop that
                        pass
                    for _ in range(ROUNDS_PER_STEP):
                        frames = bad.round()
                        assert injector.send_all(frames) == len(frames)
                assert isinstance(loop.thrusters, InjectingBus)
                loop.thrusters.inject = put
            before = asdict(loop.thrusters.counters())
            loop.run_until(v.clock.now_s() + hold_s,
                           lambda v: self.trace.append((v.snapshot.thrusts_n, v.snapshot.ready)))
            after = asdict(loop.thrusters.counters())
            self.added = {name: after[name] - before[name] for name in after}
            self.texts = [e.text for e in v.events.drain()]
        finally:
            loop.close()
            for link in opened:
                link.close()


def test_bad_frames_at_ten_times_the_esc_rate_change_no_thrust_and_are_each_counted(
        tmp_path: Path) -> None:
    bad = BadFrames(load_vehicle("ukwial"))
    clean, dirty = Held(tmp_path / "clean", None), Held(tmp_path / "bad", bad)
    steps = len(clean.trace)
    assert bad.rounds == ROUNDS_PER_STEP * steps
    assert dirty.trace == clean.trace              # every thrust and mask, bit for bit
    assert all(all(ready) for _, ready in dirty.trace)
    assert not any(t.startswith("Thruster") for t in dirty.texts + clean.texts)
    good = clean.added["frames_received"]
    sent = len(BadFrames(load_vehicle("ukwial")).round()) * bad.rounds
    assert sent >= 10 * good                       # the flood: ten times the ESCs' frames
    assert dirty.added["frames_received"] + dirty.added["error_frames"] == good + sent
    for name in ("status_received", "node_status_received"):  # theirs all taken, none of ours
        assert dirty.added[name] == clean.added[name] > 0
    for name, count in bad.expected().items():
        assert dirty.added[name] - clean.added[name] == count, name
    print(f"CAN faults: {steps} steps, ESC frames {good}, bad frames {sent} "
          f"({sent / good:.1f}x), counted {bad.expected()}")


def _mission() -> Mission:
    home = MissionItem(WAYPOINT, LOCAL_NED)
    return Mission((home, *(MissionItem(WAYPOINT, LOCAL_NED, param2=1.0, x=n, y=e, z=5.0)
                            for n, e in ((10.0, 40.0), (30.0, 40.0)))))


SILENT_AT_S, BACK_AT_S = 16.0, 20.0


def test_a_silent_bus_is_said_once_and_fails_no_thruster_the_mission_goes_on(
        tmp_path: Path) -> None:
    """Every ESC offline for 4 s (past THR_FD_NODE_TO: the bus or the ESCs' power): one
    "ESC telemetry lost on all thrusters", no thruster out, no DOF lost, AUTO kept and thrusts
    still commanded; then "ESC telemetry back" and nothing else."""
    loop = ClosedLoop(tmp_path, params={"FS_PILOT_INPUT": 0},
                      faults=[f"{n}:{m}@{t}" for n in range(1, 7)
                              for m, t in (("esc_offline", SILENT_AT_S), ("ok", BACK_AT_S))])
    try:
        v = loop.vehicle
        assert loop.settle() < SILENT_AT_S - 4.0
        assert v.commands.load_mission(_mission()).accepted
        assert v.commands.arm().accepted and v.commands.set_mode("AUTO").accepted
        failed: list[float] = []

        def watch(v) -> None:
            snap = v.snapshot
            if not all(snap.ready) or (snap.allocation is not None and snap.allocation.lost_dofs):
                failed.append(v.clock.now_s())
        loop.run_until(BACK_AT_S - 0.1, watch)
        assert not failed and v.commands.mode.name == "AUTO" and v.commands.armed
        assert any(abs(f) > 1.0 for f in v.snapshot.thrusts_n), "the thrusters are still driven"
        texts = [e.text for e in v.events.drain()]
        assert [t for t in texts if "ESC" in t or t.startswith(("Thruster", "Lost DOF"))] == [
            "ESC telemetry lost on all thrusters"]
        loop.run_until(BACK_AT_S + 2.0, watch)
        texts = [e.text for e in v.events.drain()]
        assert not failed and v.commands.mode.name == "AUTO"
        told = [t for t in texts if "ESC" in t or t.startswith("Thruster")]
        assert len(told) == 1 and told[0].startswith("ESC telemetry back after 4.0"), told
        assert all(math.isfinite(f) for f in v.snapshot.thrusts_n)
    finally:
        loop.close()


_COUNTERS = re.compile(r"CAN telemetry: (.*)$", re.MULTILINE)


def test_end_to_end_on_udp_multicast_bad_frames_are_counted_and_no_thruster_fails(
        tmp_path: Path) -> None:
    stack = Stack(tmp_path, autopilot_args=["--mode", "POSHOLD", "--arm",
                                            "--set", "FS_PILOT_INPUT=0"])
    injector = CanLink(stack.can)
    try:
        stack.gcs.wait_estimate(60.0)
        deadline = time.monotonic() + 30.0
        while not any(m.get_type() == "HEARTBEAT" and m.base_mode & 128 for m in stack.received):
            assert time.monotonic() < deadline, "never armed"
            stack.gcs.pump(0.2)
        bad = BadFrames(load_vehicle(stack.vehicle))
        for _ in range(100):
            assert injector.send_all(bad.round()) > 0
            stack.gcs.pump(0.02)
        stack.gcs.pump(1.0)
        texts = [m.text for m in stack.of("STATUSTEXT")]
    finally:
        injector.close()
        stack.close()
    assert not any(t.startswith("Thruster") for t in texts), texts
    log = (tmp_path / "autopilot.log").read_text() if (tmp_path / "autopilot.log").exists() \
        else stack.procs.tail("autopilot")
    found = _COUNTERS.findall(log)
    assert found, log[-2000:]
    counts = dict(part.split(" ") for part in found[-1].split(", "))
    for name, count in bad.expected().items():
        assert int(counts.get(name, 0)) == count, (name, found[-1])
    truth = load_truth(tmp_path / "truth.npz")
    held = truth["t_s"] > truth["t_s"][-1] - 5.0
    assert np.ptp(truth["eta"][held, 2]) < 0.3
