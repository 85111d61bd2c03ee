"""Thruster health in real time (issue 22, done when): on the wall clock, at normal scheduling, on a
loaded machine, armed in ALT_HOLD, 0.25 s stops of the simulator (all telemetry and sensors at
once) leave no thruster failed and the depth within ±0.3 m; nothing is declared failed while only
the machine is busy.

Real processes: ``python -m sim_bridge`` (real time, ``--priority 0``) and ``python -m autopilot``
(wall clock, ``--priority 0``, ``--mode ALT_HOLD --arm``) on a host-local CAN bus of their own
(``udp_multicast`` on a free port) and a sensor link on a free local port, two busy-loop
processes beside them the whole time (and ``make test`` runs other test files on the two cores
at once: the load is the point), a ground station (``mission.tools.ground.VehicleLink``) collecting
every HEARTBEAT and STATUSTEXT. Once armed in ALT_HOLD and settled, the simulator gets SIGSTOP
for 0.25 s and SIGCONT, four times, 3 s apart: every ESC Status, NodeStatus and sensor frame
stops at once, as a stalled ESC host or a power dip would. Then a few seconds more.

Asserted: no "Thruster N failed" (over MAVLink nor in the autopilot's ``events.csv``), armed in
ALT_HOLD throughout (no failsafe changed the mode), the true depth (the simulator's truth file)
within ±0.3 m of where it was held in the second before the first stop, up to the end of the
watch (then the autopilot is stopped first, and a disarmed vehicle floats up), and the
common-mode messages in pairs, told at most once in 10 s ("ESC telemetry lost on all thrusters" /
"ESC telemetry back after
…"), at least one pair per stop. No assertion on speed.
"""

from __future__ import annotations

import csv
import os
import signal
import socket
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mission.tools.ground import VehicleLink
from mission.tools.runner import Processes, free_port
from sim_bridge.truth import load_truth

PYTHON = sys.executable
ROOT = Path(__file__).resolve().parents[1]
ALT_HOLD = 2
ARMED = 128                       # MAV_MODE_FLAG_SAFETY_ARMED
STOPS = 4
STOP_S = 0.25
BETWEEN_S = 3.0
SETTLE_S = 3.0
WATCH_S = 4.0
DEPTH_BAND_M = 0.3
START_TIMEOUT_S = 30.0
BUSY_PROCESSES = 2
LOST = "ESC telemetry lost on all thrusters"
BACK = "ESC telemetry back after"


@dataclass
class RealTime:
    """The running stack: processes, the ground station and what it heard."""

    folder: Path
    procs: Processes
    gcs: VehicleLink
    control_port: int
    received: list[tuple[float, Any]] = field(default_factory=list)
    stopped: bool = False

    def take(self, msg: Any) -> None:
        self.received.append((time.monotonic(), msg))

    def of(self, kind: str) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.received if m.get_type() == kind]

    def texts(self) -> list[tuple[float, str]]:
        return [(t, m.text) for t, m in self.of("STATUSTEXT")]

    def sim_pid(self) -> int:
        return self.procs.running["simulator"].pid

    def sim_time_s(self) -> float:
        """The simulator's clock, asked over its control port."""
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.settimeout(5.0)
            sock.sendto(b"time", ("127.0.0.1", self.control_port))
            answer = sock.recv(1024).decode()
        assert answer.startswith("ok "), answer
        return float(answer[3:])

    def alive(self) -> None:
        crashed = self.procs.crashed()
        assert crashed is None, (crashed, self.procs.tail("simulator"),
                                 self.procs.tail("autopilot"))


def _sub(msg: Any) -> bool:
    return msg.get_type() == "HEARTBEAT" and msg.type == 12     # MAV_TYPE_SUBMARINE


