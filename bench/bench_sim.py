"""Benchmark of the simulator: simulated seconds per wall second and µs per physics step.

Run with ``make bench-sim`` (or ``python bench/bench_sim.py [--quick]``). Prints, at 400 Hz
physics for the Ukwiał plant:

- µs per RK4 step of the plant alone (scalar fast path) against a plain numpy RK4 step of the
  same system (``PlantMatrices.rk4_step``), measured in the same run;
- the whole simulator in-process, no links (thrusters, faults, sensors, truth recording):
  µs per physics step and simulated seconds per wall second, best of 3 runs (the wall clock is
  1×; target ≥ 100×);
- the least a lockstep frame can cost: each of its parts alone in a tight loop (pymavlink's pack
  and parse, the datagram, python-can's ``virtual`` bus for its CAN frames, the codec, the plant,
  the sensors) and a round trip's hand-offs, with none of the HAL's code around them; for two
  processes, the CAN frames on python-can's ``udp_multicast`` (host-local) instead;
- lockstep over real links with a trivial controller: one process (python-can ``virtual`` bus,
  UDP sensor link on 127.0.0.1, controller in a thread; at a 400 Hz loop, one exchange per
  physics step, and at a 100 Hz loop, four physics steps per exchange), and, as root, two processes
  (``python -m sim_bridge --lockstep`` and ``python -m sim_bridge.trivial_controller`` on
  ``udp_multicast`` inside a network namespace this script creates and removes).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable

import can
import dronecan
import numpy as np
from dronecan import transport

from hal.can_bus import DEFAULT_MULTICAST_GROUP, CanLink
from hal.dronecan_codec import Decoder, Encoder, EscStatus
from hal.host_local_multicast import HostLocalUdpMulticastBus
from hal.mavlink import mavlink2
from hal.vehicle import load_vehicle
from sim_bridge.current import SeaCurrent
from sim_bridge.drivers import LockstepDriver
from sim_bridge.esc_bus import EscBus
from sim_bridge.plant import Plant, PlantParameters
from sim_bridge.sensor_link import SensorSender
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
    sensors = SensorSender(f"udpout:127.0.0.1:{port}")
    try:
        stats = LockstepDriver(sim, EscBus(sim, link), sensors).run(sim_s)
    finally:
        controller.stop()
        controller_link.close()
        sensors.close()
        link.close()
    return _lockstep_line(f"lockstep, 1 process, {loop_rate_hz:3.0f} Hz loop   ", stats.sim_s,
                          stats.wall_s, stats.frames, stats.missed)


LOOP_BUDGET_US = 2500.0
"""One loop iteration at 400 Hz (µs): the shares below are of this."""


def _typical_us(fn: Callable[[], object], repeats: int, batches: int = 9) -> float:
    """µs of one call: the median over ``batches`` batches of their mean (a preempted batch on
    the shared machine does not count), as the stages below are medians."""
    means = []
    for _ in range(batches):
        start = time.perf_counter()
        for _ in range(max(1, repeats // batches)):
            fn()
        means.append((time.perf_counter() - start) / max(1, repeats // batches) * 1e6)
    return statistics.median(means)


def _dronecan_codec_us(repeats: int = 300) -> dict[str, float]:
    """µs the ``dronecan`` package takes for the codec work of the stages below (same values):
    the baseline the generated codec is measured against in the same run."""
    commands = [round(1500 + 1000 * math.sin(i)) for i in range(len(VEHICLE.thrusters))]
    status = dronecan.uavcan.equipment.esc.Status(esc_index=2, rpm=1200, current=3.5,
                                                  voltage=300.0, temperature=305.0)

    def frames_of(payload: object, node_id: int) -> list[can.Message]:
        transfer = transport.Transfer(payload=payload, source_node_id=node_id, transfer_id=0,
                                      transfer_priority=7)
        return [can.Message(arbitration_id=f.message_id, data=f.bytes, is_extended_id=True)
                for f in transfer.to_frames()]

    def decode(frames: list[can.Message]) -> None:
        manager = transport.TransferManager()
        for f in frames:
            done = manager.receive_frame(transport.Frame(f.arbitration_id, f.data))
        transport.Transfer().from_frames(done)

    raw = frames_of(dronecan.uavcan.equipment.esc.RawCommand(cmd=commands), 10)
    tel = frames_of(status, 21)

    def timed(fn: Callable[[], object]) -> float:
        return _typical_us(fn, repeats)

    return {"raw_encode": timed(lambda: frames_of(
                dronecan.uavcan.equipment.esc.RawCommand(cmd=commands), 10)),
            "raw_decode": timed(lambda: decode(raw)),
            "status_encode": timed(lambda: frames_of(status, 21)),
            "status_decode": timed(lambda: decode(tel))}


def _ours_codec_us(repeats: int = 3000) -> dict[str, float]:
    """The same codec work as :func:`_dronecan_codec_us` through the HAL's generated codec."""
    commands = [round(1500 + 1000 * math.sin(i)) for i in range(len(VEHICLE.thrusters))]
    status = EscStatus(esc_index=2, rpm=1200, current_a=3.5, voltage_v=300.0,
                       temperature_k=305.0)
    ap, esc, decoder = Encoder(10), Encoder(21), Decoder()
    raw, tel = ap.raw_command(commands), esc.esc_status(status)

    def timed(fn: Callable[[], object]) -> float:
        return _typical_us(fn, repeats)

    return {"raw_encode": timed(lambda: ap.raw_command(commands)),
            "raw_decode": timed(lambda: [decoder.feed(f) for f in raw]),
            "status_encode": timed(lambda: esc.esc_status(status)),
            "status_decode": timed(lambda: [decoder.feed(f) for f in tel])}


