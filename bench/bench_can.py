"""CAN HAL benchmark: encode+send, decode, two-process latency and lossless throughput.

Not part of the test suite (``make bench-can``). Needs root: it creates a network namespace
(``ip netns add``; multicast on ``lo``, route 224.0.0.0/4) so the ``udp_multicast`` traffic on
239.74.163.2 stays inside it, runs itself inside, and removes the namespace at the end. Every
figure is printed next to a baseline measured in the same run, as a ratio:

- encode, and encode+send, of one RawCommand (4 and 8 ESCs) against the ``dronecan`` package
  doing the same (its ``Transfer(payload=...).to_frames()``) on the same values and bus, and
  against sending the same number of pre-built frames (the floor python-can sets), on a
  ``virtual`` bus with no one listening and on the multicast bus;
- decode of one esc.Status (3 frames: reassembly, tail bytes, CRC, values) against dronecan's
  bare ``TransferManager`` + ``from_frames`` on the same frames;
- one-way latency autopilot → ESC process (RawCommand for 8 ESCs at 400 Hz, received by the
  ESC node host in lockstep) against a raw python-can frame between the same two processes,
  on a quiet machine and with two busy processes beside it, both ends under normal scheduling
  and under SCHED_FIFO as the autopilot runs its loop (the target is the loaded SCHED_FIFO case:
  under normal scheduling a loaded machine's wait for a core, not the HAL, sets the p99);
- frames/s sustained without loss (Status decoded by EscTelemetry) vs raw python-can frames.

Targets (issue 9): RawCommand for 8 ESCs encoded and sent ≤ 10 µs and one Status decoded
≤ 10 µs, both ≥ 8× faster than dronecan; one-way p99 ≤ 300 µs at 400 Hz, loaded.
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable

import can
import dronecan
from dronecan import transport

from hal.can_bus import MULTICAST_SPEC, CanLink, enlarge_receive_buffer, parse_bus_spec
from hal.dronecan_codec import PRIORITY_RAW_COMMAND, Decoder, Encoder, EscStatus
from hal.esc_command import EscCommandSender
from hal.esc_node import EscNodeHost
from hal.esc_telemetry import EscTelemetry
from hal.realtime import enter_realtime
from hal.timing import WallClock
from hal.vehicle import load_vehicle

VEHICLE = "bluerov2_heavy"  # 8 ESCs
LOOP_RATE_HZ = 400.0
BUSY_PROCESSES = 2
LATENCY_SAMPLES = 1000
STOP_SEQ = 8191
THROUGHPUT_RATES = (1000, 2000, 5000, 10000, 15000, 20000, 30000, 40000)
THROUGHPUT_SECONDS = 0.5


def _raw_bus() -> can.BusABC:
    """The multicast bus straight from python-can (same receive buffer as a CanLink's)."""
    spec = parse_bus_spec(MULTICAST_SPEC)
    bus = can.Bus(interface=spec.interface, channel=spec.channel)
    enlarge_receive_buffer(bus)
    return bus


def _row(label: str, figures: str) -> str:
    """One line of the report: the label in a fixed-width column, then the figures."""
    return f"{label:<56} {figures}"


def _per_call_us(fn: Callable[[], object], repeats: int) -> float:
    """Median over 5 runs of the mean time (µs) of one call."""
    runs = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeats):
            fn()
        runs.append((time.perf_counter() - start) / repeats * 1e6)
    return statistics.median(runs)


def _vehicle_with(escs: int):
    """The benchmark frame cut to its first ``escs`` thrusters."""
    vehicle = load_vehicle(VEHICLE)
    return dataclasses.replace(vehicle, thrusters=vehicle.thrusters[:escs])


def _share(us: float) -> str:
    """``us`` as a share of one 400 Hz loop iteration (2.5 ms)."""
    return f"{us / (1e6 / LOOP_RATE_HZ):.1%} of a loop"


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def _dronecan_frames(commands: list[int], node_id: int) -> list[can.Message]:
    """What the HAL did before its generated codec: dronecan's Transfer, frame by frame."""
    transfer = transport.Transfer(
        payload=dronecan.uavcan.equipment.esc.RawCommand(cmd=commands),
        source_node_id=node_id, transfer_id=0, transfer_priority=PRIORITY_RAW_COMMAND)
    return [can.Message(arbitration_id=f.message_id, data=f.bytes, is_extended_id=True)
            for f in transfer.to_frames()]


