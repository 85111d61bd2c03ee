"""The vehicle process's loop: the stages in order, and the Python API ground stations drive.

Imports ``hal`` and ``autopilot``; never ``sim_bridge``. No maths here: every stage is a call
into the part that owns it. One iteration (:meth:`Vehicle.step`):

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
   motor test);
8. the thruster monitor on the telemetry, and the effectiveness estimate on the motion, merged
   into one state per thruster (``autopilot.health.state``); a failed thruster leaves the mask
   now, so the next τ is allocated without it (a stuck one's known force taken off τ first), and
   a degraded one is allocated with its effectiveness (P = diag(e),
   ``autopilot.health.effectiveness``); a telemetry gap on every ESC at once is said once and
   changes nothing; a node id the thrusters' bus found sending from two nodes (a second
   simulator on the bus: ``hal.node_conflict``) is said once, CRITICAL;
9. failsafes, and their actions;
10. the loop log row;
11. the ground-station links again: what arrived meanwhile is answered, what is due is sent.

In lockstep every HIL_SENSOR is answered by exactly one RawCommand (the simulator waits for it);
on the wall clock :meth:`Vehicle.run` paces the loop at ``SCHED_LOOP_RATE`` with
:class:`hal.timing.Periodic`. Every timer reads the one clock the vehicle is given.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from typing import Any, Protocol

from autopilot.allocation import AllocationError, AllocationResult, ThrustAllocator
from autopilot.control.controller import ControlConfig, Controller, Setpoints
from autopilot.events import EventQueue, Severity
from autopilot.failsafe import Action, FailsafeConfig, Failsafes
from autopilot.fence import Refusal, breach, mission_outside_fence
from autopilot.health.effectiveness import (
    EffectivenessConfig,
    EffectivenessEstimator,
    judged_thrusters,
)
from autopilot.health.excitation import NullSpaceDither, dither_share
from autopilot.health.state import HEALTHY, Condition, ThrusterState, with_effectiveness
from autopilot.joystick import Joystick, JoystickConfig
from autopilot.modes import MODE_NUMBERS
from autopilot.modes.auto import Auto
from autopilot.modes.base import GuidedTarget, Mode, ModeConfig, ModeContext, PilotInput
from autopilot.params import ParamDef, ParamRegistry
from autopilot.rangefinder import RangefinderConfig, RangeTracker
from autopilot.result import Result
from autopilot.sensors import BatteryMeasurement, LeakMeasurement, RangeMeasurement
from autopilot.thrust_limit import ThrustLimitConfig, ThrustLimitWatch
from hal.thruster_bus import Thrusters
from hal.timing import Clock, LockstepClock, Periodic
from hal.vehicle import DOF_NAMES, VehicleDescription
from mission.geodesy import DEFAULT_ORIGIN, GeodeticOrigin, local_ned
from mission.items import ACCEPTED, validate_mission

log = logging.getLogger("autopilot")

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("SCHED_LOOP_RATE", 400, 50, 2000, "Hz", "Loop rate on the wall clock",
             integer=True),
)

FRAME_TIMEOUT_S = 0.5
"""Lockstep: wall-clock seconds one :meth:`Vehicle.step` waits for a sensor frame."""
MISSION_REPLACED_TEXT = "Mission replaced in flight: flown from next start"
"""What the pilot is told when a mission arrives while AUTO flies armed (a STATUSTEXT: ≤ 50)."""
NODE_CONFLICT_TEXT = "CAN node {node_id}: two nodes with one ID"
"""What the pilot is told when two nodes on the thrusters' bus send with one node id."""


class SensorSource(Protocol):
    """The sensor link as the loop uses it (:class:`autopilot.sensors.SensorReceiver`)."""

    frame_time_s: float | None

    def poll(self) -> list[Any]: ...

    def wait_for_frame(self, timeout_s: float) -> list[Any]: ...

    def close(self) -> None: ...


class NavEstimator(Protocol):
    """The estimator as the loop uses it (:class:`autopilot.estimator.Estimator`)."""

    def process(self, m: Any) -> bool: ...

    def estimate(self) -> Any: ...


