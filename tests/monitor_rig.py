"""A thruster-monitor rig with the real parts in one process, for the tests and the bench.

The simulator's thrusters and fault injection (``sim_bridge.simulator``, ``sim_bridge.thrusters``,
``sim_bridge.faults``) behind real HAL ESC nodes (``sim_bridge.esc_bus`` → ``EscNodeHost``) on a
python-can ``virtual`` bus; on the other end the autopilot's ``hal.thruster_bus.ThrusterBus``
(``EscTelemetry`` inside) and the :class:`~autopilot.health.thruster_monitor.ThrusterMonitor`,
stepped in lockstep at 400 Hz in the order of the vehicle loop. A failed thruster is commanded 0, as
the allocator does with a thruster out of the mask.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from autopilot.health.thruster_monitor import (
    MonitorConfig,
    MonitorReport,
    ThrusterEvent,
    ThrusterMonitor,
)
from hal.can_bus import CanLink
from hal.esc_node import SimulatedEsc
from hal.thruster_bus import ThrusterBus
from hal.vehicle import Thruster, VehicleDescription
from sim_bridge.esc_bus import EscBus
from sim_bridge.simulator import Simulator, SimulatorConfig
from sim_bridge.thrusters import MotorModel

LOOP_RATE_HZ = 400.0
Profile = Callable[[float], Sequence[float]]
"""Thrusts (N, thruster order) the pilot or controller asks for at time t (s)."""
NodeHook = Callable[[float, list[SimulatedEsc]], None]
"""Called each frame after the simulator published its telemetry into the ESC nodes (t, nodes):
to make a node report what no simulated fault makes it report."""

_channels = itertools.count()


def _limit(t: Thruster, ratio: float) -> float:
    """Thrust (N) at ``ratio`` (−1…1) of the thruster's forward / reverse maximum."""
    return ratio * (t.max_forward_n if ratio >= 0.0 else t.max_reverse_n)


def sine_profile(vehicle: VehicleDescription, amplitude: float = 0.8,
                 period_s: float = 4.0) -> Profile:
    """Each thruster i: amplitude · max · sin(2π t / period + φ_i), φ_i spread over a turn
    (reversals through zero, never idle for long)."""
    thrusters = vehicle.thrusters
    phases = [2.0 * math.pi * i / len(thrusters) for i in range(len(thrusters))]
    omega = 2.0 * math.pi / period_s

    def profile(t_s: float) -> list[float]:
        return [_limit(t, amplitude * math.sin(omega * t_s + phi))
                for t, phi in zip(thrusters, phases, strict=True)]

    return profile


def sine_phase_time(vehicle: VehicleDescription, thruster: int, phase: float, after_s: float,
                    period_s: float = 4.0) -> float:
    """First time after ``after_s`` at which thruster ``thruster``'s sine of
    :func:`sine_profile` is at ``phase`` (rad)."""
    phi = 2.0 * math.pi * thruster / len(vehicle.thrusters)
    k = math.ceil(((after_s / period_s) * 2.0 * math.pi + phi - phase) / (2.0 * math.pi))
    return (phase - phi + 2.0 * math.pi * k) * period_s / (2.0 * math.pi)


@dataclass
class _Segment:
    end_s: float
    kind: str
    start: float
    end: float
    period_s: float


def random_profile(vehicle: VehicleDescription, seed: int) -> Profile:
    """Per thruster, a random sequence of 0.3–6 s segments: holds (full forward, full reverse,
    idle or any level), ramps between levels, steps, and sines with reversals through zero.

    The vertical thrusters (direction within 25° of z) share one sequence, so on a frame whose
    vertical thrusters sit symmetric about the centre of gravity (Ukwiał) they only heave and
    the uncontrolled hull does not flip over during a long run.
    """
    rng = np.random.default_rng(seed)
    vertical = [abs(t.direction[2]) > 0.9 for t in vehicle.thrusters]
    channel_of = [vertical.index(True) if v else i for i, v in enumerate(vertical)]
    count = len(vehicle.thrusters)
    segments: list[list[_Segment]] = [[] for _ in range(count)]
    cursor = [0] * count
    level = [0.0] * count

    def extend(i: int, until_s: float) -> None:
        plan = segments[i]
        while not plan or plan[-1].end_s <= until_s:
            start_s = plan[-1].end_s if plan else 0.0
            kind = str(rng.choice(["hold", "ramp", "sine"], p=[0.45, 0.3, 0.25]))
            target = float(rng.choice([1.0, -1.0, 0.0, rng.uniform(-1.0, 1.0)],
                                      p=[0.2, 0.2, 0.2, 0.4]))
            plan.append(_Segment(start_s + float(rng.uniform(0.3, 6.0)), kind, level[i], target,
                                 float(rng.uniform(0.5, 8.0))))
            level[i] = target if kind != "sine" else level[i]

    def ratio(i: int, t_s: float) -> float:
        extend(i, t_s)
        plan = segments[i]
        while plan[cursor[i]].end_s <= t_s:
            cursor[i] += 1
        s = plan[cursor[i]]
        begin_s = plan[cursor[i] - 1].end_s if cursor[i] else 0.0
        if s.kind == "hold":
            return s.end
        if s.kind == "ramp":
            return s.start + (s.end - s.start) * (t_s - begin_s) / (s.end_s - begin_s)
        return max(-1.0, min(1.0, s.start + math.sin(2.0 * math.pi * (t_s - begin_s)
                                                     / s.period_s)))

    def profile(t_s: float) -> list[float]:
        return [_limit(t, ratio(channel_of[i], t_s)) for i, t in enumerate(vehicle.thrusters)]

    return profile


