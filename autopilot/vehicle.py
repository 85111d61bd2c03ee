"""The vehicle process's loop: the stages in order, and the step's snapshot.

Imports ``hal`` and ``autopilot``; never ``sim_bridge`` or the links (they reach the loop
through :class:`LinkService`). Every stage is a call into the part that owns it; the parts are
built in one place (:func:`autopilot.build.build_vehicle`) and the commands are the
:class:`~autopilot.vehicle_commands.Commander`'s. One iteration (:meth:`Vehicle.step`):

1. read the sensor link (lockstep: wait for the next HIL_SENSOR; its ``time_usec`` sets the
   clock; wall clock: take what has arrived);
2. drain the CAN telemetry (``Thrusters.poll``), and read the ground-station links (what
   arrived is answered now, so pilot input and commands act in this iteration);
3. estimate (each navigation measurement into the estimator; battery and leak to the
   failsafes; the rangefinder's readings, with the new estimate's depth, to its tracker,
   ``autopilot.rangefinder``, which SURFTRAK reads);
4. mode and guidance → setpoints;
5. control → τ demanded (zero when disarmed);
6. allocate with the readiness mask; what was achieved goes back to the controllers
   (anti-windup, the speed that fits) and to the thrust-limit watch (a DOF cut for more than
   THR_LIM_TIME is said, ``autopilot.thrust_limit``); armed, with the effectiveness estimate
   on, the null-space dither that excites it (``autopilot.health.excitation``: no net τ);
7. exactly one RawCommand through the ``Thrusters`` seam (neutral when disarmed, but for a
   motor test); the same thrusts to the estimator, whose vehicle model predicts the velocity;
8. thruster health (``autopilot.health.merge``): the monitor and the effectiveness fit merged
   into one state per thruster and into the allocator's mask, so the next τ is allocated
   without a failed thruster; a node id the thrusters' bus found sending from two nodes (a
   second simulator on the bus: ``hal.node_conflict``) is said once, CRITICAL;
9. failsafes, and their actions (the Commander's);
10. the ground-station links again: what arrived meanwhile is answered;
11. the step's :class:`~autopilot.snapshot.VehicleSnapshot` published (with the commands just
    taken): the loop log's row and the ground-station links read it, never the Vehicle; the
    links send what is due.

In lockstep every HIL_SENSOR is answered by exactly one RawCommand (the simulator waits for it;
a re-sent copy of frame 0 found queued is not answered again: the run would go one frame off);
on the wall clock :meth:`Vehicle.run` paces the loop at ``SCHED_LOOP_RATE`` with
:class:`hal.timing.Periodic`. Every timer reads the one clock the vehicle is given.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from autopilot.allocation import AllocationError, AllocationResult, ThrustAllocator
from autopilot.control.controller import Controller, Setpoints
from autopilot.events import EventQueue, Severity
from autopilot.failsafe import Failsafes, position_error_m
from autopilot.fence import breach_reason
from autopilot.health.excitation import NullSpaceDither
from autopilot.health.merge import ThrusterHealth
from autopilot.modes.base import ModeContext
from autopilot.params import ParamDef, ParamRegistry
from autopilot.rangefinder import RangeTracker
from autopilot.seams import LinkService, LoopRecorder, NavEstimator, SensorSource
from autopilot.sensors import BatteryMeasurement, LeakMeasurement, RangeMeasurement
from autopilot.snapshot import VehicleSnapshot
from autopilot.thrust_limit import ThrustLimitWatch
from autopilot.vehicle_commands import Commander
from hal.thruster_bus import Thrusters
from hal.timing import Clock, LockstepClock, Periodic

log = logging.getLogger("autopilot")

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("SCHED_LOOP_RATE", 400, 50, 2000, "Hz", "Loop rate on the wall clock",
             integer=True),
)

FRAME_TIMEOUT_S = 0.5
"""Lockstep: wall-clock seconds one :meth:`Vehicle.step` waits for a sensor frame."""
NODE_CONFLICT_TEXT = "CAN node {node_id}: two nodes with one ID"
"""What the pilot is told when two nodes on the thrusters' bus send with one node id."""


