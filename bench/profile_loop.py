"""Where the vehicle loop's time goes: a sampling profile of the real autopilot, by stage.

Run with ``make profile-loop`` (or ``python bench/profile_loop.py [--seconds S]``; root, for
py-spy to read another process). It flies ``garus-nominal`` in real time (``python -m mission
run --realtime``: the autopilot at SCHED_LOOP_RATE 400 Hz on the wall clock, the simulator in
real time, the runner attached as the one ground station) and, from 20 s after the autopilot
starts, samples it with py-spy (``--gil``: only while it holds the interpreter, i.e. computes)
for ``--seconds``. Printed: the autopilot's CPU share of one core over that window (from
``/proc``), then each stage of ``Vehicle.step`` (the functions it calls, grouped as the loop's
stages) as its share of the samples and as µs of CPU per 2.5 ms iteration. ``--raw FILE``
keeps py-spy's collapsed stacks. The machine is shared: the load average is printed.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_loop_cost import REPO, SCENARIO, SETTLE_S, _autopilot_pid, _cpu_s  # noqa: E402

LOOP_PERIOD_US = 2500.0
"""One iteration at SCHED_LOOP_RATE 400 Hz."""

STAGES = (
    ("sensor link in (MAVLink parse)", ("SensorReceiver.",)),
    ("CAN telemetry in (python-can, DroneCAN decode, CAN log)", ("ThrusterBus.poll",)),
    ("estimator (filterpy EKF)", ("Vehicle._navigate",)),
    ("mode and controllers", ("/autopilot/modes/", "Controller.")),
    ("allocation", ("Vehicle._allocate", "ThrustAllocator.")),
    ("RawCommand out (encode, python-can, CAN log)", ("Vehicle._send",)),
    ("thruster monitor", ("ThrusterMonitor.",)),
    ("effectiveness fit and dither", ("EffectivenessEstimator.", "NullSpaceDither.")),
    ("failsafes, thrust limit, events", ("Failsafes.", "ThrustLimitWatch.", "EventQueue.")),
    ("ground-station links and streams", ("GcsStage.",)),
    ("loop log", ("LoopLog.",)),
)
"""The loop's stages, each as the prefixes of the functions ``Vehicle.step`` calls for it."""

_FRAME = re.compile(r"^(?P<name>[^ ]+) \((?P<file>[^:]*)")


def stage_of(frame: str) -> str:
    """The stage (``STAGES``) a function called by ``Vehicle.step`` belongs to."""
    for stage, prefixes in STAGES:
        if any(frame.startswith(p) or p in frame for p in prefixes):
            return stage
    return "the loop itself and the rest"


def by_stage(raw: Path) -> tuple[collections.Counter[str], int]:
    """Samples per stage of the collapsed stacks in ``raw``, and all samples in the loop."""
    counts: collections.Counter[str] = collections.Counter()
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        frames = stack.split(";")
        for i, frame in enumerate(frames):
            if frame.startswith("Vehicle.step "):
                callee = frames[i + 1] if i + 1 < len(frames) else "Vehicle.step"
                counts[stage_of(callee)] += int(n)
                total += int(n)
                break
    return counts, total


def main() -> None:
    """Fly, sample, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--raw", type=Path, help="keep py-spy's collapsed stacks here")
    args = parser.parse_args()
    py_spy = Path(sys.executable).with_name("py-spy")
    with tempfile.TemporaryDirectory() as tmp:
        out, raw = Path(tmp) / "rt", args.raw or Path(tmp) / "loop.raw"
        run = subprocess.Popen([sys.executable, "-m", "mission", "run", SCENARIO, "--realtime",
                                "--out", str(out)], cwd=REPO, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            pid = _autopilot_pid(out)
            time.sleep(SETTLE_S)
            before, started = _cpu_s(pid), time.monotonic()
            subprocess.run([str(py_spy), "record", "--gil", "--pid", str(pid), "--rate", "250",
                            "--duration", f"{args.seconds:g}", "--format", "raw",
                            "--output", str(raw)], check=True, capture_output=True)
            share = (_cpu_s(pid) - before) / (time.monotonic() - started)
        finally:
            os.killpg(run.pid, signal.SIGINT)
            run.wait(60)
        counts, total = by_stage(raw)
    print(f"{SCENARIO} in real time, 400 Hz, one ground station; load "
          f"{os.getloadavg()[0]:.2f}: the autopilot used {100 * share:.1f} % of a core")
    print(f"{'stage':58s} {'share':>6s} {'µs/iteration':>13s}")
    for stage, n in counts.most_common():
        print(f"{stage:58s} {100 * n / total:5.1f}% {share * LOOP_PERIOD_US * n / total:10.0f}")


if __name__ == "__main__":
    main()