@dataclass
class Rig:
    """Simulator + ESC nodes + ThrusterBus + monitor on one virtual bus (see the module doc)."""

    vehicle: VehicleDescription
    profile: Profile
    config: MonitorConfig = field(default_factory=MonitorConfig)
    motor: MotorModel = field(default_factory=MotorModel)
    node_hook: NodeHook | None = None
    armed: bool = True

    def __post_init__(self) -> None:
        channel = f"virtual:monitor-rig-{next(_channels)}"
        self.sim = Simulator(self.vehicle, SimulatorConfig(
            eta0=(0.0, 0.0, 20.0, 0.0, 0.0, 0.0), record_truth=False,
            loop_rate_hz=LOOP_RATE_HZ, motor=self.motor))
        self.sim_link, self.autopilot_link = CanLink(channel), CanLink(channel)
        self.escs = EscBus(self.sim, self.sim_link)
        self.bus = ThrusterBus(self.vehicle, link=self.autopilot_link, clock=self.sim)
        self.monitor = ThrusterMonitor(self.vehicle, self.config)
        n = len(self.vehicle.thrusters)
        self.thrusts = [0.0] * n
        self.ready = (True,) * n
        self.events: list[ThrusterEvent] = []
        self.report: MonitorReport | None = None

    def step(self) -> MonitorReport:
        """One lockstep frame: ESCs publish and send what is due, the autopilot reads the
        telemetry, runs the monitor on the thrusts it sent last frame, sends this frame's
        thrusts (0 for a thruster out of the mask), and the simulator steps with them."""
        sim, escs, bus = self.sim, self.escs, self.bus
        now_s = sim.now_s()
        escs.publish()
        if self.node_hook is not None:
            self.node_hook(now_s, escs.nodes)
        escs.service(now_s)
        bus.poll(max_frames=1000)
        report = self.monitor.update(now_s, self.thrusts, armed=self.armed,
                                     statuses=bus.thruster_statuses(),
                                     node_statuses=bus.thruster_node_statuses())
        self.report, self.ready = report, report.ready
        self.events.extend(report.events)
        wanted = self.profile(now_s)
        self.thrusts = [f if ok else 0.0 for f, ok in zip(wanted, report.ready, strict=True)]
        count = escs.commands_received
        bus.send_thrusts(self.thrusts, armed=self.armed)
        if not escs.wait_for_command(count, timeout_s=10.0):  # a loaded machine can stall us
            raise RuntimeError("the ESC nodes did not receive the RawCommand")
        commands = escs.commands()
        sim.step(commands)
        return report

    def run(self, seconds: float, until: Callable[[MonitorReport], bool] | None = None) -> bool:
        """Step for ``seconds`` (s of simulated time), or until ``until(report)``; True if
        ``until`` stopped it."""
        for _ in range(round(seconds * LOOP_RATE_HZ)):
            report = self.step()
            if until is not None and until(report):
                return True
        return False

    def close(self) -> None:
        """Release both ends of the bus."""
        self.bus.close()
        self.sim_link.close()


TELEMETRY_MODES = ("telemetry_lost", "esc_offline")
"""Modes the monitor must catch within 100 ms of their signature (300 ms for the others)."""
EXPECTED = {
    "telemetry_lost": (("telemetry_timeout",), "no telemetry for"),
    "esc_offline": (("telemetry_timeout",), "no telemetry for"),
    "dead": (("under_current",), "dead motor"),
    "stalled": (("rpm_not_following",), "jammed"),
    "propeller_lost": (("under_current", "rpm_not_following"), "propeller lost"),
    "stuck": (("rpm_not_following", "rpm_held"), "stuck at"),
}
"""Each detectable fault mode: the rules that may name it and a fragment of its event text."""


@dataclass
class FaultCase:
    """One fault injected on one thruster: when, when its signature began, what the monitor
    said first (None: nothing within the window) and the mask in that same report."""

    mode: str
    thruster: int
    injected_s: float
    onset_s: float | None
    event: ThrusterEvent | None
    ready: tuple[bool, ...]
    events: list[ThrusterEvent]

    @property
    def latency_s(self) -> float | None:
        """Detection time after the signature's onset (s)."""
        if self.event is None or self.onset_s is None:
            return None
        return self.event.time_s - self.onset_s


def run_fault_case(vehicle: VehicleDescription, thruster: int, mode: str, *,
                   config: MonitorConfig | None = None, window_s: float = 3.0,
                   settle_s: float = 1.0, until_first: bool = True,
                   amplitude: float = 0.8) -> FaultCase:
    """Fly :func:`sine_profile` (``amplitude``), inject ``mode`` on ``thruster`` (0-based)
    as its thrust rises through 88 % of the amplitude, and run until the first failure event
    (``until_first``) or for ``window_s``.

    The onset of the signature is the injection for every mode (a ``stuck`` ESC's telemetry is
    normal until the command moves away from the held one, which the sine does at once; the
    ``rpm_held`` rule then needs its window, ``THR_FD_STK_WIN``, filled after the fault).
    """
    config = config or MonitorConfig()
    rig = Rig(vehicle, sine_profile(vehicle, amplitude), config)
    try:
        inject_s = sine_phase_time(vehicle, thruster, math.pi / 2 - 0.5, settle_s)
        rig.run(inject_s - rig.sim.t_s + 0.5 / LOOP_RATE_HZ)
        injected_s = rig.sim.t_s
        rig.sim.inject_fault(f"{thruster + 1}:{mode}")

        def failed(report: MonitorReport) -> bool:
            return until_first and any(e.failed for e in report.events)

        rig.run(window_s, until=failed)
        first = next((e for e in rig.events if e.failed), None)
        assert rig.report is not None
        ready = rig.report.ready if first is not None and until_first else rig.ready
        return FaultCase(mode, thruster, injected_s, injected_s, first, ready,
                         list(rig.events))
    finally:
        rig.close()
