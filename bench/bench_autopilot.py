"""Benchmark of the vehicle process's stages against the 400 Hz loop's 2.5 ms (DESIGN.md budget).

Run with ``make bench-autopilot`` (or ``python bench/bench_autopilot.py [--quick]``). Each stage
is one function returning its figures, so the loop's stages can add theirs beside it.

Estimator section (:func:`bench_estimator`): the simulator flies a scripted weave in a 0.3 m/s
current; each frame's samples go over real UDP on 127.0.0.1 into the autopilot's SensorReceiver.
Printed: µs per frame of the sensor link (receive, MAVLink decode, measurement), against its
100 µs budget; µs per predict and per update of each kind; µs per 400 Hz iteration (every
measurement of a frame through ``Estimator.process``: p50, p99, max) against the 300 µs budget;
and, as the baseline measured in the same run, the same updates done the generic way: the
Mahalanobis gate, then filterpy's ``ExtendedKalmanFilter.update`` (what ``NavEKF.gated_update``
replaces), for one update and for the whole iteration; and the iteration with the vehicle model
predicting surge and sway (the estimator given the description and each frame's thrusts,
``Estimator.thrust`` included in the time) against the random walk (``EK3_VEL_AID`` = 0).

Loop section (:func:`bench_loop`): the whole vehicle (sensor link, estimator, ALT_HOLD,
controllers, allocator, ThrusterBus on a ``virtual`` bus, thruster monitor, failsafes) at
SCHED_LOOP_RATE 400 Hz on the wall clock against the simulator in real time in a thread of the
same process, under SCHED_FIFO as ``python -m autopilot`` runs it (``--priority``). Printed: µs
per stage (each part behind a timing proxy of its seam), loop period
p50/p99 and its error against 2.5 ms (target p99 ≤ 1 ms), CPU of the loop's own thread as a
share of one core (target ≤ 40 %); then the lockstep factor, simulated over wall time, of
``python -m sim_bridge --lockstep`` and ``python -m autopilot --lockstep`` as two processes at
400 Hz over udp_multicast in a network namespace (root; target ≥ 10×).

The machine is shared: medians are the figures to compare; p99 and max show preemption by other
processes (the load average is printed).
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from autopilot import estimator as est_mod
from autopilot.allocation import ThrustAllocator
from autopilot.estimator import Estimator
from autopilot.sensors import Measurement, SensorReceiver
from hal.geodesy import DEFAULT_ORIGIN
from hal.vehicle import load_vehicle
from sim_bridge import sensor_link as sim_link
from sim_bridge.current import SeaCurrent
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


def record_frames(duration_s: float) -> tuple[list[list[Measurement]], np.ndarray,
                                               list[list[float]]]:
    """Fly the weave for ``duration_s``; each frame's measurements as the SensorReceiver gave them,
    µs per frame the link spent (receive, decode, parse; the datagrams already waiting), and
    each frame's thrusts (N)."""
    vehicle = load_vehicle("ukwial")
    sim = Simulator(vehicle, SimulatorConfig(seed=3, eta0=(0.0, 0.0, 20.0, 0.0, 0.0, 0.0),
                                             record_truth=False,
                                             current=SeaCurrent.constant(0.3, 135.0)))
    allocator = ThrustAllocator.from_vehicle(vehicle)
    port = _free_udp_port()
    receiver = SensorReceiver(f"udpin:127.0.0.1:{port}",
                                      DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg)
    sender = sim_link.SensorSender(f"udpout:127.0.0.1:{port}")
    frames: list[list[Measurement]] = []
    thrusts: list[list[float]] = []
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
            thrusts.append(f.tolist())
            sim.step([th.command_for_thrust(x) for th, x in zip(vehicle.thrusters, f,
                                                                 strict=True)])
    finally:
        sender.close()
        receiver.close()
    return frames, np.array(link_us), thrusts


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


