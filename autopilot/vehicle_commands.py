"""The vehicle's commands: arming, modes, pilot input, missions, GUIDED targets, motor test, and
the failsafes' actions, each answering with a :class:`~autopilot.result.Result`.

Imports ``autopilot`` parts and ``mission``; never the links or ``sim_bridge``. ArduSub's
``Sub::`` command functions and Commander in PX4 do this job: the MAVLink face
(``autopilot.links``), the joystick's buttons, the command line and tests call
:class:`Commander`; the loop (:class:`~autopilot.vehicle.Vehicle`) reads what it decided
(``armed``, ``mode``, ``pilot``, a motor test's thrusts) at each step. What belongs to one mode
is that mode's (GUIDED's target: :meth:`~autopilot.modes.guided.Guided.set_target`; AUTO's speed
and heading: :class:`~autopilot.modes.auto.Auto`); here are the checks of the vehicle as a
whole and what the pilot is told.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from autopilot.control.controller import Controller
from autopilot.events import EventQueue, Severity
from autopilot.failsafe import Action, Failsafes
from autopilot.fence import Refusal, mission_outside_fence
from autopilot.health.merge import ThrusterHealth
from autopilot.joystick import Joystick
from autopilot.modes import MODE_NUMBERS
from autopilot.modes.auto import Auto
from autopilot.modes.base import Mode, ModeContext, PilotInput
from autopilot.modes.guided import Guided
from autopilot.params import ParamRegistry
from autopilot.result import Result
from hal.timing import Clock
from hal.vehicle import VehicleDescription
from mission.geodesy import GeodeticOrigin, local_ned
from mission.items import ACCEPTED, validate_mission

MISSION_REPLACED_TEXT = "Mission replaced in flight: flown from next start"
"""What the pilot is told when a mission arrives while AUTO flies armed (a STATUSTEXT: ≤ 50)."""


class Commander:
    """Arms, switches modes and takes the pilot's and the ground station's commands.

    ``ctx`` is the modes' context the loop fills each step (its ``estimate`` is the latest);
    ``modes`` every mode by ArduSub number (AUTO and GUIDED among them). ``armed``, ``mode`` and
    ``pilot`` are what the loop flies with.
    """

    def __init__(self, description: VehicleDescription, params: ParamRegistry, clock: Clock, *,
                 modes: dict[int, Mode], ctx: ModeContext, events: EventQueue,
                 controller: Controller, failsafes: Failsafes, health: ThrusterHealth,
                 joystick: Joystick, origin: GeodeticOrigin) -> None:
        self.description = description
        self.params = params
        self.clock = clock
        self.modes = modes
        self.ctx = ctx
        self.events = events
        self.controller = controller
        self.failsafes = failsafes
        self.health = health
        self.joystick = joystick
        self.origin = origin
        auto, guided = modes[MODE_NUMBERS["AUTO"]], modes[MODE_NUMBERS["GUIDED"]]
        assert isinstance(auto, Auto) and isinstance(guided, Guided)
        self.auto, self.guided = auto, guided
        self.armed = False
        self.mode: Mode = modes[MODE_NUMBERS["MANUAL"]]
        self.pilot = PilotInput()
        self._motor_test: tuple[int, float, float] | None = None
        """A motor test under way: thruster (0-based), thrust (N), end (s on the loop clock)."""

    def say(self, severity: int, text: str) -> None:
        """Tell the pilot now (an event: its log line and STATUSTEXT)."""
        self.events.post(self.clock.now_s(), severity, text)

    # --- arming
    def arming_refusal(self) -> str | None:
        """Why :meth:`arm` would refuse now (pre-arm checks: the mode's estimate, a leak, a
        thruster the monitor found failed, no ESC telemetry), or None; asks, changes nothing,
        says nothing."""
        reason = self.mode.refusal(self.ctx.estimate)
        if reason is None and "leak" in self.failsafes.active:
            reason = "leak detected"
        return reason if reason is not None else self.health.refusal()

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
        self._enter(self.mode)
        self.say(Severity.INFO, "Armed")
        return Result(True)

    def disarm(self, force: bool = False) -> Result:
        """Disarm (always allowed; ``force`` is accepted for the MAVLink call): thrusters to
        neutral from this iteration on."""
        if not self.armed:
            return Result(True, "already disarmed")
        self.armed = False
        self.health.disarmed(self.clock.now_s())
        self.controller.reset()
        self.say(Severity.INFO, "Disarmed")
        return Result(True)

    # --- modes
    def set_mode(self, mode: int | str) -> Result:
        """Switch to ``mode`` (ArduSub number or name); refused with the reason when the mode's
        estimate or mission is missing; the vehicle then stays in its mode."""
        number = MODE_NUMBERS.get(mode.upper()) if isinstance(mode, str) else mode
        target = self.modes.get(number) if number is not None else None
        if target is None:
            reason = f"no mode {mode!r}"
            self.say(Severity.WARNING, f"Mode change refused: {reason}")
            return Result(False, reason)
        refusal = target.refusal(self.ctx.estimate)
        if refusal is not None:
            self.say(Severity.WARNING, refusal)
            return Result(False, refusal)
        self.mode.exit(self.ctx)
        self.mode = target
        self.controller.reset()
        self._enter(target)
        self.say(Severity.INFO, f"Mode {target.name}")
        return Result(True)

    def _enter(self, mode: Mode) -> None:
        self.ctx.now_s = self.clock.now_s()
        mode.enter(self.ctx)

    # --- the pilot
    def pilot_input(self, x: float, y: float, z: float, r: float, buttons: int = 0,
                    pitch: float = 0.0, roll: float = 0.0) -> None:
        """MANUAL_CONTROL as ArduSub reads it (x, y, r −1000…1000; z 0…1000, 500 neutral; the
        buttons, bits 0…31, through :class:`~autopilot.joystick.Joystick`, its input hold
        added; ``pitch`` and ``roll`` its ``s`` and ``t``, 0 where absent)."""
        now = self.clock.now_s()
        self.joystick.update(int(buttons), int(x), int(y), int(z), self)
        if self.joystick.gain != self.ctx.config.pilot_gain:
            self.ctx.config = replace(self.ctx.config, pilot_gain=self.joystick.gain)
        x, y, z = self.joystick.sticks(int(x), int(y), int(z))
        self.pilot = PilotInput.from_manual_control(x, y, z, r, buttons, now, pitch, roll)
        self.failsafes.pilot_input(now)

    def gcs_heartbeat(self, now_s: float | None = None) -> None:
        """A ground station's HEARTBEAT arrived at ``now_s`` (s; default: now on the loop's
        clock; FS_GCS_*)."""
        self.failsafes.gcs_heartbeat(self.clock.now_s() if now_s is None else now_s)

    # --- AUTO
    def mission_refusal(self, mission: Any) -> Refusal | None:
        """Why ``mission`` (from a file or the store) cannot be flown, as (MAV_MISSION_RESULT,
        reason, item index): an item that is no valid mission item, or one outside the fence;
        None when it can. Asks, changes nothing, says nothing."""
        code, reason, index = validate_mission(mission)
        if code != ACCEPTED:
            return code, reason, index
        return self.fence_refusal(mission)

    def fence_refusal(self, mission: Any) -> Refusal | None:
        """What only the vehicle can refuse in a mission whose items are each valid (a MAVLink
        upload's, checked one by one as they came): an item outside the fence
        (:mod:`autopilot.fence`), as :meth:`mission_refusal` gives it. Asks, changes nothing."""
        return mission_outside_fence(mission.items, self.auto.to_local, self.params)

    def load_mission(self, mission: Any) -> Result:
        """Store ``mission`` (a ``mission.items.Mission``, item 0 home) for AUTO; every item is
        validated first (:meth:`mission_refusal`: the items, the fence) and a bad one refuses
        the whole mission. One loaded while AUTO flies armed is said as
        :data:`MISSION_REPLACED_TEXT` (a warning): the run in progress goes on, the new mission
        is flown from AUTO's next start."""
        refusal = self.mission_refusal(mission)
        if refusal is not None or not mission.flyable:
            text = f"item {refusal[2]}: {refusal[1]}" if refusal else "no items after home"
            self.say(Severity.WARNING, f"Mission refused: {text}")
            return Result(False, text)
        return self.take_mission(mission)

    def take_mission(self, mission: Any) -> Result:
        """Make ``mission``, checked already (:meth:`mission_refusal`; a MAVLink upload: each
        item as it came, then :meth:`fence_refusal`) and flyable, the one AUTO flies, as
        :meth:`load_mission` says it."""
        flying = self.armed and self.mode is self.auto
        self.auto.load(mission)
        self.say(Severity.INFO, f"Mission of {max(0, len(mission.items) - 1)} items loaded")
        if flying:
            self.say(Severity.WARNING, MISSION_REPLACED_TEXT)
        return Result(True)

    def start_mission(self, first_item: int = 0) -> Result:
        """MISSION_START: fly the mission from item 1 (enters AUTO, or restarts it); the
        MAVLink ``first_item`` is accepted and the run starts at item 1 as ArduSub's does."""
        if self.mode is self.auto:
            self.auto.enter(self.ctx)
            self.say(Severity.INFO, "Mission restarted")
            return Result(True)
        return self.set_mode("AUTO")

    def change_speed(self, speed_m_s: float) -> Result:
        """DO_CHANGE_SPEED: the speed of AUTO's legs from now on (m/s)."""
        return self.auto.change_speed(speed_m_s, flying=self.mode is self.auto)

    def condition_yaw(self, heading_deg: float, rate_deg_s: float, direction: int,
                      relative: bool) -> Result:
        """CONDITION_YAW (deg; relative: turned by it, ``direction`` −1 counter-clockwise) in
        AUTO (held until a waypoint gives its heading) or GUIDED."""
        if not math.isfinite(heading_deg):
            return Result(False, f"heading {heading_deg} is not finite")
        turn = math.radians(heading_deg) * (-1.0 if relative and direction == -1 else 1.0)
        yaw = self.ctx.estimate.yaw_rad + turn if relative else math.radians(heading_deg)
        if self.mode is self.auto and self.auto.set_heading(yaw):
            return Result(True)
        if self.set_position_target(None, None, None, yaw):
            return Result(True)
        return Result(False, "not in AUTO or GUIDED")

    # --- GUIDED
    def set_position_target(self, north_m: float | None, east_m: float | None,
                            depth_m: float | None, yaw_rad: float | None) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET in GUIDED (m NED, rad): each None
        keeps that part of the present target (or of the estimate); False outside GUIDED or
        when bad."""
        if self.mode is not self.guided:
            return False
        return self.guided.set_parts(self.ctx.estimate, north_m, east_m, depth_m,
                                     yaw_rad).accepted

    def set_global_target(self, lat_deg: float, lon_deg: float, depth_m: float | None,
                          yaw_rad: float | None) -> bool:
        """SET_POSITION_TARGET_GLOBAL_INT in GUIDED (latitude/longitude deg about the origin,
        depth m, heading rad)."""
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            return False
        north, east, _ = local_ned(lat_deg, lon_deg, 0.0, self.origin)
        return self.set_position_target(north, east, depth_m, yaw_rad)

    # --- motor test
    def motor_test(self, thruster: int, throttle: float, duration_s: float) -> Result:
        """DO_MOTOR_TEST: thruster ``thruster`` (0-based) at ``throttle`` (−1…1 of its limit
        that way) for ``duration_s`` (s) on the loop's clock; only while disarmed (arming ends
        it)."""
        count = len(self.description.thrusters)
        if not 0 <= thruster < count:
            return Result(False, f"no thruster {thruster + 1} (1..{count})")
        if self.armed:
            return Result(False, "vehicle is armed")
        if not (math.isfinite(throttle) and -1.0 <= throttle <= 1.0
                and math.isfinite(duration_s) and duration_s > 0):
            return Result(False, f"thruster {thruster + 1}, throttle {throttle}, "
                                 f"{duration_s} s out of range")
        t = self.description.thrusters[thruster]
        thrust = throttle * (t.max_forward_n if throttle >= 0 else t.max_reverse_n)
        self._motor_test = (thruster, thrust, self.clock.now_s() + duration_s)
        self.say(Severity.INFO, f"Motor test: thruster {thruster + 1} {throttle:+.0%}")
        return Result(True)

    def motor_test_thrusts(self, now_s: float, count: int) -> list[float] | None:
        """The thrusts (N) a motor test under way drives at ``now_s`` (s), one thruster's and
        zero for the other ``count`` − 1; None without one (arming or its end stops it)."""
        test = self._motor_test
        if test is not None and (self.armed or now_s >= test[2]):
            self._motor_test = test = None
        if test is None:
            return None
        single = [0.0] * count
        single[test[0]] = test[1]
        return single

    # --- failsafes
    def apply(self, actions: Sequence[Action]) -> None:
        """Take the failsafes' actions (``autopilot.failsafe``): disarm, surface, hold depth
        (else surface), hold (POSHOLD, else ALT_HOLD, else SURFACE; without X or Y on the
        thrusters there is no position to hold), centre the pilot's sticks."""
        for action in actions:
            if action is Action.DISARM:
                self.disarm()
            elif action is Action.SURFACE:
                self.set_mode("SURFACE")
            elif action is Action.DEPTH_HOLD:
                if not self.set_mode("ALT_HOLD").accepted:
                    self.set_mode("SURFACE")
            elif action is Action.HOLD:
                if self.mode.number not in (MODE_NUMBERS["POSHOLD"], MODE_NUMBERS["ALT_HOLD"],
                                            MODE_NUMBERS["SURFACE"]):
                    drifting = {"X", "Y"} & set(self.failsafes.lost_dofs)   # nothing to hold
                    for fallback in ("ALT_HOLD", "SURFACE") if drifting else (
                            "POSHOLD", "ALT_HOLD", "SURFACE"):
                        if self.set_mode(fallback).accepted:
                            break
            elif action is Action.NEUTRAL_PILOT:
                self.pilot = self.pilot.neutral()
