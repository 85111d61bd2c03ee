"""Benchmark of the SVD thrust allocator against today's code and the usual baselines, one run.

"ours" is the allocator as the vehicle builds it: ``Saturation.PRIORITY`` (lexicographic by
DOF level); the same unattainable demands also run on ``Saturation.SCALE`` in the same run (the
method the default was before), printed beside them.

Run with ``make bench`` (or ``python bench/bench_allocation.py [--quick]``). For each shipped
frame it prints µs per call (median and p99) and the share of a 2.5 ms loop (400 Hz) for every
case the loop meets: healthy unsaturated, an attainable demand that saturates the minimum-norm
answer, an unattainable one, the same three with each single thruster failed (the allocations
after a mask change), a switch to a mask already seen, and the first use of a new mask. The same
cases run on the allocator as it was before the bounded-worst-case work (``BASELINE_REV``, read
from git, with its HiGHS linear programme) and numpy ``pinv`` per call; ratios are against both,
measured in the same run. "worst" is the slowest demand's best of five runs (the method's own
bound, free of other processes' preemption; p99 is taken as the median over five chunks for the
same reason). Then batch throughput, the per-call cost of pseudo-inverse + clip,
uniform scaling (ArduSub's motor mixer) and ``scipy.optimize.lsq_linear``, and the share of the
attainable set each method meets exactly.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import lsq_linear

from autopilot.allocation import Saturation, ThrustAllocator
from hal.vehicle import load_vehicle

LOOP_US = 2500.0
"""One loop at 400 Hz (µs)."""

TARGETS = {"median": 20.0, "p99": 100.0, "healthy": 2.0}
"""Every case: median ≤ 20 µs and p99 ≤ 100 µs; healthy unsaturated median ≤ 2 µs."""

REPEATS = 5
"""Our allocator runs every case this many times: "worst" is the slowest demand's fastest run,
the cost of the method itself whatever else the machine was doing meanwhile."""

BASELINE_REV = "d0522e99499a348fda925047008942a58690c453"
"""The allocator with the cascade and the HiGHS linear programme (main before this work)."""


def baseline_module() -> types.ModuleType | None:
    """``autopilot/allocation.py`` at ``BASELINE_REV`` as a module, or None without git."""
    root = Path(__file__).resolve().parent.parent
    try:
        source = subprocess.run(["git", "show", f"{BASELINE_REV}:autopilot/allocation.py"],
                                cwd=root, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    module = types.ModuleType("allocation_baseline")
    sys.modules[module.__name__] = module       # dataclasses look their module up there
    exec(compile(source, f"{BASELINE_REV[:7]}:autopilot/allocation.py", "exec"), module.__dict__)
    return module


def time_calls(call: Callable[[np.ndarray], object], inputs: np.ndarray) -> np.ndarray:
    """µs per call of ``call`` over each input row (after a short warm-up)."""
    for row in inputs[:20]:
        call(row)
    out = np.empty(len(inputs))
    clock = time.perf_counter_ns
    for i, row in enumerate(inputs):
        start = clock()
        call(row)
        out[i] = (clock() - start) / 1000.0
    return out


def box_samples(B: np.ndarray, low: np.ndarray, high: np.ndarray, ready: np.ndarray, count: int,
                rng: np.random.Generator) -> np.ndarray:
    """Demands τ = B P f for f uniform in the thrust box: inside the attainable set."""
    share = rng.uniform(-1, 1, size=(count, B.shape[1]))
    f = np.where(share >= 0, share * high, -share * low) * ready
    return f @ B.T


def demand_cases(allocator: ThrustAllocator, ready: np.ndarray, count: int,
                 rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Up to ``count`` demands of each kind for a mask: unsaturated, saturating, unattainable.

    A mask with no redundant thruster in any block has no saturating attainable demand (the
    minimum-norm answer is the only one): that kind stays empty.
    """
    allocator.set_readiness(ready)
    B, low, high = allocator.B, allocator.low_n, allocator.high_n
    kinds: dict[str, list[np.ndarray]] = {"unsaturated": [], "saturating": [],
                                          "unattainable": []}
    for _ in range(10):
        for tau in box_samples(B, low, high, ready, 2 * count, rng):
            result = allocator.allocate(tau)
            kinds["saturating" if result.saturated.any() else "unsaturated"].append(tau)
            over = rng.uniform(1.5, 4.0) * tau
            if not allocator.allocate(over).attainable:
                kinds["unattainable"].append(over)
        if min(len(v) for v in kinds.values()) >= count:
            break
    return {kind: np.array(taus[:count]).reshape(-1, 6) for kind, taus in kinds.items()}


def summary(us: np.ndarray) -> tuple[float, float]:
    """(median, p99) µs. The p99 is the median over five consecutive chunks of each chunk's 99th
    percentile, so one preemption by another process on a shared machine does not decide it."""
    chunks = np.array_split(us, 5) if len(us) >= 500 else [us]
    return float(np.median(us)), float(np.median([np.percentile(c, 99) for c in chunks]))


