"""The Mode interface (enter / run / exit / requirements), the pilot's input, and what every mode
shares: the parameters of modes and the per-iteration context.

Imports ``autopilot.control``, ``autopilot.events`` and ``autopilot.params``; never the loop,
the estimator module or ``sim_bridge`` (the estimate is any object with NavEstimate's fields).

Pilot input arrives as MANUAL_CONTROL units and is kept normalised (:class:`PilotInput`): x
forward, y right, r yaw right in −1…1 from −1000…1000; z from 0…1000 with 500 neutral to
−1…1, positive **up** (ArduSub's throttle: stick up ascends). Manual forces are the stick times the
pilot gain (``JS_GAIN_DEFAULT``, then the joystick's gain buttons, ``autopilot.joystick``) times
the largest force the thrusters give on that axis alone. MANUAL_CONTROL's extension axes ``s``
(pitch, nose up +) and ``t`` (roll, right +), when its ``enabled_extensions`` bits 0 and 1 say
they are there, are ArduSub's pitch and roll inputs: ArduSub adds them to its pitch and roll
channels' 1500 µs as they are, not scaled by the gain, so ±400 is full stick; MANUAL turns them
into pitch and roll moments (ArduSub's MANUAL sets the motors' pitch and roll so); the modes
that hold the attitude level do not read them (ArduSub's lean them to ±ANGLE_MAX; neither
shipped frame is flown leaning).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from autopilot.control.controller import Setpoints
from autopilot.events import EventQueue
from autopilot.params import ParamDef, values_for
from hal.mavlink import ARDUSUB_MODE_NUMBERS

_EXTENSION_FULL = 400.0
"""MANUAL_CONTROL ``s`` / ``t`` at full pitch / roll stick (ArduSub: 1500 ± 400 µs)."""

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("JS_GAIN_DEFAULT", 0.5, 0.1, 1.0, "", "Pilot gain: share of full thrust at full "
             "stick"),
    ParamDef("JS_DEADZONE", 0.05, 0.0, 0.5, "", "Stick share around neutral that counts as "
             "centred"),
    ParamDef("WP_RADIUS", 1.0, 0.1, 20.0, "m", "Waypoint acceptance radius (NAV_WAYPOINT param2"
             " 0)"),
    ParamDef("WP_XTRACK_P", 0.8, 0.0, 10.0, "1/s", "Cross-track error to correction velocity"),
    ParamDef("WP_APPROACH_P", 0.5, 0.05, 10.0, "1/s", "Distance to go to speed near a waypoint"),
    ParamDef("SURFACE_DEPTH", 0.3, 0.0, 5.0, "m", "SURFACE mode: depth counted as surfaced"),
)


@dataclass(frozen=True)
class ModeConfig:
    """Parameters of the modes in SI units (m, m/s, m/s², rad/s, rad/s²)."""

    pilot_gain: float
    deadzone: float
    wp_radius_m: float
    xtrack_gain: float
    approach_gain: float
    surface_depth_m: float
    speed_m_s: float
    climb_rate_m_s: float
    descent_rate_m_s: float
    yaw_rate_rad_s: float
    accel_z_m_s2: float
    accel_xy_m_s2: float
    yaw_accel_rad_s2: float

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> ModeConfig:
        """From parameter values (this module's and the controllers' speed limits)."""
        v = values_for(PARAMETERS, values)
        return cls(pilot_gain=v["JS_GAIN_DEFAULT"], deadzone=v["JS_DEADZONE"],
                   wp_radius_m=v["WP_RADIUS"], xtrack_gain=v["WP_XTRACK_P"],
                   approach_gain=v["WP_APPROACH_P"], surface_depth_m=v["SURFACE_DEPTH"],
                   speed_m_s=float(values.get("WPNAV_SPEED", 100.0)) / 100.0,
                   climb_rate_m_s=float(values.get("PILOT_SPEED_UP", 50.0)) / 100.0,
                   descent_rate_m_s=float(values.get("PILOT_SPEED_DN", 50.0)) / 100.0,
                   yaw_rate_rad_s=math.radians(float(values.get("ATC_RATE_Y_MAX", 45.0))),
                   accel_z_m_s2=float(values.get("PILOT_ACCEL_Z", 100.0)) / 100.0,
                   accel_xy_m_s2=float(values.get("WPNAV_ACCEL", 100.0)) / 100.0,
                   yaw_accel_rad_s2=math.radians(float(values.get("ATC_ACCEL_Y_MAX", 9000.0))
                                                 / 100.0))


@dataclass
class PilotInput:
    """The pilot's sticks, normalised (see the module docstring), and when they last came."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    r: float = 0.0
    buttons: int = 0
    time_s: float | None = None
    pitch: float = 0.0
    roll: float = 0.0

    @classmethod
    def from_manual_control(cls, x: float, y: float, z: float, r: float, buttons: int,
                            time_s: float, pitch: float = 0.0, roll: float = 0.0) -> PilotInput:
        """From MANUAL_CONTROL units (x, y, r −1000…1000; z 0…1000, 500 neutral), clamped;
        ``pitch`` and ``roll`` its ``s`` and ``t`` as ArduSub reads them: added to its pitch
        and roll channels' 1500 µs, so ±400 is full stick."""
        def unit(value: float, full: float = 1000.0) -> float:
            return max(-1.0, min(1.0, value / full))
        return cls(unit(x), unit(y), max(-1.0, min(1.0, (z - 500.0) / 500.0)), unit(r),
                   int(buttons), time_s, unit(pitch, _EXTENSION_FULL), unit(roll, _EXTENSION_FULL))

    def neutral(self) -> PilotInput:
        """Centred sticks (FS_PILOT_INPUT), same time stamp."""
        return PilotInput(time_s=self.time_s)


