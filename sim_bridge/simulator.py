"""The simulated vehicle as one object: plant, current, thrusters, faults, sensors and truth.

Imports the other ``sim_bridge`` model modules and ``hal`` (the vehicle description, the
``EscStatus`` record); no links (CAN, MAVLink) and
never ``autopilot``. The drivers (``sim_bridge.drivers``) connect a :class:`Simulator` to the
CAN bus and the sensor link; unit tests and the in-process demo call it directly, through the
same :meth:`Simulator.sense` / :meth:`Simulator.step` the drivers use.

Time: the simulator advances in loop frames of ``1 / loop_rate_hz`` seconds, each made of
``physics_rate_hz / loop_rate_hz`` RK4 steps (an integer). Each frame: the owner reads the
sensors (:meth:`sense`, stamped with the frame's start time), decides the ESC commands and calls
:meth:`step` with them; faults due in a physics step are applied at its start.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from hal.dronecan_codec import EscStatus
from hal.vehicle import VehicleDescription
from sim_bridge.buoyancy import BuoyancyOffset
from sim_bridge.current import SeaCurrent
from sim_bridge.faults import Fault, FaultMode, FaultSchedule, parse_fault
from sim_bridge.plant import Plant, PlantParameters
from sim_bridge.seabed import Seabed
from sim_bridge.sensor_faults import SensorFault
from sim_bridge.sensors import Sample, SensorConfig, SensorSuite
from sim_bridge.thrusters import MotorModel, ThrusterBank
from sim_bridge.truth import TruthRecorder

MIN_PHYSICS_RATE_HZ = 400.0

Controller = Callable[[float, list[Sample]], Sequence[int]]
"""An in-process controller: ``controller(t_s, samples)`` → ESC commands, one per thruster."""


class SimulatorError(ValueError):
    """A simulator configuration or call that cannot be used."""


@dataclass(frozen=True)
class SimulatorConfig:
    """How to run the plant: rates, start, environment, faults, seed and truth recording."""

    physics_rate_hz: float = 400.0
    """RK4 steps per simulated second (≥ 400)."""
    loop_rate_hz: float = 400.0
    """Sensor frames (and lockstep exchanges) per second; divides ``physics_rate_hz``."""
    seed: int = 0
    eta0: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    """Start pose [x, y, z (m, NED), φ, θ, ψ (rad)]."""
    nu0: tuple[float, ...] = (0.0,) * 6
    current: SeaCurrent = field(default_factory=SeaCurrent)
    faults: tuple[Fault, ...] = ()
    sensors: SensorConfig = field(default_factory=SensorConfig)
    sensor_faults: tuple[SensorFault, ...] = ()
    motor: MotorModel = field(default_factory=MotorModel)
    record_truth: bool = True
    truth_every: int = 1
    """Record one physics step in this many."""
    damping_scale: float = 1.0
    """The plant's damping (linear and quadratic) is the description's times this: a plant that
    differs from the model the autopilot reads (mis-calibration tests: 1.1 is 10 % more)."""
    buoyancy: BuoyancyOffset = field(default_factory=BuoyancyOffset)
    """Net buoyancy beyond the description's (N, + up; ``SIM_BUOYANCY``), see
    :mod:`sim_bridge.buoyancy`."""
    model_error: float = 0.0
    """The plant differs from the description the autopilot reads by this share (0.2: 20 %):
    mass and added mass (and the Coriolis terms) × (1 + e), damping × (1 − e); see
    :meth:`sim_bridge.plant.PlantParameters.with_model_error`. Applied on top of
    ``damping_scale``."""
    seabed: Seabed | None = None
    """The seabed (``sim_bridge.seabed``) under the DVL and the echo sounder; None: no seabed
    (the DVL holds lock everywhere, no echo sounder reports)."""

    def __post_init__(self) -> None:
        rate = self.physics_rate_hz
        if not (math.isfinite(rate) and rate >= MIN_PHYSICS_RATE_HZ):
            raise SimulatorError(f"physics rate must be >= {MIN_PHYSICS_RATE_HZ:g} Hz, got "
                                 f"{self.physics_rate_hz}")
        if not 0.0 < self.loop_rate_hz <= self.physics_rate_hz:
            raise SimulatorError(f"loop rate must be in (0, physics rate], got {self.loop_rate_hz}")
        if not (math.isfinite(self.damping_scale) and self.damping_scale > 0.0):
            raise SimulatorError(f"damping scale must be a finite number > 0, got "
                                 f"{self.damping_scale}")
        if not (math.isfinite(self.model_error) and -1.0 < self.model_error < 1.0):
            raise SimulatorError(f"model error must be a finite number in (-1, 1), got "
                                 f"{self.model_error}")
        ratio = self.physics_rate_hz / self.loop_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise SimulatorError(f"physics rate {self.physics_rate_hz:g} Hz must be an integer "
                                 f"multiple of the loop rate {self.loop_rate_hz:g} Hz")

    @property
    def substeps(self) -> int:
        """Physics steps per loop frame."""
        return round(self.physics_rate_hz / self.loop_rate_hz)


class Simulator:
    """One simulated vehicle (see the module docstring). Public state:

    ``t_s`` simulated time (s); ``plant`` (η, ν); ``thrusters`` (rpm, thrust, motor state);
    ``faults`` (mode per thruster); ``sensors``; ``truth`` (None when not recorded);
    ``tau`` the thrusters' τ over the last physics step (the buoyancy offset, applied with it,
    is not in it).
    """

    def __init__(self, vehicle: VehicleDescription, config: SimulatorConfig | None = None) -> None:
        self.vehicle = vehicle
        self.config = c = config or SimulatorConfig()
        self.t_s = 0.0
        self.dt_s = 1.0 / c.physics_rate_hz
        self.frame_s = 1.0 / c.loop_rate_hz
        self._step_count = 0
        self.plant = Plant(PlantParameters.from_vehicle(vehicle).with_damping_scale(
            c.damping_scale).with_model_error(c.model_error), c.eta0, c.nu0)
        self.current = c.current
        self.thrusters = ThrusterBank(vehicle, c.motor)
        self.faults = FaultSchedule(len(vehicle.thrusters), c.faults)
        self.sensors = SensorSuite(c.sensors, c.seed, c.sensor_faults, seabed=c.seabed,
                                   dvl=vehicle.dvl, rangefinder=vehicle.rangefinder)
        self.tau: tuple[float, ...] = (0.0,) * 6
        self._current_ned: tuple[float, float, float] | None = None
        self.truth: TruthRecorder | None = None
        if c.record_truth:
            self.truth = TruthRecorder(
                [t.name for t in vehicle.thrusters],
                {"vehicle": vehicle.name, "seed": c.seed, "physics_rate_hz": c.physics_rate_hz,
                 "loop_rate_hz": c.loop_rate_hz, "eta0": list(c.eta0),
                 "damping_scale": c.damping_scale, "model_error": c.model_error,
                 "seabed": c.seabed.describe() if c.seabed is not None else "none",
                 "buoyancy_steps": [[b.start_s, b.offset_n] for b in c.buoyancy.steps],
                 "current_segments": [[g.start_s, g.speed_m_s, g.direction_deg]
                                      for g in c.current.segments],
                 "sensor_faults": [{"text": f.describe(), "sensor": f.sensor, "mode": f.mode,
                                    "start_s": f.start_s,
                                    "end_s": f.end_s if math.isfinite(f.end_s) else None}
                                   for f in c.sensor_faults],
                 "fault_modes": {m.name.lower(): int(m) for m in FaultMode}},
                every=c.truth_every, seabed=c.seabed)
        self._apply_due_faults()

    def now_s(self) -> float:
        """The simulated time (s): a simulator is the :class:`hal.timing.Clock` of whoever runs
        in lockstep with it in the same process."""
        return self.t_s

    @property
    def modes(self) -> list[FaultMode]:
        """Fault mode of each thruster now, ordered like ``vehicle.thrusters``."""
        return self.faults.modes

    def inject_fault(self, fault: Fault | str, at_s: float | None = None) -> Fault:
        """Schedule a fault at run time: a :class:`Fault` or its text (``3:dead``, thruster
        numbered from 1). ``at_s`` overrides its time; None keeps the fault's own time, or now
        for text without ``@TIME``. Returns the fault as scheduled."""
        if isinstance(fault, str):
            parsed = parse_fault(fault, len(self.vehicle.thrusters))
            if at_s is None and "@" not in fault:
                at_s = self.t_s
            fault = parsed
        if at_s is not None:
            fault = Fault(fault.thruster, fault.mode, max(at_s, 0.0), fault.factor)
        self.faults.add(fault)
        if fault.at_s <= self.t_s:
            self._apply_due_faults()
        return fault

    def _apply_due_faults(self) -> None:
        applied = self.faults.advance(self.t_s)
        if self.truth is not None and applied:
            self.truth.fault_events.extend(fault.describe() for fault in applied)
            self.truth.set_faults(self.faults.modes)

    def sense(self) -> list[Sample]:
        """Sensor samples at the present time (call once per loop frame, before :meth:`step`)."""
        return self.sensors.sample(self.t_s, self.plant.state, self.frame_s,
                                   self.thrusters.battery)

    def step(self, commands: Sequence[int]) -> None:
        """Advance one loop frame with ESC ``commands`` (one per thruster, vehicle order)."""
        plant, thrusters, faults, truth = self.plant, self.thrusters, self.faults, self.truth
        dt = self.dt_s
        for _ in range(self.config.substeps):
            if self.t_s + 1e-12 >= faults.next_at_s:
                self._apply_due_faults()
            current = self.current.velocity_ned(self.t_s)
            if current is not self._current_ned:
                self._current_ned = current
                if truth is not None:
                    truth.set_current(current)
            tau = thrusters.step(commands, faults.modes, faults.factors, dt, self.t_s)
            offset = self.config.buoyancy.at(self.t_s)
            state = plant.step(_with_buoyancy(tau, offset, plant.state) if offset else tau,
                               current, dt)
            self.tau = tau
            self._step_count += 1
            self.t_s = self._step_count * dt
            if truth is not None:
                truth.record(self.t_s, state, tau, thrusters.thrust_n, thrusters.rpm,
                             thrusters.command)

    def run(self, commands: Sequence[int] | None = None, duration_s: float = 1.0,
            controller: Controller | None = None) -> None:
        """Run ``duration_s`` seconds in-process: with fixed ``commands`` (default all zero), or
        asking ``controller(t_s, samples)`` for the commands each frame."""
        fixed = list(commands) if commands is not None else [0] * len(self.vehicle.thrusters)
        for _ in range(round(duration_s / self.frame_s)):
            samples = self.sense()
            self.step(controller(self.t_s, samples) if controller is not None else fixed)

    def telemetry(self, i: int) -> EscStatus:
        """The ``esc.Status`` thruster ``i``'s ESC reports now (see ``sim_bridge.thrusters``)."""
        return self.thrusters.telemetry(i, self.faults.modes[i])


def _with_buoyancy(tau: Sequence[float], offset_n: float, state: Sequence[float]
                   ) -> tuple[float, ...]:
    """τ (body) plus a force of ``offset_n`` (N) up in NED at the centre of gravity, for the
    attitude in ``state`` (η, ν): −offset on NED z rotated into the body (Rᵀ's last column)."""
    phi, theta = state[3], state[4]
    down = -offset_n
    fx = -math.sin(theta) * down
    fy = math.cos(theta) * math.sin(phi) * down
    fz = math.cos(theta) * math.cos(phi) * down
    return (tau[0] + fx, tau[1] + fy, tau[2] + fz, *tau[3:])
