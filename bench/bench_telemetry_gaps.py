"""Benchmark of ESC telemetry gaps as the autopilot sees them: the figures behind ``THR_FD_TLM_TO``.

Run with ``make bench-telemetry`` (or ``python bench/bench_telemetry_gaps.py [--seconds S]
[--reader-thread]``). Needs no root: the CAN bus is the host-local ``udp_multicast`` bus on a port
of its own (``hal/host_local_multicast.py``), nothing leaves 127.0.0.1.

What runs: ``python -m sim_bridge`` in real time (wall clock, ``--priority 0``: normal
scheduling, as the autopilot without CAP_SYS_NICE), its six simulated ESCs sending
``esc.Status`` at 50 Hz each on the bus, its sensor link to a local UDP port this process binds
and never reads. This process stands where the autopilot stands: a :class:`hal.thruster_bus.
ThrusterBus` on the same bus, stamped with :class:`hal.timing.WallClock`, and the autopilot's
wall-clock loop (``Vehicle.run``): a 400 Hz ``Periodic``, each iteration takes ``now``, drains the
bus (``poll()``, as the autopilot does; ``--reader-thread``: the HAL's reader thread stamps
frames as they arrive instead), sends one RawCommand of modest thrusts (the four horizontal
thrusters 40 ± 20 N together, which is no net force or moment on Ukwiał, the two vertical ones
8.5 N against the buoyancy), and reads ``thruster_statuses()``, as the thruster monitor gets them.

Per iteration, with r_i the receive time of ESC i's latest Status:

- **common gap** = now − max_i r_i: how long the whole bus has been silent. The monitor calls it a
  common-mode gap past ``TLM_TO`` ("ESC telemetry lost on all thrusters") and fails nothing. It is
  slightly negative when the freshest Status came in during this iteration's poll (now is taken
  before it, as in the autopilot).
- **relative gap** of ESC i = max_j r_j − r_i: how long ESC i was silent while another was not,
  what the monitor's ``telemetry_timeout`` rule now judges (pooled over the six ESCs).

Two conditions, ~20 s each: the machine as it is ("quiet"), then with busy-loop processes at
normal priority beside it ("loaded"; 3 by default on this 2-core machine). Each prints the Status
rate per ESC, p50 / p99 / p99.9 / max of both gaps (ms), and how many loop iterations would have
failed a thruster at the default ``TLM_TO`` = 70 ms:

- ``old rule``: now − r_i > 70 ms for some ESC i (silence against the clock, the rule before);
- ``new rule``: relative gap > 70 ms for some ESC i (the rule as its docstring states it);
- ``monitor``: the new rule as ``ThrusterMonitor`` applies it: not while the bus is silent,
  silences counted from the end of the last common-mode gap, held ``_SILENCE_HOLD_S`` (10 ms).

and the 1-minute load average at the end of the condition (it lags: after 20 s of load it has
risen only part of the way; the busy processes are the load that matters).

How to read it: ``TLM_TO`` must sit above the worst relative gap with a margin (the max, not the
p99.9: one iteration over it is one false failure), and a common gap past it is no failure at
all, only a message. The old rule's count is what a busy machine did to a clock-based timeout:
every stall of the receiving process longer than 70 ms failed every thruster at once.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hal.child_process import die_with_parent
from hal.thruster_bus import ThrusterBus
from hal.timing import Periodic, WallClock
from hal.vehicle import load_vehicle
from mission.tools.runner import free_port

LOOP_HZ = 400.0
TLM_TO_S = 0.07
"""``THR_FD_TLM_TO``'s default, the threshold the failure counts use."""
SILENCE_HOLD_S = 0.01
"""The monitor's ``_SILENCE_HOLD_S``: how long one ESC's silence must hold before it fails."""
VEHICLE = "ukwial"
BUSY_PROCESSES = 3
START_TIMEOUT_S = 30.0
BUSY_LOOP = "while True: pass"


@dataclass
class Figures:
    """What one condition's iterations saw."""

    name: str
    seconds: float = 0.0
    iterations: int = 0
    statuses: dict[int, int] = field(default_factory=dict)
    common_ms: list[float] = field(default_factory=list)
    relative_ms: list[np.ndarray] = field(default_factory=list)
    old_failures: int = 0
    new_failures: int = 0
    monitor_failures: int = 0
    common_events: int = 0
    late_iterations: int = 0
    load: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _start(argv: list[str], log: Path | None = None) -> subprocess.Popen[bytes]:
    """``argv`` in a session of its own, output to ``log`` (or nowhere); SIGTERM when we die."""
    if log is None:
        return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                preexec_fn=die_with_parent)
    with open(log, "ab") as out:
        return subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                preexec_fn=die_with_parent)