def _iterations(frames: list[list[Measurement]], generic: bool,
                thrusts: list[list[float]] | None = None) -> np.ndarray:
    """µs per frame through ``Estimator.process``; with ``thrusts``, the model-aided estimator
    and its ``thrust`` call each frame."""
    estimator = Estimator(vehicle=load_vehicle("ukwial") if thrusts is not None else None)
    ones, zeros = [1.0] * 6, [0.0] * 6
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
        if thrusts is not None:
            estimator.thrust(thrusts[i], True, ones, zeros)
        out[i] = (clock() - start) / 1000.0
    return out


def bench_estimator(duration_s: float = 60.0, repeat: int = 5000) -> dict[str, float]:
    """Print and return the estimator's figures (µs; see the module docstring)."""
    frames, link_us, thrusts = record_frames(duration_s)
    generic_iteration_us = _iterations(frames, generic=True)
    iteration_us = _iterations(frames, generic=False)
    model_iteration_us = _iterations(frames, generic=False, thrusts=thrusts)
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
    model_p50 = float(np.median(model_iteration_us))
    print(f"  model-aided iteration      {_percentiles(model_iteration_us)}   (vehicle model "
          f"predicting u, v, with its thrust input: {model_p50 / p50:.2f}x the random walk; "
          f"p50 = {model_p50 / BUDGET_US['estimator']:.2f} of the budget)")
    mean = float(iteration_us.mean())
    figures.update(iteration_mean_us=mean, iteration_p50_us=p50,
                   generic_iteration_p50_us=generic_p50, model_iteration_p50_us=model_p50,
                   iteration_p99_us=float(np.percentile(iteration_us, 99)),
                   link_p50_us=link_p50,
                   generic_update_us=float(np.median(generic_us)))
    return figures


# --- the vehicle loop (core) -------------------------------------------------------------------

class _Timed:
    """A proxy that adds the wall time (µs) of each call of ``methods`` to ``sink[stage]``."""

    def __init__(self, target, sink: dict, stages: dict[str, str],
                 starts: list[float] | None = None) -> None:
        self._target, self._sink, self._stages = target, sink, stages
        self.starts = starts

    def __getattr__(self, name: str):
        attr = getattr(self._target, name)
        stage = self._stages.get(name)
        if stage is None or not callable(attr):
            return attr
        sink = self._sink

        starts = self.starts

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            if starts is not None:
                starts.append(t0)
            try:
                return attr(*args, **kwargs)
            finally:
                sink.setdefault(stage, []).append((time.perf_counter() - t0) * 1e6)

        return timed


_NETNS_SETUP = (["ip", "link", "set", "lo", "up"], ["ip", "link", "set", "lo", "multicast", "on"],
                ["ip", "route", "add", "224.0.0.0/4", "dev", "lo"])
_GROUP = "udp_multicast:239.74.163.2"


def _netns() -> str | None:
    """A fresh network namespace with multicast on lo (None without root)."""
    import subprocess
    import uuid

    if os.geteuid() != 0:
        return None
    name = f"ukwial-bench-{uuid.uuid4().hex[:6]}"
    subprocess.run(["ip", "netns", "add", name], check=True)
    for step in _NETNS_SETUP:
        subprocess.run(["ip", "netns", "exec", name, *step], check=True)
    return name


def bench_loop(duration_s: float = 10.0) -> None:
    """The vehicle loop at 400 Hz on the wall clock against the simulator in real time: as its
    own process over udp_multicast in a network namespace when run as root, else in a thread of
    this process (whose share of the interpreter then shows in the figures); µs per stage, loop
    period p50/p99, CPU % of one core of the loop's thread; then the lockstep factor with sim
    and autopilot as two processes."""
    import subprocess

    ns = _netns()
    if ns is None:
        _measure_loop(duration_s, None)
    else:
        run = ["ip", "netns", "exec", ns]
        try:
            port = 14600
            sim = subprocess.Popen(run + [sys.executable, "-m", "sim_bridge", "--can", _GROUP,
                                          "--sensor-link", f"udpout:127.0.0.1:{port}",
                                          "--start", "10,10,5,0", "--log-level", "WARNING",
                                          "--duration", str(duration_s + 10.0)])
            subprocess.run(run + [sys.executable, __file__, "--loop-child", str(duration_s),
                                  "--port", str(port)], check=False)
            sim.terminate()
            sim.wait(timeout=30)
        finally:
            subprocess.run(["ip", "netns", "delete", ns], check=False)
    _lockstep_two_processes()


