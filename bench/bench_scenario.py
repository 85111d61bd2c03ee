"""Benchmark of whole scenario runs: how fast the paper's experiment and a campaign go here.

Run with ``make bench-scenario`` (or ``python bench/bench_scenario.py [--quick]``). Prints:

- ``garus-nominal`` end to end (simulator + autopilot processes in lockstep, the ground station,
  scoring and plots): wall time, simulated time, and the simulated/wall factor (1× is real time);
- a quick campaign (``mission campaign --quick``'s runs) on the local process pool: runs per
  minute on this machine, and against one run alone measured first (the pool's speed-up).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from mission.tools.campaign import campaign_runs, run_many
from mission.tools.runner import RunOptions, run_scenario
from mission.tools.scenario import load_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the full nominal run")
    args = parser.parse_args()
    print(f"bench_scenario: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        if not args.quick:
            started = time.monotonic()
            result = run_scenario(load_scenario("garus-nominal"),
                                  RunOptions(out_dir=Path(tmp) / "nominal", progress=False))
            wall = time.monotonic() - started
            print(f"garus-nominal: {result['sim_duration_s']:.0f} s simulated in {wall:.0f} s "
                  f"wall = {result['sim_duration_s'] / wall:.1f}× real time "
                  f"(complete: {result['mission_complete']})")
        runs = [r.scenario() for r in campaign_runs(quick=True)]
        started = time.monotonic()
        run_many(runs[:1], Path(tmp) / "one", workers=1)
        one = time.monotonic() - started
        started = time.monotonic()
        run_many(runs, Path(tmp) / "campaign")
        pool = time.monotonic() - started
    print(f"one quick campaign run alone: {one:.0f} s ({60 / one:.1f} runs/min)")
    print(f"quick campaign, {len(runs)} runs on {os.cpu_count()} workers: {pool:.0f} s = "
          f"{60 * len(runs) / pool:.1f} runs/min ({one * len(runs) / pool:.2f}× one at a time)")


if __name__ == "__main__":
    main()