def bench_lockstep_stages(frames: int) -> list[str]:
    """Where a 400 Hz lockstep frame's time goes, stage by stage, and the codec's part of it.

    The frame of the one-process lockstep run (virtual CAN, UDP sensor link, the trivial
    controller), done in one thread: the controller is polled in turn instead of running in
    its own thread, so no thread hand-off hides in the figures; each stage is timed on its own.
    """
    channel = f"virtual:bench-sim-{uuid.uuid4().hex[:6]}"
    port = _free_udp_port()
    controller_link = CanLink(channel)
    controller = TrivialController(VEHICLE, controller_link, f"udpin:127.0.0.1:{port}")
    sim = Simulator(VEHICLE, SimulatorConfig(eta0=(10.0, 10.0, 5.0, 0.0, 0.0, 0.0)))
    link = CanLink(channel)
    sensors = SensorSender(f"udpout:127.0.0.1:{port}")
    escs = EscBus(sim, link)
    names = ("ESC nodes: telemetry in (publish)",
             "ESC nodes: Status/NodeStatus encode+send (service)",
             "sensors: sample (sense)", "sensor link: MAVLink pack+send",
             "controller: HIL_SENSOR receive+parse", "controller: RawCommand encode+send",
             "ESC nodes: RawCommand receive+decode", "plant and thrusters: step")
    spent: dict[str, list[float]] = {name: [] for name in names}
    clock = time.perf_counter
    try:
        for _ in range(frames):
            t0 = clock()
            escs.publish()
            t1 = clock()
            escs.service(sim.t_s)
            t2 = clock()
            samples = sim.sense()
            t3 = clock()
            count = escs.commands_received
            sensors.send(samples)
            t4 = clock()
            msg = controller.connection.recv_match(type="HIL_SENSOR", blocking=True, timeout=1.0)
            t5 = clock()
            controller.sender.send_commands(list(controller.pattern(msg.time_usec)), armed=True)
            t6 = clock()
            if not escs.wait_for_command(count, 1.0):
                raise RuntimeError("the RawCommand did not arrive")
            t7 = clock()
            sim.step(escs.commands())
            t8 = clock()
            for name, (a, b) in zip(names, ((t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5),
                                            (t5, t6), (t6, t7), (t7, t8)), strict=True):
                spent[name].append(b - a)
    finally:
        controller.stop()
        controller_link.close()
        sensors.close()
        link.close()
    typical = {name: statistics.median(spent[name]) * 1e6 for name in names}
    total = sum(typical.values())
    lines = [f"lockstep frame by stage (median of {frames} frames, one thread; share of a "
             f"{LOOP_BUDGET_US:.0f} µs loop):"]
    for name in names:
        us = typical[name]
        lines.append(f"  {name:<52} {us:7.1f} µs  {us / LOOP_BUDGET_US:6.1%}")
    lines.append(f"  {'all stages':<52} {total:7.1f} µs  {total / LOOP_BUDGET_US:6.1%}  "
                 f"→ at most {LOOP_BUDGET_US / total:5.1f}× real time without hand-offs")
    ours, reference = _ours_codec_us(), _dronecan_codec_us()
    # Per frame at 400 Hz: one RawCommand each way; each ESC's Status at 50 Hz.
    status_per_frame = len(VEHICLE.thrusters) * 50.0 / 400.0
    per_frame = {"raw_encode": 1.0, "raw_decode": 1.0, "status_encode": status_per_frame,
                 "status_decode": status_per_frame}
    codec = sum(ours[k] * n for k, n in per_frame.items())
    codec_ref = sum(reference[k] * n for k, n in per_frame.items())
    for key, label in (("raw_encode", "RawCommand encode"), ("raw_decode", "RawCommand decode"),
                       ("status_encode", "esc.Status encode"),
                       ("status_decode", "esc.Status decode")):
        lines.append(f"  codec: {label:<45} {ours[key]:7.1f} µs  (dronecan {reference[key]:7.1f}"
                     f" µs: {reference[key] / ours[key]:5.1f}× faster)")
    lines.append(f"  codec per frame (1 RawCommand each way, {status_per_frame:.2f} Status "
                 f"each way) {codec:6.1f} µs = {codec / total:5.1%} of the stages "
                 f"(dronecan: {codec_ref:6.1f} µs, {codec_ref / codec:4.1f}×)")
    return lines