def _measure_loop(duration_s: float, port: int | None) -> None:
    """The loop's figures; ``port``: the sensor link of a simulator running elsewhere (on
    udp_multicast), None: run one in a thread here on a virtual bus."""
    import statistics
    import threading

    from autopilot.build import all_parameters, build_vehicle
    from autopilot.estimator import EstimatorConfig
    from autopilot.health.thruster_monitor import MonitorConfig, ThrusterMonitor
    from autopilot.params import ParamRegistry
    from autopilot.sensors import SensorReceiver
    from hal.can_bus import CanLink
    from hal.realtime import enter_realtime
    from hal.thruster_bus import ThrusterBus
    from hal.timing import WallClock
    from hal.vehicle import load_vehicle
    from sim_bridge.drivers import RealTimeDriver
    from sim_bridge.esc_bus import EscBus
    from sim_bridge.sensor_link import SensorSender
    from sim_bridge.simulator import Simulator, SimulatorConfig

    where = "simulator in its own process" if port is not None else "simulator in a thread"
    print(f"\n== vehicle loop: 400 Hz wall clock, {duration_s:g} s, ukwial in ALT_HOLD, "
          f"{where} ==")
    desc = load_vehicle("ukwial")
    clock = WallClock()
    stop = threading.Event()
    thread = None
    if port is None:
        port = _free_udp_port()
        channel = "virtual:bench-loop"
        sim = Simulator(desc, SimulatorConfig(eta0=(10.0, 10.0, 5.0, 0.0, 0.0, 0.0),
                                              record_truth=False))
        escs = EscBus(sim, CanLink(channel))
        sim_link = SensorSender(f"udpout:127.0.0.1:{port}")
        driver = RealTimeDriver(sim, escs, sim_link)
        thread = threading.Thread(target=driver.run, args=(duration_s + 3.0, stop), daemon=True)
    else:
        channel = _GROUP
    sensors = SensorReceiver(f"udpin:127.0.0.1:{port}",
                                      DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg)
    thrusters = ThrusterBus(desc, channel, clock=clock)
    if thread is not None:
        thread.start()
    params = ParamRegistry(all_parameters())
    params.set("FS_PILOT_INPUT", 0)
    stage: dict[str, list[float]] = {}
    starts: list[float] = []
    est = Estimator(EstimatorConfig.from_params(params), desc)
    v = build_vehicle(desc, params, clock, origin=(DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg),
                      sensors=_Timed(sensors, stage, {"poll": "sensor parse"}, starts),
                      thrusters=_Timed(thrusters, stage, {"poll": "telemetry decode",
                                                          "send_thrusts": "CAN send"}),
                      estimator=_Timed(est, stage, {"process": "estimator update",
                                                    "thrust": "estimator thrust",
                                                    "estimate": "estimator predict/estimate"}),
                      monitor=_Timed(ThrusterMonitor(desc, MonitorConfig.from_params(params)),
                                     stage, {"update": "thruster monitor"}))
    # the loop's own parts behind the same proxies (typed as what they stand in for)
    proxies: dict[str, Any] = {
        "allocator": _Timed(v.allocator, stage, {"allocate": "allocation"}),
        "controller": _Timed(v.controller, stage, {"compute": "control"}),
        "failsafes": _Timed(v.failsafes, stage, {"update": "failsafes"})}
    v.allocator, v.controller, v.failsafes = (proxies["allocator"], proxies["controller"],
                                              proxies["failsafes"])
    print(f"loop scheduling (as python -m autopilot on the wall clock): {enter_realtime()}")
    deadline = clock.now_s() + 1.0
    v.run(until=lambda v: clock.now_s() >= deadline)
    v.commands.set_mode("ALT_HOLD")
    v.commands.arm()
    starts.clear()
    stage.clear()
    cpu0, wall0 = time.thread_time(), time.perf_counter()
    deadline = clock.now_s() + duration_s
    v.run(until=lambda v: clock.now_s() >= deadline)
    cpu, wall = time.thread_time() - cpu0, time.perf_counter() - wall0
    stop.set()
    v.close()
    if thread is not None:
        thread.join()
        sim_link.close()
        escs.link.close()
    per_iter = len(starts)
    print(f"{'stage':28s} {'calls/iter':>10s} {'µs p50':>8s} {'µs p99':>8s} {'µs/iter':>8s}")
    total = 0.0
    for name, values in sorted(stage.items(), key=lambda kv: -sum(kv[1])):
        values.sort()
        share = sum(values) / per_iter
        total += share
        print(f"{name:28s} {len(values) / per_iter:10.2f} {values[len(values) // 2]:8.1f} "
              f"{values[int(len(values) * 0.99)]:8.1f} {share:8.1f}")
    print(f"{'all stages':28s} {'':10s} {'':8s} {'':8s} {total:8.1f}")
    periods = sorted((b - a) * 1e3 for a, b in zip(starts, starts[1:], strict=False))
    errors = sorted(abs(p - 2.5) for p in periods)
    print(f"loop period ms: p50 {periods[len(periods) // 2]:.3f}  p99 "
          f"{periods[int(len(periods) * 0.99)]:.3f}  (target 2.500); |error| p99 "
          f"{errors[int(len(errors) * 0.99)]:.3f} ms (target ≤ 1)")
    print(f"iterations {per_iter} in {wall:.2f} s ({per_iter / wall:.1f} Hz); CPU of the loop's "
          f"thread {100 * cpu / wall:.1f} % of one core (target ≤ 40 %); mean "
          f"{statistics.mean(periods):.3f} ms")


