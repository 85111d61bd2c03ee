"""The figures of the pilot's holds after a full-rate move and release (issue 24 item 5), per
mode and vehicle, in the closed loop in one process with the real estimator on noisy sensors and
a 0.3 m/s sea current (toward 45°), measured on the simulator's truth.

Run with ``python bench/bench_pilot_stopping.py [--quick]``. For ALT_HOLD: a full-rate descent
(PILOT_SPEED_DN) released 2 m on at 5, 20 and 50 m, with buoyancy 0, +10 N and −10 N; heading
after a full-rate yaw (ATC_RATE_Y_MAX) for 3 s; POSHOLD after a full surge (WPNAV_SPEED) for 6 s.
Each row: the rate at release, how far the vehicle went past its stopping point (the rate going
on for the thrusters' lag, then braked at the configured acceleration) and past the kinematic
one (braked at once), then the largest excursion from the target held over the next 30 s and
how far it came back from where it stopped. ``--quick``: Ukwiał, 20 m, buoyancy 0, 10 s windows.
The tests (tests/test_pilot_stopping.py) assert the behaviour; this prints the numbers.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tests.pilot_runs import CURRENT, Figures, figures, release_run  # noqa: E402


def _row(label: str, unit: str, f: Figures) -> str:
    return (f"{label:<44} {f.rate:7.2f} {f.past_stop:+8.3f} {f.past_kinematic:+8.3f} "
            f"{f.excursion:8.3f} {f.back:7.3f}  {unit}")


def main(argv: list[str] | None = None) -> int:
    """Print the table; 0."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="one vehicle, 20 m, buoyancy 0, 10 s")
    args = p.parse_args(argv)
    vehicles = ("ukwial",) if args.quick else ("ukwial", "bluerov2_heavy")
    depths = (20.0,) if args.quick else (5.0, 20.0, 50.0)
    buoyancies = ("0",) if args.quick else ("0", "10", "-10")
    window = 10.0 if args.quick else 30.0
    print(f"{'run':<44} {'rate':>7} {'past':>8} {'past kin':>8} {'excurs':>8} {'back':>7}")
    with tempfile.TemporaryDirectory() as folder:
        runs = iter(range(1000))

        def place() -> Path:
            path = Path(folder) / str(next(runs))
            path.mkdir()
            return path

        for vehicle in vehicles:
            for depth in depths:
                for buoyancy in buoyancies:
                    run = release_run(
                        place(), "ALT_HOLD", (0, 0, 0, 0),
                        lambda loop, d=depth: loop.sim.plant.state[2] >= d, window + 5.0,
                        vehicle=vehicle, truth_estimator=False, start_depth_m=depth - 2.0,
                        buoyancy=buoyancy, current=CURRENT)
                    print(_row(f"{vehicle} ALT_HOLD depth {depth:g} m, {buoyancy} N",
                               "m, m/s", figures(run, "depth", window)), flush=True)
            run = release_run(place(), "ALT_HOLD", (0, 0, 500, 1000),
                              lambda loop: loop.clock.now_s() >= 5.0, window + 5.0,
                              vehicle=vehicle, truth_estimator=False, current=CURRENT)
            print(_row(f"{vehicle} ALT_HOLD heading", "deg, deg/s",
                       figures(run, "heading", window)), flush=True)
            run = release_run(place(), "POSHOLD", (1000, 0, 500, 0),
                              lambda loop: loop.clock.now_s() >= 9.0, window + 5.0,
                              vehicle=vehicle, truth_estimator=False, current=CURRENT)
            print(_row(f"{vehicle} POSHOLD north", "m, m/s", figures(run, "north", window)),
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