def _udp_pair() -> tuple[socket.socket, socket.socket]:
    """Two UDP sockets bound on 127.0.0.1."""
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b.bind(("127.0.0.1", 0))
    return a, b


def _round_trip_handoff_us(rounds: int = 5000) -> tuple[float, float]:
    """µs a UDP ping-pong on 127.0.0.1 costs beyond its four system calls: between two threads
    of this process (two GIL hand-offs) and between two processes (two wake-ups), measured
    against the same sends and receives done in one thread."""
    def echo(sock: socket.socket) -> None:
        for _ in range(rounds):
            data, addr = sock.recvfrom(64)
            sock.sendto(data, addr)

    def ping(a: socket.socket, b: socket.socket) -> float:
        start = time.perf_counter()
        for _ in range(rounds):
            a.sendto(b"x" * 16, b.getsockname())
            a.recvfrom(64)
        return (time.perf_counter() - start) / rounds * 1e6

    a, b = _udp_pair()
    start = time.perf_counter()
    for _ in range(rounds):
        a.sendto(b"x" * 16, b.getsockname())
        data, addr = b.recvfrom(64)
        b.sendto(data, addr)
        a.recvfrom(64)
    alone = (time.perf_counter() - start) / rounds * 1e6
    thread = threading.Thread(target=echo, args=(b,))
    thread.start()
    threads = ping(a, b)
    thread.join()
    pid = os.fork()
    if pid == 0:
        echo(b)
        os._exit(0)
    processes = ping(a, b)
    os.waitpid(pid, 0)
    a.close()
    b.close()
    return threads - alone, processes - alone