@dataclass
class GuidedTarget:
    """GUIDED mode's goal: position (m, NED about the origin), heading (rad; None = keep)."""

    north_m: float
    east_m: float
    depth_m: float
    yaw_rad: float | None = None


@dataclass
class ModeContext:
    """What a mode sees in one iteration (built with the vehicle, filled by the loop every step;
    the commander enters and leaves modes with it)."""

    now_s: float
    dt_s: float
    estimate: Any
    pilot: PilotInput
    config: ModeConfig
    axis_max: tuple[float, ...]
    """Largest |τ| the ready thrusters give on each DOF alone (N, N·m)."""
    events: EventQueue
    speed_factor: float = 1.0
    """The share of a leg's speed the thrusters hold now (``autopilot.control.speed_fit``)."""
    thrust_lag_s: float = 0.0
    """How long the thrust lags a command (s): the thrusters' time constant, from the vehicle
    description. A vehicle released at rate v goes on for about v·lag before it brakes."""
    extra: dict[str, Any] = field(default_factory=dict)


class Mode:
    """One flight mode: ArduSub's number and name, what estimate it needs, and its behaviour.

    The vehicle calls :meth:`refusal` before :meth:`enter`; a mode refused keeps the vehicle in
    the mode it was in. :meth:`run` returns this iteration's setpoints.
    """

    number: ClassVar[int]
    """ArduSub's custom mode number, looked up by ``name`` in ``hal.mavlink``'s table."""
    name: ClassVar[str]
    needs_position: ClassVar[bool] = False
    needs_depth: ClassVar[bool] = False
    needs_heading: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.number = ARDUSUB_MODE_NUMBERS[cls.name]

    def refusal(self, estimate: Any) -> str | None:
        """Why this mode cannot be entered with ``estimate`` (None: it can)."""
        if self.needs_position and not estimate.position_ok:
            return f"{self.name} needs a position estimate"
        if self.needs_depth and not estimate.depth_ok:
            return f"{self.name} needs a depth estimate"
        if self.needs_heading and not estimate.heading_ok:
            return f"{self.name} needs a heading estimate"
        return None

    def enter(self, ctx: ModeContext) -> None:
        """Called once when the vehicle switches into this mode."""

    def run(self, ctx: ModeContext) -> Setpoints:
        """This iteration's setpoints."""
        raise NotImplementedError

    def exit(self, ctx: ModeContext) -> None:
        """Called once when the vehicle leaves this mode."""

    def track_error_m(self) -> float | None:
        """How far (m) the vehicle is off the track this mode flies (the position failsafe's
        measure); None for a mode that flies no track."""
        return None
