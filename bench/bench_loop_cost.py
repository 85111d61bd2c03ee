"""The vehicle process's cost from outside, side by side with a baseline revision (issue 27).

Run with ``make bench-loop-cost`` (or ``python bench/bench_loop_cost.py [--baseline REV]
[--rounds N]``). The baseline (default ``d205815``, the code before the loop was cut) is taken
from git with ``git archive`` into a temporary folder and run with this virtual environment
(its folder first on ``PYTHONPATH``, so it wins over the editable install); this tree and the
baseline take turns, ``--rounds`` times, so both see the same machine. Printed per side:

- **real time**: ``python -m mission run garus-nominal --realtime`` (the autopilot at
  SCHED_LOOP_RATE 400 Hz on the wall clock, the simulator in real time, the runner attached as
  the one ground station, flying the mission in AUTO): the autopilot process's CPU time (user +
  system, from ``/proc/PID/stat``) over ``--window`` seconds from 20 s after it starts, as a
  share of one core;
- **lockstep**: the same scenario in lockstep: simulated over wall seconds of the whole run;

and the ratio of this tree's figure to the baseline's. The machine is shared: the load average
is printed; medians over the rounds are the figures to compare.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SCENARIO = "garus-nominal"
SETTLE_S = 20.0
"""Wall seconds after the autopilot starts before its CPU is counted (start-up, arming)."""


def _autopilot_pid(out: Path, timeout_s: float = 60.0) -> int:
    """The pid of the autopilot process whose log folder is ``out``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = subprocess.run(["pgrep", "-f", f"python -m autopilot .*--log-dir {out}"],
                               capture_output=True, text=True).stdout.split()
        if found:
            return int(found[0])
        time.sleep(0.2)
    raise RuntimeError(f"no autopilot process for {out} after {timeout_s:.0f} s")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _run(tree: Path, out: Path, realtime: bool) -> subprocess.Popen[bytes]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    command = [sys.executable, "-m", "mission", "run", SCENARIO, "--out", str(out)]
    return subprocess.Popen(command + (["--realtime"] if realtime else []), cwd=tree, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


def realtime_share(tree: Path, out: Path, window_s: float) -> float:
    """The autopilot's CPU share of one core, real time with one ground station (see module)."""
    run = _run(tree, out, realtime=True)
    try:
        pid = _autopilot_pid(out)
        time.sleep(SETTLE_S)
        before, started = _cpu_s(pid), time.monotonic()
        time.sleep(window_s)
        return (_cpu_s(pid) - before) / (time.monotonic() - started)
    finally:
        os.killpg(run.pid, signal.SIGINT)
        run.wait(60)


def lockstep_factor(tree: Path, out: Path) -> float:
    """Simulated over wall seconds of the whole lockstep run of the scenario."""
    started = time.monotonic()
    run = _run(tree, out, realtime=False)
    if run.wait() != 0:
        raise RuntimeError(f"lockstep run in {tree} failed (exit {run.returncode}); see {out}")
    wall = time.monotonic() - started
    return float(json.loads((out / "results.json").read_text())["sim_duration_s"]) / wall


def main() -> None:
    """Take turns between the baseline and this tree; print the medians and their ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="d205815", help="git revision to compare with")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--window", type=float, default=20.0, help="CPU window, wall seconds")
    parser.add_argument("--no-lockstep", action="store_true", help="real-time figures only")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "baseline"
        base.mkdir()
        archive = subprocess.run(["git", "-C", str(REPO), "archive", args.baseline],
                                 check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        sides = {"baseline": base, "this tree": REPO}
        share: dict[str, list[float]] = {name: [] for name in sides}
        factor: dict[str, list[float]] = {name: [] for name in sides}
        for round_ in range(args.rounds):
            for name, tree in sides.items():
                out = Path(tmp) / f"{name.replace(' ', '-')}-{round_}"
                share[name].append(realtime_share(tree, out / "rt", args.window))
                if not args.no_lockstep:
                    factor[name].append(lockstep_factor(tree, out / "lockstep"))
                print(f"round {round_ + 1} {name}: real time {100 * share[name][-1]:.1f} % of a "
                      f"core" + ("" if args.no_lockstep else
                                 f", lockstep {factor[name][-1]:.2f}× real time")
                      + f" (load {os.getloadavg()[0]:.2f})", flush=True)
    median = {name: statistics.median(v) for name, v in share.items()}
    print(f"{SCENARIO}, autopilot CPU at 400 Hz real time with one ground station "
          f"(median of {args.rounds}): baseline {args.baseline} {100 * median['baseline']:.1f} %, "
          f"this tree {100 * median['this tree']:.1f} % "
          f"= {median['this tree'] / median['baseline']:.2f}× the baseline")
    if not args.no_lockstep:
        fmed = {name: statistics.median(v) for name, v in factor.items()}
        print(f"{SCENARIO} lockstep (two processes): baseline {fmed['baseline']:.2f}×, this tree "
              f"{fmed['this tree']:.2f}× real time = {fmed['this tree'] / fmed['baseline']:.2f}× "
              f"the baseline's speed")


if __name__ == "__main__":
    main()
