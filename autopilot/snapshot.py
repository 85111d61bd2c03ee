"""The record the loop publishes once per step: everything the MAVLink face, the streams and the
loop log read, so none of them reaches into the :class:`~autopilot.vehicle.Vehicle`.

Imports ``hal`` and the ``autopilot`` types it carries (the estimate, setpoints, allocation
result, thruster states, effectiveness report, battery measurement); never the loop, the links
or ``sim_bridge``. As PX4's uORB topics: one typed, immutable record per cycle. Its fields hold
references to values that are fresh each step (the step's estimate, setpoints, allocation
result, tuples) and are never changed afterwards, so publishing costs one object, not a copy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:     # the types it carries, for the annotations only: no import cost, no cycle
    from autopilot.allocation import AllocationResult
    from autopilot.control.controller import Setpoints
    from autopilot.estimator import NavEstimate
    from autopilot.health.effectiveness import EffectivenessReport
    from autopilot.health.state import ThrusterState
    from autopilot.modes.auto import MissionProgress
    from autopilot.sensors import BatteryMeasurement, RangeMeasurement
    from hal.esc_telemetry import EscSample


@dataclass(frozen=True, slots=True)
class VehicleSnapshot:
    """One loop step, as it ended. Units in the names; positions NED (m) about the origin, forces
    and moments body frame (N, N·m), thruster order as the vehicle description's.

    ``time_s``: the loop clock at the step's start (s; NaN before the first step);
    ``iteration``: steps done; ``estimate``: the step's NavEstimate; ``mode``/``mode_name``:
    ArduSub's number and name; ``setpoints``: what the mode asked of the controllers;
    ``allocation``: the allocator's answer (None before the first step); ``thrusts_n``: the
    thrusts commanded (N, the dither included); ``thruster_states``: each thruster's health;
    ``known_n``: the force (N) of each failed thruster that still pushes; ``ready``: the
    allocator's readiness mask; ``p_diag``: the diagonal of P the allocator used (readiness ×
    effectiveness level); ``effectiveness``: the effectiveness fit's latest report; ``escs``:
    each thruster's latest ESC Status (None before the first); ``esc_commands``: the last
    RawCommand's entries (−8191…8191); ``failsafes``: the names of the failsafes active;
    ``battery``: the latest battery measurement (None before the first); ``dof_shares``: each
    DOF's share of its demand delivered (0…1, X Y Z K M N); ``speed_factor``: the share of its
    speed a leg flies; ``mission``: AUTO's progress (``autopilot.modes.auto``); ``rangefinder``:
    the downward rangefinder's latest reading (None before one came) and
    ``rangefinder_span_m`` the span (m) its readings are judged by (``autopilot.rangefinder``).
    """

    time_s: float
    iteration: int
    estimate: NavEstimate
    mode: int
    mode_name: str
    armed: bool
    setpoints: Setpoints
    allocation: AllocationResult | None
    thrusts_n: tuple[float, ...]
    thruster_states: tuple[ThrusterState, ...]
    known_n: tuple[float, ...]
    ready: tuple[bool, ...]
    p_diag: tuple[float, ...]
    effectiveness: EffectivenessReport
    escs: tuple[EscSample | None, ...]
    esc_commands: tuple[int, ...]
    failsafes: frozenset[str]
    battery: BatteryMeasurement | None
    dof_shares: Sequence[float]
    speed_factor: float
    mission: MissionProgress
    rangefinder: RangeMeasurement | None
    rangefinder_span_m: tuple[float, float]
