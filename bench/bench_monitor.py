"""Thruster monitor figures: detection latency per fault mode and thruster, and its cost per loop.

Run with ``python bench/bench_monitor.py [--vehicle NAME ...]`` from the repository root. The rig
is the tests' (``tests/monitor_rig.py``): the simulator's thrusters and fault injection behind
HAL ESC nodes on a python-can ``virtual`` bus, the HAL's ThrusterBus and the monitor in lockstep
at 400 Hz on a sine command profile; each fault is injected on each horizontal thruster as its
thrust rises through 88 % of the amplitude. Prints, per frame:

- a table of the latency (ms) from the signature's onset to the failure event, per mode and
  thruster, with the rule that named it and the limit (100 ms telemetry, 300 ms the others);
- µs per ``ThrusterMonitor.update`` against µs per lockstep frame of the whole rig (ESC nodes,
  CAN codec, simulator), measured in the same run.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from autopilot.health.thruster_monitor import MonitorConfig, ThrusterMonitor  # noqa: E402
from hal.vehicle import load_vehicle  # noqa: E402
from tests.monitor_rig import (  # noqa: E402
    EXPECTED,
    LOOP_RATE_HZ,
    TELEMETRY_MODES,
    Rig,
    run_fault_case,
    sine_profile,
)

HORIZONTAL = (0, 1, 2, 3)


def latency_table(vehicle_name: str) -> bool:
    """Print the latency table of one frame; True if every case met its limit and was named."""
    vehicle = load_vehicle(vehicle_name)
    header = " ".join(f"{'T' + str(k + 1):>6}" for k in HORIZONTAL)
    print(f"\n{vehicle_name}: detection latency from the signature's onset (ms)")
    print(f"{'mode':<15} {'rule':<18} {header}  limit  named")
    ok = True
    for mode in (*EXPECTED, "degraded=0.5"):
        cells, rules, named = [], set(), True
        limit_ms = 100 if mode in TELEMETRY_MODES else 300
        for k in HORIZONTAL:
            case = run_fault_case(vehicle, k, mode)
            latency = case.latency_s
            if case.event is None or latency is None:
                cells.append(f"{'—':>6}")
                named &= mode not in EXPECTED
                continue
            cells.append(f"{1000 * latency:6.1f}")
            rules.add(case.event.rule)
            expected = EXPECTED.get(mode)
            named &= (expected is not None and case.event.rule in expected[0]
                      and expected[1] in case.event.text
                      and mode in {f.value for f in case.event.faults})
            ok &= latency * 1000 <= limit_ms
        ok &= named
        rule = ",".join(sorted(rules)) or "(undetected)"
        limit = f"{limit_ms:5d}" if mode in EXPECTED else "    —"
        print(f"{mode:<15} {rule:<18} {' '.join(cells)}  {limit}  {'yes' if named else 'NO'}")
    return ok


def cost(vehicle_name: str, seconds: float = 20.0) -> None:
    """µs per monitor update against µs per rig frame, on the same frames."""
    vehicle = load_vehicle(vehicle_name)
    rig = Rig(vehicle, sine_profile(vehicle))
    frames = []
    try:
        rig.run(1.0)
        for _ in range(round(seconds * LOOP_RATE_HZ)):
            rig.step()
            frames.append((rig.sim.t_s, list(rig.thrusts), rig.bus.thruster_statuses(),
                           rig.bus.thruster_node_statuses()))
        start = time.perf_counter()
        rig.run(seconds)
        frame_us = (time.perf_counter() - start) / (seconds * LOOP_RATE_HZ) * 1e6
    finally:
        rig.close()
    monitor = ThrusterMonitor(vehicle, MonitorConfig())
    start = time.perf_counter()
    for now_s, thrusts, statuses, nodes in frames:
        monitor.update(now_s, thrusts, armed=True, statuses=statuses, node_statuses=nodes)
    update_us = (time.perf_counter() - start) / len(frames) * 1e6
    print(f"\n{vehicle_name}: monitor update {update_us:.1f} us, rig frame {frame_us:.0f} us "
          f"(ratio {update_us / frame_us:.3f}); at {LOOP_RATE_HZ:g} Hz the monitor takes "
          f"{update_us * LOOP_RATE_HZ / 1e4:.2f} % of a core")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle", action="append", choices=("ukwial", "bluerov2_heavy"),
                        help="frame (repeatable; default both)")
    args = parser.parse_args()
    ok = True
    for name in args.vehicle or ["ukwial", "bluerov2_heavy"]:
        ok &= latency_table(name)
        cost(name)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
