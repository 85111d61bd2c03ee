"""Benchmark of the vehicle process's stages against the 400 Hz loop's 2.5 ms (DESIGN.md budget).

Run with ``make bench-autopilot`` (or ``python bench/bench_autopilot.py [--quick]``). Each stage
is one function returning its figures, so the loop's stages can add theirs beside it.

Estimator section (:func:`bench_estimator`): the simulator flies a scripted weave in a 0.3 m/s
current; each frame's samples go over real UDP on 127.0.0.1 into the autopilot's SensorLink.
Printed: µs per frame of the sensor link (receive, MAVLink decode, measurement), against its
100 µs budget; µs per predict and per update of each kind; µs per 400 Hz iteration (every
measurement of a frame through ``Estimator.process``: p50, p99, max) against the 300 µs budget;
and, as the baseline measured in the same run, the same updates done the generic way: the
Mahalanobis gate, then filterpy's ``ExtendedKalmanFilter.update`` (what ``NavEKF.gated_update``
replaces), for one update and for the whole iteration.

The machine is shared: medians are the figures to compare; p99 and max show preemption by other
processes (the load average is printed).
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import time
from collections.abc import Callable

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from autopilot import estimator as est_mod
from autopilot.allocation import ThrustAllocator
from autopilot.estimator import Estimator
from autopilot.sensors import Measurement, SensorLink
from hal.vehicle import load_vehicle
from sim_bridge import sensor_link as sim_link
from sim_bridge.current import SeaCurrent
from sim_bridge.sensors import GDYNIA_HARBOUR
from sim_bridge.simulator import Simulator, SimulatorConfig

BUDGET_US = {"sensor link": 100.0, "estimator": 300.0}


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _percentiles(us: np.ndarray) -> str:
    return (f"p50 {np.percentile(us, 50):7.1f}  p99 {np.percentile(us, 99):7.1f}  "
            f"max {us.max():7.1f} µs")


def _weave(t: float, state) -> np.ndarray:
    """τ: surge with a slow weave and yaw, depth held on the truth near 20 m."""
    return np.array([60.0 + 30.0 * math.sin(0.05 * t), 15.0 * math.sin(0.11 * t),
                     17.0 + 200.0 * (20.0 - state[2]) - 300.0 * state[8], 0.0, 0.0,
                     12.0 * math.sin(0.07 * t) - 40.0 * state[11]])


def record_frames(duration_s: float) -> tuple[list[list[Measurement]], np.ndarray]:
    """Fly the weave for ``duration_s``; each frame's measurements as the SensorLink gave them,
    and µs per frame the link spent (receive, decode, parse; the datagrams already waiting)."""
    vehicle = load_vehicle("ukwial")
    sim = Simulator(vehicle, SimulatorConfig(seed=3, eta0=(0.0, 0.0, 20.0, 0.0, 0.0, 0.0),
                                             record_truth=False,
                                             current=SeaCurrent.constant(0.3, 135.0)))
    allocator = ThrustAllocator.from_vehicle(vehicle)
    port = _free_udp_port()
    receiver = SensorLink(f"udpin:127.0.0.1:{port}", *GDYNIA_HARBOUR)
    sender = sim_link.SensorLink(f"udpout:127.0.0.1:{port}")
    frames: list[list[Measurement]] = []
    link_us = []
    clock = time.perf_counter_ns
    try:
        for _ in range(round(duration_s / sim.frame_s)):
            t, state = sim.t_s, sim.plant.state
            sender.send(sim.sense())
            receiver.connection.select(1.0)
            start = clock()
            frames.append(receiver.wait_for_frame(1.0))
            link_us.append((clock() - start) / 1000.0)
            f = allocator.allocate(_weave(t, state)).thrust_n
            sim.step([th.command_for_thrust(x) for th, x in zip(vehicle.thrusters, f,
                                                                 strict=True)])
    finally:
        sender.close()
        receiver.close()
    return frames, np.array(link_us)


def _time(call: Callable[[], object], repeat: int) -> np.ndarray:
    clock = time.perf_counter_ns
    out = np.empty(repeat)
    for i in range(repeat):
        start = clock()
        call()
        out[i] = (clock() - start) / 1000.0
    return out


def _generic_gated_update(kf: est_mod.NavEKF, z: np.ndarray, H: np.ndarray, R: np.ndarray,
                          gate_sigma: float, residual=np.subtract) -> bool:
    """The baseline: gate on S, then filterpy's own ``update`` (and the same finite check)."""
    y = residual(z, H @ kf.x)
    S = H @ kf.P @ H.T + R
    if not (y.T @ np.linalg.solve(S, y)).item() <= gate_sigma * gate_sigma:
        return False
    x, P = kf.x.copy(), kf.P.copy()
    ExtendedKalmanFilter.update(kf, z, lambda _x: H, lambda x_: H @ x_, R=R, residual=residual)
    if not (np.isfinite(kf.x).all() and np.isfinite(kf.P).all()):
        kf.x, kf.P = x, P
        return False
    kf.x[est_mod.PSI, 0] = est_mod.wrap_pi(float(kf.x[est_mod.PSI, 0]))
    return True


