"""MAVLink fuzz at the real autopilot process on the wall clock (the simulator beside it, both
real processes), the vehicle armed in POSHOLD with a stored mission: 100 000 datagrams
(tests/mavlink_fuzz.py) into a second ground-station endpoint (``--gcs udpin:…``) while the
ground station keeps its own link. The loop rate is measured as the design defines an iteration
on the wall clock: one RawCommand on the CAN bus each, counted by this process, in alternating
2 s windows with and without fuzz (the windows without are the baseline, measured in the same
run on the same machine load); the fuzz windows must keep ≥ 95 % of it. Nothing may change:
mode and arming (every HEARTBEAT), the mission (downloaded, and the store file), the parameters
(listed, and the file); the position holds; SYS_STATUS counts what pymavlink's own parser says
must be refused (tests/mavlink_fuzz.py ``refusals``), less only the datagrams the kernel dropped
for a full receive buffer (``/proc/net/udp``), which never reached the autopilot.

The in-process short version (a few thousand datagrams, lockstep) runs in ``make test``:
test_links_fuzz.py. RELIABILITY.md section 1 reports the figures.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hal.can_bus import CanLink
from hal.dronecan_codec import RAW_COMMAND_ID, Decoder
from hal.mavlink import mavlink2, mavutil
from mission.files import load_mission_file, shipped_mission_path
from mission.tools.runner import free_port
from tests.mavlink_fuzz import Fuzzer, refusals
from tests.ports import udp_drops
from tests.stack import Stack
from tests.test_reliability_lossy import same_mission

PAPER = load_mission_file(shipped_mission_path("paper-track-local.waypoints"))
FRAMES = int(os.environ.get("FUZZ_FRAMES", 100_000))
FUZZ_RATE_HZ = 1000.0
WINDOW_S = 2.0
HOLD_M = 2.0
"""POSHOLD's hold, as the pilot sees it (LOCAL_POSITION_NED about where the fuzz began)."""


class CommandClock:
    """Arrival times (monotonic s) of every RawCommand on the bus, read by a thread."""

    def __init__(self, can: str) -> None:
        self.link = CanLink(can)
        self.decoder = Decoder(wanted=(RAW_COMMAND_ID,))
        self.arrivals: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.link.recv(0.1)
            if msg is not None and self.decoder.feed(msg) is not None:
                self.arrivals.append(time.monotonic())

    def rate_hz(self, windows: list[tuple[float, float]]) -> float:
        """RawCommands per second over ``windows`` (start, end) together."""
        times = np.array(self.arrivals)
        count = sum(int(((times >= a) & (times < b)).sum()) for a, b in windows)
        return count / sum(b - a for a, b in windows)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.link.close()


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[Stack]:
    fuzz_port = free_port()
    # THR_FD_TLM_TO: this machine is shared; a 70 ms stall of the simulator process (the
    # default timeout) is no fault of a thruster, and not what this test is about
    s = Stack(tmp_path, lockstep=False,
              autopilot_args=["--gcs", f"udpin:127.0.0.1:{fuzz_port}",
                              "--set", "SCHED_LOOP_RATE=400", "--set", "THR_FD_TLM_TO=0.5"])
    s.fuzz_port = fuzz_port  # type: ignore[attr-defined]
    yield s
    s.close()


@pytest.mark.long
def test_100000_fuzz_datagrams_on_the_wall_clock_change_nothing_and_cost_no_loop_rate(
        stack: Stack) -> None:
    gcs = stack.gcs
    gcs.wait_estimate(60.0)
    gcs.upload(PAPER)
    gcs.param_set("WPNAV_SPEED", 40.0)
    params = gcs.param_list()
    gcs.set_mode("POSHOLD")
    gcs.arm()
    state = stack.folder / "state"
    mission_file, params_file = (state / "mission.json").read_bytes(), \
        (state / "params.parm").read_bytes()
    fuzz = list(Fuzzer(3, param_names=tuple(params)).datagrams(FRAMES))
    bad = sum(refusals(d.data)[0] for d in fuzz)
    unknown = sum(refusals(d.data)[1] for d in fuzz)
    clock = CommandClock(stack.can)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    quiet: list[tuple[float, float]] = []
    fuzzed: list[tuple[float, float]] = []
    try:
        gcs.pump(3.0)
        before = gcs.wait(("SYS_STATUS",), 5.0)
        assert before is not None
        stack.received.clear()
        sent = 0
        while sent < len(fuzz):
            start = time.monotonic()
            gcs.pump(WINDOW_S)
            quiet.append((start, time.monotonic()))
            start = time.monotonic()
            chunk = fuzz[sent:sent + int(FUZZ_RATE_HZ * WINDOW_S)]
            for i, datagram in enumerate(chunk):
                due = start + i / FUZZ_RATE_HZ
                if (wait := due - time.monotonic()) > 0:
                    time.sleep(wait)
                sender.sendto(datagram.data, ("127.0.0.1", stack.fuzz_port))  # type: ignore
                if i % 500 == 0:
                    gcs.drain()
            sent += len(chunk)
            fuzzed.append((start, time.monotonic()))
        gcs.pump(2.0)
        after = gcs.wait(("SYS_STATUS",), 5.0)
        assert after is not None
        dropped = udp_drops(stack.fuzz_port)  # type: ignore[attr-defined]
        quiet_hz, fuzz_hz = clock.rate_hz(quiet), clock.rate_hz(fuzzed)
    finally:
        sender.close()
        clock.close()
    beats = stack.of("HEARTBEAT")
    positions = [(m.x, m.y, m.z) for m in stack.of("LOCAL_POSITION_NED")]
    drift = max(math.dist(p, positions[0]) for p in positions)
    print(f"fuzz: {len(fuzz)} datagrams at {FUZZ_RATE_HZ:.0f}/s in {len(fuzzed)} windows of "
          f"{WINDOW_S:g} s; loop {fuzz_hz:.1f} Hz fuzzed vs {quiet_hz:.1f} Hz quiet "
          f"({100 * fuzz_hz / quiet_hz:.1f} %, SCHED_LOOP_RATE 400); {bad} bad + {unknown} "
          f"unknown to refuse (SYS_STATUS errors_count1 {after.errors_count1}, errors_count3 "
          f"{after.errors_count3}, errors_comm {after.errors_comm}, drop_rate_comm "
          f"{after.drop_rate_comm / 100:.1f} %); {dropped} dropped by the kernel (receive "
          f"buffer full); position within {drift:.2f} m")
    assert beats and all(mavutil.mode_string_v10(b) == "POSHOLD"
                         and b.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED for b in beats)
    assert same_mission(gcs.download(), PAPER)
    assert gcs.param_list() == params
    assert (state / "mission.json").read_bytes() == mission_file
    assert (state / "params.parm").read_bytes() == params_file
    assert not (state / "signing.key").exists()
    counted_bad = after.errors_count1 - before.errors_count1
    counted_unknown = after.errors_count3 - before.errors_count3
    assert counted_bad <= bad and counted_unknown <= unknown   # none counted twice
    assert (bad - counted_bad) + (unknown - counted_unknown) <= dropped  # none missed
    assert after.errors_comm == min(before.errors_comm + counted_bad + counted_unknown, 0xFFFF)
    assert fuzz_hz >= 0.95 * quiet_hz
    assert drift < HOLD_M