class Baselines:
    """The per-call methods we compare against, each mapping τ → f for the current mask."""

    def __init__(self, allocator: ThrustAllocator) -> None:
        self.B, self.low, self.high = allocator.B, allocator.low_n, allocator.high_n
        self.ready = np.ones(allocator.thruster_count, dtype=bool)

    def pinv(self, tau: np.ndarray) -> np.ndarray:
        f = np.zeros(self.B.shape[1])
        f[self.ready] = np.linalg.pinv(self.B[:, self.ready]) @ tau
        return f

    def pinv_clip(self, tau: np.ndarray) -> np.ndarray:
        return np.clip(self.pinv(tau), self.low, self.high)

    def uniform_scaling(self, tau: np.ndarray) -> np.ndarray:
        f = self.pinv(tau)
        limit = np.where(f >= 0, self.high, -self.low)
        worst = float(np.max(np.abs(f) / limit))
        return f / worst if worst > 1.0 else f

    def lsq_linear(self, tau: np.ndarray) -> np.ndarray:
        f = np.zeros(self.B.shape[1])
        res = lsq_linear(self.B[:, self.ready], tau,
                         bounds=(self.low[self.ready], self.high[self.ready]), method="bvls")
        f[self.ready] = res.x
        return f


def case_timings(allocator: Any, cases: dict[str, dict[str, np.ndarray]],
                 masks: list[np.ndarray], calls: int) -> dict[str, np.ndarray]:
    """µs per call for each case on one allocator (ours or the baseline), same demands."""
    n = len(masks[0])
    healthy = masks[-1]
    out: dict[str, np.ndarray] = {}
    allocator.set_readiness(healthy)
    for kind, taus in cases["healthy"].items():
        if len(taus):
            out[f"healthy, {kind}"] = time_calls(allocator.allocate, taus)
    for kind in ("unsaturated", "saturating", "unattainable"):
        pooled = []
        for k in range(n):
            allocator.set_readiness(masks[k])
            if len(cases[f"T{k + 1}"][kind]):
                pooled.append(time_calls(allocator.allocate, cases[f"T{k + 1}"][kind]))
        if pooled:
            out[f"one failed, {kind}"] = np.concatenate(pooled)
    allocator.set_readiness(healthy)

    def switch_cached(row: np.ndarray) -> None:
        allocator.set_readiness(masks[int(row[0]) % len(masks)])
        allocator.allocate(row[1:])

    picks = np.hstack([np.arange(calls)[:, None],
                       np.resize(cases["healthy"]["unsaturated"], (calls, 6)) * 0.2])
    out["mask switch (cached) + allocate"] = time_calls(switch_cached, picks)

    def first_use(row: np.ndarray) -> None:
        allocator._cache.clear()
        allocator.set_readiness(masks[int(row[0]) % len(masks)])
        allocator.allocate(row[1:])

    out["first use of a new mask"] = time_calls(first_use, picks[: max(calls // 20, 30)])
    allocator.set_readiness(healthy)
    return out


def bench_frame(name: str, calls: int, coverage_samples: int,
                baseline: types.ModuleType | None) -> list[tuple[str, float, float, float]]:
    vehicle = load_vehicle(name)
    allocator = ThrustAllocator.from_vehicle(vehicle)
    base = Baselines(allocator)
    rng = np.random.default_rng(7)
    n = allocator.thruster_count
    healthy = np.ones(n, dtype=bool)
    masks = [np.arange(n) != k for k in range(n)] + [healthy]
    per_mask = max(calls // n, 50)
    cases = {f"T{k + 1}": demand_cases(allocator, masks[k], per_mask, rng) for k in range(n)}
    cases["healthy"] = demand_cases(allocator, healthy, calls, rng)

    repeats = [case_timings(allocator, cases, masks, calls) for _ in range(REPEATS)]
    ours = repeats[0]
    worst = {label: float(np.min([r[label] for r in repeats], axis=0).max()) for label in ours}
    today = (case_timings(baseline.ThrustAllocator.from_vehicle(vehicle), cases, masks, calls)
             if baseline is not None else {})
    pinv_us = time_calls(base.pinv, cases["healthy"]["unsaturated"][: calls // 4])
    pinv_median = summary(pinv_us)[0]

    print(f"\n=== {name}: {n} thrusters, blocks "
          + ", ".join(str(len(b.thrusters)) for b in allocator.blocks))
    print(f"{'case':34} {'median µs':>9} {'p99 µs':>8} {'worst µs':>8} {'% loop':>7} "
          f"{'today med':>9} {'today p99':>9} {'× today':>8} {'× pinv':>7}")
    results = []
    for label, us in ours.items():
        med, p99 = summary(us)
        line = (f"{label:34} {med:9.2f} {p99:8.2f} {worst[label]:8.2f} "
                f"{100 * med / LOOP_US:6.2f}%")
        if label in today:
            t_med, t_p99 = summary(today[label])
            line += f" {t_med:9.2f} {t_p99:9.2f} {t_med / med:8.1f}"
        else:
            line += f" {'—':>9} {'—':>9} {'—':>8}"
        print(line + f" {pinv_median / med:7.1f}")
        results.append((label, med, p99, worst[label]))
    if baseline is None:
        print("(today's code not measured: no git history here)")

    scaling = ThrustAllocator.from_vehicle(vehicle, saturation=Saturation.SCALE)
    for kind, masks_used in (("healthy, unattainable", [healthy]),
                             ("one failed, unattainable", masks[:n])):
        pooled = []
        for k, ready in enumerate(masks_used):
            scaling.set_readiness(ready)
            taus = (cases["healthy"] if len(masks_used) == 1 else cases[f"T{k + 1}"])[
                "unattainable"]
            if len(taus):
                pooled.append(time_calls(scaling.allocate, taus))
        med, p99 = summary(np.concatenate(pooled))
        ours_med = summary(ours[kind])[0]
        print(f"{'SCALE (baseline), ' + kind:34} {med:9.2f} {p99:8.2f} {'':8} "
              f"{100 * med / LOOP_US:6.2f}%   PRIORITY (ours) × {med / ours_med:.2f} of it")
    for label, method in (("numpy pinv per call", base.pinv),
                          ("pinv + clip", base.pinv_clip),
                          ("uniform scaling (ArduSub)", base.uniform_scaling),
                          ("scipy lsq_linear bounded", base.lsq_linear)):
        med, p99 = summary(time_calls(method, cases["healthy"]["unsaturated"][: calls // 4]))
        print(f"{label:34} {med:9.2f} {p99:8.2f} {100 * med / LOOP_US:6.2f}%")

    inside = box_samples(allocator.B, allocator.low_n, allocator.high_n, healthy, 2 * calls, rng)
    batch = np.resize(cases["healthy"]["unsaturated"], (20 * calls, 6))
    start = time.perf_counter()
    allocator.allocate_batch(batch)
    batch_rate = len(batch) / (time.perf_counter() - start)
    start = time.perf_counter()
    allocator.allocate_batch(inside)
    mixed_rate = len(inside) / (time.perf_counter() - start)
    print(f"{'batch, unsaturated demands':34} {batch_rate:9.0f} /s "
          f"({batch_rate * pinv_median / 1e6:.0f}× pinv per call)")
    print(f"{'batch, uniform in the thrust box':34} {mixed_rate:9.0f} /s")

    print(f"\ncoverage: share of {coverage_samples} demands inside the attainable set met to "
          "1e-6 relative")
    methods: dict[str, Callable[[np.ndarray], np.ndarray]] = {
        "ours": lambda t: allocator.allocate(t).thrust_n,
        "pinv + clip": base.pinv_clip,
        "uniform scaling": base.uniform_scaling,
        "lsq_linear": base.lsq_linear,
    }
    print(f"{'mask':14}" + "".join(f"{m:>17}" for m in methods))
    covered = 1.0
    for label, ready in [("healthy", healthy)] + [(f"T{k + 1} failed", masks[k])
                                                   for k in range(n)]:
        allocator.set_readiness(ready)
        base.ready = ready
        taus = box_samples(allocator.B, allocator.low_n, allocator.high_n, ready,
                           coverage_samples, rng)
        shares = []
        for method in methods.values():
            met = sum(np.linalg.norm(allocator.B @ method(t) - t) <= 1e-6 * np.linalg.norm(t)
                      for t in taus)
            shares.append(met / len(taus))
        covered = min(covered, shares[0])
        print(f"{label:14}" + "".join(f"{100 * s:16.1f}%" for s in shares))
    allocator.set_readiness(healthy)
    results.append(("coverage", covered, covered, covered))
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer calls, for a smoke run")
    args = parser.parse_args()
    calls, samples = (400, 100) if args.quick else (4000, 500)
    baseline = baseline_module()
    print("load average (1, 5, 15 min): " + ", ".join(f"{x:.2f}" for x in os.getloadavg())
          + f" on {os.cpu_count()} CPUs")
    results = {name: bench_frame(name, calls, samples, baseline)
               for name in ("ukwial", "bluerov2_heavy")}
    print(f"\ntargets: every loop case median ≤ {TARGETS['median']:.0f} µs and p99 ≤ "
          f"{TARGETS['p99']:.0f} µs; healthy unsaturated median ≤ {TARGETS['healthy']:.0f} µs; "
          "100 % coverage (first use of a new mask is outside the loop targets)")
    for name, rows in results.items():
        for label, med, p99, worst_us in rows:
            if label == "coverage":
                verdict = "ok" if med == 1.0 else "MISS"
                print(f"  {name:15} {label:34} {100 * med:.1f} % {verdict}")
                continue
            if label == "first use of a new mask":
                continue
            limit = TARGETS["healthy"] if label == "healthy, unsaturated" else TARGETS["median"]
            verdict = "ok" if med <= limit and p99 <= TARGETS["p99"] else "MISS"
            bound = "ok" if worst_us <= TARGETS["p99"] else "MISS"
            print(f"  {name:15} {label:34} median {med:6.2f} µs  p99 {p99:7.2f} µs  {verdict:4}"
                  f"  worst {worst_us:6.2f} µs {bound}")


if __name__ == "__main__":
    main()