def _lockstep_two_processes(sim_s: float = 20.0) -> None:
    """Simulated/wall time of ``python -m sim_bridge --lockstep`` with ``python -m autopilot
    --lockstep`` (400 Hz frames) over udp_multicast in a fresh network namespace."""
    import re
    import signal
    import subprocess
    import tempfile

    print(f"\n== lockstep, two processes, 400 Hz, {sim_s:g} s simulated ==")
    ns = _netns()
    if ns is None:
        print("skipped: needs root for a network namespace (udp_multicast stays inside it)")
        return
    run = ["ip", "netns", "exec", ns]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            can = _GROUP
            ap = subprocess.Popen(run + [sys.executable, "-m", "autopilot", "--lockstep",
                                         "--can", can, "--params", f"{tmp}/p.parm",
                                         "--mode", "ALT_HOLD", "--arm",
                                         "--set", "FS_PILOT_INPUT=0", "--log-level", "WARNING"],
                                  stderr=subprocess.PIPE, text=True)
            sim = subprocess.run(run + [sys.executable, "-m", "sim_bridge", "--lockstep",
                                        "--can", can, "--start", "10,10,5,0",
                                        "--duration", str(sim_s)],
                                 capture_output=True, text=True, timeout=600)
            ap.send_signal(signal.SIGTERM)
            ap.wait(timeout=30)
        m = re.search(r"ran ([\d.]+) s simulated in ([\d.]+) s wall \((\d+) frames, (\d+) "
                      r"answered, (\d+) unanswered; ([\d.]+) s waiting", sim.stderr)
        if m is None:
            print("no result:", sim.stderr.strip().splitlines()[-3:])
            return
        simulated, wall, frames, answered, missed, startup = m.groups()
        factor = float(simulated) / float(wall)
        print(f"{simulated} s simulated in {wall} s wall (after {startup} s start-up): "
              f"{factor:.2f}x real time (target ≥ 10x); {answered}/{frames} frames answered, "
              f"{missed} unanswered; autopilot exit {ap.returncode}")
    finally:
        subprocess.run(["ip", "netns", "delete", ns], check=False)


def main() -> None:
    """Run every section."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 s of flight, fewer repeats")
    parser.add_argument("--loop-child", type=float, metavar="S", help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.loop_child is not None:        # the loop section's measuring process (in a netns)
        _measure_loop(args.loop_child, args.port)
        return
    bench_estimator(10.0, 1000) if args.quick else bench_estimator()
    bench_loop(5.0 if args.quick else 20.0)


if __name__ == "__main__":
    main()
