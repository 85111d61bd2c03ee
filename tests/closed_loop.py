"""Closed loop in one process: the real simulator (lockstep driver in a thread, simulated ESC
nodes on a ``virtual`` CAN bus, sensor messages over UDP on 127.0.0.1) and the real vehicle
loop (its sensor link, ThrusterBus, allocator, modes, controllers, failsafes) on the same
bus, stepped by the test.

Not a test module: the closed-loop tests import it. ``TruthEstimator`` is a test double of the
estimator seam that reads the simulator's true state (used where a test is about control, not
estimation, and says so); everything else is the real part.
"""

from __future__ import annotations

import itertools
import math
import threading
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from autopilot.build import all_parameters, build_vehicle
from autopilot.estimator import Estimator, EstimatorConfig, NavEstimate
from autopilot.health.thruster_monitor import MonitorConfig, ThrusterMonitor
from autopilot.params import ParamRegistry
from autopilot.sensors import SensorReceiver
from autopilot.vehicle import Vehicle
from hal.can_bus import CanLink
from hal.geodesy import DEFAULT_ORIGIN
from hal.thruster_bus import ThrusterBus
from hal.timing import LockstepClock
from hal.vehicle import load_vehicle
from sim_bridge.buoyancy import BuoyancyOffset, parse_buoyancy
from sim_bridge.current import SeaCurrent
from sim_bridge.drivers import LockstepDriver
from sim_bridge.esc_bus import EscBus
from sim_bridge.faults import parse_fault
from sim_bridge.seabed import parse_seabed
from sim_bridge.sensor_faults import parse_sensor_fault
from sim_bridge.sensor_link import SensorSender
from sim_bridge.sensors import SensorConfig
from sim_bridge.simulator import Simulator, SimulatorConfig
from sim_bridge.thrusters import MotorModel
from tests.ports import free_udp_port

STALLED_FRAMES = 20
"""Consecutive 0.5 s waits for a sensor frame before the simulator counts as stopped (10 s)."""

_channels = itertools.count()


class TruthEstimator:
    """Estimator seam double: the true state of ``sim`` (the sim thread waits while the vehicle
    steps, so the state read is the frame's)."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim

    def process(self, m: Any) -> bool:
        return True

    def thrust(self, *args: Any) -> None:
        """The thrusts commanded: the truth needs none."""

    def estimate(self) -> NavEstimate:
        """The true state as the estimator's record, every health flag set, every σ 0."""
        s, t = self.sim.plant.state, self.sim.t_s
        cn, ce, _ = self.sim.current.velocity_ned(t)
        return NavEstimate(t, s[0], s[1], s[2], s[3], s[4], math.remainder(s[5], 2 * math.pi),
                           s[6], s[7], s[8], s[9], s[10], s[11], cn, ce, position_ok=True,
                           depth_ok=True, heading_ok=True, velocity_ok=True,
                           position_sigma_m=0.0, depth_sigma_m=0.0, heading_sigma_rad=0.0,
                           velocity_sigma_m_s=0.0)