class _GenericNavEKF(est_mod.NavEKF):
    """The same filter with the baseline update (for the whole-iteration comparison)."""

    def gated_update(self, z, H, R, gate_sigma, residual=np.subtract) -> bool:
        return _generic_gated_update(self, z, H, R, gate_sigma, residual)


def _iterations(frames: list[list[Measurement]], generic: bool) -> np.ndarray:
    estimator = Estimator()
    if generic:
        kf = _GenericNavEKF()
        kf.x, kf.P, kf.q_diag = estimator.kf.x, estimator.kf.P, estimator.kf.q_diag
        estimator.kf = kf
    clock = time.perf_counter_ns
    out = np.empty(len(frames))
    for i, frame in enumerate(frames):
        start = clock()
        for m in frame:
            estimator.process(m)
        out[i] = (clock() - start) / 1000.0
    return out


def bench_estimator(duration_s: float = 60.0, repeat: int = 5000) -> dict[str, float]:
    """Print and return the estimator's figures (µs; see the module docstring)."""
    frames, link_us = record_frames(duration_s)
    generic_iteration_us = _iterations(frames, generic=True)
    iteration_us = _iterations(frames, generic=False)
    estimator = Estimator()
    for frame in frames:
        for m in frame:
            estimator.process(m)
    kf = estimator.kf

    def predict() -> None:
        kf.set_step(0.0025)
        kf.predict()

    updates = {
        "gyro z (1-D)": (est_mod._H_RATE, estimator._R_rate, np.subtract),
        "heading (1-D)": (est_mod._H_HEADING, np.array([[1e-4]]), est_mod._heading_residual),
        "depth (1-D)": (est_mod._H_DEPTH, estimator._R_depth, np.subtract),
        "DVL (3-D)": (est_mod._H_DVL, np.eye(3) * 0.0025, np.subtract),
        "USBL (2-D)": (est_mod._H_USBL, np.eye(2) * 0.25, np.subtract),
    }
    figures: dict[str, float] = {}
    print(f"estimator over {duration_s:.0f} s of simulated flight ({len(frames)} frames at "
          f"400 Hz; every frame's measurements through Estimator.process); load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    link_p50 = float(np.median(link_us))
    print(f"  sensor link per frame      {_percentiles(link_us)}   "
          f"(p50 = {link_p50 / BUDGET_US['sensor link']:.2f} of its "
          f"{BUDGET_US['sensor link']:.0f} µs budget)")
    predict_us = _time(predict, repeat)
    print(f"  predict                    {_percentiles(predict_us)}")
    figures["predict_us"] = float(np.median(predict_us))
    x0, P0 = kf.x.copy(), kf.P.copy()
    for name, (H, R, residual) in updates.items():
        kf.x, kf.P = x0.copy(), P0.copy()
        z = H @ kf.x
        us = _time(lambda H=H, R=R, z=z, residual=residual: kf.gated_update(z, H, R, 5.0,
                                                                              residual), repeat)
        print(f"  update {name:<19} {_percentiles(us)}")
        figures[f"update {name}"] = float(np.median(us))
    kf.x, kf.P = x0.copy(), P0.copy()
    H, R = est_mod._H_RATE, estimator._R_rate
    z = H @ x0
    generic_us = _time(lambda: _generic_gated_update(kf, z, H, R, 5.0), repeat)
    ours = figures["update gyro z (1-D)"]
    print(f"  baseline update gyro z     {_percentiles(generic_us)}   (gate + filterpy "
          f"EKF.update: {np.median(generic_us) / ours:.2f}x ours)")
    p50 = float(np.median(iteration_us))
    generic_p50 = float(np.median(generic_iteration_us))
    print(f"  400 Hz iteration           {_percentiles(iteration_us)}   (p50 = "
          f"{p50 / BUDGET_US['estimator']:.2f} of the {BUDGET_US['estimator']:.0f} µs budget)")
    print(f"  baseline iteration         {_percentiles(generic_iteration_us)}   (gate + filterpy "
          f"EKF.update: {generic_p50 / p50:.2f}x ours)")
    mean = float(iteration_us.mean())
    figures.update(iteration_mean_us=mean, iteration_p50_us=p50,
                   generic_iteration_p50_us=generic_p50,
                   iteration_p99_us=float(np.percentile(iteration_us, 99)),
                   link_p50_us=link_p50,
                   generic_update_us=float(np.median(generic_us)))
    return figures


def main() -> None:
    """Run every section."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 s of flight, fewer repeats")
    args = parser.parse_args()
    bench_estimator(10.0, 1000) if args.quick else bench_estimator()


if __name__ == "__main__":
    main()