def bench_library_floor(repeats: int = 3000) -> list[str]:
    """The least a 400 Hz lockstep frame can cost on these libraries, whatever our code does:
    each part of the frame done alone in a tight loop, without any of the HAL's checks,
    counters or fault handling — pymavlink's pack and parse of one HIL_SENSOR and its datagram,
    python-can's ``virtual`` bus for the frame's CAN frames (one RawCommand's frames, 0.75
    Status of 3 frames), the generated codec, the plant and the sensors, one round trip's
    hand-offs; for two processes, the same frames on the host-local ``udp_multicast`` bus they
    cross there. The sum against the 125 µs a frame that 20× real time allows."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink2.MAVLink(None)
    fields = (123456789, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.0, 0.0, -5.0,
              10.0, 0x1FFF, 0)
    datagram = mav.hil_sensor_encode(*fields).pack(mav)
    a, b = _udp_pair()
    target = a.getsockname()

    def udp() -> None:
        b.sendto(datagram, target)
        a.recvfrom(1024)

    channel = f"bench-floor-{uuid.uuid4().hex[:6]}"
    sender, receiver = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
    raw_command = Encoder(10).raw_command([100] * len(VEHICLE.thrusters))
    frame = raw_command[0]

    def can_frame() -> None:
        sender.send(frame)
        receiver.recv(0.0)

    port = _free_udp_port()
    group_sender, group_receiver = (HostLocalUdpMulticastBus(DEFAULT_MULTICAST_GROUP, port=port)
                                    for _ in range(2))

    def multicast_frame() -> None:
        group_sender.send(frame)
        group_receiver.recv(1.0)

    sim = Simulator(VEHICLE, SimulatorConfig(eta0=(10.0, 10.0, 5.0, 0.0, 0.0, 0.0)))
    status_per_frame = len(VEHICLE.thrusters) * 50.0 / 400.0
    can_frames = len(raw_command) + 3 * status_per_frame
    ours = _ours_codec_us()
    try:
        parts = {
            "pymavlink: HIL_SENSOR encode + pack": _typical_us(
                lambda: mav.hil_sensor_encode(*fields).pack(mav), repeats),
            "pymavlink: HIL_SENSOR parse": _typical_us(lambda: parser.parse_buffer(datagram),
                                                       repeats),
            "UDP: one datagram sent and received": _typical_us(udp, repeats),
            f"python-can virtual: {can_frames:.2f} frames sent and received":
                can_frames * _typical_us(can_frame, repeats),
            "codec: RawCommand both ways, Status both ways": (
                ours["raw_encode"] + ours["raw_decode"]
                + status_per_frame * (ours["status_encode"] + ours["status_decode"])),
            "plant and thrusters: step": _typical_us(lambda: sim.step(COMMANDS), repeats),
            "sensors: sample": _typical_us(sim.sense, repeats),
        }
        multicast = can_frames * _typical_us(multicast_frame, repeats)
    finally:
        sender.shutdown()
        receiver.shutdown()
        group_sender.shutdown()
        group_receiver.shutdown()
        a.close()
        b.close()
    threads, processes = _round_trip_handoff_us()
    total = sum(parts.values())
    budget = LOOP_BUDGET_US / 20.0
    lines = [f"the least a 400 Hz lockstep frame costs on these libraries (each part alone, in a "
             f"tight loop; 20× real time allows {budget:.0f} µs):"]
    lines += [f"  {name:<52} {us:7.1f} µs" for name, us in parts.items()]
    lines.append(f"  {'all parts, one thread':<52} {total:7.1f} µs  → at most "
                 f"{LOOP_BUDGET_US / total:5.1f}× real time")
    # two processes: the CAN frames cross on host-local udp_multicast instead of virtual
    virtual = parts[f"python-can virtual: {can_frames:.2f} frames sent and received"]
    for label, extra in (("+ a controller thread (GIL hand-offs)", threads),
                         ("+ two processes (wake-ups)", processes),
                         (f"  and udp_multicast for the {can_frames:.2f} frames "
                          f"({multicast:.1f} µs)", processes + multicast - virtual)):
        lines.append(f"  {label:<52} {extra:+7.1f} µs  → at most "
                     f"{LOOP_BUDGET_US / (total + extra):5.1f}× real time")
    return lines


def _lockstep_line(label: str, sim_s: float, wall_s: float, frames: int, missed: int) -> str:
    return (f"{label} {wall_s / frames * 1e6:8.1f} µs/frame {sim_s / wall_s:7.1f}× real time "
            f"({frames} frames, {missed} unanswered)")


def bench_lockstep_processes(sim_s: float, loop_rate_hz: float = 400.0) -> str:
    """Lockstep between two processes on udp_multicast (run inside the namespace)."""
    bus = "udp_multicast:239.74.163.2"
    controller = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.trivial_controller", "--can", bus, "--idle-timeout",
         "1"], stderr=subprocess.PIPE, text=True)
    with tempfile.TemporaryDirectory() as folder:
        sim = subprocess.run(
            [sys.executable, "-m", "sim_bridge", "--lockstep", "--can", bus, "--duration",
             str(sim_s), "--loop-rate", str(loop_rate_hz), "--priority", "0",
             "--truth", os.path.join(folder, "truth.npz")],
            capture_output=True, text=True, timeout=600)
    controller.communicate(timeout=60)
    found = re.search(r"ran ([\d.]+) s simulated in ([\d.]+) s wall \((\d+) frames, \d+ "
                      r"answered, (\d+) unanswered", sim.stderr)
    if sim.returncode != 0 or found is None:
        return f"lockstep, 2 processes: failed\n{sim.stderr}"
    sim_run, wall, frames, missed = (float(found[1]), float(found[2]), int(found[3]),
                                     int(found[4]))
    return _lockstep_line(f"lockstep, 2 processes, {loop_rate_hz:3.0f} Hz loop", sim_run, wall,
                          frames, missed)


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
        print(bench_lockstep_processes(lockstep_s, loop_rate_hz=100.0))
        return 0
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"bench_sim: {VEHICLE.name}, 400 Hz physics, {len(VEHICLE.thrusters)} thrusters; "
          f"baseline: wall clock = 1× real time; load average {load} on {os.cpu_count()} CPUs")
    for line in bench_plant(round(in_process_s / DT) // 4):
        print("  " + line)
    for line in bench_library_floor():
        print("  " + line)
    print("  " + bench_in_process(in_process_s / 3, record_truth=True))
    print("  " + bench_in_process(in_process_s / 3, record_truth=False))
    print("  " + bench_lockstep_threads(lockstep_s))
    print("  " + bench_lockstep_threads(lockstep_s, loop_rate_hz=100.0))
    for line in bench_lockstep_stages(max(1000, round(lockstep_s * 400 / 2))):
        print("  " + line)
    for line in _in_namespace(extra).splitlines():
        print("  " + line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