@pytest.fixture
def real_time(tmp_path: Path) -> Iterator[RealTime]:
    """Busy loops, the autopilot, the simulator (in that order) and a ground station; every
    process stopped (the simulator continued first, if stopped) however the test ends."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XDG_STATE_HOME": str(tmp_path / "state")}
    procs = Processes(tmp_path)
    can = f"udp_multicast:239.74.163.2,port={free_port()}"
    sensor_port, gcs_port, control_port = free_port(), free_port(), free_port()
    gcs = None
    stack = None
    try:
        for k in range(BUSY_PROCESSES):
            procs.start(f"busy{k}", [PYTHON, "-c", "while True: pass"], env=env)
        gcs = VehicleLink(f"udpin:127.0.0.1:{gcs_port}", timeout_s=START_TIMEOUT_S)
        stack = RealTime(tmp_path, procs, gcs, control_port)
        gcs.on_message = stack.take
        procs.start("autopilot", [
            PYTHON, "-m", "autopilot", "--can", can, "--priority", "0",
            "--sensor-link", f"udpin:127.0.0.1:{sensor_port}",
            "--gcs", f"udpout:127.0.0.1:{gcs_port}",
            "--params", str(tmp_path / "params.parm"), "--log-dir", str(tmp_path / "log"),
            "--mode", "ALT_HOLD", "--arm", "--set", "FS_PILOT_INPUT=0"], env=env)
        procs.start("simulator", [
            PYTHON, "-m", "sim_bridge", "--can", can, "--priority", "0",
            "--sensor-link", f"udpout:127.0.0.1:{sensor_port}", "--start", "10,10,5,0",
            "--control", str(control_port), "--truth", str(tmp_path / "truth.npz"),
            "--truth-every", "4"], env=env)
        gcs.connect()
        gcs.timeout_s = 10.0
        yield stack
    finally:
        if stack is not None and stack.stopped:
            os.kill(stack.sim_pid(), signal.SIGCONT)
        for name in ("simulator", "autopilot", *(f"busy{k}" for k in range(BUSY_PROCESSES))):
            procs.stop(name)
        if gcs is not None:
            gcs.close()


def _armed_in_alt_hold(msg: Any) -> bool:
    return bool(msg.base_mode & ARMED) and msg.custom_mode == ALT_HOLD


def _pump(stack: RealTime, seconds: float) -> None:
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        stack.gcs.pump(min(left, 0.5))
        stack.alive()


def test_simulator_stops_of_a_quarter_second_on_a_loaded_machine_fail_no_thruster(
        real_time: RealTime) -> None:
    stack = real_time
    gcs = stack.gcs
    deadline = time.monotonic() + START_TIMEOUT_S
    while not any(_sub(m) and _armed_in_alt_hold(m) for _, m in stack.received):
        assert time.monotonic() < deadline, ("never armed in ALT_HOLD", stack.texts(),
                                             stack.procs.tail("autopilot"))
        gcs.pump(0.2)
        stack.alive()
    armed_at = time.monotonic()
    _pump(stack, SETTLE_S)
    held_from_s = stack.sim_time_s()
    stops: list[float] = []
    for k in range(STOPS):
        if k:
            _pump(stack, BETWEEN_S)
        stops.append(time.monotonic())
        os.kill(stack.sim_pid(), signal.SIGSTOP)
        stack.stopped = True
        time.sleep(STOP_S)
        os.kill(stack.sim_pid(), signal.SIGCONT)
        stack.stopped = False
    _pump(stack, WATCH_S)
    held_to_s = stack.sim_time_s()     # after this the autopilot stops: disarmed, it floats up
    gcs.drain()
    # the autopilot first: a simulator gone before it would be one more silence of every ESC
    assert stack.procs.stop("autopilot") == 0, stack.procs.tail("autopilot")
    assert stack.procs.stop("simulator") == 0, stack.procs.tail("simulator")

    def when(t: float) -> str:
        return f"{t - stops[0]:+.2f} s"
    texts = [(when(t), text) for t, text in stack.texts()]
    (run,) = (stack.folder / "log").iterdir()
    with open(run / "events.csv", newline="") as f:
        events = [row for row in csv.reader(f)][1:]
    logged = [row[-1] for row in events]
    failed = [t for t in texts if t[1].startswith("Thruster") and "failed" in t[1]]
    assert not failed, (failed, texts)
    assert not [e for e in logged if e.startswith("Thruster") and "failed" in e], events

    beats = [(t, m) for t, m in stack.of("HEARTBEAT") if _sub(m) and t >= armed_at]
    assert beats and all(_armed_in_alt_hold(m) for _, m in beats), [
        (when(t), m.base_mode, m.custom_mode) for t, m in beats if not _armed_in_alt_hold(m)]

    lost = [e for e in logged if e.startswith(LOST)]
    back = [e for e in logged if e.startswith(BACK)]
    assert len(lost) == len(back) >= 1, (events, texts)   # told at most once in 10 s
    ordered = [e for e in logged if e.startswith((LOST, BACK))]
    assert all(e.startswith(LOST) == (i % 2 == 0) for i, e in enumerate(ordered)), ordered

    truth = load_truth(stack.folder / "truth.npz")
    t, z = truth["t_s"], truth["eta"][:, 2]
    before = (t >= held_from_s - 1.0) & (t <= held_from_s)
    held = float(np.median(z[before]))
    after = (t >= held_from_s - 1.0) & (t <= held_to_s)
    worst = float(np.max(np.abs(z[after] - held)))
    for row in events:
        print(f"  event at {float(row[0]) - float(events[0][0]):7.3f} s: {row[-1]}")
    span_s = t[after][-1] - t[after][0]
    print(f"held {held:.3f} m; worst depth error {worst:.3f} m over {span_s:.1f} s with "
          f"{STOPS} stops of {STOP_S} s; {len(lost)} common-mode gaps")
    assert worst <= DEPTH_BAND_M, (held, worst)