def bench_encode_send(link: CanLink) -> list[str]:
    """Encode and encode+send on ``link``: on ``virtual`` with no one listening (what python-can
    itself costs, the floor the issue's 3 µs frame was sent on) and on the multicast bus (each
    frame a UDP datagram the kernel copies to every member)."""
    lines = [f"-- on {link.spec}"]
    for escs in (4, 8):
        commands = [(-1) ** i * (1000 + 700 * i) for i in range(escs)]
        encoder = Encoder(10)
        prebuilt = encoder.raw_command(commands)
        assert [(f.arbitration_id, f.data) for f in prebuilt] == [
            (f.arbitration_id, f.data) for f in _dronecan_frames(commands, 10)]
        floor = _per_call_us(lambda p=prebuilt: link.send_all(p), 2000)
        ref_encode = _per_call_us(lambda c=commands: _dronecan_frames(c, 10), 300)
        encode = _per_call_us(lambda e=encoder, c=commands: e.raw_command(c), 3000)
        ref_both = _per_call_us(lambda c=commands: link.send_all(_dronecan_frames(c, 10)), 300)
        both = _per_call_us(lambda e=encoder, c=commands: link.send_all(e.raw_command(c)), 2000)
        sender = EscCommandSender(link, _vehicle_with(escs))
        thrusts = [12.5 * (-1) ** i for i in range(escs)]
        sender_us = _per_call_us(lambda s=sender, t=thrusts: s.send_thrusts(t, armed=True), 2000)
        n = len(prebuilt)
        target = (f"   targets ≤ 10 µs: {_verdict(both <= 10)}, ≥ 8× faster: "
                  f"{_verdict(ref_both / both >= 8)}") if escs == 8 else ""
        lines += [
            _row(f"baseline: send {n} pre-built frames (python-can floor)", f"{floor:8.1f} µs"),
            _row(f"baseline: dronecan encode RawCommand {escs} ESCs", f"{ref_encode:8.1f} µs"),
            _row(f"encode RawCommand {escs} ESCs ({n} frames)",
                 f"{encode:8.1f} µs  {ref_encode / encode:5.1f}× faster than dronecan"),
            _row(f"baseline: dronecan encode+send RawCommand {escs} ESCs", f"{ref_both:8.1f} µs"),
            _row(f"encode+send RawCommand {escs} ESCs",
                 f"{both:8.1f} µs  {ref_both / both:5.1f}× faster than dronecan, "
                 f"{both - floor:5.1f} µs above the floor, {_share(both)}{target}"),
            _row(f"EscCommandSender.send_thrusts {escs} ESCs (thrust curve too)",
                 f"{sender_us:8.1f} µs"),
        ]
    return lines


def bench_decode() -> list[str]:
    frames = Encoder(40).esc_status(EscStatus(esc_index=0, rpm=-1500, current_a=2.5,
                                              voltage_v=16.0, temperature_k=310.0))

    def bare() -> None:
        manager = transport.TransferManager()
        for f in frames:
            done = manager.receive_frame(transport.Frame(f.arbitration_id, f.data))
        transport.Transfer().from_frames(done)

    decoder = Decoder()

    def ours() -> None:
        for f in frames:
            decoder.feed(f)

    baseline = _per_call_us(bare, 500)
    us = _per_call_us(ours, 3000)
    assert decoder.counters.transfers > 0 and decoder.counters.malformed_frames == 0
    ratio = baseline / us
    return [_row("baseline: dronecan TransferManager + from_frames", f"{baseline:8.1f} µs"),
            _row(f"decode one esc.Status ({len(frames)} frames, validated)",
                 f"{us:8.1f} µs  {ratio:5.1f}× faster than dronecan, {_share(us)}   "
                 f"targets ≤ 10 µs: "
                 f"{_verdict(us <= 10)}, ≥ 8× faster: {_verdict(ratio >= 8)}")]


def _spawn(*role: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, __file__, *role], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline().strip()
    if line != "ready":
        raise RuntimeError(f"receiver {role} did not start: {line!r}")
    return proc


def _finish(proc: subprocess.Popen[str], word: str = "") -> dict:
    out, _ = proc.communicate(word + "\n" if word else None, timeout=60)
    return json.loads(out.strip().splitlines()[-1])


