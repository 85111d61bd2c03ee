"""Benchmark of the simulator: simulated seconds per wall second and µs per physics step.

Run with ``make bench-sim`` (or ``python bench/bench_sim.py [--quick]``). Prints, at 400 Hz
physics for the Ukwiał plant:

- µs per RK4 step of the plant alone (scalar fast path) against a plain numpy RK4 step of the
  same system (``PlantMatrices.rk4_step``), measured in the same run;
- the whole simulator in-process, no links (thrusters, faults, sensors, truth recording):
  µs per physics step and simulated seconds per wall second, best of 3 runs (the wall clock is
  1×; target ≥ 100×);
- lockstep over real links with a trivial controller: one process (python-can ``virtual`` bus,
  UDP sensor link on 127.0.0.1, controller in a thread; at a 400 Hz loop, one exchange per
  physics step, and at a 100 Hz loop, four physics steps per exchange), and, as root, two processes
  (``python -m sim_bridge --lockstep`` and ``python -m sim_bridge.trivial_controller`` on
  ``udp_multicast`` inside a network namespace this script creates and removes).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid

import numpy as np

from hal.can_bus import CanLink
from hal.vehicle import load_vehicle
from sim_bridge.current import SeaCurrent
from sim_bridge.drivers import LockstepDriver
from sim_bridge.esc_bus import EscBus
from sim_bridge.plant import Plant, PlantParameters
from sim_bridge.sensor_link import SensorLink
from sim_bridge.simulator import Simulator, SimulatorConfig
from sim_bridge.trivial_controller import TrivialController

TARGET_REAL_TIME = 100.0
VEHICLE = load_vehicle("ukwial")
DT = 1.0 / 400.0
COMMANDS = [3000, 2500, -2800, -3100, 1200, 900]


def bench_plant(steps: int) -> list[str]:
    """µs per RK4 step: the scalar plant and a plain numpy RK4 of the same equations."""
    plant = Plant(PlantParameters.from_vehicle(VEHICLE), eta=(0, 0, 10, 0.05, -0.02, 0.3),
                  nu=(0.5, 0.1, -0.05, 0.02, 0.01, 0.1))
    tau, current = (200.0, -50.0, 17.0, 0.0, 3.0, 20.0), (-0.21, 0.21, 0.0)
    start = time.perf_counter()
    for _ in range(steps):
        plant.step(tau, current, DT)
    fast_us = (time.perf_counter() - start) / steps * 1e6
    x = np.array(plant.state)
    tau_a, current_a = np.array(tau), np.array(current)
    numpy_steps = max(steps // 20, 200)
    start = time.perf_counter()
    for _ in range(numpy_steps):
        x = plant.matrices.rk4_step(x, tau_a, current_a, DT)
    numpy_us = (time.perf_counter() - start) / numpy_steps * 1e6
    return [f"plant RK4 step, scalar fast path     {fast_us:8.1f} µs/step",
            f"plant RK4 step, numpy baseline       {numpy_us:8.1f} µs/step "
            f"(fast path {numpy_us / fast_us:.0f}× quicker)"]


def bench_in_process(sim_s: float, record_truth: bool, repeats: int = 3) -> str:
    """Simulated seconds per wall second of the whole simulator with fixed commands, no links
    (best of ``repeats`` runs of ``sim_s`` each: the machine is shared)."""
    walls = []
    for _ in range(repeats):
        sim = Simulator(VEHICLE, SimulatorConfig(
            eta0=(10.0, 10.0, 5.0, 0.0, 0.0, 0.0), current=SeaCurrent.constant(0.3, 135.0),
            record_truth=record_truth))
        start = time.perf_counter()
        sim.run(COMMANDS, sim_s)
        walls.append(time.perf_counter() - start)
    wall = min(walls)
    steps = round(sim_s / DT)
    ratio = sim_s / wall
    verdict = "meets" if ratio >= TARGET_REAL_TIME else "MISSES"
    label = "with truth" if record_truth else "no truth  "
    return (f"in-process simulator, {label}      {wall / steps * 1e6:8.1f} µs/step "
            f"{ratio:7.1f}× real time ({verdict} the ≥ {TARGET_REAL_TIME:.0f}× target)")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bench_lockstep_threads(sim_s: float, loop_rate_hz: float = 400.0) -> str:
    """Lockstep in one process: virtual CAN, real UDP sensor link, controller thread."""
    channel = f"virtual:bench-sim-{uuid.uuid4().hex[:6]}"
    port = _free_udp_port()
    controller_link = CanLink(channel)
    controller = TrivialController(VEHICLE, controller_link, f"udpin:127.0.0.1:{port}")
    controller.start()
    sim = Simulator(VEHICLE, SimulatorConfig(eta0=(10.0, 10.0, 5.0, 0.0, 0.0, 0.0),
                                             loop_rate_hz=loop_rate_hz))
    link = CanLink(channel)
    sensors = SensorLink(f"udpout:127.0.0.1:{port}")
    try:
        stats = LockstepDriver(sim, EscBus(sim, link), sensors).run(sim_s)
    finally:
        controller.stop()
        controller_link.close()
        sensors.close()
        link.close()
    return _lockstep_line(f"lockstep, 1 process, {loop_rate_hz:3.0f} Hz loop   ", stats.sim_s,
                          stats.wall_s, stats.frames, stats.missed)


def _lockstep_line(label: str, sim_s: float, wall_s: float, frames: int, missed: int) -> str:
    return (f"{label} {wall_s / frames * 1e6:8.1f} µs/frame {sim_s / wall_s:7.1f}× real time "
            f"({frames} frames, {missed} unanswered)")


def bench_lockstep_processes(sim_s: float) -> str:
    """Lockstep between two processes on udp_multicast (run inside the namespace)."""
    bus = "udp_multicast:239.74.163.2"
    controller = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.trivial_controller", "--can", bus, "--idle-timeout",
         "1"], stderr=subprocess.PIPE, text=True)
    with tempfile.TemporaryDirectory() as folder:
        sim = subprocess.run(
            [sys.executable, "-m", "sim_bridge", "--lockstep", "--can", bus, "--duration",
             str(sim_s), "--truth", os.path.join(folder, "truth.npz")],
            capture_output=True, text=True, timeout=600)
    controller.communicate(timeout=60)
    found = re.search(r"ran ([\d.]+) s simulated in ([\d.]+) s wall \((\d+) frames, \d+ "
                      r"answered, (\d+) unanswered", sim.stderr)
    if sim.returncode != 0 or found is None:
        return f"lockstep, 2 processes: failed\n{sim.stderr}"
    sim_run, wall, frames, missed = (float(found[1]), float(found[2]), int(found[3]),
                                     int(found[4]))
    return _lockstep_line("lockstep, 2 processes, 400 Hz loop", sim_run, wall, frames, missed)


def _in_namespace(argv: list[str]) -> str:
    """Run this script's ``processes`` part inside a fresh network namespace (root only)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return "lockstep, 2 processes: skipped (needs root and iproute2 for a network namespace)"
    name = f"bench-sim-{uuid.uuid4().hex[:6]}"
    subprocess.run(["ip", "netns", "add", name], check=True)
    try:
        for step in (("link", "set", "lo", "up"), ("link", "set", "lo", "multicast", "on"),
                     ("route", "add", "224.0.0.0/4", "dev", "lo")):
            subprocess.run(["ip", "netns", "exec", name, "ip", *step], check=True)
        result = subprocess.run(["ip", "netns", "exec", name, sys.executable, __file__,
                                 "processes", *argv], capture_output=True, text=True,
                                timeout=900)
        return (result.stdout.strip() or result.stderr.strip())
    finally:
        subprocess.run(["ip", "netns", "delete", name], check=False)


