"""Assembles a :class:`~autopilot.vehicle.Vehicle` from its parts and the parameter registry.

Imports every ``autopilot`` part and ``hal``, ``mission``; never ``sim_bridge``. The one place
that reads the registry for the pure modules (each gets its config from
``XConfig.from_params(registry)``) and the one list of every module's ``PARAMETERS``.
"""

from __future__ import annotations

from collections.abc import Sequence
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
from autopilot.allocation import ThrustAllocator
from autopilot.allocation_config import AllocationConfig
from autopilot.control import controller
from autopilot.events import EventQueue
from autopilot.health import effectiveness as effectiveness_module
from autopilot.health import excitation as excitation_module
from autopilot.health import thruster_monitor as monitor_module
from autopilot.links import gcs, streams
from autopilot.loop_log import LoopLog
from autopilot.modes import base as mode_base
from autopilot.modes import build_modes
from autopilot.params import ParamDef, ParamRegistry
from autopilot.vehicle import Vehicle
from hal.timing import Clock
from hal.vehicle import VehicleDescription
from mission.geodesy import GeodeticOrigin, local_ned
from mission.items import GLOBAL_FRAMES


def all_parameters() -> tuple[ParamDef, ...]:
    """Every parameter the vehicle process declares (each module's ``PARAMETERS``)."""
    modules: list[Any] = [controller, mode_base, failsafe, fence, vehicle, allocation_config,
                          loop_log, sensors_module, estimator_module, monitor_module,
                          effectiveness_module, excitation_module, thrust_limit, gcs, streams,
                          joystick, rangefinder]
    return tuple(p for m in modules for p in getattr(m, "PARAMETERS", ()))


def item_to_local(origin: GeodeticOrigin) -> Any:
    """A mission item → (north, east, down) m about ``origin`` (LOCAL_NED as is; the global
    frames by pymap3d through ``mission.geodesy``; depth = −altitude as ArduSub)."""

    def to_local(item: Any) -> tuple[float, float, float]:
        if item.frame in GLOBAL_FRAMES:
            return local_ned(item.x, item.y, item.z, origin)
        return item.x, item.y, item.z

    return to_local


def build_vehicle(description: VehicleDescription, params: ParamRegistry, clock: Clock, *,
                  sensors: Any, thrusters: Any, origin: Sequence[float],
                  estimator: Any, monitor: Any,
                  log_dir: str | Path | None = None) -> Vehicle:
    """A vehicle on ``sensors`` (a SensorReceiver) and ``thrusters`` (the Thrusters seam) with
    the parts configured from ``params``; ``log_dir`` gets the loop log (``loop.csv``,
    ``events.csv``)."""
    geo = GeodeticOrigin(float(origin[0]), float(origin[1]))
    events = EventQueue()
    alloc = AllocationConfig.from_params(params)
    tracker = rangefinder.RangeTracker(rangefinder.RangefinderConfig.from_params(params), clock)
    recorder = None
    if log_dir is not None:
        recorder = LoopLog(log_dir, len(description.thrusters), int(params["LOG_LOOP_DIV"]))
        events.subscribe(recorder.event)
    return Vehicle(description, params, clock, sensors=sensors, thrusters=thrusters,
                   estimator=estimator, monitor=monitor,
                   allocator=ThrustAllocator.from_vehicle(
                       description, saturation=alloc.saturation,
                       priority_levels=alloc.priority_levels),
                   modes=build_modes(item_to_local(geo), tracker), origin=geo, events=events,
                   recorder=recorder, rangefinder=tracker)