class Vehicle:
    """One vehicle's loop. Every part is passed in (built by :func:`autopilot.build.build_vehicle`);
    ``clock`` is the one clock: a :class:`LockstepClock` makes this a lockstep vehicle.
    ``commands`` takes the commands; ``snapshot`` is the latest step's record."""

    def __init__(self, params: ParamRegistry, clock: Clock, *, sensors: SensorSource,
                 thrusters: Thrusters, estimator: NavEstimator, allocator: ThrustAllocator,
                 controller: Controller, health: ThrusterHealth, failsafes: Failsafes,
                 thrust_limit: ThrustLimitWatch, dither: NullSpaceDither, commands: Commander,
                 ctx: ModeContext, events: EventQueue, rangefinder: RangeTracker,
                 recorder: LoopRecorder | None = None) -> None:
        self.params, self.clock = params, clock
        self.lockstep = isinstance(clock, LockstepClock)
        self.sensors, self.thrusters, self.estimator = sensors, thrusters, estimator
        self.allocator, self.controller, self.health = allocator, controller, health
        self.failsafes, self.thrust_limit, self.dither = failsafes, thrust_limit, dither
        self.commands, self.events, self.recorder = commands, events, recorder
        self.rangefinder = rangefinder
        self.links: LinkService | None = None
        self.iterations = 0
        self._ctx = ctx
        self._last_s: float | None = None
        self._stop = threading.Event()
        zeros = (0.0,) * allocator.thruster_count
        self._driven: tuple[tuple[float, ...], bool] = (zeros, False)
        """The thrusts (N) of the last RawCommand and whether they were driven (armed, or a
        motor test while disarmed): what the thruster monitor expects the ESCs to follow."""
        self.snapshot = self._publish(math.nan, Setpoints(), None, zeros,
                                      thrusters.thruster_statuses())

    # --- the loop
    def step(self) -> bool:
        """One iteration (see the module docstring); False when no sensor frame came
        (lockstep only: then nothing is sent)."""
        sensors, commands, ctx = self.sensors, self.commands, self._ctx
        if self.lockstep:
            measurements = sensors.wait_for_frame(FRAME_TIMEOUT_S)
            if sensors.frame_time_s is None or sensors.frame_time_s == self._last_s:
                return False      # none came, or a re-sent copy of the frame answered last
            assert isinstance(self.clock, LockstepClock)
            self.clock.set_s(max(sensors.frame_time_s, self.clock.now_s()))
        else:
            measurements = sensors.poll()
        now = self.clock.now_s()
        dt = (1.0 / float(self.params["SCHED_LOOP_RATE"]) if self._last_s is None
              else max(0.0, now - self._last_s))
        self._last_s = now

        self.thrusters.poll()
        if self.links is not None:
            self.links.receive(now)
        estimate = self._navigate(measurements)
        ctx.now_s, ctx.dt_s, ctx.estimate, ctx.pilot = now, dt, estimate, commands.pilot
        ctx.speed_factor = self.controller.speed_fit.factor
        setpoints = commands.mode.run(ctx)

        armed = commands.armed
        tau = self.controller.compute(setpoints, estimate, dt) if armed else [0.0] * 6
        result = self._allocate(tau)
        demanded, achieved = result.tau_demanded.tolist(), result.tau_achieved.tolist()
        self.controller.feedback(demanded, achieved, dt)
        self.thrust_limit.update(now, demanded, achieved, ctx.axis_max,
                                 self.controller.speed_fit.factor, armed=armed)
        thrusts = tuple((self.dither.apply(now, result.thrust_n, self.allocator.null_space)
                         if armed else result.thrust_n).tolist())
        test = commands.motor_test_thrusts(now, len(thrusts))
        out, driven = (thrusts, armed) if test is None else (tuple(test), True)
        self.thrusters.send_thrusts(list(out), armed=driven)
        self.estimator.thrust(out, driven, self.health.p_diag, self.health.known_n)
        (sent, was_driven), self._driven = self._driven, (out, driven)

        health, escs = self.health, self.thrusters.thruster_statuses()
        if health.update(now, sent, driven=was_driven, armed=armed, estimate=estimate,
                         previous_n=self.snapshot.thrusts_n, statuses=escs,
                         node_statuses=self.thrusters.thruster_node_statuses()):
            ctx.axis_max = self.allocator.dof_reach()
        for node_id in self.thrusters.new_node_conflicts():
            commands.say(Severity.CRITICAL, NODE_CONFLICT_TEXT.format(node_id=node_id))

        mode = commands.mode
        commands.apply(self.failsafes.update(
            now, armed=armed, estimate=estimate, needs_position=mode.needs_position,
            needs_depth=mode.needs_depth, lost_dofs=result.lost_dofs,
            stuck=[i + 1 for i, f in enumerate(health.known_n) if f],
            depth_target_m=setpoints.depth_m,
            position_error_m=position_error_m(estimate, setpoints, mode.track_error_m()),
            fence_breach=breach_reason(estimate, self.params)))
        self.thrusters.publish_node_status(now)
        self.iterations += 1
        if self.links is not None:
            self.links.receive(now)   # what arrived meanwhile acts before the step is published
        self.snapshot = self._publish(now, setpoints, result, thrusts, escs)
        if self.recorder is not None:
            self.recorder.record(self.snapshot)
        if self.links is not None:
            self.links.service(now)
        return True

    def _publish(self, now: float, setpoints: Setpoints, result: AllocationResult | None,
                 thrusts: tuple[float, ...], escs: tuple[Any, ...]) -> VehicleSnapshot:
        commands, health, failsafes = self.commands, self.health, self.failsafes
        return VehicleSnapshot(
            now, self.iterations, self._ctx.estimate, commands.mode.number, commands.mode.name,
            commands.armed, setpoints, result, thrusts, health.states, health.known_n,
            health.ready, health.p_diag, health.report, escs,
            self.thrusters.sent_commands(), failsafes.active, failsafes.last_battery,
            self.thrust_limit.shares, self.controller.speed_fit.factor,
            commands.auto.progress(), self.rangefinder.latest, self.rangefinder.span_m)

    def run(self, stop: threading.Event | None = None,
            until: Callable[[Vehicle], bool] | None = None) -> None:
        """Iterate until ``stop`` is set (or :meth:`stop`) or ``until(self)`` is true; on the
        wall clock at SCHED_LOOP_RATE on the loop's own clock."""
        stop = stop or self._stop
        periodic = None if self.lockstep else Periodic(float(self.params["SCHED_LOOP_RATE"]),
                                                       self.clock.now_s())
        while not stop.is_set() and not (until is not None and until(self)):
            if periodic is not None:
                wait = periodic.next_s - self.clock.now_s()
                if wait > 0.0:
                    time.sleep(wait)
                if not periodic.due(self.clock.now_s()):
                    continue
            self.step()

    def stop(self) -> None:
        """Make :meth:`run` return after the iteration under way."""
        self._stop.set()

    def neutral(self) -> None:
        """Thrusters to neutral now (shutdown): disarm, and send the neutral command."""
        self.commands.disarm()
        self.thrusters.send_neutral()

    def close(self) -> None:
        """Neutral thrusters, then close the links, loop log, sensor link and thrusters."""
        self.neutral()
        if self.links is not None:
            self.links.close()
        if self.recorder is not None:
            self.recorder.close()
        self.sensors.close()
        self.thrusters.close()

    # --- stages
    def _navigate(self, measurements: Iterable[Any]) -> Any:
        process, failsafes = self.estimator.process, self.failsafes
        ranges: list[RangeMeasurement] = []
        for m in measurements:
            if isinstance(m, BatteryMeasurement):
                failsafes.battery(m)
            elif isinstance(m, LeakMeasurement):
                failsafes.leak(m.wet)
            elif isinstance(m, RangeMeasurement):
                ranges.append(m)
            else:
                process(m)
        estimate = self.estimator.estimate()
        for r in ranges:
            self.rangefinder.update(r, estimate.depth_m if estimate.depth_ok else None)
        return estimate

    def _allocate(self, tau: Sequence[float]) -> AllocationResult:
        try:
            if any(self.health.known_n):
                return self.allocator.allocate_with_known(tau, self.health.known_n)
            return self.allocator.allocate(tau)
        except AllocationError as exc:
            self.commands.say(Severity.ERROR, "Control output invalid: thrust 0")
            log.error("allocation refused τ %s: %s", list(tau), exc)
            self.controller.reset()
            return self.allocator.allocate([0.0] * 6)
