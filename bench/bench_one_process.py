"""Benchmark of one-process runs against two processes, side by side in the same run.

Run with ``make bench-one-process`` (or ``python bench/bench_one_process.py [--quick]
[--demo]``). Prints, with the machine's load before and after each measurement:

- lockstep speed (simulated s / wall s, the simulator's own count of its stepping) of the
  paper's track in its current (``paper_section5``, 100 Hz frames as the scenario runs have,
  AUTO and armed by the autopilot's options, no ground station): in one process
  (``mission.tools.one_process.run_together``) and as ``python -m sim_bridge`` +
  ``python -m autopilot`` (host-local multicast CAN, UDP sensor link), one after the other,
  and the ratio;
- the paper's mission end to end (``garus-nominal`` through the scenario runner, its ground
  station included, scored and plotted): simulated s / wall s in one process and in two, and
  the ratio (``--quick``: skipped);
- with ``--demo``: ``python -m mission demo`` wall time in one process (its default) and with
  ``--two-processes`` (what it was before), and the ratio.
"""

from __future__ import annotations

import argparse
import io
import logging
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from mission.tools.one_process import run_together
from mission.tools.runner import RunOptions, free_port, run_scenario
from mission.tools.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
MISSION = str(REPO / "mission" / "missions" / "paper-track-local.waypoints")
STATS = re.compile(r"ran ([\d.]+) s simulated in ([\d.]+) s wall \((\d+) frames, (\d+) answered")


def _load() -> str:
    return "load " + " ".join(f"{v:.2f}" for v in os.getloadavg())


def _sides(folder: Path, sim_s: float, can: str, sensor_out: str,
           sensor_in: str) -> tuple[list[str], list[str]]:
    simulator = ["--lockstep", "--can", can, "--sensor-link", sensor_out,
                 "--scenario", "paper_section5", "--seed", "1", "--loop-rate", "100",
                 "--duration", f"{sim_s:g}", "--truth", str(folder / "truth.npz")]
    autopilot = ["--lockstep", "--can", can, "--sensor-link", sensor_in, "--mission", MISSION,
                 "--mode", "AUTO", "--arm", "--set", "FS_PILOT_INPUT=0",
                 "--params", str(folder / "params.parm"), "--log-level", "WARNING",
                 "--gcs", f"udpout:127.0.0.1:{free_port()}", "--duration", f"{sim_s:g}"]
    return simulator, autopilot


def _speed(log: str) -> float:
    found = STATS.search(log)
    if found is None:
        raise RuntimeError(f"no stepping figures in the simulator's log: {log[-500:]}")
    return float(found.group(1)) / float(found.group(2))


def lockstep_one_process(folder: Path, sim_s: float) -> float:
    """Simulated s per wall s of the GCS-less lockstep run in this process."""
    folder.mkdir()
    name = f"bench-{folder.name}"
    simulator, autopilot = _sides(folder, sim_s, f"virtual:{name}", f"memory:{name}",
                                  f"memory:{name}")
    text = io.StringIO()
    handler = logging.StreamHandler(text)
    logger = logging.getLogger("sim_bridge")
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        run_together(simulator, autopilot, threading.Event())
    finally:
        logger.removeHandler(handler)
    return _speed(text.getvalue())


def lockstep_two_processes(folder: Path, sim_s: float) -> float:
    """Simulated s per wall s of the same run as two processes."""
    folder.mkdir()
    port = free_port()
    simulator, autopilot = _sides(folder, sim_s,
                                  f"udp_multicast:239.74.163.2,port={free_port()}",
                                  f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}")
    vehicle = subprocess.Popen([sys.executable, "-m", "autopilot", *autopilot])
    try:
        sim = subprocess.run([sys.executable, "-m", "sim_bridge", *simulator],
                             capture_output=True, text=True, timeout=3600)
        vehicle.wait(timeout=60)
    finally:
        vehicle.kill()
    return _speed(sim.stderr)


def scenario_speed(folder: Path, one_process: bool) -> tuple[float, float]:
    """garus-nominal through the runner: (simulated s, wall s)."""
    started = time.monotonic()
    results = run_scenario(load_scenario("garus-nominal"),
                           RunOptions(out_dir=folder, progress=False, one_process=one_process))
    if not results["mission_complete"]:
        raise RuntimeError(f"garus-nominal did not complete: {results.get('failure')}")
    return results["sim_duration_s"], time.monotonic() - started


def demo_wall_s(folder: Path, *extra: str) -> float:
    """Wall seconds of ``python -m mission demo`` into ``folder``."""
    started = time.monotonic()
    subprocess.run([sys.executable, "-m", "mission", "demo", "--out", str(folder), *extra],
                   check=True, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.monotonic() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="20 s of lockstep, no whole mission")
    parser.add_argument("--demo", action="store_true", help="time make demo both ways too")
    args = parser.parse_args()
    sim_s = 20.0 if args.quick else 60.0
    print(f"bench_one_process: {os.cpu_count()} CPUs, {_load()}")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        one = lockstep_one_process(root / "one", sim_s)
        print(f"lockstep, paper_section5 {sim_s:g} s at 100 Hz, one process: {one:.2f}x real "
              f"time ({_load()})")
        two = lockstep_two_processes(root / "two", sim_s)
        print(f"lockstep, paper_section5 {sim_s:g} s at 100 Hz, two processes: {two:.2f}x real "
              f"time ({_load()})")
        print(f"  one process / two processes: {one / two:.2f}")
        if not args.quick:
            speeds = {}
            for one_process in (True, False):
                sim, wall = scenario_speed(root / f"nominal-{one_process}", one_process)
                speeds[one_process] = sim / wall
                print(f"garus-nominal end to end, {'one process' if one_process else 'two '}"
                      f"{'' if one_process else 'processes'}: {sim:.0f} s simulated in "
                      f"{wall:.0f} s wall = {sim / wall:.2f}x real time ({_load()})")
            print(f"  one process / two processes: {speeds[True] / speeds[False]:.2f}")
        if args.demo:
            one_s = demo_wall_s(root / "demo-one")
            print(f"mission demo, one process (default): {one_s:.0f} s wall ({_load()})")
            two_s = demo_wall_s(root / "demo-two", "--two-processes")
            print(f"mission demo, --two-processes: {two_s:.0f} s wall ({_load()})")
            print(f"  two processes / one process: {two_s / one_s:.2f}")


if __name__ == "__main__":
    main()
