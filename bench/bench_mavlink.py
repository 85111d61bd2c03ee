"""Benchmark of the ground-station path: pilot input to thrust, and the loop under a busy link.

Run with ``make bench-mavlink`` (or ``python bench/bench_mavlink.py [--quick]``). Starts the real
autopilot process on the wall clock at 400 Hz (``python -m autopilot``, no simulator: MANUAL
needs no estimate) and the bench ESC emulator (``python -m hal.esc_node``: the thrusters'
telemetry traffic) on a host-local CAN bus of their own, and from this process. The emulator's
ESCs report no rpm, so the thruster monitor is off here (``THR_FD_ENABLE=0``): this measures the
ground-station path, not fault detection.

- sends MANUAL_CONTROL over UDP as a ground station (alternating full forward and full reverse
  every 0.2 s) and times each one to the first RawCommand on the CAN bus in which it shows
  (thruster 1 moving its way; the acceleration limits then ramp it):
  p50 / p99 in µs, and as a ratio to the loop period (2.5 ms; target p99 ≤ 5 ms);
- records the RawCommand arrival times (one per loop iteration) for a few seconds, first with
  every stream off (SRn_* = 0) and then with every stream at its highest rate (50 Hz) and the
  ground station asking for the parameter list: p50 / p99 of |period − 2.5 ms| in each case and
  the ratio between them (target: p99 within 1 ms), with the autopilot's CPU % of one core. The
  period is taken twice: from the autopilot's own loop log (``t_s`` of every iteration: the
  loop's period itself) and from the RawCommands' arrival here (adds the bus and this process).

The autopilot runs its loop under SCHED_FIFO (``--priority``, as ArduPilot's Linux HAL); this
process takes the same priority, so what it observes is the autopilot's timing, not its own
wait for a core (it says so if the system refuses).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from autopilot.loop_log import read_loop_log
from hal.can_bus import CanLink
from hal.dronecan_codec import RAW_COMMAND_ID, Decoder
from hal.mavlink import mavlink2, mavutil
from hal.realtime import enter_realtime
from mission.tools.runner import free_port

LOOP_HZ = 400.0
PERIOD_S = 1.0 / LOOP_HZ
STREAM_GROUPS = ("EXT_STAT", "POSITION", "RC_CHAN", "EXTRA1", "EXTRA2", "EXTRA3")


def _cpu_ticks(pid: int) -> int:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])


class Autopilot:
    """The autopilot process on the wall clock, its CAN bus and a ground station."""

    def __init__(self, folder: Path, rate_hz: float) -> None:
        self.can = f"udp_multicast:239.74.163.2,port={free_port()}"
        self.log_dir = folder / "logs"
        gcs_port = free_port()
        sets = [f"SR0_{g}={rate_hz:g}" for g in STREAM_GROUPS] + ["THR_FD_ENABLE=0",
                                                                   "LOG_LOOP_DIV=1"]
        argv = [sys.executable, "-m", "autopilot", "--can", self.can, "--sensor-link",
                f"udpin:127.0.0.1:{free_port()}", "--params", str(folder / "params.parm"),
                "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--log-level", "WARNING",
                "--log-dir", str(self.log_dir), *[a for s in sets for a in ("--set", s)]]
        self.bus = CanLink(self.can)
        self.gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
        self.escs = subprocess.Popen([sys.executable, "-m", "hal.esc_node", "--bus", self.can,
                                      "--vehicle", "ukwial"], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL)
        self.proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if self.gcs.wait_heartbeat(timeout=30) is None:
            self.close()
            raise SystemExit("bench_mavlink: the autopilot sent no heartbeat within 30 s")
        self.decoder = Decoder(wanted=(RAW_COMMAND_ID,))
        self.gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                       1, 21196, 0, 0, 0, 0, 0)
        if self.gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10) is None:
            self.close()
            raise SystemExit("bench_mavlink: the autopilot did not answer the arm command")

    def next_command(self, timeout_s: float = 1.0) -> tuple[float, tuple[int, ...]] | None:
        """The next RawCommand on the bus: (arrival time, commands); None when none came within
        ``timeout_s`` (0: only what has arrived already)."""
        deadline = time.monotonic() + timeout_s
        while True:
            msg = self.bus.recv(max(deadline - time.monotonic(), 0.0))
            if msg is None:
                return None
            got = self.decoder.feed(msg)
            if got is not None:
                return time.monotonic(), got.value

    def latest_command(self, last: int) -> int:
        """Thruster 1's command in the newest RawCommand queued (``last`` if none); the queue
        is left empty."""
        while (got := self.next_command(0.0)) is not None:
            last = got[1][0]
        return last

    def pilot(self, x: int) -> None:
        """MANUAL_CONTROL forward ``x`` (−1000 … 1000), sticks otherwise neutral."""
        self.gcs.mav.manual_control_send(1, x, 0, 500, 0, 0)

    def drain_gcs(self) -> None:
        while self.gcs.recv_match(blocking=False) is not None:
            pass

    def close(self) -> None:
        for proc in (self.proc, self.escs):
            proc.terminate()
            proc.wait(10)
        self.bus.close()
        self.gcs.close()


def latency(ap: Autopilot, samples: int) -> np.ndarray:
    """µs from each MANUAL_CONTROL to the first RawCommand in which thruster 1 moves its way
    (the controllers' acceleration limits then ramp it: that is control, not the link)."""
    out = []
    last = 0
    phase = np.random.default_rng(1).uniform(0.0, PERIOD_S, samples)
    for i in range(samples):
        x = 1000 if i % 2 == 0 else -1000
        ap.drain_gcs()
        last = ap.latest_command(last)
        time.sleep(phase[i])  # sent at a random point of the loop's period, as a pilot is
        last = ap.latest_command(last)
        sent = time.monotonic()
        ap.pilot(x)
        while time.monotonic() - sent < 1.0:
            got = ap.next_command(1.0)
            if got is None:
                break
            arrived, commands = got
            if (commands[0] - last) * x > 0:
                out.append((arrived - sent) * 1e6)
                break
            last = commands[0]
        time.sleep(0.2)
    return np.array(out)


def loop_period_errors(ap: Autopilot, skip_s: float = 1.0) -> np.ndarray:
    """|period − 2.5 ms| (µs) of every iteration in the autopilot's own loop log (its
    ``t_s``: the loop clock at each iteration's start), after the first ``skip_s``."""
    (loop_csv,) = ap.log_dir.glob("*/loop.csv")
    t = read_loop_log(loop_csv.parent)["t_s"]
    return np.abs(np.diff(t[t >= t[0] + skip_s]) - PERIOD_S) * 1e6


def periods(ap: Autopilot, seconds: float, ask_params: bool) -> tuple[np.ndarray, float]:
    """|period − 2.5 ms| of the RawCommands over ``seconds`` as they arrive here (µs), and the
    autopilot's CPU % meanwhile."""
    if ask_params:
        ap.gcs.mav.param_request_list_send(1, 1)
    ticks0, wall0 = _cpu_ticks(ap.proc.pid), time.monotonic()
    arrivals = []
    last_pilot = 0.0
    while time.monotonic() - wall0 < seconds:
        if time.monotonic() - last_pilot > 0.2:
            ap.pilot(300)
            last_pilot = time.monotonic()
            ap.drain_gcs()
        got = ap.next_command(0.5)
        if got is not None:
            arrivals.append(got[0])
    cpu = 100.0 * (_cpu_ticks(ap.proc.pid) - ticks0) / os.sysconf("SC_CLK_TCK") / (
        time.monotonic() - wall0)
    return np.abs(np.diff(arrivals) - PERIOD_S) * 1e6, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples")
    args = parser.parse_args()
    samples, seconds = (40, 2.0) if args.quick else (200, 6.0)
    print(f"bench_mavlink: autopilot at {LOOP_HZ:.0f} Hz on the wall clock, {os.cpu_count()} "
          f"CPUs, load {os.getloadavg()[0]:.2f}; this process (the ground station and the bus "
          f"observer) runs as the autopilot does: {enter_realtime()}")
    with tempfile.TemporaryDirectory() as tmp:
        quiet = Autopilot(Path(tmp) / "quiet", 0.0)
        try:
            lat = latency(quiet, samples)
            quiet_err, quiet_cpu = periods(quiet, seconds, ask_params=False)
        finally:
            quiet.close()
        quiet_loop = loop_period_errors(quiet)
        busy = Autopilot(Path(tmp) / "busy", 50.0)
        try:
            busy_err, busy_cpu = periods(busy, seconds, ask_params=True)
        finally:
            busy.close()
        busy_loop = loop_period_errors(busy)
    if len(lat) == 0:
        raise SystemExit("bench_mavlink: no MANUAL_CONTROL ever reached the thrusters")
    p50, p99 = np.percentile(lat, [50, 99])
    print(f"MANUAL_CONTROL → RawCommand ({len(lat)} samples): p50 {p50:.0f} µs, p99 {p99:.0f} µs"
          f" = {p99 / (PERIOD_S * 1e6):.2f} loop periods (target p99 ≤ 5000 µs)")
    for name, loop, err, cpu in (("streams off", quiet_loop, quiet_err, quiet_cpu),
                                 ("all streams 50 Hz + param list", busy_loop, busy_err,
                                  busy_cpu)):
        l50, l99 = np.percentile(loop, [50, 99])
        e50, e99 = np.percentile(err, [50, 99])
        print(f"loop period error, {name}: in the loop p50 {l50:.0f} µs, p99 {l99:.0f} µs "
              f"({len(loop) + 1} iterations); RawCommands as they arrive here p50 {e50:.0f} µs,"
              f" p99 {e99:.0f} µs; CPU {cpu:.0f} % of a core")
    ratio = np.percentile(busy_loop, 99) / max(np.percentile(quiet_loop, 99), 1.0)
    print(f"period error p99 in the loop, busy / quiet: {ratio:.2f}× (target: busy p99 ≤ "
          "1000 µs)")


if __name__ == "__main__":
    main()
