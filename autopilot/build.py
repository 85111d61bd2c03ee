"""Assembles a :class:`~autopilot.vehicle.Vehicle` from its parts and the parameter registry.

Imports every ``autopilot`` part and ``hal``, ``mission``; never ``sim_bridge``. The one place
that builds the loop's parts (allocator, controller, failsafes, thrust-limit watch, joystick,
effectiveness fit, dither, thruster health, modes and their context, the commander, the loop
log, the DVL aiding watch around the estimator), the one place that reads the registry for the
pure modules (each gets its config from ``XConfig.from_params(registry)``, again whenever a
parameter changes) and the one list of every module's ``PARAMETERS``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from autopilot import (
    allocation_config,
    failsafe,
    fence,
    joystick,
    loop_log,
    rangefinder,
    thrust_limit,
    vehicle,
)
from autopilot import estimator as estimator_module
from autopilot import sensors as sensors_module
from autopilot.aiding import AidingWatch
from autopilot.allocation import ThrustAllocator
from autopilot.allocation_config import AllocationConfig
from autopilot.control import controller
from autopilot.control.controller import ControlConfig, Controller
from autopilot.events import EventQueue
from autopilot.failsafe import FailsafeConfig, Failsafes
from autopilot.health import effectiveness as effectiveness_module
from autopilot.health import excitation as excitation_module
from autopilot.health import thruster_monitor as monitor_module
from autopilot.health.effectiveness import (
    EffectivenessConfig,
    EffectivenessEstimator,
    judged_thrusters,
)
from autopilot.health.excitation import NullSpaceDither, dither_share
from autopilot.health.merge import ThrusterHealth
from autopilot.joystick import Joystick, JoystickConfig
from autopilot.links import gcs, streams
from autopilot.loop_log import LoopLog
from autopilot.modes import base as mode_base
from autopilot.modes import build_modes
from autopilot.modes.base import ModeConfig, ModeContext, PilotInput
from autopilot.params import ParamDef, ParamRegistry
from autopilot.thrust_limit import ThrustLimitConfig, ThrustLimitWatch
from autopilot.vehicle import Vehicle
from autopilot.vehicle_commands import Commander
from hal.timing import Clock
from hal.vehicle import DOF_NAMES, VehicleDescription
from mission.geodesy import GeodeticOrigin, local_ned_of_item


def all_parameters() -> tuple[ParamDef, ...]:
    """Every parameter the vehicle process declares (each module's ``PARAMETERS``)."""
    modules: list[Any] = [controller, mode_base, failsafe, fence, vehicle, allocation_config,
                          loop_log, sensors_module, estimator_module, monitor_module,
                          effectiveness_module, excitation_module, thrust_limit, gcs, streams,
                          joystick, rangefinder]
    return tuple(p for m in modules for p in getattr(m, "PARAMETERS", ()))


@dataclass(frozen=True)
class _Configured:
    """The parts whose configuration follows the parameters (see :func:`_reconfigure`)."""

    params: ParamRegistry
    controller: Controller
    failsafes: Failsafes
    thrust_limit: ThrustLimitWatch
    joystick: Joystick
    effectiveness: EffectivenessEstimator
    dither: NullSpaceDither
    ctx: ModeContext
    tracker: rangefinder.RangeTracker


def _reconfigure(parts: _Configured) -> Callable[[str, float], None]:
    """The registry's change hook: every part's config again from the parameters (the
    joystick's gain back to JS_GAIN_DEFAULT when that one changed; the rangefinder's on its
    own parameters' change)."""

    def changed(name: str, value: float) -> None:
        params = parts.params
        parts.controller.configure(ControlConfig.from_params(params))
        parts.failsafes.config = FailsafeConfig.from_params(params)
        parts.thrust_limit.config = ThrustLimitConfig.from_params(params)
        parts.joystick.config = JoystickConfig.from_params(params)
        if name == "JS_GAIN_DEFAULT":
            parts.joystick.gain = value
        parts.ctx.config = replace(ModeConfig.from_params(params),
                                   pilot_gain=parts.joystick.gain)
        parts.effectiveness.config = EffectivenessConfig.from_params(params)
        parts.dither.share = dither_share(params, parts.effectiveness.config.enable)
        if name.startswith(("RNGFND", "SURFTRAK")):
            parts.tracker.configure(rangefinder.RangefinderConfig.from_params(params))

    return changed


def build_vehicle(description: VehicleDescription, params: ParamRegistry, clock: Clock, *,
                  sensors: Any, thrusters: Any, origin: Sequence[float],
                  estimator: Any, monitor: Any,
                  log_dir: str | Path | None = None) -> Vehicle:
    """A vehicle on ``sensors`` (a SensorReceiver) and ``thrusters`` (the Thrusters seam) with
    the parts configured from ``params``; ``origin`` the local frame's (latitude, longitude)
    deg; ``log_dir`` gets the loop log (``loop.csv``, ``events.csv``). The loop's estimator is
    ``estimator`` inside an :class:`~autopilot.aiding.AidingWatch` (the DVL's loss and return
    said to the pilot)."""
    geo = GeodeticOrigin(float(origin[0]), float(origin[1]))
    events = EventQueue()
    alloc = AllocationConfig.from_params(params)
    tracker = rangefinder.RangeTracker(rangefinder.RangefinderConfig.from_params(params), clock)
    recorder = None
    if log_dir is not None:
        recorder = LoopLog(log_dir, len(description.thrusters), int(params["LOG_LOOP_DIV"]))
        events.subscribe(recorder.event)
    allocator = ThrustAllocator.from_vehicle(description, saturation=alloc.saturation,
                                             priority_levels=alloc.priority_levels)
    effectiveness = EffectivenessEstimator(description, EffectivenessConfig.from_params(params))
    dither = NullSpaceDither(judged_thrusters(description), allocator.low_n, allocator.high_n,
                             dither_share(params, effectiveness.config.enable))
    control = Controller(description, ControlConfig.from_params(params),
                         [name not in allocator.uncontrolled_dofs for name in DOF_NAMES])
    failsafes = Failsafes(FailsafeConfig.from_params(params), events)
    thrust_limit = ThrustLimitWatch(ThrustLimitConfig.from_params(params), events)
    joystick = Joystick(JoystickConfig.from_params(params))
    aided = AidingWatch(estimator, events, clock)
    health = ThrusterHealth(monitor, effectiveness, allocator, events,
                            velocity_measured=lambda: not aided.lost)
    ctx = ModeContext(clock.now_s(), 0.0, estimator.estimate(), PilotInput(),
                      replace(ModeConfig.from_params(params), pilot_gain=joystick.gain),
                      allocator.dof_reach(), events,
                      thrust_lag_s=max(t.time_constant_s for t in description.thrusters))
    to_local = functools.partial(local_ned_of_item, origin=geo)    # AUTO's items → NED (m)
    commands = Commander(description, params, clock, modes=build_modes(to_local, tracker),
                         ctx=ctx, events=events, controller=control, failsafes=failsafes,
                         health=health, joystick=joystick, origin=geo)
    params.on_change(_reconfigure(_Configured(params, control, failsafes, thrust_limit,
                                              joystick, effectiveness, dither, ctx,
                                              tracker)))
    return Vehicle(params, clock, sensors=sensors, thrusters=thrusters,
                   estimator=aided,
                   allocator=allocator, controller=control, health=health,
                   failsafes=failsafes, thrust_limit=thrust_limit, dither=dither,
                   commands=commands, ctx=ctx, events=events, recorder=recorder,
                   rangefinder=tracker)