class Monitor(Protocol):
    """The thruster monitor as the loop uses it (:class:`autopilot.health.thruster_monitor`)."""

    def update(self, now_s: float, thrusts_n: Sequence[float], *, armed: bool,
               statuses: Sequence[Any], node_statuses: Sequence[Any]) -> Any: ...

    def disarmed(self, now_s: float) -> None: ...

    def detected_failures(self) -> tuple[str | None, ...]: ...

    @property
    def telemetry_lost(self) -> bool: ...


class LinkService(Protocol):
    """The ground-station links as the loop uses them (:class:`autopilot.links.gcs.GcsStage`)."""

    def receive(self, now_s: float) -> None: ...

    def service(self, now_s: float) -> None: ...

    def close(self) -> None: ...


class LoopRecorder(Protocol):
    """Where the loop writes one row per iteration (:class:`autopilot.loop_log.LoopLog`)."""

    def record(self, vehicle: Vehicle, setpoints: Setpoints, result: AllocationResult) -> None:
        ...

    def close(self) -> None: ...


class Vehicle:
    """One vehicle's loop and its API (arm, disarm, set_mode, pilot_input, missions, guided).

    Every part is passed in (built by :func:`autopilot.build.build_vehicle`); ``clock`` is the
    one clock: a :class:`LockstepClock` makes this a lockstep vehicle.
    """

    def __init__(self, description: VehicleDescription, params: ParamRegistry, clock: Clock, *,
                 sensors: SensorSource, thrusters: Thrusters, estimator: NavEstimator,
                 monitor: Monitor, allocator: ThrustAllocator, modes: dict[int, Mode],
                 origin: GeodeticOrigin = DEFAULT_ORIGIN, events: EventQueue | None = None,
                 recorder: LoopRecorder | None = None,
                 effectiveness: EffectivenessEstimator | None = None,
                 rangefinder: RangeTracker | None = None) -> None:
        self.description = description
        self.params = params
        self.clock = clock
        self.lockstep = isinstance(clock, LockstepClock)
        self.sensors = sensors
        self.thrusters = thrusters
        self.estimator = estimator
        self.monitor = monitor
        self.allocator = allocator
        self.modes = modes
        self.origin = origin
        self.events = events if events is not None else EventQueue()
        self.recorder = recorder
        self.effectiveness = (effectiveness if effectiveness is not None else
                              EffectivenessEstimator(description,
                                                     EffectivenessConfig.from_params(params)))
        self.effectiveness_report = self.effectiveness.report
        self.rangefinder = rangefinder or RangeTracker(RangefinderConfig.from_params(params),
                                                       clock)
        """The downward rangefinder's readings and health (the one the modes were built with)."""
        self.dither = NullSpaceDither(judged_thrusters(description), allocator.low_n,
                                      allocator.high_n,
                                      dither_share(params, self.effectiveness.config.enable))
        controllable = [name not in allocator.uncontrolled_dofs for name in DOF_NAMES]
        self.controller = Controller(description, ControlConfig.from_params(params),
                                     controllable)
        self.failsafes = Failsafes(FailsafeConfig.from_params(params), self.events)
        self.thrust_limit = ThrustLimitWatch(ThrustLimitConfig.from_params(params), self.events)
        self.joystick = Joystick(JoystickConfig.from_params(params))
        self.mode_config = replace(ModeConfig.from_params(params), pilot_gain=self.joystick.gain)
        params.on_change(self._param_changed)
        self.armed = False
        self.iterations = 0
        self.pilot = PilotInput()
        self.guided: GuidedTarget | None = None
        self.ready = tuple(bool(r) for r in allocator.readiness)
        self.thruster_states: tuple[ThrusterState, ...] = (HEALTHY,) * allocator.thruster_count
        """Each thruster's health (``autopilot.health.state``), as of the latest iteration."""
        self.known_n = (0.0,) * allocator.thruster_count
        """The known force (N) of each failed thruster that still pushes (a stuck one)."""
        self.thrusts_n: tuple[float, ...] = (0.0,) * allocator.thruster_count
        self.setpoints = Setpoints()
        self.result: AllocationResult | None = None
        self.axis_max = self.allocator.dof_reach()
        self._last_s: float | None = None
        self._estimate = estimator.estimate()
        self._mode = modes[MODE_NUMBERS["MANUAL"]]
        self._ctx = ModeContext(clock.now_s(), 0.0, self._estimate, self.pilot,
                                self.mode_config, self.axis_max, self.events,
                                thrust_lag_s=max(t.time_constant_s
                                                 for t in description.thrusters))
        self._stop = threading.Event()
        self.links: LinkService | None = None
        self._motor_test: tuple[int, float, float] | None = None
        self._driven: tuple[tuple[float, ...], bool] = (self.thrusts_n, False)
        """The thrusts (N) of the last RawCommand and whether they were driven (armed, or a
        motor test while disarmed): what the thruster monitor expects the ESCs to follow."""

    # --- state the ground station reads
    @property
    def estimate(self) -> Any:
        """The latest NavEstimate."""
        return self._estimate

    @property
    def time_s(self) -> float:
        """The loop clock's time at the start of the latest iteration (s; NaN before the first)."""
        return math.nan if self._last_s is None else self._last_s

    @property
    def mode(self) -> Mode:
        """The mode flown now (``.name``, ``.number`` as ArduSub's)."""
        return self._mode

    @property
    def auto(self) -> Auto:
        """The AUTO mode (its ``runner`` has the mission progress)."""
        mode = self.modes[MODE_NUMBERS["AUTO"]]
        assert isinstance(mode, Auto)
        return mode

    # --- commands (the MAVLink layer calls these)
    def arming_refusal(self) -> str | None:
        """Why :meth:`arm` would refuse now (pre-arm checks: the mode's estimate, a leak, a
        thruster the monitor found failed), or None; asks, changes nothing, says nothing."""
        reason = self._mode.refusal(self._estimate)
        if reason is None and "leak" in self.failsafes.active:
            reason = "leak detected"
        if reason is None:
            reason = next((text for text in self.monitor.detected_failures() if text), None)
        if reason is None and self.monitor.telemetry_lost:
            reason = "no ESC telemetry"
        return reason

    def arm(self, force: bool = False) -> Result:
        """Arm; refused (unless ``force``) for the reason :meth:`arming_refusal` gives."""
        if self.armed:
            return Result(True, "already armed")
        if not force:
            reason = self.arming_refusal()
            if reason is not None:
                self.say(Severity.WARNING, f"Arming refused: {reason}")
                return Result(False, reason)
        self.armed = True
        self.controller.reset()
        self._enter(self._mode)
        self.say(Severity.INFO, "Armed")
        return Result(True)

    def disarm(self, force: bool = False) -> Result:
        """Disarm (always allowed; ``force`` is accepted for the MAVLink call): thrusters to
        neutral from this iteration on."""
        if not self.armed:
            return Result(True, "already disarmed")
        self.armed = False
        self.monitor.disarmed(self.clock.now_s())
        self.effectiveness.disarmed()
        self.controller.reset()
        self.say(Severity.INFO, "Disarmed")
        return Result(True)

    def set_mode(self, mode: int | str) -> Result:
        """Switch to ``mode`` (ArduSub number or name); refused with the reason when the mode's
        estimate or mission is missing; the vehicle then stays in its mode."""
        number = MODE_NUMBERS.get(mode.upper()) if isinstance(mode, str) else mode
        target = self.modes.get(number) if number is not None else None
        if target is None:
            reason = f"no mode {mode!r}"
            self.say(Severity.WARNING, f"Mode change refused: {reason}")
            return Result(False, reason)
        refusal = target.refusal(self._estimate)
        if refusal is not None:
            self.say(Severity.WARNING, refusal)
            return Result(False, refusal)
        self._mode.exit(self._ctx)
        self._mode = target
        self.controller.reset()
        self._enter(target)
        self.say(Severity.INFO, f"Mode {target.name}")
        return Result(True)

    def pilot_input(self, x: float, y: float, z: float, r: float, buttons: int = 0,
                    pitch: float = 0.0, roll: float = 0.0) -> None:
        """MANUAL_CONTROL as ArduSub reads it (x, y, r −1000…1000; z 0…1000, 500 neutral; the
        buttons, bits 0…31, through :class:`~autopilot.joystick.Joystick`, its input hold
        added; ``pitch`` and ``roll`` its ``s`` and ``t``, 0 where absent)."""
        now = self.clock.now_s()
        self.joystick.update(int(buttons), int(x), int(y), int(z), self)
        if self.joystick.gain != self.mode_config.pilot_gain:
            self._use_gain()
        x, y, z = self.joystick.sticks(int(x), int(y), int(z))
        self.pilot = PilotInput.from_manual_control(x, y, z, r, buttons, now, pitch, roll)
        self.failsafes.pilot_input(now)

    def gcs_heartbeat(self, now_s: float | None = None) -> None:
        """A ground station's HEARTBEAT arrived at ``now_s`` (default: now on the loop's clock;
        FS_GCS_*)."""
        self.failsafes.gcs_heartbeat(self.clock.now_s() if now_s is None else now_s)

    def mission_refusal(self, mission: Any) -> Refusal | None:
        """Why ``mission`` cannot be flown, as (MAV_MISSION_RESULT, reason, item index): an
        item that is no valid mission item, or one outside the fence (:mod:`autopilot.fence`);
        None when it can. Asks, changes nothing, says nothing."""
        code, reason, index = validate_mission(mission)
        if code != ACCEPTED:
            return code, reason, index
        return mission_outside_fence(mission.items, self.auto.to_local, self.params)

    def load_mission(self, mission: Any) -> Result:
        """Store ``mission`` (a ``mission.items.Mission``, item 0 home) for AUTO; every item is
        validated first (:meth:`mission_refusal`: the items, the fence) and a bad one refuses
        the whole mission. One loaded while AUTO flies armed is said as
        :data:`MISSION_REPLACED_TEXT` (a warning): the run in progress goes on, the new mission
        is flown from AUTO's next start."""
        refusal = self.mission_refusal(mission)
        if refusal is not None or len(mission.items) < 2:
            text = f"item {refusal[2]}: {refusal[1]}" if refusal else "no items after home"
            self.say(Severity.WARNING, f"Mission refused: {text}")
            return Result(False, text)
        flying = self.armed and self._mode is self.auto
        self.auto.load(mission)
        self.say(Severity.INFO, f"Mission of {max(0, len(mission.items) - 1)} items loaded")
        if flying:
            # the run in progress goes on; AUTO's next entry (or MISSION_START) flies the new one
            self.say(Severity.WARNING, MISSION_REPLACED_TEXT)
        return Result(True)

    def start_mission(self, first_item: int = 0) -> Result:
        """MISSION_START: fly the mission from item 1 (enters AUTO, or restarts it); the
        MAVLink ``first_item`` is accepted and the run starts at item 1 as ArduSub's does."""
        if self._mode is self.auto:
            self.auto.enter(self._ctx)
            self.say(Severity.INFO, "Mission restarted")
            return Result(True)
        return self.set_mode("AUTO")

    def set_guided_target(self, north_m: float, east_m: float, depth_m: float,
                          yaw_rad: float | None = None) -> Result:
        """GUIDED's goal (m NED about the origin, heading rad or None to keep)."""
        values = (north_m, east_m, depth_m) + ((yaw_rad,) if yaw_rad is not None else ())
        if not all(math.isfinite(v) for v in values) or depth_m < 0.0:
            return Result(False, f"guided target {values} is not finite or above the surface")
        self.guided = GuidedTarget(north_m, east_m, depth_m, yaw_rad)
        return Result(True)

    def set_position_target(self, north_m: float | None, east_m: float | None,
                            depth_m: float | None, yaw_rad: float | None) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET in GUIDED: each None keeps that
        part of the present target (or of the estimate); False outside GUIDED or when bad."""
        if self._mode.number != MODE_NUMBERS["GUIDED"]:
            return False
        e, g = self._estimate, self.guided
        n = north_m if north_m is not None else (g.north_m if g else e.north_m)
        ea = east_m if east_m is not None else (g.east_m if g else e.east_m)
        d = depth_m if depth_m is not None else (g.depth_m if g else e.depth_m)
        yaw = yaw_rad if yaw_rad is not None else (g.yaw_rad if g else None)
        return self.set_guided_target(n, ea, d, yaw).accepted

    def set_global_target(self, lat_deg: float, lon_deg: float, depth_m: float | None,
                          yaw_rad: float | None) -> bool:
        """SET_POSITION_TARGET_GLOBAL_INT in GUIDED (latitude/longitude about the origin)."""
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            return False
        north, east, _ = local_ned(lat_deg, lon_deg, 0.0, self.origin)
        return self.set_position_target(north, east, depth_m, yaw_rad)

    def change_speed(self, speed_m_s: float) -> Result:
        """DO_CHANGE_SPEED: the speed of AUTO's legs from now on (m/s)."""
        if not (math.isfinite(speed_m_s) and 0.0 < speed_m_s <= 10.0):
            return Result(False, f"speed {speed_m_s} m/s not in (0, 10]")
        runner = self.auto.runner
        if self._mode is not self.auto or runner is None:
            return Result(False, "not in AUTO")
        runner.set_speed(speed_m_s)
        return Result(True)

    def condition_yaw(self, heading_deg: float, rate_deg_s: float, direction: int,
                      relative: bool) -> Result:
        """CONDITION_YAW in AUTO (held until a waypoint gives its heading) or GUIDED."""
        if not math.isfinite(heading_deg):
            return Result(False, f"heading {heading_deg} is not finite")
        turn = math.radians(heading_deg) * (-1.0 if relative and direction == -1 else 1.0)
        yaw = self._estimate.yaw_rad + turn if relative else math.radians(heading_deg)
        runner = self.auto.runner
        if self._mode is self.auto and runner is not None:
            runner.set_heading(yaw)
            return Result(True)
        if self.set_position_target(None, None, None, yaw):
            return Result(True)
        return Result(False, "not in AUTO or GUIDED")

    def motor_test(self, thruster: int, throttle: float, duration_s: float) -> Result:
        """DO_MOTOR_TEST: thruster ``thruster`` (0-based) at ``throttle`` (−1…1 of its limit
        that way) for ``duration_s`` on the loop's clock; only while disarmed (arming ends it)."""
        if self.armed:
            return Result(False, "vehicle is armed")
        if not (0 <= thruster < len(self.description.thrusters) and math.isfinite(throttle)
                and -1.0 <= throttle <= 1.0 and math.isfinite(duration_s) and duration_s > 0):
            return Result(False, f"thruster {thruster + 1}, throttle {throttle}, "
                                 f"{duration_s} s out of range")
        t = self.description.thrusters[thruster]
        thrust = throttle * (t.max_forward_n if throttle >= 0 else t.max_reverse_n)
        self._motor_test = (thruster, thrust, self.clock.now_s() + duration_s)
        self.say(Severity.INFO, f"Motor test: thruster {thruster + 1} {throttle:+.0%}")
        return Result(True)

    def _send(self, thrusts: list[float], now: float) -> tuple[tuple[float, ...], bool]:
        """The iteration's one RawCommand: the thrusts, or a motor test's while disarmed.
        Returns the thrusts sent (N) and whether they were driven (else neutral went out)."""
        test = self._motor_test
        if test is not None and (self.armed or now >= test[2]):
            self._motor_test = test = None
        if test is None:
            self.thrusters.send_thrusts(thrusts, armed=self.armed)
            return tuple(thrusts), self.armed
        single = [0.0] * len(thrusts)
        single[test[0]] = test[1]
        self.thrusters.send_thrusts(single, armed=True)
        return tuple(single), True

    # --- the loop
    def step(self) -> bool:
        """One iteration (see the module docstring); False when no sensor frame came
        (lockstep only: then nothing is sent)."""
        sensors = self.sensors
        if self.lockstep:
            measurements = sensors.wait_for_frame(FRAME_TIMEOUT_S)
            if sensors.frame_time_s is None:
                return False
            assert isinstance(self.clock, LockstepClock)
            if sensors.frame_time_s > self.clock.now_s():
                self.clock.set_s(sensors.frame_time_s)
        else:
            measurements = sensors.poll()
        now = self.clock.now_s()
        dt = 0.0 if self._last_s is None else max(0.0, now - self._last_s)
        if self._last_s is None:
            dt = 1.0 / float(self.params["SCHED_LOOP_RATE"])
        self._last_s = now

        self.thrusters.poll()
        if self.links is not None:
            self.links.receive(now)
        self._estimate = self._navigate(measurements)

        ctx = self._ctx
        ctx.now_s, ctx.dt_s, ctx.estimate = now, dt, self._estimate
        ctx.pilot, ctx.guided = self.pilot, self.guided
        ctx.speed_factor = self.controller.speed_fit.factor
        self.setpoints = self._mode.run(ctx)

        tau = (self.controller.compute(self.setpoints, self._estimate, dt) if self.armed
               else [0.0] * 6)
        result = self._allocate(tau)
        self.result = result
        demanded, achieved = result.tau_demanded.tolist(), result.tau_achieved.tolist()
        self.controller.feedback(demanded, achieved, dt)
        self.thrust_limit.update(now, demanded, achieved, self.axis_max,
                                 self.controller.speed_fit.factor, armed=self.armed)
        thrusts = (self.dither.apply(now, result.thrust_n, self.allocator.null_space)
                   if self.armed else result.thrust_n).tolist()
        (sent, driven), self._driven = self._driven, self._send(thrusts, now)
        previous, self.thrusts_n = self.thrusts_n, tuple(thrusts)

        report = self.monitor.update(now, sent, armed=driven,
                                     statuses=self.thrusters.thruster_statuses(),
                                     node_statuses=self.thrusters.thruster_node_statuses())
        for node_id in self.thrusters.new_node_conflicts():
            self.say(Severity.CRITICAL, NODE_CONFLICT_TEXT.format(node_id=node_id))
        for ev in report.events:
            severity = (Severity.INFO if not ev.failed else
                        Severity.WARNING if ev.thruster is None else Severity.CRITICAL)
            self.events.post(ev.time_s, severity, ev.text)
            if ev.failed and ev.thruster is not None:
                self.effectiveness.forget_recent(now)
        doubt = any(report.suspect) or any(
            s.condition is Condition.FAILED_UNKNOWN_FORCE for s in report.states)
        weak = self.effectiveness.update(now, self._estimate, previous if self.armed
                                         else (0.0,) * len(previous), self.ready,
                                         known_n=self.known_n, hold=doubt)
        self.effectiveness_report = weak
        for eff_event in weak.events:
            self.events.post(eff_event.time_s,
                             Severity.CRITICAL if eff_event.failed else Severity.WARNING,
                             eff_event.text)
        self.thruster_states = tuple(
            with_effectiveness(state, fit_ready, e) for state, fit_ready, e
            in zip(report.states, weak.ready, weak.allocate, strict=True))
        self.known_n = tuple(s.force_n for s in self.thruster_states)
        ready = tuple(s.ready for s in self.thruster_states)
        if ready != self.ready:
            self._set_readiness(ready)
        if self.allocator.set_effectiveness(weak.allocate):
            self.axis_max = self.allocator.dof_reach()
            self._ctx.axis_max = self.axis_max

        actions = self.failsafes.update(now, armed=self.armed, estimate=self._estimate,
                                        needs_position=self._mode.needs_position,
                                        needs_depth=self._mode.needs_depth,
                                        lost_dofs=result.lost_dofs,
                                        stuck=[i + 1 for i, f in enumerate(self.known_n) if f],
                                        depth_target_m=self.setpoints.depth_m,
                                        position_error_m=self._position_error(),
                                        fence_breach=self._fence_breach())
        self._apply(actions)
        self.thrusters.publish_node_status(now)
        if self.recorder is not None:
            self.recorder.record(self, self.setpoints, result)
        if self.links is not None:
            self.links.service(now)
        self.iterations += 1
        return True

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
        if self.armed:
            self.disarm()
        self.thrusters.send_neutral()

    def close(self) -> None:
        """Neutral thrusters, then close the loop log, the sensor link and the thrusters."""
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
        ranges = []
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
            if any(self.known_n):
                return self.allocator.allocate_with_known(tau, self.known_n)
            return self.allocator.allocate(tau)
        except AllocationError as exc:
            self.say(Severity.ERROR, "Control output invalid: thrust 0")
            log.error("allocation refused τ %s: %s", list(tau), exc)
            self.controller.reset()
            return self.allocator.allocate([0.0] * 6)

    def _set_readiness(self, ready: tuple[bool, ...]) -> None:
        before = self.allocator.hull_held_dofs
        self.allocator.set_readiness(list(ready))
        self.ready = ready
        after = self.allocator.hull_held_dofs
        if after and after != before:     # roll or pitch left to the hull's righting moment
            self.say(Severity.WARNING, f"Lost DOF {' '.join(after)}: the hull holds it")
        elif before and not after:
            self.say(Severity.INFO, f"DOF {' '.join(before)} on the thrusters again")
        self.axis_max = self.allocator.dof_reach()
        self._ctx.axis_max = self.axis_max

    def _position_error(self) -> float | None:
        """How far (m) the vehicle is off its leg (AUTO: ``MissionRunner.track_error_m``) or
        off the position its mode holds; None where no position is held or known."""
        e, sp = self._estimate, self.setpoints
        if not e.position_ok:
            return None
        runner = self.auto.runner
        track_error = (runner.track_error_m if runner is not None and self._mode is self.auto
                       else None)
        if track_error is not None:
            return track_error
        if sp.north_m is None or sp.east_m is None:
            return None
        return math.hypot(sp.north_m - e.north_m, sp.east_m - e.east_m)

    def _fence_breach(self) -> str | None:
        """Why the estimated position is outside the fence; None inside, with the fence off,
        or without a position."""
        e = self._estimate
        if not e.position_ok:
            return None
        outside = breach(e.north_m, e.east_m, e.depth_m, self.params)
        return None if outside is None else outside.reason

    def _apply(self, actions: Sequence[Action]) -> None:
        for action in actions:
            if action is Action.DISARM:
                self.disarm()
            elif action is Action.SURFACE:
                self.set_mode("SURFACE")
            elif action is Action.DEPTH_HOLD:
                if not self.set_mode("ALT_HOLD").accepted:
                    self.set_mode("SURFACE")
            elif action is Action.HOLD:
                if self._mode.number not in (MODE_NUMBERS["POSHOLD"], MODE_NUMBERS["ALT_HOLD"],
                                             MODE_NUMBERS["SURFACE"]):
                    drifting = {"X", "Y"} & set(self.failsafes.lost_dofs)   # nothing to hold
                    for fallback in ("ALT_HOLD", "SURFACE") if drifting else (
                            "POSHOLD", "ALT_HOLD", "SURFACE"):
                        if self.set_mode(fallback).accepted:
                            break
            elif action is Action.NEUTRAL_PILOT:
                self.pilot = self.pilot.neutral()

    def _enter(self, mode: Mode) -> None:
        ctx = self._ctx
        ctx.estimate, ctx.now_s = self._estimate, self.clock.now_s()
        mode.enter(ctx)

    def say(self, severity: int, text: str) -> None:
        """Tell the pilot now (an event: its log line and STATUSTEXT)."""
        self.events.post(self.clock.now_s(), severity, text)

    def _use_gain(self) -> None:
        """The joystick's pilot gain into the modes' configuration."""
        self.mode_config = replace(self.mode_config, pilot_gain=self.joystick.gain)
        self._ctx.config = self.mode_config

    def _param_changed(self, name: str, value: float) -> None:
        self.controller.configure(ControlConfig.from_params(self.params))
        self.failsafes.config = FailsafeConfig.from_params(self.params)
        self.thrust_limit.config = ThrustLimitConfig.from_params(self.params)
        self.joystick.config = JoystickConfig.from_params(self.params)
        if name == "JS_GAIN_DEFAULT":
            self.joystick.gain = value
        self.mode_config = ModeConfig.from_params(self.params)
        self._use_gain()
        self.effectiveness.config = EffectivenessConfig.from_params(self.params)
        if name.startswith(("RNGFND", "SURFTRAK")):
            self.rangefinder.configure(RangefinderConfig.from_params(self.params))
        self.dither.share = dither_share(self.params, self.effectiveness.config.enable)