def _stop(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _thrusts(t_s: float) -> list[float]:
    """Modest thrusts (N): the horizontals together (no net X, Y, N on Ukwiał), the verticals
    against the buoyancy."""
    h = 40.0 + 20.0 * math.sin(2.0 * math.pi * 0.5 * t_s)
    return [h, h, h, h, 8.5, 8.5]


def measure(bus: ThrusterBus, clock: WallClock, name: str, seconds: float, *, poll: bool,
            progress: bool = True) -> Figures:
    """Run the autopilot's wall-clock loop for ``seconds`` and record the gaps (see the module
    docstring)."""
    from tqdm import tqdm

    result = Figures(name)
    n = len(bus.vehicle.thrusters)
    if poll:
        bus.poll()          # what waited since the last loop counts for no condition
    before = bus.telemetry.status_counts()
    periodic = Periodic(LOOP_HZ, clock.now_s())
    start = clock.now_s()
    end = start + seconds
    bus_silent = False
    bus_back_s = -math.inf
    held_since: list[float | None] = [None] * n
    common = result.common_ms
    bar = tqdm(total=round(seconds), desc=f"{name:6s}", unit="s", disable=not progress,
               bar_format="{desc} |{bar}| {n_fmt}/{total_fmt} s", leave=False)
    shown = 0
    try:
        while True:
            wait = periodic.next_s - clock.now_s()
            if wait > 0.0:
                time.sleep(wait)
            due_at = periodic.next_s
            if not periodic.due(clock.now_s()):
                continue
            now = clock.now_s()
            if now >= end:
                break
            if now - due_at > 1.0 / LOOP_HZ:
                result.late_iterations += 1
            if poll:
                bus.poll()
            bus.send_thrusts(_thrusts(now - start), armed=True)
            stamps = [s.received_s for s in bus.thruster_statuses() if s is not None]
            if len(stamps) < n:
                continue
            received = np.array(stamps, dtype=np.float64)
            newest = float(received.max())
            common_s = now - newest
            relative_s = newest - received
            common.append(common_s * 1e3)
            result.relative_ms.append(relative_s * 1e3)
            result.iterations += 1
            if float((now - received).max()) > TLM_TO_S:
                result.old_failures += 1
            if float(relative_s.max()) > TLM_TO_S:
                result.new_failures += 1
            # the monitor's view: no silence judged while the bus is silent; after a
            # common-mode gap, silences count from its end; one ESC's silence held 10 ms
            silent = common_s > TLM_TO_S
            if silent and not bus_silent:
                result.common_events += 1
            elif bus_silent and not silent:
                bus_back_s = newest
            bus_silent = silent
            failing = False
            for i in range(n):
                judged = (not silent) and newest - max(received[i], bus_back_s) > TLM_TO_S
                if not judged:
                    held_since[i] = None
                    continue
                since = held_since[i]
                if since is None:
                    held_since[i] = since = now
                if now - since >= SILENCE_HOLD_S:
                    failing = True
            result.monitor_failures += failing
            if progress and int(now - start) > shown:
                bar.update(int(now - start) - shown)
                shown = int(now - start)
    finally:
        bar.close()
    result.seconds = clock.now_s() - start
    after = bus.telemetry.status_counts()
    result.statuses = {i: after.get(i, 0) - before.get(i, 0) for i in after}
    result.load = os.getloadavg()
    return result


def _percentiles(values: np.ndarray) -> str:
    p50, p99, p999 = np.percentile(values, [50, 99, 99.9])
    return f"p50 {p50:6.2f}  p99 {p99:6.2f}  p99.9 {p999:6.2f}  max {values.max():7.2f} ms"


def report(result: Figures, thrusters: list[str], busy: int) -> None:
    """Print one condition's figures."""
    rel = np.vstack(result.relative_ms) if result.relative_ms else np.zeros((1, len(thrusters)))
    common = np.asarray(result.common_ms) if result.common_ms else np.zeros(1)
    load = ", ".join(f"{x:.2f}" for x in result.load)
    what = f"{busy} busy-loop processes" if busy else "no added load"
    print(f"\n{result.name}: {result.seconds:.1f} s, {result.iterations} iterations "
          f"({result.late_iterations} over one period late), {what}, "
          f"{os.cpu_count()} cores, load average {load}")
    rates = "  ".join(f"{name} {result.statuses.get(i, 0) / result.seconds:5.1f}"
                      for i, name in enumerate(thrusters))
    print(f"  Status rate per ESC (Hz): {rates}")
    print(f"  relative gap (one ESC silent while another was not): {_percentiles(rel.ravel())}")
    worst = "  ".join(f"{name} {rel[:, i].max():6.2f}" for i, name in enumerate(thrusters))
    print(f"    max per ESC (ms): {worst}")
    print(f"  common gap (no ESC at all):                          {_percentiles(common)}")
    print(f"    common-mode gaps > {TLM_TO_S * 1e3:.0f} ms: {result.common_events}")
    print(f"  iterations failing a thruster at TLM_TO {TLM_TO_S * 1e3:.0f} ms: "
          f"old rule (now - latest) {result.old_failures}, new rule (relative gap) "
          f"{result.new_failures}, as the monitor judges it {result.monitor_failures}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0,
                        help="seconds per condition (default 20)")
    parser.add_argument("--busy", type=int, default=BUSY_PROCESSES,
                        help=f"busy-loop processes of the loaded condition (default "
                             f"{BUSY_PROCESSES})")
    parser.add_argument("--reader-thread", action="store_true",
                        help="stamp Status in the HAL's reader thread instead of polling from "
                             "the loop (the autopilot polls)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)

    # SIGTERM (and Ctrl-C, even where a shell started us ignoring it) ends the run: every
    # process stopped on the way out
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _interrupt)
    vehicle = load_vehicle(VEHICLE)
    names = [t.name for t in vehicle.thrusters]
    spec = f"udp_multicast:239.74.163.2,port={free_port()}"
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # the sensor link's far end
    sink.bind(("127.0.0.1", 0))
    sensor_port = sink.getsockname()[1]
    clock = WallClock()
    busy: list[subprocess.Popen[bytes]] = []
    sim: subprocess.Popen[bytes] | None = None
    bus: ThrusterBus | None = None
    folder = Path(tempfile.mkdtemp(prefix="bench-telemetry-"))
    sim_log = folder / "simulator.log"
    try:
        bus = ThrusterBus(vehicle, spec, clock=clock, reader_thread=args.reader_thread)
        sim = _start([sys.executable, "-m", "sim_bridge", "--vehicle", VEHICLE, "--can", spec,
                      "--sensor-link", f"udpout:127.0.0.1:{sensor_port}", "--priority", "0",
                      "--start", "0,0,5,0", "--log-level", "WARNING"], sim_log)
        deadline = time.monotonic() + START_TIMEOUT_S
        while any(s is None for s in bus.thruster_statuses()):
            if sim.poll() is not None or time.monotonic() > deadline:
                raise SystemExit("bench_telemetry_gaps: the simulator's ESCs never reported:\n"
                                 + sim_log.read_text(errors="replace")[-2000:])
            if not args.reader_thread:
                bus.poll(timeout_s=0.05)
            else:
                time.sleep(0.05)
        print(f"bench_telemetry_gaps: simulator (real time, normal scheduling) on {spec}, "
              f"{len(names)} ESCs at 50 Hz; this process: 400 Hz loop, "
              f"{'reader thread' if args.reader_thread else 'poll() from the loop'}, "
              f"wall clock; TLM_TO {TLM_TO_S * 1e3:.0f} ms")
        poll = not args.reader_thread
        measure(bus, clock, "warmup", 1.0, poll=poll, progress=False)
        quiet = measure(bus, clock, "quiet", args.seconds, poll=poll,
                        progress=not args.no_progress)
        report(quiet, names, 0)
        for _ in range(args.busy):
            busy.append(_start([sys.executable, "-c", BUSY_LOOP]))
        measure(bus, clock, "warmup", 1.0, poll=poll, progress=False)   # the load takes hold
        loaded = measure(bus, clock, "loaded", args.seconds, poll=poll,
                         progress=not args.no_progress)
        for proc in busy:
            proc.kill()
        report(loaded, names, args.busy)
        if sim.poll() is not None:
            print(f"\nthe simulator exited with code {sim.returncode}:\n"
                  + sim_log.read_text(errors="replace")[-2000:])
            return 1
        worst = max(np.vstack(r.relative_ms).max() for r in (quiet, loaded) if r.relative_ms)
        print(f"\nworst relative gap over both conditions: {worst:.1f} ms "
              f"(TLM_TO {TLM_TO_S * 1e3:.0f} ms: margin {TLM_TO_S * 1e3 - worst:.1f} ms)")
        return 0
    except KeyboardInterrupt:
        print("\nbench_telemetry_gaps: interrupted", file=sys.stderr)
        return 130
    finally:
        for proc in busy:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
        if sim is not None:
            _stop(sim)
        if bus is not None:
            bus.close()
        sink.close()
        for path in folder.iterdir():
            path.unlink()
        folder.rmdir()


if __name__ == "__main__":
    sys.exit(main())