def _percentiles_us(latencies_ns: list[int]) -> tuple[float, float]:
    ordered = sorted(latencies_ns)
    p50 = ordered[len(ordered) // 2]
    p99 = ordered[min(len(ordered) - 1, int(len(ordered) * 0.99))]
    return p50 / 1e3, p99 / 1e3


def _paced(count: int, rate_hz: float, send: Callable[[int], None]) -> list[int]:
    """Call ``send(k)`` for k < count at ``rate_hz``; returns each call's start (ns)."""
    starts = []
    period_ns = int(1e9 / rate_hz)
    next_ns = time.monotonic_ns()
    for k in range(count):
        while time.monotonic_ns() < next_ns:
            time.sleep(max((next_ns - time.monotonic_ns()) / 1e9 - 0.0002, 0.0))
        starts.append(time.monotonic_ns())
        send(k)
        next_ns += period_ns
    return starts


def _busy_processes(count: int) -> list[subprocess.Popen[bytes]]:
    """``count`` processes spinning on a CPU each (the "loaded machine" of the targets)."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]


def _one_way(link: CanLink, raw: can.BusABC,
             scheduling: str) -> dict[str, tuple[float, float, int]]:
    """p50, p99 (µs) and frames lost: a raw frame, then an 8-ESC RawCommand via the HAL; both
    ends under ``scheduling`` ("normal" or "fifo")."""
    results = {}
    receiver = _spawn("latency-rx", "raw", scheduling)
    starts = _paced(LATENCY_SAMPLES, LOOP_RATE_HZ, lambda k: raw.send(can.Message(
        arbitration_id=0x100, data=k.to_bytes(4, "little"), is_extended_id=True)))
    raw.send(can.Message(arbitration_id=0x100, data=STOP_SEQ.to_bytes(4, "little"),
                         is_extended_id=True))
    results["raw"] = (starts, _finish(receiver))
    sender = EscCommandSender(link, load_vehicle(VEHICLE))
    receiver = _spawn("latency-rx", "hal", scheduling)
    starts = _paced(LATENCY_SAMPLES, LOOP_RATE_HZ,
                    lambda k: sender.send_commands([k] + [100] * 7, armed=True))
    sender.send_commands([STOP_SEQ] + [0] * 7, armed=True)
    results["hal"] = (starts, _finish(receiver))
    figures = {}
    for mode, (sent, got) in results.items():
        latencies = [got[str(k)] - sent[k] for k in range(len(sent)) if str(k) in got]
        figures[mode] = (*_percentiles_us(latencies), len(sent) - len(latencies))
    return figures


def _schedule(scheduling: str) -> str:
    """This process under ``scheduling``: "fifo" as the autopilot's loop runs (``hal.realtime``),
    "normal" the default scheduler; returns what took effect."""
    if scheduling == "fifo":
        return enter_realtime()
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return "normal scheduling"


def bench_latency(link: CanLink, raw: can.BusABC) -> list[str]:
    """One-way latency with both ends under normal scheduling and under SCHED_FIFO (as the
    autopilot runs its loop on the wall clock), each quiet and beside busy processes."""
    lines = []
    for scheduling, busy in (("normal", 0), ("normal", BUSY_PROCESSES), ("fifo", 0),
                             ("fifo", BUSY_PROCESSES)):
        took = _schedule(scheduling)
        load = _busy_processes(busy)
        try:
            figures = _one_way(link, raw, scheduling)
        finally:
            for proc in load:
                proc.kill()
                proc.wait()
        (rp50, rp99, rlost), (hp50, hp99, hlost) = figures["raw"], figures["hal"]
        beside = (f"+{busy} busy processes" if busy else "no load added") + \
            f" (load {os.getloadavg()[0]:.1f}), {took.split(',')[0]}"
        verdict = (f"   target p99 ≤ 300 µs: {_verdict(hp99 <= 300)}"
                   if busy and scheduling == "fifo" else "")
        lines += [_row(f"baseline: one raw python-can frame, 2 processes, {beside}",
                       f"p50 {rp50:7.1f} µs  p99 {rp99:7.1f} µs  lost {rlost}"),
                  _row(f"one-way RawCommand 8 ESCs at {LOOP_RATE_HZ:.0f} Hz, {beside}",
                       f"p50 {hp50:7.1f} µs  p99 {hp99:7.1f} µs  lost {hlost}  "
                       f"ratio p99 {hp99 / rp99:4.1f}×{verdict}")]
    return lines


def _throughput_step(mode: str, rate_fps: int, link: CanLink, raw: can.BusABC) -> bool:
    """Send ``rate_fps`` frames/s for THROUGHPUT_SECONDS; True if the receiver got them all."""
    frames_total = int(rate_fps * THROUGHPUT_SECONDS)
    receiver = _spawn("count-rx", mode)
    if mode == "raw":
        frame = can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=True)
        _paced(frames_total, rate_fps, lambda k: raw.send(frame))
        sent = frames_total
    else:
        nodes = [Encoder(t.node_id) for t in load_vehicle(VEHICLE).thrusters]
        transfers = [n.esc_status(EscStatus(esc_index=i, rpm=k)) for k in range(32)
                     for i, n in enumerate(nodes)]
        count = frames_total // 3
        _paced(count, rate_fps / 3, lambda k: link.send_all(transfers[k % len(transfers)]))
        sent = count
    received = _finish(receiver, "done")["count"]
    return received == sent


def bench_throughput(link: CanLink, raw: can.BusABC) -> list[str]:
    """Frames/s sent without loss, both ends under normal scheduling."""
    _schedule("normal")
    best = {}
    for mode in ("raw", "hal"):
        best[mode] = 0
        for rate in THROUGHPUT_RATES:
            if not _throughput_step(mode, rate, link, raw):
                break
            best[mode] = rate
    ratio = best["hal"] / best["raw"] if best["raw"] else float("nan")
    steps = f"(steps {', '.join(map(str, THROUGHPUT_RATES))})"
    return [_row("baseline: raw python-can frames/s without loss", f"{best['raw']:8d}  {steps}"),
            _row("esc.Status frames/s without loss, decoded by EscTelemetry",
                 f"{best['hal']:8d}  ratio {ratio:5.2f}×")]


def _latency_receiver(mode: str, scheduling: str) -> None:
    _schedule(scheduling)
    arrivals: dict[int, int] = {}
    if mode == "raw":
        bus = _raw_bus()
        print("ready", flush=True)
        while (msg := bus.recv(5.0)) is not None:
            now = time.monotonic_ns()
            seq = int.from_bytes(msg.data[:4], "little")
            if seq == STOP_SEQ:
                break
            arrivals[seq] = now
        bus.shutdown()
    else:
        link = CanLink(MULTICAST_SPEC)
        host = EscNodeHost.from_vehicle(load_vehicle(VEHICLE), link)
        print("ready", flush=True)
        while host.wait_for_command(host.raw_commands_received, 5.0):
            now = time.monotonic_ns()
            seq = host.last_raw_command[0]
            if seq == STOP_SEQ:
                break
            arrivals[seq] = now
        link.close()
    print(json.dumps(arrivals), flush=True)


def _count_receiver(mode: str) -> None:
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.readline(), done.set()), daemon=True).start()
    count = 0
    idle_since = time.monotonic()
    if mode == "raw":
        bus = _raw_bus()
        print("ready", flush=True)
        while not done.is_set() or time.monotonic() - idle_since < 0.3:
            if bus.recv(0.05) is not None:
                count += 1
                idle_since = time.monotonic()
        bus.shutdown()
    else:
        link = CanLink(MULTICAST_SPEC)
        telemetry = EscTelemetry(link, load_vehicle(VEHICLE), clock=WallClock())
        print("ready", flush=True)
        while not done.is_set() or time.monotonic() - idle_since < 0.3:
            if telemetry.poll(timeout_s=0.05):
                idle_since = time.monotonic()
        count = telemetry.counters().status_received
        link.close()
    print(json.dumps({"count": count}), flush=True)


def _inside_namespace() -> None:
    link = CanLink(MULTICAST_SPEC)
    raw = _raw_bus()
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    took = _schedule("fifo")  # timed as the autopilot's loop runs, not preempted by the rest
    print(f"bench_can: python-can {can.__version__}, dronecan {dronecan.__version__}, "
          f"bus {MULTICAST_SPEC} in a private network namespace, {os.cpu_count()} CPUs, "
          f"load average {load}; this process: {took}")
    virtual = CanLink("virtual:bench-encode")  # no one listening: the bus costs ~1 µs a frame
    for section in (lambda: bench_encode_send(virtual), lambda: bench_encode_send(link),
                    bench_decode,
                    lambda: bench_latency(link, raw), lambda: bench_throughput(link, raw)):
        for line in section():
            print(line, flush=True)
    raw.shutdown()
    link.close()
    virtual.close()


def _ip(*argv: str) -> None:
    subprocess.run(["ip", *argv], check=True, capture_output=True, timeout=20)


def main() -> int:
    if len(sys.argv) > 1:
        role, args = sys.argv[1], sys.argv[2:]
        {"inner": lambda: _inside_namespace(), "latency-rx": _latency_receiver,
         "count-rx": _count_receiver}[role](*args)
        return 0
    if os.geteuid() != 0:
        print("bench_can: needs root to create a network namespace (ip netns add)",
              file=sys.stderr)
        return 2
    name = f"ukwial-bench-{uuid.uuid4().hex[:6]}"
    _ip("netns", "add", name)
    try:
        for step in (("link", "set", "lo", "up"), ("link", "set", "lo", "multicast", "on"),
                     ("route", "add", "224.0.0.0/4", "dev", "lo")):
            _ip("netns", "exec", name, "ip", *step)
        return subprocess.run(["ip", "netns", "exec", name, sys.executable, __file__, "inner"],
                              check=False).returncode
    finally:
        _ip("netns", "delete", name)


if __name__ == "__main__":
    sys.exit(main())
