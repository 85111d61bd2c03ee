"""Benchmark of the SVD thrust allocator against the usual baselines, measured in one run.

Run with ``make bench`` (or ``python bench/bench_allocation.py [--quick]``). For each frame it
prints µs per call (median and p99) for: a healthy unsaturated demand, an attainable demand that
saturates the minimum-norm answer, an unattainable one, a change to a mask already seen, and the
first use of a new mask; batch throughput; and the same per-call figures for numpy ``pinv`` per
call, ``scipy.optimize.lsq_linear`` with bounds per call, pseudo-inverse + clip, and uniform
scaling of the pseudo-inverse answer (as ArduSub's motor mixer and uuv_simulator do). Last, the
share of the attainable set (healthy and each single failure) each method meets exactly.
Speed-ups are ratios against ``pinv`` per call measured in the same run.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from scipy.optimize import lsq_linear

from autopilot.allocation import ThrustAllocator
from hal.vehicle import load_vehicle

TARGETS = {"healthy": 5.0, "saturated": 20.0, "speedup": 10.0}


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


def attainable_samples(allocator: ThrustAllocator, ready: np.ndarray, count: int,
                       rng: np.random.Generator) -> np.ndarray:
    """Demands τ = B P f for f uniform in the thrust box: inside the attainable set."""
    share = rng.uniform(-1, 1, size=(count, allocator.thruster_count))
    f = np.where(share >= 0, share * allocator.high_n, -share * allocator.low_n) * ready
    return f @ allocator.B.T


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


def summary(us: np.ndarray) -> tuple[float, float]:
    return float(np.median(us)), float(np.percentile(us, 99))


def bench_frame(name: str, calls: int, coverage_samples: int) -> dict[str, float]:
    vehicle = load_vehicle(name)
    allocator = ThrustAllocator.from_vehicle(vehicle)
    base = Baselines(allocator)
    rng = np.random.default_rng(7)
    n = allocator.thruster_count
    healthy = np.ones(n, dtype=bool)
    inside = attainable_samples(allocator, healthy, 20 * calls, rng)
    min_norm = inside @ allocator._solution.A.T
    fits = np.all((min_norm <= allocator.high_n) & (min_norm >= allocator.low_n), axis=1)
    unsaturated, saturating = inside[fits][:calls], inside[~fits][:calls]
    unattainable = 3.0 * unsaturated[:calls]
    unattainable = unattainable[[not allocator.allocate(t).attainable for t in unattainable]]

    rows: list[tuple[str, np.ndarray]] = [
        ("ours: healthy, unsaturated", time_calls(allocator.allocate, unsaturated)),
        ("ours: attainable, saturating", time_calls(allocator.allocate, saturating)),
        ("ours: unattainable (scaled)", time_calls(allocator.allocate, unattainable)),
    ]
    masks = [np.arange(n) != k for k in range(n)] + [healthy]

    def switch_cached(tau: np.ndarray) -> None:
        allocator.set_readiness(masks[int(tau[0]) % len(masks)])
        allocator.allocate(tau[1:])

    picks = np.hstack([np.arange(calls)[:, None], unsaturated[:calls] * 0.2])
    rows.append(("ours: mask change (cached)", time_calls(switch_cached, picks)))

    def first_use(tau: np.ndarray) -> None:
        allocator._cache.clear()
        allocator.set_readiness(masks[int(tau[0]) % len(masks)])
        allocator.allocate(tau[1:])

    rows.append(("ours: first call of a new mask", time_calls(first_use, picks[: calls // 5])))
    allocator.set_readiness(healthy)
    for label, method in (("numpy pinv per call", base.pinv),
                          ("pinv + clip", base.pinv_clip),
                          ("uniform scaling (ArduSub)", base.uniform_scaling),
                          ("scipy lsq_linear bounded", base.lsq_linear)):
        rows.append((label, time_calls(method, unsaturated[: calls // 4])))

    batch = np.resize(unsaturated, (20 * calls, 6))
    start = time.perf_counter()
    allocator.allocate_batch(batch)
    batch_rate = len(batch) / (time.perf_counter() - start)
    start = time.perf_counter()
    allocator.allocate_batch(inside[: 2 * calls])
    mixed_rate = 2 * calls / (time.perf_counter() - start)
    start = time.perf_counter()
    for tau in batch[:2000]:
        base.pinv(tau)
    pinv_rate = 2000 / (time.perf_counter() - start)

    pinv_median = summary(dict(rows)["numpy pinv per call"])[0]
    print(f"\n=== {name}: {n} thrusters, blocks "
          + ", ".join(str(len(b.thrusters)) for b in allocator.blocks))
    print(f"{'method':34} {'median µs':>10} {'p99 µs':>10} {'× pinv':>8}")
    for label, us in rows:
        med, p99 = summary(us)
        print(f"{label:34} {med:10.2f} {p99:10.2f} {pinv_median / med:8.1f}")
    print(f"{'batch, unsaturated demands':34} {batch_rate:10.0f} /s "
          f"({batch_rate / pinv_rate:.0f}× pinv per call at {pinv_rate:.0f} /s)")
    print(f"{'batch, uniform in the thrust box':34} {mixed_rate:10.0f} /s "
          f"({100 * (1 - fits.mean()):.0f} % of these saturate the minimum-norm answer)")

    print(f"\ncoverage: share of {coverage_samples} demands inside the attainable set met to "
          "1e-6 relative")
    methods: dict[str, Callable[[np.ndarray], np.ndarray]] = {
        "ours": lambda t: allocator.allocate(t).thrust_n,
        "pinv + clip": base.pinv_clip,
        "uniform scaling": base.uniform_scaling,
        "lsq_linear": base.lsq_linear,
    }
    print(f"{'mask':14}" + "".join(f"{m:>17}" for m in methods))
    worst = 1.0
    for label, ready in [("healthy", healthy)] + [(f"T{k + 1} failed", masks[k])
                                                   for k in range(n)]:
        allocator.set_readiness(ready)
        base.ready = ready
        taus = attainable_samples(allocator, ready, coverage_samples, rng)
        shares = []
        for method in methods.values():
            met = sum(np.linalg.norm(allocator.B @ method(t) - t) <= 1e-6 * np.linalg.norm(t)
                      for t in taus)
            shares.append(met / len(taus))
        worst = min(worst, shares[0])
        print(f"{label:14}" + "".join(f"{100 * s:16.1f}%" for s in shares))
    allocator.set_readiness(healthy)
    return {"healthy": summary(rows[0][1])[0], "saturated": summary(rows[1][1])[0],
            "speedup": pinv_median / summary(rows[0][1])[0], "coverage": worst}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer calls, for a smoke run")
    args = parser.parse_args()
    calls, samples = (400, 200) if args.quick else (4000, 1000)
    results = {name: bench_frame(name, calls, samples) for name in ("ukwial", "bluerov2_heavy")}
    print("\ntargets: healthy ≤ 5 µs median, saturated ≤ 20 µs median, ≥ 10× pinv, 100 % coverage")
    for name, r in results.items():
        print(f"  {name:15} healthy {r['healthy']:.2f} µs {'ok' if r['healthy'] <= 5 else 'MISS'}"
              f" | saturated {r['saturated']:.2f} µs "
              f"{'ok' if r['saturated'] <= 20 else 'MISS'}"
              f" | {r['speedup']:.1f}× pinv {'ok' if r['speedup'] >= 10 else 'MISS'}"
              f" | coverage {100 * r['coverage']:.1f} % {'ok' if r['coverage'] == 1 else 'MISS'}")


if __name__ == "__main__":
    main()