class ClosedLoop:
    """A simulator and a vehicle in lockstep in this process; :meth:`run_until` steps it.

    ``truth_estimator``: the estimate is the true state (:class:`TruthEstimator`), for tests
    about control alone; otherwise the real estimator on the simulator's noisy sensors. The
    thruster monitor is the real one. ``thruster_bus``: the vehicle's ThrusterBus class (a
    subclass may put frames on the bus, :attr:`channel`, before each poll). ``damping_scale``:
    the simulated plant's damping is the description's times this (the autopilot's model is not
    changed: a mis-calibration run); ``model_error`` likewise the plant's mass, added mass and
    Coriolis times 1 + e and damping times 1 − e (``sim_bridge.plant``). ``sensor_faults``: the
    simulator's, in the text form of ``sim_bridge.sensor_faults``. ``buoyancy``: the
    simulator's buoyancy offset steps, in the text form of ``sim_bridge.buoyancy`` (``"10"``,
    ``"-10@20"``). ``seabed``: the simulator's, in the text form of ``sim_bridge.seabed``
    (``"30"``, ``"10,0.1,0"``, a ``.csv`` path; None: no seabed).
    """

    def __init__(self, tmp_path: Path, vehicle: str = "ukwial", *,
                 start: tuple[float, float, float, float] = (10.0, 10.0, 5.0, 0.0),
                 current: tuple[float, float] | None = None, faults: Iterable[str] = (),
                 seed: int = 1, loop_rate_hz: float = 50.0,
                 params: Mapping[str, float] | None = None, log: bool = False,
                 leak_at_s: float = math.inf, battery_mah: float | None = None,
                 truth_estimator: bool = False,
                 thruster_bus: Callable[..., ThrusterBus] = ThrusterBus,
                 damping_scale: float = 1.0, model_error: float = 0.0,
                 sensor_faults: Iterable[str] = (),
                 buoyancy: Iterable[str] = (), seabed: str | None = None) -> None:
        self.description = load_vehicle(vehicle)
        count = len(self.description.thrusters)
        x, y, z, heading_deg = start
        self.sim = Simulator(self.description, SimulatorConfig(
            seed=seed, eta0=(x, y, z, 0.0, 0.0, math.radians(heading_deg)),
            loop_rate_hz=loop_rate_hz,
            current=SeaCurrent.constant(*current) if current else SeaCurrent(),
            faults=tuple(parse_fault(f, count) for f in faults), record_truth=True,
            sensor_faults=tuple(parse_sensor_fault(f) for f in sensor_faults),
            sensors=SensorConfig(leak_at_s=leak_at_s),
            motor=MotorModel(battery_capacity_mah=battery_mah) if battery_mah else MotorModel(),
            damping_scale=damping_scale, model_error=model_error,
            buoyancy=BuoyancyOffset([parse_buoyancy(b) for b in buoyancy]),
            seabed=parse_seabed(seabed) if seabed is not None else None))
        self.channel = channel = f"virtual:closed-loop-{next(_channels)}"
        port = free_udp_port()
        self.clock = LockstepClock()
        self.sensor_link = SensorReceiver(f"udpin:127.0.0.1:{port}",
                                      DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg)
        self.thrusters = thruster_bus(self.description, link=CanLink(channel), clock=self.clock)
        registry = ParamRegistry(all_parameters(), tmp_path / "params.parm")
        for name, value in (params or {}).items():
            registry.set(name, value)
        self.vehicle: Vehicle = build_vehicle(
            self.description, registry, self.clock, sensors=self.sensor_link,
            thrusters=self.thrusters, origin=(DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg),
            estimator=(TruthEstimator(self.sim) if truth_estimator
                       else Estimator(EstimatorConfig.from_params(registry), self.description)),
            monitor=ThrusterMonitor(self.description, MonitorConfig.from_params(registry)),
            log_dir=tmp_path / "log" if log else None)
        self._esc_link = CanLink(channel)
        self.escs = EscBus(self.sim, self._esc_link)
        self._sim_link = SensorSender(f"udpout:127.0.0.1:{port}")
        self.driver = LockstepDriver(self.sim, self.escs, self._sim_link, answer_timeout_s=5.0,
                                     startup_timeout_s=10.0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.driver.run, args=(math.inf, self._stop),
                                        daemon=True)
        self._thread.start()

    def step(self) -> None:
        """One vehicle iteration on the next sensor frame. The simulator's thread shares this
        process (and its GIL) with the loop, so on a busy machine a frame can miss the loop's
        0.5 s wall-clock wait: a few misses in a row are waited out, a silent simulator is not."""
        for _ in range(STALLED_FRAMES):
            if self.vehicle.step():
                return
        raise AssertionError("the simulator stopped sending sensor frames")

    def run_until(self, t_s: float, each: Callable[[Vehicle], None] | None = None) -> None:
        """Step the vehicle until the simulated time reaches ``t_s``; ``each`` after each step."""
        v = self.vehicle
        while self.clock.now_s() < t_s - 1e-9:
            self.step()
            if each is not None:
                each(v)

    def settle(self, limit_s: float = 20.0, sigma_m: float = 0.3) -> float:
        """Step until the estimate is healthy (position, depth, heading) with a position σ below
        ``sigma_m`` (a fresh filter says ok at 2 m); returns that time."""
        v = self.vehicle
        while True:
            self.step()
            e = v.snapshot.estimate
            if e.position_ok and e.depth_ok and e.heading_ok and e.position_sigma_m < sigma_m:
                return self.clock.now_s()
            assert self.clock.now_s() < limit_s, f"estimate not healthy after {limit_s} s: {e}"

    def truth(self) -> dict[str, Any]:
        """Stop the simulator and return the truth it recorded (arrays as
        :mod:`sim_bridge.truth`)."""
        self._stop_sim()
        assert self.sim.truth is not None
        return self.sim.truth.arrays()

    def _stop_sim(self) -> None:
        self._stop.set()
        self.vehicle.step()  # answers the frame the simulator waits on, so it sees the stop
        self._thread.join(timeout=10)
        assert not self._thread.is_alive(), "the simulator thread did not stop"

    def close(self) -> None:
        """Stop the simulator thread, close every link."""
        if self._thread.is_alive():
            self._stop_sim()
        self.vehicle.close()
        self._sim_link.close()
        self._esc_link.close()