def main() -> int:
    """Print the figures (or, as ``processes``, only the two-process line, inside a netns)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("part", nargs="?", default="all", choices=["all", "processes"],
                        help=argparse.SUPPRESS)
    parser.add_argument("--quick", action="store_true", help="shorter runs (less precise)")
    args = parser.parse_args()
    in_process_s, lockstep_s = (10.0, 2.0) if args.quick else (60.0, 10.0)
    extra = ["--quick"] if args.quick else []
    if args.part == "processes":
        print(bench_lockstep_processes(lockstep_s))
        return 0
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"bench_sim: {VEHICLE.name}, 400 Hz physics, {len(VEHICLE.thrusters)} thrusters; "
          f"baseline: wall clock = 1× real time; load average {load} on {os.cpu_count()} CPUs")
    for line in bench_plant(round(in_process_s / DT) // 4):
        print("  " + line)
    print("  " + bench_in_process(in_process_s / 3, record_truth=True))
    print("  " + bench_in_process(in_process_s / 3, record_truth=False))
    print("  " + bench_lockstep_threads(lockstep_s))
    print("  " + bench_lockstep_threads(lockstep_s, loop_rate_hz=100.0))
    print("  " + _in_namespace(extra))
    return 0


if __name__ == "__main__":
    sys.exit(main())
